"""Published files name paths relative to the repository, never the machine that wrote them.

Publishing makes a run's files portable (ftlkit.publish.portable_text); the report names folders
relative to the repository (`repo_relative`); `machine_paths` finds any absolute path left:
tests/test_published_paths.py scans every published study under results/ with it.
"""
from __future__ import annotations

import os
import re
from collections.abc import Iterable
from pathlib import Path

from ftlkit.paths import REPO

# Where this project's machines keep files (repositories, study folders, temporary folders, homes):
# none of these may start a path in a published file.
MACHINE_ROOTS = ("/work/", "/tmp/", "/root/", "/home/")
_NAME_CHARS = r"[\w.+\-]"  # characters that continue a file name: '/work/study2' is not below '/work/study'
_BASE64 = re.compile(r"[A-Za-z0-9+/=]{200,}")  # embedded images and videos: '/tmp/' may occur in them by chance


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
