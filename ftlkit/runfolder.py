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
    DIR/log.txt          the output of the processes that ran it, and the traceback of a fault
    DIR/final.csv        task,policy,episode,return: its final policy against a random one (ftlkit.evidence)
    DIR/videos/          GIFs of its episodes and open-loop predictions (ftlkit.video; published for seed 0)
    DIR/manifest.json    a published run's files, sizes and sha256, written last (ftlkit.publish):
                         a published run is complete only if its files match it
Transfer runs add transfer.csv, init.pt and transferred.pt (ftlkit.transfer). The folder is
written by ftlkit.runs.RunDir.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from ftlkit.config import Config, read_yaml
from ftlkit.errors import CorruptFileError

PARAMS_FILE = "params.yaml"
EVAL_FILE = "eval.csv"
TRAIN_FILE = "train.csv"
CHECKPOINT_FILE = "checkpoint.pt"
PREVIOUS_CHECKPOINT_FILE = "checkpoint.prev.pt"
WEIGHTS_FILE = "weights.pt"
LOCK_FILE = "lock"
STUDY_LOCK_FILE = "study.lock"  # held by the one study (or publish, report) that writes a study or results folder
EPISODES_DIR = "episodes"
SESSIONS_FILE = "sessions.csv"
TRANSFER_FILE = "transfer.csv"
DONE_FILE = "done"
LOG_FILE = "log.txt"
FINAL_EVAL_FILE = "final.csv"
VIDEOS_DIR = "videos"
MANIFEST_FILE = "manifest.json"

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


def config_differences(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """The keys whose values differ between a run folder's params (`old`) and the params asked (`new`):
    the runtime keys never count, nor a newer key that `old` predates."""
    return sorted(k for k in set(old) | set(new) if k not in RUNTIME_KEYS
                  and not (k in NEWER_KEYS and k not in old) and old.get(k) != new.get(k))


def file_entries(directory: str | Path) -> dict[str, dict[str, Any]]:
    """Every file below the folder but the manifest: its size and sha256, by path relative to the folder."""
    directory = Path(directory)
    return {p.relative_to(directory).as_posix(): {"size": p.stat().st_size,
                                                  "sha256": hashlib.sha256(p.read_bytes()).hexdigest()}
            for p in sorted(directory.rglob("*")) if p.is_file() and p.name != MANIFEST_FILE}


def has_manifest(directory: str | Path) -> bool:
    return (Path(directory) / MANIFEST_FILE).exists()


def check_manifest(directory: str | Path) -> None:
    """Refuse (CorruptFileError naming the file) a published run whose files do not match its manifest."""
    directory = Path(directory)
    manifest = directory / MANIFEST_FILE
    try:
        files = json.loads(manifest.read_text())["files"]
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise CorruptFileError(f"{manifest}: not a readable manifest ({err})") from None
    for name, expected in files.items():
        path = directory / name
        if not path.is_file():
            raise CorruptFileError(f"{path}: missing; the manifest {manifest} lists it")
        actual = {"size": path.stat().st_size, "sha256": hashlib.sha256(path.read_bytes()).hexdigest()}
        if actual != expected:
            what = "size" if actual["size"] != expected.get("size") else "sha256"
            raise CorruptFileError(f"{path}: its {what} differs from the manifest {manifest} (damaged or "
                                   f"changed after publishing: publish it again, or restore it)")
