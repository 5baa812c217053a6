"""The package's layout (docs/architecture.md): every module on its floor, imports only down or across a floor,
at most twelve modules at the top level, no file over 450 lines, and the docs' table of floors is this one."""

import ast
import re

import pytest

from ftlkit.paths import REPO

PACKAGE = REPO / "ftlkit"
# docs/architecture.md's floors: a package or a top-level module -> its floor (higher imports lower).
FLOORS = {
    "errors": 0, "paths": 0, "files": 0, "locks": 0, "paper": 0, "cpu": 0, "nbclean": 0,
    "envs": 1, "transfer": 1,
    "config": 2, "configdoc": 2,
    "model": 3,
    "training": 4,
    "analysis": 5,
    "study": 6,
    "investigations": 7,
    "__main__": 8, "notebook": 8,
}  # fmt: skip
MAX_TOP_LEVEL, MAX_LINES = 12, 450


def modules():
    """(dotted name, path) of every module of ftlkit."""
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(REPO).with_suffix("").parts
        yield ".".join(parts[:-1] if parts[-1] == "__init__" else parts), path


def room(name: str) -> str:
    """The package or top-level module a module lives in: ftlkit.model.rssm -> model."""
    return name.split(".")[1] if name != "ftlkit" else "ftlkit"


def imports(name: str, path) -> set[str]:
    """The ftlkit modules that a module imports, at its top or inside functions (relative imports resolved)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(
                    package.split(".")[: len(package.split(".")) - node.level + 1] + ([base] if base else [])
                )
            found |= {base} | {f"{base}.{a.name}" for a in node.names}
    return {m for m in found if m.startswith("ftlkit.")}


def test_every_room_has_a_floor():
    assert {room(name) for name, _ in modules() if name != "ftlkit"} == set(FLOORS)


def test_no_import_goes_up_a_floor():
    up = []
    for name, path in modules():
        if name == "ftlkit":
            continue
        for other in imports(name, path):
            if room(other) in FLOORS and FLOORS[room(other)] > FLOORS[room(name)]:
                up.append(f"{name} (floor {FLOORS[room(name)]}) imports {other} (floor {FLOORS[room(other)]})")
    assert up == []


def test_the_top_level_holds_at_most_twelve_modules():
    top = sorted(p.name for p in PACKAGE.glob("*.py"))
    assert len(top) <= MAX_TOP_LEVEL, top


@pytest.mark.parametrize("folder", ["ftlkit", "tests"])
def test_no_file_is_over_450_lines(folder):
    long = {str(p.relative_to(REPO)): n for p in sorted((REPO / folder).rglob("*.py"))
            if (n := len(p.read_text().splitlines())) > MAX_LINES}  # fmt: skip
    assert long == {}


def test_docs_architecture_md_lists_these_floors():
    """Each row of its table of floors, `| N | where | what |`, names the rooms of floor N as this test has them."""
    text = (REPO / "docs" / "architecture.md").read_text()
    rows = re.findall(r"^\| (\d) \| ([^|]+) \|", text, re.M)
    documented = {}
    for floor, where in rows:
        for item in re.findall(r"`([\w/]+?)(?:\.py|/)?`", where):
            documented[item] = int(floor)
    assert documented == FLOORS
