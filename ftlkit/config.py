"""The flat run configuration: one dataclass, profiles from `params/`, overrides, validation.

Every key is flat so that YAML profiles, `--set key=value` and papermill parameters all
address the same names. Defaults are Dreamer v1's (docs/study.md section 3). Step counts are
environment steps (agent decisions x action repeat), summed over all tasks of a run.

Collection schedule (docs/study.md section 2): a round does `train_steps` updates, then
collects whole episodes until at least `train_every` environment steps are gathered;
- single task: `prefill` random environment steps first;
- multi-task: one random episode of each task first (`prefill` is not used), and each round
  collects one episode of each task at a time (the paper's balance), as many times as
  `train_every` steps need (the authors' code trains every `train_every` steps).
With `envs_per_task` k, a round does k x `train_steps` updates and collects at least
k x `train_every` steps, so the updates per environment step stay the paper's
(ftlkit.training.train.updates_per_round; docs/gpu.md on the staleness this adds).
Where a round's episodes overshoot `train_every`, `round_updates: fixed` (Dreamer v1's loop)
does fewer updates per step; `ratio` holds the run at `train_steps` per `train_every` steps, as
the authors' code does (docs/study.md section 2).
"""

from __future__ import annotations

import dataclasses
import difflib
from pathlib import Path
from typing import Any

import yaml

from ftlkit import paper
from ftlkit.envs import registry
from ftlkit.envs.registry import OBS_KINDS as OBS_MODES
from ftlkit.envs.registry import action_dim, check_tasks, state_dim
from ftlkit.errors import ConfigError
from ftlkit.transfer.plans import DEFAULT_PLAN, PLANS, omega_keys

PARAMS_DIR = Path(__file__).resolve().parent.parent / "params"

PRECISIONS = ("float32", "bfloat16", "float16", "auto")
DEVICES = ("auto", "cpu", "cuda")
PLAN_NAMES = tuple(PLANS)
INITS = ("keras", "torch")
REPLAY_SAMPLINGS = ("episode", "task", "step")
ROUND_UPDATES = ("fixed", "ratio")
IMAGE_SIZES = (64,)  # the Dreamer conv encoder and decoder are built for 64x64 images

# Dreamer v1's fixed layer counts (not config keys): hidden layers of the reward, value and
# actor heads, and the embedding of the state encoder (obs: state).
REWARD_LAYERS, VALUE_LAYERS, ACTOR_LAYERS = 2, 3, 4
STATE_EMBED_SIZE = 256
# Keys that define the network shapes: a transfer source and target must agree on them.
MODEL_KEYS = ("obs", "image_size", "deter_size", "stoch_size", "hidden_size", "units", "cnn_depth")


@dataclasses.dataclass
class Config:
    # run
    profile: str = "paper"  # the profile the values came from: params/<profile>.yaml
    tasks: list[str] = dataclasses.field(default_factory=lambda: ["halfcheetah"])  # several: a multi-task source
    obs: str = registry.OBS  # pixels (64x64 RGB, the paper) or state (the proprioceptive vector)
    steps: int = paper.TARGET_STEPS  # budget in environment steps, all tasks together
    seed: int = 0  # seeds torch, numpy and the environment resets
    device: str = "auto"  # auto: CUDA if present, else cpu
    precision: str = "auto"  # auto: bf16 autocast on GPUs and CPUs with AMX/AVX-512-BF16, else float32
    compile: bool = False  # torch.compile the three losses whole (RSSM loop, imagination; docs/gpu.md)
    threads: int = 0  # CPU threads for torch; 0: one per core (a CUDA run: 2)
    malloc_keep: bool = True  # glibc keeps freed memory for reuse (no page faults; more resident memory)
    # environment
    image_size: int = registry.IMAGE_SIZE  # image side in pixels
    action_repeat: int = registry.ACTION_REPEAT  # environment steps per agent decision
    time_limit: int = registry.TIME_LIMIT  # environment steps per episode
    envs_per_task: int = 1  # environments per task
    parallel: bool = True  # step each environment in its own process (workers; the last in this one)
    # schedule
    prefill: int = 5000  # random environment steps first (multi-task: one random episode per task)
    train_every: int = 1000  # least environment steps a round collects (multi-task: one episode a task at a time)
    train_steps: int = 100  # gradient updates per training round
    round_updates: str = "fixed"  # fixed: train_steps a round; ratio: train_steps per train_every steps held
    eval_every: int = 10_000  # environment steps between evaluations
    eval_episodes: int = 1  # episodes per evaluation and task
    batch_size: int = 50  # sequences per batch
    batch_length: int = 50  # steps per sequence
    replay_sampling: str = "episode"  # episode: an episode, then a window (Dreamer v1); task; step
    # model
    init: str = "keras"  # keras: Dreamer v1's Keras initialisers (glorot, zero bias); torch: torch's
    deter_size: int = 200  # RSSM: GRU state
    stoch_size: int = 30  # RSSM: stochastic state
    hidden_size: int = 200  # RSSM: hidden layer
    units: int = 400  # hidden units of the reward, value and actor MLPs
    cnn_depth: int = 32  # encoder and decoder channel depth (depth, 2x, 4x, 8x)
    # behaviour
    horizon: int = 15  # imagination horizon
    discount: float = 0.99  # discount of the imagined rewards
    return_lambda: float = 0.95  # lambda of the lambda-return
    expl_noise: float = 0.3  # Gaussian action noise while collecting
    init_std: float = 5.0  # tanh-Normal actor: its std at zero output
    min_std: float = 1e-4  # tanh-Normal actor: the least std
    mean_scale: float = 5.0  # tanh-Normal actor: mean = mean_scale * tanh(out / mean_scale)
    # losses and optimisers
    free_nats: float = 3.0  # the world model's KL: no penalty below this
    kl_scale: float = 1.0  # the world model's KL: its weight
    model_lr: float = 6e-4  # Adam learning rate of the world model
    value_lr: float = 8e-5  # Adam learning rate of the value
    actor_lr: float = 8e-5  # Adam learning rate of the actor
    adam_eps: float = 1e-7  # TF2's Adam default, which Dreamer v1 uses
    grad_clip: float = 100.0  # gradient-norm clip
    # transfer (docs/study.md section 4); source = None means learning from scratch
    source: str | None = None  # a transfer run's source run folder
    plan: str | None = None  # transfer plan: which tensors are copied, fractional or left at random
    omega: float | None = None  # fraction of the source in the fractional tensors (plans paper, dynamics)
    omega_dynamics: float | None = None  # fraction of the source in the dynamics model (plan dynamics)

    @property
    def kind(self) -> str:
        """'transfer', 'source' (several tasks) or 'baseline' (one task, from scratch)."""
        if self.source is not None:
            return "transfer"
        return "source" if len(self.tasks) > 1 else "baseline"

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


KEYS = tuple(f.name for f in dataclasses.fields(Config))
_TYPES = {f.name: f.type for f in dataclasses.fields(Config)}


def _unknown_key(key: str, where: str) -> ConfigError:
    close = difflib.get_close_matches(key, KEYS, n=3)
    hint = f" Did you mean: {', '.join(close)}?" if close else ""
    return ConfigError(f"unknown config key '{key}' ({where}).{hint} Allowed keys: {', '.join(KEYS)}")


def _coerce(key: str, value: Any) -> Any:
    """Convert a YAML/CLI/papermill value to the config key's type, or raise naming the key."""
    kind = _TYPES[key].replace(" | None", "")
    return coerce(key, value, "list" if kind.startswith("list") else kind, optional="None" in _TYPES[key])


_KIND_NAMES = {
    "int": "an integer",
    "float": "a number",
    "bool": "true or false",
    "str": "a string",
    "list": "a list",
    "dict": "a mapping",
}


def coerce(name: str, value: Any, kind: str, optional: bool = False) -> Any:
    """A value from YAML, the command line or papermill as `kind` (int, float, bool, str, list, dict).

    Numbers may come as text ('1e-4', '2e6'), integers as integral floats (1e6), lists as YAML or
    comma-separated text ('[hopper, ant]', 'hopper,ant') and mappings as YAML text. None only
    where optional. Anything else raises a ConfigError that names the parameter."""
    if value is None:
        if optional:
            return None
        raise ConfigError(f"{name}: a value is required ({_KIND_NAMES[kind]})")
    if kind in ("list", "dict") and isinstance(value, str):
        try:
            value = yaml.safe_load(value)
        except yaml.YAMLError:
            text = " (YAML or comma-separated text)" if kind == "list" else " (YAML)"
            raise ConfigError(f"{name}: {value!r} is not valid YAML; expected {_KIND_NAMES[kind]}{text}") from None
        if kind == "list" and isinstance(value, str):
            value = [v.strip() for v in value.split(",") if v.strip()]
    if kind in ("int", "float") and isinstance(value, str):
        value = _number(value)
    if kind == "int" and isinstance(value, float) and value.is_integer():
        value = int(value)
    if kind == "float" and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    types: dict[str, type | tuple[type, ...]] = {
        "int": int,
        "float": float,
        "str": str,
        "bool": bool,
        "list": (list, tuple),
        "dict": dict,
    }
    expected = types[kind]
    if not isinstance(value, expected) or (kind in ("int", "float") and isinstance(value, bool)):
        raise ConfigError(f"{name}: expected {'None or ' if optional else ''}{_KIND_NAMES[kind]}; got {value!r}")
    return list(value) if kind == "list" and isinstance(value, (list, tuple)) else value


def _number(text: str) -> Any:
    """'1e-4' and '2e6' are numbers (YAML 1.1 reads them as strings); other text is left as it is."""
    try:
        return int(text)
    except ValueError:
        try:
            return float(text)
        except ValueError:
            return text


def _choice(key: str, value: Any, allowed: tuple) -> None:
    if value not in allowed:
        raise ConfigError(f"{key}: {value!r} is not allowed; allowed: {', '.join(map(str, allowed))}")


def validate(cfg: Config) -> Config:
    """Refuse invalid values with an error that names the key and what is allowed."""
    check_tasks(cfg.tasks)
    _choice("obs", cfg.obs, OBS_MODES)
    _choice("precision", cfg.precision, PRECISIONS)
    _choice("device", cfg.device, DEVICES)
    _choice("init", cfg.init, INITS)
    _choice("replay_sampling", cfg.replay_sampling, REPLAY_SAMPLINGS)
    _choice("round_updates", cfg.round_updates, ROUND_UPDATES)
    if cfg.obs == "pixels":
        _choice("image_size", cfg.image_size, IMAGE_SIZES)
    positive = (
        "steps",
        "action_repeat",
        "time_limit",
        "envs_per_task",
        "train_every",
        "train_steps",
        "eval_every",
        "eval_episodes",
        "batch_size",
        "batch_length",
        "deter_size",
        "stoch_size",
        "hidden_size",
        "units",
        "cnn_depth",
        "horizon",
        "image_size",
    )
    for key in positive:
        if getattr(cfg, key) <= 0:
            raise ConfigError(f"{key}: must be a positive integer; got {getattr(cfg, key)}")
    for key in ("prefill", "threads", "seed"):
        if getattr(cfg, key) < 0:
            raise ConfigError(f"{key}: must be >= 0; got {getattr(cfg, key)}")
    for key in ("batch_length", "horizon"):
        if getattr(cfg, key) < 2:
            raise ConfigError(f"{key}: must be at least 2; got {getattr(cfg, key)}")
    for key in ("discount", "return_lambda"):
        if not 0.0 <= getattr(cfg, key) <= 1.0:
            raise ConfigError(f"{key}: must be in [0, 1]; got {getattr(cfg, key)}")
    for key in ("model_lr", "value_lr", "actor_lr", "adam_eps", "grad_clip", "init_std", "min_std", "mean_scale"):
        if getattr(cfg, key) <= 0:
            raise ConfigError(f"{key}: must be > 0; got {getattr(cfg, key)}")
    for key in ("free_nats", "kl_scale", "expl_noise"):
        if getattr(cfg, key) < 0:
            raise ConfigError(f"{key}: must be >= 0; got {getattr(cfg, key)}")
    _validate_transfer(cfg)
    return cfg


def _validate_transfer(cfg: Config) -> None:
    if cfg.source is None:
        for key in ("plan", "omega", "omega_dynamics"):
            if getattr(cfg, key) is not None:
                raise ConfigError(f"{key}: only a transfer run (with 'source') takes {key}")
        return
    if len(cfg.tasks) != 1:
        raise ConfigError(f"tasks: a transfer run has exactly one target task; got {cfg.tasks}")
    _choice("plan", cfg.plan, PLAN_NAMES)
    assert cfg.plan is not None  # _choice refused None: it is no plan name
    takes = omega_keys(cfg.plan)
    for key in ("omega", "omega_dynamics"):
        value = getattr(cfg, key)
        if value is not None and not 0.0 <= value <= 1.0:
            raise ConfigError(f"{key}: must be a number in [0, 1]; got {value}")
        if key in takes and value is None:
            raise ConfigError(f"{key}: plan '{cfg.plan}' needs {key}, a number in [0, 1]")
        if key not in takes and value is not None:
            users = ", ".join(p for p in PLANS if key in omega_keys(p))
            raise ConfigError(f"{key}: plan '{cfg.plan}' takes no {key} (plans that take it: {users})")


PROFILE_SUFFIXES = (".yaml", ".yml")  # a profile given as a YAML file rather than a name from params/


def profile_path(profile: str | Path) -> Path:
    """A profile name from params/ ('paper', 'cpu', 'smoke') or a path to a YAML file."""
    path = Path(profile)
    if path.suffix in PROFILE_SUFFIXES:
        if not path.exists():
            raise ConfigError(f"params: no such file {path}")
        return path
    path = PARAMS_DIR / f"{profile}.yaml"
    if not path.exists():
        names = sorted(p.stem for p in PARAMS_DIR.glob("*.yaml") if p.stem != "grid")
        raise ConfigError(f"profile: unknown profile '{profile}'; allowed: {', '.join(names)} or a path to a YAML file")
    return path


def read_yaml(path: str | Path, what: str = "params") -> dict[str, Any]:
    """The mapping in a YAML file; `what` names the parameter that gave the file in an error."""
    try:
        data = yaml.safe_load(Path(path).read_text()) or {}
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"{path}, line {mark.line + 1}" if mark is not None else str(path)
        raise ConfigError(f"{what}: {where}: not valid YAML ({getattr(err, 'problem', None) or err})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"params: {path} must hold a mapping of config keys")
    return data


def parse_set(items: list[str]) -> dict[str, Any]:
    """`--set key=value` pairs; values are read as YAML scalars (1e-4, true, [a, b])."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise ConfigError(f"--set: expected key=value; got {item!r}")
        out[key.strip()] = yaml.safe_load(value)
    return out


def make_config(
    profile: str | Path = "paper", overrides: dict[str, Any] | None = None, base: dict[str, Any] | None = None
) -> Config:
    """Defaults <- `base` mapping (if given) else the profile's YAML <- overrides, validated."""
    values: dict[str, Any] = {}
    layers = [
        ("profile " + str(profile), base if base is not None else read_yaml(profile_path(profile))),
        ("overrides", overrides or {}),
    ]
    for where, layer in layers:
        for key, value in layer.items():
            if key not in KEYS:
                raise _unknown_key(key, where)
            values[key] = _coerce(key, value)
    values.setdefault("profile", Path(profile).stem)
    return validate(Config(**values))


def run_config(
    profile: str | Path,
    tasks: list[str] | str | None = None,
    seed: int | None = None,
    overrides: dict[str, Any] | None = None,
    source: str | Path | None = None,
    plan: str = DEFAULT_PLAN,
    omega: float | None = None,
) -> Config:
    """The config of one run, the one way a run's Config is made (the command line, the notebooks and a
    study's checks alike), validated (make_config): the profile's values <- a transfer's (source given)
    plan and omega (omega kept only for a plan that takes it, ftlkit.transfer.plans.omega_keys) <- the
    overrides (`--set`, a notebook's or a grid's) <- the run's tasks, source and seed (None: not given)."""
    values: dict[str, Any] = {}
    if source is not None:
        values.update(plan=plan, omega=omega if "omega" in omega_keys(plan) else None)
    values.update(overrides or {})
    if tasks is not None:
        values["tasks"] = tasks
    if source is not None:
        values["source"] = str(source)
    if seed is not None:
        values["seed"] = seed
    return make_config(profile, values)


def agent_shapes(cfg: Config) -> tuple[tuple[int, ...], int]:
    """(observation shape, padded action size) of a run's agent."""
    obs = (cfg.image_size, cfg.image_size, 3) if cfg.obs == "pixels" else (max(state_dim(t) for t in cfg.tasks),)
    return obs, max(action_dim(t) for t in cfg.tasks)
