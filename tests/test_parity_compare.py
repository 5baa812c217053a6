"""The parity study's comparison (scripts/peer.py compare): peer runs beside ftlkit's baselines, on synthetic
eval.csv files whose finals, AUCs and differences are known by hand, and its refusal of missing or incomplete runs."""

import re
import subprocess
import sys

import pandas as pd
import pytest
import yaml
from PIL import Image
from scipy import stats
from test_parity import REPO, peer

STEPS = (0, 10, 20)  # eval_every 10, 2 episodes an evaluation
WINDOW = 15  # the final: the evaluations at 10 and 20
THRESHOLD = 40


def write_eval(folder, curve, steps=STEPS):
    """An eval.csv whose evaluation at steps[i] has 2 episodes at curve[i] ± 1."""
    folder.mkdir(parents=True)
    rows = [
        {"step": step, "task": "halfcheetah", "episode": e, "return": r + 2 * e - 1, "length": 1000}
        for step, r in zip(steps, curve)
        for e in (0, 1)
    ]
    pd.DataFrame(rows).to_csv(folder / "eval.csv", index=False)


@pytest.fixture
def study(tmp_path):
    """5 ftlkit baselines, seed s at 0, 10 s, 20 s (final 15 s, AUC 10 s), and 3 peer runs, seed k at 0, 100 + 10 k,
    200 + 10 k (final 150 + 10 k, AUC 100 + 7.5 k)."""
    for seed in range(5):
        folder = tmp_path / "study" / f"baseline_halfcheetah_s{seed}"
        write_eval(folder, [0, 10 * seed, 20 * seed])
        params = {
            "kind": "baseline",
            "tasks": ["halfcheetah"],
            "seed": seed,
            "steps": 20,
            "eval_every": 10,
            "eval_episodes": 2,
            "profile": "cpu-halfcheetah",
        }
        (folder / "params.yaml").write_text(yaml.safe_dump(params))
        (folder / "done").touch()
    for seed in peer.SEEDS:
        write_eval(tmp_path / "peers" / peer.run_name(seed), [0, 100 + 10 * seed, 200 + 10 * seed])
    return tmp_path


def test_compare_writes_each_runs_final_and_auc_and_the_unpaired_differences(study):
    lines = peer.compare(study / "peers", list(peer.SEEDS), study / "study", study / "out", WINDOW, THRESHOLD)
    table = pd.read_csv(study / "out" / peer.COMPARE_CSV)
    assert table[["library", "run", "seed", "evaluations", "last_step", "final", "auc", "learned"]].values.tolist() == [
        ["ftlkit", f"baseline_halfcheetah_s{s}", s, 3, 20, 15.0 * s, 10.0 * s, 15 * s >= THRESHOLD] for s in range(5)
    ] + [["sheeprl 0.8.4", f"peer_halfcheetah_s{k}", k, 3, 20, 150.0 + 10 * k, 100 + 7.5 * k, True] for k in range(3)]
    text = "\n".join(lines)
    final_interval = stats.ttest_ind([150, 160, 170], [0, 15, 30, 45, 60], equal_var=False).confidence_interval()
    auc_interval = stats.ttest_ind([100, 107.5, 115], [0, 10, 20, 30, 40], equal_var=False).confidence_interval()
    assert (
        f"peer 160 ± 10, ftlkit 30 ± 24 (mean ± sd); difference 130, 95% Welch t interval "
        f"[{final_interval.low:.0f}, {final_interval.high:.0f}], exact permutation p 0.036"
    ) in text
    assert (
        f"difference 88, 95% Welch t interval [{auc_interval.low:.0f}, {auc_interval.high:.0f}], exact "
        "permutation p 0.036"
    ) in text  # every peer above every baseline: the least p, 2 of 56 splits
    assert "learning threshold 40 (docs/evidence.md) cleared by the final: ftlkit 2 of 5 seeds, peer 3 of 3" in text
    assert "over all 56 splits of the 8 runs" in text and "Welch's t interval" in text
    figure = Image.open(study / "out" / peer.COMPARE_FIGURE)
    assert [round(d) for d in figure.info["dpi"]] == [150, 150]
    assert (study / "out" / peer.COMPARE_TEXT).read_text() == text + "\n"


@pytest.mark.parametrize(
    "damage, message",
    [
        ("missing", "peer_halfcheetah_s2/eval.csv is missing; train the run first"),
        (
            "short",
            "peer_halfcheetah_s2/eval.csv: 2 evaluations \\(steps 0 to 10\\), where the ftlkit baselines have 3 "
            "\\(steps 0 to 20\\) of 2 episodes each: the run is not complete",
        ),
    ],
)
def test_a_missing_or_incomplete_peer_run_is_refused_in_one_line(study, capsys, damage, message):
    folder = study / "peers" / peer.run_name(2)
    (folder / "eval.csv").unlink()
    if damage == "short":
        folder.rmdir()
        write_eval(folder, [0, 100], STEPS[:2])
    args = [
        "compare",
        "--peers",
        str(study / "peers"),
        "--baselines",
        str(study / "study"),
        "--out",
        str(study / "out"),
    ]
    with pytest.raises(SystemExit) as exit_:
        peer.main(args)
    assert exit_.value.code == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith("error: peers: ") and re.search(message, line)
    assert not (study / "out").exists()  # refused before anything was written


def test_the_published_baselines_final_and_auc_are_the_reports(tmp_path):
    """With the defaults (the study report's final window, the learning check's threshold) the published baselines'
    finals and AUCs average to the published report's baseline row; three copies of them stand in for the peer."""
    published = REPO / "results" / "cpu-halfcheetah"
    for seed in peer.SEEDS:
        folder = tmp_path / peer.run_name(seed)
        folder.mkdir()
        (folder / "eval.csv").write_bytes((published / f"baseline_halfcheetah_s{seed}" / "eval.csv").read_bytes())
    result = subprocess.run(
        [sys.executable, "scripts/peer.py", "compare", "--peers", str(tmp_path), "--out", str(tmp_path / "out")],
        cwd=REPO,
        capture_output=True,
        text=True,
        check=True,
    )
    table = pd.read_csv(tmp_path / "out" / peer.COMPARE_CSV)
    report = pd.read_csv(published / "tables" / "transfer_metrics.csv").query("kind == 'baseline'").iloc[0]
    ftlkit = table[table["library"] == "ftlkit"]
    assert (ftlkit["final"].mean(), ftlkit["auc"].mean()) == pytest.approx((report["final"], report["auc"]))
    assert table[table["library"] != "ftlkit"]["final"].tolist() == ftlkit["final"].tolist()[:3]
    assert "learning threshold -267 (docs/evidence.md) cleared by the final: ftlkit 3 of 5 seeds" in result.stdout


def test_the_published_comparison_recomputes_from_the_published_runs(tmp_path):
    """results/parity's compare.csv and compare.txt are what `compare` makes today from the published peer runs and
    the published baselines (the figure aside: its bytes depend on matplotlib's version)."""
    published = REPO / peer.RESULTS
    lines = peer.compare(published, list(peer.SEEDS), REPO / peer.BASELINES, tmp_path)
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / peer.COMPARE_CSV), pd.read_csv(published / peer.COMPARE_CSV))
    assert (published / peer.COMPARE_TEXT).read_text() == "\n".join(lines) + "\n"
