"""Videos of a run: an evaluation episode of its final policy, and its world model's open-loop predictions.

`write_run_videos(DIR)` writes animated GIFs (they play in every browser and in JupyterLab, and
embed in one self-contained HTML file) to DIR/videos/, for each task of the run:

    episode_<task>.gif           the agent's own 64x64 view, upscaled without blurring, beside the
                                 same moment from a larger camera; the return counts up above them
                                 (an episode of over MAX_FRAMES decisions: every k-th, at the same speed)
    openloop_<task>.gif          Dreamer's open-loop check on that episode: the model observes the
                                 first `context` frames, then imagines the rest from the real
                                 actions alone; real | imagined | difference
    openloop_<task>_step0.gif    (transfer runs) the same with the weights at step 0, transferred.pt:
                                 the source's world model on the new task

The episode is the first evaluation episode of `python -m ftlkit evaluate` (its reset seed and
the policy's mode); the open-loop predictions of both weights use its real frames and actions.
Every GIF fits in GIF_LIMIT bytes. The final weights are the checkpoint's, or a published source's
weights.pt. A published transfer has neither: its step-0 weights are rebuilt from its published
source (`rebuilt_step0`), and its step-0 open loop runs on the step-0 policy's own episode.

`write_publish_videos(DIR)`: the videos of a run of PUBLISH_SEEDS, written before its checkpoint
is left behind, so that its published copy (DIR/videos/) shows what the agent does.
"""

from __future__ import annotations

import csv
import html
import io
import math
import os
from pathlib import Path

import numpy as np
import torch
from PIL import Image, ImageDraw

from ftlkit.envs.tasks import Task
from ftlkit.errors import ConfigError
from ftlkit.model.dreamer import Dreamer, preprocess
from ftlkit.model.rssm import State
from ftlkit.paths import repo_relative
from ftlkit.training.episode import Episode
from ftlkit.training.experiment import source_state
from ftlkit.training.factory import FINAL_EVAL_SEED, Stream, build_agent, seed_for, seeded_agent, task_specs
from ftlkit.training.run_dir import RunDir, safe_load
from ftlkit.training.run_files import TRANSFER_FILE, TRANSFERRED_FILE, VIDEOS_DIR
from ftlkit.transfer.fractional import apply_plan
from ftlkit.transfer.plans import DEFAULT_PLAN

SCALE = 3  # episode videos: 64x64 frames shown at 192x192
OPENLOOP_SCALE = 2  # open loop: three panels of 128x128
MAX_FRAMES = 250  # a longer episode video keeps every k-th decision (k = ceil(length / MAX_FRAMES))
CONTEXT, HORIZON = 5, 45  # open loop: observed frames, then imagined ones (Dreamer's)
FPS = 25
CAPTION = 14  # pixel rows of the caption band above the frames
GIF_LIMIT = 2**20  # bytes: a GIF over it keeps every other frame, each shown twice as long, until it fits
PUBLISH_SEEDS = (0,)  # the runs whose videos are published: seed 0 of every condition


def video_dir(run_dir: str | Path) -> Path:
    return Path(run_dir) / VIDEOS_DIR


def episode_path(run_dir: str | Path, task: str) -> Path:
    return video_dir(run_dir) / f"episode_{task}.gif"


def openloop_path(run_dir: str | Path, task: str, step0: bool = False) -> Path:
    return video_dir(run_dir) / f"openloop_{task}{'_step0' if step0 else ''}.gif"


# ---------------------------------------------------------------- recording


def record_episode(agent: Dreamer, task: Task, seed: int, view_size: int) -> tuple[Episode, np.ndarray]:
    """One episode of the agent's mode policy in-process, and the larger camera's frames [T+1, view, view, 3]."""
    policy = agent.policy(explore=False, seed=seed)
    policy.reset(1)
    obs, views = [task.reset(seed=seed)[0]], [task.render_frame(view_size)]
    actions, rewards, env_steps, done = [np.zeros(task.action_size, np.float32)], [0.0], 0, False
    while not done:
        action = policy.act(obs[-1][None], np.ones(1, dtype=bool))[0]
        frame, reward, terminated, truncated, info = task.step(action)
        done = terminated or truncated
        obs.append(frame)
        views.append(task.render_frame(view_size))
        actions.append(action)
        rewards.append(reward)
        env_steps += info["env_steps"]
    episode = Episode(task.name, np.stack(obs), np.stack(actions), np.asarray(rewards, np.float32), env_steps)
    return episode, np.stack(views)


@torch.no_grad()
def open_loop(
    agent: Dreamer, episode: Episode, context: int = CONTEXT, horizon: int = HORIZON, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """(real, model) frames uint8 [T, 64, 64, 3], T = min(context + horizon, episode frames): the model's
    reconstructions of the first `context` frames, then its predictions from the real actions alone."""
    if context < 1 or horizon < 1:
        raise ConfigError(f"context and horizon must be >= 1, got {context} and {horizon}")
    torch.manual_seed(seed)
    length = min(context + horizon, len(episode.obs))
    obs = torch.as_tensor(episode.obs[None, :length], device=agent.device)  # [1, T, 64, 64, 3]
    action = torch.as_tensor(episode.action[None, :length], device=agent.device)  # [1, T, A]
    with agent.autocast():
        embed = agent.encoder(preprocess(obs[:, :context]))  # [1, C, E]
        post, _ = agent.rssm.observe(embed, action[:, :context], agent.rssm.initial(1, agent.device))
        states, state = [], post.map(lambda x: x[:, -1])  # [1, ...]
        for t in range(context, length):
            state = agent.rssm.img_step(state, action[:, t])
            states.append(state)
        feat = post.feat[0]  # [C, F]
        if states:
            feat = torch.cat([feat, State.stack(states, 0).feat[:, 0]])  # [T, F]
        image = agent.decoder(feat).float()  # [T, 3, 64, 64]
    model = ((image + 0.5).clamp(0, 1) * 255).round().to(torch.uint8).permute(0, 2, 3, 1)  # [T, 64, 64, 3]
    return episode.obs[:length], model.cpu().numpy()


# ---------------------------------------------------------------- frames


def upscale(frames: np.ndarray, scale: int = SCALE) -> np.ndarray:
    """Nearest-neighbour upscaling, no blurring: [T, H, W, 3] -> [T, H*scale, W*scale, 3]."""
    return frames.repeat(scale, axis=1).repeat(scale, axis=2)


def _captioned(frames: np.ndarray, captions: list[str]) -> list[Image.Image]:
    """Each frame with its caption in a black band above it."""
    images = []
    for frame, caption in zip(frames, captions):
        image = Image.new("RGB", (frame.shape[1], frame.shape[0] + CAPTION))
        image.paste(Image.fromarray(frame), (0, CAPTION))
        ImageDraw.Draw(image).text((3, 1), caption, fill=(255, 255, 255))
        images.append(image)
    return images


def frame_stride(frames: int, max_frames: int = MAX_FRAMES) -> int:
    """k: every k-th frame keeps a video of `frames` frames within max_frames."""
    return max(1, math.ceil(frames / max_frames))


def episode_frames(
    episode: Episode, views: np.ndarray, scale: int = SCALE, max_frames: int = MAX_FRAMES
) -> list[Image.Image]:
    """The agent's view (upscaled) | the larger camera, the return so far above them; every
    frame_stride-th decision, and the last."""
    keep = sorted(set(range(0, len(views), frame_stride(len(views), max_frames))) | {len(views) - 1})
    side = np.concatenate([upscale(episode.obs[keep], scale), views[keep]], axis=2)  # [K, H, 2W, 3]
    returns = np.cumsum(episode.reward, dtype=np.float64)
    captions = [f"{episode.task}  step {t}/{episode.length}  return {returns[t]:.1f}" for t in keep]
    return _captioned(side, captions)


def openloop_frames(
    real: np.ndarray, model: np.ndarray, context: int = CONTEXT, scale: int = OPENLOOP_SCALE
) -> list[Image.Image]:
    """real | model | difference ((model - real) / 2 + mid grey, as in Dreamer), upscaled."""
    difference = ((model.astype(np.int16) - real.astype(np.int16)) // 2 + 128).astype(np.uint8)
    side = upscale(np.concatenate([real, model, difference], axis=2), scale)  # [T, H, 3W, 3]
    captions = [
        f"real | {'observed' if t < context else 'imagined'} | difference   frame {t}" for t in range(len(real))
    ]
    return _captioned(side, captions)


def write_gif(images: list[Image.Image], path: str | Path, fps: float = FPS, limit: int = GIF_LIMIT) -> Path:
    """An animated GIF that loops, `fps` frames a second, within `limit` bytes: over it, every other frame
    is dropped and the rest shown twice as long (the same speed)."""
    while True:
        buffer = io.BytesIO()
        images[0].save(
            buffer, format="GIF", save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0
        )
        if buffer.tell() <= limit or len(images) == 1:
            break
        images, fps = images[::2], fps / 2
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(buffer.getvalue())
    return path


def gif_html(src: str, title: str = "", width: int | None = None) -> str:
    """An <img> of a GIF at src (a path relative to the page: published files are never copied into it),
    its title under it."""
    size = f' width="{width}"' if width else ""
    # a table's caption wraps at the image's width, so that a long title does not widen its figure
    return (
        f'<figure style="display:inline-table;margin:4px;vertical-align:top"><img src="{html.escape(src)}"{size} '
        f'alt="{html.escape(title)}"><figcaption style="display:table-caption;caption-side:bottom">'
        f"{html.escape(title)}</figcaption></figure>"
    )


# ---------------------------------------------------------------- a run's videos


def _agent(cfg, state: dict) -> Dreamer:
    agent = build_agent(cfg)
    agent.load_state_dict(state)
    return agent.eval()


def final_weights(run: RunDir) -> dict | None:
    """The trained agent's weights: its checkpoint's, or a published source's weights.pt; None if neither is kept."""
    if run.has_checkpoint:
        return run.load_checkpoint()["agent"]
    return safe_load(run.weights_file) if run.weights_file.exists() else None


def rebuilt_step0(run: RunDir) -> dict:
    """A transfer's step-0 weights as ftlkit.training.train.train made them (the seeded fresh agent, the plan applied
    from the source's weights), for a run whose transferred.pt is gone; refused unless every tensor's norms
    match the run's transfer.csv."""
    cfg = run.config()
    source = run.source_folder()
    if source is None:
        raise ConfigError(f"run: {run.path} is a {cfg.kind} run, not a transfer: it has no step 0 to rebuild")
    if not (RunDir(source).weights_file.exists() or RunDir(source).has_checkpoint):
        raise ConfigError(
            f"run: {run.path} has no {TRANSFERRED_FILE}, and its source {cfg.source} has no weights to rebuild it from"
        )
    agent = seeded_agent(cfg)
    rows = apply_plan(agent, cfg, source_state(source)).rows
    audit = {row["name"]: row for row in _read_audit(run.path / TRANSFER_FILE)}
    differ = [
        row["name"]
        for row in rows
        for key in ("target_norm", "omega_source_norm")
        if not _same_norm(row[key], audit.get(row["name"], {}).get(key))
    ]
    if differ:
        raise ConfigError(
            f"run: the step-0 weights rebuilt for {run.path} differ from its {TRANSFER_FILE} in "
            f"{', '.join(sorted(set(differ)))}: the code or the source is not the run's"
        )
    return agent.state_dict()


def _read_audit(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _same_norm(ours, theirs) -> bool:
    """A norm of apply_plan beside transfer.csv's text ('' where there is none), to its 6 decimals."""
    if theirs is None or (ours == "") != (theirs == ""):
        return False
    return ours == "" or math.isclose(float(ours), float(theirs), rel_tol=1e-5, abs_tol=1e-6)


def step0_weights(run: RunDir) -> dict | None:
    """A transfer's weights at step 0: transferred.pt, else rebuilt_step0; None for a source or baseline."""
    if (run.path / TRANSFERRED_FILE).exists():
        return safe_load(run.path / TRANSFERRED_FILE)
    return rebuilt_step0(run) if run.config().kind == "transfer" else None


def check_videoable(run_dir: str | Path) -> RunDir:
    """The run folder, if it sees pixels and keeps weights to show (final_weights, or a transfer's step 0);
    else a ConfigError."""
    run = RunDir(run_dir)
    if not run.params_file.exists():
        raise ConfigError(f"run: {run_dir} is not a run folder (no params.yaml)")
    cfg = run.config()
    if cfg.obs != "pixels":
        raise ConfigError(f"run: {run_dir} sees states (obs: {cfg.obs}); videos need a pixel run (obs: pixels)")
    if not (run.has_checkpoint or run.weights_file.exists() or cfg.kind == "transfer"):
        raise ConfigError(
            f"run: {run_dir} has no checkpoint.pt (nor a published source's weights.pt): no weights to show"
        )
    return run


def write_run_videos(
    run_dir: str | Path, seed: int = FINAL_EVAL_SEED, context: int = CONTEXT, horizon: int = HORIZON
) -> list[Path]:
    """A run's episode and open-loop videos in DIR/videos/ (module docstring). Returns their paths."""
    run = check_videoable(run_dir)
    cfg = run.config()
    torch.manual_seed(seed)
    final, step0 = (None if w is None else _agent(cfg, w) for w in (final_weights(run), step0_weights(run)))
    specs = task_specs(cfg)
    written = []
    for task_name in cfg.tasks:
        index = next(i for i, spec in enumerate(specs) if spec.task == task_name)
        task = specs[index].make()
        player = step0 if final is None else final  # the final policy's episode; without final weights, step 0's
        assert player is not None  # check_videoable: a run with no weights is refused
        try:
            episode, views = record_episode(
                player, task, seed_for(seed, Stream.FINAL_EVAL, index, 0), cfg.image_size * SCALE
            )
        finally:
            task.close()
        if final is not None:
            stride = frame_stride(len(views))
            written.append(write_gif(episode_frames(episode, views), episode_path(run_dir, task_name), FPS / stride))
        for agent, is_step0 in ((final, False), (step0, True)):
            if agent is not None:
                real, model = open_loop(agent, episode, context, horizon, seed)
                written.append(
                    write_gif(openloop_frames(real, model, context), openloop_path(run_dir, task_name, is_step0))
                )
    return written


def write_publish_videos(run_dir: str | Path) -> list[Path]:
    """The study runner's call before a run's checkpoint is left behind: its videos (write_run_videos) if
    its seed is one of PUBLISH_SEEDS and it sees pixels; the paths written (none otherwise)."""
    cfg = RunDir(run_dir).config()
    if cfg.seed not in PUBLISH_SEEDS or cfg.obs != "pixels":
        return []
    return write_run_videos(run_dir)


# ---------------------------------------------------------------- the study report


def _video(run_dir: str, path: Path, title: str, page: str | Path, width: int | None = None) -> str:
    """gif_html of one of a run's videos, its src relative to the page's folder, made where missing from
    the run's checkpoint; without one (a published run), a line saying why there is no video."""
    if not path.exists() and RunDir(run_dir).has_checkpoint:
        write_run_videos(run_dir)
    if not path.exists():
        return (
            f"<p>{html.escape(title)}: no video, {html.escape(repo_relative(run_dir))} kept neither it nor "
            "its checkpoint.pt to render it from.</p>"
        )
    return gif_html(os.path.relpath(path, page), title, width)


def run_videos_html(run_dir: str | Path, page: str | Path = ".") -> str:
    """All of a run's videos as HTML (made where missing), for a notebook in the folder page:
    display(HTML(run_videos_html(out)))."""
    tasks = check_videoable(run_dir).config().tasks
    if not all(episode_path(run_dir, task).exists() for task in tasks):
        write_run_videos(run_dir)
    videos = [
        (path, title)
        for task in tasks
        for path, title in (
            (episode_path(run_dir, task), f"{task}: final episode"),
            (openloop_path(run_dir, task, True), f"{task}: open loop at step 0 (the source's world model)"),
            (openloop_path(run_dir, task), f"{task}: open loop at the end"),
        )
    ]
    return "".join(gif_html(os.path.relpath(path, page), title) for path, title in videos if path.exists())


def _first(runs, mask):
    """The run folder of the lowest seed among runs[mask], or None."""
    chosen = runs[mask].sort_values(["seed", "run"])
    return chosen["run"].iloc[0] if len(chosen) else None


def report_videos(runs, omega: float, page: str | Path, width: int = 384) -> list[tuple[str, str]]:
    """(heading, HTML) sections of the report in the folder page: per target the final episode of the
    baseline and of the transfer at each omega (lowest seed, largest source set) side by side, their
    open-loop predictions at the end, and those at step 0 (the source's world model, the same
    at every omega of a seed) of the transfer at omega; per source run its final episode and open-loop
    predictions on each of its tasks. runs: ftlkit.analysis.load_runs. Videos missing from a run that
    keeps its checkpoint are made."""
    sections = []
    for target in sorted(set(runs.loc[runs["kind"] != "source", "target"])):
        baseline = _first(runs, (runs["kind"] == "baseline") & (runs["target"] == target))
        transfers = runs[(runs["kind"] == "transfer") & (runs["target"] == target) & (runs["plan"] == DEFAULT_PLAN)]
        transfers = transfers[transfers["n_sources"] == transfers["n_sources"].max()]
        by_omega = {
            w: _first(transfers, np.isclose(transfers["omega"].to_numpy(float), w))
            for w in sorted(set(transfers["omega"]))
        }
        shown = [("baseline", baseline)] if baseline is not None else []
        shown += [(f"transfer ω={w:g}", run) for w, run in by_omega.items()]
        figures = [
            _video(run, episode_path(run, target), f"{name}: final episode ({Path(run).name})", page, width)
            for name, run in shown
        ]
        headline = next((run for w, run in by_omega.items() if np.isclose(w, omega)), None)
        if headline is not None:
            figures.append(
                _video(
                    headline,
                    openloop_path(headline, target, True),
                    f"open loop at step 0, the source's world model ({Path(headline).name})",
                    page,
                )
            )
        figures += [
            _video(run, openloop_path(run, target), f"{name}: open loop at the end", page) for name, run in shown
        ]
        sections.append((target, "".join(figures)))
    for source in runs.loc[runs["kind"] == "source"].sort_values("run").itertuples():
        name = Path(source.run).name
        figures = [
            figure
            for task in source.tasks.split("+")
            for figure in (
                _video(source.run, episode_path(source.run, task), f"{task}: final episode ({name})", page, width),
                _video(source.run, openloop_path(source.run, task), f"{task}: open loop ({name})", page),
            )
        ]
        sections.append((f"source {source.tasks}, seed {source.seed}", "".join(figures)))  # one heading each
    return sections
