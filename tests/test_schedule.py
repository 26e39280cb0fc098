import math

import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from sime import AnnealingSchedule, constant_schedule, resolve_schedule

unit = st.floats(0.0, 1.0, allow_nan=False)


@st.composite
def knots(draw):
    a, b = draw(unit), draw(unit)
    return min(a, b), max(a, b)


@given(knots(), unit)
def test_range_is_unit_interval(k, lam):
    g = float(AnnealingSchedule(*k)(lam))
    assert 0.0 <= g <= 1.0


@given(knots(), unit, unit)
def test_monotone_non_increasing(k, a, b):
    s = AnnealingSchedule(*k)
    lo, hi = min(a, b), max(a, b)
    assert float(s(lo)) >= float(s(hi))


@given(knots(), unit)
def test_boundary_branches(k, lam):
    k1, k2 = k
    g = float(AnnealingSchedule(k1, k2)(lam))
    if lam <= k1:
        assert g == 1.0
    elif lam >= k2:
        assert g == 0.0


@given(knots(), unit)
def test_linear_between_knots(k, u):
    k1, k2 = k
    if k2 - k1 < 1e-3:
        return
    lam = k1 + u * (k2 - k1)
    expected = (k2 - lam) / (k2 - k1)
    assert math.isclose(float(AnnealingSchedule(k1, k2)(lam)), expected, abs_tol=1e-6)


@given(knots(), st.lists(unit, min_size=1, max_size=20))
def test_tensor_equals_elementwise_scalar(k, lams):
    s = AnnealingSchedule(*k)
    batch = s(torch.tensor(lams))
    assert batch.shape == (len(lams),)
    assert torch.equal(batch, torch.stack([s(torch.tensor(x)) for x in lams]))


@given(knots(), unit, st.sampled_from(["forward", "reversed"]))
def test_scalar_path_equals_tensor_path(k, lam, direction):
    s = AnnealingSchedule(*k, direction=direction)
    assert s.at(lam) == float(s(torch.tensor(lam, dtype=torch.float64)))


@given(knots(), unit)
def test_reversed_is_forward_at_one_minus_lambda(k, lam):
    forward = AnnealingSchedule(*k)
    backward = AnnealingSchedule(*k, direction="reversed")
    assert math.isclose(float(backward(lam)), float(forward(1.0 - lam)), abs_tol=1e-6)


def test_defaults_are_the_released_code():
    s = AnnealingSchedule()
    assert (s.kappa1, s.kappa2) == (0.0, 1.0)
    lam = torch.linspace(0, 1, 11)
    assert torch.allclose(s(lam), 1 - lam)


def test_step_when_knots_coincide():
    s = AnnealingSchedule(0.3, 0.3)
    assert s(torch.tensor([0.0, 0.3, 0.30001, 1.0], dtype=torch.float64)).tolist() == [1.0, 1.0, 0.0, 0.0]


@pytest.mark.parametrize(
    "k1,k2,match",
    [(-0.1, 0.5, "kappa1"), (0.2, 1.5, "kappa2"), (0.7, 0.2, "kappa1 must be <= kappa2"), (float("nan"), 0.5, "nan")],
)
def test_invalid_knots_name_the_value(k1, k2, match):
    with pytest.raises(ValueError, match=match):
        AnnealingSchedule(k1, k2)


def test_named_schedules():
    lam = torch.tensor([0.0, 0.25, 1.0])
    assert torch.allclose(resolve_schedule("annealed")(lam), 1 - lam)
    assert torch.allclose(resolve_schedule("reversed")(lam), lam)
    assert torch.equal(resolve_schedule("constant")(lam), torch.ones(3))
    assert resolve_schedule("constant").at(0.0) == resolve_schedule("constant").at(1.0) == 1.0
    assert resolve_schedule(constant_schedule) is constant_schedule
    with pytest.raises(ValueError, match="'cosine'"):
        resolve_schedule("cosine")
    with pytest.raises(TypeError):
        resolve_schedule(3)
