"""Tests of the parity study's peer (scripts/peer.py, results/parity/): its settings against the
cpu-halfcheetah profile, and, where .venv-peer exists (scripts/peer_setup.sh), the whole pipeline on a tiny budget."""

import csv
import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from ftlkit.config import make_config
from ftlkit.training.run_files import EVAL_COLUMNS

REPO = Path(__file__).resolve().parent.parent
PEER_PYTHON = REPO / ".venv-peer" / "bin" / "python"


def load_peer():
    spec = importlib.util.spec_from_file_location("peer", REPO / "scripts" / "peer.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["peer"] = module  # its dataclass looks its module up
    spec.loader.exec_module(module)
    return module


peer = load_peer()


def test_settings_md_is_current():
    cfg = make_config(peer.PROFILE, {"tasks": [peer.TASK]})
    assert (REPO / peer.SETTINGS_FILE).read_text() == peer.render_settings(cfg), "run: python scripts/peer.py settings"


def test_the_peer_matches_the_cpu_halfcheetah_profile():
    """The issue's list: sizes, batch, 50 updates per 1,000 environment steps, prefill, action repeat, horizon,
    discount, one environment, an evaluation checkpoint every 5,000 environment steps (2,500 decisions)."""
    cfg = peer.profile_config(peer.PROFILE, [], seed=2, steps=None)
    given = dict(
        o.split("=", 1) for o in peer.overrides(cfg, 2, Path("outputs/parity/peer_halfcheetah_s2/sheeprl")) if "=" in o
    )
    expected = {
        "algo.world_model.recurrent_model.recurrent_state_size": "100",
        "algo.world_model.stochastic_size": "20",
        "algo.dense_units": "200",
        "algo.world_model.encoder.cnn_channels_multiplier": "16",
        "algo.world_model.transition_model.hidden_size": "100",
        "algo.per_rank_batch_size": "16",
        "algo.per_rank_sequence_length": "32",
        "algo.replay_ratio": "0.1",
        "algo.per_rank_pretrain_steps": "0",
        "algo.learning_starts": "1000",
        "algo.total_steps": "25000",
        "+env.wrapper.action_repeat": "2",
        "env.action_repeat": "1",
        "+env.wrapper.time_limit": "1000",
        "algo.horizon": "15",
        "algo.gamma": "0.99",
        "algo.lmbda": "0.95",
        "env.num_envs": "1",
        "checkpoint.every": "2500",
        "seed": "2",
        "env.wrapper.id": "'ftlkit.envs:ftlkit/HalfCheetah-v0'",
        "log_root": "outputs/parity",
        "root_dir": "peer_halfcheetah_s2",
        "run_name": "sheeprl",
    }
    assert {k: given.get(k) for k in expected} == expected


@pytest.mark.slow
@pytest.mark.skipif(not PEER_PYTHON.exists(), reason="no .venv-peer (bash scripts/peer_setup.sh makes it)")
def test_the_peer_trains_and_is_evaluated_on_ftlkits_protocol(tmp_path):
    """A smoke-sized peer run (400 environment steps, smoke sizes): sheeprl trains, then ftlkit's evaluation runs on
    its initialisation and each checkpoint (every 200 steps, one 100-step episode each)."""
    results = tmp_path / "results"
    command = [
        str(PEER_PYTHON),
        "scripts/peer.py",
        "train",
        "--seed",
        "0",
        "--params",
        "smoke",
        "--steps",
        "400",
        "--results",
        str(results),
        "--logs",
        str(tmp_path / "logs" / "sheeprl"),
    ]
    subprocess.run(command, cwd=REPO, check=True, capture_output=True, text=True, timeout=600)
    with open(results / "eval.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == EVAL_COLUMNS
    assert [(r["step"], r["task"], r["episode"], r["length"]) for r in rows] == [
        (str(step), "halfcheetah", "0", "100") for step in (0, 200, 400)
    ]
    assert all(float(r["return"]) != 0 for r in rows)
    assert (results / "command.txt").read_text().startswith("python -m sheeprl exp=dreamer_v1 env=gym ")
    assert yaml.safe_load((results / "config.yaml").read_text())["algo"]["total_steps"] == 200  # decisions
    with open(results / "sessions.csv", newline="") as f:
        (session,) = csv.DictReader(f)
    assert session["end_step"] == "400" and float(session["wall_s"]) > 0 and "sheeprl 0.8.4" in session["code"]
