"""The jumpstart taken apart: a transfer's agent at step 0 beside the fresh agent that the plan was applied
to (the run's own seeded initialisation), each for the same episodes of the target with its policy's mode.
Per agent: the return, the size of its actions (mean |a|, the share with |a| > SATURATED, the threshold of
training's policy_saturated) and, on pybullet's
walkers (hopper, walker2d, halfcheetah, ant), the return split into the environment's reward terms.
Then which part of the step-0 agent sets its actions' size (actor_gain): each agent's world-model features
of the same observations, fed to each agent's actor.

    python -m ftlkit jumpstart --run results/cpu-halfcheetah/transfer_halfcheetah_from_hopper+ant_w0_s0

Works on a published transfer: its step-0 weights are rebuilt from the source's weights (video.step0_weights).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ftlkit.errors import ConfigError

# pybullet's WalkerBaseBulletEnv.rewards, in its order: the terms that sum to a step's reward.
REWARD_TERMS = ("alive", "progress", "electricity", "joints_at_limit", "feet_collision")
AGENTS = ("fresh", "transferred")
EPISODES = 1
GAIN_STEPS = 200  # random-action steps whose observations actor_gain filters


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
    """The run's own initialisation, before the plan (its init.pt): factory.seeded_agent's weights."""
    from ftlkit.training.factory import seeded_agent

    return seeded_agent(run.config()).state_dict()


def step0_agents(run) -> dict:
    """AGENTS as Dreamer agents: the run's fresh initialisation and its step-0 (transferred) weights."""
    from ftlkit.training.factory import build_agent
    from ftlkit.training.video import step0_weights

    agents = {}
    for name, weights in zip(AGENTS, (fresh_weights(run), step0_weights(run))):
        if weights is None:
            raise ConfigError(f"run: {run.path} is not a transfer: it has no step-0 weights")
        agents[name] = build_agent(run.config())
        agents[name].load_state_dict(weights)
    return agents


def check_transfer(run_dir: str | Path):
    """The run folder (a RunDir), if it is a transfer; else a ConfigError."""
    from ftlkit.training.run_dir import RunDir

    run = RunDir(run_dir)
    if not run.params_file.exists():
        raise ConfigError(f"run: {run_dir} is not a run folder (no {run.params_file.name})")
    if run.config().kind != "transfer":
        raise ConfigError(f"run: {run_dir} is a {run.config().kind} run; a jumpstart needs a transfer")
    return run


def check_episodes(episodes: int) -> None:
    """A ConfigError unless episodes is a positive count."""
    if episodes <= 0:
        raise ConfigError(f"episodes: must be a positive integer; got {episodes}")


def play(agent, task, seed: int, reset_seed: int, sums: np.ndarray | None) -> dict:
    """One episode of the agent's mode policy from task.reset(reset_seed): its return, mean |a| and saturated
    share, and (sums given: add_reward_terms's array) the reward terms summed over the episode. The RSSM's
    posterior samples draw from torch's global generator: seeded with reset_seed, for every agent alike."""
    import torch

    from ftlkit.model.dreamer import SATURATED  # training's policy_saturated threshold

    torch.manual_seed(reset_seed)
    policy = agent.policy(explore=False, seed=seed)
    policy.reset(1)
    if sums is not None:
        sums[:] = 0.0
    obs, done, actions, ret = task.reset(seed=reset_seed)[0], False, [], 0.0
    with torch.no_grad():
        while not done:
            action = policy.act(obs[None], np.ones(1, dtype=bool))[0]
            obs, reward, terminated, truncated, _ = task.step(action)
            done = terminated or truncated
            actions.append(np.clip(action[: task.true_action_size], -1.0, 1.0))
            ret += reward
    size = np.abs(np.stack(actions))  # [T, true actions]
    row = {"return": ret, "mean_abs_action": size.mean(), "saturated": (size > SATURATED).mean()}
    return row if sums is None else {**row, **dict(zip(REWARD_TERMS, sums.tolist()))}


def breakdown(
    run_dir: str | Path, episodes: int = EPISODES, seed: int | None = None, agents: dict | None = None
) -> list[dict]:
    """One row per agent (AGENTS) and episode: play's figures (no reward terms where the task has none).
    Both agents play the same resets, those of evaluate_run's (seed None: FINAL_EVAL_SEED). agents: the run's
    step0_agents, if already built."""
    from ftlkit.training.factory import FINAL_EVAL_SEED, Stream, seed_for, task_specs

    run = check_transfer(run_dir)
    check_episodes(episodes)
    seed = FINAL_EVAL_SEED if seed is None else seed
    agents = agents or step0_agents(run)
    task = task_specs(run.config())[0].make()
    sums = add_reward_terms(task.env)
    rows = []
    try:
        for name, agent in agents.items():
            for k in range(episodes):
                row = play(agent, task, seed, seed_for(seed, Stream.FINAL_EVAL, k, 0), sums)
                rows.append({"task": task.name, "agent": name, "episode": k, **row})
    finally:
        task.close()
    return rows


def actor_gain(
    run_dir: str | Path, steps: int = GAIN_STEPS, seed: int | None = None, agents: dict | None = None
) -> list[dict]:
    """The 2 x 2 of world model and actor: one episode's first `steps` observations under uniform random
    actions, filtered by each agent's encoder and RSSM into features, fed to each agent's actor. One row per
    (features, actor): the RMS of the actor's last hidden layer, the mean |pre-tanh mean| (the Normal's, after
    the mean_scale squash) and the mean |mode|, both over the task's true actions. agents: as breakdown's."""
    import torch

    from ftlkit.model.dreamer import preprocess
    from ftlkit.training.collect import RandomPolicy
    from ftlkit.training.factory import FINAL_EVAL_SEED, Stream, seed_for, task_specs

    run = check_transfer(run_dir)
    seed = FINAL_EVAL_SEED if seed is None else seed
    agents = agents or step0_agents(run)
    task = task_specs(run.config())[0].make()
    random = RandomPolicy(task.action_size, seed)
    try:
        first, _ = task.reset(seed=seed_for(seed, Stream.FINAL_EVAL, 0, 0))
        obs, actions = [first], [np.zeros(task.action_size, np.float32)]
        done = False
        while len(obs) <= steps and not done:
            actions.append(random.act(obs[-1][None], np.ones(1, dtype=bool))[0])
            frame, _, terminated, truncated, _ = task.step(actions[-1])
            done = terminated or truncated
            obs.append(frame)
    finally:
        task.close()
    frames, moves = torch.as_tensor(np.stack(obs)), torch.as_tensor(np.stack(actions))  # [T, ...], [T, A]
    rows = []
    with torch.no_grad():
        features = {}
        for name, agent in agents.items():
            torch.manual_seed(seed)  # the posterior's samples: the same draws for each world model
            state, feats = agent.rssm.initial(1), []
            for o, a in zip(frames, moves):
                state = agent.rssm.post_step(state, a[None], agent.encoder(preprocess(o[None])))
                feats.append(state.feat)
            features[name] = torch.cat(feats)  # [T, S + D]
        for world_model in AGENTS:
            for actor_of in AGENTS:
                actor = agents[actor_of].actor
                hidden = actor.hidden(features[world_model])  # [T, units]
                mean = actor.gaussian(actor.out(hidden))[0][:, : task.true_action_size]  # [T, true actions]
                mode = torch.tanh(mean)  # actor.mode's action
                rows.append(
                    {
                        "features": world_model,
                        "actor": actor_of,
                        "hidden_rms": hidden.pow(2).mean().sqrt().item(),
                        "pre_tanh_mean": mean.abs().mean().item(),
                        "mean_abs_mode": mode.abs().mean().item(),
                    }
                )
    return rows


def add_arguments(p) -> None:
    """The options of `python -m ftlkit jumpstart`."""
    p.add_argument("--run", required=True, help="a transfer run folder (a published one too)")
    p.add_argument("--episodes", type=int, default=EPISODES, help="episodes of each agent")


def command(args) -> int:
    """`python -m ftlkit jumpstart`: the table of breakdown, per agent its means, then actor_gain's."""
    import pandas as pd

    run = check_transfer(args.run)
    check_episodes(args.episodes)
    agents = step0_agents(run)
    table = pd.DataFrame(breakdown(args.run, args.episodes, agents=agents))
    print(table.round(2).to_string(index=False))
    if args.episodes > 1:
        print(table.drop(columns=["task", "episode"]).groupby("agent", sort=False).mean().round(2).to_string())
    print(f"\nworld-model features of {GAIN_STEPS} random-action steps, fed to each actor:")
    print(pd.DataFrame(actor_gain(args.run, agents=agents)).round(3).to_string(index=False))
    return 0
