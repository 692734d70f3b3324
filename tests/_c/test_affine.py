"""The control-affine family in C (piezodob._c._affine, pzd_affine.h): the built-in
plants, the tick functions around a Python controller, the compiled loop of every
controller kind on both plants (RK4 sub-steps, delay, oracle, quantization,
disturbance), the Python plant's path, and the bindings' argument errors.

The references, none of them the C itself:
- the plants' ``f``, ``b``, ``M`` and energy written here from their textbook form
  (:class:`~piezodob.plants.examples.TwoLinkParams`, ``XYStageParams``) with the same
  operations in the same order, so bit for bit (``cos``/``sin`` from the C library the
  extension calls, through ctypes: Python's math module raises on ``cos(inf)``);
- the tick functions in plain Python (the quantizer from its definition, the classical
  RK4 of the reference plants), bit for bit, alone and around the C controller step;
- the C RK4 against theory: energy conservation of the unforced frictionless arm and
  the XY stage against the exact (matrix exponential) solution of its linear axes
  under the held input, each with the fourth-order convergence of RK4;
- the C loop against the Python loop around the C tick functions and the C step
  (``piezodob._c._control.step``): two paths over the same C."""

from __future__ import annotations

import ctypes
import ctypes.util
import itertools
import math

import numpy as np
import pytest
from scipy.linalg import expm

from piezodob._c import _affine as c_affine
from piezodob._c import _control
from piezodob.plants import examples
from piezodob.plants.examples import (
    TL_FV1,
    TL_FV2,
    TL_G,
    TL_L1,
    TL_L2,
    TL_M1,
    TL_M2,
    XY_CX,
    XY_CY,
    XY_KAPPA,
    XY_KX,
    XY_KY,
    XY_MX,
    XY_MY,
    two_link_manipulator,
    xy_stage,
)
from piezodob.plants.general import AFFINE_KIND_TWO_LINK
from piezodob.sim import affine
from piezodob.sim.components import Q_HI, Q_LO, Q_LSB

C_TICKS = (c_affine.tick_sense, c_affine.tick_apply)
PLANTS = {"two_link": two_link_manipulator(friction=(0.1, 0.05)),
          "xy_stage": xy_stage()}
_TS, _NSUB, _DELAY, _ORACLE, _PLANT = affine.LOOP_PARAMS.indices(
    "Ts", "n_sub", "delay", "oracle_on", "plant_kind")

_LIBM = ctypes.CDLL(ctypes.util.find_library("m"))
for _name in ("cos", "sin"):
    getattr(_LIBM, _name).restype = ctypes.c_double
    getattr(_LIBM, _name).argtypes = (ctypes.c_double,)


def _cos(x: float) -> np.float64:
    return np.float64(_LIBM.cos(float(x)))


def _sin(x: float) -> np.float64:
    return np.float64(_LIBM.sin(float(x)))


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return np.array_equal(a, b, equal_nan=True) and np.array_equal(
        np.signbit(a), np.signbit(b))


# --- plants --------------------------------------------------------------------------
# The references work on numpy float64 scalars (IEEE division by zero, overflow to inf,
# as in C); every expression keeps the textbook form's order of operations.
def _ref_mass_matrix(q, p) -> np.ndarray:
    """M(q) of the two-link arm (point masses at the link ends)."""
    m1, m2, l1, l2 = p[TL_M1], p[TL_M2], p[TL_L1], p[TL_L2]
    c2 = _cos(q[1])
    m22 = m2 * l2 * l2
    m12 = m22 + m2 * l1 * l2 * c2
    m11 = (m1 + m2) * l1 * l1 + m22 + 2.0 * m2 * l1 * l2 * c2
    return np.array([[m11, m12], [m12, m22]])


def _ref_energy(q, qd, p) -> np.float64:
    """q'^T M q' / 2 + (m1 + m2) g l1 sin q1 + m2 g l2 sin(q1 + q2)."""
    M = _ref_mass_matrix(q, p)
    kinetic = 0.5 * (M[0, 0] * qd[0] * qd[0] + 2.0 * M[0, 1] * qd[0] * qd[1]
                     + M[1, 1] * qd[1] * qd[1])
    m1, m2, l1, l2, g = p[TL_M1], p[TL_M2], p[TL_L1], p[TL_L2], p[TL_G]
    potential = (m1 + m2) * g * l1 * _sin(q[0]) + m2 * g * l2 * _sin(q[0] + q[1])
    return kinetic + potential


def _ref_two_link_fb(q, qd, p) -> tuple[np.ndarray, np.ndarray]:
    """f = -M^{-1}(C q' + G + F_v q'), b = M^{-1}: the 2 x 2 inverse by the adjugate."""
    m1, m2, l1, l2, g = p[TL_M1], p[TL_M2], p[TL_L1], p[TL_L2], p[TL_G]
    M = _ref_mass_matrix(q, p)
    m11, m12, m22 = M[0, 0], M[0, 1], M[1, 1]
    det = m11 * m22 - m12 * m12
    i11, i12, i22 = m22 / det, -m12 / det, m11 / det
    h = m2 * l1 * l2 * _sin(q[1])
    c12 = _cos(q[0] + q[1])
    n1 = (-h * (2.0 * qd[0] * qd[1] + qd[1] * qd[1])  # C q' + G + F_v q', row 1
          + (m1 + m2) * g * l1 * _cos(q[0]) + m2 * g * l2 * c12 + p[TL_FV1] * qd[0])
    n2 = h * qd[0] * qd[0] + m2 * g * l2 * c12 + p[TL_FV2] * qd[1]
    f = np.array([-(i11 * n1 + i12 * n2), -(i12 * n1 + i22 * n2)])
    return f, np.array([[i11, i12], [i12, i22]])


def _ref_xy_f(X, Xd, p) -> np.ndarray:
    """f = -M^{-1}(C X' + K X) of the XY stage."""
    return np.array([-(p[XY_CX] * Xd[0] + p[XY_KX] * X[0]) / p[XY_MX],
                     -(p[XY_CY] * Xd[1] + p[XY_KY] * X[1]) / p[XY_MY]])


def _ref_xy_b(p) -> np.ndarray:
    """b = M^{-1} Gamma of the XY stage, Gamma = [[1, kappa], [kappa, 1]]."""
    mx, my, kappa = p[XY_MX], p[XY_MY], p[XY_KAPPA]
    return np.array([[1.0 / mx, kappa / mx], [kappa / my, 1.0 / my]])


def _ref_xy_stage_fb(X, Xd, p) -> tuple[np.ndarray, np.ndarray]:
    return _ref_xy_f(X, Xd, p), _ref_xy_b(p)


def _plant_inputs(rng: np.random.Generator) -> list[tuple[np.ndarray, ...]]:
    out = []
    for _ in range(300):
        out.append((rng.normal(size=2) * 4.0, rng.normal(size=2) * 10.0,
                    np.abs(rng.normal(size=7)) + 1e-3))
    specials = [0.0, -0.0, math.inf, -math.inf, math.nan, 1e300, -1e-300]
    for v in specials:
        out.append((np.array([v, 0.3]), np.array([0.2, v]), np.full(7, 0.5)))
        out.append((np.array([0.1, 0.2]), np.array([0.3, 0.4]), np.array([v, *[1.0] * 6])))
    out.append((np.zeros(2), np.zeros(2), np.zeros(7)))  # det = 0: inf/NaN, IEEE
    return out


def test_plants_bit_identical() -> None:
    rng = np.random.default_rng(24)
    for q, qd, p in _plant_inputs(rng):
        for ref, c in ((_ref_two_link_fb, examples.two_link_fb),
                       (_ref_xy_stage_fb, examples.xy_stage_fb)):
            f2, b2 = np.empty(2), np.empty((2, 2))
            with np.errstate(all="ignore"):
                f1, b1 = ref(q, qd, p)
                c(q, qd, p, f2, b2)
            assert _same(f1, f2) and _same(b1, b2), (ref, q, qd, p)
        m2 = np.empty((2, 2))
        with np.errstate(all="ignore"):
            m1 = _ref_mass_matrix(q, p)
            examples.two_link_mass_matrix(q, p, m2)
            e1 = _ref_energy(q, qd, p)
            e2 = examples.two_link_energy(q, qd, p)
        assert _same(m1, m2)
        assert _same(np.array(e1), np.array(e2))


def test_plant_references_are_the_textbook_model() -> None:
    # the references above against the model built another way: M from the Jacobians of
    # the point masses, and f + b tau = M^{-1}(tau - C q' - G - F_v q') with numpy's
    # solve; the XY stage from its matrices
    rng = np.random.default_rng(7)
    for _ in range(50):
        q, qd, tau = rng.normal(size=2) * 2, rng.normal(size=2) * 3, rng.normal(size=2)
        m1, m2, l1, l2, g, fv1, fv2 = np.abs(rng.normal(size=7)) + 0.1
        p = np.array([m1, m2, l1, l2, g, fv1, fv2])
        s1, c1 = math.sin(q[0]), math.cos(q[0])
        s12, c12 = math.sin(q[0] + q[1]), math.cos(q[0] + q[1])
        J1 = np.array([[-l1 * s1, 0.0], [l1 * c1, 0.0]])
        J2 = np.array([[-l1 * s1 - l2 * s12, -l2 * s12], [l1 * c1 + l2 * c12, l2 * c12]])
        M = m1 * J1.T @ J1 + m2 * J2.T @ J2
        np.testing.assert_allclose(_ref_mass_matrix(q, p), M, rtol=1e-12, atol=1e-12)
        h = m2 * l1 * l2 * math.sin(q[1])
        Cqd = np.array([-h * (2 * qd[0] * qd[1] + qd[1] ** 2), h * qd[0] ** 2])
        G = np.array([(m1 + m2) * g * l1 * c1 + m2 * g * l2 * c12, m2 * g * l2 * c12])
        acc = np.linalg.solve(M, tau - Cqd - G - np.array([fv1, fv2]) * qd)
        f, b = _ref_two_link_fb(q, qd, p)
        np.testing.assert_allclose(f + b @ tau, acc, rtol=1e-10, atol=1e-10)
        y = np.array([l1 * s1, l1 * s1 + l2 * s12])  # heights of the two masses
        E = 0.5 * qd @ M @ qd + g * (m1 * y[0] + m2 * y[1])
        np.testing.assert_allclose(_ref_energy(q, qd, p), E, rtol=1e-12, atol=1e-12)
        X, Xd = rng.normal(size=2), rng.normal(size=2)
        kappa = 0.5 * math.tanh(fv1)
        pxy = np.array([m1, m2, fv1, fv2, l1, l2, kappa])  # mx my cx cy kx ky kappa
        Mxy, Cxy, Kxy = np.diag(pxy[:2]), np.diag(pxy[2:4]), np.diag(pxy[4:6])
        Gam = np.array([[1.0, kappa], [kappa, 1.0]])
        f, b = _ref_xy_stage_fb(X, Xd, pxy)
        np.testing.assert_allclose(f, -np.linalg.solve(Mxy, Cxy @ Xd + Kxy @ X), rtol=1e-12)
        np.testing.assert_allclose(b, np.linalg.solve(Mxy, Gam), rtol=1e-12)


def test_plant_kernel_fills_a_wider_b_at_its_row_stride() -> None:
    q, qd, p = np.array([0.3, -0.7]), np.array([1.0, 2.0]), np.arange(1.0, 8.0)
    f1, b1 = _ref_two_link_fb(q, qd, p)
    b2, f2 = np.full((3, 3), 7.0), np.full(3, 7.0)
    c_affine.two_link_fb(q, qd, p, f2, b2)
    # the kernel writes the top-left 2 x 2 block of b (the array's row stride) and f[:2];
    # the rest untouched
    assert _same(f2[:2], f1) and f2[2] == 7.0
    assert _same(b2[:2, :2], b1)
    assert np.all(b2[2] == 7.0) and np.all(b2[:, 2] == 7.0)


# --- the tick functions around a Python controller ----------------------------------
def _floor_i64(t) -> float:
    """floor(t) as the int64 the loop's floor returns, back to float: NaN and values
    outside int64's range give -2**63."""
    if not -9223372036854775808.0 <= t < 9223372036854775808.0:
        return -9223372036854775808.0
    return float(math.floor(t))


def _ref_quantize(x, p):
    """Clip x to [lo, hi], then round to the grid lo + n lsb (none when lsb = 0), clipped
    again at hi: the QUANTIZER block's definition."""
    lo, hi, lsb = p[Q_LO], p[Q_HI], p[Q_LSB]
    if x < lo:
        x = lo
    elif x > hi:
        x = hi
    if lsb > 0.0:
        x = lo + _floor_i64((x - lo) / lsb + 0.5) * lsb
        if x > hi:
            x = hi
    return x


def _ref_rhs(plant_kind, p, z, u, d, b_const):
    """(z' = [X', f + b u + d], f, b) of a built-in plant at the state z = [X, X']."""
    m = 2
    X, Xd = z[:m], z[m:]
    if plant_kind == AFFINE_KIND_TWO_LINK:
        f, b = _ref_two_link_fb(X, Xd, p)
    else:
        f, b = _ref_xy_f(X, Xd, p), b_const
    out = np.empty(2 * m)
    for i in range(m):
        out[i] = Xd[i]
        acc = np.float64(0.0)
        for j in range(m):
            acc += b[i, j] * u[j]
        out[m + i] = f[i] + acc + d[i]
    return out, f, b


def _ref_period(plant_kind, p, dist_k, n_sub, dt, s, v, f_out, b_out, kb, st):
    """n_sub classical RK4 steps of s with v held; the scratch ends with the last
    stage's values (what the C leaves there)."""
    hh, h6 = 0.5 * dt, dt / 6.0
    b_const = _ref_xy_b(p) if plant_kind != AFFINE_KIND_TWO_LINK else None
    f = b = None
    z = s.copy()
    for j in range(n_sub):
        k1, f, b = _ref_rhs(plant_kind, p, z, v, dist_k[j, 0], b_const)
        z2 = z + hh * k1
        k2, f, b = _ref_rhs(plant_kind, p, z2, v, dist_k[j, 1], b_const)
        z3 = z + hh * k2
        k3, f, b = _ref_rhs(plant_kind, p, z3, v, dist_k[j, 1], b_const)
        z4 = z + dt * k3
        k4, f, b = _ref_rhs(plant_kind, p, z4, v, dist_k[j, 2], b_const)
        z = z + h6 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        st[:], kb[0], kb[1], kb[2], kb[3] = z4, k1, k2, k3, k4
    s[:] = z
    if n_sub > 0:
        f_out[:], b_out[:] = f, b


def _ref_sense(k, lp, sensor_p, noise, dist, s, y, oracle):
    """tick_sense: False on a non-finite state; else y = ADC(s + noise) per coordinate
    and, with the oracle on, oracle = [s, d(t_k)]."""
    n, m = s.shape[0], y.shape[0]
    if not all(math.isfinite(x) for x in s):
        return False
    for i in range(m):
        y[i] = _ref_quantize(s[i] + noise[k, i], sensor_p)
    if lp[_ORACLE] > 0.0:
        oracle[:n] = s
        oracle[n:] = dist[min(k, dist.shape[0] - 1), 0, 0]
    return True


def _ref_apply(k, lp, pp, dac_p, dist, s, y, u, v_app, v_pending, o_x, o_xd, o_y, o_u,
               o_v, o_f, f, b, kbuf, st):
    """tick_apply: False on a non-finite command; else DAC, the delay, the records of
    row k and the period's RK4 steps."""
    m = y.shape[0]
    if not all(math.isfinite(x) for x in u):
        return False
    for i in range(m):
        v_cmd = _ref_quantize(u[i], dac_p)
        if lp[_DELAY] > 0.0:
            v_app[i] = v_pending[i]
            v_pending[i] = v_cmd
        else:
            v_app[i] = v_cmd
    kd = min(k, dist.shape[0] - 1)
    o_x[k], o_xd[k], o_y[k], o_u[k], o_v[k], o_f[k] = s[:m], s[m:], y, u, v_app, dist[kd, 0, 0]
    n_sub = int(lp[_NSUB])
    _ref_period(int(lp[_PLANT]), pp, dist[kd], n_sub, lp[_TS] / n_sub, s, v_app, f, b,
                kbuf, st)
    return True


REF_TICKS = (_ref_sense, _ref_apply)


def _bench(plant_name: str, *, N: int, n_sub: int, delay: bool, oracle: bool, quant: bool,
           full_dist: bool, seed: int) -> tuple:
    plant = PLANTS[plant_name]
    rng = np.random.default_rng(seed)
    Ts = 1e-3
    lp = affine.LOOP_PARAMS.pack(Ts=Ts, n_sub=n_sub, delay=1.0 if delay else 0.0,
                            oracle_on=1.0 if oracle else 0.0, plant_kind=plant.kind)
    if quant:
        sp = np.array([-0.5, 0.5, 1.0 / 4095])
        dp = np.array([-20.0, 20.0, 40.0 / 1023])
    else:
        sp = np.array([-math.inf, math.inf, 0.0])
        dp = np.array([-math.inf, math.inf, 0.0])
    noise = rng.normal(size=(N, 2)) * 1e-3
    if full_dist:
        dist = rng.normal(size=(N, n_sub, 3, 2)) * 0.3
    else:
        dist = rng.normal(size=(1, n_sub, 3, 2)) * 0.3
    ref = rng.normal(size=(N, 3, 2)) * 0.1
    bench = affine.AffineBench(lp, plant.params.copy(), sp, dp)
    sched = affine.AffineSchedule(noise, dist, ref)
    s0 = rng.normal(size=4) * 0.05
    v0 = rng.normal(size=2)
    return bench, sched, s0, v0


def _run_ticks(sense, apply, bench, sched, s0, v0, N, gain, nan_at=-1, r=None):
    r = affine.affine_run(s0.copy(), v0, N, 2) if r is None else r
    lp, pp, sp, dp = bench
    noise, dist, ref = sched
    (s, y, u, oracle, v_app, v_pending, o_x, o_xd, o_y, o_u, o_v, o_f, o_sig, f, b, kb,
     st) = r
    for scratch in (y, f, b, kb, st, v_app):  # np.empty: the same start for both
        scratch.fill(0.0)
    done = N
    for k in range(N):
        if not sense(k, lp, sp, noise, dist, s, y, oracle):
            done = k
            break
        e = ref[k, 0] - y
        u[:] = gain * e + 0.01 * ref[k, 2] + (0.0 if math.isnan(oracle[0]) else oracle[4])
        if k == nan_at:
            u[1] = math.nan
        o_sig[k] = e
        if not apply(k, lp, pp, dp, dist, s, y, u, v_app, v_pending, o_x, o_xd, o_y, o_u,
                     o_v, o_f, f, b, kb, st):
            done = k
            break
    return done, r


CASES = [
    # plant, n_sub, delay, oracle, quant, full_dist
    ("xy_stage", 1, False, False, False, False),
    ("xy_stage", 3, True, True, True, True),
    ("xy_stage", 2, False, True, True, False),
    ("two_link", 1, True, False, False, True),
    ("two_link", 4, False, True, True, True),
    ("two_link", 2, True, True, False, False),
]


@pytest.mark.parametrize("case", CASES)
def test_ticks_bit_identical(case) -> None:
    plant, n_sub, delay, oracle, quant, full = case
    N = 400
    bench, sched, s0, v0 = _bench(plant, N=N, n_sub=n_sub, delay=delay, oracle=oracle,
                                  quant=quant, full_dist=full, seed=hash(case) % 1000)
    gain = 50.0 if plant == "xy_stage" else 20.0
    with np.errstate(all="ignore"):
        d1, r1 = _run_ticks(*REF_TICKS, bench, sched, s0, v0, N, gain)
    d2, r2 = _run_ticks(c_affine.tick_sense, c_affine.tick_apply, bench, sched, s0, v0, N, gain)
    assert d1 == d2
    for name, a1, a2 in zip(affine.AffineRun._fields, r1, r2, strict=True):
        assert _same(a1, a2), name


# --- the C RK4 against theory ----------------------------------------------------------
def _open_loop(plant, u: np.ndarray, s0: np.ndarray, Ts: float, n_sub: int) -> affine.AffineRun:
    """The C tick functions with the command u[k] (N, 2) applied open loop: no noise,
    no disturbance, no quantization, no delay."""
    N = u.shape[0]
    lp = affine.LOOP_PARAMS.pack(Ts=Ts, n_sub=n_sub, delay=0.0, oracle_on=0.0,
                                 plant_kind=plant.kind)
    free = np.array([-math.inf, math.inf, 0.0])
    bench = affine.AffineBench(lp, plant.params.copy(), free, free)
    sched = affine.AffineSchedule(np.zeros((N, 2)), np.zeros((1, n_sub, 3, 2)),
                                  np.zeros((N, 3, 2)))
    r = affine.affine_run(s0.copy(), np.zeros(2), N, 0)
    ticks = c_affine.Ticks(bench, sched, r)
    for k in range(N):
        assert ticks.sense(k)
        r.u[:] = u[k]
        assert ticks.apply(k)
    return r


def test_c_rk4_conserves_the_arms_energy_to_fourth_order() -> None:
    # unforced, frictionless: E is constant, and RK4's energy error after a fixed time
    # is O(h^4): halving h divides it by about 16
    plant = two_link_manipulator(m1=1.0, m2=0.7, l1=1.0, l2=0.8, g=9.81)
    p = plant.params
    s0 = np.array([0.4, -0.9, 1.5, -2.0])
    Ts, N = 0.02, 100  # 2 s, several swings
    E0 = float(_ref_energy(s0[:2], s0[2:], p))
    drift = []
    for n_sub in (1, 2, 4):
        r = _open_loop(plant, np.zeros((N, 2)), s0, Ts, n_sub)
        states = np.vstack([np.hstack([r.rec_x, r.rec_xdot]), r.s])
        E = np.array([_ref_energy(z[:2], z[2:], p) for z in states])
        drift.append(float(np.max(np.abs(E - E0))) / abs(E0))
        assert np.ptp(states[:, 0]) > 0.5  # the arm moves: the check is not vacuous
    for coarse, fine in itertools.pairwise(drift):
        assert 10.0 < coarse / fine < 24.0, drift
    assert drift[-1] < 1e-5, drift


def test_c_rk4_matches_the_xy_stages_exact_solution_to_fourth_order() -> None:
    # linear axes, input held over each period: z_{k+1} = e^{A Ts} z_k + (int_0^Ts e^{A s}
    # ds) B v_k exactly (the augmented matrix exponential); RK4's global error O(h^4)
    params = examples.XYStageParams(m=(2.0, 1.5), c=(300.0, 200.0),
                                    k=(70000.0, 50000.0), coupling=0.08)
    plant = xy_stage(params.m, params.c, params.k, params.coupling)
    M, C, K = np.diag(params.m), np.diag(params.c), np.diag(params.k)
    Minv = np.linalg.inv(M)
    Gam = np.array([[1.0, params.coupling], [params.coupling, 1.0]])
    Ts, N = 1e-3, 150
    aug = np.zeros((6, 6))
    aug[:4, :4] = np.block([[np.zeros((2, 2)), np.eye(2)], [-Minv @ K, -Minv @ C]])
    aug[2:4, 4:] = Minv @ Gam
    Phi = expm(aug * Ts)
    u = np.random.default_rng(3).normal(size=(N, 2)) * 2.0  # N
    s0 = np.array([1e-5, -2e-5, 1e-3, 0.0])
    exact = [s0]
    for k in range(N):
        exact.append((Phi @ np.append(exact[-1], u[k]))[:4])
    ex = np.array(exact)
    scale = np.max(np.abs(ex), axis=0)
    err = []
    for n_sub in (1, 2, 4):
        r = _open_loop(plant, u, s0, Ts, n_sub)
        got = np.vstack([np.hstack([r.rec_x, r.rec_xdot]), r.s])
        assert np.array_equal(r.rec_v, u)
        err.append(float(np.max(np.abs(got - ex) / scale)))
    for coarse, fine in itertools.pairwise(err):
        assert 12.0 < coarse / fine < 20.0, err
    assert err[-1] < 1e-5, err


def _ticks_object(bench, sched, r):
    """sense/apply of a Ticks object, with the tick functions' signatures."""
    t = c_affine.Ticks(bench, sched, r)

    def sense(k, *_):
        return t.sense(k)

    def apply(k, *_):
        return t.apply(k)

    return sense, apply


@pytest.mark.parametrize("case", CASES[:3])
def test_ticks_object_equals_the_tick_functions(case) -> None:
    plant, n_sub, delay, oracle, quant, full = case
    N = 200
    bench, sched, s0, v0 = _bench(plant, N=N, n_sub=n_sub, delay=delay, oracle=oracle,
                                  quant=quant, full_dist=full, seed=11)
    d1, r1 = _run_ticks(*C_TICKS, bench, sched, s0, v0, N, 30.0, nan_at=150)
    r2 = affine.affine_run(s0.copy(), v0, N, 2)
    sense, apply = _ticks_object(bench, sched, r2)
    d2, r2b = _run_ticks(sense, apply, bench, sched, s0, v0, N, 30.0, nan_at=150, r=r2)
    assert d1 == d2 == 150 and r2b is r2
    for name, a1, a2 in zip(affine.AffineRun._fields, r1, r2, strict=True):
        assert _same(a1, a2), name


def test_ticks_object_refuses_bad_arguments() -> None:
    bench, sched, s0, v0 = _bench("xy_stage", N=10, n_sub=2, delay=False, oracle=False,
                                  quant=False, full_dist=False, seed=0)
    r = affine.affine_run(s0, v0, 10, 0)
    t = c_affine.Ticks(bench, sched, r)
    assert t.sense(9) and t.apply(9) and t.command(9)
    # the settings as checked are copied: a later write cannot send a tick out of bounds
    bench.lp[affine.LOOP_PARAMS.index("n_sub")] = 1e9
    assert t.apply(3)
    bench.lp[affine.LOOP_PARAMS.index("n_sub")] = 2.0
    for k in (10, -1):
        with pytest.raises(ValueError, match=f"k = {k}"):
            t.sense(k)
    with pytest.raises(TypeError):
        t.apply(1.5)
    with pytest.raises(ValueError, match="apply needs a built-in plant"):
        c_affine.Ticks(bench, sched, r, plant=False).apply(0)
    with pytest.raises(ValueError, match="o_x"):
        c_affine.Ticks(bench, sched, r._replace(rec_x=np.zeros((10, 3))))
    with pytest.raises(ValueError, match="noise"):
        c_affine.Ticks(bench, sched._replace(noise=np.zeros((10, 1))), r)
    with pytest.raises(ValueError, match="pp"):
        c_affine.Ticks(bench._replace(pp=np.zeros(3)), sched, r)
    with pytest.raises(TypeError, match="run"):
        c_affine.Ticks(bench, sched, tuple(r)[:3])
    bad = c_affine.Ticks.__new__(c_affine.Ticks)  # never initialised: refuses every k
    with pytest.raises(ValueError, match="k = 0"):
        bad.sense(0)
    # the arrays stay referenced: numpy refuses to resize them while the object lives
    with pytest.raises(ValueError):
        r.rec_x.resize((20, 2))
    del t


def test_ticks_stop_on_a_non_finite_command_and_state() -> None:
    bench, sched, s0, v0 = _bench("xy_stage", N=50, n_sub=2, delay=True, oracle=True,
                                  quant=False, full_dist=True, seed=3)
    for nan_at in (0, 17):
        d1, r1 = _run_ticks(*REF_TICKS, bench, sched, s0, v0, 50, 10.0, nan_at)
        d2, r2 = _run_ticks(*C_TICKS, bench, sched, s0, v0, 50, 10.0, nan_at)
        assert d1 == d2 == nan_at
        for a1, a2 in zip(r1, r2, strict=True):
            assert _same(a1, a2)
    # a state that blows up: huge gain -> inf -> both stop at the same tick
    with np.errstate(all="ignore"):
        d1, r1 = _run_ticks(*REF_TICKS, bench, sched, s0, v0, 50, 1e200)
        d2, r2 = _run_ticks(*C_TICKS, bench, sched, s0, v0, 50, 1e200)
    assert d1 == d2 < 50
    for a1, a2 in zip(r1, r2, strict=True):
        assert _same(a1, a2)


def test_tick_sense_takes_a_state_of_any_order() -> None:
    # the Python path of a plant of order 3 (n = 3 m) may call it
    lp = affine.LOOP_PARAMS.pack(Ts=1e-3, n_sub=1, delay=0.0, oracle_on=1.0, plant_kind=0)
    sp = np.array([-1.0, 1.0, 2.0 / 255])
    noise = np.random.default_rng(0).normal(size=(5, 2)) * 0.01
    dist = np.random.default_rng(1).normal(size=(5, 1, 3, 2))
    for s in (np.linspace(-0.5, 0.5, 6), np.array([0.1, 0.2, math.inf, 0, 0, 0])):
        out = []
        for fn in (_ref_sense, c_affine.tick_sense):
            y, orc = np.zeros(2), np.full(8, math.nan)
            ok = fn(3, lp, sp, noise, dist, s, y, orc)
            out.append((ok, y, orc))
        assert out[0][0] == out[1][0]
        assert _same(out[0][1], out[1][1]) and _same(out[0][2], out[1][2])


def test_quantize_binding() -> None:
    rng = np.random.default_rng(5)
    for p in (np.array([-1.0, 1.0, 2.0 / 1023]), np.array([-math.inf, math.inf, 0.0])):
        for x in [*rng.normal(size=200) * 2, math.nan, math.inf, -math.inf, -0.0]:
            assert _same(np.array(_ref_quantize(x, p)), np.array(c_affine.quantize(x, p)))


# --- argument errors -----------------------------------------------------------------
def _apply_args(k: int = 0) -> list:
    bench, sched, s0, v0 = _bench("xy_stage", N=10, n_sub=2, delay=False, oracle=False,
                                  quant=False, full_dist=False, seed=0)
    r = affine.affine_run(s0, v0, 10, 0)
    lp, pp, _sp, dp = bench
    return [k, lp, pp, dp, sched.dist, r.s, r.y, r.u, r.v_app, r.v_pending, r.rec_x,
            r.rec_xdot, r.rec_y, r.rec_u, r.rec_v, r.rec_f, r.f_scratch, r.b_scratch,
            r.stages, r.stage_state]


def test_tick_apply_refuses_bad_arguments() -> None:
    args = _apply_args()
    assert c_affine.tick_apply(*args) is True

    def bad(i, value, exc=ValueError, match=None):
        a = list(args)
        a[i] = value
        with pytest.raises(exc, match=match):
            c_affine.tick_apply(*a)

    bad(0, 10, match="k = 10")
    bad(0, -1, match="k = -1")
    lp = args[1].copy()
    lp[affine.LOOP_PARAMS.index("plant_kind")] = 2.0
    bad(1, lp, match="plant_kind")
    lp = args[1].copy()
    lp[affine.LOOP_PARAMS.index("n_sub")] = 3.0  # dist has 2 sub-steps
    bad(1, lp, match="n_sub")
    lp[affine.LOOP_PARAMS.index("n_sub")] = math.nan
    bad(1, lp, match="n_sub")
    bad(1, args[1][:3], match="lp")
    bad(2, args[2][:5], match="pp")
    bad(3, args[3][:2], match="dac_p")
    bad(4, np.zeros((1, 2, 3)), match="dist")
    bad(4, np.zeros((1, 2, 3, 3)), match="dist")
    bad(4, np.zeros((1, 2, 2, 2)), match="dist")
    bad(4, np.zeros((1, 2, 3, 2), dtype=np.float32), TypeError, "dist")
    bad(5, np.zeros(6), match="state")
    bad(5, np.zeros(4)[::-1].copy().astype(np.int64), TypeError, "s")
    ro = np.zeros(4)
    ro.setflags(write=False)
    bad(5, ro, TypeError, "writable")
    bad(6, np.zeros(3), match="y")
    bad(7, np.zeros(3), match="u")
    bad(10, np.zeros((10, 3)), match="o_x")
    bad(15, np.zeros((10,)), match="o_f")
    bad(17, np.zeros((2, 3)), match="b")
    bad(18, np.zeros((3, 4)), match="kbuf")
    bad(19, np.zeros(3), match="st")
    bad(16, [0.0, 0.0], TypeError, "f")
    with pytest.raises(TypeError):
        c_affine.tick_apply(*args[:-1])


def test_tick_sense_refuses_bad_arguments() -> None:
    lp = affine.LOOP_PARAMS.pack(Ts=1e-3, n_sub=1, delay=0.0, oracle_on=1.0, plant_kind=0)
    sp = np.array([-1.0, 1.0, 0.0])
    good = [0, lp, sp, np.zeros((4, 2)), np.zeros((1, 1, 3, 2)), np.zeros(4), np.zeros(2),
            np.zeros(6)]
    assert c_affine.tick_sense(*good) is True
    for i, value, match in ((0, 4, "k = 4"), (2, sp[:2], "sensor_p"),
                            (3, np.zeros((4, 3)), "noise"), (4, np.zeros((1, 1, 3, 3)), "dist"),
                            (4, np.zeros((0, 1, 3, 2)), "dist"), (5, np.zeros(1), "s"),
                            (6, np.zeros(0), "y"), (7, np.zeros(5), "oracle")):
        a = list(good)
        a[i] = value
        with pytest.raises(ValueError, match=match):
            c_affine.tick_sense(*a)


def test_plant_bindings_refuse_bad_arguments() -> None:
    q, p = np.zeros(2), np.ones(7)
    with pytest.raises(ValueError, match="p"):
        c_affine.two_link_fb(q, q, p[:6], np.empty(2), np.empty((2, 2)))
    with pytest.raises(ValueError, match="b_out"):
        c_affine.xy_stage_fb(q, q, p, np.empty(2), np.empty((1, 2)))
    with pytest.raises(ValueError, match="q"):
        c_affine.two_link_energy(q[:1], q, p)
    with pytest.raises(TypeError, match="writable"):
        ro = np.empty(2)
        ro.setflags(write=False)
        c_affine.xy_stage_fb(q, q, p, ro, np.empty((2, 2)))
    with pytest.raises(ValueError, match="out"):
        c_affine.two_link_mass_matrix(q, p, np.empty((2, 1)))



# --- the Python path of a Python plant (run_python) ----------------------------------
def _reference_run_python(plant, controller, step, cstate, n_ticks, Ts, n_sub, sp, dp,
                          noise, dist, ref, delay, v_init, s, o, sig):
    """run_python written out in Python (the quantizer of _ref_quantize), the
    reference of the path over the C tick functions."""
    m, order = plant.n_coords, plant.order
    zero = np.zeros(m)
    y = np.empty(m)
    u = np.zeros(m)
    oracle = np.full(order * m + m, np.nan)
    v_pending = v_init
    dt = Ts / n_sub
    uses_oracle = bool(controller.uses_oracle)
    for k in range(n_ticks):
        tk = k * Ts
        if not np.all(np.isfinite(s)):
            return k, s
        for i in range(m):
            y[i] = _ref_quantize(s[i] + noise[k, i], sp)
        d_row = dist[min(k, dist.shape[0] - 1)]
        d_k = d_row[0, 0]
        if uses_oracle:
            oracle[: order * m] = s
            oracle[order * m :] = d_k
        step(cstate, k, y, ref[k], oracle, u, sig[k])
        if not np.all(np.isfinite(u)):
            return k, s
        v_cmd = np.array([_ref_quantize(ui, dp) for ui in u])
        if delay:
            v_app, v_pending = v_pending, v_cmd
        else:
            v_app = v_cmd
        o["x"][k], o["xdot"][k], o["y"][k], o["u"][k], o["v"][k], o["f"][k] = (
            s[:m], s[m : 2 * m] if order > 1 else zero, y, u, v_app, d_k)
        for j in range(n_sub):
            s = affine._rk4(plant, tk + j * dt, s, dt, v_app, d_row[j])
    return n_ticks, s


def _py_plant(order: int, m: int):
    from piezodob.plants import ControlAffinePlant

    gains = np.array([400.0, 40.0, 4.0])[:order]

    def f(t: float, Xs: np.ndarray) -> np.ndarray:
        acc = -np.sin(3.0 * t) * 0.1 * np.ones(m)
        for i in range(order):
            acc = acc - gains[i] * Xs[i]
        return acc

    def b(t: float, Xs: np.ndarray) -> np.ndarray:
        return np.eye(m) * 2.0 + 0.1 * np.cos(Xs[0])[:, None] * np.ones((m, m))

    return ControlAffinePlant(m, order, f, b)


@pytest.mark.parametrize(("order", "m", "delay", "oracle"),
                         [(1, 1, False, False), (2, 2, True, True), (3, 2, False, True)])
def test_python_plant_path_bit_identical(monkeypatch, order, m, delay, oracle) -> None:
    from piezodob.control.general import smc
    from piezodob.sim import DAC, Constant, Sensor, simulate

    plant = _py_plant(order, m)
    ctrl = smc(plant, None if order == 1 else 20.0, 30.0, 0.5, phi=0.05,
               oracle_disturbance=oracle, estimator="oracle" if oracle else "difference")

    def run():
        return simulate(plant, ctrl, Constant([0.2] * m, order=order), 0.15, Ts=1e-3,
                        n_sub=2, sensor=Sensor(noise_rms=1e-4, bits=12, lo=-1.0, hi=1.0),
                        dac=DAC(bits=10, lo=-50.0, hi=50.0), delay=delay, seed=7,
                        force=lambda t: [0.3 * math.sin(9.0 * t)] * m, v0=[0.1] * m)

    new = run()
    monkeypatch.setattr(affine, "run_python", _reference_run_python)
    old = run()
    assert new.params["engine"] == old.params["engine"] == "python"
    for name in ("x", "xdot", "y", "u", "v", "external_force"):
        assert _same(getattr(new, name), getattr(old, name)), name
    for name, sig in new.signals.items():
        assert _same(sig, old.signals[name]), name


# --- the compiled loop of every controller kind ---------------------------------------
def _controllers() -> dict[str, object]:
    from piezodob.control import LinearFeedback, OpenLoop
    from piezodob.experiments.registry import CONTROLLERS, build_controller, probe_model

    model = probe_model()
    out: dict[str, object] = {name: build_controller(name, model) for name in CONTROLLERS}
    out["smc-delay1"] = build_controller("smc", model, delay=1)
    out["dob-smc-late"] = build_controller("dob-smc", model, observer_on=0.05)
    out["open-loop"] = OpenLoop(np.linspace(0.0, 3.0, 50))
    out["linear-feedback"] = LinearFeedback(kp=2e4, ki=2e6, n_coords=2)
    out["linear-feedback-1"] = LinearFeedback(kp=2e4, ki=2e6, n_coords=1)
    return out


CONTROLLERS = _controllers()


def _loop_case(name: str, plant_name: str, seed: int, N: int = 250):
    from piezodob.sim.controllers import plan_controller, run_arrays

    ctrl = CONTROLLERS[name]
    plan = plan_controller(ctrl)
    assert plan.compiled
    bench, sched, s0, v0 = _bench(plant_name, N=N, n_sub=2 + seed % 2, delay=seed % 3 == 0,
                                  oracle=bool(ctrl.uses_oracle), quant=seed % 2 == 1,
                                  full_dist=seed % 4 < 2, seed=seed)
    rng = np.random.default_rng(seed + 100)
    t = np.arange(N) * 1e-3
    ref = np.zeros((N, 3, 2))  # a piezo-sized reference [m] on each coordinate
    ref[:, 0] = 2e-5 + 1e-5 * np.sin(2 * np.pi * 5 * t)[:, None] * [1.0, 0.5]
    ref[:, 1] = 1e-5 * 2 * np.pi * 5 * np.cos(2 * np.pi * 5 * t)[:, None] * [1.0, 0.5]
    ref[:, 2] = rng.normal(size=(N, 2)) * 1e-3
    sched = affine.AffineSchedule(sched.noise * 1e-3, sched.dist, ref)
    cstate, cparams, _ = run_arrays(ctrl, plan, True, 1e-3)
    n_sig = len(ctrl.signal_names)
    return ctrl.kind, bench, sched, s0 * 1e-3, v0, cparams, cstate, n_sig


def _loop_run(fn, kind, N, bench, sched, s0, v0, cparams, cstate, n_sig):
    r = affine.affine_run(s0.copy(), v0, N, n_sig)
    for scratch in (r.y, r.f_scratch, r.b_scratch, r.stages, r.stage_state, r.v_app):
        scratch.fill(0.0)
    cs = cstate.copy()
    done = fn(kind, N, bench, sched, r, cparams, cs)
    return done, r, cs


def _ref_loop(kind, N, bench, sched, r, cp, cs):
    """The reference: the plain-Python tick functions (_ref_sense, _ref_apply) around
    the C step of the controller (piezodob._c._control.step), tick by tick."""
    lp, pp, sp, dp = bench
    noise, dist, ref = sched
    (s, y, u, oracle, v_app, v_pending, o_x, o_xd, o_y, o_u, o_v, o_f, o_sig, f, b, kb,
     st) = r
    for k in range(N):
        if not _ref_sense(k, lp, sp, noise, dist, s, y, oracle):
            return k
        _control.step(kind, cp, cs, k, y, ref[k], oracle, u, o_sig[k])
        if not _ref_apply(k, lp, pp, dp, dist, s, y, u, v_app, v_pending, o_x, o_xd, o_y,
                          o_u, o_v, o_f, f, b, kb, st):
            return k
    return N


@pytest.mark.parametrize("plant_name", ["xy_stage", "two_link"])
@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_loop_bit_identical(name: str, plant_name: str) -> None:
    seed = sorted(CONTROLLERS).index(name) + (7 if plant_name == "two_link" else 0)
    kind, bench, sched, s0, v0, cp, cs, n_sig = _loop_case(name, plant_name, seed)
    N = sched.noise.shape[0]
    with np.errstate(all="ignore"):
        d1, r1, cs1 = _loop_run(_ref_loop, kind, N, bench, sched, s0, v0, cp, cs, n_sig)
    d2, r2, cs2 = _loop_run(c_affine.loop, kind, N, bench, sched, s0, v0, cp, cs, n_sig)
    assert d1 == d2
    assert _same(cs1, cs2)
    for field, a1, a2 in zip(affine.AffineRun._fields, r1, r2, strict=True):
        assert _same(a1, a2), field


def _python_loop(kind, N, bench, sched, r, cp, cs):
    """The loop in Python around the C tick functions and the C controller step
    (piezodob._c._control.step): what a custom controller's path runs."""
    def step(cs, k, y, ref, oracle, u, sig):
        _control.step(kind, cp, cs, k, y, ref, oracle, u, sig)

    return affine.run_controller_python(N, bench, sched, r, step, cs)


@pytest.mark.parametrize("plant_name", ["xy_stage", "two_link"])
@pytest.mark.parametrize("name", ["smc", "dob-smc1", "pid-ff", "adrc-ff", "ff", "open-loop",
                                  "linear-feedback"])
def test_loop_equals_the_python_loop_around_the_c_ticks(name: str, plant_name: str) -> None:
    seed = 3 + sorted(CONTROLLERS).index(name)
    kind, bench, sched, s0, v0, cp, cs, n_sig = _loop_case(name, plant_name, seed, N=120)
    d1, r1, cs1 = _loop_run(_python_loop, kind, 120, bench, sched, s0, v0, cp, cs, n_sig)
    d2, r2, cs2 = _loop_run(c_affine.loop, kind, 120, bench, sched, s0, v0, cp, cs, n_sig)
    assert d1 == d2
    assert _same(cs1, cs2)
    for field, a1, a2 in zip(affine.AffineRun._fields, r1, r2, strict=True):
        assert _same(a1, a2), field


def test_loop_refuses_bad_arguments() -> None:
    kind, bench, sched, s0, v0, cp, cs, n_sig = _loop_case("smc", "xy_stage", 1, N=20)
    r = affine.affine_run(s0.copy(), v0, 20, n_sig)
    assert c_affine.loop(kind, 20, bench, sched, r, cp, cs.copy()) == 20
    with pytest.raises(ValueError, match="noise"):
        c_affine.loop(kind, 21, bench, sched, r, cp, cs.copy())
    with pytest.raises(ValueError, match="n_ticks"):
        c_affine.loop(kind, -1, bench, sched, r, cp, cs.copy())
    with pytest.raises(ValueError, match="controller kind 99"):
        c_affine.loop(99, 20, bench, sched, r, cp, cs.copy())
    with pytest.raises(ValueError, match="controller kind"):
        c_affine.loop(kind, 20, bench, sched, r, cp[:5], cs.copy())
    with pytest.raises(ValueError, match="controller kind"):
        c_affine.loop(kind, 20, bench, sched, r, cp, cs[:2].copy())
    with pytest.raises(ValueError, match="rec_sig"):
        c_affine.loop(kind, 20, bench, sched, r._replace(rec_sig=np.zeros((10, n_sig))), cp,
                      cs.copy())
    with pytest.raises(ValueError, match="controller kind"):
        c_affine.loop(kind, 20, bench, sched, r._replace(rec_sig=np.zeros((20, 1))), cp,
                      cs.copy())
    with pytest.raises(ValueError, match="ref"):
        c_affine.loop(kind, 20, bench, sched._replace(ref=np.zeros((20, 2, 2))), r, cp,
                      cs.copy())
    with pytest.raises(TypeError, match="run"):
        c_affine.loop(kind, 20, bench, sched, tuple(r)[:16], cp, cs.copy())
    with pytest.raises(TypeError, match="bench"):
        c_affine.loop(kind, 20, 5, sched, r, cp, cs.copy())
    with pytest.raises(ValueError, match="plant_kind"):
        lp = bench.lp.copy()
        lp[affine.LOOP_PARAMS.index("plant_kind")] = -1.0
        c_affine.loop(kind, 20, bench._replace(lp=lp), sched, r, cp, cs.copy())
    lf = CONTROLLERS["linear-feedback"]
    with pytest.raises(ValueError, match="signals"):
        c_affine.loop(lf.kind, 20, bench, sched, r._replace(rec_sig=np.zeros((20, 1))),
                      lf.params(), np.zeros(2))
