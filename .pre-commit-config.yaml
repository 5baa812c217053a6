# pre-commit's hooks, each a tool that environment.txt installs into the venv: nothing is downloaded when
# they run. Set up once with the venv active (source .venv/bin/activate): pre-commit install.
# By hand on every file: pre-commit run --all-files (docs/development.md).
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check
        entry: ruff check --force-exclude
        language: system
        types_or: [python, pyi]
      - id: ruff-format
        name: ruff format
        entry: ruff format --force-exclude
        language: system
        types_or: [python, pyi]
      - id: mypy
        name: mypy (ftlkit/, pyproject.toml's [tool.mypy])
        entry: mypy
        language: system
        pass_filenames: false
        files: ^(ftlkit/.*\.py|pyproject\.toml)$
      - id: nbclean
        name: notebooks staged without outputs (ftlkit/nbclean.py, git's clean filter)
        entry: python3 ftlkit/nbclean.py --check
        language: system
        files: ^notebooks/.*\.ipynb$
      - id: check-added-large-files
        name: no large file added
        # a published source's weights.pt (6.2 MB) is the largest file a study publishes
        entry: check-added-large-files --maxkb=8192
        language: system
      - id: check-merge-conflict
        name: no merge-conflict markers
        entry: check-merge-conflict
        language: system
        types: [text]
