import subprocess
import sys

import numpy as np

from ftlkit.training.episode import Episode
from ftlkit.training.replay import Replay, load_episode


def make_episode(T, task="hopper", start=0):
    obs = np.arange(start, start + T + 1, dtype=np.float32)[:, None].repeat(2, 1)  # obs[t] = start + t
    action = np.zeros((T + 1, 3), np.float32)
    action[1:] = 1.0
    reward = np.linspace(0, 1, T + 1).astype(np.float32)
    reward[0] = 0.0
    return Episode(task=task, obs=obs, action=action, reward=reward, env_steps=2 * T)


def test_episode_roundtrip_and_float32_rewards(tmp_path):
    replay = Replay(tmp_path)
    ep = make_episode(5)
    ep.reward[1] = 1.0 + 1e-6  # float16 would lose this
    name = replay.add(ep)
    back = load_episode(tmp_path / name)
    assert back.reward.dtype == np.float32 and back.reward[1] == np.float32(1.0 + 1e-6)
    np.testing.assert_array_equal(back.obs, ep.obs)
    assert back.task == "hopper" and back.env_steps == 10
    assert not list(tmp_path.glob("*.tmp"))


def test_sampling_reaches_the_last_window(tmp_path):
    replay = Replay(tmp_path)
    replay.add(make_episode(19))  # 20 steps, windows of 8 -> 13 windows, starts 0..12
    rng = np.random.default_rng(0)
    starts = set()
    for _ in range(50):
        batch = replay.sample(8, 8, rng)
        assert batch["mask"].all()
        starts.update(batch["obs"][:, 0, 0].astype(int).tolist())
    assert starts == set(range(13))  # the last window (ending at the final step) is drawn


def test_short_episodes_are_kept_and_padded(tmp_path):
    replay = Replay(tmp_path)
    replay.add(make_episode(3, start=1000))  # 4 steps, shorter than the window
    batch = replay.sample(4, 8, np.random.default_rng(0))
    np.testing.assert_array_equal(batch["mask"][0], [1, 1, 1, 1, 0, 0, 0, 0])
    np.testing.assert_array_equal(batch["obs"][0, :4, 0], [1000, 1001, 1002, 1003])
    assert (batch["obs"][0, 4:] == 0).all() and (batch["reward"][0, 4:] == 0).all()


def _frequencies(replay, mode, n=20000, length=8, seed=1):
    """Share of windows drawn from each episode (obs values encode episode * 1000 + step) and each window start."""
    batch = replay.sample(n, length, np.random.default_rng(seed), mode)
    first = batch["obs"][:, 0, 0].astype(int)
    episodes = np.bincount(first // 1000, minlength=len(replay)) / n
    return episodes, first


def _mixed_replay(tmp_path):
    """hopper: a 4-step episode (1 window of 8) and a 11-step one (4 windows); walker2d: a 20-step one (13)."""
    replay = Replay(tmp_path)
    replay.add(make_episode(3, task="hopper", start=0))
    replay.add(make_episode(10, task="hopper", start=1000))
    replay.add(make_episode(19, task="walker2d", start=2000))
    return replay


def test_episode_sampling_draws_episodes_uniformly_then_windows(tmp_path):
    episodes, first = _frequencies(_mixed_replay(tmp_path), "episode")
    np.testing.assert_allclose(episodes, [1 / 3, 1 / 3, 1 / 3], atol=0.015)
    starts = np.bincount(first[first >= 2000] - 2000, minlength=13) / (first >= 2000).sum()
    np.testing.assert_allclose(starts, np.full(13, 1 / 13), atol=0.02)  # uniform within the episode


def test_task_sampling_draws_tasks_uniformly_then_episodes(tmp_path):
    episodes, _ = _frequencies(_mixed_replay(tmp_path), "task")
    np.testing.assert_allclose(episodes, [1 / 4, 1 / 4, 1 / 2], atol=0.015)


def test_step_sampling_draws_windows_uniformly(tmp_path):
    episodes, _ = _frequencies(_mixed_replay(tmp_path), "step")
    np.testing.assert_allclose(episodes, np.array([1, 4, 13]) / 18, atol=0.015)


def test_restore_drops_files_after_checkpoint(tmp_path):
    replay = Replay(tmp_path)
    names = [replay.add(make_episode(4)) for _ in range(3)]
    (tmp_path / "junk.tmp").write_bytes(b"partial")
    again = Replay(tmp_path)
    again.restore(names[:2])
    assert len(again) == 2 and sorted(p.name for p in tmp_path.iterdir()) == names[:2]


def test_the_replay_and_its_episodes_import_neither_torch_nor_pybullet():
    code = (
        "import sys, ftlkit.training.replay, ftlkit.training.episode; "
        "print(sorted({m.split('.')[0] for m in sys.modules} & {'torch', 'pybullet', 'gymnasium'}))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
