"""The source gate (a grid's `source_gate`): a source counts as learned only if one of its tasks'
evaluations over the last part of its budget average above a threshold; the transfers drawing from a
source that falls short are blocked. And what each task of a multi-task source got of its data.

    source_gate: {task: halfcheetah, above: -267, last: 0.1}
        the mean return of the source's halfcheetah evaluations at steps >= (1 - 0.1) x its budget
        must exceed -267 (results/evidence/verdict.csv: the learning check's threshold)
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pandas as pd

from ftlkit.errors import ConfigError
from ftlkit.study.spec import is_number
from ftlkit.training.run_files import EVAL_FILE, read_params

GATE_KEYS = ("task", "above", "last")
DEFAULT_LAST = 0.1  # the last tenth of the source's budget


def check_gate(gate: Any, source_sets: list[list[str]], where: str) -> dict[str, Any] | None:
    """A grid's source_gate checked: its task in every source set, `above` a number, `last` in (0, 1]."""
    if gate is None:
        return None
    if not isinstance(gate, Mapping) or set(gate) - set(GATE_KEYS) or not {"task", "above"} <= set(gate):
        raise ConfigError(
            f"{where}: source_gate must be a mapping with task, above and optionally last "
            f"(e.g. {{task: halfcheetah, above: -267, last: 0.1}}); got {gate!r}"
        )
    gate = {"last": DEFAULT_LAST, **gate}
    lacking = [sorted(tasks) for tasks in source_sets if gate["task"] not in tasks]
    if lacking:
        raise ConfigError(f"{where}: source_gate.task '{gate['task']}' is not a task of the source set(s) {lacking}")
    if not is_number(gate["above"]):
        raise ConfigError(f"{where}: source_gate.above must be a number (a return); got {gate['above']!r}")
    if not (is_number(gate["last"]) and 0 < gate["last"] <= 1):
        raise ConfigError(f"{where}: source_gate.last must be a fraction of the budget in (0, 1]; got {gate['last']!r}")
    return dict(gate)


def gate_mean(evals: pd.DataFrame, gate: Mapping[str, Any], budget: int) -> float:
    """The mean return of the gate task's evaluations (eval.csv rows) at steps >= (1 - last) x budget."""
    rows = evals[(evals["task"] == gate["task"]) & (evals["step"] >= (1 - gate["last"]) * budget)]
    if rows.empty:
        raise ConfigError(f"source_gate: no {gate['task']} evaluation in the last {gate['last']:g} of {budget} steps")
    return float(rows["return"].mean())


def gate_failure(folder: Path, gate: Mapping[str, Any], budget: int) -> str | None:
    """Why the source in `folder` fails its gate, or None where it passes."""
    mean = gate_mean(pd.read_csv(folder / EVAL_FILE), gate, budget)
    if mean > gate["above"]:
        return None
    return (
        f"source {folder.name} has not learned: its {gate['task']} evaluations over the last "
        f"{gate['last']:g} of its budget average {mean:.1f}, not above the gate's {gate['above']:g} "
        f"(the grid's source_gate)"
    )


def task_balance(folder: str | Path) -> pd.DataFrame:
    """What each task of a run got of its data, from its replay's episode names (index-task-decisions.npz):
    episodes, environment steps, and the share of the updates' sampled steps. Each window of a batch
    holds batch_length steps of its episode (fewer in an episode that is shorter), and the episode is
    drawn by replay_sampling: 'episode' uniformly, so a task's share of what the updates see is its
    episodes times their mean window, not its share of the environment steps; 'step' in proportion to
    its windows (ftlkit.training.replay); 'task' a task uniformly first."""
    folder = Path(folder)
    names = sorted((folder / "episodes").glob("*.npz"))
    if not names:
        raise ConfigError(f"run: {folder} has no episodes/ (task_balance reads a run folder before it is published)")
    params = read_params(folder)
    sampling, length = params.get("replay_sampling"), params["batch_length"]
    episodes = pd.DataFrame([name.stem.split("-")[1:] for name in names], columns=["task", "decisions"])
    episodes["decisions"] = episodes["decisions"].astype(int)
    episodes["window"] = (episodes["decisions"] + 1).clip(upper=length)  # a window's steps: decisions + the reset
    draws = {
        "episode": lambda: 1.0,  # how often each episode is drawn, up to a constant
        "step": lambda: (episodes["decisions"] - length + 2).clip(lower=1),
        "task": lambda: 1.0 / episodes.groupby("task")["task"].transform("size"),
    }
    if sampling not in draws:
        raise ConfigError(f"run: {folder} samples its replay by {sampling!r}; allowed: {', '.join(draws)}")
    episodes["sampled"] = episodes["window"] * draws[sampling]()
    table = episodes.groupby("task").agg(
        episodes=("decisions", "size"), decisions=("decisions", "sum"), sampled=("sampled", "sum")
    )
    table["env_steps"] = table["decisions"] * params["action_repeat"]
    table["step_share"] = table["env_steps"] / table["env_steps"].sum()
    table["sampled_share"] = table["sampled"] / table["sampled"].sum()
    return table[["episodes", "env_steps", "step_share", "sampled_share"]].reset_index()


def task_losses(folder: str | Path, batches: int = 20, seed: int = 0) -> pd.DataFrame:
    """Why a multi-task source may fall short on one task: its world model's terms (image_ll,
    reward_ll, kl), the imagined return and the policy's statistics at the real states, computed per
    task on `batches` replay batches of that task's episodes alone (the run's batch shape), with its
    final weights; and each task's rewards per decision (mean and std), the scale that the shared
    reward and value heads must fit. Reads the run's replay and checkpoint: a local run folder.
    `seed` draws the batches and the imagination's noise, so a call repeats its table."""
    import numpy as np
    import torch

    from ftlkit.model.dreamer import METRICS
    from ftlkit.training.factory import build_agent
    from ftlkit.training.replay import Replay, load_episode
    from ftlkit.training.run_dir import RunDir

    run = RunDir(folder)
    cfg = run.config()
    agent = build_agent(cfg)
    agent.load_state_dict(run.agent_weights())
    episodes = [load_episode(path) for path in sorted(run.episodes_dir.glob("*.npz"))]  # read only
    rows = []
    for task in cfg.tasks:
        one = Replay.of([ep for ep in episodes if ep.task == task])
        rng = np.random.default_rng(seed)
        torch.manual_seed(seed)  # the imagination's noise: the same table on every call
        metrics = []
        with torch.no_grad():
            for _ in range(batches):
                batch = agent.to_batch(one.sample(cfg.batch_size, cfg.batch_length, rng, cfg.replay_sampling))
                _, post, terms = agent.world_model_loss(batch)
                with torch.enable_grad():  # the imagination's ops as in training; nothing is stepped
                    _, _, returns, weights, stats = agent.imagination_loss(post, batch.mask)
                metrics.append(
                    [
                        *(t.item() for t in terms[:3]),
                        (returns * weights).sum().item() / weights.sum().item(),
                        *stats.tolist(),
                    ]
                )
        names = ["image_ll", "reward_ll", "kl", "imagined_return", *METRICS[-3:]]
        rewards = np.concatenate([ep.reward[1:] for ep in one.episodes])
        rows.append(
            {
                "task": task,
                **dict(zip(names, np.mean(metrics, axis=0))),
                "reward_mean": float(rewards.mean()),
                "reward_std": float(rewards.std()),
            }
        )
    return pd.DataFrame(rows)
