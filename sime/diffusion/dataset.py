"""Training windows (To observations, H actions) over episodes, with edge padding and weights."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from sime.diffusion.policy import PolicyObs
from sime.episodes import Episode


class WindowDataset:
    """Every window of an episode set, held as tensors (small demo sets fit in memory).

    The window whose current step is t holds observations o_{t−To+1..t} and actions
    a_{t−To+1..t−To+H}; steps before the start or after the end repeat the edge value and
    are masked out of the loss. Its weight is the episode's step weight at t
    (:meth:`Episode.step_weights`); windows of weight 0 are dropped.

    Camera frames (``image_keys``) are held once per step, uint8, and indexed by window
    (``frame_index`` (N, To)), so a window costs no copy of its images until it is batched.

    Attributes: ``obs`` (N, To, obs_dim), ``actions`` (N, H, action_dim), ``action_mask``
    (N, H), ``weights`` (N,), ``episode_index`` (N,): the position in ``episodes`` of each
    window's episode, ``images`` {key: (steps, H, W, 3)}.
    """

    def __init__(
        self,
        episodes: Sequence[Episode],
        n_obs_steps: int,
        horizon: int,
        obs_keys: Sequence[str] | None = None,
        image_keys: Sequence[str] = (),
    ):
        if not episodes:
            raise ValueError("WindowDataset needs at least one episode")
        self.image_keys = tuple(image_keys)
        if obs_keys is None:  # camera frames are never state, whether or not this dataset holds them
            obs_keys = episodes[0].state_keys
        obs, actions, masks, weights, frames, start = [], [], [], [], [], 0
        for ep in episodes:
            o, a, m, w = _windows(ep.obs_array(obs_keys), ep.actions, ep.step_weights(), n_obs_steps, horizon)
            obs.append(o), actions.append(a), masks.append(m), weights.append(w)
            frames.append(start + _window_steps(len(ep), n_obs_steps, horizon)[:, :n_obs_steps].clip(0, len(ep) - 1))
            start += len(ep)
        keep = np.concatenate(weights) > 0
        if not keep.any():
            raise ValueError("every window has weight 0: nothing to train on")
        self.frame_index = torch.from_numpy(np.concatenate(frames)[keep])
        self.images = {k: torch.from_numpy(np.concatenate([_frames(ep, k) for ep in episodes])) for k in self.image_keys}
        self.obs = torch.from_numpy(np.concatenate(obs)[keep])
        self.actions = torch.from_numpy(np.concatenate(actions)[keep])
        self.action_mask = torch.from_numpy(np.concatenate(masks)[keep])
        self.weights = torch.from_numpy(np.concatenate(weights)[keep])
        self.episode_index = torch.from_numpy(np.repeat(np.arange(len(episodes)), [len(w) for w in weights])[keep])
        self.all_observations = torch.from_numpy(np.concatenate([ep.obs_array(obs_keys) for ep in episodes]))
        self.all_actions = torch.from_numpy(np.concatenate([ep.actions for ep in episodes]))

    def __len__(self) -> int:
        return len(self.obs)

    def draw_with_share(self, group: Sequence[int], share: float) -> torch.Tensor:
        """Per-window draw probabilities (N,) under which the windows of the episodes at
        positions ``group`` make up ``share`` of each batch in expectation, the windows within
        each part drawn uniformly; for :func:`~sime.diffusion.train.train`'s ``draw``."""
        if not 0 < share < 1:
            raise ValueError(f"share must lie strictly between 0 and 1, got {share!r}")
        inside = torch.isin(self.episode_index, torch.as_tensor(list(group), dtype=self.episode_index.dtype))
        if inside.all() or not inside.any():
            raise ValueError(f"group {list(group)!r} must hold some of the dataset's windows and not all of them")
        return torch.where(inside, share / inside.sum(), (1 - share) / (~inside).sum()).double()

    def batch(self, indices: torch.Tensor) -> tuple[PolicyObs, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(obs, actions, weights, action_mask) of the windows at ``indices``; obs is the
        policy's input (:data:`~sime.diffusion.policy.PolicyObs`)."""
        obs: PolicyObs = self.obs[indices]
        if self.image_keys:
            frames = self.frame_index[indices]
            obs = {"state": obs, **{k: images[frames] for k, images in self.images.items()}}
        return obs, self.actions[indices], self.weights[indices], self.action_mask[indices]


def _frames(episode: Episode, key: str) -> np.ndarray:
    if key not in episode.image_keys:
        raise KeyError(f"episode has no camera key {key!r}; its camera keys are {episode.image_keys}")
    return episode.observations[key]


def _window_steps(length: int, n_obs: int, horizon: int) -> np.ndarray:
    """(T, H): the absolute step of each slot of each window, before edge padding."""
    offsets = np.arange(horizon) - (n_obs - 1)
    return np.arange(length)[:, None] + offsets[None, :]


def _windows(obs: np.ndarray, actions: np.ndarray, weights: np.ndarray, n_obs: int, horizon: int):
    length = len(actions)
    steps = _window_steps(length, n_obs, horizon)
    clipped = steps.clip(0, length - 1)  # edge padding repeats the first / last step
    window_obs = obs[clipped[:, :n_obs]].astype(np.float32)
    window_actions = actions[clipped].astype(np.float32)
    mask = ((steps >= 0) & (steps < length)).astype(np.float32)
    return window_obs, window_actions, mask, weights.astype(np.float32)
