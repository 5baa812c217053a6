"""The notebooks as git stores them: without outputs, so that Run All and save leave the repository clean.

`python3 ftlkit/nbclean.py < notebook.ipynb` writes the notebook without its outputs, execution
counts and run metadata (papermill's, JupyterLab's): code cells keep their source and their tags
(the `parameters` cell), the notebook its kernelspec and language name. It is git's clean filter
for notebooks/*.ipynb (.gitattributes); `python3 ftlkit/nbclean.py --install` (run_smoke.sh)
registers it in the checkout's git config. The standard library only: git runs it outside the venv.
Executed notebooks with their outputs belong in outputs/ (the study writes them there).
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

FILTER = "nbclean"  # the name .gitattributes gives the filter
COMMAND = "python3 ftlkit/nbclean.py"  # git runs filters in the working tree's top folder


def clean(notebook: dict) -> dict:
    """notebook (nbformat 4 JSON) without outputs, execution counts and metadata but tags, kernelspec and language."""
    for cell in notebook["cells"]:
        tags = cell.get("metadata", {}).get("tags")
        cell["metadata"] = {"tags": tags} if tags else {}
        if cell["cell_type"] == "code":
            cell["outputs"], cell["execution_count"] = [], None
    meta = notebook.get("metadata", {})
    notebook["metadata"] = {**({"kernelspec": meta["kernelspec"]} if "kernelspec" in meta else {}),
                            "language_info": {"name": meta.get("language_info", {}).get("name", "python")}}
    return notebook


def dumps(notebook: dict) -> str:
    """The JSON text as Jupyter writes it (nbformat: indent 1, sorted keys, a final newline)."""
    return json.dumps(notebook, indent=1, sort_keys=True, ensure_ascii=False) + "\n"


def install(repo: Path) -> None:
    """Register the clean filter in the git config of the checkout at repo."""
    subprocess.run(["git", "-C", str(repo), "config", f"filter.{FILTER}.clean", COMMAND], check=True)


def main(argv: list[str]) -> None:
    if argv == ["--install"]:
        install(Path(__file__).resolve().parent.parent)
        return
    sys.stdout.buffer.write(dumps(clean(json.loads(sys.stdin.buffer.read().decode("utf-8")))).encode("utf-8"))


if __name__ == "__main__":
    main(sys.argv[1:])
