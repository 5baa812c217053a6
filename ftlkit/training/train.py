"""The training loop, as in the paper's algorithm: evaluate the initial agent, prefill; then
repeatedly train (world model, imagination, actor and value), collect with exploration,
evaluate at every eval_every boundary and checkpoint.

One function serves the from-scratch baseline, the multi-task source and (given the source's
weights) the transfer target, whose fresh agent ftlkit.transfer.fractional.apply_plan initialises from
them. Rerunning it on the same folder resumes from the last checkpoint; the prefill and the
transfer happen once, before the first checkpoint.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor
from tqdm.auto import tqdm  # widget bars in JupyterLab, text bars in a terminal

from ftlkit import cpu
from ftlkit.config import Config
from ftlkit.envs.registry import action_dim
from ftlkit.errors import NonFiniteError
from ftlkit.model.dreamer import METRICS, Dreamer, resolve_device
from ftlkit.training.board import Board
from ftlkit.training.collect import EnvPool, Policy, RandomPolicy, run_episodes
from ftlkit.training.episode import Episode
from ftlkit.training.factory import Stream, seed_for, seeded_agent, task_specs
from ftlkit.training.prefetch import Prefetcher
from ftlkit.training.provenance import Session
from ftlkit.training.replay import Replay
from ftlkit.training.run_dir import RunDir
from ftlkit.training.run_files import EVAL_COLUMNS, TENSORBOARD_DIR, resolved_params
from ftlkit.transfer import fractional


@dataclass
class Counters:
    step: int = 0  # environment steps, all tasks together
    updates: int = 0
    episodes: int = 0  # training episodes collected (prefill included)
    eval_rounds: int = 0
    evals: int = 0  # index of the last eval_every boundary evaluated
    prefill_end: int = 0  # environment steps when the prefill ended (round_updates: ratio counts from it)


def train(
    cfg: Config,
    out: str,
    source_weights: dict[str, Tensor] | None = None,
    source_tasks: list[str] | None = None,
    progress: bool = True,
    source_kind: str | None = None,
) -> RunDir:
    """Train a run to its budget in folder `out`, resuming it if it has a checkpoint.

    A transfer (source_weights: the source's, ftlkit.transfer.fractional.source_state) applies cfg.plan to the
    fresh agent of a run without a checkpoint before anything is written (a plan that does not fit
    raises then), and writes its audit once the folder is started; a resumed transfer restores its
    own checkpoint instead. The process is the folder's one writer meanwhile (RunDir.writer): a
    second one is refused."""
    run = RunDir(out)
    params = resolved_params(cfg, source_tasks, source_kind)
    run.check_compatible(params)
    if run.complete:
        print(f"{run.path}: complete ({cfg.steps} environment steps); nothing to do.")
        return run
    cpu.configure(cfg.threads, cfg.malloc_keep, resolve_device(cfg.device))
    agent = seeded_agent(cfg)
    audit = None
    if source_weights is not None and not run.has_checkpoint:
        audit = fractional.apply_plan(agent, cfg, source_weights)
    with run.writer():
        return _train_locked(cfg, run, params, agent, audit, progress)


def _train_locked(
    cfg: Config, run: RunDir, params: dict, agent: Dreamer, audit: fractional.Audit | None, progress: bool
) -> RunDir:
    """train's work, with the run folder's lock held."""
    run.check_compatible(params)  # again: another writer may have started the folder meanwhile
    if run.complete:
        return run
    rng = np.random.default_rng(seed_for(cfg.seed, Stream.REPLAY))
    replay = Replay(run.episodes_dir)
    run.start(params)
    if run.has_checkpoint:
        counters = restore(run, agent, replay, rng)
    else:
        counters = Counters()
        replay.restore([])
        run.truncate_logs(-1, -1)
        if audit is not None:
            run.write_audit(audit)
    session = Session(run, agent.device, agent.dtype, counters.step)

    started = time.perf_counter()
    with (
        Board(run.path / TENSORBOARD_DIR, counters.step, params) as board,
        EnvPool(task_specs(cfg), parallel=cfg.parallel) as pool,
        tqdm(
            total=cfg.steps,
            initial=min(counters.step, cfg.steps),
            unit="step",
            desc=run.path.name,
            disable=not progress,
            dynamic_ncols=True,
        ) as bar,
    ):
        if counters.step == 0:
            returns = evaluate(pool, agent, cfg, counters, run)  # before any update: the initial (or transferred) agent
            board.evaluation(counters.step, returns)
            prefill: Policy = RandomPolicy(agent.action_size, seed_for(cfg.seed, Stream.EXPLORE, 0))
            collect(pool, prefill, prefill_steps(cfg), replay, counters, cfg, bar)
            counters.prefill_end = counters.step
            checkpoint(run, agent, replay, rng, counters)
            session.update(counters.step)

        while counters.step < cfg.steps:
            row = train_agent(agent, replay, rng, cfg, counters, run, started)
            policy = agent.policy(explore=True, seed=seed_for(cfg.seed, Stream.EXPLORE, counters.episodes))
            episodes = collect(pool, policy, steps_per_round(cfg), replay, counters, cfg, bar)
            row.update(episode_statistics(episodes))
            run.append_rows(run.train_file, [row])
            board.round(row)
            if counters.step // cfg.eval_every > counters.evals or counters.step >= cfg.steps:
                returns = evaluate(pool, agent, cfg, counters, run)
                board.evaluation(counters.step, returns)
                bar.set_postfix({t: f"{r:.1f}" for t, r in returns.items()})
                checkpoint(run, agent, replay, rng, counters)
                session.update(counters.step)
    run.mark_done()
    return run


def collect(
    pool: EnvPool, policy, min_steps: int, replay: Replay, counters: Counters, cfg: Config, bar
) -> list[Episode]:
    """One episode in every environment, repeated until at least min_steps environment steps; the episodes."""
    gathered, episodes = 0, []
    while True:
        seeds = [seed_for(cfg.seed, Stream.COLLECT_RESET, counters.episodes + i) for i in range(len(pool))]
        for episode in run_episodes(pool, policy, seeds):
            replay.add(episode)
            episodes.append(episode)
            counters.episodes += 1
            counters.step += episode.env_steps
            gathered += episode.env_steps
            bar.update(min(episode.env_steps, bar.total - bar.n))  # the last episode may end past the budget
        if gathered >= min_steps:
            return episodes


def episode_statistics(episodes: list[Episode]) -> dict[str, float]:
    """The collected episodes' mean return and mean action (over their decisions and the task's own
    action dimensions, the padding aside): a policy pushing against one end shows as an action near -1 or 1."""
    return {
        "episode_return": float(np.mean([ep.ret for ep in episodes])),
        "episode_action": float(np.mean([ep.action[1:, : action_dim(ep.task)].mean() for ep in episodes])),
    }


def train_agent(
    agent: Dreamer,
    replay: Replay,
    rng: np.random.Generator,
    cfg: Config,
    counters: Counters,
    run: RunDir,
    started: float,
) -> dict[str, float]:
    """updates_per_round(cfg, counters) updates on windows sampled by replay_sampling; their mean metrics,
    train.csv's row for the round (the loop adds the episodes collected after it).

    Each batch is sampled and copied to the device while the update before it runs (Prefetcher).
    The metrics stay on the device until the round ends: one readback, then the finiteness check,
    which names the first bad update; nothing of the round is logged or checkpointed then.
    Timing columns: update_s, seconds per update; wall_s, seconds since this process started
    the run (or its resumption), so that consecutive rows time one whole training round."""
    start, updates = time.perf_counter(), updates_per_round(cfg, counters)
    sample = lambda: replay.sample(cfg.batch_size, cfg.batch_length, rng, cfg.replay_sampling)  # noqa: E731
    batches = Prefetcher(lambda: agent.to_batch(sample()), updates, agent.device)
    history = torch.stack([agent.update(batch) for batch in batches]).cpu().numpy()  # [updates, len(METRICS)]
    bad = agent.first_non_finite(history)
    if bad is not None:
        index, name, value = bad
        raise NonFiniteError(
            f"{name} is {value} at update {counters.updates + index + 1} (environment step "
            f"{counters.step}); the last good checkpoint is {run.checkpoint_file}"
        )
    counters.updates += updates
    row: dict[str, float] = {"step": counters.step, "updates": counters.updates}
    row.update(dict(zip(METRICS, history.mean(0).tolist())))
    row["update_s"] = (time.perf_counter() - start) / updates
    row["wall_s"] = time.perf_counter() - started
    return row


def updates_per_round(cfg: Config, counters: Counters | None = None) -> int:
    """The next round's updates: train_steps per copy of each task's environment (a round collects
    envs_per_task times as many episodes as with one copy, so the updates per environment step stay
    the paper's). round_updates 'ratio' adds what earlier rounds' overshoot past train_every steps
    left unpaid: the run holds train_steps updates per train_every steps collected since the prefill,
    the coming round's included. Where every round collects exactly train_every steps, both agree;
    without counters, the nominal rate (a benchmark's estimate)."""
    per_round = cfg.train_steps * cfg.envs_per_task
    if cfg.round_updates == "fixed" or counters is None:
        return per_round
    collected = counters.step - counters.prefill_end + cfg.train_every * cfg.envs_per_task
    return cfg.train_steps * collected // cfg.train_every - counters.updates


def prefill_steps(cfg: Config) -> int:
    """The least random environment steps before the first round (multi-task: one episode of each task)."""
    return 0 if len(cfg.tasks) > 1 else cfg.prefill


def steps_per_round(cfg: Config) -> int:
    """The least environment steps a round collects, in passes of one episode in every environment
    (multi-task: one episode of each task per pass), so that a round's updates follow Dreamer v1's
    train_every steps also where episodes end early."""
    return cfg.train_every * cfg.envs_per_task


def evaluate(pool: EnvPool, agent: Dreamer, cfg: Config, counters: Counters, run: RunDir) -> dict[str, float]:
    """eval_episodes episodes of each task with the policy's mode; rows to eval.csv. Returns mean return per task."""
    done: dict[str, list[Episode]] = {t: [] for t in cfg.tasks}
    while min(len(v) for v in done.values()) < cfg.eval_episodes:
        seeds = [seed_for(cfg.seed, Stream.EVAL_RESET, counters.eval_rounds, i) for i in range(len(pool))]
        counters.eval_rounds += 1
        for episode in run_episodes(pool, agent.policy(explore=False, seed=0), seeds):
            done[episode.task].append(episode)
    rows = [
        dict(zip(EVAL_COLUMNS, (counters.step, task, k, ep.ret, ep.env_steps)))
        for task, episodes in done.items()
        for k, ep in enumerate(episodes[: cfg.eval_episodes])
    ]
    run.append_rows(run.eval_file, rows)
    counters.evals = counters.step // cfg.eval_every
    return {t: float(np.mean([ep.ret for ep in eps[: cfg.eval_episodes]])) for t, eps in done.items()}


def checkpoint(run: RunDir, agent: Dreamer, replay: Replay, rng: np.random.Generator, counters: Counters) -> None:
    rng_states: dict[str, Any] = {"torch": torch.get_rng_state(), "numpy": rng.bit_generator.state}
    if torch.cuda.is_available():
        rng_states["cuda"] = torch.cuda.get_rng_state_all()
    state = {
        "agent": agent.state_dict(),
        "optimizers": agent.optimizer_state(),
        "counters": vars(counters).copy(),
        "rng": rng_states,
        "episodes": list(replay.names),
    }
    run.save_checkpoint(state)


def restore(run: RunDir, agent: Dreamer, replay: Replay, rng: np.random.Generator) -> Counters:
    """Load the run's own checkpoint: weights, optimisers, counters, RNG states, replay; drop later logs."""
    state = run.resume_checkpoint()
    agent.load_state_dict(state["agent"])
    agent.load_optimizer_state(state["optimizers"])
    counters = Counters(**state["counters"])
    torch.set_rng_state(state["rng"]["torch"])
    if "cuda" in state["rng"] and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["rng"]["cuda"])
    rng.bit_generator.state = state["rng"]["numpy"]
    replay.restore(state["episodes"])
    run.truncate_logs(counters.step, counters.updates)
    return counters
