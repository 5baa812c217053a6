"""Tests of ftlkit.training.collect: episode layout, parallel == serial, short episodes, worker errors."""

import pickle

import numpy as np
import pytest

from ftlkit.training.collect import EnvPool, RandomPolicy, TaskSpec, WorkerError, run_episodes
from ftlkit.training.episode import Episode

# Two tasks padded to a common action size; short time limits keep the test fast.
SPECS = [
    TaskSpec("hopper", time_limit=40, pad_action_to=3),
    TaskSpec("invertedpendulum", time_limit=30, pad_action_to=3),
]


class NanPolicy:
    def reset(self, n: int) -> None:
        pass

    def act(self, obs: np.ndarray, active: np.ndarray) -> np.ndarray:
        return np.full((len(obs), 3), np.nan, np.float32)


def check_layout(episode: Episode, spec: TaskSpec) -> None:
    t = episode.length
    assert episode.task == spec.task
    assert episode.obs.shape == (t + 1, 64, 64, 3) and episode.obs.dtype == np.uint8
    assert episode.action.shape == (t + 1, 3) and episode.action.dtype == np.float32
    assert episode.reward.shape == (t + 1,) and episode.reward.dtype == np.float32
    assert np.all(episode.action[0] == 0) and episode.reward[0] == 0
    assert episode.ret == pytest.approx(float(episode.reward.sum()))
    assert t <= episode.env_steps <= spec.action_repeat * t <= spec.time_limit + 1


def serial_episodes():
    with EnvPool(SPECS, parallel=False) as pool:
        first = run_episodes(pool, RandomPolicy(3, seed=1), seeds=[10, 11])
        second = run_episodes(pool, RandomPolicy(3, seed=2), seeds=[12], envs=[1])
    return first, second


def test_episode_layout_and_time_limit():
    (hopper, pendulum), (pendulum2,) = serial_episodes()
    for episode, spec in [(hopper, SPECS[0]), (pendulum, SPECS[1]), (pendulum2, SPECS[1])]:
        check_layout(episode, spec)
    assert pendulum.env_steps == 30 and pendulum.length == 15  # time limit in env steps
    assert hopper.env_steps < 40  # a random hopper falls early
    assert not np.array_equal(pendulum.obs, pendulum2.obs)


def test_parallel_gives_the_same_episodes():
    first, second = serial_episodes()
    with EnvPool(SPECS, parallel=True) as pool:
        assert len(pool) == 2
        par_first = run_episodes(pool, RandomPolicy(3, seed=1), seeds=[10, 11])
        par_second = run_episodes(pool, RandomPolicy(3, seed=2), seeds=[12], envs=[1])
        with pytest.raises(WorkerError, match="(?s)task 'invertedpendulum'.*non-finite"):
            run_episodes(pool, NanPolicy(), seeds=[0], envs=[1])
    for a, b in zip(first + second, par_first + par_second, strict=True):
        assert a.task == b.task and a.env_steps == b.env_steps
        for field in ("obs", "action", "reward"):
            assert np.array_equal(getattr(a, field), getattr(b, field))


def test_random_policy_is_seeded():
    obs, active = np.zeros((4, 2)), np.ones(4, bool)
    a = RandomPolicy(5, seed=3).act(obs, active)
    assert a.shape == (4, 5) and a.dtype == np.float32 and np.all(np.abs(a) <= 1)
    assert np.array_equal(a, RandomPolicy(5, seed=3).act(obs, active))
    assert not np.array_equal(a, RandomPolicy(5, seed=4).act(obs, active))


def test_short_episodes_are_returned_whole():
    spec = TaskSpec("hopper", action_repeat=1)
    with EnvPool([spec, spec], parallel=False) as pool:
        episodes = run_episodes(pool, RandomPolicy(3, seed=0), seeds=[0, 1])
    for episode in episodes:
        check_layout(episode, spec)
        assert 2 <= episode.env_steps == episode.length < 50  # ends after about 10 env steps


def test_errors_name_the_task_and_carry_the_traceback():
    with pytest.raises(WorkerError, match="(?s)task 'nope'.*Traceback.*ConfigError: task: unknown task"):
        EnvPool([TaskSpec("nope")], parallel=True)
    with pytest.raises(WorkerError, match="(?s)task 'hopper'.*non-finite"):
        with EnvPool([TaskSpec("hopper", pad_action_to=3)], parallel=False) as pool:
            run_episodes(pool, NanPolicy(), seeds=[0])
    with pytest.raises(ValueError, match="envs: action sizes"):
        with EnvPool([TaskSpec("hopper"), TaskSpec("ant")], parallel=False) as pool:
            run_episodes(pool, RandomPolicy(3, seed=0), seeds=[0, 1])
    assert pickle.loads(pickle.dumps(SPECS[0])) == SPECS[0]


@pytest.mark.parametrize("parallel", [False, True])
def test_a_round_mixes_resets_and_steps(parallel):
    """pool.run: one env resets while the other steps, with the results of separate calls."""
    action = np.full(3, 0.5, np.float32)
    with EnvPool(SPECS, parallel=False) as pool:
        pool.reset([0, 1], [5, 6])
        apart = [pool.reset([0], [7])[0], pool.step([1], [action])[0]]
    with EnvPool(SPECS, parallel=parallel) as pool:
        pool.reset([0, 1], [5, 6])
        mixed = pool.run([(0, "reset", 7), (1, "step", action)])
    assert np.array_equal(apart[0], mixed[0])
    (obs_a, *ends_a, _), (obs_b, *ends_b, _) = apart[1], mixed[1]  # (reward, terminated, truncated)
    assert np.array_equal(obs_a, obs_b) and ends_a == ends_b
