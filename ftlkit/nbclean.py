"""The notebooks as git stores them: without outputs, so that Run All and save leave the repository clean.

`python3 ftlkit/nbclean.py < notebook.ipynb` writes the notebook without its outputs, execution
counts, run metadata (papermill's, JupyterLab's, the widgets' state) and papermill's injected
parameters cell: code cells keep their source and their tags (the `parameters` cell), the notebook
its kernelspec and language name. It is git's clean filter for notebooks/*.ipynb (.gitattributes);
`python3 ftlkit/nbclean.py --install` (run_smoke.sh) registers it in the checkout's git config and
makes the venv's JupyterLab call `post_save` after each save. The standard library only: git runs
it outside the venv. Executed copies belong in outputs/ or under a name that .gitignore ignores.

git trusts a file whose size differs from the size recorded at `git add` to be modified, without
running the filter: a notebook saved in place with its outputs shows as modified in `git status`
though the filter strips it back to the committed text. `refresh` (JupyterLab: `post_save`; papermill onto a
notebook itself: ftlkit's papermill plugin; by hand: `python3 ftlkit/nbclean.py --refresh X.ipynb`) records the
saved file's size and time in git's index where its cleaned text is the indexed one, and leaves a
notebook whose code changed as modified. `--check NOTEBOOK...` (pre-commit's hook) fails on a notebook
whose staged text is not clean: one added in a checkout without the filter.

Why not nbstripout: it strips by a list of keys to remove, this filter keeps a list of keys to keep. So
papermill's empty `"tags": []` on every cell (and any other tool's metadata nbstripout does not list)
survive nbstripout, and a notebook executed in place by papermill does not clean back to its committed
text; nor has nbstripout the index refresh or JupyterLab's post-save hook (docs/development.md).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

FILTER = "nbclean"  # the name .gitattributes gives the filter
COMMAND = "python3 ftlkit/nbclean.py"  # git runs filters in the working tree's top folder
INJECTED = "injected-parameters"  # the tag of the cell that papermill adds with the parameters given
HOOK = "ftlkit.nbclean.post_save"  # JupyterLab's post-save hook (FileContentsManager.post_save_hook)
LAB_CONFIG = Path(".venv/etc/jupyter/jupyter_server_config.d/ftlkit-nbclean.json")  # the venv's, below the checkout


def clean(notebook: dict) -> dict:
    """notebook (nbformat 4 JSON) without papermill's injected cell, outputs, execution counts and
    metadata but tags, kernelspec and language."""
    notebook["cells"] = [c for c in notebook["cells"] if INJECTED not in c.get("metadata", {}).get("tags", [])]
    for cell in notebook["cells"]:
        tags = cell.get("metadata", {}).get("tags")
        cell["metadata"] = {"tags": tags} if tags else {}
        if cell["cell_type"] == "code":
            cell["outputs"], cell["execution_count"] = [], None
    meta = notebook.get("metadata", {})
    notebook["metadata"] = {
        **({"kernelspec": meta["kernelspec"]} if "kernelspec" in meta else {}),
        "language_info": {"name": meta.get("language_info", {}).get("name", "python")},
    }
    return notebook


def dumps(notebook: dict) -> str:
    """The JSON text as Jupyter writes it (nbformat: indent 1, sorted keys, a final newline)."""
    return json.dumps(notebook, indent=1, sort_keys=True, ensure_ascii=False) + "\n"


def install(repo: Path) -> None:
    """Register the clean filter in the git config of the checkout at repo and, where the checkout has
    its venv, the post-save hook in the venv's JupyterLab config."""
    subprocess.run(["git", "-C", str(repo), "config", f"filter.{FILTER}.clean", COMMAND], check=True)
    if (repo / LAB_CONFIG.parts[0]).is_dir():
        (repo / LAB_CONFIG).parent.mkdir(parents=True, exist_ok=True)
        (repo / LAB_CONFIG).write_text(json.dumps({"FileContentsManager": {"post_save_hook": HOOK}}, indent=1) + "\n")


def _git(folder: Path, *args: str) -> str:
    return subprocess.run(["git", "-C", str(folder), *args], capture_output=True, text=True, check=True).stdout.strip()


def refresh(path: str | Path) -> bool:
    """Record the notebook's stat in git's index where git stores it as it is indexed (its cleaned text
    hashes to the index's blob): git status then shows it unchanged. Whether it did; never stages a change."""
    path = Path(path).resolve()
    try:
        indexed = _git(path.parent, "ls-files", "--stage", "--", path.name).split()
        if not indexed or _git(path.parent, "hash-object", "--", path.name) != indexed[1]:
            return False  # untracked, or its code changed: git status shows it
        _git(path.parent, "update-index", "-q", "--", path.name)
    except (OSError, subprocess.CalledProcessError):
        return False  # not in a git checkout, or no git
    return True


def staged_clean(path: str | Path) -> bool:
    """Whether the notebook's staged text (git's index) is what the filter makes of it."""
    path = Path(path).resolve()
    shown = ["git", "-C", str(path.parent), "show", f":./{path.name}"]
    text = subprocess.run(shown, capture_output=True, check=True).stdout.decode("utf-8")
    return dumps(clean(json.loads(text))) == text


def post_save(model: dict, os_path: str, contents_manager=None, **kwargs) -> None:
    """JupyterLab's post-save hook: refresh a saved notebook (refresh)."""
    if model.get("type") == "notebook":
        refresh(os_path)


def main(argv: list[str]) -> None:
    if argv == ["--install"]:
        install(Path(__file__).resolve().parent.parent)
        return
    if argv[:1] == ["--check"]:
        dirty = [path for path in argv[1:] if not staged_clean(path)]
        for path in dirty:
            print(
                f"{path}: staged with outputs or run metadata; install the filter (python3 ftlkit/nbclean.py "
                f"--install) and add it again"
            )
        sys.exit(1 if dirty else 0)
    if argv[:1] == ["--refresh"]:
        for path in argv[1:]:
            print(f"{path}: {'unchanged for git' if refresh(path) else 'left as git sees it'}")
        return
    sys.stdout.buffer.write(dumps(clean(json.loads(sys.stdin.buffer.read().decode("utf-8")))).encode("utf-8"))


if __name__ == "__main__":
    main(sys.argv[1:])
