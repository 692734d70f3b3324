"""Tests of the linear log(t)-type creep model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from piezodob._c._truth import creep_output, creep_step  # the engine's kernels
from piezodob.errors import DataError, ParameterError
from piezodob.hysteresis.creep import (
    CREEP_HEADER,
    CREEP_N,
    CREEP_T_REF,
    CreepParams,
    LinearCreep,
)

STEP = 100e-6  # a 100 µm step of the hysteretic position


def _step(model: LinearCreep, dt: float, n: int) -> np.ndarray:
    # settled at 0, then x_h = STEP from t = 0 on
    return model.apply(np.full(n, STEP), dt, z0=np.zeros(model.params.n_modes))


@pytest.mark.parametrize("dt", [1e-3, 0.37])
def test_exact_discretization_matches_analytic_step_response(dt: float) -> None:
    model = LinearCreep()
    n = 3000
    x = _step(model, dt, n)
    t = np.arange(n) * dt
    expected = STEP * model.params.step_response(t)
    # exact update: only rounding (the lag update is a contraction, errors do not grow)
    np.testing.assert_allclose(x, expected, rtol=0.0, atol=1e-13 * STEP)


def test_reference_time_and_per_decade_rate() -> None:
    params = CreepParams()
    model = LinearCreep(params)
    dt = 0.01
    n = 100_001  # up to 1000 s
    x = _step(model, dt, n) / STEP
    # the position equals the step at t_ref = 0.1 s (sample 10)
    assert x[10] == pytest.approx(1.0, abs=1e-13)
    tau_min, tau_max, c = params.tau[0], params.tau[-1], params.c[0]
    for k in (10, 100, 1000, 10_000):  # decades starting at 0.1, 1, 10, 100 s
        t = k * dt
        rate = x[10 * k] - x[k]
        # one mode per decade: the increment telescopes to c (e^{-t/tau_max} - e^{-10t/tau_min})
        theory = c * (math.exp(-t / tau_max) - math.exp(-10.0 * t / tau_min))
        assert rate == pytest.approx(theory, abs=1e-13)
        assert 0.01 <= rate <= 0.02
        assert rate == pytest.approx(0.015, rel=0.01)


def test_log_spaced_constructor() -> None:
    default = CreepParams()
    built = CreepParams.log_spaced()
    np.testing.assert_allclose(built.tau, default.tau, rtol=1e-14)
    np.testing.assert_allclose(built.c, default.c, rtol=1e-14)
    # m modes per decade (ratio 10^(1/m)): the decade increment telescopes to
    # c * sum_{j<m} (exp(-t/tau_{n-1-j}) - exp(-10 t/tau_j)), c = rate/m
    m = 2
    dense = CreepParams.log_spaced(rate_per_decade=0.02, modes_per_decade=m)
    assert dense.n_modes == 13
    tau, c = np.asarray(dense.tau), dense.c[0]
    for t in (0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0):
        rate = dense.step_response(10.0 * t) - dense.step_response(t)
        theory = c * sum(math.exp(-t / tau[-1 - j]) - math.exp(-10 * t / tau[j]) for j in range(m))
        assert rate == pytest.approx(theory, abs=1e-14)
        assert 0.019 <= rate <= 0.02


def test_gains_and_settled_input() -> None:
    params = CreepParams()
    model = LinearCreep(params)
    tau, c = np.asarray(params.tau), np.asarray(params.c)
    assert params.static_gain == pytest.approx(1.0 + np.sum(c * np.exp(-0.1 / tau)), rel=1e-15)
    assert params.instantaneous_gain == pytest.approx(params.step_response(0.0), rel=1e-14)
    # a settled constant input stays put at static_gain * u
    x = model.apply(np.full(50, 2e-5), 0.1)
    np.testing.assert_allclose(x, params.static_gain * 2e-5, rtol=1e-14)
    # t_ref = inf: static gain 1; t_ref = 0: instantaneous gain 1
    assert CreepParams(t_ref=math.inf).static_gain == 1.0
    assert CreepParams(t_ref=0.0).instantaneous_gain == 1.0


def test_linearity_and_continuation() -> None:
    rng = np.random.default_rng(4)
    model = LinearCreep()
    u1 = rng.uniform(-1e-4, 3e-4, 400)
    u2 = rng.uniform(-1e-4, 3e-4, 400)
    z1 = rng.uniform(0, 1e-4, model.params.n_modes)
    z2 = rng.uniform(0, 1e-4, model.params.n_modes)
    x12 = model.apply(2.0 * u1 - 0.5 * u2, 1e-3, 2.0 * z1 - 0.5 * z2)
    ref = 2.0 * model.apply(u1, 1e-3, z1) - 0.5 * model.apply(u2, 1e-3, z2)
    np.testing.assert_allclose(x12, ref, rtol=0.0, atol=1e-15 * 1e-3)
    x, z_end = model.apply_with_state(u1, 1e-3)
    xa, za = model.apply_with_state(u1[:150], 1e-3)
    xb, zb = model.apply_with_state(u1[150:], 1e-3, za)
    np.testing.assert_array_equal(np.concatenate([xa, xb]), x)
    np.testing.assert_array_equal(zb, z_end)


def _user_loop(u: np.ndarray, dt: float, z: np.ndarray, p: np.ndarray) -> np.ndarray:
    out = np.empty(u.shape[0])
    for k in range(u.shape[0]):
        out[k] = creep_output(z, u[k], p)
        creep_step(z, u[k], dt, p)
    return out


def test_kernels_and_layout() -> None:
    params = CreepParams(tau=(0.5, 5.0, 50.0), c=(0.01, 0.02, 0.03), t_ref=1.0)
    p = params.as_array()
    n = 3
    assert p.dtype == np.float64
    assert p.shape == (CREEP_HEADER + 3 * n,)
    assert p[CREEP_N] == n
    assert p[CREEP_T_REF] == 1.0
    np.testing.assert_array_equal(p[CREEP_HEADER : CREEP_HEADER + n], params.tau)
    np.testing.assert_array_equal(p[CREEP_HEADER + n : CREEP_HEADER + 2 * n], params.c)
    np.testing.assert_allclose(
        p[CREEP_HEADER + 2 * n :], 1.0 - np.exp(-1.0 / np.array(params.tau)), rtol=1e-13
    )
    # creep_step updates in place, exactly: z <- u + (z - u) exp(-dt/tau)
    z = np.array([1.0, 2.0, 3.0])
    creep_step(z, 0.5, 0.2, p)
    np.testing.assert_allclose(
        z,
        0.5 + (np.array([1.0, 2.0, 3.0]) - 0.5) * np.exp(-0.2 / np.array(params.tau)),
        rtol=1e-15,
    )
    u = np.random.default_rng(2).uniform(0.0, 1e-4, 300)
    model = LinearCreep(params)
    np.testing.assert_array_equal(
        _user_loop(u, 1e-3, model.settled_state(u[0]), model.p), model.apply(u, 1e-3)
    )


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"tau": (1.0, 1.0), "c": (0.01, 0.01)}, "tau"),
        ({"tau": (-1.0, 1.0), "c": (0.01, 0.01)}, r"tau\[0\]"),
        ({"tau": (1.0, 10.0), "c": (0.01, -0.01)}, r"c\[1\]"),
        ({"tau": (1.0, 10.0), "c": (0.01,)}, "same length"),
        ({"tau": (1.0, float("nan")), "c": (0.01, 0.01)}, "tau"),
        ({"t_ref": -1.0}, "t_ref"),
        ({"t_ref": float("nan")}, "t_ref"),
        ({"tau": (1.0, 10.0), "c": (0.8, 0.8), "t_ref": 100.0}, "instantaneous gain"),
    ],
)
def test_bad_parameters(kwargs: dict, name: str) -> None:
    with pytest.raises(ParameterError, match=name):
        CreepParams(**kwargs)


def test_bad_inputs() -> None:
    model = LinearCreep()
    with pytest.raises(ParameterError, match="dt"):
        model.apply([0.0, 1e-6], 0.0)
    with pytest.raises(DataError, match="z0"):
        model.apply([0.0, 1e-6], 1e-3, z0=np.zeros(3))
    with pytest.raises(DataError, match="x_h"):
        model.apply([0.0, float("inf")], 1e-3)
    with pytest.raises(ParameterError, match="t_min"):
        CreepParams.log_spaced(t_min=10.0, t_max=1.0)
