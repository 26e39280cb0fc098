"""A synthetic two-mode imitation task: the smallest setting where modal exploration is visible.

The observation o ∈ [−1, 1] decides between two well-separated action chunks: o < −band
always takes mode A (every action = +level), o > band always mode B (−level), and inside
the band both occur, half and half. A policy that has learned this reproduces both modes
and each sample lands on a mode, not between them.
"""

from __future__ import annotations

import numpy as np

from sime.episodes import Episode

MODES = (0.7, -0.7)


def two_mode_episodes(count: int, seed: int = 0, band: float = 0.3, length: int = 8, action_dim: int = 2) -> list[Episode]:
    """``count`` episodes of constant observation (o, −o) and constant mode actions.

    The observation carries o with both signs because the U-Net's FiLM passes its
    conditioning through Mish, which flattens negative inputs (Chi et al.'s design).
    """
    rng = np.random.default_rng(seed)
    episodes = []
    for i in range(count):
        o = float(rng.uniform(-1, 1))
        mode = 0 if o < -band else 1 if o > band else int(rng.integers(2))
        episodes.append(
            Episode(
                observations={"obs": np.tile(np.array([o, -o], np.float32), (length, 1))},
                actions=np.full((length, action_dim), MODES[mode], np.float32),
                success=True,
                initial_state_id=i,
                metadata={"mode": mode},
            )
        )
    return episodes


def nearest_mode(chunks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For action chunks (N, T, A): the index of the nearest mode and the RMS distance to it."""
    distances = np.stack([np.sqrt(((chunks - m) ** 2).mean(axis=(1, 2))) for m in MODES], axis=1)
    return distances.argmin(1), distances.min(1)


def toy_obs(o: float, count: int) -> np.ndarray:
    """A batch of ``count`` identical toy observation histories (count, 1, 2) for value ``o``."""
    return np.tile(np.array([o, -o], np.float32), (count, 1, 1))
