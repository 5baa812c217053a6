"""Episode and open-loop videos of smoke runs (ftlkit.training.video, evaluate --video)."""

import os
import re
import shutil

import numpy as np
import pandas as pd
import pytest
import torch
import yaml
from PIL import Image

from ftlkit.__main__ import main
from ftlkit.analysis import load_runs
from ftlkit.training import video
from ftlkit.training.episode import Episode
from ftlkit.training.experiment import transfer_run
from ftlkit.training.factory import build_agent, task_specs
from ftlkit.training.run_dir import RunDir

from conftest import FAST, published_transfer


@pytest.fixture(scope="module")
def transfer(smoke_source, tmp_path_factory):
    """A finished smoke transfer from the two-task smoke source."""
    out = tmp_path_factory.mktemp("video") / "transfer"
    return transfer_run(
        out, smoke_source, "walker2d", 0.2, profile="smoke", overrides={**FAST, "steps": 400}, progress=False
    ).path


def frames(path):
    with Image.open(path) as gif:
        return [np.asarray(gif.seek(k) or gif.convert("RGB")) for k in range(gif.n_frames)]


def final_agent(run):
    run = RunDir(run)
    agent = build_agent(run.config())
    agent.load_state_dict(run.load_checkpoint()["agent"])
    return agent


@pytest.mark.slow
def test_the_command_writes_every_task_s_videos(smoke_source, tmp_path, capsys):
    run = tmp_path / "source"
    shutil.copytree(smoke_source, run)
    assert main(["evaluate", "--run", str(run), "--episodes", "1", "--video"]) == 0
    names = sorted(p.name for p in (run / "videos").iterdir())
    assert names == [
        "episode_hopper.gif",
        "episode_invertedpendulum.gif",
        "openloop_hopper.gif",
        "openloop_invertedpendulum.gif",
    ]
    assert "video: " in capsys.readouterr().out
    for task in ("hopper", "invertedpendulum"):
        episode = frames(video.episode_path(run, task))
        assert episode[0].shape == (video.CAPTION + 192, 2 * 192, 3)  # agent's view | larger camera
        openloop = frames(video.openloop_path(run, task))
        assert openloop[0].shape == (video.CAPTION + 128, 3 * 128, 3)  # real | imagined | difference
        assert len(openloop) == min(len(episode), video.CONTEXT + video.HORIZON)
    first = {p.name: p.read_bytes() for p in (run / "videos").iterdir()}
    video.write_run_videos(run)
    assert first == {p.name: p.read_bytes() for p in (run / "videos").iterdir()}  # seeded: the same bytes


def test_a_state_run_is_refused_before_anything_is_made(smoke_source, tmp_path, capsys):
    run = tmp_path / "state"
    shutil.copytree(smoke_source, run, ignore=shutil.ignore_patterns("videos"))  # publishing made its videos
    params = yaml.safe_load((run / "params.yaml").read_text())
    (run / "params.yaml").write_text(yaml.safe_dump({**params, "obs": "state"}))
    assert main(["evaluate", "--run", str(run), "--video"]) == 2
    assert "videos need a pixel run (obs: pixels)" in capsys.readouterr().err
    assert not (run / "videos").exists()


def test_open_loop_imagines_from_the_actions_alone(smoke_source, transfer):
    agent = final_agent(transfer)
    task = task_specs(RunDir(transfer).config())[0].make()
    try:
        episode, views = video.record_episode(agent, task, seed=1, view_size=96)
    finally:
        task.close()
    assert views.shape == (len(episode.obs), 96, 96, 3) and episode.length >= 6
    real, model = video.open_loop(agent, episode, context=3, horizon=10, seed=0)
    n = min(13, len(episode.obs))
    assert real.shape == model.shape == (n, 64, 64, 3) and model.dtype == np.uint8
    assert np.array_equal(real, episode.obs[:n])
    blind = type(episode)(episode.task, episode.obs.copy(), episode.action, episode.reward, episode.env_steps)
    blind.obs[3:] = 0  # frames after the context are never seen
    assert np.array_equal(video.open_loop(agent, blind, context=3, horizon=10, seed=0)[1], model)
    blind.obs[:3] = 255 - blind.obs[:3]  # the context is
    assert not np.array_equal(video.open_loop(agent, blind, context=3, horizon=10, seed=0)[1], model)
    shown = video.openloop_frames(real, model, context=3, scale=2)
    first = np.asarray(shown[0])[video.CAPTION :]
    assert np.array_equal(first[:, :128], video.upscale(real[:1], 2)[0])  # nearest neighbour: no blurring


def test_a_transfer_has_its_step0_open_loop(transfer):
    paths = video.write_run_videos(transfer)
    assert sorted(p.name for p in paths) == [
        "episode_walker2d.gif",
        "openloop_walker2d.gif",
        "openloop_walker2d_step0.gif",
    ]
    step0, final = (frames(video.openloop_path(transfer, "walker2d", s)) for s in (True, False))
    assert len(step0) == len(final) and not all(np.array_equal(a, b) for a, b in zip(step0, final))


@pytest.mark.slow
def test_report_videos_link_gifs_and_name_runs_without_checkpoints(smoke_source, transfer, tmp_path):
    runs = pd.concat([load_runs(transfer.parent), load_runs(smoke_source.parent)], ignore_index=True)
    bare = tmp_path / "baseline"
    bare.mkdir()
    shutil.copy(transfer / "params.yaml", bare / "params.yaml")
    row = runs[runs["kind"] == "transfer"].iloc[0].to_dict()
    runs.loc[len(runs)] = {**row, "run": str(bare), "kind": "baseline", "omega": np.nan}
    runs.loc[len(runs)] = {**row, "run": str(bare), "omega": 0.0}  # a second omega, published without videos
    page = transfer.parent
    sections = dict(video.report_videos(runs, omega=0.2, page=page))
    assert list(sections) == ["walker2d", "source hopper+invertedpendulum, seed 0"]
    walker = sections["walker2d"]
    assert walker.count("<img ") == 3
    assert walker.count("no video, baseline kept neither it nor its checkpoint.pt") == 4
    captions = re.findall(r"<figcaption[^>]*>([^<]*)</figcaption>|<p>(.*?): no video", walker)
    assert [a or b for a, b in captions] == [
        "baseline: final episode (baseline)",
        "transfer ω=0: final episode (baseline)",
        "transfer ω=0.2: final episode (transfer)",
        "open loop at step 0, the source&#x27;s world model (transfer)",
        "baseline: open loop at the end",
        "transfer ω=0: open loop at the end",
        "transfer ω=0.2: open loop at the end",
    ]
    assert 'src="transfer/videos/openloop_walker2d_step0.gif"' in walker  # relative to the page's folder
    source = sections["source hopper+invertedpendulum, seed 0"]
    assert (
        source.count("<img ") == 4
        and f'src="{os.path.relpath(smoke_source, page)}/videos/episode_hopper.gif"' in source
    )
    assert str(tmp_path) not in walker + source and "data:" not in walker + source


def test_a_long_episode_keeps_every_kth_frame_and_its_last():
    length = 600
    episode = Episode(
        "hopper",
        np.zeros((length + 1, 64, 64, 3), np.uint8),
        np.zeros((length + 1, 3), np.float32),
        np.ones(length + 1, np.float32),
        length * 2,
    )
    shown = video.episode_frames(episode, np.zeros((length + 1, 192, 192, 3), np.uint8))
    assert video.frame_stride(length + 1) == 3 and len(shown) == 201  # decisions 0, 3, ..., 600: the last one once
    assert video.frame_stride(50) == 1


def test_run_videos_html_for_the_notebooks(transfer):
    html = video.run_videos_html(transfer, page=transfer)
    assert html.count("<img ") == 3 and 'src="videos/episode_walker2d.gif"' in html and "open loop at step 0" in html


def test_a_gif_over_the_limit_keeps_every_other_frame_at_the_same_speed(tmp_path):
    rng = np.random.default_rng(0)
    palette = rng.integers(0, 256, (16, 3), dtype=np.uint8)  # few colours: the GIF keeps them exactly
    noise = palette[rng.integers(0, len(palette), (8, 64, 64))]
    images = [Image.fromarray(frame) for frame in noise]
    whole = video.write_gif(images, tmp_path / "whole.gif", fps=8)
    limit = whole.stat().st_size - 1
    halved = video.write_gif(images, tmp_path / "halved.gif", fps=8, limit=limit)
    assert halved.stat().st_size <= limit
    with Image.open(halved) as gif:
        assert gif.n_frames == 4 and gif.info["duration"] == 250  # 8 frames a second: 4, each twice as long
    assert np.array_equal(frames(halved)[1], noise[2])


def test_a_published_transfer_rebuilds_its_step0_from_the_source(smoke_source, transfer, tmp_path):
    """A transfer published without checkpoint.pt and transferred.pt: its step-0 weights rebuilt from the
    source's weights and its params, the same tensors as transferred.pt; its step-0 open loop alone."""
    published = published_transfer(transfer, smoke_source, tmp_path)
    rebuilt = video.rebuilt_step0(RunDir(published))
    kept = torch.load(transfer / "transferred.pt", weights_only=True)
    assert rebuilt.keys() == kept.keys() and all(torch.equal(rebuilt[k], kept[k]) for k in kept)
    paths = video.write_run_videos(published)
    assert [p.name for p in paths] == ["openloop_walker2d_step0.gif"]
    params = yaml.safe_load((published / "params.yaml").read_text())
    (published / "params.yaml").write_text(yaml.safe_dump({**params, "seed": params["seed"] + 1}))
    with pytest.raises(ValueError, match="differ from its transfer.csv in"):
        video.rebuilt_step0(RunDir(published))


def test_publish_videos_are_those_of_seed_0(transfer, tmp_path):
    other = tmp_path / "seed1"
    shutil.copytree(transfer, other, ignore=shutil.ignore_patterns("videos", "episodes"))
    params = yaml.safe_load((other / "params.yaml").read_text())
    (other / "params.yaml").write_text(yaml.safe_dump({**params, "seed": 1}))
    assert video.write_publish_videos(other) == [] and not (other / "videos").exists()
    assert video.PUBLISH_SEEDS == (0,) and params["seed"] == 0
    assert {p.name for p in video.write_publish_videos(transfer)} == {
        "episode_walker2d.gif",
        "openloop_walker2d.gif",
        "openloop_walker2d_step0.gif",
    }
