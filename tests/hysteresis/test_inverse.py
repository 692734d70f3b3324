"""Exactness of the Kuhnen inverses (classical and modified PI), property-based."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from piezodob.errors import ParameterError
from piezodob.hysteresis import DeadZone, ModifiedPI, PrandtlIshlinskii
from tests.hysteresis.strategies import (
    invertible_deadzones,
    invertible_pi_params,
    turning_point_signals,
)

# Exact to rounding: each play step is exact in floating point and the state map
# is a sum of n terms, so errors are a few ulps of the signal's magnitude.
REL_TOL = 1e-9

offsets = st.floats(-50.0, 50.0, allow_nan=False)


def _span(a: np.ndarray) -> float:
    return max(float(np.ptp(a)), float(np.max(np.abs(a))), 1.0)


def _roundtrip_checks(model: PrandtlIshlinskii | ModifiedPI, history: np.ndarray,
                      v: np.ndarray, y_target: np.ndarray, split: int) -> None:
    inv = model.inverse()
    _, z = model.apply(history, return_state=True)  # an arbitrary consistent state
    zi = model.inverse_state(z)
    # H^-1(H(v)) = v
    y = model.apply(v, state=z)
    np.testing.assert_allclose(inv.apply(y, state=zi), v, rtol=0, atol=REL_TOL * _span(v))
    # H(H^-1(y)) = y
    u = inv.apply(y_target, state=zi)
    np.testing.assert_allclose(model.apply(u, state=z), y_target, rtol=0,
                               atol=REL_TOL * _span(y_target))
    # the same, evaluated in two calls continued from the returned states
    k = split % (y_target.size + 1)
    u1, zi1 = inv.apply(y_target[:k], state=zi, return_state=True) if k else (np.empty(0), zi)
    u2 = inv.apply(y_target[k:], state=zi1) if k < y_target.size else np.empty(0)
    uu = np.concatenate([u1, u2])
    np.testing.assert_allclose(uu, u, rtol=0, atol=REL_TOL * _span(u))
    y1, z1 = model.apply(uu[:k], state=z, return_state=True) if k else (np.empty(0), z)
    y2 = model.apply(uu[k:], state=z1) if k < uu.size else np.empty(0)
    np.testing.assert_allclose(np.concatenate([y1, y2]), y_target, rtol=0,
                               atol=REL_TOL * _span(y_target))
    # the state maps are mutual inverses
    np.testing.assert_allclose(inv.inverse_state(zi), z, rtol=0, atol=REL_TOL * _span(z))


@settings(max_examples=150, deadline=None)
@given(invertible_pi_params(), offsets, turning_point_signals(), turning_point_signals(),
       turning_point_signals(), st.integers(0, 1000))
def test_classical_inverse_is_exact(params, offset, history, v, y_target, split) -> None:
    r, w = params
    _roundtrip_checks(PrandtlIshlinskii(r, w, offset=offset), history, v, y_target, split)


@settings(max_examples=150, deadline=None)
@given(invertible_pi_params(), invertible_deadzones(), offsets, turning_point_signals(),
       turning_point_signals(), turning_point_signals(), st.integers(0, 1000))
def test_modified_inverse_is_exact(params, dz, offset, history, v, y_target, split) -> None:
    r, w = params
    d, g = dz
    _roundtrip_checks(ModifiedPI(r, w, d, g, offset=offset), history, v, y_target, split)


@settings(max_examples=50, deadline=None)
@given(invertible_pi_params(), invertible_deadzones(), offsets)
def test_inverse_of_inverse_is_the_model(params, dz, offset) -> None:
    r, w = params
    for model in (PrandtlIshlinskii(r, w, offset), ModifiedPI(r, w, dz[0], dz[1], offset)):
        back = model.inverse().inverse()
        assert type(back) is type(model)
        np.testing.assert_allclose(back.thresholds, model.thresholds, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(back.weights, model.weights, rtol=1e-12, atol=1e-12)
        assert back.offset == pytest.approx(model.offset, rel=1e-12, abs=1e-12)


def test_inverse_matches_hand_computation() -> None:
    # r = [0, 1], w = [1, 1]: W = [1, 2]; r' = [0, 1*(1-0)... ] = [0, 1];
    # w'_0 = 1, w'_1 = -1 / (2 * 1) = -0.5
    inv = PrandtlIshlinskii([0.0, 1.0], [1.0, 1.0]).inverse()
    np.testing.assert_allclose(inv.thresholds, [0.0, 1.0])
    np.testing.assert_allclose(inv.weights, [1.0, -0.5])


@pytest.mark.parametrize(
    ("weights", "match"),
    [
        ([0.0, 1.0, 1.0], r"weights\[0\] = 0.0 must be > 0"),
        ([-1.0, 2.0, 1.0], r"weights\[0\]"),
        ([1.0, -1.0, 0.5], r"weights\[0\] \+ \.\.\. \+ weights\[1\]"),
        ([1.0, -0.5, -0.6], r"weights\[0\] \+ \.\.\. \+ weights\[2\]"),
    ],
)
def test_non_invertible_weights_are_refused(weights: list[float], match: str) -> None:
    model = PrandtlIshlinskii([0.0, 1.0, 2.0], weights)
    with pytest.raises(ParameterError, match=match):
        model.inverse()
    with pytest.raises(ParameterError, match=match):
        ModifiedPI([0.0, 1.0, 2.0], weights, [0.0], [1.0]).inverse()


@pytest.mark.parametrize(
    ("d", "g", "match"),
    [
        ([-1.0, 0.0, 1.0], [0.5, 1.0, -1.0], "positive side up to index 2"),
        ([-1.0, 0.0, 1.0], [-1.5, 1.0, 0.5], "negative side up to index 0"),
        ([0.0, 1.0], [0.0, 1.0], "up to index 0"),
        ([1.0, 2.0], [1.0, 1.0], "exactly one 0"),
        ([0.0, 0.0], [1.0, 1.0], "strictly increasing"),
    ],
)
def test_bad_deadzones(d: list[float], g: list[float], match: str) -> None:
    with pytest.raises(ParameterError, match=match):
        DeadZone(d, g)


def test_deadzone_inverse_hand_values() -> None:
    # S(x) = x for |x| < 1, slope 0.5 beyond 1: S(3) = 1 + 0.5 * 2 = 2
    S = DeadZone([0.0, 1.0], [1.0, -0.5])
    assert S(3.0) == 2.0
    assert S.inverse()(2.0) == pytest.approx(3.0, abs=1e-15)
    assert S(-3.0) == -3.0


def test_modified_model_is_asymmetric() -> None:
    # A classical PI loop is point-symmetric about its centre; the dead zone breaks it.
    cycle = np.concatenate([np.linspace(0, 10, 101), np.linspace(10, 0, 101)[1:]])
    v = np.concatenate([cycle, cycle[1:]])  # the second cycle is the closed major loop
    classical = PrandtlIshlinskii([0.0, 2.0], [1.0, 0.5])
    modified = ModifiedPI([0.0, 2.0], [1.0, 0.5], [0.0, 8.0], [1.0, -0.6])

    def asymmetry(y: np.ndarray) -> float:
        y = y[200:]
        up, down = y[:101], y[100:]  # down[i] is at v = 10 - i/10
        centre = 0.5 * (y.max() + y.min())
        # point symmetry about the loop centre: up(v) - centre == -(down(10 - v) - centre)
        return float(np.max(np.abs((up - centre) + (down - centre))))

    assert asymmetry(classical.apply(v)) < 1e-12
    assert asymmetry(modified.apply(v)) > 0.1


def test_the_inverse_starts_relaxed_like_the_model_whatever_the_offset() -> None:
    """Issue 13, item 8: ``model.inverse().apply(y)`` with no state argument inverts
    ``model.apply(v)`` for a classical model with an offset as for a modified one (it was
    wrong by up to 38 % of range over the first cycle before)."""
    from piezodob.hysteresis import ModifiedPI, PrandtlIshlinskii

    r = np.array([0.0, 10.0, 25.0])
    w = np.array([1.0, 0.4, 0.2])
    v = np.concatenate([np.linspace(0, 60, 50), np.linspace(60, 5, 50), np.linspace(5, 40, 30)])
    for model in (PrandtlIshlinskii(r, w, offset=-17.0),
                  ModifiedPI(r, w, np.array([0.0, 30.0]), np.array([1.0, 0.3]), offset=-17.0)):
        y = model.apply(v)
        np.testing.assert_allclose(model.inverse().apply(y), v, rtol=0, atol=1e-12)
        assert np.array_equal(model.inverse_state(), np.zeros(3))
        # and the inverse of the inverse is the model
        np.testing.assert_allclose(model.inverse().inverse().apply(v), y, rtol=0, atol=1e-12)
