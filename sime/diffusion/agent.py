"""Run a chunk policy step by step in N environments at once (one policy call per chunk)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import gymnasium as gym
import numpy as np
import torch

from sime.diffusion.policy import DiffusionPolicy
from sime.rng import Generator, RowGenerators


def flatten_obs(obs: np.ndarray | Mapping[str, np.ndarray], keys: Sequence[str] | None) -> np.ndarray:
    """(N, obs_dim) from a batched array, or from a dict of batched arrays concatenated in ``keys`` order."""
    if isinstance(obs, Mapping):
        if keys is None:
            raise ValueError(f"dict observations need obs_keys to fix their order; got keys {list(obs)}")
        return np.concatenate([np.asarray(obs[k], np.float32).reshape(len(obs[k]), -1) for k in keys], axis=1)
    return np.asarray(obs, np.float32)


def check_observation_space(config, space: gym.Space) -> None:
    """Raise ``ValueError`` unless observations from ``space`` give the policy's ``obs_dim`` inputs
    (its ``obs_keys`` in a dict space), so a mismatched checkpoint fails before any rollout."""
    if isinstance(space, gym.spaces.Dict):
        missing = [k for k in config.obs_keys or () if k not in space.spaces]
        if config.obs_keys is None or missing:
            raise ValueError(
                f"the policy reads observation keys {list(config.obs_keys or [])} but the env gives "
                f"{list(space.spaces)} (missing {missing}); train on the env's keys "
                "(`sime train --obs-keys`) or evaluate on the task the policy was trained for"
            )
        size = sum(int(np.prod(space.spaces[k].shape)) for k in config.obs_keys)
    else:
        size = int(np.prod(space.shape))
    if size != config.obs_dim:
        raise ValueError(f"the policy takes {config.obs_dim} observation dims but the env gives {size}")


class PolicyAgent:
    """Keeps each environment's observation history and action queue for a :class:`DiffusionPolicy`.

    ``act(obs)`` takes the current observations of all N environments and returns one
    action each; when any queue runs empty, one ``predict_action`` call over all N rows refills
    the empty ones. The batch is always all N rows, each environment in its own row, because a
    row's result is then bit-identical whatever the other rows hold (a smaller batch rounds
    differently); with :class:`~sime.rng.RowGenerators` only the refilled rows draw noise, so
    each episode's samples depend on its own stream alone. ``reset(i)`` starts a new episode in environment ``i``:
    its history is refilled with copies of the next observation (as in training, where the
    first window repeats the first step) and its queue cleared.

    Args:
        policy: the policy (its ``model`` may be wrapped in an ExplorationSampler).
        num_envs: N.
        generator: makes the policy's sampling reproducible; :class:`~sime.rng.RowGenerators`
            (one per environment) makes each environment's samples independent of the others'.
        eta: DDIM η at sampling (1 = "Diffusion Randomness").
        action_noise_std: "Action-level Noise" baseline, in env units.
    """

    def __init__(
        self,
        policy: DiffusionPolicy,
        num_envs: int,
        generator: Generator = None,
        eta: float = 0.0,
        action_noise_std: float = 0.0,
    ):
        if num_envs < 1:
            raise ValueError(f"num_envs must be positive, got {num_envs}")
        if isinstance(generator, RowGenerators) and len(generator) != num_envs:
            raise ValueError(f"{len(generator)} row generators for {num_envs} environments")
        self.policy = policy
        self.num_envs = num_envs
        self.generator = generator
        self.eta = eta
        self.action_noise_std = action_noise_std
        cfg = policy.config
        self._history = np.zeros((num_envs, cfg.n_obs_steps, cfg.obs_dim), np.float32)
        self._queue = np.zeros((num_envs, cfg.n_action_steps, cfg.action_dim), np.float32)
        self._left = np.zeros(num_envs, np.int64)  # actions left in each queue
        self._fresh = np.ones(num_envs, bool)  # next observation starts an episode
        self.policy_calls = 0

    def reset(self, env_index: int | None = None) -> None:
        index = slice(None) if env_index is None else env_index
        self._left[index] = 0
        self._fresh[index] = True

    def act(self, obs: np.ndarray | Mapping[str, np.ndarray]) -> np.ndarray:
        flat = flatten_obs(obs, self.policy.config.obs_keys)
        if flat.shape != (self.num_envs, self.policy.config.obs_dim):
            raise ValueError(f"expected observations of shape ({self.num_envs}, {self.policy.config.obs_dim}), got {flat.shape}")
        self._history[self._fresh] = flat[self._fresh, None, :]
        self._history[~self._fresh] = np.concatenate([self._history[~self._fresh, 1:], flat[~self._fresh, None]], axis=1)
        self._fresh[:] = False
        need = self._left == 0
        if need.any():
            if isinstance(self.generator, RowGenerators):
                self.generator.active = need
            chunk = self.policy.predict_action(torch.from_numpy(self._history), self.generator, self.eta, self.action_noise_std)
            self._queue[need] = chunk.numpy()[need]
            self._left[need] = self.policy.config.n_action_steps
            self.policy_calls += 1
        actions = self._queue[np.arange(self.num_envs), self.policy.config.n_action_steps - self._left]
        self._left -= 1
        return actions.copy()
