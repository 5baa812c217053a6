"""The six pixel PyBullet tasks of the study (docs/study.md section 1).

Every task is a pybullet-envs-gymnasium environment seen through a camera that
follows the robot: the agent gets only a 64x64 RGB uint8 image and the reward.
``Task`` is a gymnasium environment itself: ftlkit's collector steps it, and
``ftlkit.envs`` registers it under the ids below (docs/tasks/README.md).

    short name              ftlkit id                         wraps                                actions
    halfcheetah             ftlkit/HalfCheetah-v0             HalfCheetahBulletEnv-v0              6
    hopper                  ftlkit/Hopper-v0                  HopperBulletEnv-v0                   3
    walker2d                ftlkit/Walker2D-v0                Walker2DBulletEnv-v0                 6
    ant                     ftlkit/Ant-v0                     AntBulletEnv-v0                      8
    invertedpendulum        ftlkit/InvertedPendulum-v0        InvertedPendulumSwingupBulletEnv-v0  1
    inverteddoublependulum  ftlkit/InvertedDoublePendulum-v0  InvertedDoublePendulumBulletEnv-v0   1
                                                              (made a swing-up task here)

Camera: pybullet's CPU tiny renderer in DIRECT mode, FOV 60, aspect 1, yaw 0
(side view), rendered straight at image_size x image_size once per agent
decision. It follows the torso (locomotion), lowered by a per-task offset, from a
per-task distance and pitch; for the pendulums it stays on the track's centre, so
that the whole track and the cart's motion along it are in view (see ``ftlkit.envs.registry.TASKS``
and docs/tasks/README.md).

Action repeat sums the rewards of the repeated environment steps and stops
early on termination. The time limit counts environment steps and ends an
episode as gymnasium's truncation; the locomotion tasks keep their stock early
termination.

Double-pendulum swing-up (the authors never published theirs). The pendulum
starts hanging: hinge angle th1 (cart-pole, from upright) = pi + u1 and th2
(pole-pole, relative to the first pole, so 0 means straight) = u2, with
u1, u2 ~ U(-0.1, 0.1) from the env's seeded rng. It never terminates early.
With both pole lengths L = 0.6 and cart position x in [-1, 1], the per-step
reward in [0, 1] is

    height = (L cos th1 + L cos(th1 + th2) + 2L) / (4L)     # tip height, 0 hanging, 1 upright
    centre = 1 - 0.5 * min(x**2, 1)                          # 1 at the rail centre, 0.5 at its ends
    reward = height * centre

Scores on this task are not comparable with the paper's numbers.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import os
import sys
from collections.abc import Iterator

import gymnasium as gym
import numpy as np


@contextlib.contextmanager
def _quiet_c_output() -> Iterator[None]:
    """Silence what the pybullet C library prints on import and connect (fds 1 and 2)."""
    libc = ctypes.CDLL(None)
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        yield
    finally:
        libc.fflush(None)
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in [*saved, devnull]:
            os.close(fd)


with _quiet_c_output():
    import pybullet
    import pybullet_envs_gymnasium  # noqa: F401  (registers the Bullet envs with gymnasium)
from pybullet_envs_gymnasium.env_bases import MJCFBaseBulletEnv  # noqa: E402 (after pybullet's import in _quiet_c_output)
from pybullet_envs_gymnasium.gym_pendulum_envs import InvertedDoublePendulumBulletEnv  # noqa: E402 (after pybullet's import in _quiet_c_output)
from pybullet_envs_gymnasium.robot_locomotors import WalkerBase  # noqa: E402 (after pybullet's import in _quiet_c_output)
from pybullet_envs_gymnasium.robot_pendula import InvertedDoublePendulum  # noqa: E402 (after pybullet's import in _quiet_c_output)

from ftlkit.envs.registry import ACTION_REPEAT, IMAGE_SIZE, OBS, OBS_KINDS, TASK_NAMES, TASKS, TIME_LIMIT, check_name  # noqa: E402 (after pybullet's import in _quiet_c_output)
from ftlkit.errors import ConfigError  # noqa: E402 (after pybullet's import in _quiet_c_output)

# ---------------------------------------------------------------- double-pendulum swing-up

POLE_LENGTH = 0.6  # both poles of inverted_double_pendulum.xml


def swingup_reward(x: float, th1: float, th2: float) -> float:
    """Normalised tip height times a cart-centring factor, in [0, 1] (module docstring)."""
    tip = POLE_LENGTH * np.cos(th1) + POLE_LENGTH * np.cos(th1 + th2)
    height = (tip + 2 * POLE_LENGTH) / (4 * POLE_LENGTH)
    centre = 1.0 - 0.5 * min(x * x, 1.0)
    return float(height * centre)


class _HangingDoublePendulum(InvertedDoublePendulum):
    """The stock double pendulum, reset hanging down instead of upright."""

    def robot_specific_reset(self, bullet_client) -> None:
        self._p = bullet_client
        self.pole2 = self.parts["pole2"]
        self.slider = self.jdict["slider"]
        self.j1 = self.jdict["hinge"]
        self.j2 = self.jdict["hinge2"]
        u = self.np_random.uniform(low=-0.1, high=0.1, size=2)
        self.j1.reset_current_position(float(np.pi + u[0]), 0)  # first pole points down
        self.j2.reset_current_position(float(u[1]), 0)  # second pole in line with the first
        self.j1.set_motor_torque(0)
        self.j2.set_motor_torque(0)


class InvertedDoublePendulumSwingupBulletEnv(InvertedDoublePendulumBulletEnv):
    """Swing-up: starts hanging, never terminates, reward ``swingup_reward``."""

    def __init__(self, render_mode: str | None = None):
        self.robot = _HangingDoublePendulum()
        MJCFBaseBulletEnv.__init__(self, self.robot, render_mode)
        self.stateId = -1

    def step(self, a):
        self.robot.apply_action(a)
        self.scene.global_step()
        state = self.robot.calc_state()
        x, th1, th2 = state[0], self.robot.j1.get_position(), self.robot.j2.get_position()
        return state.astype(np.float32), swingup_reward(x, th1, th2), False, False, {}


def _make_env(task: str) -> MJCFBaseBulletEnv:
    """The bare env: no gymnasium TimeLimit (Task counts steps itself), DIRECT mode."""
    if task == "inverteddoublependulum":
        return InvertedDoublePendulumSwingupBulletEnv()
    return gym.make(TASKS[task].bullet_id, disable_env_checker=True).unwrapped


# ---------------------------------------------------------------- the task, a gymnasium environment

ENV_STEP_SECONDS = 0.0165  # simulated time per environment step, every task (pybullet_envs_gymnasium's scenes)
RENDER_MODES = ("rgb_array",)


def _check_positive(name: str, value: int) -> None:
    if not isinstance(value, (int, np.integer)) or value < 1:
        raise ConfigError(f"{name}: must be a positive integer, got {value!r}")


def _check_arguments(
    task: str,
    obs: str,
    image_size: int,
    action_repeat: int,
    time_limit: int,
    pad_action_to: int | None,
    pad_state_to: int | None,
    render_mode: str | None,
) -> None:
    """A ConfigError naming the first bad argument, before any env is built."""
    check_name(task, "task")
    if obs not in OBS_KINDS:
        raise ConfigError(f"obs: unknown kind {obs!r}; allowed: {', '.join(OBS_KINDS)}")
    for name, value in [("image_size", image_size), ("action_repeat", action_repeat), ("time_limit", time_limit)]:
        _check_positive(name, value)
    info = TASKS[task]
    if pad_action_to is not None and pad_action_to < info.action_dim:
        raise ConfigError(f"pad_action_to: {pad_action_to} is below the {task} action dim {info.action_dim}")
    if pad_state_to is not None and pad_state_to < info.state_dim:
        raise ConfigError(f"pad_state_to: {pad_state_to} is below the {task} state dim {info.state_dim}")
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ConfigError(f"render_mode: unknown mode {render_mode!r}; allowed: None, {', '.join(RENDER_MODES)}")


class Task(gym.Env):
    """One task with camera observations, action padding, action repeat and a time limit: the one
    implementation, which ftlkit's collector steps and the ids of ``ftlkit.envs`` make.

    Gymnasium's API: ``reset(seed=s)`` returns (obs, info), and the same seed gives the same episode
    for the same actions (``reset()`` goes on with the env's generator, ``np_random``, which draws
    the reset noise). ``step`` returns (obs, reward summed over the repeat, terminated, truncated,
    info): terminated is the env's own termination, truncated the time limit (in environment
    steps), info['env_steps'] the environment steps taken (1..action_repeat). Padding sizes default
    to the task's true sizes; the defaults are ftlkit.envs.registry's (the paper's, also ftlkit.config.Config's).
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 1 / (ENV_STEP_SECONDS * ACTION_REPEAT)}

    def __init__(
        self,
        task: str,
        *,
        obs: str = OBS,
        image_size: int = IMAGE_SIZE,
        action_repeat: int = ACTION_REPEAT,
        time_limit: int = TIME_LIMIT,
        pad_action_to: int | None = None,
        pad_state_to: int | None = None,
        render_mode: str | None = None,
    ):
        _check_arguments(task, obs, image_size, action_repeat, time_limit, pad_action_to, pad_state_to, render_mode)
        info = TASKS[task]
        self.name = task
        self.env = _make_env(task)
        self.camera = info.camera
        self.obs_kind = obs
        self.image_size = image_size
        self.action_repeat = action_repeat
        self.time_limit = time_limit
        self.action_size = info.action_dim if pad_action_to is None else pad_action_to
        self.true_action_size = info.action_dim
        self.state_size = info.state_dim if pad_state_to is None else pad_state_to
        self.obs_shape = (image_size, image_size, 3) if obs == "pixels" else (self.state_size,)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (self.action_size,), np.float32)
        self.observation_space = (
            gym.spaces.Box(0, 255, self.obs_shape, np.uint8)
            if obs == "pixels"
            else gym.spaces.Box(-np.inf, np.inf, self.obs_shape, np.float32)
        )
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": 1 / (ENV_STEP_SECONDS * action_repeat)}
        self._proj = pybullet.computeProjectionMatrixFOV(fov=60, aspect=1.0, nearVal=0.05, farVal=100.0)
        self._steps = 0  # environment steps in this episode
        self._done = True  # no episode until reset

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        """Start an episode: reseed the env's generator (seed given), restore the saved bullet state."""
        connecting = self.env.physicsClientId < 0
        with _quiet_c_output() if connecting else contextlib.nullcontext():
            self.env.reset(seed=None if seed is None else int(seed))
        self.np_random = self.env.np_random  # the generator of the reset noise (a new one when seeded)
        state = self._fresh_reset_state()
        self._steps = 0
        self._done = False
        return self._observe(state), {}

    def _fresh_reset_state(self) -> np.ndarray:
        """Recompute the reset state and potential with up-to-date link positions.

        The stock reset reads link positions right after resetJointState, before
        pybullet updates them, so its state vector and potential (the first
        progress reward) depend on what ran before; forward kinematics fixes that.
        """
        robot, client = self.env.robot, self.env._p
        for body in robot.objects:
            if client.getNumJoints(body) > 0:
                client.getLinkStates(body, list(range(client.getNumJoints(body))), computeForwardKinematics=1)
        if isinstance(robot, WalkerBase):
            robot.initial_z = None  # calc_state takes the fresh torso height as the reference
        state = robot.calc_state()
        self.env.potential = robot.calc_potential()
        return state.astype(np.float32)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        if self._done:
            raise RuntimeError(f"Task.step: the {self.name} episode is over; call reset first")
        env_action = self._env_action(action)
        reward, terminated, n = 0.0, False, 0
        while n < self.action_repeat and not terminated and self._steps < self.time_limit:
            state, r, terminated, _, _ = self.env.step(env_action)
            reward += float(r)
            n += 1
            self._steps += 1
        terminated = bool(terminated)
        truncated = not terminated and self._steps >= self.time_limit
        self._done = terminated or truncated
        return self._observe(state), reward, terminated, truncated, {"env_steps": n}

    def _env_action(self, action: np.ndarray) -> np.ndarray:
        """Drop the padding elements and clip to [-1, 1]."""
        action = np.asarray(action, dtype=np.float32)
        if action.shape != (self.action_size,):
            raise ValueError(f"Task.step: action must have shape ({self.action_size},), got {action.shape}")
        if not np.isfinite(action).all():
            raise ValueError(f"Task.step: action has non-finite values: {action}")
        return np.clip(action[: self.true_action_size], -1.0, 1.0)

    def _observe(self, state: np.ndarray) -> np.ndarray:
        if self.obs_kind == "pixels":
            return self.render_frame()
        padded = np.zeros(self.state_size, dtype=np.float32)
        padded[: len(state)] = state
        return padded

    def render(self) -> np.ndarray | None:
        """render_mode 'rgb_array': the agent's current camera image (render_frame); None: nothing."""
        return self.render_frame() if self.render_mode == "rgb_array" else None

    def render_frame(self, size: int | None = None) -> np.ndarray:
        """The current camera image, uint8 [size, size, 3] (default: the agent's image_size)."""
        cam = self.camera
        x, y, z = self.env.robot.parts[cam.part].current_position()
        x = x if cam.follow_x else 0.0
        view = pybullet.computeViewMatrixFromYawPitchRoll(
            cameraTargetPosition=[x, y, z + cam.dz],
            distance=cam.distance,
            yaw=0.0,
            pitch=cam.pitch,
            roll=0.0,
            upAxisIndex=2,
        )
        size = size or self.image_size
        _, _, rgba, _, _ = self.env._p.getCameraImage(
            size, size, view, self._proj, renderer=pybullet.ER_TINY_RENDERER, flags=pybullet.ER_NO_SEGMENTATION_MASK
        )
        return np.asarray(rgba, dtype=np.uint8).reshape(size, size, 4)[:, :, :3]

    def close(self) -> None:
        self.env.close()


# ---------------------------------------------------------------- pictures for checking cameras


def first_frames(task: str, n: int = 4, image_size: int = 64, seed: int = 0) -> np.ndarray:
    """The reset frame and the next n-1 frames under seeded random actions, [n, H, W, 3]."""
    env = Task(task, image_size=image_size)
    rng = np.random.default_rng(seed)
    frames = [env.reset(seed=seed)[0]]
    for _ in range(n - 1):
        obs, _, terminated, truncated, _ = env.step(rng.uniform(-1, 1, env.action_size).astype(np.float32))
        frames.append(obs)
        if terminated or truncated:
            break
    env.close()
    return np.stack(frames)


def save_first_frames(out_dir: str, n: int = 4, image_size: int = 64, scale: int = 3) -> list[str]:
    """Write <out_dir>/<task>.png: a strip of each task's first n frames, upscaled (nearest)."""
    from PIL import Image

    os.makedirs(out_dir, exist_ok=True)
    paths = []
    for task in TASK_NAMES:
        frames = first_frames(task, n, image_size)
        strip = np.concatenate(list(frames), axis=1)
        strip = strip.repeat(scale, axis=0).repeat(scale, axis=1)
        path = os.path.join(out_dir, f"{task}.png")
        Image.fromarray(strip).save(path, optimize=True)
        paths.append(path)
    return paths


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Pictures of each task's first camera frames.")
    parser.add_argument("--pictures", metavar="DIR", required=True, help="output folder, e.g. docs/tasks")
    parser.add_argument("--frames", type=int, default=4)
    args = parser.parse_args(argv)
    for path in save_first_frames(args.pictures, n=args.frames):
        print(path)


if __name__ == "__main__":
    main()
