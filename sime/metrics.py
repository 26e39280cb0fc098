"""Outcome statistics of a set of episodes: success rate and how it spreads over initial states."""

from __future__ import annotations

import math
from collections.abc import Sequence
from statistics import NormalDist
from typing import Any

import numpy as np

from sime.episodes import Episode


def success_summary(episodes: Sequence[Episode]) -> dict[str, Any]:
    """Success rate over all attempts, and per-state success counts (for the diversity analysis)."""
    per_state: dict[int, list[int]] = {}
    for ep in episodes:
        per_state.setdefault(ep.initial_state_id, []).append(int(ep.success))
    counts = [sum(v) for _, v in sorted(per_state.items())]
    attempts = max((len(v) for v in per_state.values()), default=0)
    return {
        "success_rate": float(np.mean([ep.success for ep in episodes])) if episodes else 0.0,
        "episodes": len(episodes),
        "states": len(per_state),
        "attempts": attempts,
        "per_state_successes": counts,
        "all_success": float(np.mean([c == attempts for c in counts])) if counts else 0.0,
        "all_failure": float(np.mean([c == 0 for c in counts])) if counts else 0.0,
    }


def outcome_matrix(episodes: Sequence[Episode], states: int, attempts: int) -> np.ndarray:
    """(states, attempts) 0/1 outcomes of a collection numbered 0..states−1 × 0..attempts−1."""
    out = np.zeros((states, attempts))
    for ep in episodes:
        out[ep.key] = ep.success
    return out


def outcome_stats(per_state: np.ndarray) -> dict[str, Any]:
    """Diversity statistics of a (states, trials) 0/1 outcome matrix (the paper's success-distribution
    figure, plus the intra-class correlation ICC(1) of a one-way ANOVA: 1 = the state decides the
    outcome, 0 = attempts are coin flips)."""
    states, trials = per_state.shape
    counts = per_state.sum(1)
    means = per_state.mean(1)
    grand = per_state.mean()
    msb = trials * ((means - grand) ** 2).sum() / max(states - 1, 1)  # between-state mean square
    msw = ((per_state - means[:, None]) ** 2).sum() / (states * (trials - 1))  # within-state mean square
    denominator = msb + (trials - 1) * msw
    return {
        "success_rate": float(grand),
        "all_or_nothing": float(np.mean((counts == 0) | (counts == trials))),
        "never_solved": float(np.mean(counts == 0)),
        "always_solved": float(np.mean(counts == trials)),
        "icc": float((msb - msw) / denominator) if denominator > 0 else float("nan"),
        # the all-or-nothing share that independent coin flips at this success rate would give
        "all_or_nothing_if_independent": float(grand**trials + (1 - grand) ** trials),
        "histogram": np.bincount(counts.astype(int), minlength=trials + 1).tolist(),
    }


def bootstrap_means(
    arms: Sequence[np.ndarray], resamples: int = 2000, seed: int = 0, mask: np.ndarray | None = None
) -> np.ndarray:
    """Bootstrap distribution of each arm's mean success, resampling training seeds and
    evaluation states together, so that differences between arms stay paired.

    Each arm is a (seeds, states) array of per-state success rates, every arm evaluated by the
    same training seeds on the same states (as ``sime improve`` does). Seeds and states are
    crossed, not nested, so each resample draws seeds and states independently with
    replacement and averages the arm over that sub-grid. A boolean (seeds, states) ``mask``
    restricts the mean to its cells (a subset of states per seed) while the resampling stays
    crossed; a resample that draws none of its cells is NaN. Returns (resamples, arms).
    """
    grids = [np.asarray(a, dtype=float) for a in arms]
    if not grids or any(g.ndim != 2 for g in grids):
        raise ValueError("each arm must be a (seeds, states) array")
    if len({g.shape for g in grids}) != 1:
        raise ValueError(f"arms must share seeds and states, got shapes {[g.shape for g in grids]}")
    if resamples < 1:
        raise ValueError(f"resamples must be positive, got {resamples!r}")
    weights = np.ones(grids[0].shape) if mask is None else np.asarray(mask, dtype=float)
    if weights.shape != grids[0].shape:
        raise ValueError(f"mask must have the arms' shape {grids[0].shape}, got {weights.shape}")
    seeds, states = grids[0].shape
    rng = np.random.default_rng(seed)
    rows = rng.integers(0, seeds, size=(resamples, seeds))
    cols = rng.integers(0, states, size=(resamples, states))
    stacked = np.stack(grids) * weights  # (arms, seeds, states)
    out = np.empty((resamples, len(grids)))
    with np.errstate(invalid="ignore", divide="ignore"):
        for i in range(resamples):
            cells = weights[rows[i]][:, cols[i]].sum()
            out[i] = stacked[:, rows[i]][:, :, cols[i]].sum(axis=(1, 2)) / cells
    return out


def average_gain_bootstrap(tasks: Sequence[Sequence[np.ndarray]], resamples: int = 2000) -> np.ndarray:
    """Bootstrap distribution of the paper's "average increment": each arm's relative gain
    over the first arm (π0), (arm − π0) / π0, averaged over tasks.

    ``tasks`` holds, per task, the (seeds, states) grids of :func:`bootstrap_means` with π0
    first. Each task is resampled on its own (seed = its index), since tasks share neither
    seeds nor states. Returns (resamples, arms − 1); differences between columns are paired.
    """
    if not tasks:
        raise ValueError("give at least one task")
    gains = []
    for i, grids in enumerate(tasks):
        boot = bootstrap_means(grids, resamples, seed=i)
        if boot.shape[1] < 2:
            raise ValueError(f"task {i} has {boot.shape[1]} arm(s); give π0 and at least one arm")
        if (boot[:, 0] <= 0).any():
            raise ValueError(f"task {i}: π0 solves nothing in some resample, so a relative gain is undefined")
        gains.append(boot[:, 1:] / boot[:, :1] - 1)
    return np.mean(gains, axis=0)


def interval(samples: np.ndarray, level: float = 0.95) -> tuple[float, float]:
    """The central ``level`` percentile interval of bootstrap samples."""
    if not 0 < level < 1:
        raise ValueError(f"level must be in (0, 1), got {level!r}")
    low, high = np.quantile(np.asarray(samples, dtype=float), [(1 - level) / 2, (1 + level) / 2])
    return float(low), float(high)


def pooled_within_sd(groups: Sequence[Sequence[float]]) -> float:
    """Standard deviation of values around their own group's mean, pooled over groups
    (degrees of freedom: values − groups), so that groups with different means, such as
    tasks, do not inflate it; a group of one value adds nothing."""
    arrays = [np.asarray(g, dtype=float) for g in groups]
    dof = sum(a.size - 1 for a in arrays if a.size)
    if dof < 1:
        raise ValueError(f"need a group with two or more values, got sizes {[a.size for a in arrays]}")
    return float(np.sqrt(sum(((a - a.mean()) ** 2).sum() for a in arrays if a.size) / dof))


def units_for_power(sd: float, effect: float, level: float = 0.95, power: float = 0.8) -> int:
    """How many independent paired differences of spread ``sd`` a two-sided test at ``level``
    needs to detect a true mean difference ``effect`` with probability ``power`` (normal
    approximation: n = ((z_{(1+level)/2} + z_power) · sd / effect)²)."""
    if sd < 0 or effect <= 0:
        raise ValueError(f"need sd >= 0 and effect > 0, got sd={sd!r}, effect={effect!r}")
    if not (0 < level < 1 and 0 < power < 1):
        raise ValueError(f"level and power must be in (0, 1), got {level!r}, {power!r}")
    z = NormalDist().inv_cdf
    return max(1, math.ceil(((z((1 + level) / 2) + z(power)) * sd / effect) ** 2))
