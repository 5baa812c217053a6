"""The jumpstart taken apart: a transfer's agent at step 0 beside the fresh agent that the plan was applied
to (the run's own seeded initialisation), each for the same episodes of the target with its policy's mode.
Per agent: the return, the size of its actions (mean |a|, the share with |a| > SATURATED) and, on pybullet's
walkers (hopper, walker2d, halfcheetah, ant), the return split into the environment's reward terms.

    python -m ftlkit jumpstart --run results/cpu-halfcheetah/transfer_halfcheetah_from_hopper+ant_w0_s0

Works on a published transfer: its step-0 weights are rebuilt from the source's weights (video.step0_weights).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ftlkit.errors import ConfigError

# pybullet's WalkerBaseBulletEnv.rewards, in its order: the terms that sum to a step's reward.
REWARD_TERMS = ("alive", "progress", "electricity", "joints_at_limit", "feet_collision")
SATURATED = 0.9  # an action element this close to the bound counts as saturated
AGENTS = ("fresh", "transferred")
EPISODES = 1


def add_reward_terms(env) -> np.ndarray | None:
    """Make env add its reward terms (REWARD_TERMS) into the returned array at each of its steps; None where
    env has no such terms. (Task reaches into its pybullet env, so the env itself is kept, its step extended.)"""
    from pybullet_envs_gymnasium.gym_locomotion_envs import WalkerBaseBulletEnv

    if not isinstance(env, WalkerBaseBulletEnv):
        return None
    sums, step = np.zeros(len(REWARD_TERMS)), env.step

    def step_and_add(action):
        out = step(action)
        sums[:] += env.rewards
        return out

    env.step = step_and_add
    return sums


def fresh_weights(run) -> dict:
    """The run's own initialisation as ftlkit.train.train seeds it, before the plan (its init.pt)."""
    from ftlkit.factory import build_agent, seed_everything

    seed_everything(run.config().seed)
    return build_agent(run.config()).state_dict()


def check_transfer(run_dir: str | Path, episodes: int):
    """The run folder (a RunDir), if it is a transfer and episodes is positive; else a ConfigError."""
    from ftlkit.runs import RunDir

    run = RunDir(run_dir)
    if not run.params_file.exists():
        raise ConfigError(f"run: {run_dir} is not a run folder (no {run.params_file.name})")
    if run.config().kind != "transfer":
        raise ConfigError(f"run: {run_dir} is a {run.config().kind} run; a jumpstart needs a transfer")
    if episodes <= 0:
        raise ConfigError(f"episodes: must be a positive integer; got {episodes}")
    return run


def play(agent, task, seed: int, reset_seed: int, sums: np.ndarray | None) -> dict:
    """One episode of the agent's mode policy from task.reset(reset_seed): its return, mean |a| and saturated
    share, and (sums given: add_reward_terms's array) the reward terms summed over the episode."""
    import torch

    policy = agent.policy(explore=False, seed=seed)
    policy.reset(1)
    if sums is not None:
        sums[:] = 0.0
    obs, done, actions, ret = task.reset(reset_seed), False, [], 0.0
    with torch.no_grad():
        while not done:
            action = policy.act(obs[None], np.ones(1, dtype=bool))[0]
            obs, reward, done, _ = task.step(action)
            actions.append(np.clip(action[: task.true_action_size], -1.0, 1.0))
            ret += reward
    size = np.abs(np.stack(actions))                                                   # [T, true actions]
    row = {"return": ret, "mean_abs_action": size.mean(), "saturated": (size > SATURATED).mean()}
    return row if sums is None else {**row, **dict(zip(REWARD_TERMS, sums.tolist()))}


def breakdown(run_dir: str | Path, episodes: int = EPISODES, seed: int | None = None) -> list[dict]:
    """One row per agent (AGENTS) and episode: play's figures (no reward terms where the task has none).
    Both agents play the same resets, those of evaluate_run's (seed None: FINAL_EVAL_SEED)."""
    from ftlkit.factory import FINAL_EVAL_SEED, Stream, build_agent, seed_for, task_specs
    from ftlkit.video import step0_weights

    run = check_transfer(run_dir, episodes)
    seed = FINAL_EVAL_SEED if seed is None else seed
    cfg = run.config()
    weights = {"fresh": fresh_weights(run), "transferred": step0_weights(run)}
    task = task_specs(cfg)[0].make()
    sums = add_reward_terms(task.env)
    rows = []
    try:
        for name in AGENTS:
            agent = build_agent(cfg)
            agent.load_state_dict(weights[name])
            for k in range(episodes):
                row = play(agent, task, seed, seed_for(seed, Stream.FINAL_EVAL, k, 0), sums)
                rows.append({"task": task.name, "agent": name, "episode": k, **row})
    finally:
        task.close()
    return rows


def add_arguments(p) -> None:
    """The options of `python -m ftlkit jumpstart`."""
    p.add_argument("--run", required=True, help="a transfer run folder (a published one too)")
    p.add_argument("--episodes", type=int, default=EPISODES, help="episodes of each agent")


def command(args) -> int:
    """`python -m ftlkit jumpstart`: the table of breakdown, and per agent its means."""
    import pandas as pd

    table = pd.DataFrame(breakdown(args.run, args.episodes))
    print(table.round(2).to_string(index=False))
    if args.episodes > 1:
        print(table.drop(columns=["task", "episode"]).groupby("agent", sort=False).mean().round(2).to_string())
    return 0
