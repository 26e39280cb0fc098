"""Demonstrations from the scripted experts, in robomimic's HDF5 layout."""

from __future__ import annotations

import os
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from sime.config import DemoStrategies
from sime.envs import make_env
from sime.envs.experts import make_expert
from sime.envs.robomimic import MODEL_SEED, RobomimicEnv
from sime.episodes import Episode
from sime.storage import write_hdf5


def as_obs_dict(obs: Any) -> dict[str, np.ndarray]:
    """Dict observations as they are; a flat observation under the key ``"obs"``."""
    return dict(obs) if isinstance(obs, dict) else {"obs": np.asarray(obs)}


def record_expert_episode(env: gym.Env, expert, seed: int, rng: np.random.Generator) -> Episode:
    """Run the expert from ``env.reset(seed=seed)`` until the first success or the time limit."""
    obs, _ = env.reset(seed=seed)
    expert.reset(env.unwrapped, rng)
    sim = env.unwrapped
    observations, actions, rewards, states = [], [], [], []
    metadata: dict[str, Any] = {"source": "scripted_expert", "seed": seed, "strategy": expert.strategy}
    if isinstance(sim, RobomimicEnv):
        metadata["model_file"] = sim.get_state()["model"]
    else:
        metadata["initial_state"] = {k: np.asarray(v).tolist() for k, v in sim.get_state().items()}
    success = False
    while True:
        if isinstance(sim, RobomimicEnv):
            states.append(sim.get_state()["states"])
        # Meta-World's experts read the state vector, which camera envs put under "obs".
        action = expert(obs["obs"] if isinstance(obs, dict) and "obs" in obs else obs)
        observations.append(as_obs_dict(obs))
        obs, reward, terminated, truncated, info = env.step(action)
        actions.append(action)
        rewards.append(reward)
        success = bool(info["success"])
        if success or terminated or truncated:
            break
    return Episode(
        observations={k: np.stack([o[k] for o in observations]) for k in observations[0]},
        actions=np.stack(actions),
        rewards=np.array(rewards, np.float32),
        success=success,
        states=np.stack(states) if states else None,
        metadata=metadata,
    )


DEMO_STRATEGIES = typing.get_args(DemoStrategies)


def collect_demos(
    task: str,
    count: int,
    seed: int = 0,
    progress: bool = True,
    max_tries: int | None = None,
    nuisance: bool = False,
    strategies: str = "by_state",
    cameras: Sequence[str] = (),
    image_size: int = 84,
) -> list[Episode]:
    """``count`` successful expert demonstrations of ``task``, from initial states seeded by ``seed``.

    ``strategies="by_state"`` (default): each demonstration plays the strategy a person would
    pick for its initial state (the expert's ``choose``), so that the state decides the mode
    except near a boundary, as with human demonstrators. ``"in_turn"``: the strategies take
    turns, each an equal share (±1) whatever the state. Each demonstration records its
    strategy in its metadata (``"strategy"``); ``nuisance`` adds random speed and pauses.
    ``cameras`` records each camera's ``<camera>_image`` beside the state (the envs' ``cameras=``).
    """
    if count < 1:
        raise ValueError(f"count must be positive, got {count}")
    if strategies not in DEMO_STRATEGIES:
        raise ValueError(f"strategies must be one of {DEMO_STRATEGIES}, got {strategies!r}")
    env = make_env(task, **_camera_kwargs(cameras, image_size))
    if strategies == "by_state":
        experts = [make_expert(task, nuisance=nuisance, by_state=True)]
    else:
        experts = [make_expert(task, strategy=s, nuisance=nuisance) for s in make_expert(task).strategies]
    max_tries = max_tries or 3 * count + 10
    demos: list[Episode] = []
    tries = 0
    with tqdm(total=count, desc=f"demos {task}", disable=not progress, leave=False) as bar:
        while len(demos) < count:
            if tries >= max_tries:
                raise RuntimeError(f"the {task} expert succeeded only {len(demos)} times in {tries} tries")
            expert = experts[len(demos) % len(experts)]
            episode = record_expert_episode(env, expert, seed * 100_003 + tries, np.random.default_rng([seed, tries]))
            tries += 1
            if episode.success:
                demos.append(episode.replace(initial_state_id=len(demos)))
                bar.update(1)
    env.close()
    return demos


def _camera_kwargs(cameras: Sequence[str], image_size: int) -> dict[str, Any]:
    return {"cameras": tuple(cameras), "image_size": image_size} if cameras else {}


def env_args_for(
    task: str, cameras: Sequence[str] = (), image_size: int = 84, model_seed: int | None = MODEL_SEED
) -> dict[str, Any]:
    """robomimic's ``env_args`` for a task, with its camera settings (sime adds ``sime_task``);
    ``model_seed`` is the one a RoboMimic env was built with (see :class:`RobomimicEnv`)."""
    from sime.envs import env_id

    spec = gym.spec(env_id(task))
    env_kwargs: dict[str, Any] = {}
    if cameras:  # robomimic's own names for the camera settings
        env_kwargs = {"camera_names": list(cameras), "camera_heights": image_size, "camera_widths": image_size}
    if spec.entry_point.endswith("RobomimicEnv"):
        from sime.envs.robomimic import TASKS

        # robomimic hands env_kwargs to robosuite.make, whose seed fixes the model a replay builds
        env_kwargs["seed"] = model_seed
        return {"env_name": TASKS[task].env_name, "type": 1, "env_kwargs": env_kwargs, "sime_task": task}
    return {"env_name": task, "type": "metaworld", "env_kwargs": env_kwargs, "sime_task": task}


def task_from_env_args(env_args: dict[str, Any]) -> str | None:
    """The task a robomimic file was recorded on: sime's own tag, or robomimic's ``env_name``
    (``PickPlaceCan`` → ``Can``); None when the file does not say."""
    from sime.envs.robomimic import TASKS

    if env_args.get("sime_task"):
        return env_args["sime_task"]
    by_env_name = {spec.env_name: task for task, spec in TASKS.items()}
    name = env_args.get("env_name")
    return by_env_name.get(name, name if env_args.get("type") == "metaworld" else None)


def write_demos(
    task: str,
    count: int,
    path: str | os.PathLike,
    seed: int = 0,
    progress: bool = True,
    strategies: str = "by_state",
    cameras: Sequence[str] = (),
    image_size: int = 84,
) -> Path:
    """Collect and write ``count`` demonstrations to a robomimic-format HDF5 file (see
    :func:`collect_demos`); camera images are stored compressed, one chunk per frame."""
    demos = collect_demos(task, count, seed, progress, strategies=strategies, cameras=cameras, image_size=image_size)
    return write_hdf5(path, demos, env_args=env_args_for(task, cameras, image_size))
