"""Hypothesis strategies shared by the tests."""

import numpy as np
from hypothesis import strategies as st

from sime import Episode


@st.composite
def episodes(draw, max_len=6):
    length = draw(st.integers(1, max_len))
    seed = draw(st.integers(0, 2**16))
    rng = np.random.default_rng(seed)
    return Episode(
        observations={"robot0_eef_pos": rng.normal(size=(length, 3)), "object": rng.normal(size=(length, 4))},
        actions=rng.uniform(-1, 1, size=(length, 2)),
        rewards=rng.uniform(size=length),
        success=draw(st.booleans()),
        initial_state_id=draw(st.integers(0, 5)),
        attempt=draw(st.integers(0, 4)),
        states=rng.normal(size=(length, 5)) if draw(st.booleans()) else None,
        weights=rng.uniform(0, 2, size=length) if draw(st.booleans()) else None,
        mask=rng.uniform(size=length) > 0.5 if draw(st.booleans()) else None,
        metadata=draw(st.dictionaries(st.sampled_from(["round", "arm", "seed"]), st.integers(0, 9), max_size=3)),
    )


def unique_keyed(eps):
    """Give each episode a distinct (initial_state_id, attempt)."""
    return [ep.replace(initial_state_id=i // 5, attempt=i % 5) for i, ep in enumerate(eps)]
