"""Bootstrap intervals of Table I: paired over arms, exact on degenerate grids, clear on bad input."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sime.metrics import average_gain_bootstrap, bootstrap_means, interval, pooled_within_sd, units_for_power

grids = st.tuples(st.integers(1, 4), st.integers(1, 12), st.integers(0, 2**31 - 1)).map(
    lambda t: np.random.default_rng(t[2]).integers(0, 6, size=(t[0], t[1])) / 5
)


@settings(max_examples=30, deadline=None)
@given(grid=grids, shift=st.floats(-0.5, 0.5))
def test_paired_difference_of_a_shifted_arm_is_exactly_the_shift(grid, shift):
    boot = bootstrap_means([grid, grid + shift], resamples=50)
    np.testing.assert_allclose(boot[:, 1] - boot[:, 0], shift, atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(grid=grids)
def test_interval_lies_within_the_grid_and_holds_the_mean_of_a_constant_grid(grid):
    low, high = interval(bootstrap_means([grid], resamples=200)[:, 0])
    assert grid.min() - 1e-12 <= low <= high <= grid.max() + 1e-12
    constant = np.full_like(grid, grid.mean())
    assert interval(bootstrap_means([constant], resamples=20)[:, 0]) == pytest.approx((grid.mean(), grid.mean()))


@settings(max_examples=30, deadline=None)
@given(grids=st.lists(grids, min_size=1, max_size=3), factor=st.floats(0.0, 3.0))
def test_average_gain_of_a_scaled_arm_is_exactly_the_scale(grids, factor):
    tasks = [[g + 0.1, (g + 0.1) * factor, g + 0.1] for g in grids]  # + 0.1: π0 never 0
    boot = average_gain_bootstrap(tasks, resamples=40)
    np.testing.assert_allclose(boot[:, 0], factor - 1, atol=1e-9)
    np.testing.assert_allclose(boot[:, 1], 0.0, atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(grid=grids, seed=st.integers(0, 2**31 - 1))
def test_masked_bootstrap_reads_only_the_masked_cells(grid, seed):
    rng = np.random.default_rng(seed)
    mask = rng.random(grid.shape) < 0.5
    noise = np.where(mask, grid, rng.random(grid.shape))  # unmasked cells changed at will
    a = bootstrap_means([grid], resamples=30, mask=mask)
    b = bootstrap_means([noise], resamples=30, mask=mask)
    np.testing.assert_array_equal(a, b)
    everything = bootstrap_means([grid], resamples=30, mask=np.ones(grid.shape, bool))
    np.testing.assert_allclose(everything, bootstrap_means([grid], resamples=30), atol=1e-12)


def test_average_gain_names_bad_tasks():
    with pytest.raises(ValueError, match="at least one task"):
        average_gain_bootstrap([])
    with pytest.raises(ValueError, match="1 arm"):
        average_gain_bootstrap([[np.ones((1, 3))]])
    with pytest.raises(ValueError, match="solves nothing"):
        average_gain_bootstrap([[np.zeros((1, 3)), np.ones((1, 3))]])


def test_bootstrap_is_seeded_and_centred():
    grid = np.random.default_rng(0).random((3, 100))
    a, b = bootstrap_means([grid], seed=7), bootstrap_means([grid], seed=7)
    np.testing.assert_array_equal(a, b)
    assert a.mean() == pytest.approx(grid.mean(), abs=0.01)


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="share seeds and states"):
        bootstrap_means([np.zeros((2, 5)), np.zeros((2, 4))])
    with pytest.raises(ValueError, match="seeds, states"):
        bootstrap_means([np.zeros(5)])
    with pytest.raises(ValueError, match="resamples"):
        bootstrap_means([np.zeros((1, 2))], resamples=0)
    with pytest.raises(ValueError, match=r"mask must have the arms' shape \(1, 2\), got \(2,\)"):
        bootstrap_means([np.zeros((1, 2))], mask=np.ones(2, bool))
    with pytest.raises(ValueError, match="level"):
        interval(np.zeros(3), level=1.5)


@settings(max_examples=30, deadline=None)
@given(st.floats(0.01, 1.0), st.floats(0.01, 1.0), st.integers(2, 5))
def test_units_for_power_grows_with_the_square_of_spread_over_effect(sd, effect, k):
    n = units_for_power(sd, effect)
    # n is a ceiling of c·(sd/effect)², so k-fold spread needs about k² times the units
    assert units_for_power(k * sd, effect) >= (k**2) * (n - 1)
    assert units_for_power(sd, effect, power=0.9) >= n


def test_units_for_power_matches_the_textbook_value():
    # (1.960 + 0.842)² = 7.85: an effect of one sd needs 8 paired differences at 5 % / 80 %
    assert units_for_power(1.0, 1.0) == 8
    with pytest.raises(ValueError, match="effect"):
        units_for_power(1.0, 0.0)
    with pytest.raises(ValueError, match="power"):
        units_for_power(1.0, 1.0, power=1.0)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=2, max_size=6), st.floats(-5, 5))
def test_pooled_within_sd_ignores_group_means(values, offset):
    # shifting one group's mean leaves the within-group spread unchanged, and a singleton adds nothing
    base = pooled_within_sd([values, [0.3]])
    shifted = pooled_within_sd([[v + offset for v in values], [0.3 - offset]])
    assert shifted == pytest.approx(base, abs=1e-9)
    assert base == pytest.approx(float(np.std(values, ddof=1)), abs=1e-9)
    with pytest.raises(ValueError, match="two or more"):
        pooled_within_sd([[1.0], [2.0]])
