"""Training windows (To observations, H actions) over episodes, with edge padding and weights."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from sime.episodes import Episode


class WindowDataset:
    """Every window of an episode set, held as tensors (small demo sets fit in memory).

    The window whose current step is t holds observations o_{t−To+1..t} and actions
    a_{t−To+1..t−To+H}; steps before the start or after the end repeat the edge value and
    are masked out of the loss. Its weight is the episode's step weight at t
    (:meth:`Episode.step_weights`); windows of weight 0 are dropped.

    Attributes: ``obs`` (N, To, obs_dim), ``actions`` (N, H, action_dim), ``action_mask``
    (N, H), ``weights`` (N,).
    """

    def __init__(
        self,
        episodes: Sequence[Episode],
        n_obs_steps: int,
        horizon: int,
        obs_keys: Sequence[str] | None = None,
    ):
        if not episodes:
            raise ValueError("WindowDataset needs at least one episode")
        obs, actions, masks, weights = [], [], [], []
        for ep in episodes:
            o, a, m, w = _windows(ep.obs_array(obs_keys), ep.actions, ep.step_weights(), n_obs_steps, horizon)
            obs.append(o), actions.append(a), masks.append(m), weights.append(w)
        keep = np.concatenate(weights) > 0
        if not keep.any():
            raise ValueError("every window has weight 0: nothing to train on")
        self.obs = torch.from_numpy(np.concatenate(obs)[keep])
        self.actions = torch.from_numpy(np.concatenate(actions)[keep])
        self.action_mask = torch.from_numpy(np.concatenate(masks)[keep])
        self.weights = torch.from_numpy(np.concatenate(weights)[keep])
        self.all_observations = torch.from_numpy(np.concatenate([ep.obs_array(obs_keys) for ep in episodes]))
        self.all_actions = torch.from_numpy(np.concatenate([ep.actions for ep in episodes]))

    def __len__(self) -> int:
        return len(self.obs)

    def batch(self, indices: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        return self.obs[indices], self.actions[indices], self.weights[indices], self.action_mask[indices]


def _windows(obs: np.ndarray, actions: np.ndarray, weights: np.ndarray, n_obs: int, horizon: int):
    length = len(actions)
    current = np.arange(length)
    offsets = np.arange(horizon) - (n_obs - 1)
    steps = current[:, None] + offsets[None, :]  # (T, H) absolute step of each window slot
    clipped = steps.clip(0, length - 1)  # edge padding repeats the first / last step
    window_obs = obs[clipped[:, :n_obs]].astype(np.float32)
    window_actions = actions[clipped].astype(np.float32)
    mask = ((steps >= 0) & (steps < length)).astype(np.float32)
    return window_obs, window_actions, mask, weights.astype(np.float32)
