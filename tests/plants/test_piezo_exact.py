"""Exact discretisation of the piezo over one period: ``piezodob.discrete`` and
``piezodob.plants.piezo_exact`` against numerical integration of the full ODE.

The reference ODE is written here from the model equations and the dataclass fields
(not from ``params_array`` nor from ``period_matrices``' matrices), and is integrated
by ``solve_ivp`` (DOP853) segment by segment: every compared state is the end point
of an integration (no dense output, whose interpolation error is far larger than the
step error at these tolerances).

Tolerances
----------
* Exactness checks: the scheme's only error is rounding (``expm``: about 1e-15
  relative to the entries of ``M``, 1e-14 with the lightly damped second mode; a few
  ulps per multiply-add), and DOP853 at ``rtol = 1e-13`` is accurate to a few 1e-13
  relative over the period; so the two must agree to ``1e-12`` of the state's scale
  (positions ~1e-4 m).
* Long runs against the true force: the derived bound of the quadratic hold
  (:func:`piezodob.plants.piezo_exact.hold_error_bound`), and its leading-order
  estimate for a sine.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.signal import cont2discrete

from piezodob.discrete import zoh, zoh_poly
from piezodob.errors import ParameterError
from piezodob.plants.forces import SineForce, SwitchedForce, force_eval
from piezodob.plants.piezo import PiezoActuator, SecondMode
from piezodob.plants.piezo_exact import (
    advance_exact,
    force_quadratic,
    hold_error_bound,
    period_matrices,
)

TS = 1e-3  # sampling period [s]
X_H = 100e-6  # held hysteresis output [m]
ForceFn = Callable[[float], float]

PLANTS = [
    pytest.param(PiezoActuator(), id="creep"),
    pytest.param(PiezoActuator(second_mode=SecondMode()), id="creep-mode2"),
    pytest.param(PiezoActuator(creep=None), id="nocreep"),
    pytest.param(PiezoActuator(creep=None, second_mode=SecondMode()), id="nocreep-mode2"),
]
LONG_PLANTS = PLANTS[:2]


# --- the reference: the full ODE, from the model equations ---------------------------
def _creep_arrays(plant: PiezoActuator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``tau``, ``c``, ``w = 1 - exp(-t_ref / tau)`` (hysteresis.creep docstring)."""
    if plant.creep is None:
        return np.ones(0), np.zeros(0), np.zeros(0)
    tau = np.array(plant.creep.tau)
    return tau, np.array(plant.creep.c), -np.expm1(-plant.creep.t_ref / tau)


def _rhs(plant: PiezoActuator, x_h: float, force: ForceFn
         ) -> Callable[[float, np.ndarray], np.ndarray]:
    """``s'`` of the full state ``[x1, x1', x2, x2', z...]`` (x2, x2' frozen without a
    second mode)."""
    m, c, k = plant.m, plant.c, plant.k
    mode = plant.second_mode
    tau, cc, w = _creep_arrays(plant)

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        x1, v1, x2, v2 = y[0], y[1], y[2], y[3]
        z = y[4:]
        x_s = x_h + float(cc @ (z - w * x_h))
        acc = k * x_s - force(t) - c * v1 - k * x1
        out = np.zeros_like(y)
        if mode is not None:
            f2 = mode.stiffness * (x1 - x2) + mode.damping * (v1 - v2)
            acc -= f2
            out[2] = v2
            out[3] = f2 / mode.mass
        out[0] = v1
        out[1] = acc / m
        out[4:] = (x_h - z) / tau
        return out

    return rhs


def _atol(plant: PiezoActuator, scale: float) -> np.ndarray:
    a = np.full(plant.n_state, scale * 1e-16)  # positions, lags [m]
    a[[1, 3]] = scale * 1e-14  # velocities [m/s]
    return a


def _reference(plant: PiezoActuator, x_h: float, force: ForceFn, s0: np.ndarray,
               checkpoints: list[int], rtol: float = 1e-12) -> np.ndarray:
    """States at ``t = q Ts`` for ``q`` in ``checkpoints`` (increasing, from 0)."""
    rhs = _rhs(plant, x_h, force)
    y = np.array(s0, dtype=float)
    out = [y.copy()]
    for q0, q1 in itertools.pairwise(checkpoints):
        sol = solve_ivp(rhs, (q0 * TS, q1 * TS), y, method="DOP853", rtol=rtol,
                        atol=_atol(plant, 1e-4), max_step=TS)
        assert sol.success
        y = sol.y[:, -1]
        out.append(y.copy())
    return np.array(out)


def _run_exact(plant: PiezoActuator, x_h: float, force: ForceFn, s0: np.ndarray,
               n: int) -> np.ndarray:
    """States at ``t = q Ts``, ``q = 0..n``, by advance_exact and the quadratic hold."""
    M, e = period_matrices(plant.params_array(), TS)
    s = np.array(s0, dtype=float)
    out = [s.copy()]
    for q in range(n):
        t = q * TS
        f0, f1, f2 = force_quadratic(force(t), force(t + 0.5 * TS), force(t + TS), TS)
        advance_exact(M, e, s, x_h, f0, f1, f2)
        out.append(s.copy())
    return np.array(out)


def _table_force(force: SineForce | SwitchedForce) -> ForceFn:
    tab = force.table()
    return lambda t: float(force_eval(tab, t, 0.0, 0.0))


# --- piezodob.discrete ---------------------------------------------------------------
def _random_stable(rng: np.random.Generator, n: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    a = rng.normal(size=(n, n))
    a -= (np.max(np.linalg.eigvals(a).real) + 0.5) * np.eye(n)
    return a, rng.normal(size=(n, m))


@pytest.mark.parametrize("seed", range(4))
def test_zoh_matches_cont2discrete(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n, m = 2 + seed, 1 + seed % 3
    a, b = _random_stable(rng, n, m)
    ts = 0.05 + 0.3 * seed
    ad, bd = zoh(a, b, ts)
    ad_ref, bd_ref, *_ = cont2discrete((a, b, np.eye(n), np.zeros((n, m))), ts, method="zoh")
    # both are an expm of the same augmented matrix: rounding only
    scale = max(1.0, np.abs(ad_ref).max(), np.abs(bd_ref).max())
    np.testing.assert_allclose(ad, ad_ref, rtol=0, atol=1e-13 * scale)
    np.testing.assert_allclose(bd, bd_ref, rtol=0, atol=1e-13 * scale)
    ad1, bd1 = zoh(a, b[:, 0], ts)  # a 1-D B gives a 1-D Bd
    assert bd1.shape == (n,)
    np.testing.assert_array_equal(ad1, ad)
    np.testing.assert_allclose(bd1, bd[:, 0], rtol=0, atol=1e-15 * scale)


@pytest.mark.parametrize("degree", [0, 1, 2], ids=["constant", "ramp", "quadratic"])
@pytest.mark.parametrize("seed", range(3))
def test_zoh_poly_matches_solve_ivp(seed: int, degree: int) -> None:
    rng = np.random.default_rng(100 + seed)
    n, m = 3 + seed, 2
    a, b = _random_stable(rng, n, m)
    ts = 0.4 + 0.3 * seed
    coef = rng.normal(size=(degree + 1, m)) / ts ** np.arange(degree + 1)[:, None]
    x0 = rng.normal(size=n)
    ad, g = zoh_poly(a, b, ts, degree)
    assert len(g) == degree + 1 and all(gj.shape == (n, m) for gj in g)
    x = ad @ x0 + sum(g[j] @ coef[j] for j in range(degree + 1))

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        return a @ y + b @ sum(coef[j] * t**j for j in range(degree + 1))

    sol = solve_ivp(rhs, (0.0, ts), x0, method="DOP853", rtol=1e-12, atol=1e-15)
    # DOP853 at rtol=1e-12 over a few time constants: a few 1e-12 relative
    np.testing.assert_allclose(x, sol.y[:, -1], rtol=0, atol=2e-11 * np.abs(sol.y).max())
    if degree == 0:
        _, bd = zoh(a, b, ts)
        np.testing.assert_allclose(g[0], bd, rtol=0, atol=1e-14 * np.abs(bd).max())


def test_zoh_poly_double_integrator_closed_form() -> None:
    # x'' = tau^j: x(Ts) = Ts^(j+2) / ((j+1)(j+2)), x'(Ts) = Ts^(j+1) / (j+1)
    ts = 0.37
    ad, g = zoh_poly([[0.0, 1.0], [0.0, 0.0]], [0.0, 1.0], ts, 3)
    np.testing.assert_allclose(ad, [[1.0, ts], [0.0, 1.0]], rtol=1e-15, atol=1e-16)
    for j, gj in enumerate(g):
        np.testing.assert_allclose(
            gj, [ts ** (j + 2) / ((j + 1) * (j + 2)), ts ** (j + 1) / (j + 1)], rtol=1e-14)


@pytest.mark.parametrize("args", [
    ([[1.0, 0.0]], [1.0], 0.1, 1),  # A not square
    (np.eye(2), [1.0, 2.0, 3.0], 0.1, 1),  # B of the wrong length
    (np.eye(2), np.ones((2, 2, 1)), 0.1, 1),  # B 3-D
    ([[np.nan, 0.0], [0.0, 1.0]], [1.0, 0.0], 0.1, 1),  # A not finite
    (np.eye(2), [np.inf, 0.0], 0.1, 1),  # B not finite
    (np.eye(2), [1.0, 0.0], 0.0, 1),  # Ts = 0
    (np.eye(2), [1.0, 0.0], -1.0, 1),  # Ts < 0
    (np.eye(2), [1.0, 0.0], 0.1, -1),  # degree < 0
])
def test_discrete_validation(args: tuple) -> None:
    with pytest.raises(ParameterError):
        zoh_poly(*args)
    if args[3] >= 0:
        with pytest.raises(ValueError):  # ParameterError is a ValueError
            zoh(*args[:3])


# --- period_matrices / advance_exact over one period --------------------------------
def _start_state(plant: PiezoActuator) -> np.ndarray:
    s = np.zeros(plant.n_state)
    s[0], s[1] = 60e-6, 2e-3
    if plant.second_mode is not None:
        s[2], s[3] = 55e-6, -1.5e-3
    else:
        s[2], s[3] = 7.0, 8.0  # not part of the state: must be left untouched
    s[4:] = np.linspace(70e-6, 95e-6, plant.n_creep)
    return s


FORCES = {  # (f0, f1, f2) of f(tau) = f0 + f1 tau + f2 tau^2 over the period
    "step": (2.0, 0.0, 0.0),
    "ramp": (0.5, 1500.0, 0.0),  # +1.5 N over the period
    "quadratic": (-1.0, 800.0, 3e6),  # +3.8 N
}


@pytest.mark.parametrize("kind", list(FORCES))
@pytest.mark.parametrize("plant", PLANTS)
def test_one_period_matches_ode(plant: PiezoActuator, kind: str) -> None:
    f0, f1, f2 = FORCES[kind]
    M, e = period_matrices(plant.params_array(), TS)
    s0 = _start_state(plant)
    s = s0.copy()
    advance_exact(M, e, s, X_H, f0, f1, f2)
    rhs = _rhs(plant, X_H, lambda t: f0 + f1 * t + f2 * t * t)
    sol = solve_ivp(rhs, (0.0, TS), s0, method="DOP853", rtol=1e-13,
                    atol=_atol(plant, 1e-5))
    ref = sol.y[:, -1]
    pos = [0, 2, *range(4, plant.n_state)] if plant.second_mode else [0, *range(4, plant.n_state)]
    vel = [1, 3] if plant.second_mode else [1]
    for idx in (pos, vel):
        scale = max(np.abs(ref[idx]).max(), np.abs(s0[idx]).max())
        np.testing.assert_allclose(s[idx], ref[idx], rtol=0, atol=1e-12 * scale)
    if plant.second_mode is None:
        assert s[2] == 7.0 and s[3] == 8.0


@pytest.mark.parametrize("plant", PLANTS)
def test_period_matrices_layout(plant: PiezoActuator) -> None:
    M, e = period_matrices(plant.params_array(), TS)
    nm = 2 if plant.second_mode is None else 4
    n = plant.n_creep
    assert M.shape == (nm, nm + n + 4) and M.dtype == np.float64 and M.flags.c_contiguous
    assert e.shape == (n,)
    if plant.creep is not None:
        np.testing.assert_allclose(e, np.exp(-TS / np.array(plant.creep.tau)), rtol=1e-15)
    # a static equilibrium is a fixed point: settled creep, x1 = x2 = X_s, no force
    s, _ = plant.rest_state(60.0)
    x_h = float(s[4]) if n else float(s[0])
    s1 = s.copy()
    advance_exact(M, e, s1, x_h, 0.0, 0.0, 0.0)
    np.testing.assert_allclose(s1, s, rtol=1e-13, atol=1e-16)


@pytest.mark.parametrize("pp, ts", [
    (np.zeros(3), TS),  # shorter than the head
    (np.r_[PiezoActuator().params_array(), 0.0], TS),  # length does not match n_creep
    (np.r_[PiezoActuator(creep=None).params_array()[:7], 0.5], TS),  # n_creep not whole
    (PiezoActuator().params_array() * np.nan, TS),
    (PiezoActuator().params_array(), 0.0),
])
def test_period_matrices_validation(pp: np.ndarray, ts: float) -> None:
    with pytest.raises(ParameterError):
        period_matrices(pp, ts)


def test_force_quadratic_reproduces_a_quadratic() -> None:
    f0, f1, f2 = 1.25, -700.0, 4e6
    q = lambda t: f0 + f1 * t + f2 * t * t  # noqa: E731
    fa, fb, fc = q(0.0), q(0.5 * TS), q(TS)
    got = force_quadratic(fa, fb, fc, TS)
    np.testing.assert_allclose(got, (f0, f1, f2), rtol=1e-12, atol=1e-12 * abs(f1))
    # the C (pzd_force_quadratic) computes the docstring's formulas, in this order
    assert got == (fa, (-3.0 * fa + 4.0 * fb - fc) / TS, 2.0 * (fa - 2.0 * fb + fc) / (TS * TS))


@pytest.mark.parametrize("plant", PLANTS[:2])
def test_advance_exact_is_the_period_matrix_product(plant: PiezoActuator) -> None:
    # the C (pzd_advance_exact) against ``mech(Ts) = M @ [mech, z, x_h, f0, f1, f2]`` and
    # ``z(Ts) = x_h + (z - x_h) e`` (period_matrices' docstring), written with numpy: the
    # sums' order differs, so to the rounding of the terms' magnitudes
    M, e = period_matrices(plant.params_array(), TS)
    nm, n = M.shape[0], e.size
    rng = np.random.default_rng(7)
    for _ in range(200):
        s0 = _start_state(plant) * rng.uniform(0.5, 1.5, plant.n_state)
        x_h, f0, f1, f2 = rng.uniform(0, 1e-4), *rng.normal(size=3) * [2.0, 2e3, 2e6]
        a = s0.copy()
        advance_exact(M, e, a, x_h, f0, f1, f2)
        v = np.r_[s0[:nm], s0[4:], x_h, f0, f1, f2]
        want = M @ v
        scale = np.abs(M) @ np.abs(v)
        assert np.all(np.abs(a[:nm] - want) <= 4e-16 * (nm + n + 4) * scale)
        assert np.array_equal(a[nm:4], s0[nm:4])  # no second mode: x2, v2 untouched
        assert np.array_equal(a[4:], x_h + (s0[4:] - x_h) * e)


# --- long runs against the true force: the quadratic hold's error --------------------
def _checkpoints(n: int, kinks: tuple[int, ...] = ()) -> list[int]:
    # every 7th period (coprime with the 20 periods of a 50 Hz sine: all phases are
    # visited), the end, and the force's kinks (integration restarts there)
    return sorted(set(range(0, n + 1, 7)) | {n} | set(kinks))


def _g_jw(plant: PiezoActuator, omega: float) -> complex:
    """Force-to-position frequency response (dynamic stiffness of the payload added)."""
    s = 1j * omega
    z = plant.m * s * s + plant.c * s + plant.k
    if plant.second_mode is not None:
        mode = plant.second_mode
        kc = mode.damping * s + mode.stiffness
        z += mode.mass * s * s * kc / (mode.mass * s * s + kc)
    return 1.0 / z


@pytest.mark.parametrize("plant", LONG_PLANTS)
def test_sine_force_within_hold_bound(plant: PiezoActuator) -> None:
    amp, freq, n = 2.0, 50.0, 1000  # 1 s: 1000 periods, from rest at 0 V, x_h stepped
    omega = 2.0 * math.pi * freq
    force = _table_force(SineForce(amp, freq))
    s0 = np.zeros(plant.n_state)
    cps = _checkpoints(n)
    ref = _reference(plant, X_H, force, s0, cps)
    got = _run_exact(plant, X_H, force, s0, n)[cps]
    err = np.abs(got[:, 0] - ref[:, 0])
    bound = hold_error_bound(plant.params_array(), TS, amp * omega**3, duration=n * TS)
    # the bound: E_f = 2 (2 pi 50)^3 (Ts/2)^3 / (9 sqrt 3) = 4.97e-4 N, times
    # ||g||_1 = 1/k = 1.43e-5 m/N (1.49e-5 bound with the second mode): 7.1e-9 m
    # (7.4e-9 m), 0.35 % of the 2.1 µm response to the force
    assert err.max() <= bound
    assert bound < 7.5e-9
    assert bound < 0.005 * amp * abs(_g_jw(plant, omega))
    # sharper, leading order in Ts (module docstring): the steady error amplitude is
    # (Ts/2)^4 / 60 |f''''| |G(j omega)| = 2.1e-11 m; at Ts = 1 ms the next order
    # lowers it by ~8 % (0.73, 0.92, 0.97 of it at Ts = 2, 1, 0.5 ms)
    estimate = (0.5 * TS) ** 4 / 60.0 * amp * omega**4 * abs(_g_jw(plant, omega))
    steady = err[np.array(cps) >= 300].max()
    assert 0.8 * estimate <= steady <= 1.05 * estimate


@pytest.mark.parametrize("plant", LONG_PLANTS)
def test_switched_force_within_hold_bound(plant: PiezoActuator) -> None:
    mag, t_on, t_off, rise, n = 2.0, 0.1, 0.6, 0.1, 1000
    force = _table_force(SwitchedForce(mag, t_on, t_off, rise_time=rise))
    s0 = np.zeros(plant.n_state)
    # the raised cosine's f'' jumps at t_on, t_on + rise, t_off, t_off + rise: on the
    # sampling grid, so f is C-infinity inside every period
    kinks = tuple(round(t / TS) for t in (t_on, t_on + rise, t_off, t_off + rise))
    cps = _checkpoints(n, kinks)
    ref = _reference(plant, X_H, force, s0, cps)
    got = _run_exact(plant, X_H, force, s0, n)[cps]
    err = np.abs(got[:, 0] - ref[:, 0])
    f3_max = 0.5 * mag * (math.pi / rise) ** 3  # 3.1e4 N/s^3
    bound = hold_error_bound(plant.params_array(), TS, f3_max, duration=n * TS)
    # E_f = 2.49e-7 N; bound 3.6e-12 m (3.7e-12 m with the second mode)
    assert err.max() <= bound
    assert bound < 4e-12


def test_exact_beats_rk4_on_the_held_force() -> None:
    """Both schemes on the same ODE (x_h step from rest, the quadratic-held 50 Hz sine):
    10-step RK4 (the old integrator: RK4 for the mechanics, creep solved exactly at the
    stage times) has a truncation error, the exact scheme none."""
    plant = PiezoActuator()
    n, n_sub = 100, 10
    true = _table_force(SineForce(2.0, 50.0))
    coefs = [force_quadratic(true(q * TS), true((q + 0.5) * TS), true((q + 1) * TS), TS)
             for q in range(n)]

    def held(t: float, q: int) -> float:
        f0, f1, f2 = coefs[q]
        tau = t - q * TS
        return f0 + f1 * tau + f2 * tau * tau

    s0 = np.zeros(plant.n_state)
    # reference: period by period (the held force is only C^0 at the grid points)
    ref = [s0]
    for q in range(n):
        rhs = _rhs(plant, X_H, lambda t, q=q: held(t, q))
        sol = solve_ivp(rhs, (q * TS, (q + 1) * TS), ref[-1], method="DOP853", rtol=1e-13,
                        atol=_atol(plant, 1e-4))
        ref.append(sol.y[:, -1])
    ref_x = np.array(ref)[:, 0]
    exact_x = _run_exact(plant, X_H, true, s0, n)[:, 0]
    rk4_x = _rk4_run(plant, X_H, held, s0, n, n_sub)[:, 0]
    err_exact = np.abs(exact_x - ref_x).max()
    err_rk4 = np.abs(rk4_x - ref_x).max()
    print(f"\nheld-force ODE, 100 periods: exact {err_exact:.2e} m, RK4 x10 {err_rk4:.2e} m")
    assert err_exact < err_rk4
    assert err_exact < 1e-12 * np.abs(ref_x).max()  # rounding only


def _rk4_run(plant: PiezoActuator, x_h: float, force: Callable[[float, int], float],
             s0: np.ndarray, n: int, n_sub: int) -> np.ndarray:
    """The previous integrator's scheme: ``n_sub`` RK4 steps of the mechanics per period,
    the static position from the exactly solved lags at each stage time."""
    m, c, k = plant.m, plant.c, plant.k
    tau, cc, w = _creep_arrays(plant)
    dt = TS / n_sub
    s = np.array(s0, dtype=float)
    out = [s.copy()]

    def mech(t: float, q: int, x: np.ndarray, z0: np.ndarray) -> np.ndarray:
        z = x_h + (z0 - x_h) * np.exp(-(t - q * TS) / tau)
        x_s = x_h + float(cc @ (z - w * x_h))
        return np.array([x[1], (k * x_s - force(t, q) - c * x[1] - k * x[0]) / m])

    for q in range(n):
        x = s[:2].copy()
        z0 = s[4:].copy()
        for j in range(n_sub):
            t = q * TS + j * dt
            k1 = mech(t, q, x, z0)
            k2 = mech(t + 0.5 * dt, q, x + 0.5 * dt * k1, z0)
            k3 = mech(t + 0.5 * dt, q, x + 0.5 * dt * k2, z0)
            k4 = mech(t + dt, q, x + dt * k3, z0)
            x = x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        s[:2] = x
        s[4:] = x_h + (z0 - x_h) * np.exp(-TS / tau)
        out.append(s.copy())
    return np.array(out)
