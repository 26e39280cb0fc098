"""Run a chunk policy step by step in N environments at once (one policy call per chunk)."""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np
import torch

from sime.diffusion.policy import DiffusionPolicy


def flatten_obs(obs: np.ndarray | Mapping[str, np.ndarray], keys: Sequence[str] | None) -> np.ndarray:
    """(N, obs_dim) from a batched array, or from a dict of batched arrays concatenated in ``keys`` order."""
    if isinstance(obs, Mapping):
        if keys is None:
            raise ValueError(f"dict observations need obs_keys to fix their order; got keys {list(obs)}")
        return np.concatenate([np.asarray(obs[k], np.float32).reshape(len(obs[k]), -1) for k in keys], axis=1)
    return np.asarray(obs, np.float32)


class PolicyAgent:
    """Keeps each environment's observation history and action queue for a :class:`DiffusionPolicy`.

    ``act(obs)`` takes the current observations of all N environments and returns one
    action each; the environments whose queue ran empty are batched into one
    ``predict_action`` call. ``reset(i)`` starts a new episode in environment ``i``:
    its history is refilled with copies of the next observation (as in training, where the
    first window repeats the first step) and its queue cleared.

    Args:
        policy: the policy (its ``model`` may be wrapped in an ExplorationSampler).
        num_envs: N.
        generator: makes the policy's sampling reproducible.
        eta: DDIM η at sampling (1 = "Diffusion Randomness").
        action_noise_std: "Action-level Noise" baseline, in env units.
    """

    def __init__(
        self,
        policy: DiffusionPolicy,
        num_envs: int,
        generator: torch.Generator | None = None,
        eta: float = 0.0,
        action_noise_std: float = 0.0,
    ):
        if num_envs < 1:
            raise ValueError(f"num_envs must be positive, got {num_envs}")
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
        need = np.flatnonzero(self._left == 0)
        if len(need):
            chunk = self.policy.predict_action(
                torch.from_numpy(self._history[need]), self.generator, self.eta, self.action_noise_std
            )
            self._queue[need] = chunk.numpy()
            self._left[need] = self.policy.config.n_action_steps
            self.policy_calls += 1
        actions = self._queue[np.arange(self.num_envs), self.policy.config.n_action_steps - self._left]
        self._left -= 1
        return actions.copy()
