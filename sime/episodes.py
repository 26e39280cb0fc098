"""The episode record that rollouts produce, selectors filter and storage writes."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

CAMERA_SUFFIX = "_image"  # robomimic's naming: camera ``agentview`` is observation key ``agentview_image``


def camera_key(camera: str) -> str:
    """The observation key of a camera's frames: ``agentview`` -> ``agentview_image``."""
    return camera + CAMERA_SUFFIX


def camera_of(key: str) -> str:
    """The camera behind an observation key of frames: ``agentview_image`` -> ``agentview``."""
    if not key.endswith(CAMERA_SUFFIX):
        raise ValueError(f"{key!r} is not a camera key (<camera>{CAMERA_SUFFIX})")
    return key.removesuffix(CAMERA_SUFFIX)


@dataclasses.dataclass(eq=False)
class Episode:
    """One rollout or demonstration, aligned as in robomimic: step t holds (o_t, a_t, r_t).

    Args:
        observations: observation key → array of shape (T, ...); robomimic low-dim keys
            such as ``robot0_eef_pos``, or a single ``"obs"`` key for flat observations.
        actions: (T, action_dim).
        rewards: (T,); defaults to zeros.
        success: whether the attempt succeeded.
        initial_state_id: which initial state it started from (−1 for none).
        attempt: the attempt index from that state.
        states: optional simulator states (T, state_dim), for exact replay.
        weights: optional per-step training weights (T,) from intra-demo selection.
        mask: optional per-step keep mask (T,) from manual segment selection.
        metadata: free, JSON-serializable provenance (round, arm, policy, exploration, seed, ...).
    """

    observations: Mapping[str, np.ndarray]
    actions: np.ndarray
    rewards: np.ndarray | None = None
    success: bool = False
    initial_state_id: int = -1
    attempt: int = 0
    states: np.ndarray | None = None
    weights: np.ndarray | None = None
    mask: np.ndarray | None = None
    metadata: dict[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        if isinstance(self.observations, np.ndarray):
            self.observations = {"obs": self.observations}
        self.observations = {k: np.asarray(v) for k, v in self.observations.items()}
        self.actions = np.asarray(self.actions, dtype=np.float32)
        if self.actions.ndim != 2:
            raise ValueError(f"actions must have shape (T, action_dim), got {self.actions.shape}")
        length = len(self.actions)
        if not self.observations:
            raise ValueError("an episode needs at least one observation key")
        for key, value in self.observations.items():
            if len(value) != length:
                raise ValueError(f"observation {key!r} has {len(value)} steps but actions have {length}")
        self.rewards = np.zeros(length, np.float32) if self.rewards is None else np.asarray(self.rewards, np.float32)
        for name in ("rewards", "states", "weights", "mask"):
            value = getattr(self, name)
            if value is not None and len(value) != length:
                raise ValueError(f"{name} has {len(value)} steps but actions have {length}")
        if self.weights is not None:
            self.weights = np.asarray(self.weights, np.float32)
            if self.weights.ndim != 1 or not np.isfinite(self.weights).all() or (self.weights < 0).any():
                raise ValueError("weights must be a finite, non-negative array of shape (T,)")
        if self.mask is not None:
            self.mask = np.asarray(self.mask, dtype=bool)
        self.success = bool(self.success)
        self.initial_state_id = int(self.initial_state_id)
        self.attempt = int(self.attempt)

    def __len__(self) -> int:
        return len(self.actions)

    @property
    def key(self) -> tuple[int, int]:
        """(initial state, attempt): what identifies an episode within one collection."""
        return self.initial_state_id, self.attempt

    @property
    def obs_keys(self) -> list[str]:
        return list(self.observations)

    @property
    def image_keys(self) -> list[str]:
        """Keys holding camera frames: uint8 arrays of shape (T, H, W, 3)."""
        return [k for k, v in self.observations.items() if v.dtype == np.uint8 and v.ndim == 4 and v.shape[-1] == 3]

    @property
    def state_keys(self) -> list[str]:
        """Every key but the camera frames."""
        images = self.image_keys
        return [k for k in self.observations if k not in images]

    def obs_array(self, keys: Sequence[str] | None = None) -> np.ndarray:
        """Concatenate the given observation keys (default: all, in order) into (T, obs_dim)."""
        keys = self.obs_keys if keys is None else list(keys)
        missing = [k for k in keys if k not in self.observations]
        if missing:
            raise KeyError(f"episode has no observation keys {missing}; it has {self.obs_keys}")
        return np.concatenate([self.observations[k].reshape(len(self), -1) for k in keys], axis=1).astype(np.float32)

    def step_weights(self) -> np.ndarray:
        """Per-step training weights: ``weights`` (default 1) times the keep ``mask`` (default all)."""
        weights = np.ones(len(self), np.float32) if self.weights is None else self.weights
        return weights * self.mask if self.mask is not None else weights

    def replace(self, **changes: Any) -> Episode:
        return dataclasses.replace(self, **changes)
