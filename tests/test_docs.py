"""The docs name the code as it is: every ftlkit/... path and ftlkit.module.name that README.md and docs/ mention
exists (docs/README.md: the index of docs/ lists each of its files)."""

import ast
import re
from functools import cache

import pytest

from ftlkit.paths import REPO

DOCS = sorted([REPO / "README.md", *(REPO / "docs").rglob("*.md")])
PATH = re.compile(r"(?<![\w./-])ftlkit/[\w/]+\.(?:py|csv)\b")
DOTTED = re.compile(r"(?<![\w./-])ftlkit(?:\.\w+)+")


@cache
def names_defined(path) -> frozenset[str]:
    """The names a module defines at its top and in its classes (functions, classes, assignments, imports)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            names |= {n.id for t in targets for n in ast.walk(t) if isinstance(n, ast.Name)}
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names |= {(a.asname or a.name).split(".")[0] for a in node.names}
    return frozenset(names)


def module_file(parts: list[str]):
    """The file of module ftlkit.<parts>, or None."""
    base = REPO.joinpath(*parts)
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.exists():
            return candidate
    return None


def resolves(dotted: str) -> bool:
    """ftlkit.a.b.c: the longest prefix that is a module, the rest names defined in it (a class's attribute too)."""
    parts = dotted.rstrip(".").split(".")
    for cut in range(len(parts), 0, -1):
        path = module_file(parts[:cut])
        if path is not None:
            rest = parts[cut:]
            return all(name in names_defined(path) for name in rest)
    return False


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(REPO)))
def test_every_module_a_doc_names_exists(doc):
    text = doc.read_text()
    missing = sorted({p for p in PATH.findall(text) if not (REPO / p).exists()})
    missing += sorted({d for d in DOTTED.findall(text) if not resolves(d)})
    assert missing == [], f"{doc.name} names code that is not there"


def test_the_docs_index_lists_every_doc():
    index = (REPO / "docs" / "README.md").read_text()
    listed = set(re.findall(r"^\| \[([\w/.-]+)\]\(", index, re.M))
    files = {str(p.relative_to(REPO / "docs")) for p in (REPO / "docs").rglob("*.md")} - {"README.md"}
    assert listed == files
