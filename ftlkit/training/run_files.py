"""The run folder, a contract that training, the analysis, the notebooks and the study rely on
(torch-free: the study and the report read it without the training code): the name of every
file, what it holds (FILES) and the columns of its CSV files, each in one place here.
docs/runs.md's table of the run folder is FILES as file_table() writes it (`python -m
ftlkit.training.run_files` updates it; tests/test_run_files.py checks it). The folder is written by
ftlkit.training.run_dir.RunDir.
"""

from __future__ import annotations

import hashlib
import json
import textwrap
from enum import StrEnum
from pathlib import Path
from typing import Any

from ftlkit.config import KEYS, Config, make_config, read_yaml
from ftlkit.errors import CorruptFileError
from ftlkit.paths import REPO

PARAMS_FILE = "params.yaml"
EVAL_FILE = "eval.csv"
TRAIN_FILE = "train.csv"
CHECKPOINT_FILE = "checkpoint.pt"
PREVIOUS_CHECKPOINT_FILE = "checkpoint.prev.pt"
CHECKPOINT_DIGEST_FILE = "checkpoint.sha256"
SESSIONS_FILE = "sessions.csv"
LOCK_FILE = "lock"
EPISODES_DIR = "episodes"
DONE_FILE = "done"
TRANSFER_FILE = "transfer.csv"
INIT_FILE = "init.pt"
TRANSFERRED_FILE = "transferred.pt"
NOTEBOOK_FILE = "notebook.ipynb"
LOG_FILE = "log.txt"
FINAL_EVAL_FILE = "final.csv"
VIDEOS_DIR = "videos"
TENSORBOARD_DIR = "tensorboard"  # the run's TensorBoard events (ftlkit.training.board)
WEIGHTS_FILE = "weights.pt"
MANIFEST_FILE = "manifest.json"
STUDY_LOCK_FILE = "study.lock"  # held by the one study (or publish, report) that writes a study or results folder

EVAL_COLUMNS = ("step", "task", "episode", "return", "length")
# transfer.csv: one row per tensor; for a fractional one the norms of W_T and of omega * W_S
TRANSFER_COLUMNS = ("name", "shape", "treatment", "omega", "target_norm", "omega_source_norm")
FINAL_EVAL_COLUMNS = ("task", "policy", "episode", "return")


def resolved_params(
    cfg: Config, source_tasks: list[str] | None = None, source_kind: str | None = None
) -> dict[str, Any]:
    """What params.yaml holds: the config and the keys derived from it and from a transfer's source run."""
    return {**cfg.to_dict(), "kind": cfg.kind, "source_tasks": source_tasks, "source_kind": source_kind}


DERIVED_KEYS = tuple(k for k in resolved_params(Config()) if k not in KEYS)  # kind, source_tasks, source_kind

# What each file holds: docs/runs.md's table of the run folder (file_table).
FILES = {
    PARAMS_FILE: f"the resolved config, plus {', '.join(DERIVED_KEYS)}; kind: source | baseline | transfer",
    EVAL_FILE: f"{','.join(EVAL_COLUMNS)}: one row per evaluation episode (the policy's mode)",
    TRAIN_FILE: "per training round: environment step, updates, the mean of every loss, gradient norm and "
    "policy statistic over its updates (ftlkit.model.dreamer.METRICS: the policy at the batch's real "
    "states, policy_mean_abs: mean |pre-tanh mean|, policy_std, policy_saturated: the fraction of "
    "|a| > ftlkit.model.dreamer.SATURATED), update_s (seconds per update), wall_s (seconds since the process "
    "began the run), "
    "and the episodes collected after the round: episode_return, episode_action (mean action)",
    CHECKPOINT_FILE: "weights, optimiser states, counters, RNG states, the replay's episode list",
    PREVIOUS_CHECKPOINT_FILE: "the checkpoint before it (a corrupt latest falls back to it)",
    CHECKPOINT_DIGEST_FILE: "the sha256 of each checkpoint (`sha256  name` lines), written with it: a checkpoint "
    "whose bytes are not listed is corrupt (docs/reliability.md)",
    SESSIONS_FILE: "one row per process that trained the run: host, CPU, threads, device, precision, torch, "
    "code (git commit), start and end step, wall seconds (ftlkit.training.provenance)",
    LOCK_FILE: "the one writer's OS lock: its PID and host (empty when no process holds it)",
    f"{EPISODES_DIR}/": "the replay, one compressed .npz per episode",
    DONE_FILE: "written when the run has reached its budget: the run is complete",
    TRANSFER_FILE: f"transfer runs: {','.join(TRANSFER_COLUMNS)}: the treatment (full, fractional, init) "
    "of every tensor (ftlkit.transfer.fractional.apply_plan)",
    INIT_FILE: "transfer runs: the target's own initialisation, before the transfer",
    TRANSFERRED_FILE: "transfer runs: the target after the transfer, before training",
    NOTEBOOK_FILE: "in a study: the executed notebook",
    LOG_FILE: "the output of the processes that ran it (in a study, papermill's log) and the traceback of a fault",
    FINAL_EVAL_FILE: f"an evidence run: {','.join(FINAL_EVAL_COLUMNS)}: its final policy against a random "
    "one (ftlkit.investigations.evidence)",
    f"{TENSORBOARD_DIR}/": "TensorBoard events of the same numbers (losses, gradient norms, policy statistics, "
    "update times, the collected and the evaluation returns per task, the run and a "
    "transfer's omega as text; ftlkit.training.board): tensorboard --logdir outputs/",
    f"{VIDEOS_DIR}/": "`evaluate --video`, the report or publishing (seed 0): episode_<task>.gif, "
    "openloop_<task>.gif (a transfer also openloop_<task>_step0.gif: the source's model on "
    "the target; ftlkit.training.video)",
    WEIGHTS_FILE: "a published source (results/): the agent's weights only, in place of its checkpoint",
    MANIFEST_FILE: "a published run (results/): the size and sha256 of every file that publishing wrote, written "
    "last (ftlkit.study.publish): a published run is complete only if its files match it",
}
DOC = REPO / "docs" / "runs.md"
TABLE_START, TABLE_END = (
    "<!-- the run folder: python -m ftlkit.training.run_files -->",
    "<!-- end of the run folder -->",
)


def file_table(width: int = 104) -> str:
    """FILES as docs/runs.md shows them: a code block, one `DIR/name  what it holds` entry per file."""
    indent = 4 + max(len(f"DIR/{name}") for name in FILES) + 2
    lines = []
    for name, text in FILES.items():
        lines += textwrap.wrap(
            text,
            width,
            initial_indent=f"    DIR/{name}".ljust(indent),
            subsequent_indent=" " * indent,
            break_on_hyphens=False,
        )
    return "\n".join(lines)


def with_file_table(doc: str) -> str:
    """docs/runs.md's text with file_table() between its markers."""
    head, start, rest = doc.partition(TABLE_START)
    _, end, tail = rest.partition(TABLE_END)
    if not (start and end):
        raise ValueError(f"{DOC}: the markers {TABLE_START} and {TABLE_END} are missing")
    return f"{head}{start}\n\n{file_table()}\n\n{end}{tail}"


class RunStatus(StrEnum):
    """A run's outcome in a study (ftlkit.study.run_study) or a run set (ftlkit.investigations.jobs.run_jobs)."""

    DONE = "done"  # executed to completion
    SKIPPED = "skipped"  # complete before (or published complete)
    FAILED = "failed"  # after every attempt
    BLOCKED = "blocked"  # a run it depends on failed or is blocked (a study)


def tally(status: dict[str, RunStatus]) -> dict[str, int]:
    """How many runs are done, skipped and failed (the counts a progress line shows; blocked runs are listed one
    by one)."""
    return {k: sum(v == k for v in status.values()) for k in (RunStatus.DONE, RunStatus.SKIPPED, RunStatus.FAILED)}


# Keys that may differ when a run is resumed: they change where and how fast, not what, is computed.
RUNTIME_KEYS = ("device", "parallel", "threads", "malloc_keep", "compile")
# Derived keys added after runs were written: a params.yaml without them still resumes.
NEWER_KEYS = ("source_kind",)
# What a params.yaml written before a key existed implies for it: the behaviour of that time.
LEGACY_VALUES = {"init": "torch", "replay_sampling": "step", "round_updates": "fixed"}


def params_config(params: dict[str, Any]) -> Config:
    """The config of a params.yaml mapping (resolved_params): its derived keys left out."""
    return make_config(params.get("profile", "paper"), base={k: v for k, v in params.items() if k not in DERIVED_KEYS})


def read_params(directory: str | Path) -> dict[str, Any]:
    """A run folder's params.yaml, keys it predates at their LEGACY_VALUES."""
    return {**LEGACY_VALUES, **read_yaml(Path(directory) / PARAMS_FILE)}


def is_complete(directory: str | Path) -> bool:
    """Whether the run in the folder reached its budget (its done marker)."""
    return (Path(directory) / DONE_FILE).exists()


def config_differences(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """The keys whose values differ between a run folder's params (`old`) and the params asked (`new`):
    the runtime keys never count, nor a newer key that `old` predates."""
    return sorted(
        k
        for k in set(old) | set(new)
        if k not in RUNTIME_KEYS and not (k in NEWER_KEYS and k not in old) and old.get(k) != new.get(k)
    )


def file_entries(directory: str | Path, names: list[str] | None = None) -> dict[str, dict[str, Any]]:
    """The size and sha256 of the files `names` in the folder (default: every file below it but the
    manifest), by path relative to the folder."""
    directory = Path(directory)
    if names is None:
        names = [
            p.relative_to(directory).as_posix() for p in directory.rglob("*") if p.is_file() and p.name != MANIFEST_FILE
        ]
    return {
        name: {
            "size": (directory / name).stat().st_size,
            "sha256": hashlib.sha256((directory / name).read_bytes()).hexdigest(),
        }
        for name in sorted(names)
    }


def has_manifest(directory: str | Path) -> bool:
    return (Path(directory) / MANIFEST_FILE).exists()


def check_manifest(directory: str | Path) -> None:
    """Refuse (CorruptFileError: the run, the file, the expected and found sha256) a published run whose
    files do not match its manifest."""
    directory = Path(directory)
    manifest = directory / MANIFEST_FILE
    try:
        files = json.loads(manifest.read_text())["files"]
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise CorruptFileError(f"{manifest}: not a readable manifest ({err})") from None
    for name, expected in files.items():
        path = directory / name
        found = "the file is missing" if not path.is_file() else hashlib.sha256(path.read_bytes()).hexdigest()
        if found != expected.get("sha256"):
            raise CorruptFileError(
                f"{directory}: {name} does not match the run's {MANIFEST_FILE}: sha256 "
                f"{expected.get('sha256')} expected, {found} found (damaged or changed after "
                f"publishing: publish it again, or restore it)"
            )


if __name__ == "__main__":  # python -m ftlkit.training.run_files: docs/runs.md's table of the run folder made current
    DOC.write_text(with_file_table(DOC.read_text()))
