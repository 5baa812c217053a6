"""The six tasks as registered gymnasium environments (docs/tasks/README.md).

    import gymnasium
    import ftlkit.envs  # registers the ids of ftlkit.envs.registry.TASKS (env_id)

    env = gymnasium.make("ftlkit/HalfCheetah-v0")  # or gymnasium.make("ftlkit.envs:ftlkit/HalfCheetah-v0")
    obs, info = env.reset(seed=0)                   # uint8 [64, 64, 3]

Each id makes ``ftlkit.envs.tasks.Task``, the class ftlkit's own collector steps: the pixel task exactly as
ftlkit trains on it (64x64x3 uint8 camera images, action repeat 2, the time limit of 1000 environment
steps as truncation, the swing-up pendulums, seeded resets). Keyword arguments of gymnasium.make go to
Task: image_size, action_repeat, time_limit, obs="state" (the proprioceptive vector), pad_action_to,
pad_state_to, render_mode="rgb_array". The time limit is the env's own, counted in environment steps
(not decisions), so the ids register no TimeLimit wrapper. Registering imports no pybullet: gymnasium.make
imports ftlkit.envs.tasks.
"""

from __future__ import annotations

import gymnasium as gym

from ftlkit.envs.registry import TASKS

ENTRY_POINT = "ftlkit.envs.tasks:Task"
ENV_IDS: dict[str, str] = {task: info.env_id for task, info in TASKS.items()}  # short name -> gymnasium id


def register() -> None:
    """One gymnasium id per task, each making Task(task, **the kwargs of gymnasium.make)."""
    for task, env_id in ENV_IDS.items():
        gym.register(env_id, entry_point=ENTRY_POINT, kwargs={"task": task})


register()
