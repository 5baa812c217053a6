"""Published files name paths relative to the repository, never the machine that wrote them.

A run's executed notebook names the absolute paths of the machine that ran it (papermill's
input_path and output_path, the parameters out and source, in its metadata and in its injected
parameters cell), and so does a transfer's params.yaml (source). Publishing rewrites them
(`published_roots`, `copy_relative`): a path below the study folder names the run's published
copy (results/<profile>/<run>), a path below the repository names itself relative to it.
`machine_paths` finds what is left: tests/test_published_paths.py scans the files of results/ with it.
"""
from __future__ import annotations

import os
import re
from collections.abc import Iterable, Mapping
from pathlib import Path

from ftlkit.paths import REPO

# Where this project's machines keep files (repositories, study folders, temporary folders, homes):
# none of these may start a path in a published file.
MACHINE_ROOTS = ("/work/", "/tmp/", "/root/", "/home/")
REPO_NAME = "."  # the repository itself, in a published path
_NAME_CHARS = r"[\w.+\-]"  # characters that continue a file name: '/work/study2' is not below '/work/study'
_BASE64 = re.compile(r"[A-Za-z0-9+/=]{200,}")  # embedded images and videos: '/tmp/' may occur in them by chance


def repo_relative(path: str | Path) -> str:
    """A folder as published files name it: relative to the repository ('.' for the repository itself),
    or its name alone if it lies outside the repository."""
    path = Path(path).resolve()
    return os.path.relpath(path, REPO) if path.is_relative_to(REPO) else path.name


def published_roots(published: str | Path, study_dir: str | Path | None = None) -> dict[str, str]:
    """{absolute folder: its published name}: the study folder (if given) and the published folder as the
    published folder (repo_relative), the repository as '.'."""
    name = repo_relative(published)
    roots = {str(Path(published).resolve()): name, str(REPO): REPO_NAME}
    if study_dir is not None:
        roots[str(Path(study_dir).resolve())] = name
    return roots


def relative_text(text: str, roots: Mapping[str, str]) -> str:
    """text with every path below a root (the longest root first) renamed by roots; a root's own
    name is the whole path when followed by no file name."""
    for root in sorted(roots, key=len, reverse=True):
        name = roots[root]

        def rename(match: re.Match, name: str = name) -> str:
            if not match.group(1):
                return name
            return "" if name == REPO_NAME else f"{name}/"

        text = re.sub(re.escape(root.rstrip("/")) + rf"(/|(?!{_NAME_CHARS}))", rename, text)
    return text


def copy_relative(source: str | Path, dest: str | Path, roots: Mapping[str, str]) -> Path:
    """Copy a text file (UTF-8), its paths renamed by relative_text."""
    dest = Path(dest)
    dest.write_text(relative_text(Path(source).read_text(encoding="utf-8"), roots), encoding="utf-8")
    return dest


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
