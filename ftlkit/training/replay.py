"""The episode store: compressed .npz files in the run folder (written atomically), held in memory,
and the sampling of training windows.

An episode of T+1 steps has T+2-length windows, the last one ending at its final step. An
episode shorter than the window gives one window, padded with zeros and masked out, so that
short episodes (random hopper and walker2d episodes end after ~10 environment steps) still
train. Each window of a batch is drawn independently, by `replay_sampling`:

    episode  an episode uniformly, then a window uniformly within it (Dreamer v1's load_episodes)
    task     a task uniformly, then one of its episodes, then a window
    step     a window uniformly among all windows: episodes in proportion to their length
"""

from __future__ import annotations

import io
import warnings
import zipfile
import zlib
from pathlib import Path

import numpy as np

from ftlkit.errors import RunWarning
from ftlkit.files import atomic_write_bytes
from ftlkit.training.episode import Episode

# What np.load raises for a truncated or damaged .npz (and a missing one).
EPISODE_READ_ERRORS = (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error)


def episode_name(index: int, episode: Episode) -> str:
    return f"{index:06d}-{episode.task}-{episode.length}.npz"


def save_episode(path: Path, episode: Episode) -> None:
    """Write an episode as compressed npz: write to a temporary file, fsync, rename."""
    buffer = io.BytesIO()
    np.savez_compressed(
        buffer,
        obs=episode.obs,
        action=episode.action,
        reward=episode.reward,
        task=np.array(episode.task),
        env_steps=np.array(episode.env_steps),
    )
    atomic_write_bytes(path, buffer.getvalue())


def load_episode(path: Path) -> Episode:
    with np.load(path, allow_pickle=False) as data:
        return Episode(
            task=str(data["task"]),
            obs=data["obs"],
            action=data["action"],
            reward=data["reward"].astype(np.float32),
            env_steps=int(data["env_steps"]),
        )


class Replay:
    """Episodes of a run, on disk under `directory` and in memory."""

    def __init__(self, directory: str | Path):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.names: list[str] = []
        self.episodes: list[Episode] = []
        self.next_index = 0  # of the next episode's file: after every one listed, kept or lost

    @classmethod
    def of(cls, episodes: list[Episode]) -> Replay:
        """A replay of these episodes in memory only, no folder: to sample from a subset (a diagnosis)."""
        replay = cls.__new__(cls)
        replay.directory = None  # type: ignore[assignment]  # in memory only: no folder
        replay.names, replay.episodes, replay.next_index = [], list(episodes), len(episodes)
        return replay

    def __len__(self) -> int:
        return len(self.episodes)

    def add(self, episode: Episode) -> str:
        name = episode_name(self.next_index, episode)
        save_episode(self.directory / name, episode)
        self.names.append(name)
        self.episodes.append(episode)
        self.next_index += 1
        return name

    def restore(self, names: list[str]) -> None:
        """Load the episodes a checkpoint lists; remove files written after it (and temporary files).

        A listed episode that cannot be read (truncated, damaged, missing) is left out, with a
        RunWarning that names it and says how much replay data is lost."""
        self.names, self.episodes = [], []
        for name in names:
            try:
                episode = load_episode(self.directory / name)
            except EPISODE_READ_ERRORS as err:
                warnings.warn(self._lost(name, err, len(names)), RunWarning, stacklevel=2)
                continue
            self.names.append(name)
            self.episodes.append(episode)
        self.next_index = len(names)
        keep = set(self.names)
        for path in self.directory.iterdir():
            if path.name not in keep:
                path.unlink()

    def _lost(self, name: str, err: Exception, listed: int) -> str:
        steps = name.removesuffix(".npz").rsplit("-", 1)[-1]  # episode_name ends in the agent steps
        return (
            f"{self.directory / name}: the episode cannot be read ({type(err).__name__}: {err}); resuming "
            f"without it: its {steps} agent steps of replay data are lost, 1 of the {listed} episodes "
            f"the checkpoint lists"
        )

    def sample(
        self, batch_size: int, length: int, rng: np.random.Generator, mode: str = "episode"
    ) -> dict[str, np.ndarray]:
        """batch_size windows of `length` steps: obs, action, reward and mask arrays [B, T, ...]."""
        if not self.episodes:
            raise RuntimeError("replay: no episodes to sample from")
        windows = np.array([max(len(ep.reward) - length + 1, 1) for ep in self.episodes])
        episodes = self._episode_choice(batch_size, windows, rng, mode)  # [B]
        starts = rng.integers(windows[episodes])  # [B], uniform in each episode
        first = self.episodes[0]
        batch = {
            "obs": np.zeros((batch_size, length, *first.obs.shape[1:]), first.obs.dtype),
            "action": np.zeros((batch_size, length, first.action.shape[1]), np.float32),
            "reward": np.zeros((batch_size, length), np.float32),
            "mask": np.zeros((batch_size, length), np.float32),
        }
        for b, (e, start) in enumerate(zip(episodes, starts)):
            ep = self.episodes[e]
            n = min(length, len(ep.reward) - start)
            batch["obs"][b, :n] = ep.obs[start : start + n]
            batch["action"][b, :n] = ep.action[start : start + n]
            batch["reward"][b, :n] = ep.reward[start : start + n]
            batch["mask"][b, :n] = 1.0
        return batch

    def _episode_choice(self, n: int, windows: np.ndarray, rng: np.random.Generator, mode: str) -> np.ndarray:
        """The episode index of each of n windows, by replay_sampling mode."""
        if mode == "episode":
            return rng.integers(len(self.episodes), size=n)
        if mode == "step":
            return rng.choice(len(self.episodes), size=n, p=windows / windows.sum())
        if mode == "task":
            tasks = sorted({ep.task for ep in self.episodes})
            by_task = [np.array([i for i, ep in enumerate(self.episodes) if ep.task == t]) for t in tasks]
            picks = rng.integers(len(tasks), size=n)
            return np.array([by_task[t][rng.integers(len(by_task[t]))] for t in picks], dtype=np.int64)
        raise ValueError(f"replay_sampling: {mode!r}; allowed: episode, task, step")
