import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from strategies import episodes

from sime import Episode
from sime.selection import (
    at_most,
    compose,
    inter_demo,
    keep_mask,
    no_longer_than,
    random_subset,
    state_success_rates,
    successes,
)

batches = st.lists(episodes(max_len=2), max_size=30)


@given(batches, st.floats(0, 1))
def test_inter_demo_keeps_exactly_successes_of_hard_states(eps, theta):
    kept = inter_demo(theta)(eps)
    rates = state_success_rates(eps)
    ids = {id(e) for e in kept}
    assert all(e.success for e in kept)
    assert all(rates[e.initial_state_id] < theta for e in kept)
    expected = [e for e in eps if e.success and rates[e.initial_state_id] < theta]
    assert [id(e) for e in expected] == [id(e) for e in kept]
    assert len(ids) == len(kept)


@given(batches, st.integers(0, 30), st.integers(0, 100))
def test_random_subset_is_a_deterministic_subset(eps, n, seed):
    if n > len(eps):
        with pytest.raises(ValueError, match=f"cannot keep {n}"):
            random_subset(n, seed)(eps)
        return
    a, b = random_subset(n, seed)(eps), random_subset(n, seed)(eps)
    assert len(a) == n
    assert [id(e) for e in a] == [id(e) for e in b]
    positions = [next(i for i, e in enumerate(eps) if e is x) for x in a]
    assert positions == sorted(set(positions))


@given(batches, st.integers(0, 30), st.integers(0, 100))
def test_at_most_caps_a_selection_without_adding_to_it(eps, n, seed):
    kept = at_most(n, seed)(eps)
    assert len(kept) == min(n, len(eps))
    assert [id(e) for e in kept] == [id(e) for e in (eps if len(eps) <= n else random_subset(n, seed)(eps))]


def test_a_capped_config_keeps_at_most_that_many_hard_successes():
    from sime.config import ImproveConfig

    def ep(state, success):
        return Episode({"obs": np.zeros((1, 1))}, np.zeros((1, 1)), success=success, initial_state_id=state)

    eps = [ep(s, s % 2 == 0) for s in range(8)] + [ep(s, False) for s in range(8)]  # 4 states at SR 0.5
    eps += [ep(s, True) for s in range(8, 14)] + [ep(s, False) for s in range(8, 14) for _ in range(2)]  # 6 at SR 1/3
    uncapped = ImproveConfig().selector(eps)(eps)
    capped = ImproveConfig(max_selected=4).selector(eps)(eps)
    assert len(uncapped) == 6 and len(capped) == 4
    assert {id(e) for e in capped} <= {id(e) for e in uncapped}
    assert ImproveConfig(max_selected=10).selector(eps)(eps) == uncapped
    redrawn = ImproveConfig(max_selected=4, draw_seed=1).selector(eps)(eps)
    assert len(redrawn) == 4 and {id(e) for e in redrawn} <= {id(e) for e in uncapped}
    assert {id(e) for e in redrawn} != {id(e) for e in capped}  # another draw, not another count
    with pytest.raises(ValueError, match="max_selected must be a non-negative count or null, got -1"):
        ImproveConfig(max_selected=-1)
    with pytest.raises(ValueError, match="draw_seed must be a non-negative int, got -2"):
        ImproveConfig(draw_seed=-2)


@given(st.lists(episodes(max_len=6), max_size=30), st.integers(1, 7))
def test_no_longer_than_keeps_exactly_the_short_episodes_in_order(eps, steps):
    kept = no_longer_than(steps)(eps)
    assert [id(e) for e in kept] == [id(e) for e in eps if len(e) <= steps]


def test_a_length_capped_config_drops_the_long_successes_of_hard_states():
    from sime.config import ImproveConfig

    def ep(state, success, steps):
        return Episode({"obs": np.zeros((steps, 1))}, np.zeros((steps, 1)), success=success, initial_state_id=state)

    demos = [ep(-1, True, 4), ep(-2, True, 6)]
    eps = [ep(0, True, 6), ep(0, False, 9), ep(1, True, 7), ep(1, False, 3), ep(2, True, 12), ep(2, False, 2)]
    eps += [ep(s, False, 2) for s in range(3)]  # every state at SR 1/3
    assert [len(e) for e in ImproveConfig().selector(eps, demos)(eps)] == [6, 7, 12]
    assert [len(e) for e in ImproveConfig(length_cap=1.0).selector(eps, demos)(eps)] == [6]
    assert [len(e) for e in ImproveConfig(length_cap=2.0).selector(eps, demos)(eps)] == [6, 7, 12]
    assert len(ImproveConfig(length_cap=1.0, max_selected=0).selector(eps, demos)(eps)) == 0
    with pytest.raises(ValueError, match="needs the demos"):
        ImproveConfig(length_cap=1.0).selector(eps)
    for bad in (0, -1.5):
        with pytest.raises(ValueError, match=f"length_cap must be a positive multiple of the longest demo or null, got {bad}"):
            ImproveConfig(length_cap=bad)
    with pytest.raises(ValueError, match="steps must be a positive int, got 0"):
        no_longer_than(0)


@given(batches)
def test_compose_applies_in_order(eps):
    hard = inter_demo(0.5)
    n = len(hard(eps))
    matched = compose(successes(), random_subset(n, seed=1))(eps)
    assert len(matched) == n and all(e.success for e in matched)
    assert compose(successes(), hard)(eps) == hard(successes()(eps))


def test_inter_demo_on_a_known_collection():
    def ep(state, success):
        return Episode({"obs": np.zeros((1, 1))}, np.zeros((1, 1)), success=success, initial_state_id=state)

    eps = [ep(0, True)] * 5 + [ep(1, True), ep(1, False), ep(1, False), ep(1, False), ep(1, False)]
    eps += [ep(2, False)] * 5 + [ep(3, True)] * 3 + [ep(3, False)] * 2
    kept = inter_demo(0.5)(eps)
    assert [e.initial_state_id for e in kept] == [1]
    assert keep_mask(eps, inter_demo(0.7)).sum() == 4
    with pytest.raises(ValueError, match="threshold"):
        inter_demo(1.5)
    with pytest.raises(ValueError, match="n must be"):
        random_subset(-1)
    with pytest.raises(ValueError, match="n must be"):
        at_most(2.5)


@settings(max_examples=300, deadline=None)
@given(threshold=st.floats(0, 1), outcomes=st.lists(st.booleans(), min_size=1, max_size=8))
def test_early_stopping_never_drops_a_state_that_inter_demo_would_keep(threshold, outcomes):
    from sime.selection import cannot_be_selected

    stop = cannot_be_selected(threshold, len(outcomes))
    wins = np.cumsum(outcomes)
    stopped = any(stop(int(wins[n - 1]), n) for n in range(1, len(outcomes) + 1))
    eps = [
        Episode({"o": np.zeros((1, 1))}, np.zeros((1, 1)), success=s, initial_state_id=0, attempt=a)
        for a, s in enumerate(outcomes)
    ]
    if stopped:
        assert inter_demo(threshold)(eps) == []
    if inter_demo(threshold)(eps):
        assert not stopped


@settings(max_examples=200, deadline=None)
@given(
    threshold=st.floats(0, 1),
    outcomes=st.lists(st.lists(st.booleans(), min_size=5, max_size=5), min_size=1, max_size=6),
    shuffle=st.randoms(use_true_random=False),
)
def test_early_stopped_episodes_select_what_the_full_collection_selects(threshold, outcomes, shuffle):
    # the loop cuts pi0's full in-sample attempts this way to stand for an early-stopped collection
    from sime.rollout import early_stopped
    from sime.selection import cannot_be_selected

    eps = [
        Episode({"o": np.zeros((1, 1))}, np.zeros((1, 1)), success=w, initial_state_id=s, attempt=a)
        for s, wins in enumerate(outcomes)
        for a, w in enumerate(wins)
    ]
    shuffle.shuffle(eps)
    stop = cannot_be_selected(threshold, 5)
    kept = early_stopped(eps, 5, stop)
    for s, wins in enumerate(outcomes):  # each state keeps a prefix of its attempts, ending where stop first holds
        mine = sorted(e.attempt for e in kept if e.initial_state_id == s)
        ends = [n for n in range(1, 6) if stop(sum(wins[:n]), n)]
        assert mine == list(range(ends[0] if ends else 5))
    assert {id(e) for e in inter_demo(threshold)(kept)} == {id(e) for e in inter_demo(threshold)(eps)}
