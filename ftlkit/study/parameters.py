"""A notebook's parameters after papermill's injection, checked and resolved against the project root."""

from __future__ import annotations

import os
from pathlib import Path
from types import SimpleNamespace
from typing import Any

from ftlkit.config import PROFILE_SUFFIXES, coerce
from ftlkit.errors import ConfigError
from ftlkit.paths import project_path


def _type_name(annotation: Any) -> tuple[str, bool]:
    """(type name, whether None is allowed) of a parameter annotation: float, 'Optional[int]', ..."""
    text = annotation if isinstance(annotation, str) else annotation.__name__
    if text.startswith("Optional[") and text.endswith("]"):
        return text[len("Optional["):-1], True
    return text, False


def _parameter_value(name: str, value: Any, annotation: Any) -> Any:
    """A papermill value converted to the declared type (config.coerce), or a ConfigError."""
    kind, optional = _type_name(annotation)
    if kind in ("path", "profile") and value is not None:  # relative: to the project root, wherever the kernel runs
        if not isinstance(value, (str, os.PathLike)):
            raise ConfigError(f"{name}: expected {'None or ' if optional else ''}a {kind}; got {value!r}")
        return project_path(value) if kind == "path" else project_profile(str(value))
    return coerce(name, value, "str" if kind in ("path", "profile") else kind, optional)


def notebook_parameters(namespace: dict[str, Any], before: set[str]) -> SimpleNamespace:
    """A notebook's parameters after papermill's injection, checked; raises a ConfigError naming the parameter.

    The `parameters` cell declares each parameter with a type annotation (`omega: float = 0.2`);
    papermill injects the given values as plain assignments after it, also for names the
    notebook does not declare (it only warns). `before` is set(globals()) from the cell before
    the parameters cell: every new public name must be a declared parameter.

    A `"path"` parameter becomes an absolute Path, a relative one taken against the project root
    (paths.project_path); a `"profile"` one stays a name from params/ or becomes an absolute YAML
    path (project_profile). So a notebook runs alike from JupyterLab (whose kernel starts in
    notebooks/), from papermill at the repository root or with any --cwd.
    """
    declared = namespace.get("__annotations__", {})
    unknown = sorted(n for n in set(namespace) - before if not n.startswith("_") and n not in declared)
    if unknown:
        raise ConfigError(f"unknown notebook parameter(s) {', '.join(unknown)}; allowed: {', '.join(declared)}")
    return SimpleNamespace(**{name: _parameter_value(name, namespace[name], annotation)
                              for name, annotation in declared.items()})


def project_profile(profile: str) -> str:
    """A run config: a name from params/ as given; a YAML file's path, relative to the project root
    like every notebook path, made absolute."""
    return str(project_path(profile)) if Path(profile).suffix in PROFILE_SUFFIXES else profile
