"""Inter-demo selectors: plain callables from a sequence of episodes to the kept episodes.

A selector is any ``Callable[[Sequence[Episode]], list[Episode]]``; the ones here cover
the paper's Method ("Inter-demo selection") and its size-matched random control (Table III).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable, Hashable, Sequence
from typing import Literal

import numpy as np

from sime.episodes import Episode

Selector = Callable[[Sequence[Episode]], list[Episode]]
SelectionName = Literal["inter_demo", "successes", "random"]


def successes() -> Selector:
    """Keep the successful episodes."""

    def select(episodes: Sequence[Episode]) -> list[Episode]:
        return [ep for ep in episodes if ep.success]

    return select


def state_success_rates(episodes: Sequence[Episode], group_by: Callable[[Episode], Hashable] | None = None) -> dict:
    """Success rate per initial state: successful attempts / attempts from that state."""
    key = group_by or _state_key
    counts: dict[Hashable, list[int]] = defaultdict(lambda: [0, 0])
    for ep in episodes:
        entry = counts[key(ep)]
        entry[0] += ep.success
        entry[1] += 1
    return {k: wins / total for k, (wins, total) in counts.items()}


def inter_demo(threshold: float = 0.5, group_by: Callable[[Episode], Hashable] | None = None) -> Selector:
    """Keep the successful attempts of initial states whose success rate is strictly below θ.

    "Accidental success in challenging scenarios" (paper, Method, "Inter-demo selection").
    Episodes are grouped by ``initial_state_id`` unless ``group_by`` says otherwise (for
    instance by (round, arm, initial_state_id) when several collections are mixed).
    """
    if not 0.0 <= threshold <= 1.0 or threshold != threshold:
        raise ValueError(f"threshold must be in [0, 1], got {threshold!r}")
    key = group_by or _state_key

    def select(episodes: Sequence[Episode]) -> list[Episode]:
        rates = state_success_rates(episodes, key)
        return [ep for ep in episodes if ep.success and rates[key(ep)] < threshold]

    return select


def random_subset(n: int, seed: int = 0) -> Selector:
    """Keep ``n`` episodes drawn uniformly without replacement, in their original order.

    The paper's size-matched random control: ``compose(successes(), random_subset(n, seed))``
    with ``n`` the size of another selection.
    """
    if not isinstance(n, (int, np.integer)) or n < 0:
        raise ValueError(f"n must be a non-negative int, got {n!r}")

    def select(episodes: Sequence[Episode]) -> list[Episode]:
        if n > len(episodes):
            raise ValueError(f"random_subset cannot keep {n} of {len(episodes)} episodes")
        chosen = np.sort(np.random.default_rng(seed).choice(len(episodes), size=n, replace=False))
        return [episodes[i] for i in chosen]

    return select


def at_most(n: int, seed: int = 0) -> Selector:
    """Keep every episode if there are at most ``n``, else ``n`` of them drawn as :func:`random_subset` does.

    ``compose(inter_demo(θ), at_most(n))`` caps how many episodes a selection adds without
    changing which states it draws them from: it separates the amount of added data from its kind.
    """
    subset = random_subset(n, seed)  # validates n

    def select(episodes: Sequence[Episode]) -> list[Episode]:
        return list(episodes) if len(episodes) <= n else subset(episodes)

    return select


def no_longer_than(steps: int) -> Selector:
    """Keep the episodes of at most ``steps`` steps, in their order.

    Not in the paper. A success that took most of the episode limit is mostly recovery (on
    Lift, grasps closed on air and reopened before the one that lifts), which a policy trained
    on it may imitate with the success; ``compose(inter_demo(θ), no_longer_than(n))`` keeps the
    direct successes only.
    """
    if not isinstance(steps, (int, np.integer)) or steps < 1:
        raise ValueError(f"steps must be a positive int, got {steps!r}")

    def select(episodes: Sequence[Episode]) -> list[Episode]:
        return [ep for ep in episodes if len(ep) <= steps]

    return select


def compose(*selectors: Selector) -> Selector:
    """Apply selectors one after another: ``compose(a, b)(eps) == b(a(eps))``."""
    if not selectors:
        raise ValueError("compose needs at least one selector")

    def select(episodes: Sequence[Episode]) -> list[Episode]:
        kept = list(episodes)
        for selector in selectors:
            kept = list(selector(kept))
        return kept

    return select


def cannot_be_selected(threshold: float, attempts: int) -> Callable[[int, int], bool]:
    """``stop(successes, played)``: True once a state's success rate over all ``attempts`` is
    sure to be ≥ θ whatever the remaining attempts do, so :func:`inter_demo` can never keep it
    (selection-aware early stopping: with 5 attempts and θ = 0.5, 3 successes end a state)."""
    if not 0.0 <= threshold <= 1.0:
        raise ValueError(f"threshold must be in [0, 1], got {threshold!r}")
    if attempts < 1:
        raise ValueError(f"attempts must be positive, got {attempts!r}")

    def stop(successes: int, played: int) -> bool:
        return successes / attempts >= threshold  # the lowest final rate, every remaining attempt failing

    return stop


def by_name(name: SelectionName, threshold: float = 0.5, reference: Sequence[Episode] = (), seed: int = 0) -> Selector:
    """The selections a run names: ``inter_demo`` (SR < θ), ``successes``, or ``random``: as many
    successes, drawn at random (``seed``), as SR < θ keeps of ``reference`` (the paper's Table III control)."""
    if name == "inter_demo":
        return inter_demo(threshold)
    if name == "successes":
        return successes()
    if name == "random":
        matched = len(inter_demo(threshold)(reference))
        return compose(successes(), random_subset(min(matched, len(successes()(reference))), seed))
    raise ValueError(f"selection must be one of inter_demo, successes, random; got {name!r}")


def keep_mask(episodes: Sequence[Episode], selector: Selector) -> np.ndarray:
    """Boolean mask over ``episodes`` of those the selector keeps (by identity)."""
    kept = {id(ep) for ep in selector(episodes)}
    return np.array([id(ep) in kept for ep in episodes], dtype=bool)


def _state_key(ep: Episode) -> Hashable:
    return ep.initial_state_id
