"""Simulated task suites: the only part of sime that imports a simulator.

Importing this module registers gymnasium ids (the simulators themselves load on ``make``):

- ``sime/Lift-v0``, ``sime/Can-v0``, ``sime/Square-v0``, ``sime/Transport-v0``,
  ``sime/ToolHang-v0``: RoboMimic tasks on robosuite, robomimic's evaluation horizons;
- ``sime/MetaWorld-<task>-v3`` for the 50 Meta-World v3 tasks, 500 steps.

``gym.make("sime.envs:sime/Lift-v0")`` imports and registers in one call.
"""

from __future__ import annotations

import difflib
import os
import sys
from collections.abc import Callable, Sequence
from functools import partial

import gymnasium as gym

# Camera observations render offscreen, and mujoco fixes its GL backend when it is first
# imported (by either simulator), so the headless default is chosen here, before both.
if sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
    os.environ.setdefault("MUJOCO_GL", "egl")

from sime.envs.metaworld import MAX_EPISODE_STEPS, MetaWorldEnv, task_names
from sime.envs.robomimic import TASKS, RobomimicEnv, low_dim_keys

__all__ = [
    "MetaWorldEnv",
    "RobomimicEnv",
    "all_tasks",
    "canonical_task",
    "env_id",
    "low_dim_keys",
    "make_env",
    "register_envs",
    "task_names",
]


def all_tasks() -> list[str]:
    """Every task name: the RoboMimic tasks, then Meta-World's (when installed)."""
    try:
        names = task_names()
    except ImportError:  # Meta-World is an optional extra
        names = []
    return list(TASKS) + list(names)


def canonical_task(name: str) -> str:
    """The task name for ``name``, which may also be its registered id (``sime/Lift-v0``,
    ``sime/MetaWorld-reach-v3``, with or without the ``sime.envs:`` prefix)."""
    tasks = all_tasks()
    bare = name.removeprefix("sime.envs:").removeprefix("sime/").removeprefix("MetaWorld-")
    bare = bare.removesuffix("-v0") if bare.removesuffix("-v0") in TASKS else bare
    if bare in tasks:
        return bare
    close = difflib.get_close_matches(bare, tasks, n=3, cutoff=0.6) or difflib.get_close_matches(bare.lower(), tasks, n=3)
    hint = f"; did you mean {' or '.join(map(repr, close))}?" if close else "; `sime tasks` lists them"
    raise ValueError(f"unknown task {name!r}{hint}")


def env_id(task: str) -> str:
    """The registered id of a task: ``Lift`` → ``sime/Lift-v0``, ``pick-place-v3`` → ``sime/MetaWorld-pick-place-v3``."""
    if task in TASKS:
        return f"sime/{task}-v0"
    if task.endswith("-v3"):
        return f"sime/MetaWorld-{task}"
    raise ValueError(f"unknown task {task!r}: a RoboMimic task {sorted(TASKS)} or a Meta-World v3 name")


def register_envs() -> None:
    for task, spec in TASKS.items():
        if env_id(task) not in gym.registry:
            gym.register(env_id(task), "sime.envs.robomimic:RobomimicEnv", max_episode_steps=spec.horizon, kwargs={"task": task})
    for task in all_tasks()[len(TASKS) :]:
        if env_id(task) not in gym.registry:
            gym.register(
                env_id(task), "sime.envs.metaworld:MetaWorldEnv", max_episode_steps=MAX_EPISODE_STEPS, kwargs={"task": task}
            )


def rollout_env_factory(
    task: str, max_episode_steps: int | None = None, cameras: Sequence[str] = (), image_size: int = 84, **env_kwargs
) -> Callable[[], gym.Env]:
    """The env factory of collection and evaluation: success ends an episode; the task's own
    episode limit unless ``max_episode_steps`` is given; ``cameras`` add ``<camera>_image``
    observations of ``image_size`` pixels; ``env_kwargs`` go to the env (e.g. RoboMimic's
    ``gripper_hysteresis``)."""
    kwargs: dict = {"terminate_on_success": True, **env_kwargs}
    if cameras:
        kwargs.update(cameras=tuple(cameras), image_size=image_size)
    if max_episode_steps is not None:
        kwargs["max_episode_steps"] = max_episode_steps
    return partial(make_env, canonical_task(task), **kwargs)


def make_env(task: str, **kwargs) -> gym.Env:
    """``gym.make`` by task name (or registered id), with registration done."""
    register_envs()
    return gym.make(env_id(canonical_task(task)), **kwargs)


register_envs()
