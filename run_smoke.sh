#!/usr/bin/env bash
# Set up the environment on a fresh machine (a python3.11 venv in .venv with the pinned packages
# of environment.txt and ftlkit editable; skipped when .venv exists: delete it to reinstall) and,
# in a git checkout, the clean filter that keeps the notebooks' outputs out of git (ftlkit/nbclean.py),
# then run the smoke study: 1 source, 2 baselines, 4 transfers and the report, in
# outputs/smoke/ (report.html), whose source run is 02_transfer.ipynb's default. Extra arguments
# go to `python -m ftlkit study`.
set -euo pipefail
cd "$(dirname "$0")"
if [ ! -x .venv/bin/python ]; then
    python3.11 -m venv .venv
    .venv/bin/pip install -q --upgrade pip
    .venv/bin/pip install -q -r environment.txt
    .venv/bin/pip install -q --no-deps -e .
fi
if git rev-parse --is-inside-work-tree >/dev/null 2>&1; then
    python3 ftlkit/nbclean.py --install
fi
.venv/bin/python -m ftlkit study --profile smoke --out outputs/smoke "$@"
echo "the notebooks (Run All works as opened): .venv/bin/jupyter lab (here), then open notebooks/"
