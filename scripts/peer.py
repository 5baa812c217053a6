"""The parity study's peer (issue 42): sheeprl's Dreamer v1 on ftlkit/HalfCheetah-v0 from pixels, set as
the cpu-halfcheetah profile wherever sheeprl has the knob, evaluated on ftlkit's own protocol.

    bash scripts/peer_setup.sh                                  # .venv-peer, once
    .venv-peer/bin/python scripts/peer.py train --seed 0        # 5e4 environment steps, then evaluate
    .venv-peer/bin/python scripts/peer.py evaluate --seed 0     # evaluate again from the run's checkpoints
    .venv/bin/python scripts/peer.py settings                   # rewrite results/parity/settings.md
    .venv/bin/python scripts/peer.py compare                    # results/parity/compare.csv, compare.png
    bash scripts/peer_runs.sh                                   # seeds 0, 1, 2 one after the other, then compare

train runs sheeprl's own command line, `python -m sheeprl exp=dreamer_v1 env=gym ...`, with the overrides of
`settings(cfg)` (each beside the profile's key in results/parity/settings.md), its logs and a checkpoint every
eval_every environment steps in outputs/parity/<run>/sheeprl/; then evaluate. evaluate rebuilds sheeprl's
player from each checkpoint (step 0: the run's initialisation, rebuilt from its seed as sheeprl builds it)
and runs ftlkit.training.train.evaluate on it: the same EnvPool, reset seeds, episodes and eval.csv rows as an ftlkit
run of that seed (eval_episodes episodes every eval_every steps, the policy's mode). The evaluation at step
s draws the player's latent samples from torch seeded with s. It writes results/parity/<run>/: eval.csv,
command.txt (train's command line), config.yaml (sheeprl's resolved configuration) and sessions.csv
(ftlkit's provenance columns: machine, threads, code, the training's wall time).

--isa avx2 runs train or evaluate as the published ftlkit studies trained: torch's kernels, oneDNN and MKL
limited to AVX2 (ftlkit.cpu.ISA_LIMITS, in a new process, as they are read when the libraries load; train's
command.txt then names them). compare sets the peer runs' evaluations beside the published ftlkit
baselines' (results/cpu-halfcheetah): each run's final and AUC as ftlkit's report computes them
(ftlkit.analysis, the final window of the study's report), the peer-minus-ftlkit differences with Welch's t
interval and the exact permutation test (unpaired: WHY_UNPAIRED), and the seeds whose final clears the
learning check's threshold; it refuses (exit 2) a peer run that is missing or has fewer evaluations.

--params and --set (ftlkit's profile and overrides) shrink a check: `--params smoke` trains a few hundred
steps. The task is halfcheetah: its episodes never end early, so the environment steps are exactly
action_repeat x sheeprl's policy steps.
"""

from __future__ import annotations

import argparse
import csv
import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from ftlkit.config import ACTOR_LAYERS, REWARD_LAYERS, VALUE_LAYERS, Config, make_config, parse_set  # noqa: E402
from ftlkit.envs.registry import TASKS  # noqa: E402
from ftlkit.errors import EXIT_CODES, exit_code, one_line  # noqa: E402

if TYPE_CHECKING:
    import pandas as pd

PROFILE = "cpu-halfcheetah"
TASK = "halfcheetah"
SHEEPRL_VERSION = "0.8.4"
CNN_KEY = "rgb"  # sheeprl's name of the image observation
OUTPUTS = Path("outputs/parity")  # sheeprl's logs and checkpoints, relative to the repository
LOG_VERSION = "version_0"  # sheeprl's log folder in its run folder: the first (train refuses a used run folder)
RESULTS = Path("results/parity")
SETTINGS_FILE = RESULTS / "settings.md"


def run_name(seed: int) -> str:
    return f"peer_{TASK}_s{seed}"


@dataclass(frozen=True)
class Setting:
    """One setting side by side: ftlkit's keys and values, sheeprl's overrides, and why they differ (or not)."""

    name: str
    ftlkit: str
    overrides: tuple[str, ...]
    note: str = ""


def settings(cfg: Config) -> list[Setting]:
    """Every sheeprl override of the peer's run, each beside the ftlkit setting it matches."""
    decisions = lambda env_steps: env_steps // cfg.action_repeat  # noqa: E731  sheeprl's policy steps
    ratio = cfg.train_steps / decisions(cfg.train_every)
    env_id = TASKS[TASK].env_id
    pre_gru = (
        "equal here"
        if cfg.hidden_size == cfg.deter_size
        else f"so {cfg.deter_size} units where ftlkit has {cfg.hidden_size}"
    )
    return [
        Setting(
            "environment",
            f"tasks [{TASK}], obs {cfg.obs}, image_size {cfg.image_size}",
            (
                "env=gym",
                f"env.id='{env_id}'",
                f"env.wrapper.id='ftlkit.envs:{env_id}'",
                f"+env.wrapper.image_size={cfg.image_size}",
                f"env.screen_size={cfg.image_size}",
                "env.grayscale=False",
                f"algo.cnn_keys.encoder=[{CNN_KEY}]",
                "algo.mlp_keys.encoder=[]",
            ),
            "the same gymnasium environment, ftlkit.envs.tasks.Task (64x64x3 uint8; sheeprl only moves the channels "
            "first)",
        ),
        Setting(
            "action repeat",
            f"action_repeat {cfg.action_repeat}",
            (f"+env.wrapper.action_repeat={cfg.action_repeat}", "env.action_repeat=1"),
            "the environment repeats, as in ftlkit (rewards summed, stopping at a termination); sheeprl's own "
            "repeat is off so that it is not applied twice: its policy steps are decisions",
        ),
        Setting(
            "time limit",
            f"time_limit {cfg.time_limit} environment steps",
            (f"+env.wrapper.time_limit={cfg.time_limit}", "env.max_episode_steps=null"),
            "the environment's own limit, a truncation; no TimeLimit wrapper",
        ),
        Setting(
            "environments",
            f"envs_per_task {cfg.envs_per_task}",
            (f"env.num_envs={cfg.envs_per_task}", "env.sync_env=True", "env.capture_video=False"),
            "one environment, stepped in the training process",
        ),
        Setting(
            "budget",
            f"steps {cfg.steps} environment steps",
            (f"algo.total_steps={decisions(cfg.steps)}",),
            "in decisions: environment steps / action repeat",
        ),
        Setting(
            "prefill",
            f"prefill {cfg.prefill} environment steps of uniform random actions",
            (f"algo.learning_starts={decisions(cfg.prefill)}",),
            "uniform random actions (envs.action_space.sample()) for as many decisions",
        ),
        Setting(
            "updates",
            f"train_steps {cfg.train_steps} every train_every {cfg.train_every} environment steps",
            (f"algo.replay_ratio={ratio:g}", "algo.per_rank_pretrain_steps=0"),
            f"{cfg.train_steps} updates per {cfg.train_every} environment steps in both, and the same count at "
            "every evaluation; ftlkit does them in a block after each round of whole episodes, sheeprl one "
            f"every {1 / ratio:g} decisions; no pretraining in either (ftlkit's first block follows the prefill)",
        ),
        Setting(
            "batch",
            f"batch_size {cfg.batch_size} x batch_length {cfg.batch_length}",
            (f"algo.per_rank_batch_size={cfg.batch_size}", f"algo.per_rank_sequence_length={cfg.batch_length}"),
            "ftlkit samples an episode, then a window in it (replay_sampling episode); sheeprl a window of the "
            "one environment's stream, which may cross an episode start (the state is reset there, is_first)",
        ),
        Setting(
            "replay",
            "every episode kept",
            (f"buffer.size={decisions(cfg.steps)}", "buffer.memmap=False", "buffer.checkpoint=False"),
            "every step kept in both",
        ),
        Setting(
            "deterministic state",
            f"deter_size {cfg.deter_size}",
            (f"algo.world_model.recurrent_model.recurrent_state_size={cfg.deter_size}",),
        ),
        Setting(
            "stochastic state", f"stoch_size {cfg.stoch_size}", (f"algo.world_model.stochastic_size={cfg.stoch_size}",)
        ),
        Setting(
            "RSSM hidden layers",
            f"hidden_size {cfg.hidden_size}",
            (
                f"algo.world_model.transition_model.hidden_size={cfg.hidden_size}",
                f"algo.world_model.representation_model.hidden_size={cfg.hidden_size}",
            ),
            f"sheeprl's layer before the GRU has recurrent_state_size units (no knob), {pre_gru}",
        ),
        Setting("units", f"units {cfg.units} (reward, value, actor)", (f"algo.dense_units={cfg.units}",)),
        Setting(
            "layers",
            f"reward {REWARD_LAYERS}, value {VALUE_LAYERS}, actor {ACTOR_LAYERS} hidden layers",
            (
                f"algo.world_model.reward_model.mlp_layers={REWARD_LAYERS}",
                f"algo.critic.mlp_layers={VALUE_LAYERS}",
                f"algo.mlp_layers={ACTOR_LAYERS}",
            ),
            "Dreamer v1's; algo.mlp_layers is the actor's (and the unused vector encoder's and decoder's)",
        ),
        Setting(
            "cnn depth",
            f"cnn_depth {cfg.cnn_depth}",
            (f"algo.world_model.encoder.cnn_channels_multiplier={cfg.cnn_depth}",),
            "encoder and decoder (the decoder takes the encoder's)",
        ),
        Setting(
            "imagination",
            f"horizon {cfg.horizon}, discount {cfg.discount}, return_lambda {cfg.return_lambda}",
            (
                f"algo.horizon={cfg.horizon}",
                f"algo.gamma={cfg.discount}",
                f"algo.lmbda={cfg.return_lambda}",
                "algo.world_model.use_continues=False",
            ),
            "no learned discount in either",
        ),
        Setting(
            "exploration",
            f"expl_noise {cfg.expl_noise}",
            (f"algo.actor.expl_amount={cfg.expl_noise}", "algo.actor.expl_decay=0", "algo.actor.expl_min=0"),
            "Gaussian action noise, clipped to [-1, 1]",
        ),
        Setting(
            "actor",
            f"init_std {cfg.init_std}, min_std {cfg.min_std}, mean_scale {cfg.mean_scale}",
            (f"algo.actor.init_std={cfg.init_std}", f"algo.actor.min_std={cfg.min_std}"),
            "sheeprl's tanh-Normal has mean_scale 5 fixed (no knob)" + ("" if cfg.mean_scale == 5 else ": differs"),
        ),
        Setting(
            "world-model loss",
            f"free_nats {cfg.free_nats}, kl_scale {cfg.kl_scale}, RSSM min std 0.1",
            (
                f"algo.world_model.kl_free_nats={cfg.free_nats}",
                f"algo.world_model.kl_regularizer={cfg.kl_scale}",
                "algo.world_model.min_std=0.1",
            ),
        ),
        Setting(
            "optimisers",
            f"model_lr {cfg.model_lr}, value_lr {cfg.value_lr}, actor_lr {cfg.actor_lr}, "
            f"adam_eps {cfg.adam_eps}, grad_clip {cfg.grad_clip}",
            (
                f"algo.world_model.optimizer.lr={cfg.model_lr}",
                f"algo.critic.optimizer.lr={cfg.value_lr}",
                f"algo.actor.optimizer.lr={cfg.actor_lr}",
                f"algo.world_model.optimizer.eps={cfg.adam_eps}",
                f"algo.critic.optimizer.eps={cfg.adam_eps}",
                f"algo.actor.optimizer.eps={cfg.adam_eps}",
                f"algo.world_model.clip_gradients={cfg.grad_clip}",
                f"algo.critic.clip_gradients={cfg.grad_clip}",
                f"algo.actor.clip_gradients={cfg.grad_clip}",
            ),
        ),
        Setting(
            "initialisation",
            f"init {cfg.init}",
            (),
            "sheeprl's is the same scheme (Keras': glorot uniform, zero biases; the GRU's recurrent kernel "
            "orthogonal), its own draws",
        ),
        Setting(
            "precision and threads",
            "precision float32 (this CPU), 1 thread a run",
            (
                "fabric.accelerator=cpu",
                "fabric.devices=1",
                "fabric.precision=32-true",
                "float32_matmul_precision=highest",
                "num_threads=1",
                "algo.compile.enabled=False",
            ),
        ),
        Setting(
            "seed",
            "seed (torch, numpy, every reset)",
            ("seed=SEED",),
            "each library seeds its own draws, so a peer seed is not ftlkit's same seed: only the evaluation's "
            "resets are ftlkit's (below); sheeprl's training resets go on from the first one's seed",
        ),
        Setting(
            "evaluation",
            f"eval_every {cfg.eval_every} environment steps, eval_episodes {cfg.eval_episodes}, "
            "the policy's mode, from step 0",
            (
                f"checkpoint.every={decisions(cfg.eval_every)}",
                "checkpoint.keep_last=null",
                "checkpoint.save_last=True",
                "algo.run_test=False",
            ),
            "scripts/peer.py evaluate runs ftlkit.training.train.evaluate on each checkpoint: ftlkit's resets, "
            "episodes and eval.csv. sheeprl's greedy player acts: the most likely of 100 samples of the "
            "tanh-Normal (Dreamer v1's SampleDist mode), where ftlkit's mode is tanh of the Normal's mean; "
            "both sample the posterior",
        ),
        Setting(
            "logs",
            "train.csv, eval.csv",
            (f"metric.log_every={decisions(cfg.eval_every)}", "metric.log_level=1"),
            "sheeprl's TensorBoard events stay in outputs/parity/",
        ),
    ]


def overrides(cfg: Config, seed: int, logs: Path) -> list[str]:
    """sheeprl's command-line overrides of the run: settings(cfg)'s, then where it writes."""
    where = [
        f"log_root={logs.parent.parent}",
        f"root_dir={logs.parent.name}",
        f"run_name={logs.name}",
        f"hydra.run.dir={logs}",
    ]
    return ["exp=dreamer_v1", *[o.replace("SEED", str(seed)) for s in settings(cfg) for o in s.overrides], *where]


def render_settings(cfg: Config) -> str:
    """results/parity/settings.md: each setting of the profile beside sheeprl's."""
    rows = [
        f"| {s.name} | {s.ftlkit} | {'<br>'.join(f'`{o}`' for o in s.overrides) or '(no knob)'} | {s.note} |"
        for s in settings(cfg)
    ]
    return "\n".join(
        [
            f"# The peer's settings beside ftlkit's `{cfg.profile}` profile",
            "",
            f"sheeprl {SHEEPRL_VERSION}'s `dreamer_v1` (`exp=dreamer_v1`) on `{TASKS[TASK].env_id}` from pixels, "
            f"against `params/{cfg.profile}.yaml`. Each row gives the profile's value and the command-line overrides "
            "that match it (`scripts/peer.py`; `SEED`: the run's seed), and, where they still differ, why. Written by "
            "`python scripts/peer.py settings` from the profile; tests/test_parity.py checks that it is current.",
            "",
            "| setting | ftlkit | sheeprl | note |",
            "|---|---|---|---|",
            *rows,
            "",
        ]
    )


def profile_config(params: str, sets: list[str], seed: int, steps: int | None) -> Config:
    """ftlkit's configuration of the run the peer matches: the profile, one task, the seed."""
    values = {"tasks": [TASK], "seed": seed, "threads": 1, "parallel": False, **parse_set(sets)}
    if steps is not None:
        values["steps"] = steps
    return make_config(params, values)


# ---------------------------------------------------------------- training


def train(cfg: Config, seed: int, logs: Path, results: Path) -> Path:
    """sheeprl's training run (its logs and checkpoints in `logs`), then evaluate; the run's published folder."""
    if logs.exists():
        raise SystemExit(one_line(f"{logs} holds a run already; evaluate it, or remove it to train again"))
    from ftlkit import cpu

    command = sheeprl_command(cfg, seed, logs)
    limit = cpu.isa_limit()  # its variables go before the command, as a shell sets them
    limits = [f"{key}={value}" for key, value in cpu.ISA_LIMITS[limit].items()] if limit else []
    results.mkdir(parents=True, exist_ok=True)
    (results / "command.txt").write_text(" ".join([*limits, *command]) + "\n")
    from ftlkit.training.provenance import code_version

    code = code_version()  # the checkout at the start: it may move on while the run trains
    started, t0 = datetime.now(UTC).isoformat(timespec="seconds"), time.perf_counter()
    run_sheeprl(command)
    write_session(results, started, cfg.steps, time.perf_counter() - t0, code)
    evaluate(cfg, seed, logs, results)
    return results


def sheeprl_command(cfg: Config, seed: int, logs: Path) -> list[str]:
    """sheeprl's command line of the run, as command.txt records it."""
    return ["python", "-m", "sheeprl", *overrides(cfg, seed, logs)]


def run_sheeprl(command: list[str], **kwargs) -> None:
    """sheeprl's command line run by this interpreter (.venv-peer's), one thread, ftlkit's ids importable."""
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    subprocess.run([sys.executable, *command[1:]], cwd=REPO, check=True, env=env, **kwargs)


def write_session(results: Path, started: str, steps: int, wall_s: float, code: str) -> None:
    """sessions.csv with ftlkit's provenance columns: the training process's machine and wall time."""
    import torch

    from ftlkit.training.provenance import SESSION_COLUMNS, cpu_model

    row = {
        "started": started,
        "host": platform.node(),
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "threads": 1,
        "device": "cpu",
        "precision": "float32",
        "torch": torch.__version__,
        "code": f"{code} sheeprl {SHEEPRL_VERSION}",
        "start_step": 0,
        "end_step": steps,
        "wall_s": round(wall_s, 1),
    }
    with open(results / "sessions.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=SESSION_COLUMNS)
        writer.writeheader()
        writer.writerow(row)


# ---------------------------------------------------------------- evaluation on ftlkit's protocol


class EvalRows:
    """The one part of a RunDir that ftlkit.training.train.evaluate writes to: eval.csv."""

    def __init__(self, path: Path):
        from ftlkit.training.run_files import EVAL_COLUMNS

        self.eval_file, self.columns = path, EVAL_COLUMNS
        with open(path, "w", newline="") as f:
            csv.writer(f).writerow(EVAL_COLUMNS)

    def append_rows(self, path: Path, rows: list[dict]) -> None:
        with open(path, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=self.columns).writerows(rows)


class PeerPolicy:
    """ftlkit's Policy over sheeprl's player: greedy actions for [n, H, W, 3] uint8 observations."""

    def __init__(self, player, fabric):
        self.player, self.fabric = player, fabric

    def reset(self, n: int) -> None:
        self.player.num_envs = n
        self.player.init_states()

    def act(self, obs, active):
        import torch
        from sheeprl.algos.dreamer_v2.utils import prepare_obs

        n = len(obs)
        torch_obs = prepare_obs(self.fabric, {CNN_KEY: obs.transpose(0, 3, 1, 2)}, cnn_keys=[CNN_KEY], num_envs=n)
        with torch.inference_mode():
            actions = self.player.get_actions(torch_obs, greedy=True)  # [[1, n, A]]
        return torch.cat(actions, -1).view(n, -1).cpu().numpy()


class PeerAgent:
    """What ftlkit.training.train.evaluate asks of an agent: its mode policy."""

    def __init__(self, player, fabric):
        self.player, self.fabric = player, fabric

    def policy(self, explore: bool, seed: int) -> PeerPolicy:
        assert not explore, "the peer is evaluated with its mode policy only"
        return PeerPolicy(self.player, self.fabric)


def checkpoints(logs: Path, cfg: Config) -> dict[int, Path]:
    """The run's checkpoints by environment step; every evaluation step of the schedule must have one."""
    folder = logs / LOG_VERSION / "checkpoint"
    found = {int(p.name.split("_")[1]) * cfg.action_repeat: p for p in folder.glob("ckpt_*_0.ckpt")}
    wanted = list(range(cfg.eval_every, cfg.steps + 1, cfg.eval_every))
    missing = [s for s in wanted if s not in found]
    if missing:
        raise SystemExit(one_line(f"{logs}: no checkpoint at environment steps {missing}; the run is not complete"))
    return {s: found[s] for s in wanted}


def evaluate(cfg: Config, seed: int, logs: Path, results: Path) -> Path:
    """ftlkit.training.train.evaluate on the initial player and on every checkpoint's; results/<run>/eval.csv."""
    import gymnasium as gym
    import torch
    from lightning import Fabric
    from omegaconf import OmegaConf
    from sheeprl.algos.dreamer_v1.agent import build_agent
    from sheeprl.utils.env import make_env
    from sheeprl.utils.utils import dotdict

    from ftlkit.training.collect import EnvPool
    from ftlkit.training.factory import task_specs
    from ftlkit.training.train import Counters
    from ftlkit.training.train import evaluate as ftlkit_evaluate

    torch.set_num_threads(1)
    config = logs / LOG_VERSION / "config.yaml"
    sheeprl_cfg = dotdict(OmegaConf.to_container(OmegaConf.load(config), resolve=True))
    steps = checkpoints(logs, cfg)
    fabric = Fabric(accelerator="cpu", devices=1, precision="32-true")
    env = make_env(sheeprl_cfg, sheeprl_cfg.seed, 0, None, "eval")()
    obs_space, action_space = env.observation_space, env.action_space
    env.close()
    assert isinstance(action_space, gym.spaces.Box)

    def player(state: dict | None):
        if state is None:  # the run's initialisation: sheeprl seeds everything, then builds the agent
            fabric.seed_everything(sheeprl_cfg.seed)
            return build_agent(fabric, action_space.shape, True, sheeprl_cfg, obs_space)[3]
        return build_agent(
            fabric, action_space.shape, True, sheeprl_cfg, obs_space, state["world_model"], state["actor"]
        )[3]

    results.mkdir(parents=True, exist_ok=True)
    (results / "config.yaml").write_text(config.read_text())
    rows, counters = EvalRows(results / "eval.csv"), Counters()
    with EnvPool(task_specs(cfg), parallel=False) as pool:
        for step in [0, *steps]:
            state = None if step == 0 else torch.load(steps[step], map_location="cpu", weights_only=False)
            agent = PeerAgent(player(state), fabric)
            torch.manual_seed(step)
            counters.step = step
            returns = ftlkit_evaluate(pool, agent, cfg, counters, rows)
            print(f"step {step}: mean return {returns[TASK]:.1f}", flush=True)
    return results / "eval.csv"


# ---------------------------------------------------------------- the comparison with ftlkit's baselines

BASELINES = Path("results/cpu-halfcheetah")  # the published study whose halfcheetah baselines the peer is set beside
SEEDS = (0, 1, 2)  # the peer's runs
COMPARE_CSV, COMPARE_FIGURE, COMPARE_TEXT = "compare.csv", "compare.png", "compare.txt"
PEER, FTLKIT = f"sheeprl {SHEEPRL_VERSION}", "ftlkit"  # compare.csv's libraries
METRIC_NAMES = {
    "final": "final (the mean evaluation return of the last {window:,.0f} environment steps)",
    "auc": "AUC (the trapezoid area under the evaluation curve over its span, in return units)",
}
WHY_UNPAIRED = (
    "unpaired: a peer seed shares only its evaluation resets with ftlkit's seed of the same number; "
    "each library draws its own initialisation, action noise, replay batches and training resets, so "
    "the {n} peer runs and the {m} baselines are two independent samples. The interval is Welch's t "
    "interval of the difference of the means (the two libraries' spreads need not be equal); the test "
    "is the exact permutation test over all {splits} splits of the {total} runs (no normality "
    "assumed; its least two-sided p is {floor:.3f})."
)


def report_window() -> float:
    """The final window of the baselines' study report (params/grid.yaml's report.final_window)."""
    from ftlkit.study import GRID, load_grid

    return float(load_grid(GRID, PROFILE)["report"]["final_window"])


def baseline_evals(root: Path) -> pd.DataFrame:
    """The study's from-scratch baselines of the task: one row per (run, step), the mean of its episodes."""
    from ftlkit.analysis import load_evals
    from ftlkit.errors import ConfigError

    evals = load_evals(root)
    evals = evals[(evals["kind"] == "baseline") & (evals["target"] == TASK)]
    if evals["run"].nunique() < 2:
        raise ConfigError(
            f"baselines: {root} holds {evals['run'].nunique()} complete {TASK} baseline(s); "
            "the comparison needs at least 2"
        )
    return evals


def peer_evals(root: Path, seeds: list[int], baselines: pd.DataFrame) -> pd.DataFrame:
    """Each peer run's eval.csv in the baselines' columns, each step the mean of its episodes; refused (ConfigError)
    where a run is missing or its evaluations are not the baselines' (fewer: the run is not complete)."""
    import pandas as pd

    from ftlkit.analysis.load import read_eval_csv
    from ftlkit.analysis.metrics import boundary_steps
    from ftlkit.errors import ConfigError

    schedule = baselines.groupby(boundary_steps(baselines))["episodes"].max()  # the baselines' evaluations
    template = baselines.drop_duplicates("run").iloc[0]
    frames = []
    for seed in seeds:
        path = root / run_name(seed) / "eval.csv"
        if not path.is_file():
            raise ConfigError(
                f"peers: {path} is missing; train the run first: .venv-peer/bin/python scripts/peer.py "
                f"train --seed {seed}"
            )
        episodes = read_eval_csv(path)
        per_step = episodes.groupby(["task", "step"], as_index=False).agg(
            **{"return": ("return", "mean"), "length": ("length", "mean"), "episodes": ("episode", "size")}
        )
        run = {
            **template.to_dict(),
            "run": str(root / run_name(seed)),
            "kind": "peer",
            "seed": seed,
            "profile": PEER,
            "source": None,
        }
        per_step = per_step.assign(**{k: v for k, v in run.items() if k not in per_step})
        found = per_step.groupby(boundary_steps(per_step))["episodes"].max()
        if not found.equals(schedule):
            what = "not complete" if len(found) < len(schedule) else "not on the baselines' schedule"
            raise ConfigError(
                f"peers: {path}: {len(found)} evaluations (steps {_steps(found)}), where the ftlkit "
                f"baselines have {len(schedule)} (steps {_steps(schedule)}) of "
                f"{schedule.iloc[0]} episodes each: the run is {what}; evaluate it again "
                f"(.venv-peer/bin/python scripts/peer.py evaluate --seed {seed}) or train it anew"
            )
        frames.append(per_step)
    return pd.concat(frames, ignore_index=True)[list(baselines.columns)]


def _steps(per_step: pd.Series) -> str:
    steps = per_step.index
    return f"{steps[0]:g} to {steps[-1]:g}" if len(steps) > 1 else f"{steps[0]:g}"


def per_run(evals: pd.DataFrame, window: float, threshold: float) -> pd.DataFrame:
    """compare.csv: per run its library, seed, evaluations, final (ftlkit's report's, in its window), AUC, and
    whether its final clears the learning threshold."""
    from ftlkit.analysis import area_under_curve, final_performance

    keys = ["run", "task"]
    metrics = final_performance(evals, window).merge(area_under_curve(evals)[keys + ["auc"]], on=keys)
    counts = evals.groupby("run")["step"].agg(evaluations="size", last_step="max")
    table = metrics.merge(counts, left_on="run", right_index=True)
    return table.assign(
        library=[PEER if kind == "peer" else FTLKIT for kind in table["kind"]],
        run=[Path(run).name for run in table["run"]],
        learned=table["final"] >= threshold,
    )[["library", "run", "seed", "task", "evaluations", "last_step", "final", "auc", "learned"]]


def differences(table: pd.DataFrame, window: float, threshold: float) -> list[str]:
    """The peer-minus-ftlkit difference of each metric with its Welch t interval and exact permutation p, the
    seeds that clear the threshold, and why the comparison is unpaired."""
    import math

    from ftlkit.analysis import CI, permutation_floor, permutation_p, welch_interval
    from ftlkit.analysis.tables import format_number

    peer, ftlkit = (table[table["library"] == side] for side in (PEER, FTLKIT))
    n, m = len(peer), len(ftlkit)
    fmt = lambda value: format_number(value, 0, commas=False)  # noqa: E731
    lines = [
        f"{TASK} from pixels, {int(table['last_step'].max()):,} environment steps: {PEER}'s Dreamer v1 "
        f"(seeds {' '.join(map(str, peer['seed']))}) against ftlkit's baselines (seeds "
        f"{' '.join(map(str, ftlkit['seed']))}); peer - ftlkit:"
    ]
    for metric, name in METRIC_NAMES.items():
        x, y = peer[metric].to_numpy(float), ftlkit[metric].to_numpy(float)
        low, high = welch_interval(x, y)
        lines.append(
            f"  {name.format(window=window)}: peer {fmt(x.mean())} ± {fmt(x.std(ddof=1))}, ftlkit "
            f"{fmt(y.mean())} ± {fmt(y.std(ddof=1))} (mean ± sd); difference {fmt(x.mean() - y.mean())}, "
            f"{CI:.0%} Welch t interval [{fmt(low)}, {fmt(high)}], exact permutation p "
            f"{float(permutation_p(x, y)):.3f}"
        )
    lines.append(
        f"  learning threshold {fmt(threshold)} (docs/evidence.md) cleared by the final: ftlkit "
        f"{int(ftlkit['learned'].sum())} of {m} seeds, peer {int(peer['learned'].sum())} of {n}"
    )
    lines.append(
        "  " + WHY_UNPAIRED.format(n=n, m=m, splits=math.comb(n + m, n), total=n + m, floor=permutation_floor(n, m))
    )
    return lines


def plot_compare(evals: pd.DataFrame, threshold: float):
    """The peer's curves beside ftlkit's baselines: each seed's thin line, each library's mean bold, the threshold."""
    import matplotlib.pyplot as plt

    from ftlkit.analysis.plots import CURVES_WIDTH, PANEL_HEIGHT, TASK_TITLES, steps_axis

    fig, ax = plt.subplots(figsize=(CURVES_WIDTH / 2, PANEL_HEIGHT))
    for kind, label, color in (("baseline", FTLKIT, "tab:green"), ("peer", PEER, "tab:purple")):
        runs = evals[evals["kind"] == kind]
        for _, curve in runs.groupby("run"):
            ax.plot(curve["step"], curve["return"], color=color, linewidth=1, alpha=0.6)
        mean = runs.groupby("step")["return"].mean()
        ax.plot(
            mean.index,
            mean.to_numpy(),
            "o-",
            color=color,
            linewidth=2.2,
            markersize=3,
            label=f"{label}: mean of {runs['run'].nunique()} seeds (thin: each seed)",
        )
    ax.axhline(threshold, color="grey", linestyle="--", linewidth=1, label=f"learning threshold ({threshold:.0f})")
    ax.set_title(f"{TASK_TITLES[TASK]} from pixels: Dreamer v1 of {PEER} and of ftlkit")
    ax.set_xlabel("environment steps")
    steps_axis(ax.xaxis)
    ax.set_ylabel("evaluation return (mean of each evaluation's episodes)")
    ax.legend(fontsize="small")
    fig.tight_layout()
    return fig


def compare(
    peers: Path,
    seeds: list[int],
    baselines: Path,
    out: Path,
    window: float | None = None,
    threshold: float | None = None,
) -> list[str]:
    """out/compare.csv, out/compare.png and out/compare.txt (the comparison's lines, returned too) from the peer
    runs peers/<run> and the baselines below `baselines`. window: the final window (default the baselines'
    report's); threshold: the learning threshold (default the published learning check's,
    ftlkit.investigations.evidence)."""
    import pandas as pd

    from ftlkit.analysis import FIGURE_DPI
    from ftlkit.investigations.evidence import published_threshold

    window = report_window() if window is None else window
    threshold = published_threshold(TASK) if threshold is None else threshold
    ftlkit = baseline_evals(baselines)
    evals = pd.concat([ftlkit, peer_evals(peers, seeds, ftlkit)], ignore_index=True)
    table = per_run(evals, window, threshold)
    out.mkdir(parents=True, exist_ok=True)
    table.to_csv(out / COMPARE_CSV, index=False)
    plot_compare(evals, threshold).savefig(out / COMPARE_FIGURE, dpi=FIGURE_DPI)
    lines = differences(table, window, threshold)
    (out / COMPARE_TEXT).write_text("\n".join(lines) + "\n")
    return lines


# ---------------------------------------------------------------- update time, back to back

UPDATE_TIME_FILE = RESULTS / "update_time.csv"
FTLKIT_TIMING = """
import json, sys
from ftlkit import cpu
from ftlkit.config import make_config
from ftlkit.investigations.bench import update_timing
cfg = make_config(sys.argv[1], {"tasks": [sys.argv[2]], "threads": 1, "parallel": False})
cpu.configure(cfg.threads, cfg.malloc_keep)  # as a training process sets itself
print(json.dumps(update_timing(cfg, repeats=int(sys.argv[3]))["update_s_all"]))
"""


def ftlkit_update_times(repeats: int) -> list[float]:
    """ftlkit's update at the profile's sizes, one thread (ftlkit.investigations.bench.update_timing), in ftlkit's
    own environment .venv: the seconds of each timed update after the warm-up."""
    import json

    out = subprocess.run(
        [str(REPO / ".venv" / "bin" / "python"), "-c", FTLKIT_TIMING, PROFILE, TASK, str(repeats)],
        cwd=REPO,
        check=True,
        capture_output=True,
        text=True,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def peer_update_time(cfg: Config, updates: int) -> tuple[float, int]:
    """sheeprl's seconds an update and the updates timed: a training run of the prefill and `updates` updates
    (seed 0, logs in a temporary folder) that logs once, at its end, so its one Time/sps_train is all its
    updates over its Time/train_time."""
    import math
    import tempfile

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    blocks = math.ceil(updates / cfg.train_steps)
    steps = cfg.prefill + blocks * cfg.train_every
    run_cfg = profile_config(cfg.profile, [f"eval_every={steps}"], 0, steps)  # one log, at the end
    with tempfile.TemporaryDirectory(prefix="peer-update-time-") as folder:
        logs = Path(folder) / "parity" / "sheeprl"
        run_sheeprl(sheeprl_command(run_cfg, 0, logs), capture_output=True)
        events = EventAccumulator(str(logs / LOG_VERSION))
        events.Reload()
        (rate,) = [e.value for e in events.Scalars("Time/sps_train")]
    return 1 / rate, blocks * cfg.train_steps


def update_time(cfg: Config, updates: int, repeats: int) -> list[str]:
    """ftlkit's update, then sheeprl's, then ftlkit's again, on this machine one after the other; the ratio of
    sheeprl's seconds per update to ftlkit's (the two ftlkit medians' mean); results/parity/update_time.csv."""
    import statistics

    from ftlkit import cpu
    from ftlkit.training.provenance import cpu_model

    before = ftlkit_update_times(repeats)
    peer_s, peer_n = peer_update_time(cfg, updates)
    after = ftlkit_update_times(repeats)
    ftlkit_s = (statistics.median(before) + statistics.median(after)) / 2
    machine = f"{cpu_model()}, 1 thread, float32, isa {cpu.isa_limit() or 'native'}"
    rows = [
        ("ftlkit (before)", statistics.median(before), len(before)),
        (f"sheeprl {SHEEPRL_VERSION}", peer_s, peer_n),
        ("ftlkit (after)", statistics.median(after), len(after)),
    ]
    with open(REPO / UPDATE_TIME_FILE, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["library", "seconds_per_update", "updates", "profile", "machine"])
        writer.writerows([(name, round(sec, 4), n, PROFILE, machine) for name, sec, n in rows])
    return [
        *(f"{name}: {sec:.3f} s an update ({n} updates)" for name, sec, n in rows),
        f"sheeprl / ftlkit: {peer_s / ftlkit_s:.2f} ({machine})",
    ]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name in ("train", "evaluate"):
        p = sub.add_parser(name)
        p.add_argument("--seed", type=int, required=True)
        p.add_argument("--steps", type=int, default=None, help="environment steps (default: the profile's)")
        p.add_argument("--params", default=PROFILE, help=f"ftlkit profile the peer matches (default {PROFILE})")
        p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a profile key")
        p.add_argument("--results", type=Path, default=None, help="published folder (default results/parity/<run>)")
        p.add_argument(
            "--logs", type=Path, default=None, help="sheeprl's folder (default outputs/parity/<run>/sheeprl)"
        )
        p.add_argument(
            "--isa",
            choices=("avx2",),
            default=None,
            help="run as the published ftlkit studies trained: torch's kernels, oneDNN and MKL limited to "
            "AVX2 (ftlkit.cpu.ISA_LIMITS)",
        )
    p = sub.add_parser("update-time", help=f"{UPDATE_TIME_FILE}: ftlkit's and sheeprl's update, back to back")
    p.add_argument("--updates", type=int, default=100, help="sheeprl's timed updates after its prefill (default 100)")
    p.add_argument("--repeats", type=int, default=20, help="ftlkit's timed updates, each time (default 20)")
    p.add_argument("--isa", choices=("avx2",), default=None, help="as train's --isa")
    sub.add_parser("settings", help=f"rewrite {SETTINGS_FILE}")
    p = sub.add_parser(
        "compare", help=f"{COMPARE_CSV}, {COMPARE_FIGURE}, {COMPARE_TEXT}: the peer runs beside ftlkit's baselines"
    )
    p.add_argument("--peers", type=Path, default=REPO / RESULTS, help=f"the peer runs' folder (default {RESULTS})")
    p.add_argument("--seeds", type=int, nargs="+", default=list(SEEDS), help="the peer runs' seeds (default 0 1 2)")
    p.add_argument(
        "--baselines", type=Path, default=REPO / BASELINES, help=f"the baselines' study (default {BASELINES})"
    )
    p.add_argument(
        "--out", type=Path, default=REPO / RESULTS, help=f"where the table and figure go (default {RESULTS})"
    )
    args = parser.parse_args(argv)
    if args.command == "settings":
        (REPO / SETTINGS_FILE).write_text(render_settings(make_config(PROFILE, {"tasks": [TASK]})))
        print(SETTINGS_FILE)
        return
    if args.command == "compare":
        sys.exit(compare_command(args))
    if args.isa:
        from ftlkit import cpu

        if cpu.isa_limit() != args.isa:
            sys.exit(
                cpu.run_limited(
                    args.isa, [sys.executable, str(Path(__file__).resolve()), *(sys.argv[1:] if argv is None else argv)]
                )
            )
    if args.command == "update-time":
        print("\n".join(update_time(profile_config(PROFILE, [], 0, None), args.updates, args.repeats)))
        print(UPDATE_TIME_FILE)
        return
    cfg = profile_config(args.params, args.set, args.seed, args.steps)
    results = args.results or RESULTS / run_name(args.seed)
    logs = args.logs or OUTPUTS / run_name(args.seed) / "sheeprl"
    os.chdir(REPO)
    if args.command == "train":
        train(cfg, args.seed, logs, results)
    else:
        evaluate(cfg, args.seed, logs, results)
    print(results / "eval.csv")


def compare_command(args: argparse.Namespace) -> int:
    """compare's exit status: 0, or bad input (a missing or incomplete run) as one line with ftlkit's exit code."""
    try:
        lines = compare(args.peers, args.seeds, args.baselines, args.out)
    except tuple(EXIT_CODES) as err:
        print(one_line(err), file=sys.stderr)
        return exit_code(err)
    print("\n".join([*lines, *(str(args.out / name) for name in (COMPARE_CSV, COMPARE_FIGURE, COMPARE_TEXT))]))
    return 0


if __name__ == "__main__":
    main()
