"""The config reference docs/config.md is the generator's output, and the generator reads every key."""

from __future__ import annotations

import dataclasses

from ftlkit import configdoc
from ftlkit.config import KEYS, PRECISIONS, Config
from ftlkit.paths import REPO
from ftlkit.transfer.plans import PLANS

DOC = REPO / "docs" / "config.md"


def test_config_md_is_up_to_date():
    assert DOC.read_text() == configdoc.render(), "regenerate it: python -m ftlkit.configdoc > docs/config.md"


def test_every_key_has_a_row_with_its_default_and_group():
    keys = configdoc.config_keys()
    assert [k.name for k in keys] == list(KEYS)
    assert all(k.group for k in keys)
    by_name = {k.name: k for k in keys}
    assert by_name["threads"].comment.startswith("CPU threads") and by_name["threads"].group == "run"
    assert by_name["tasks"].default == Config().tasks and by_name["omega"].default is None
    text = configdoc.render()
    for field in dataclasses.fields(Config):
        assert f"| `{field.name}` |" in text


@dataclasses.dataclass
class NewKeys:
    # run
    seed: int = 0
    fresh: str | None = None  # a key added later, with its comment
    # model (NOTES.md section 3); sizes of the networks
    units: list[int] = dataclasses.field(default_factory=lambda: [4, 4])


def test_a_new_key_is_read_with_its_comment_group_and_default():
    keys = configdoc.config_keys(NewKeys)
    assert [(k.name, k.type, k.default, k.comment) for k in keys] == [
        ("seed", "int", 0, ""),
        ("fresh", "str | None", None, "a key added later, with its comment"),
        ("units", "list[int]", [4, 4], ""),
    ]
    assert [k.group for k in keys] == ["run", "run", "model (NOTES.md section 3); sizes of the networks"]
    assert configdoc._title(keys[2].group) == ("Model", "Sizes of the networks.")


def test_allowed_values_come_from_the_checks():
    allowed = configdoc.allowed_values()
    assert allowed["precision"] == PRECISIONS and allowed["plan"] == tuple(PLANS)
    assert "seed" not in allowed


def test_profile_columns_show_what_each_profile_sets():
    names = configdoc.profile_names()
    assert names[0] == "paper" and "grid" not in names
    row = next(line for line in configdoc.render().splitlines() if line.startswith("| `batch_size` |"))
    cells = [c.strip() for c in row.split("|")[1:-1]]
    assert cells[:3] == ["`batch_size`", "`int`", "`50`"]
    assert dict(zip(names, cells[3 : 3 + len(names)]))["smoke"] == "`4`"


def test_notes_outside_the_repository_are_left_out():
    assert configdoc._without_notes("transfer (NOTES.md section 4); source") == "transfer; source"
    assert configdoc._without_notes("threads (0 = all cores)") == "threads (0 = all cores)"
