"""A run's TensorBoard events hold the numbers of its train.csv and eval.csv; its progress bar stops at its budget."""

import re

import pandas as pd
import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from ftlkit.model.dreamer import METRICS
from ftlkit.training import board
from ftlkit.training.experiment import train_run
from ftlkit.training.run_files import TENSORBOARD_DIR

from conftest import FAST


def events(run):
    accumulator = EventAccumulator(str(run / TENSORBOARD_DIR))
    accumulator.Reload()
    return accumulator


def test_every_train_csv_metric_has_its_group():
    assert set(METRICS) <= set(board.TAGS)


def test_a_smoke_runs_events_hold_its_losses_and_returns(smoke_source):
    tb = events(smoke_source)
    train, evals = pd.read_csv(smoke_source / "train.csv"), pd.read_csv(smoke_source / "eval.csv")
    for name in ("model_loss", "actor_loss", "value_loss", "kl", "policy_std", "update_s", "episode_return"):
        scalars = tb.Scalars(f"{board.TAGS[name]}/{name}")
        assert [e.step for e in scalars] == train["step"].tolist()
        assert [e.value for e in scalars] == pytest.approx(train[name].tolist(), rel=1e-6)
    means = evals.groupby(["task", "step"])["return"].mean()
    for task in ("hopper", "invertedpendulum"):
        scalars = tb.Scalars(f"eval/{task}")
        assert [e.step for e in scalars] == means[task].index.tolist()
        assert [e.value for e in scalars] == pytest.approx(means[task].tolist(), rel=1e-6)
    assert "run/text_summary" in tb.Tags()["tensors"]


def test_a_transfers_omega_is_in_its_run_text():
    params = {
        "kind": "transfer",
        "tasks": ["walker2d"],
        "seed": 1,
        "steps": 600,
        "profile": "smoke",
        "plan": "paper",
        "omega": 0.3,
        "source_kind": "source",
        "source_tasks": ["hopper", "ant"],
    }
    assert "plan paper, omega 0.3, from a source run on hopper, ant" in board.run_text(params)


def test_the_train_bar_ends_at_its_total_and_never_past_it(tmp_path, capsys):
    train_run(tmp_path / "run", "smoke", ["hopper"], seed=0, overrides={**FAST, "steps": 150}, progress=True)
    counts = [(int(n), int(total)) for n, total in re.findall(r"(\d+)/(\d+) \[", capsys.readouterr().err)]
    assert counts and all(n <= total == 150 for n, total in counts)
    assert counts[-1] == (150, 150)
    assert pd.read_csv(tmp_path / "run" / "eval.csv")["step"].max() > 150  # the last episode ended past the budget
