"""Tests of ftlkit.envs.tasks: observations, padding, action repeat, time limit, seeding, swing-up."""

import numpy as np
import pandas as pd
import pytest

from ftlkit.envs.registry import TASK_NAMES, action_dim, check_tasks, state_dim
from ftlkit.envs.tasks import ENV_STEP_SECONDS, Task, swingup_reward
from ftlkit.paper import RESULTS as PAPER_RESULTS
from ftlkit.study import GRID, load_grid


def actions(size: int, n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1, 1, (n, size)).astype(np.float32)


def rollout(task, seed: int, acts: np.ndarray):
    """Frames and rewards of one episode under fixed actions (stops when done)."""
    frames, rewards = [task.reset(seed=seed)[0]], []
    for a in acts:
        obs, reward, terminated, truncated, _ = task.step(a)
        frames.append(obs)
        rewards.append(reward)
        if terminated or truncated:
            break
    return np.stack(frames), np.array(rewards)


def test_the_paper_tables_and_the_paper_grid_name_registered_tasks():
    paper_targets = set(pd.read_csv(PAPER_RESULTS)["target"])
    assert paper_targets == set(load_grid(GRID, "paper")["targets"])
    assert paper_targets <= set(TASK_NAMES)


@pytest.mark.parametrize("name", TASK_NAMES)
def test_pixels_sizes_and_tables_match_env(name):
    task = Task(name, pad_action_to=8)
    obs, info = task.reset(seed=0)
    assert obs.shape == (64, 64, 3) and obs.dtype == np.uint8 and info == {}
    assert task.obs_shape == task.observation_space.shape == (64, 64, 3)
    assert task.action_size == 8 and task.action_space.shape == (8,)
    assert task.env.action_space.shape == (action_dim(name),)
    assert task.env.observation_space.shape == (state_dim(name),)
    assert task.env.scene.dt == pytest.approx(ENV_STEP_SECONDS)
    assert obs.std() > 0  # not a blank image
    obs, reward, terminated, truncated, info = task.step(np.zeros(8, np.float32))
    assert obs.shape == (64, 64, 3) and isinstance(reward, float) and not terminated and not truncated
    assert np.array_equal(obs, task.render_frame()) and task.render() is None  # no render_mode
    task.close()
    assert Task(name).action_size == action_dim(name)


def test_unknown_and_invalid_arguments():
    with pytest.raises(ValueError, match="tasks: unknown task 'foo'; allowed: halfcheetah"):
        check_tasks(["hopper", "foo"])
    with pytest.raises(ValueError, match="tasks: empty"):
        check_tasks([])
    with pytest.raises(ValueError, match="tasks: duplicate task"):
        check_tasks(["hopper", "ant", "hopper"])
    check_tasks(["hopper", "ant"])
    with pytest.raises(ValueError, match="task: unknown task 'foo'"):
        Task("foo")
    with pytest.raises(ValueError, match="task: unknown task"):
        action_dim("foo")
    with pytest.raises(ValueError, match="pad_action_to"):
        Task("ant", pad_action_to=6)
    with pytest.raises(ValueError, match="pad_state_to"):
        Task("ant", obs="state", pad_state_to=10)
    with pytest.raises(ValueError, match="obs: unknown kind 'rgb'; allowed: pixels, state"):
        Task("ant", obs="rgb")
    with pytest.raises(ValueError, match="action_repeat"):
        Task("ant", action_repeat=0)
    with pytest.raises(ValueError, match="render_mode: unknown mode 'human'; allowed: None, rgb_array"):
        Task("ant", render_mode="human")


@pytest.mark.parametrize("name", ["halfcheetah", "hopper", "inverteddoublependulum"])
def test_same_seed_same_episode(name):
    acts = actions(action_dim(name), 15)
    task = Task(name)
    frames, rewards = rollout(task, 3, acts)
    other_frames, _ = rollout(task, 4, acts)
    again_frames, again_rewards = rollout(task, 3, acts)
    fresh_frames, fresh_rewards = rollout(Task(name), 3, acts)
    assert np.array_equal(frames, again_frames) and np.array_equal(rewards, again_rewards)
    assert np.array_equal(frames, fresh_frames) and np.array_equal(rewards, fresh_rewards)
    n = min(len(frames), len(other_frames))
    assert not np.array_equal(frames[:n], other_frames[:n])


def test_padding_drops_extra_elements():
    acts = actions(8, 10)
    results = []
    for extra in (1.0, -1.0):
        padded = acts.copy()
        padded[:, 3:] = extra
        results.append(rollout(Task("hopper", pad_action_to=8), 0, padded))
    assert np.array_equal(results[0][0], results[1][0])
    assert np.array_equal(results[0][1], results[1][1])
    task = Task("hopper", pad_action_to=8)
    task.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must have shape \(8,\)"):
        task.step(np.zeros(3))


def test_action_repeat_counts_env_steps():
    acts = actions(3, 12)
    twice = Task("hopper", action_repeat=2)
    once = Task("hopper", action_repeat=1)
    twice.reset(seed=5)
    once.reset(seed=5)
    for a in acts:
        obs2, r2, terminated2, truncated2, info2 = twice.step(a)
        r1, n1 = 0.0, 0
        for _ in range(2):
            obs1, r, terminated1, truncated1, info1 = once.step(a)
            r1, n1 = r1 + r, n1 + 1
            if terminated1 or truncated1:
                break
        assert info2["env_steps"] == n1 and r2 == pytest.approx(r1, abs=1e-12)
        assert np.array_equal(obs1, obs2) and (terminated1, truncated1) == (terminated2, truncated2)
        if terminated2 or truncated2:
            break
    assert terminated2 and not truncated2  # a random hopper falls within 24 env steps


def test_time_limit_counts_env_steps():
    task = Task("halfcheetah", action_repeat=3, time_limit=20)
    task.reset(seed=0)
    steps = []
    for a in actions(6, 10):
        _, _, terminated, truncated, info = task.step(a)
        steps.append(info["env_steps"])
        if terminated or truncated:
            break
    assert steps == [3, 3, 3, 3, 3, 3, 2] and truncated is True and terminated is False  # the limit: truncation
    with pytest.raises(RuntimeError, match="episode is over"):
        task.step(np.zeros(6, np.float32))
    task.reset(seed=0)  # a new episode restarts the count
    assert task.step(np.zeros(6, np.float32))[4]["env_steps"] == 3


def test_state_obs_padded_with_zeros():
    task = Task("hopper", obs="state", pad_state_to=32)
    obs, _ = task.reset(seed=0)
    assert task.obs_shape == task.observation_space.shape == (32,) and obs.shape == (32,) and obs.dtype == np.float32
    assert np.all(obs[15:] == 0) and np.any(obs[:15] != 0)
    obs = task.step(np.zeros(3, np.float32))[0]
    assert obs.shape == (32,) and np.all(obs[15:] == 0)
    assert Task("ant", obs="state").reset(seed=0)[0].shape == (28,)


def test_swingup_reward_formula():
    assert swingup_reward(0.0, 0.0, 0.0) == pytest.approx(1.0)  # upright, centred
    assert swingup_reward(0.0, np.pi, 0.0) == pytest.approx(0.0)  # hanging
    assert swingup_reward(1.0, 0.0, 0.0) == pytest.approx(0.5)  # upright at the rail end
    assert swingup_reward(0.0, np.pi / 2, 0.0) == pytest.approx(0.5)  # horizontal


def test_double_pendulum_swingup_starts_hanging_and_never_terminates():
    task = Task("inverteddoublependulum")
    task.reset(seed=0)
    robot = task.env.robot
    cart_z = robot.parts["cart"].current_position()[2]
    assert robot.parts["pole2"].current_position()[2] < cart_z - 0.8  # hanging below the cart
    _, reward, _, _, _ = task.step(np.zeros(1, np.float32))
    assert 0.0 <= reward < 0.05  # two env steps, each near 0
    for a in actions(1, 60):
        _, reward, terminated, truncated, _ = task.step(a)
        assert 0.0 <= reward <= 2.0 and not terminated and not truncated
