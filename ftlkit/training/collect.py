"""Stepping tasks in lockstep, each env in its own process.

Each env is a ``ftlkit.envs.tasks.Task``, the gymnasium environment that ``ftlkit.envs`` registers
(gymnasium's reset and step; an episode ends when it is terminated or truncated). The main process runs the policy
batched over all envs. With ``parallel=True``
every env but the last steps in its own worker process (multiprocessing 'spawn'
context, pipes), built there from a picklable ``TaskSpec``, and the last env
steps in the main process while the workers step theirs: n envs, n processes,
and one pipe round trip fewer on the path of each round. With
``parallel=False`` all envs run in the main process, one after the other; both
give exactly the same episodes.

The episodes come back as ``ftlkit.training.episode.Episode``s.

An error in an env (in a worker or in-process) is raised in the parent as a
``WorkerError`` naming the task and carrying the traceback text.
"""

from __future__ import annotations

import multiprocessing as mp
import signal
import time
import traceback
from dataclasses import asdict, dataclass
from typing import Any, Protocol

import numpy as np

from ftlkit.config import Config
from ftlkit.envs.tasks import Task
from ftlkit.training.episode import Episode


@dataclass(frozen=True)
class TaskSpec:
    """Picklable recipe for a ``Task``: its keyword arguments, with Task's defaults (Config's)."""

    task: str
    obs: str = Config.obs
    image_size: int = Config.image_size
    action_repeat: int = Config.action_repeat
    time_limit: int = Config.time_limit
    pad_action_to: int | None = None
    pad_state_to: int | None = None

    def make(self) -> Task:
        return Task(**asdict(self))


class WorkerError(RuntimeError):
    """An env raised (or its worker died); the message carries the task name and traceback."""


# ---------------------------------------------------------------- one env, in-process or in a worker


def _handle(task: Task, cmd: str, data: Any) -> Any:
    """Run one command on a task: the same code in-process and in a worker. reset: the observation;
    step: gymnasium's (obs, reward, terminated, truncated, info)."""
    if cmd == "reset":
        return task.reset(seed=data)[0]
    if cmd == "step":
        return task.step(data)
    if cmd == "close":
        return task.close()
    raise ValueError(f"cmd: unknown command {cmd!r}; allowed: reset, step, close")


def _worker(conn, spec: TaskSpec) -> None:
    """Worker process: build the task, then answer (cmd, data) messages with (ok, result)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    try:
        task = spec.make()
        conn.send((True, (task.action_size, task.obs_shape)))
    except Exception:
        conn.send((False, traceback.format_exc()))
        return
    while True:
        try:
            cmd, data = conn.recv()
        except (EOFError, OSError):  # the parent is gone
            break
        try:
            conn.send((True, _handle(task, cmd, data)))
        except Exception:
            conn.send((False, traceback.format_exc()))
        if cmd == "close":
            break
    conn.close()


class _LocalEnv:
    """An env in this process, with the worker's send/receive interface."""

    def __init__(self, spec: TaskSpec):
        self.spec = spec
        self._result: Any = None
        self._error: Exception | None = None
        try:
            self.task = spec.make()
        except Exception as exc:
            raise WorkerError(_error_text(spec, traceback.format_exc())) from exc
        self.action_size, self.obs_shape = self.task.action_size, self.task.obs_shape

    def send(self, cmd: str, data: Any = None) -> None:
        try:
            self._result, self._error = _handle(self.task, cmd, data), None
        except Exception as exc:
            self._result, self._error = None, exc

    def receive(self) -> Any:
        if self._error is not None:
            detail = "".join(traceback.format_exception(self._error))
            raise WorkerError(_error_text(self.spec, detail)) from self._error
        return self._result

    def close(self) -> None:
        self.task.close()


class _RemoteEnv:
    """An env in its own daemon worker process, reached through a pipe."""

    def __init__(self, spec: TaskSpec, ctx):
        self.spec = spec
        self._conn, child = ctx.Pipe()
        self._process = ctx.Process(target=_worker, args=(child, spec), daemon=True, name=f"ftlkit-env-{spec.task}")
        self._process.start()
        child.close()

    def ready(self) -> None:
        """Wait until the worker has built its task."""
        self.action_size, self.obs_shape = self.receive()

    def send(self, cmd: str, data: Any = None) -> None:
        try:
            self._conn.send((cmd, data))
        except OSError:  # includes BrokenPipeError
            self._died()

    def receive(self) -> Any:
        try:
            ok, result = self._conn.recv()
        except (EOFError, OSError):
            self._died()
        if not ok:
            raise WorkerError(_error_text(self.spec, result))
        return result

    def _died(self) -> None:
        self._process.join(timeout=1.0)
        raise WorkerError(_error_text(self.spec, f"the worker died (exit code {self._process.exitcode})"))

    def close(self) -> None:
        if self._process.is_alive():
            try:
                self._conn.send(("close", None))
                self._conn.recv()
            except (EOFError, OSError):
                pass
        self._process.join(timeout=5.0)
        if self._process.is_alive():
            self._process.terminate()
            self._process.join()
        self._conn.close()


def _error_text(spec: TaskSpec, detail: str) -> str:
    return f"env for task '{spec.task}' failed:\n{detail}"


# ---------------------------------------------------------------- the pool


class EnvPool:
    """One env per spec; when ``parallel``, a worker process per env but the last, which steps in
    this process while the workers step."""

    def __init__(self, specs: list[TaskSpec], parallel: bool = True):
        if len(specs) == 0:
            raise ValueError("specs: empty list; give one TaskSpec per env")
        self.specs = list(specs)
        self.parallel = parallel
        self._envs: list[_LocalEnv | _RemoteEnv] = []
        try:
            if parallel:
                ctx = mp.get_context("spawn")
                remote = [_RemoteEnv(spec, ctx) for spec in self.specs[:-1]]
                self._envs = [*remote]
                self._envs.append(_LocalEnv(self.specs[-1]))  # built while the workers build theirs
                for env in remote:
                    env.ready()
            else:
                for spec in self.specs:
                    self._envs.append(_LocalEnv(spec))
        except BaseException:
            self.close()
            raise
        self.tasks = [spec.task for spec in self.specs]
        self.action_sizes = [env.action_size for env in self._envs]
        self.obs_shapes = [tuple(env.obs_shape) for env in self._envs]

    def __len__(self) -> int:
        return len(self._envs)

    def run(self, commands: list[tuple[int, str, Any]]) -> list[Any]:
        """Run every (env, cmd, data) at the same time (a mix of steps and resets, say): the
        workers' commands are sent first, then the in-process env runs its own, then every
        result is received (all of them, so that no answer is left in a pipe when one raises)."""
        for i, cmd, data in sorted(commands, key=lambda c: isinstance(self._envs[c[0]], _LocalEnv)):
            self._envs[i].send(cmd, data)
        results, errors = [], []
        for i, _, _ in commands:
            try:
                results.append(self._envs[i].receive())
            except WorkerError as err:
                errors.append(err)
        if errors:
            raise errors[0]
        return results

    def reset(self, envs: list[int], seeds: list[int]) -> list[np.ndarray]:
        """Reset the chosen envs (in parallel) and return their observations."""
        return self.run([(i, "reset", int(seed)) for i, seed in zip(envs, seeds, strict=True)])

    def step(self, envs: list[int], actions: list[np.ndarray]) -> list[tuple[np.ndarray, float, bool, bool, dict]]:
        """Step the chosen envs (in parallel): gymnasium's (obs, reward, terminated, truncated, info) each."""
        return self.run([(i, "step", action) for i, action in zip(envs, actions, strict=True)])

    def close(self) -> None:
        for env in self._envs:
            env.close()
        self._envs = []

    def __enter__(self) -> EnvPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ---------------------------------------------------------------- policies and episodes


class Policy(Protocol):
    def reset(self, n: int) -> None:
        """Start n new episodes."""

    def act(self, obs: np.ndarray, active: np.ndarray) -> np.ndarray:
        """obs [n, *obs_shape], active bool [n] -> actions float32 [n, action_size]; inactive rows are ignored."""


class RandomPolicy:
    """Uniform actions in [-1, 1] from a seeded generator."""

    def __init__(self, action_size: int, seed: int):
        self.action_size = action_size
        self._rng = np.random.default_rng(seed)

    def reset(self, n: int) -> None:
        pass

    def act(self, obs: np.ndarray, active: np.ndarray) -> np.ndarray:
        return self._rng.uniform(-1.0, 1.0, (len(obs), self.action_size)).astype(np.float32)


class _EpisodeBuilder:
    def __init__(self, task: str, obs: np.ndarray, action_size: int):
        self.task = task
        self.obs = [obs]
        self.action = [np.zeros(action_size, np.float32)]
        self.reward = [0.0]
        self.env_steps = 0

    def add(self, obs: np.ndarray, action: np.ndarray, reward: float, env_steps: int) -> None:
        self.obs.append(obs)
        self.action.append(action)
        self.reward.append(reward)
        self.env_steps += env_steps

    def build(self) -> Episode:
        return Episode(
            self.task,
            np.stack(self.obs),
            np.stack(self.action).astype(np.float32),
            np.asarray(self.reward, dtype=np.float32),
            self.env_steps,
        )


def _check_envs(pool: EnvPool, envs: list[int]) -> tuple[int, tuple]:
    """The chosen envs must exist, be distinct and share action size and obs shape."""
    if len(envs) == 0 or len(set(envs)) != len(envs) or not all(0 <= i < len(pool) for i in envs):
        raise ValueError(f"envs: need distinct indices in 0..{len(pool) - 1}, got {envs}")
    sizes = {pool.action_sizes[i] for i in envs}
    shapes = {pool.obs_shapes[i] for i in envs}
    if len(sizes) > 1 or len(shapes) > 1:
        raise ValueError(
            f"envs: action sizes {sorted(sizes)} and obs shapes {sorted(shapes)} must agree; "
            "pad actions (pad_action_to) and states (pad_state_to) to common sizes"
        )
    return sizes.pop(), shapes.pop()


def run_episodes(pool: EnvPool, policy: Policy, seeds: list[int], envs: list[int] | None = None) -> list[Episode]:
    """One full episode in each chosen env (default: all), in lockstep; returned in env order."""
    envs = list(range(len(pool))) if envs is None else list(envs)
    if len(seeds) != len(envs):
        raise ValueError(f"seeds: need one seed per env ({len(envs)}), got {len(seeds)}")
    action_size, _ = _check_envs(pool, envs)
    obs = pool.reset(envs, seeds)
    policy.reset(len(envs))
    episodes = [_EpisodeBuilder(pool.tasks[i], o, action_size) for i, o in zip(envs, obs)]
    active = np.ones(len(envs), dtype=bool)
    while active.any():
        actions = np.asarray(policy.act(np.stack(obs), active.copy()), dtype=np.float32)
        if actions.shape != (len(envs), action_size):
            raise ValueError(f"policy.act: must return shape {(len(envs), action_size)}, got {actions.shape}")
        rows = np.flatnonzero(active)
        results = pool.step([envs[k] for k in rows], [actions[k] for k in rows])
        for k, (o, reward, terminated, truncated, info) in zip(rows, results):
            episodes[k].add(o, actions[k].copy(), reward, info["env_steps"])
            obs[k] = o
            active[k] = not (terminated or truncated)
    return [e.build() for e in episodes]


def throughput(specs: list[TaskSpec], steps: int, parallel: bool) -> float:
    """Agent decisions per second (all envs together), rendering, random actions.

    Every round steps each env once, or resets it where its episode ended in the round before
    (in the same round, so that one env's reset overlaps the others' steps), until ``steps``
    decisions in total are taken; pool start-up and the first resets are not timed.
    """
    with EnvPool(specs, parallel=parallel) as pool:
        everyone = list(range(len(pool)))
        pool.reset(everyone, everyone)
        rng = np.random.default_rng(0)
        ended = [False] * len(pool)
        decisions, episodes = 0, len(pool)
        start = time.perf_counter()
        while decisions < steps:
            commands: list[tuple[int, str, Any]] = []
            for i, size in enumerate(pool.action_sizes):
                if ended[i]:
                    commands.append((i, "reset", episodes))
                    episodes += 1
                else:
                    commands.append((i, "step", rng.uniform(-1, 1, size).astype(np.float32)))
            results = pool.run(commands)
            for (i, cmd, _), result in zip(commands, results):
                ended[i] = cmd == "step" and (result[2] or result[3])
                decisions += cmd == "step"
        return decisions / (time.perf_counter() - start)
