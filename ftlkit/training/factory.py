"""What a run is built from: its agent, its environments and its seeds (the training loop, the
evaluation, the videos and the benchmark build theirs alike)."""

from __future__ import annotations

import random
from enum import IntEnum

import numpy as np
import torch

from ftlkit.config import Config, agent_shapes
from ftlkit.model.dreamer import Dreamer
from ftlkit.training.collect import TaskSpec


def task_specs(cfg: Config) -> list[TaskSpec]:
    """One environment spec per (task, copy): actions padded to the set's largest action size."""
    obs_shape, pad_action = agent_shapes(cfg)
    pad_state = obs_shape[0] if cfg.obs == "state" else None
    return [
        TaskSpec(t, cfg.obs, cfg.image_size, cfg.action_repeat, cfg.time_limit, pad_action, pad_state)
        for t in cfg.tasks
        for _ in range(cfg.envs_per_task)
    ]


def build_agent(cfg: Config) -> Dreamer:
    """The run's agent, freshly initialised (cfg.init) on its device."""
    return Dreamer(cfg, *agent_shapes(cfg))


def seeded_agent(cfg: Config) -> Dreamer:
    """The run's own initialisation: every generator seeded with cfg.seed, then build_agent (as
    ftlkit.training.train.train
    makes it before a transfer's plan is applied: its init.pt)."""
    seed_everything(cfg.seed)
    return build_agent(cfg)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


FINAL_EVAL_SEED = 10_000  # the base seed of a run's final evaluation and videos (not its training seed)


class Stream(IntEnum):
    """The independent random streams a run draws from: seed_for(base seed, stream, index...)."""

    COLLECT_RESET = 0  # reset seed of each collected episode (index: episode number)
    EVAL_RESET = 1  # reset seed of each evaluation episode (index: evaluation round, environment)
    EXPLORE = 2  # the exploring policy's noise (index: episode number at the round's start)
    REPLAY = 3  # the replay's batch sampling
    FINAL_EVAL = 4  # reset seed of a final evaluation's episodes (index: episode, environment)


def seed_for(base: int, stream: Stream, *index: int) -> int:
    """A reset or noise seed derived from (base seed, stream, index): independent streams, reproducible.
    Each stream's index has a fixed length: SeedSequence gives (..., i) and (..., i, 0) one seed."""
    return int(np.random.SeedSequence([base, int(stream), *index]).generate_state(1)[0])
