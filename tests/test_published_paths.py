"""Published studies name paths relative to the repository, never the machine that wrote them (ftlkit.paths)."""

import subprocess

import pytest

from ftlkit import paths
from ftlkit.paths import REPO

PUBLISHED = sorted(p for p in (REPO / "results").iterdir() if p.is_dir())


def published_files(study):
    """The files of a study that the repository keeps or would keep (tracked, or new and not ignored: a
    report's log stays behind)."""
    names = (
        subprocess.run(
            ["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z", "--", study],
            cwd=REPO,
            capture_output=True,
            check=True,
        )
        .stdout.decode()
        .split("\0")
    )
    return [REPO / name for name in names if name and (REPO / name).is_file()]


@pytest.mark.parametrize("study", PUBLISHED, ids=[p.name for p in PUBLISHED])
def test_a_published_study_names_no_machine_path(study):
    files = published_files(study)
    assert files and paths.machine_paths(files) == []


def test_the_scan_finds_machine_paths_in_text_and_skips_binary_files(tmp_path):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "params.yaml").write_text("source: /work/study/outputs/cpu/source_s0\nseed: 0\n")
    (tmp_path / "report.html").write_text(
        '<p>see results/cpu/tmp/x and <img src="data:image/gif;base64,' + "A/tmp/B" * 40 + '"></p>'
    )
    (tmp_path / "weights.pt").write_bytes(b"\x80\xff /home/user/x")
    found = f"{tmp_path / 'run' / 'params.yaml'}: /work/study/outputs/cpu/source_s0"
    assert paths.machine_paths(p for p in tmp_path.rglob("*") if p.is_file()) == [found]
