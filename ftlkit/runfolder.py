"""The run folder, a contract that training, the analysis, the notebooks and the study rely on
(torch-free: the study and the report read it without the training code).

    DIR/params.yaml      the fully resolved config (plus derived `kind`, `source_tasks`, `source_kind`)
    DIR/eval.csv         step,task,episode,return,length  (one row per evaluation episode)
    DIR/train.csv        one row per training round: step,updates, the mean of every loss, gradient
                         norm and policy statistic over its updates (ftlkit.agent.METRICS), update_s,
                         wall_s, then the mean return and action of the episodes collected after it
                         (episode_return, episode_action; ftlkit.train)
    DIR/checkpoint.pt    agent state_dict, optimiser states, counters, RNG states, episode list
    DIR/checkpoint.prev.pt  the checkpoint before it (a resume falls back to it if the latest is corrupt)
    DIR/weights.pt       a published source's weights, in place of its checkpoint (ftlkit.publish)
    DIR/lock             held (an OS lock) by the one process that writes the folder: its PID and host
    DIR/episodes/        the replay, one compressed .npz per episode
    DIR/sessions.csv     the processes that trained it: machine, precision, code, steps, wall time
    DIR/done             written when the run has reached its budget: the run is complete
Transfer runs add transfer.csv, init.pt and transferred.pt (ftlkit.transfer). The folder is
written by ftlkit.runs.RunDir.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from ftlkit.config import Config, read_yaml

PARAMS_FILE = "params.yaml"
EVAL_FILE = "eval.csv"
TRAIN_FILE = "train.csv"
CHECKPOINT_FILE = "checkpoint.pt"
PREVIOUS_CHECKPOINT_FILE = "checkpoint.prev.pt"
WEIGHTS_FILE = "weights.pt"
LOCK_FILE = "lock"
EPISODES_DIR = "episodes"
SESSIONS_FILE = "sessions.csv"
TRANSFER_FILE = "transfer.csv"
DONE_FILE = "done"

EVAL_COLUMNS = ("step", "task", "episode", "return", "length")
# Keys that may differ when a run is resumed: they change where and how fast, not what, is computed.
RUNTIME_KEYS = ("device", "parallel", "threads", "malloc_keep", "compile")
# Derived keys added after runs were written: a params.yaml without them still resumes.
NEWER_KEYS = ("source_kind",)
# What a params.yaml written before a key existed implies for it: the behaviour of that time.
LEGACY_VALUES = {"init": "torch", "replay_sampling": "step"}


def resolved_params(cfg: Config, source_tasks: list[str] | None = None,
                    source_kind: str | None = None) -> dict[str, Any]:
    """What params.yaml holds: the config and the derived keys."""
    params = cfg.to_dict()
    params["kind"] = cfg.kind
    params["source_tasks"] = source_tasks
    params["source_kind"] = source_kind
    return params


def read_params(directory: str | Path) -> dict[str, Any]:
    """A run folder's params.yaml, keys it predates at their LEGACY_VALUES."""
    return {**LEGACY_VALUES, **read_yaml(Path(directory) / PARAMS_FILE)}


def is_complete(directory: str | Path) -> bool:
    """Whether the run in the folder reached its budget (its done marker)."""
    return (Path(directory) / DONE_FILE).exists()
