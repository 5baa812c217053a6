"""Publishing a study: the light files of its complete runs copied into a results folder that the
repository keeps (results/<profile>/), so that a study outlives the machine that ran it.

    results/<profile>/<run>/   params.yaml, eval.csv, train.csv, sessions.csv, done; transfer.csv
                               for a transfer, final.csv for an evidence run; notebook.ipynb when
                               under NOTEBOOK_LIMIT; a source's
                               weights.pt (the agent's weights only, under WEIGHTS_LIMIT), from
                               which later transfers start on another machine; videos/*.gif of
                               seed 0 of every condition (ftlkit.training.video); manifest.json last
    results/<profile>/report.html, tables/, figures/   the report, rendered from this folder alone

Never published: the replay (episodes/), checkpoints and optimiser states, init.pt, transferred.pt.
A published run is complete only if its files match its manifest (names, sizes, sha256), written
last: an interrupted publish leaves no manifest, and a file damaged later is refused by name. The
published text files hold no absolute path of the machine: paths below the project root, the
study folder, the results folder or a source's folder are written relative to it (portable_text).
The study runner treats a published complete run as complete (ftlkit.study.run_study); a transfer,
evaluate and the report read a published run only once it matches its manifest.

The results folder lies apart from the study (check_apart: never the study folder, inside it, or
holding it), and publishing removes from it only files that an earlier publish's manifest lists.
"""

from __future__ import annotations

import contextlib
import json
import re
import zipfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from ftlkit.errors import ConfigError, CorruptFileError
from ftlkit.files import atomic_write_bytes, write_fault
from ftlkit.paths import REPO
from ftlkit.training.run_files import (
    CHECKPOINT_FILE,
    DONE_FILE,
    EPISODES_DIR,
    EVAL_FILE,
    FINAL_EVAL_FILE,
    MANIFEST_FILE,
    NOTEBOOK_FILE,
    PARAMS_FILE,
    SESSIONS_FILE,
    STUDY_LOCK_FILE,
    TRAIN_FILE,
    TRANSFER_FILE,
    VIDEOS_DIR,
    WEIGHTS_FILE,
    check_manifest,
    file_entries,
    has_manifest,
    is_complete,
    read_params,
)

LIGHT_FILES = (PARAMS_FILE, EVAL_FILE, TRAIN_FILE, TRANSFER_FILE, SESSIONS_FILE, FINAL_EVAL_FILE)
TEXT_FILES = (PARAMS_FILE, NOTEBOOK_FILE)  # the published files that may name paths
NOTEBOOK_LIMIT = 2 * 2**20  # bytes: an executed run notebook is published below this size
WEIGHTS_LIMIT = 20 * 2**20  # bytes: a source's weights are published below this size
TRAINING_FILES = (CHECKPOINT_FILE, EPISODES_DIR)  # a run folder being trained holds them; a published one never


def is_published(folder: str | Path) -> bool:
    """A run published whole: its manifest exists and its files match it. A published run whose files
    differ from its manifest is refused (CorruptFileError naming the file), not taken as unpublished."""
    if not has_manifest(folder):
        return False
    check_manifest(folder)
    return True


def portable_params(params: dict[str, Any]) -> dict[str, Any]:
    """A run's params as published and as a study compares them: a transfer's source by its folder's
    name (a study's sources lie directly in its study folder, or in its published one)."""
    source = params.get("source")
    return params if source is None else {**params, "source": Path(source).name}


def portable_text(text: str, bases: Iterable[str | Path]) -> str:
    """text with each absolute path below one of the bases written relative to it (the longest base
    first): BASE/x becomes x, BASE itself '.'."""
    for base in sorted({str(b) for b in bases if Path(b).is_absolute() and str(b) != "/"}, key=len, reverse=True):
        text = re.sub(re.escape(base) + r"(?:/|(?![\w.+-]))", lambda m: "" if m.group().endswith("/") else ".", text)
    return text


def path_bases(folder: Path) -> set[Path]:
    """The folders whose absolute paths a run's text files may hold: the project root, the run's study
    folder, its source's, and those of its executed notebook (notebook_bases)."""
    bases = {REPO, folder.resolve().parent}
    source = read_params(folder).get("source")
    if source is not None:
        bases.add(Path(source).parent)
    return bases | notebook_bases(folder / NOTEBOOK_FILE)


def notebook_bases(path: Path) -> set[Path]:
    """The folders that an executed notebook's papermill metadata names, on the machine that executed
    it: the project root (above notebooks/), the study folder (above `out`, or `root` itself) and a
    source's study folder."""
    meta = _notebook(path).get("metadata", {}).get("papermill", {})
    parameters = meta.get("parameters") or {}
    folders = {"out": lambda p: p.parent, "source": lambda p: p.parent, "root": lambda p: p}
    bases = {folders[k](Path(parameters[k])) for k in folders if isinstance(parameters.get(k), str)}
    return bases | ({Path(meta["input_path"]).parents[1]} if meta.get("input_path") else set())


def _notebook(path: Path) -> dict[str, Any]:
    """An executed notebook's JSON; {} where it is missing or not whole (it is then not published)."""
    try:
        notebook = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return notebook if isinstance(notebook, dict) else {}


def portable_notebook(path: Path) -> None:
    """Rewrite an executed notebook in place with no absolute path of this machine (the report's)."""
    bases = {REPO, path.resolve().parent} | notebook_bases(path)
    atomic_write_bytes(path, portable_text(path.read_text(), bases).encode())


@contextlib.contextmanager
def publishing(dest: Path) -> Iterator[None]:
    """The faults of writing a published run into dest (ftlkit.files.write_fault), each saying it is not published."""
    try:
        yield
    except OSError as err:
        raise write_fault(
            "to",
            dest,
            err,
            f"{dest} is not published (it has no {MANIFEST_FILE}): the next study "
            f"run with these results, or python -m ftlkit publish, publishes it "
            f"again",
        ) from err


def check_apart(study_dir: str | Path, results: str | Path, option: str) -> None:
    """Refuse (ConfigError naming `option`) a results folder that is the study folder, lies inside it or holds
    it: publishing there would write over the study's own run folders."""
    study_dir, results = Path(study_dir).resolve(), Path(results).resolve()
    where = (
        "is the study folder itself"
        if results == study_dir
        else f"lies inside the study folder {study_dir}"
        if results.is_relative_to(study_dir)
        else f"holds the study folder {study_dir}"
        if study_dir.is_relative_to(results)
        else None
    )
    if where is not None:
        raise ConfigError(
            f"{option}: the results folder {results} {where}; publish into a folder apart from the "
            f"study, e.g. results/<profile>"
        )


def written_before(dest: Path) -> list[str]:
    """The files that an earlier publish of dest wrote there, as its manifest lists them ([] without one)."""
    try:
        return list(json.loads((dest / MANIFEST_FILE).read_text())["files"])
    except (OSError, ValueError, KeyError, TypeError):
        return []


def publish_run(run_dir: str | Path, dest: str | Path) -> Path:
    """Copy a complete run's light files (and a source's weights) into dest, portable (no absolute
    path), the done marker and then the manifest of what it wrote last. The files that an earlier
    publish's manifest lists and this one does not write are removed; no other file of dest ever is.
    A dest that holds a run being trained (a checkpoint, a replay) is refused."""
    from ftlkit.training.run_dir import RunDir  # torch: only where a run is published

    run, dest = RunDir(run_dir), Path(dest)
    if not run.complete:
        raise ConfigError(f"run: {run.path} is not complete (no 'done' marker); only complete runs are published")
    training = [name for name in TRAINING_FILES if (dest / name).exists()]
    if training or dest.resolve() == run.path.resolve():
        raise ConfigError(
            f"to: {dest} holds a run folder of a study ({', '.join(training) or 'the run itself'}), "
            f"not a published run; publish into a results folder apart from the study"
        )
    bases = path_bases(run.path) | {dest.resolve().parent}
    with publishing(dest):
        dest.mkdir(parents=True, exist_ok=True)
        earlier = written_before(dest)
        for name in (MANIFEST_FILE, DONE_FILE):  # an interrupted publish leaves no complete-looking folder
            (dest / name).unlink(missing_ok=True)
        names = [n for n in LIGHT_FILES if (run.path / n).exists()]
        notebook = run.path / NOTEBOOK_FILE
        if notebook.exists() and notebook.stat().st_size < NOTEBOOK_LIMIT and _notebook(notebook):
            names.append(NOTEBOOK_FILE)
        for name in names:
            data = (run.path / name).read_bytes()
            atomic_write_bytes(
                dest / name, portable_text(data.decode(), bases).encode() if name in TEXT_FILES else data
            )
        if read_params(run.path)["kind"] == "source":
            _publish_weights(run, dest / WEIGHTS_FILE)
            names.append(WEIGHTS_FILE)
        names += _publish_videos(run, dest)
        for stale in sorted(set(earlier) - set(names) - {DONE_FILE}):
            (dest / stale).unlink(missing_ok=True)
        atomic_write_bytes(dest / DONE_FILE, b"")
        write_manifest(dest, names + [DONE_FILE])
    return dest


def _publish_videos(run, dest: Path) -> list[str]:
    """The run's videos (ftlkit.training.video.write_publish_videos: seed 0 of every condition), made while its
    checkpoint is there, copied into dest/videos/; their paths relative to dest."""
    from ftlkit.training import video

    if run.has_checkpoint:
        video.write_publish_videos(run.path)
    gifs = sorted(video.video_dir(run.path).glob("*.gif"))
    if gifs:
        video.video_dir(dest).mkdir(exist_ok=True)
    for gif in gifs:
        atomic_write_bytes(video.video_dir(dest) / gif.name, gif.read_bytes())
    return [f"{VIDEOS_DIR}/{gif.name}" for gif in gifs]


def _publish_weights(run, path: Path) -> None:
    import io

    import torch

    buffer = io.BytesIO()
    torch.save(run.agent_weights(), buffer)
    if buffer.tell() >= WEIGHTS_LIMIT:
        raise ConfigError(
            f"run: the weights of {run.path} take {buffer.tell() / 2**20:.1f} MB, over the "
            f"{WEIGHTS_LIMIT / 2**20:.0f} MB that a published source may take"
        )
    atomic_write_bytes(path, buffer.getvalue())


def write_manifest(folder: Path, names: list[str] | None = None) -> None:
    """The manifest of the files `names` in the folder (default: every file, ftlkit.training.run_files.file_entries),
    written atomically."""
    text = json.dumps({"files": file_entries(folder, names)}, indent=1) + "\n"
    atomic_write_bytes(folder / MANIFEST_FILE, text.encode())


def publish_study(study_dir: str | Path, results: str | Path) -> list[str]:
    """Publish every complete run folder directly below study_dir that results lacks (or holds
    without a manifest: an interrupted publish); their names. A published run that does not match its
    manifest is refused (CorruptFileError)."""
    study_dir, results = Path(study_dir), Path(results)
    if not study_dir.is_dir():
        raise ConfigError(f"study: {study_dir} is not a folder")
    check_apart(study_dir, results, "to")
    done = []
    with results_lock(results, "to"):
        for run in sorted(p for p in study_dir.iterdir() if is_complete(p)):
            if not is_published(results / run.name):
                publish_run(run, results / run.name)
                done.append(run.name)
    return done


@contextlib.contextmanager
def results_lock(results: Path, option: str) -> Iterator[None]:
    """Hold the results folder's lock: one study, publish or report writes it at a time (RunLockedError);
    a folder that cannot be written is one line naming `option`, the command's option that gave it.
    The lock file goes when the block ends."""
    from ftlkit.locks import exclusive_lock

    try:
        results.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise write_fault(option, results, err, "nothing was written, rerun") from err
    with exclusive_lock(results / STUDY_LOCK_FILE, f"the results folder {results}", option, remove=True):
        yield


def seal_run(folder: Path) -> None:
    """Give a run published before manifests existed its manifest, once it is checked complete (its
    done marker, light files, readable eval.csv, a source's weights); its text files are made portable
    first."""
    from ftlkit.analysis.load import read_eval_csv

    params = read_params(folder)
    needed = [DONE_FILE, EVAL_FILE, TRAIN_FILE, SESSIONS_FILE] + ([WEIGHTS_FILE] if params["kind"] == "source" else [])
    missing = [name for name in needed if not (folder / name).is_file()]
    if missing:
        raise ConfigError(f"root: {folder} is not a complete published run: it lacks {', '.join(missing)}")
    read_eval_csv(folder / EVAL_FILE)
    if params["kind"] == "source" and not zipfile.is_zipfile(folder / WEIGHTS_FILE):
        raise CorruptFileError(f"{folder / WEIGHTS_FILE}: not a whole torch archive (truncated?)")
    bases = path_bases(folder)
    with publishing(folder):
        for name in (n for n in TEXT_FILES if (folder / n).exists()):
            text = (folder / name).read_text()
            portable = portable_text(text, bases)
            if portable != text:
                atomic_write_bytes(folder / name, portable.encode())
        write_manifest(folder)


def seal_study(results: str | Path) -> list[str]:
    """seal_run for every run folder directly below results that has no manifest; their names."""
    results = Path(results)
    if not results.is_dir():
        raise ConfigError(f"root: {results} is not a folder")
    with results_lock(results, "root"):
        folders = sorted(p for p in results.iterdir() if (p / PARAMS_FILE).exists() and not has_manifest(p))
        for folder in folders:
            seal_run(folder)
    return [f.name for f in folders]
