"""Per-row random streams, so that one episode's noise does not depend on the episodes batched with it.

Batched rollouts call the policy for N workers at once. Drawn from one generator, a row's
noise would depend on which other rows were in the batch and when, so a resumed collection
could not repeat an uninterrupted one. :class:`RowGenerators` holds one generator per row,
seeded per episode from (seed, initial state, attempt) by :func:`episode_seed`; rows that are
not ``active`` draw nothing (zeros), so their streams advance only with their own episode.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch


def episode_seed(seed: int, state: int, attempt: int) -> int:
    """A 63-bit seed that is a function of (collection seed, initial state, attempt) only."""
    return int(np.random.SeedSequence([seed, state, attempt]).generate_state(2, np.uint64)[0] >> np.uint64(1))


class RowGenerators:
    """One ``torch.Generator`` per batch row, usable wherever sime takes a ``generator``.

    >>> rows = RowGenerators(2)
    >>> rows.seed(0, 7); rows.seed(1, 7)
    >>> x = randn((2, 3), rows)
    >>> bool(torch.equal(x[0], x[1]))
    True
    """

    def __init__(self, rows: int):
        if rows < 1:
            raise ValueError(f"rows must be positive, got {rows!r}")
        self.generators = [torch.Generator() for _ in range(rows)]
        self.active = np.ones(rows, bool)

    def __len__(self) -> int:
        return len(self.generators)

    def seed(self, row: int, seed: int) -> None:
        self.generators[row].manual_seed(seed)


Generator = torch.Generator | RowGenerators | None


def randn(
    shape: Sequence[int], generator: Generator = None, dtype: torch.dtype | None = None, device: torch.device | str | None = None
) -> torch.Tensor:
    """``torch.randn``; with :class:`RowGenerators`, row i from generator i (zeros for inactive rows)."""
    if not isinstance(generator, RowGenerators):
        return torch.randn(tuple(shape), generator=generator, dtype=dtype, device=device)
    if shape[0] != len(generator):
        raise ValueError(f"a batch of {shape[0]} rows drawn from {len(generator)} row generators")
    rows = [
        torch.randn(tuple(shape[1:]), generator=g, dtype=dtype) if on else torch.zeros(tuple(shape[1:]), dtype=dtype)
        for g, on in zip(generator.generators, generator.active)
    ]
    return torch.stack(rows).to(device)
