"""Git stores the notebooks without outputs: the clean filter, and a clone that stays clean after Run All and save
in JupyterLab, after papermill onto the notebook itself, and beside executed copies."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import nbformat
import papermill
import pytest

from ftlkit import nbclean
from ftlkit.paths import REPO

NOTEBOOKS = sorted((REPO / "notebooks").glob("*.ipynb"))


def executed(path: Path) -> str:
    """The notebook at path as JupyterLab saves it after Run All, papermill's parameters injected before:
    outputs, counts, run metadata, the widgets' state."""
    nb = nbformat.read(path, as_version=4)
    injected = nbformat.v4.new_code_cell("omega = 0.3\n", metadata={"tags": [nbclean.INJECTED]})
    nb.cells.insert(next(i for i, c in enumerate(nb.cells) if "parameters" in c.metadata.get("tags", [])) + 1, injected)
    for i, cell in enumerate(nb.cells):
        cell.metadata["execution"] = {"iopub.status.busy": "2025-01-01T00:00:00"}
        if cell.cell_type == "code":
            cell.execution_count = i + 1
            cell.outputs = [nbformat.v4.new_output("stream", name="stdout", text="é 2 MB of output\n")]
    nb.metadata["language_info"] = {"name": "python", "version": "3.11.9", "mimetype": "text/x-python"}
    nb.metadata["papermill"] = {"duration": 1.0}
    nb.metadata["widgets"] = {"application/vnd.jupyter.widget-state+json": {"state": {}, "version_major": 2}}
    return nbformat.writes(nb) + "\n"


def run_filter(text: str, cwd: Path) -> str:
    return subprocess.run(
        nbclean.COMMAND.split(), input=text.encode(), capture_output=True, check=True, cwd=cwd
    ).stdout.decode()


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_the_clean_filter_strips_an_executed_notebook_back_to_the_committed_one(path):
    assert run_filter(executed(path), REPO) == path.read_text(encoding="utf-8")  # byte for byte
    assert run_filter(path.read_text(encoding="utf-8"), REPO) == path.read_text(encoding="utf-8")


def test_the_repository_names_the_filter_and_ignores_checkpoints():
    assert f"notebooks/*.ipynb filter={nbclean.FILTER}" in (REPO / ".gitattributes").read_text().splitlines()
    assert ".ipynb_checkpoints/" in (REPO / ".gitignore").read_text().splitlines()
    assert "ftlkit/nbclean.py --install" in (REPO / "run_smoke.sh").read_text()


def git_in(folder: Path):
    return lambda *args: (
        subprocess.run(["git", "-C", str(folder), *args], capture_output=True, text=True, check=True).stdout
    )


@pytest.fixture
def clone(tmp_path):
    """A clone of this repository set up as run_smoke.sh sets up a checkout (the filter installed), with the
    working tree's notebooks, filter and ignore rules committed."""
    folder = tmp_path / "clone"
    subprocess.run(["git", "clone", "-q", str(REPO), str(folder)], check=True)
    for name in ["ftlkit/nbclean.py", ".gitattributes", ".gitignore"] + [f"notebooks/{p.name}" for p in NOTEBOOKS]:
        shutil.copy(REPO / name, folder / name)
    subprocess.run([sys.executable, str(folder / "ftlkit" / "nbclean.py"), "--install"], check=True)
    git = git_in(folder)
    git("add", "-A")
    git(
        "-c",
        "user.name=t",
        "-c",
        "user.email=t@t",
        "-c",
        "commit.gpgsign=false",
        "commit",
        "-q",
        "--allow-empty",
        "-m",
        "the working tree's notebooks",
    )
    assert git("status", "--porcelain") == ""
    return folder


@pytest.mark.skipif(shutil.which("git") is None, reason="no git")
def test_a_notebook_saved_in_place_leaves_git_status_clean(clone):
    git = git_in(clone)
    saved = clone / "notebooks" / NOTEBOOKS[1].name
    saved.write_text(executed(NOTEBOOKS[1]), encoding="utf-8")  # Run All and save, in JupyterLab
    assert "2 MB of output" in saved.read_text() and git("diff") == ""
    assert git("status", "--porcelain") != ""  # git's size check, before the hook
    nbclean.post_save({"type": "notebook"}, str(saved))  # what JupyterLab calls after saving
    assert git("status", "--porcelain") == "" and "2 MB of output" in saved.read_text()  # outputs kept on disk
    papermill.execute_notebook(str(saved), str(saved), parameters={"omega": 0.5}, prepare_only=True)
    assert nbclean.INJECTED in saved.read_text()  # papermill onto the notebook itself, not executed
    subprocess.run(
        ["python3", "ftlkit/nbclean.py", "--refresh", f"notebooks/{saved.name}"],
        cwd=clone,
        check=True,
        capture_output=True,
    )
    assert git("status", "--porcelain") == ""
    (clone / "notebooks" / "out.ipynb").write_text(executed(NOTEBOOKS[1]), encoding="utf-8")  # an executed copy
    (clone / "notebooks" / ".ipynb_checkpoints").mkdir()
    (clone / "notebooks" / ".ipynb_checkpoints" / "a-checkpoint.ipynb").write_text("{}")
    assert git("status", "--porcelain", "--untracked-files=all") == ""
    assert json.loads(git("show", f"HEAD:notebooks/{saved.name}"))["cells"][1].get("outputs", []) == []


@pytest.mark.skipif(shutil.which("git") is None, reason="no git")
def test_a_notebook_whose_code_changed_stays_modified_after_the_hook(clone):
    git = git_in(clone)
    saved = clone / "notebooks" / NOTEBOOKS[0].name
    saved.write_text(
        executed(NOTEBOOKS[0]).replace(
            "from ftlkit import notebook as nb", "from ftlkit import notebook as nb  # edited"
        ),
        encoding="utf-8",
    )
    assert not nbclean.refresh(saved)
    assert git("status", "--porcelain") == f" M notebooks/{saved.name}\n"


def test_install_gives_the_venvs_jupyterlab_the_hook(tmp_path):
    from jupyter_server.services.contents.filemanager import FileContentsManager

    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    (tmp_path / ".venv").mkdir()
    nbclean.install(tmp_path)
    config = json.loads((tmp_path / nbclean.LAB_CONFIG).read_text())
    manager = FileContentsManager(post_save_hook=config["FileContentsManager"]["post_save_hook"])
    assert manager.post_save_hook is nbclean.post_save


@pytest.mark.skipif(shutil.which("git") is None, reason="no git")
def test_the_check_refuses_a_notebook_staged_without_the_filter(clone):
    """pre-commit's hook (nbclean --check): a clean staged notebook passes; one added with its outputs, the filter
    bypassed (a checkout that never ran --install), fails, naming it."""
    git = git_in(clone)
    name = f"notebooks/{NOTEBOOKS[1].name}"
    check = [sys.executable, "ftlkit/nbclean.py", "--check", name]
    assert subprocess.run(check, cwd=clone, capture_output=True).returncode == 0
    (clone / name).write_text(executed(NOTEBOOKS[1]), encoding="utf-8")
    blob = git("hash-object", "-w", "--no-filters", name).strip()
    git("update-index", "--cacheinfo", f"100644,{blob},{name}")
    result = subprocess.run(check, cwd=clone, capture_output=True, text=True)
    assert result.returncode == 1 and f"{name}: staged with outputs" in result.stdout


TINY = nbformat.v4.new_notebook(
    cells=[
        nbformat.v4.new_code_cell("omega = 0.2", metadata={"tags": ["parameters"]}),
        nbformat.v4.new_code_cell("print('omega is', omega)"),
    ],
    metadata={"kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"}},
)


@pytest.mark.skipif(shutil.which("git") is None, reason="no git")
def test_papermill_onto_the_notebook_itself_leaves_git_status_clean(clone):
    """papermill's command line executing a tracked notebook onto itself (ftlkit's papermill plugin refreshes
    git's index after the engine's last write): outputs on disk, nothing modified in git status."""
    git = git_in(clone)
    name = "notebooks/09_tiny.ipynb"
    (clone / name).write_text(nbclean.dumps(nbclean.clean(json.loads(nbformat.writes(TINY)))), encoding="utf-8")
    git("add", name)
    git("-c", "user.name=t", "-c", "user.email=t@t", "-c", "commit.gpgsign=false", "commit", "-q", "-m", "tiny")
    papermill_cli = str(Path(sys.executable).parent / "papermill")
    subprocess.run(
        [papermill_cli, "--no-progress-bar", "09_tiny.ipynb", "09_tiny.ipynb", "-p", "omega", "0.5"],
        cwd=clone / "notebooks",
        check=True,
        capture_output=True,
        timeout=300,
    )
    text = (clone / name).read_text()
    assert "omega is 0.5" in text and nbclean.INJECTED in text  # executed, saved in place
    assert git("status", "--porcelain") == ""
