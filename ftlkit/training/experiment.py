"""The two kinds of run as single calls, shared by the command line and the notebooks.

Both check every input (config keys and values, the source run once, the transfer plan's fit)
before any environment is built or anything is written into a run folder. A transfer goes one
way: the command line or notebooks/02_transfer.ipynb -> transfer_run (omega's default; config
validation checks it) -> ftlkit.training.train.train with the source's weights -> ftlkit.transfer.fractional.apply_plan
on the run's own fresh agent, W_T = W_T + omega * W_S, once (a resumed run restores its checkpoint).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from torch import Tensor

from ftlkit import paper
from ftlkit.config import MODEL_KEYS, Config, run_config
from ftlkit.errors import ConfigError
from ftlkit.training import memory
from ftlkit.training.factory import FINAL_EVAL_SEED, Stream, build_agent, seed_for, task_specs
from ftlkit.training.run_dir import RunDir
from ftlkit.training.run_files import FINAL_EVAL_COLUMNS, check_manifest, has_manifest, read_params
from ftlkit.training.train import train
from ftlkit.transfer.plans import DEFAULT_PLAN


def train_run(
    out: str | Path,
    profile: str | Path = "smoke",
    tasks: list[str] | str | None = None,
    seed: int | None = None,
    overrides: dict[str, Any] | None = None,
    progress: bool = True,
) -> RunDir:
    """A source (several tasks) or from-scratch baseline (one task) run into folder `out`."""
    cfg = run_config(profile, tasks, seed, overrides)
    if cfg.source is not None:
        raise ConfigError("source: use transfer_run (python -m ftlkit transfer) for a transfer run")
    memory.check_fits(cfg)
    return train(cfg, str(out), progress=progress)


def transfer_run(
    out: str | Path,
    source: str | Path,
    target: str,
    omega: float | None = paper.HEADLINE_OMEGA,
    plan: str = DEFAULT_PLAN,
    profile: str | Path | None = None,
    seed: int | None = None,
    overrides: dict[str, Any] | None = None,
    progress: bool = True,
    allow_single_source: bool = False,
) -> RunDir:
    """A target run on `target`, initialised from the finished source run by the transfer plan.

    profile None: the source run's profile (its schedule and budget defaults) with the source's
    model sizes; a source trained from a custom YAML needs `profile` given. The source must be a
    multi-task source run; allow_single_source=True accepts any finished run (single-source transfer).
    """
    source = Path(source)
    source_params = finished_source(source)
    inherited: dict[str, Any] = {}
    if profile is None:
        profile = source_params.get("profile", "paper")
        inherited = {k: source_params[k] for k in MODEL_KEYS}
    # omega goes to the plans that take it (the default serves every plan); run_config validates it
    cfg = run_config(profile, [target], seed, {**inherited, **(overrides or {})}, source.resolve(), plan, omega)
    check_source(source, source_params, cfg, allow_single_source)
    memory.check_fits(cfg)
    return train(cfg, str(out), source_state(source), source_params["tasks"], progress, source_params["kind"])


def finished_source(source: str | Path) -> dict:
    """The params of the source run, after checking it is a finished run with weights to transfer and,
    published, that its files match its manifest."""
    run = RunDir(source)
    if has_manifest(run.path):
        check_manifest(run.path)
    if not run.params_file.exists() or not (run.checkpoint_file.exists() or run.weights_file.exists()):
        raise ConfigError(
            f"source: {source} is not a run folder (it needs params.yaml and checkpoint.pt, "
            f"or a published source's weights.pt)"
        )
    if not run.complete:
        raise ConfigError(f"source: the run {source} has not finished (no 'done' marker); finish or resume it first")
    return read_params(source)


def check_source(source: str | Path, params: dict, cfg: Config, allow_single_source: bool = False) -> None:
    """Refuse a source (its params: finished_source) that is not a multi-task source run (any run with
    allow_single_source) or whose model sizes differ from cfg's."""
    kind = params["kind"]
    if kind != "source" and not allow_single_source:
        raise ConfigError(
            f"source: {source} is a {kind} run of the single task {', '.join(params['tasks'])}, "
            f"not a multi-task source run; to transfer from it on purpose (single-source transfer), "
            f"pass --allow-single-source (transfer_run(..., allow_single_source=True))"
        )
    differ = [
        f"{k}: source {params.get(k)!r}, target {getattr(cfg, k)!r}"
        for k in MODEL_KEYS
        if params.get(k) != getattr(cfg, k)
    ]
    if differ:
        raise ConfigError(
            "source: the source's model sizes differ from the target's params "
            f"({'; '.join(differ)}); use the source's profile"
        )


def source_state(source: str | Path) -> dict[str, Tensor]:
    """Only the agent's weights of the source checkpoint (never its optimisers, counters or RNG), or of a
    published source's weights.pt, verified and finite (RunDir.agent_weights)."""
    return RunDir(source).agent_weights()


def check_evaluable(run_dir: str | Path, episodes: int) -> RunDir:
    """The run folder, if it has weights to evaluate (a checkpoint, or a published source's weights.pt)
    and episodes is positive, else a ConfigError; a published run's files are checked against its manifest
    first, and the weights are verified and finite (RunDir.agent_weights)."""
    run = RunDir(run_dir)
    if has_manifest(run.path):
        check_manifest(run.path)
    if not (run.has_checkpoint or run.weights_file.exists()):
        raise ConfigError(f"run: {run_dir} has no checkpoint.pt (nor a published source's weights.pt) to evaluate")
    if episodes <= 0:
        raise ConfigError(f"episodes: must be a positive integer; got {episodes}")
    run.agent_weights()
    return run


def evaluate_run(run_dir: str | Path, episodes: int = 10, seed: int = FINAL_EVAL_SEED) -> list[dict[str, Any]]:
    """A run's checkpointed policy (its mode, as in evaluation) against a uniform random policy:
    `episodes` episodes of each of the run's tasks each, on the same reset seeds."""
    import torch

    from ftlkit.training.collect import EnvPool, Policy, RandomPolicy, run_episodes

    run = check_evaluable(run_dir, episodes)
    cfg = run.config()
    torch.manual_seed(seed)
    agent = build_agent(cfg)
    agent.load_state_dict(run.agent_weights())
    rows = []
    with EnvPool(task_specs(cfg), parallel=cfg.parallel) as pool:
        policies: dict[str, Policy] = {
            "dreamer": agent.policy(explore=False, seed=seed),
            "random": RandomPolicy(agent.action_size, seed),
        }
        for name, policy in policies.items():
            for k in range(episodes):
                seeds = [seed_for(seed, Stream.FINAL_EVAL, k, i) for i in range(len(pool))]
                for episode in run_episodes(pool, policy, seeds):
                    rows.append(dict(zip(FINAL_EVAL_COLUMNS, (episode.task, name, k, episode.ret))))
    return rows
