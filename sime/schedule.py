"""Annealing schedules γ(λ) for modal-level exploration.

λ = k / K is the normalized noise level of a denoising step: λ = 1 is pure noise (the
first denoising step), λ = 0 the clean end. γ(λ) scales the noise added to the
conditioning vector at that step (paper, Method, "Modal-level Exploration", Eq. 8).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Literal, Union

import torch

Schedule = Callable[[torch.Tensor], torch.Tensor]
Direction = Literal["forward", "reversed"]
ScheduleSpec = Union[str, "AnnealingSchedule", Callable[[torch.Tensor], torch.Tensor]]

SCHEDULE_NAMES = ("annealed", "reversed", "constant")


class AnnealingSchedule:
    """Piecewise-linear γ(λ): 1 for λ ≤ κ1, (κ2 − λ)/(κ2 − κ1) between, 0 for λ ≥ κ2.

    This is the paper's γ(k) with k normalized by K. The defaults κ1 = 0, κ2 = 1 are what
    the authors' released code runs: γ = 1 − λ, so the most noise reaches the *last*
    (clean-side) denoising steps. ``direction="reversed"`` evaluates the same formula at
    1 − λ, putting the most noise at the *first* steps (the direction CADS uses and the
    paper's prose describes). κ1 = κ2 is a step function.

    Args:
        kappa1: lower knot κ1 in [0, 1].
        kappa2: upper knot κ2 in [κ1, 1].
        direction: ``"forward"`` (equation and released code) or ``"reversed"`` (CADS).

    Example:
        >>> import torch
        >>> gamma = AnnealingSchedule(kappa1=0.2, kappa2=0.6)
        >>> gamma(torch.tensor([0.0, 0.4, 1.0]))
        tensor([1.0000, 0.5000, 0.0000])
        >>> float(AnnealingSchedule(direction="reversed")(torch.tensor(1.0)))
        1.0
    """

    def __init__(self, kappa1: float = 0.0, kappa2: float = 1.0, direction: Direction = "forward"):
        for name, value in (("kappa1", kappa1), ("kappa2", kappa2)):
            if not isinstance(value, (int, float)) or math.isnan(value) or not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be a number in [0, 1], got {value!r}")
        if kappa1 > kappa2:
            raise ValueError(f"kappa1 must be <= kappa2, got kappa1={kappa1!r} > kappa2={kappa2!r}")
        if direction not in ("forward", "reversed"):
            raise ValueError(f"direction must be 'forward' or 'reversed', got {direction!r}")
        self.kappa1 = float(kappa1)
        self.kappa2 = float(kappa2)
        self.direction: Direction = direction

    def __call__(self, lam: torch.Tensor | float) -> torch.Tensor:
        is_tensor = isinstance(lam, torch.Tensor) and lam.is_floating_point()
        out_dtype = lam.dtype if is_tensor else torch.get_default_dtype()
        # float64 so that the knots and Python-float inputs compare exactly.
        lam = torch.as_tensor(lam, dtype=torch.float64)
        if self.direction == "reversed":
            lam = 1.0 - lam
        k1, k2 = self.kappa1, self.kappa2
        # paper, Eq. 8, middle branch (κ2 − k)/(κ2 − κ1); guarded so that κ1 = κ2 is a step.
        middle = (k2 - lam) / (k2 - k1) if k2 > k1 else torch.zeros_like(lam)
        gamma = torch.where(lam <= k1, 1.0, torch.where(lam >= k2, 0.0, middle))  # paper, Eq. 8, outer branches
        return gamma.to(out_dtype)

    def at(self, lam: float) -> float:
        """γ(λ) for one Python float, without tensor ops (the sampler's call once per denoising step)."""
        if self.direction == "reversed":
            lam = 1.0 - lam
        if lam <= self.kappa1:
            return 1.0  # paper, Eq. 8, outer branches
        if lam >= self.kappa2:
            return 0.0
        return (self.kappa2 - lam) / (self.kappa2 - self.kappa1)  # paper, Eq. 8, middle branch

    def __repr__(self) -> str:
        return f"AnnealingSchedule(kappa1={self.kappa1}, kappa2={self.kappa2}, direction={self.direction!r})"


def constant_schedule(lam: torch.Tensor | float) -> torch.Tensor:
    """γ ≡ 1: the paper's "w/o annealing" ablation."""
    return torch.ones_like(torch.as_tensor(lam, dtype=torch.get_default_dtype()))


def resolve_schedule(spec: ScheduleSpec) -> Schedule:
    """Turn a schedule name, an :class:`AnnealingSchedule` or any callable λ ↦ γ into a callable.

    Names: ``"annealed"`` (default forward schedule), ``"reversed"`` (CADS direction),
    ``"constant"`` (no annealing: γ ≡ 1, as an :class:`AnnealingSchedule` with κ1 = κ2 = 1).
    """
    if isinstance(spec, str):
        if spec == "annealed":
            return AnnealingSchedule()
        if spec == "reversed":
            return AnnealingSchedule(direction="reversed")
        if spec == "constant":
            return AnnealingSchedule(1.0, 1.0)  # γ ≡ 1 on [0, 1], and the sampler's tensor-free path
        raise ValueError(f"unknown schedule name {spec!r}; expected one of {SCHEDULE_NAMES}")
    if callable(spec):
        return spec
    raise TypeError(f"schedule must be a name, an AnnealingSchedule or a callable, got {type(spec).__name__}")
