"""The config reference, generated from `Config` and the profiles: `python -m ftlkit.configdoc > docs/config.md`.

Each key's name, type and default come from the `Config` dataclass, its meaning from the
comment on its line, its group from the comment line above it (`# run`, `# environment`, ...);
its allowed values from the `_choice` checks of `validate` (and the task registry for `tasks`);
each profile's column shows the values that `params/<profile>.yaml` sets (blank: the default),
its description is the file's leading comment and its line comments are listed as notes.
`tests/test_configdoc.py` fails when docs/config.md differs from what this prints.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import io
import re
import tokenize
from typing import Any

from ftlkit import config
from ftlkit.config import PARAMS_DIR, Config, make_config, profile_path, read_yaml
from ftlkit.envs.registry import TASK_NAMES

GRID_NAME = "grid"  # params/grid.yaml holds the study grids, not a profile


@dataclasses.dataclass(frozen=True)
class Key:
    name: str
    type: str
    default: Any
    comment: str  # the comment on the field's line, "" if none
    group: str  # the comment line above the field's group: "title; note"


def profile_names() -> list[str]:
    """The profiles of params/ (the grid file excluded), the largest budget first."""
    names = [p.stem for p in PARAMS_DIR.glob("*.yaml") if p.stem != GRID_NAME]
    return sorted(names, key=lambda name: (-make_config(name).steps, name))


def _without_notes(text: str) -> str:
    """Comment text without its references to notes kept outside the repository: "(NOTES.md section 3)"."""
    return re.sub(r"\s*\([^()]*\.md\b[^()]*\)", "", text)


def _comments(source: str) -> dict[int, tuple[str, bool]]:
    """Line number -> (comment text, whether the comment is the whole line)."""
    out = {}
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            whole = not tok.line[: tok.start[1]].strip()
            out[tok.start[0]] = (tok.string.lstrip("#").strip(), whole)
    return out


def config_keys(cls: type = Config) -> list[Key]:
    """The fields of a config dataclass in their order, with the comments of the class's source."""
    source = inspect.getsource(cls)
    comments = _comments(source)
    (definition,) = ast.parse(source).body
    assert isinstance(definition, ast.ClassDef)
    lines = {
        node.target.id: node.lineno
        for node in definition.body
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
    }
    keys, group = [], ""
    for field in dataclasses.fields(cls):
        line = lines[field.name]
        headers = [text for n, (text, whole) in comments.items() if whole and n < line]
        group = headers[-1] if headers else group
        text, whole = comments.get(line, ("", True))
        default = field.default
        if default is dataclasses.MISSING and field.default_factory is not dataclasses.MISSING:
            default = field.default_factory()
        keys.append(Key(field.name, str(field.type), default, "" if whole else text, group))
    return keys


def allowed_values() -> dict[str, tuple]:
    """Key -> the values config.py allows it: each `_choice("key", value, CONSTANT)` call's constant."""
    calls = [
        node
        for node in ast.walk(ast.parse(inspect.getsource(config)))
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "_choice"
    ]
    found = {
        str(call.args[0].value): getattr(config, call.args[2].id)
        for call in calls
        if isinstance(call.args[0], ast.Constant) and isinstance(call.args[2], ast.Name)
    }
    return {"tasks": TASK_NAMES, **found}


def _sentence(text: str) -> str:
    return text[:1].upper() + text[1:]


def _title(group: str) -> tuple[str, str]:
    """A group comment "title; note" -> ("Title", "Note.")."""
    title, _, note = _without_notes(group).partition(";")
    note = note.strip()
    return _sentence(title.strip()), _sentence(note) + "." if note else ""


def _value(value: Any) -> str:
    """A value as it is written in YAML and `--set` (null, true, [a, b])."""
    if value is None:
        return "`null`"
    if isinstance(value, bool):
        return f"`{str(value).lower()}`"
    if isinstance(value, list):
        return f"`[{', '.join(map(str, value))}]`"
    return f"`{value}`"


def _cell(text: str) -> str:
    """Text in a Markdown table cell (a bare | would end the cell)."""
    return text.replace("|", "\\|")


def _profile_header(lines: list[str]) -> str:
    """A profile's leading comment lines, joined."""
    text = []
    for line in lines:
        if not line.startswith("#"):
            break
        text.append(line.lstrip("#").strip())
    return _without_notes(" ".join(text))


def _profile_notes(lines: list[str]) -> list[tuple[str, str]]:
    """(key, comment) for each `key: value  # comment` line of a profile."""
    found = (re.match(r"^(\w+):[^#]*#\s*(.+)$", line) for line in lines)
    return [(m.group(1), _without_notes(m.group(2))) for m in found if m]


def render() -> str:
    """The whole reference as Markdown."""
    profiles = profile_names()
    resolved = {p: make_config(p).to_dict() for p in profiles}
    set_by = {p: read_yaml(profile_path(p)).keys() for p in profiles}
    lines = {p: profile_path(p).read_text().splitlines() for p in profiles}
    out = [
        "# Config reference",
        "",
        "Generated from `Config` (ftlkit/config.py) and the profiles (params/*.yaml) by",
        "`python -m ftlkit.configdoc > docs/config.md`; do not edit by hand. Every key can be set in a",
        "profile, a YAML file given to `--params`, `--set key=value` on the command line, and a",
        "notebook's `overrides`. A profile column shows the values that profile sets; blank: the default.",
        "",
        "## Profiles",
        "",
    ]
    out += [f"- `{p}` (params/{p}.yaml): {_profile_header(lines[p])}" for p in profiles]
    allowed = allowed_values()
    head = "| key | type | default | " + " | ".join(f"`{p}`" for p in profiles) + " | allowed | meaning |"
    rule = "|" + "---|" * (5 + len(profiles))
    group = None
    for key in config_keys():
        if key.group != group:
            group = key.group
            title, note = _title(group)
            out += ["", f"## {title}", ""] + ([note, ""] if note else []) + [head, rule]
        cells = [_value(resolved[p][key.name]) if key.name in set_by[p] else "" for p in profiles]
        choices = ", ".join(f"`{v}`" for v in allowed.get(key.name, ()))
        out.append(
            f"| `{key.name}` | {_cell(f'`{key.type}`')} | {_value(key.default)} | "
            + " | ".join(cells)
            + f" | {choices} | {_cell(_without_notes(key.comment))} |"
        )
    notes = [f"- `{p}`, `{key}`: {text}" for p in profiles for key, text in _profile_notes(lines[p])]
    if notes:
        out += ["", "## Notes in the profiles", ""] + notes
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    print(render(), end="")
