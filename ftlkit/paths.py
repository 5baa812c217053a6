"""Where the project lives, and the paths that published files name.

Relative paths in notebooks and on the command line resolve against the project root
(`project_path`), so a notebook runs the same from JupyterLab (kernel in notebooks/), from
papermill at the repository root or with --cwd notebooks.

Published files name paths relative to the repository, never the machine that wrote them:
publishing makes a run's files portable (ftlkit.study.publish.portable_text); the report names
folders relative to the repository (`repo_relative`); `machine_paths` finds any absolute path left:
tests/test_published_paths.py scans every published study under results/ with it.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

# Where this project's machines keep files (repositories, study folders, temporary folders, homes):
# none of these may start a path in a published file.
MACHINE_ROOTS = ("/work/", "/tmp/", "/root/", "/home/")
_NAME_CHARS = r"[\w.+\-]"  # characters that continue a file name: '/work/study2' is not below '/work/study'
_BASE64 = re.compile(r"[A-Za-z0-9+/=]{200,}")  # embedded images and videos: '/tmp/' may occur in them by chance


def project_path(path: str | os.PathLike[str]) -> Path:
    """An absolute path as given; a relative one against the project root (the repository)."""
    path = Path(path).expanduser()
    return path if path.is_absolute() else REPO / path


def repo_relative(path: str | Path) -> str:
    """A folder as published files name it: relative to the repository ('.' for the repository itself),
    or its name alone if it lies outside the repository."""
    path = Path(path).resolve()
    return os.path.relpath(path, REPO) if path.is_relative_to(REPO) else path.name


def machine_paths(files: Iterable[str | Path], prefixes: tuple[str, ...] = MACHINE_ROOTS) -> list[str]:
    """'file: path' for every absolute path starting with one of prefixes in the files (one that is not
    UTF-8 text, e.g. a GIF or weights, is skipped, and so is base64 data)."""
    pattern = re.compile("(?<![\\w.])(?:" + "|".join(map(re.escape, prefixes)) + rf")(?:{_NAME_CHARS}|/)*")
    found = []
    for path in sorted(map(Path, files)):
        try:
            text = _BASE64.sub("", path.read_text(encoding="utf-8"))
        except UnicodeDecodeError:
            continue
        found += [f"{path}: {match}" for match in dict.fromkeys(pattern.findall(text))]
    return found
