"""Tests of the exact, rate-independent Bouc–Wen actuator hysteresis."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from piezodob._c._truth import bw_advance, bw_apply, bw_position  # the engine's kernels
from piezodob.errors import DataError, ParameterError
from piezodob.hysteresis.boucwen import (
    BW_A,
    BW_ASYMMETRY,
    BW_BETA,
    BW_D_P,
    BW_GAMMA,
    BW_H_MAX,
    BW_N_PARAMS,
    BW_SATURATION,
    BW_V_MAX,
    BW_V_MIN,
    BoucWenHysteresis,
    BoucWenParams,
)
from piezodob.hysteresis.loops import measure_loop

DEFAULT = BoucWenParams()
P = DEFAULT.as_array()
H_MAX = DEFAULT.h_max


def _ivp(params: BoucWenParams, h0: float, v0: float, v1: float, v_eval: np.ndarray):
    """Reference: integrate dh/dv = A - (beta sgn(h dv) + gamma)|h| along v (monotone)."""
    s = math.copysign(1.0, v1 - v0)

    def rhs(_v: float, y: np.ndarray) -> list[float]:
        h = y[0]
        return [params.A - (params.beta * np.sign(h * s) + params.gamma) * abs(h)]

    sol = solve_ivp(
        rhs,
        (v0, v1),
        [h0],
        method="DOP853",
        t_eval=v_eval,
        rtol=1e-12,
        atol=1e-12 * params.h_max,
    )
    assert sol.success
    return sol.y[0]


def _kernel_path(p: np.ndarray, h0: float, v0: float, v_eval: np.ndarray) -> np.ndarray:
    # each point is reached in ONE exact step from (v0, h0)
    return np.array([bw_advance(h0, v0, float(v), p) for v in v_eval])


@pytest.mark.parametrize(
    ("h0_frac", "v0", "v1"),
    [
        (0.0, -20.0, 120.0),  # virgin ascending branch, no sign change
        (0.4, 0.0, 100.0),  # ascending, h and dv same sign
        (-0.9, -20.0, 120.0),  # ascending across h = 0
        (0.9, 120.0, -20.0),  # descending across h = 0
        (-0.3, 60.0, -20.0),  # descending, h and dv same sign
    ],
)
def test_matches_solve_ivp(h0_frac: float, v0: float, v1: float) -> None:
    h0 = h0_frac * H_MAX
    v_eval = np.linspace(v0, v1, 57)
    ref = _ivp(DEFAULT, h0, v0, v1, v_eval)
    got = _kernel_path(P, h0, v0, v_eval)
    # integrator tolerance 1e-12 rel/abs over ~140 V of a contracting ODE: 1e-10 * h_max
    np.testing.assert_allclose(got, ref, rtol=0.0, atol=1e-10 * H_MAX)
    if h0_frac * (v1 - v0) < 0:  # the crossing case really crosses
        assert np.sign(got[-1]) == -np.sign(h0)


def test_beta_equals_gamma_linear_branch() -> None:
    params = BoucWenParams(beta=0.025, gamma=0.025)
    p = params.as_array()
    h0 = -0.8 * params.h_max
    # towards zero the rate is beta - gamma = 0: h grows linearly with slope A
    u0 = -h0 / params.A
    v_lin = np.linspace(0.0, 0.999 * u0, 9)
    np.testing.assert_allclose(
        _kernel_path(p, h0, 0.0, v_lin), h0 + params.A * v_lin, rtol=0.0, atol=1e-15 * H_MAX
    )
    # across the crossing and beyond: closed form after u0, and the ODE reference
    v_eval = np.linspace(0.0, 120.0, 41)
    got = _kernel_path(p, h0, 0.0, v_eval)
    after = v_eval > u0
    lam = params.beta + params.gamma
    expected = params.A / lam * -np.expm1(-lam * (v_eval[after] - u0))
    np.testing.assert_allclose(got[after], expected, rtol=0.0, atol=1e-14 * params.h_max)
    ref = _ivp(params, h0, 0.0, 120.0, v_eval)
    np.testing.assert_allclose(got, ref, rtol=0.0, atol=1e-10 * params.h_max)


@pytest.mark.parametrize(("h0_frac", "v0", "v1"), [(-0.95, -20.0, 120.0), (0.7, 110.0, -15.0)])
def test_exact_rate_independence(h0_frac: float, v0: float, v1: float) -> None:
    rng = np.random.default_rng(12)
    h0 = h0_frac * H_MAX
    h_one = bw_advance(h0, v0, v1, P)
    for n in (2, 17, 1000):
        inner = np.sort(rng.uniform(min(v0, v1), max(v0, v1), n))
        if v1 < v0:
            inner = inner[::-1]
        path = np.concatenate([[v0], inner, [v1]])
        _, h = bw_apply(path, h0, P)
        assert abs(h[-1] - h_one) <= 1e-12 * max(abs(h_one), H_MAX)


def test_resampled_signal_gives_same_positions_at_turning_points() -> None:
    turns = np.array([-20.0, 120.0, 10.0, 90.0, 40.0, 70.0, -20.0])
    fine = [turns[:1]]
    for a, b in itertools.pairwise(turns):
        fine.append(np.linspace(a, b, 301)[1:])
    fine_v = np.concatenate(fine)
    model = BoucWenHysteresis()
    x_coarse = model.apply(turns)
    x_fine = model.apply(fine_v)
    np.testing.assert_allclose(x_fine[::300], x_coarse, rtol=0.0, atol=1e-12 * 420e-6)


def test_default_travel_and_width() -> None:
    loop = BoucWenHysteresis().major_loop()
    assert 0.95 * 420e-6 <= loop.output_range <= 1.05 * 420e-6
    assert 10.0 <= loop.width_percent <= 15.0
    assert loop.closure < 1e-6 * loop.width
    # ascending branch below the descending one everywhere inside the range
    assert np.all(loop.y_down[1:-1] > loop.y_up[1:-1])


def test_state_bounded() -> None:
    rng = np.random.default_rng(3)
    v = rng.uniform(-20.0, 120.0, 4000)  # large jumps, many reversals
    model = BoucWenHysteresis()
    for h0 in (0.0, H_MAX, -H_MAX):
        _, h = model.apply_with_state(v, h0)
        assert np.max(np.abs(h)) <= H_MAX * (1.0 + 1e-12)


def test_branches_strictly_increasing_and_output_map() -> None:
    rng = np.random.default_rng(5)
    turns = np.concatenate([[-20.0], rng.uniform(-20.0, 120.0, 30)])
    v = np.concatenate([np.linspace(a, b, 200)[1:] for a, b in itertools.pairwise(turns)])
    x = BoucWenHysteresis().apply(v)
    dv, dx = np.diff(v), np.diff(x)
    moving = dv != 0.0
    assert np.all(np.sign(dx[moving]) == np.sign(dv[moving]))
    # g(0) = 0 and g is the identity without asymmetry and saturation
    assert bw_position(0.0, 0.0, P) == pytest.approx(0.0, abs=1e-18)
    lin = BoucWenParams(asymmetry=0.0, saturation=0.0).as_array()
    for vv, hh in [(-20.0, 1e-5), (50.0, -3e-5), (120.0, 2e-5), (500.0, 0.0)]:
        assert bw_position(vv, hh, lin) == pytest.approx(DEFAULT.d_p * vv - hh, rel=1e-13)
    # g strictly increasing, also beyond the amplifier range (tangent continuation)
    model = BoucWenHysteresis()
    y = model.position(np.linspace(-200.0, 300.0, 5001), 0.0)
    assert np.all(np.diff(y) > 0.0)


def test_as_array_layout() -> None:
    params = BoucWenParams(
        d_p=3.5e-6,
        A=1.2e-6,
        beta=0.03,
        gamma=0.01,
        asymmetry=0.02,
        saturation=0.04,
        v_min=-10.0,
        v_max=100.0,
    )
    p = params.as_array()
    assert p.dtype == np.float64
    assert p.shape == (BW_N_PARAMS,)
    assert p[BW_D_P] == 3.5e-6
    assert p[BW_A] == 1.2e-6
    assert p[BW_BETA] == 0.03
    assert p[BW_GAMMA] == 0.01
    assert p[BW_ASYMMETRY] == 0.02
    assert p[BW_SATURATION] == 0.04
    assert p[BW_V_MIN] == -10.0
    assert p[BW_V_MAX] == 100.0
    assert p[BW_H_MAX] == pytest.approx(1.2e-6 / 0.04, rel=1e-15)


def _user_loop(v: np.ndarray, p: np.ndarray) -> np.ndarray:
    # a caller stepping sample by sample, as a Python loop does
    h = 0.0
    out = np.empty(v.shape[0])
    out[0] = bw_position(v[0], h, p)
    for k in range(1, v.shape[0]):
        h = bw_advance(h, v[k - 1], v[k], p)
        out[k] = bw_position(v[k], h, p)
    return out


def test_stepwise_loop_and_continuation() -> None:
    v = np.random.default_rng(8).uniform(-20.0, 120.0, 500)
    model = BoucWenHysteresis()
    x, _h = model.apply_with_state(v)
    np.testing.assert_array_equal(_user_loop(v, model.p), x)
    # continuing from the final state is the same as one long run
    x1, h1 = model.apply_with_state(v[:200])
    x2 = model.apply(v[199:], h0=h1[-1])
    np.testing.assert_array_equal(np.concatenate([x1, x2[1:]]), x)


def test_measure_loop_on_play_operator() -> None:
    r = 0.7

    def play(u: np.ndarray) -> np.ndarray:
        y = np.empty_like(u)
        prev = 0.0
        for i, ui in enumerate(u):
            prev = max(ui - r, min(ui + r, prev))
            y[i] = prev
        return y

    m = measure_loop(play, -2.0, 3.0, n_points=501)
    assert m.width == pytest.approx(2 * r, rel=1e-12)
    assert m.output_range == pytest.approx(5.0 - 2 * r, rel=1e-12)
    lin = measure_loop(lambda u: 2.0 * u, -1.0, 1.0)
    assert lin.width == 0.0
    assert lin.output_range == pytest.approx(4.0)
    with pytest.raises(ParameterError, match="u_min"):
        measure_loop(play, 1.0, 1.0)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"d_p": -1e-6}, "d_p"),
        ({"d_p": float("nan")}, "d_p"),
        ({"A": 0.0}, "A"),
        ({"beta": 0.01, "gamma": -0.02}, "beta \\+ gamma"),
        ({"beta": 0.01, "gamma": 0.02}, "gamma must be <= beta"),
        ({"A": 3e-6}, "d_p must be > 2\\*A\\*beta"),
        ({"asymmetry": 0.6}, "asymmetry"),
        ({"saturation": 0.9}, "saturation"),
        ({"saturation": -0.1}, "saturation"),
        ({"v_min": 120.0, "v_max": -20.0}, "v_min"),
    ],
)
def test_bad_parameters(kwargs: dict, name: str) -> None:
    with pytest.raises(ParameterError, match=name):
        BoucWenParams(**kwargs)


def test_bad_inputs() -> None:
    model = BoucWenHysteresis()
    with pytest.raises(ParameterError, match="h0"):
        model.apply([0.0, 1.0], h0=2.0 * H_MAX)
    with pytest.raises(DataError, match=r"v\[1\]"):
        model.apply([0.0, float("nan")])
    with pytest.raises(ParameterError, match="BoucWenParams"):
        BoucWenHysteresis(params={"d_p": 1.0})  # type: ignore[arg-type]
