"""Rollout workers on a Ray cluster: a gymnasium vector env whose sub-envs are Ray actors.

``collect(..., backend="ray")`` (``--ray [ADDRESS]`` on the command line) plays its jobs on
:class:`RayVectorEnv` instead of local processes; nothing else changes. Each actor owns one
env inside a :class:`~sime.MultiAttemptWrapper`, anywhere on the cluster; the policy stays
in the driver and is batched across actors exactly as across local workers, because a
diffusion policy's batched call costs little more than a single one and a policy per node
would have to be kept in sync with every retraining.

An actor that dies (its node lost, ``ray.kill``) is replaced by a new one, and the episode
it was playing is reported to the runner as lost (``info["worker_lost"]``), which replays
that (state, attempt) in the same batch row on the new actor: the wrapper restores the state
from its seed and the row's noise is seeded per episode, so the replay equals the episode the
dead actor would have played, and nothing is stored twice.

Requires ``pip install "sime[ray]"``; on a cluster, every node needs sime and the task's
simulator installed. ``ray.init(address)`` joins a cluster started with ``ray start --head``;
no address starts Ray on this machine.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import ray
from gymnasium.vector.utils import batch_space, create_empty_array

from sime.wrappers import MultiAttemptWrapper

MAX_RESTARTS = 3  # replacements of one row's actor before the collection gives up


@ray.remote
class EnvActor:
    """One ``MultiAttemptWrapper(env_fn())`` in a Ray worker process."""

    def __init__(self, env_fn: Callable[[], gym.Env], attempts: int):
        self.env = MultiAttemptWrapper(env_fn(), attempts=attempts)

    def spaces(self) -> tuple[gym.Space, gym.Space]:
        return self.env.observation_space, self.env.action_space

    def set_wrapper_attr(self, name: str, value: Any) -> None:
        self.env.set_wrapper_attr(name, value)

    def reset(self, seed: int | None, options: dict[str, Any] | None):
        return self.env.reset(seed=seed, options=options)

    def step(self, action):
        return self.env.step(action)

    def pid(self) -> int:
        import os

        return os.getpid()

    def close(self) -> None:
        self.env.close()


def init(address: str | None = None) -> None:
    """Join the Ray cluster at ``address``, or start Ray here; a no-op when Ray is running."""
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False)


class RayVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` multi-attempt envs, each a Ray actor, stepped together like
    :class:`gymnasium.vector.AsyncVectorEnv` with autoreset off (resets through ``reset_mask``).

    Args:
        env_fn: makes the raw env; called inside each actor, so it must pickle (a function
            or ``functools.partial``, not a lambda over local objects the nodes lack).
        num_envs: actors.
        attempts: attempts per initial state of each actor's :class:`~sime.MultiAttemptWrapper`.
        address: the cluster to join (``"auto"``, ``"ray://host:10001"``); None starts Ray here.

    Example (not run here: it starts Ray)::

        envs = RayVectorEnv(rollout_env_factory("Lift", 200), num_envs=32, attempts=5, address="auto")
        episodes = collect(policy, None, 100, 5, envs=envs)
    """

    def __init__(self, env_fn: Callable[[], gym.Env], num_envs: int, attempts: int, address: str | None = None):
        if num_envs < 1 or attempts < 1:
            raise ValueError(f"num_envs and attempts must be positive, got {num_envs}, {attempts}")
        init(address)
        self.env_fn, self.attempts, self.num_envs = env_fn, attempts, num_envs
        self.actors = [self._new_actor() for _ in range(num_envs)]
        self.single_observation_space, self.single_action_space = ray.get(self.actors[0].spaces.remote())
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.metadata = {"autoreset_mode": gym.vector.AutoresetMode.DISABLED}
        self.restarts = [0] * num_envs
        self._pending: list[tuple[str, Any]] | None = None  # set_attr values, sent with the next reset
        self._obs = create_empty_array(self.single_observation_space, num_envs)

    def _new_actor(self):
        return EnvActor.remote(self.env_fn, self.attempts)

    def _replace(self, i: int) -> None:
        self.restarts[i] += 1
        if self.restarts[i] > MAX_RESTARTS:
            raise RuntimeError(f"the actor of worker {i} died {self.restarts[i]} times; giving up")
        self.actors[i] = self._new_actor()

    def set_attr(self, name: str, values: Any) -> None:
        values = values if isinstance(values, (list, tuple)) else [values] * self.num_envs
        if len(values) != self.num_envs:
            raise ValueError(f"set_attr needs {self.num_envs} values, got {len(values)}")
        self._pending = [(name, v) for v in values]  # sent with the next reset: Ray keeps an actor's calls in order

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None):
        options = dict(options or {})
        mask = options.pop("reset_mask", np.ones(self.num_envs, bool))
        seeds = seed if isinstance(seed, (list, tuple)) else [seed] * self.num_envs
        pending, self._pending = self._pending, None
        rows = list(np.flatnonzero(mask))
        for _ in range(MAX_RESTARTS + 1):
            calls = {}
            for i in rows:
                if pending is not None:
                    self.actors[i].set_wrapper_attr.remote(*pending[i])
                calls[i] = self.actors[i].reset.remote(seeds[i], options or None)
            results, lost = _gather(calls)
            for i in lost:
                self._replace(i)
            rows = lost
            if not lost:
                break
        infos: dict[str, Any] = {}
        for i, (obs, info) in sorted(results.items()):
            self._set_obs(i, obs)
            infos = self._add_info(infos, info, i)
        return copy.deepcopy(self._obs), infos  # as AsyncVectorEnv(copy=True): callers keep earlier batches

    def step(self, actions):
        calls = {i: actor.step.remote(actions[i]) for i, actor in enumerate(self.actors)}
        results, lost = _gather(calls)
        rewards = np.zeros(self.num_envs)
        terminated, truncated = np.zeros(self.num_envs, bool), np.zeros(self.num_envs, bool)
        infos: dict[str, Any] = {}
        for i, (obs, reward, term, trunc, info) in sorted(results.items()):
            self._set_obs(i, obs)
            rewards[i], terminated[i], truncated[i] = reward, term, trunc
            infos = self._add_info(infos, dict(info, worker_lost=False), i)
        for i in lost:  # its episode ends here, unfinished; the runner replays it on the new actor
            self._replace(i)
            truncated[i] = True
            infos = self._add_info(infos, {"worker_lost": True, "success": False}, i)
        return copy.deepcopy(self._obs), rewards, terminated, truncated, infos

    def _set_obs(self, i: int, obs) -> None:
        if isinstance(self._obs, dict):
            for key, value in obs.items():
                self._obs[key][i] = value
        else:
            self._obs[i] = obs

    def close_extras(self, **kwargs) -> None:
        for actor in self.actors:
            try:
                ray.get(actor.close.remote())
            except ray.exceptions.RayActorError:
                pass
            ray.kill(actor)


def _gather(calls: dict[int, Any]) -> tuple[dict[int, Any], list[int]]:
    """Results of the calls that returned, and the rows whose actor died."""
    try:  # one round trip for the whole batch in the common case
        return dict(zip(calls, ray.get(list(calls.values())))), []
    except ray.exceptions.RayActorError:
        pass
    results, lost = {}, []
    for i, ref in calls.items():
        try:
            results[i] = ray.get(ref)
        except ray.exceptions.RayActorError:
            lost.append(i)
    return results, lost
