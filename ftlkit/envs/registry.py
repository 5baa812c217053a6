"""The task registry: the study's six tasks by short name, their environment ids, sizes and cameras.

Each task has two ids: ``env_id``, ftlkit's own gymnasium id (ftlkit.envs registers it: the pixel task as
ftlkit trains on it), and ``bullet_id``, the pybullet-envs-gymnasium environment it wraps.

Light on purpose (no pybullet, no torch): config validation, the study runner and the notebooks'
parameter checks use it; ftlkit.envs.tasks builds the environments.
"""

from __future__ import annotations

from dataclasses import dataclass

from ftlkit.errors import ConfigError

OBS_KINDS = ("pixels", "state")
# The tasks as the paper has them, the defaults of Task and of ftlkit.config.Config: 64x64 RGB images,
# each agent decision repeated for 2 environment steps, 1000 environment steps an episode.
OBS, IMAGE_SIZE, ACTION_REPEAT, TIME_LIMIT = "pixels", 64, 2, 1000


@dataclass(frozen=True)
class Camera:
    """A side-view camera that follows one body part of the robot (or, fixed, looks at the track's centre)."""

    part: str  # body part followed (its position is read every frame)
    distance: float  # metres from the look-at point
    pitch: float = 0.0  # degrees, negative looks down
    dz: float = 0.0  # look-at point = part position + (0, 0, dz)
    follow_x: bool = True  # False: look at x = 0, so that the cart's motion along the track is visible


@dataclass(frozen=True)
class TaskInfo:
    env_id: str
    bullet_id: str
    action_dim: int
    state_dim: int
    camera: Camera


TASKS: dict[str, TaskInfo] = {
    "halfcheetah": TaskInfo(
        "ftlkit/HalfCheetah-v0", "HalfCheetahBulletEnv-v0", 6, 26, Camera("torso", 1.6, -10.0, -0.2)
    ),
    "hopper": TaskInfo("ftlkit/Hopper-v0", "HopperBulletEnv-v0", 3, 15, Camera("torso", 1.9, -10.0, -0.55)),
    "walker2d": TaskInfo("ftlkit/Walker2D-v0", "Walker2DBulletEnv-v0", 6, 22, Camera("torso", 1.9, -10.0, -0.55)),
    "ant": TaskInfo("ftlkit/Ant-v0", "AntBulletEnv-v0", 8, 28, Camera("torso", 2.6, -25.0, -0.2)),
    "invertedpendulum": TaskInfo(
        "ftlkit/InvertedPendulum-v0", "InvertedPendulumSwingupBulletEnv-v0", 1, 5, Camera("cart", 1.9, follow_x=False)
    ),
    "inverteddoublependulum": TaskInfo(
        "ftlkit/InvertedDoublePendulum-v0",
        "InvertedDoublePendulumBulletEnv-v0",
        1,
        9,
        Camera("cart", 2.6, follow_x=False),
    ),
}
TASK_NAMES: tuple[str, ...] = tuple(TASKS)


def check_name(task: str, param: str) -> None:
    """A ConfigError naming the parameter `param` unless task is one of TASK_NAMES."""
    if task not in TASKS:
        raise ConfigError(f"{param}: unknown task {task!r}; allowed: {', '.join(TASK_NAMES)}")


def check_tasks(tasks: list[str]) -> None:
    """Refuse an empty list, unknown names and duplicates."""
    if isinstance(tasks, str):
        raise ConfigError(f"tasks: expected a list of task names, got the string {tasks!r}")
    if len(tasks) == 0:
        raise ConfigError(f"tasks: empty list; give one or more of: {', '.join(TASK_NAMES)}")
    for task in tasks:
        check_name(task, "tasks")
    duplicates = sorted({t for t in tasks if tasks.count(t) > 1})
    if duplicates:
        raise ConfigError(f"tasks: duplicate task(s) {', '.join(duplicates)}; each task may appear once")


def action_dim(task: str) -> int:
    """The task's true action dimension (without building the env)."""
    check_name(task, "task")
    return TASKS[task].action_dim


def state_dim(task: str) -> int:
    """The dimension of the task's proprioceptive state vector (without building the env)."""
    check_name(task, "task")
    return TASKS[task].state_dim
