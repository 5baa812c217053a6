"""What a run is built from: its agent, its environments and its seeds (the training loop, the
evaluation, the videos and the benchmark build theirs alike)."""
from __future__ import annotations

import random

import numpy as np
import torch

from ftlkit.agent import Dreamer
from ftlkit.collect import TaskSpec
from ftlkit.config import Config, agent_shapes


def task_specs(cfg: Config) -> list[TaskSpec]:
    """One environment spec per (task, copy): actions padded to the set's largest action size."""
    obs_shape, pad_action = agent_shapes(cfg)
    pad_state = obs_shape[0] if cfg.obs == "state" else None
    return [TaskSpec(t, cfg.obs, cfg.image_size, cfg.action_repeat, cfg.time_limit, pad_action, pad_state)
            for t in cfg.tasks for _ in range(cfg.envs_per_task)]


def build_agent(cfg: Config) -> Dreamer:
    """The run's agent, freshly initialised (cfg.init) on its device."""
    return Dreamer(cfg, *agent_shapes(cfg))


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def seed_for(*keys: int) -> int:
    """A reset or noise seed derived from (run seed, stream, index): independent streams, reproducible."""
    return int(np.random.SeedSequence(list(keys)).generate_state(1)[0])
