"""Git stores the notebooks without outputs: the clean filter, and a checkout that stays clean after Run All and save."""
import json
import shutil
import subprocess
import sys
from pathlib import Path

import nbformat
import pytest

from ftlkit import nbclean
from ftlkit.paths import REPO

NOTEBOOKS = sorted((REPO / "notebooks").glob("*.ipynb"))


def executed(path: Path) -> str:
    """The notebook at path as JupyterLab saves it after Run All: outputs, counts and run metadata."""
    nb = nbformat.read(path, as_version=4)
    for i, cell in enumerate(nb.cells):
        cell.metadata["execution"] = {"iopub.status.busy": "2025-01-01T00:00:00"}
        if cell.cell_type == "code":
            cell.execution_count = i + 1
            cell.outputs = [nbformat.v4.new_output("stream", name="stdout", text="é 2 MB of output\n")]
    nb.metadata["language_info"] = {"name": "python", "version": "3.11.9", "mimetype": "text/x-python"}
    nb.metadata["papermill"] = {"duration": 1.0}
    return nbformat.writes(nb) + "\n"


def run_filter(text: str, cwd: Path) -> str:
    return subprocess.run(nbclean.COMMAND.split(), input=text.encode(), capture_output=True, check=True,
                          cwd=cwd).stdout.decode()


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_the_clean_filter_strips_an_executed_notebook_back_to_the_committed_one(path):
    assert run_filter(executed(path), REPO) == path.read_text(encoding="utf-8")  # byte for byte
    assert run_filter(path.read_text(encoding="utf-8"), REPO) == path.read_text(encoding="utf-8")


def test_the_repository_names_the_filter_and_ignores_checkpoints():
    assert f"notebooks/*.ipynb filter={nbclean.FILTER}" in (REPO / ".gitattributes").read_text().splitlines()
    assert ".ipynb_checkpoints/" in (REPO / ".gitignore").read_text().splitlines()
    assert "ftlkit/nbclean.py --install" in (REPO / "run_smoke.sh").read_text()


@pytest.mark.skipif(shutil.which("git") is None, reason="no git")
def test_run_all_and_save_leaves_a_checkout_clean(tmp_path):
    """A git repository set up as run_smoke.sh sets up the checkout: saving executed notebooks changes
    nothing git would store (git status may list the file by its size until `git add` refreshes it)."""
    git = lambda *args: subprocess.run(["git", "-C", str(tmp_path), *args], capture_output=True, text=True,  # noqa: E731
                                       check=True).stdout
    git("init", "-q")
    (tmp_path / "ftlkit").mkdir()
    shutil.copy(REPO / "ftlkit" / "nbclean.py", tmp_path / "ftlkit")
    for name in (".gitattributes", ".gitignore"):
        shutil.copy(REPO / name, tmp_path)
    (tmp_path / "notebooks").mkdir()
    shutil.copy(NOTEBOOKS[0], tmp_path / "notebooks")
    subprocess.run([sys.executable, str(tmp_path / "ftlkit" / "nbclean.py"), "--install"], check=True)
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "-c", "commit.gpgsign=false", "commit", "-q", "-m", "notebooks")
    saved = tmp_path / "notebooks" / NOTEBOOKS[0].name
    saved.write_text(executed(NOTEBOOKS[0]), encoding="utf-8")
    (tmp_path / "notebooks" / ".ipynb_checkpoints").mkdir()
    (tmp_path / "notebooks" / ".ipynb_checkpoints" / "a-checkpoint.ipynb").write_text("{}")
    assert "cell" in saved.read_text() and "2 MB of output" in saved.read_text()
    assert git("diff") == ""
    git("add", "-A")
    assert git("status", "--porcelain") == ""
    assert json.loads(git("show", f"HEAD:notebooks/{NOTEBOOKS[0].name}"))["cells"][1].get("outputs", []) == []
