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
    (its ``obs_keys`` in a dict space) and its cameras, so a mismatched checkpoint fails before any rollout."""
    if config.image_keys:
        spaces = space.spaces if isinstance(space, gym.spaces.Dict) else {}
        lacking = [k for k in config.image_keys if k not in spaces]
        if lacking:
            raise ValueError(
                f"the policy reads camera keys {list(config.image_keys)} but the env gives {list(spaces)} "
                f"(missing {lacking}); make the env with the cameras the policy was trained on (cameras=...)"
            )
    if isinstance(space, gym.spaces.Dict):
        missing = [k for k in config.obs_keys or () if k not in space.spaces]
        if config.obs_keys is None or missing:
            raise ValueError(
                f"the policy reads observation keys {list(config.obs_keys or [])} but the env gives "
                f"{list(space.spaces)} (missing {missing}); train on the env's keys "
                "(`sime train --obs-keys`) or evaluate on the task the policy was trained for"
            )
        size = sum(int(np.prod(space.spaces[k].shape)) for k in config.obs_keys)  # type: ignore[union-attr]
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
        self._images: dict[str, np.ndarray] = {}  # camera key -> (N, To, H, W, 3), sized by the first frames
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
        _push(self._history, flat, self._fresh)
        for key in self.policy.config.image_keys:
            frames = np.asarray(obs[key])  # type: ignore[index]
            if key not in self._images:
                self._images[key] = np.zeros((self.num_envs, self.policy.config.n_obs_steps, *frames.shape[1:]), np.uint8)
            history = self._images[key]
            if frames.shape != (self.num_envs, *history.shape[2:]):
                raise ValueError(
                    f"{key} frames must be ({self.num_envs}, {', '.join(map(str, history.shape[2:]))}), got {frames.shape}"
                )
            _push(history, frames, self._fresh)
        self._fresh[:] = False
        need = self._left == 0
        if need.any():
            if isinstance(self.generator, RowGenerators):
                self.generator.active = need
            chunk = self.policy.predict_action(self._policy_obs(), self.generator, self.eta, self.action_noise_std)
            self._queue[need] = chunk.numpy()[need]
            self._left[need] = self.policy.config.n_action_steps
            self.policy_calls += 1
        actions = self._queue[np.arange(self.num_envs), self.policy.config.n_action_steps - self._left]
        self._left -= 1
        return actions.copy()

    def _policy_obs(self):
        state = torch.from_numpy(self._history)
        if not self.policy.config.image_keys:
            return state
        return {"state": state, **{k: torch.from_numpy(v) for k, v in self._images.items()}}


def _push(history: np.ndarray, current: np.ndarray, fresh: np.ndarray) -> None:
    """Shift ``current`` into the (N, To, ...) ``history``; a fresh row is filled with it, as in
    training, where the first window repeats the first step."""
    history[fresh] = current[fresh, None]
    history[~fresh] = np.concatenate([history[~fresh, 1:], current[~fresh, None]], axis=1)
