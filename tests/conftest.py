import pytest

from ftlkit.experiment import train_run

FAST = {"parallel": False, "threads": 1}


@pytest.fixture(scope="session")
def smoke_source(tmp_path_factory):
    """A finished two-task smoke source run (in-process environments)."""
    out = tmp_path_factory.mktemp("runs") / "source"
    train_run(out, "smoke", ["hopper", "invertedpendulum"], seed=0, overrides={**FAST, "steps": 400},
              progress=False)
    return out
