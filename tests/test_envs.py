"""Tests of ftlkit.envs: the six gymnasium ids, gymnasium's checker, kwargs, and the same episodes as
ftlkit's own collector."""

import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import ftlkit.envs
from ftlkit.config import Config, make_config
from ftlkit.envs.registry import TASK_NAMES
from ftlkit.envs.tasks import ENV_STEP_SECONDS, Task
from ftlkit.training.collect import EnvPool
from ftlkit.training.factory import FINAL_EVAL_SEED, Stream, seed_for, task_specs

IDS = [
    "ftlkit/HalfCheetah-v0",
    "ftlkit/Hopper-v0",
    "ftlkit/Walker2D-v0",
    "ftlkit/Ant-v0",
    "ftlkit/InvertedPendulum-v0",
    "ftlkit/InvertedDoublePendulum-v0",
]  # the names


def test_the_six_ids_are_registered():
    assert list(ftlkit.envs.ENV_IDS.values()) == IDS and list(ftlkit.envs.ENV_IDS) == list(TASK_NAMES)
    assert all(env_id in gym.registry for env_id in IDS)


@pytest.mark.parametrize("env_id", IDS)
def test_each_id_passes_gymnasiums_checker(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checker's warnings fail the test
        check_env(env.unwrapped)
    task = env.unwrapped
    assert isinstance(task, Task) and task.name == TASK_NAMES[IDS.index(env_id)]
    obs, _ = env.reset(seed=0)
    assert obs.shape == (64, 64, 3) and obs.dtype == np.uint8
    assert np.array_equal(env.render(), obs)  # rgb_array: the agent's own view
    assert (task.action_repeat, task.time_limit, task.obs_kind) == (Config.action_repeat, Config.time_limit, "pixels")
    assert env.spec.max_episode_steps is None  # the time limit is the env's own, in environment steps
    env.close()


def test_kwargs_image_size_action_repeat_and_state():
    env = gym.make("ftlkit/Hopper-v0", image_size=32, action_repeat=4, time_limit=12)
    obs, _ = env.reset(seed=1)
    assert obs.shape == (32, 32, 3) and env.observation_space.shape == (32, 32, 3)
    _, _, terminated, truncated, info = env.step(np.zeros(3, np.float32))
    assert info["env_steps"] == 4 and not terminated and not truncated
    assert env.unwrapped.metadata["render_fps"] == pytest.approx(1 / (ENV_STEP_SECONDS * 4))
    env.close()
    state = gym.make("ftlkit/Ant-v0", obs="state")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.filterwarnings("ignore", message=".*Box observation space (minimum|maximum) value is")  # unbounded
        check_env(state.unwrapped)
    obs, _ = state.reset(seed=0)
    assert obs.shape == (28,) and obs.dtype == np.float32
    state.close()
    with pytest.raises(ValueError, match="obs: unknown kind 'rgb'; allowed: pixels, state"):
        gym.make("ftlkit/Ant-v0", obs="rgb")


def test_truncation_at_the_time_limit_and_termination():
    env = gym.make("ftlkit/HalfCheetah-v0", time_limit=7)
    env.reset(seed=0)
    ends = [env.step(np.zeros(6, np.float32))[2:4] for _ in range(4)]
    assert ends == [(False, False)] * 3 + [(False, True)]  # 2 + 2 + 2 + 1 environment steps
    hopper = gym.make("ftlkit/Hopper-v0")
    hopper.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(40):
        _, _, terminated, truncated, _ = hopper.step(rng.uniform(-1, 1, 3).astype(np.float32))
        if terminated or truncated:
            break
    assert terminated and not truncated  # a random hopper falls


@pytest.mark.parametrize("task", TASK_NAMES)
def test_the_same_seed_gives_the_same_episode_through_both_paths(task):
    """gymnasium.make(id) and ftlkit's collector (a cpu-halfcheetah run's env spec in an EnvPool): the
    same first observation for a run's evaluation seed, and the same steps under the same actions."""
    cfg = make_config("cpu-halfcheetah", {"tasks": [task]})
    seed = seed_for(FINAL_EVAL_SEED, Stream.FINAL_EVAL, 0, 0)
    env = gym.make(ftlkit.envs.ENV_IDS[task])
    acts = np.random.default_rng(0).uniform(-0.3, 0.3, (5, env.action_space.shape[0])).astype(np.float32)
    with EnvPool(task_specs(cfg), parallel=False) as pool:
        first = pool.reset([0], [seed])[0]
        steps = [pool.step([0], [a])[0] for a in acts]
    assert not any(terminated or truncated for _, _, terminated, truncated, _ in steps)
    obs, _ = env.reset(seed=seed)
    assert np.array_equal(obs, first)
    for a, (pool_obs, *pool_rest) in zip(acts, steps):
        obs, *rest = env.step(a)  # reward, terminated, truncated, info
        assert np.array_equal(obs, pool_obs) and rest == pool_rest
    other, _ = env.reset(seed=seed + 1)
    assert not np.array_equal(other, first)
    env.close()


def test_registering_is_light_and_gymnasiums_module_syntax_works():
    code = (
        "import sys, gymnasium; import ftlkit.envs; assert 'pybullet' not in sys.modules\n"
        "env = gymnasium.make('ftlkit.envs:ftlkit/InvertedPendulum-v0'); obs, _ = env.reset(seed=0)\n"
        "print(obs.shape, obs.dtype)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "(64, 64, 3) uint8"


def test_the_docs_example_runs():
    """docs/tasks/README.md's example, as written there: a whole halfcheetah episode, truncated at the limit."""
    text = (Path(__file__).parent.parent / "docs" / "tasks" / "README.md").read_text()
    lines = text.split("\n")
    start = lines.index("    import gymnasium")
    end = next(i for i in range(start, len(lines)) if lines[i] and not lines[i].startswith("    "))
    code = textwrap.dedent("\n".join(lines[start:end]))
    scope: dict = {}
    exec(compile(code, "docs/tasks/README.md", "exec"), scope)
    assert scope["obs"].shape == (64, 64, 3) and scope["truncated"] and not scope["terminated"]
    assert np.array_equal(scope["frame"], scope["obs"])
