"""One episode of agent decisions, as the collector builds it and the replay stores it (light: numpy only).

An ``Episode`` holds T agent decisions:
    obs[0] is the reset observation, obs[t] the observation after decision t;
    action[t] is the (padded) action that led to obs[t], action[0] = 0;
    reward[t] is the reward received arriving at obs[t], reward[0] = 0 (float32).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Episode:
    """One episode of T agent decisions (layout in the module docstring)."""

    task: str
    obs: np.ndarray  # [T+1, *obs_shape]
    action: np.ndarray  # float32 [T+1, action_size], action[0] = 0
    reward: np.ndarray  # float32 [T+1], reward[0] = 0
    env_steps: int  # environment steps = sum of info['env_steps']

    @property
    def ret(self) -> float:
        return float(self.reward.sum(dtype=np.float64))

    @property
    def length(self) -> int:
        return len(self.reward) - 1
