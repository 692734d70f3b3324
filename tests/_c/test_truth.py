"""The C truth (pzd_boucwen.h, pzd_creep.h via piezodob._c._truth) against the defining
formulas, bit for bit.

The references (tests/_c/_refs.py) are the closed forms in plain Python floats, in the
order of operations of the headers: the Bouc-Wen exact update along a monotone move
(relaxation ``h e^{-lam u} + sA (1 - e^{-lam u})/lam``, split at the zero crossing
``u0 = log1p(lam |h|/A)/lam``), the output map ``R (F(xi) - F(xi_0))``, and the creep lags'
exact discretisation ``z += (1 - e^{-dt/tau}) (u - z)`` with ``x = u + sum c (z - w u)``.
That the closed forms solve the ODEs is checked in tests/hysteresis (solve_ivp of the
Bouc-Wen ODE at rtol 1e-12; the creep's step response below)."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from piezodob._c import _truth as truth
from piezodob.errors import ParameterError
from piezodob.hysteresis import boucwen as bw
from piezodob.hysteresis import creep as cr
from piezodob.plants import piezo as pz

from . import _refs

# --- references: the closed forms, element by element ---------------------------------


def _ref_scalars(xi, a, s, lo, hi, h, sA, lam, u) -> np.ndarray:  # type: ignore[no-untyped-def]
    cols = [xi, a, s, lo, hi, h, sA, lam, u]
    rows = [[float(c[i]) for c in cols] for i in range(len(xi))]
    return np.array([[_refs.f_poly(*q[:3]) for q in rows],
                     [_refs.f_slope(*q[:3]) for q in rows],
                     [_refs.f_ext(*q[:5]) for q in rows],
                     [_refs.relax(*q[5:]) for q in rows]])


def _ref_bw(h, v0, v1, p) -> np.ndarray:  # type: ignore[no-untyped-def]
    return np.array([[_refs.bw_advance(float(a), float(b), float(c), p)
                      for a, b, c in zip(h, v0, v1, strict=True)],
                     [_refs.bw_position(float(c), float(a), p)
                      for a, c in zip(h, v1, strict=True)]])


def _bits(a: object) -> np.ndarray:
    """float64 bits, every NaN as one pattern (NaN-aware, but -0.0 != 0.0)."""
    arr = np.array(a, dtype=np.float64, copy=True)
    arr[np.isnan(arr)] = np.nan
    return arr.view(np.int64)


def _same(a: object, b: object) -> bool:
    return bool(np.array_equal(_bits(a), _bits(b)))


RNG_SEED = 20261223


def _bw_sets() -> list[np.ndarray]:
    """Defaults, the bench's scaled gains, edge shapes (beta == gamma, gamma < 0,
    no asymmetry or saturation) and random perturbations that pass validation."""
    d = bw.BoucWenParams()
    sets = [d]
    for scale in (0.5, 1.3):
        sets.append(bw.BoucWenParams(d_p=d.d_p * scale, A=d.A * scale))
    sets += [bw.BoucWenParams(beta=0.03, gamma=0.03),
             bw.BoucWenParams(beta=0.05, gamma=-0.01, d_p=4.0e-6),
             bw.BoucWenParams(asymmetry=0.0, saturation=0.0),
             bw.BoucWenParams(v_min=0.0, v_max=100.0)]
    rng = np.random.default_rng(RNG_SEED)
    while len(sets) < 20:
        try:
            sets.append(bw.BoucWenParams(
                d_p=d.d_p * rng.uniform(0.5, 2.0), A=d.A * rng.uniform(0.2, 1.5),
                beta=d.beta * rng.uniform(0.3, 3.0), gamma=d.gamma * rng.uniform(-1.0, 3.0),
                asymmetry=d.asymmetry * rng.uniform(-2.0, 2.0),
                saturation=d.saturation * rng.uniform(0.0, 2.0),
                v_min=rng.uniform(-30.0, 0.0), v_max=rng.uniform(80.0, 150.0)))
        except ParameterError:
            continue
    return [s.as_array() for s in sets]


BW_SETS = _bw_sets()


def _voltages(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    t = np.arange(n) * 1e-4
    walk = np.clip(50.0 + np.cumsum(rng.normal(0.0, 0.8, n)), -20.0, 120.0)
    sine = 50.0 + 70.0 * np.sin(2 * np.pi * 10.0 * t) + rng.normal(0.0, 0.01, n)
    steps = np.repeat(rng.uniform(-30.0, 150.0, n // 50 + 1), 50)[:n]  # dv == 0 runs
    tiny = 40.0 + np.cumsum(rng.choice([-1.0, 1.0], n) * 1e-9)
    jumps = rng.uniform(-1e3, 1e3, n)
    return [walk, sine, steps, tiny, jumps]


# --- Bouc–Wen ---------------------------------------------------------------------------


def test_scalar_parts_bit_identical() -> None:
    rng = np.random.default_rng(RNG_SEED + 1)
    n = 4000
    xi = np.concatenate([rng.normal(0.0, 1.5, n - 8),
                         [np.nan, np.inf, -np.inf, 0.0, -0.0, 1e300, -1e300, 1.1]])
    a = rng.normal(0.0, 0.05, n)
    s = rng.uniform(0.0, 0.1, n)
    lo = -1.0 - rng.uniform(0.0, 0.2, n)
    hi = 1.0 + rng.uniform(0.0, 0.2, n)
    h = rng.normal(0.0, 3e-5, n)
    sA = rng.choice([-1.0, 1.0], n) * rng.uniform(0.0, 3e-6, n)
    lam = np.where(rng.random(n) < 0.1, 0.0, rng.uniform(0.0, 0.2, n))
    u = np.where(rng.random(n) < 0.1, 0.0, rng.exponential(5.0, n))
    u[:4] = [1e-300, 1e300, np.inf, np.nan]
    ref = _ref_scalars(xi, a, s, lo, hi, h, sA, lam, u)
    got = np.array([[truth.f_poly(*q) for q in zip(xi, a, s, strict=True)],
                    [truth.f_slope(*q) for q in zip(xi, a, s, strict=True)],
                    [truth.f_ext(*q) for q in zip(xi, a, s, lo, hi, strict=True)],
                    [truth.relax(*q) for q in zip(h, sA, lam, u, strict=True)]])
    assert _same(got, ref)


@pytest.mark.parametrize("k", range(len(BW_SETS)))
def test_advance_and_position_bit_identical(k: int) -> None:
    p = BW_SETS[k]
    rng = np.random.default_rng(RNG_SEED + 10 + k)
    n = 3000
    hmax = p[bw.BW_H_MAX]
    h = rng.uniform(-1.2, 1.2, n) * hmax
    h[:6] = [0.0, -0.0, hmax, -hmax, np.nan, 1e-320]
    v0 = rng.uniform(p[bw.BW_V_MIN] - 10, p[bw.BW_V_MAX] + 10, n)
    dv = rng.normal(0.0, 20.0, n) * rng.choice([1e-6, 1e-2, 1.0], n)
    dv[6:10] = [0.0, -0.0, np.inf, np.nan]
    v1 = v0 + dv
    ref = _ref_bw(h, v0, v1, p)
    adv = [truth.bw_advance(*q, p) for q in zip(h, v0, v1, strict=True)]
    pos = [truth.bw_position(*q, p) for q in zip(v1, h, strict=True)]
    assert _same(adv, ref[0]) and _same(pos, ref[1])
    assert _same(truth.bw_position_many(v1, h, p), ref[1])


def test_advance_with_negative_rates_takes_no_shortcut() -> None:
    # raw blocks the model's validation would refuse (A < 0, beta - gamma < 0): q > 0
    # there while the formula's u0 < 0 (or NaN), so only the full path agrees with it
    rng = np.random.default_rng(RNG_SEED + 99)
    base = BW_SETS[0].copy()
    n = 1000
    for A, beta, gamma in ((-1.0, 0.0, 1.0), (-2e-6, 0.01, 0.05), (-0.5, -0.2, 0.3)):
        p = base.copy()
        p[bw.BW_PARAMS.index("A")], p[bw.BW_PARAMS.index("beta")] = A, beta
        p[bw.BW_PARAMS.index("gamma")] = gamma
        h = rng.uniform(-2.0, 2.0, n)
        v0 = rng.uniform(-5.0, 5.0, n)
        v1 = v0 + rng.normal(0.0, 1.0, n)
        ref = _ref_bw(h, v0, v1, p)
        adv = [truth.bw_advance(*q, p) for q in zip(h, v0, v1, strict=True)]
        assert _same(adv, ref[0])


@pytest.mark.parametrize("k", [0, 1, 4, 9])
def test_advance_at_the_zero_crossing(k: int) -> None:
    # moves towards h = 0 that end just before, at and just after the crossing u0 (where
    # the C skips log1p only when u < u0 for sure), and around the skip's margin
    p = BW_SETS[k]
    rng = np.random.default_rng(RNG_SEED + 30 + k)
    n = 2000
    lam = p[bw.BW_BETA] - p[bw.BW_GAMMA]
    h = rng.choice([-1.0, 1.0], n) * rng.uniform(0.0, 1.0, n) ** 4 * p[bw.BW_H_MAX]
    u0 = np.log1p(lam * np.abs(h) / p[bw.BW_A]) / lam
    rel = rng.choice([-4, -2, -1, 0, 1, 2, 4], n) * 2.0**-52
    rel[: n // 4] = rng.uniform(-3e-7, 3e-7, n // 4)
    v0 = rng.uniform(-20.0, 120.0, n)
    v1 = v0 - np.sign(h) * u0 * (1.0 + rel)
    ref = _ref_bw(h, v0, v1, p)
    assert _same([truth.bw_advance(*q, p) for q in zip(h, v0, v1, strict=True)], ref[0])
    _, hs = truth.bw_apply(np.array([v0[0], v1[0]]), h[0], p)
    assert _same(hs[1], ref[0, 0])


@pytest.mark.parametrize("k", [0, 3, 4, 7, 12, 19])
def test_bw_apply_bit_identical(k: int) -> None:
    p = BW_SETS[k]
    rng = np.random.default_rng(RNG_SEED + 40 + k)
    for v in _voltages(rng, 2000):
        for h0 in (0.0, 0.7 * p[bw.BW_H_MAX], -p[bw.BW_H_MAX]):
            x_ref, h_ref = _refs.bw_apply(v, h0, p)
            x, h = truth.bw_apply(v, h0, p)
            assert _same(x, x_ref) and _same(h, h_ref)


def test_bw_apply_edge_cases() -> None:
    p = BW_SETS[0]
    for v, h0 in [(np.zeros(0), 0.0), (np.array([3.0]), 1e-6),
                  (np.array([0.0, np.nan, 5.0, 6.0]), 0.0),
                  (np.array([0.0, np.inf, 5.0]), 0.0), (np.array([1.0, 2.0]), np.nan),
                  (np.array([-0.0, 0.0, -0.0]), -0.0)]:
        x_ref, h_ref = _refs.bw_apply(v, h0, p)
        x, h = truth.bw_apply(v, h0, p)
        assert x.shape == h.shape == v.shape and x.dtype == np.float64
        assert _same(x, x_ref) and _same(h, h_ref)


def test_model_methods_run_the_c_kernels() -> None:
    rng = np.random.default_rng(RNG_SEED + 60)
    model = bw.BoucWenHysteresis()
    v = _voltages(rng, 800)[0]
    x, h = model.apply_with_state(v, 1e-6)
    x_ref, h_ref = _refs.bw_apply(v, 1e-6, model.p)
    assert _same(x, x_ref) and _same(h, h_ref)
    vv, hh = rng.uniform(-20, 120, (3, 4)), rng.uniform(-2e-5, 2e-5, (3, 4))
    ref = np.array([_refs.bw_position(float(a), float(b), model.p)
                    for a, b in zip(vv.ravel(), hh.ravel(), strict=True)]).reshape(3, 4)
    assert _same(model.position(vv, hh), ref)
    plant = pz.PiezoActuator()
    h_new = _refs.bw_advance(2e-6, 10.0, 30.0, plant.bw_array())
    assert _same(plant.advance_hysteresis(2e-6, 10.0, 30.0), h_new)
    x_h = _refs.bw_position(30.0, h_new, plant.bw_array())
    assert _same(plant.rest_state(30.0, h_new)[0][pz.PS_CREEP], x_h)


# --- creep --------------------------------------------------------------------------------


def _creep_sets() -> list[np.ndarray]:
    rng = np.random.default_rng(RNG_SEED + 70)
    sets = [cr.CreepParams(), cr.CreepParams(t_ref=math.inf), cr.CreepParams(t_ref=0.0),
            cr.CreepParams.log_spaced(0.02, 1e-3, 1e4, 2), cr.CreepParams(tau=(0.5,), c=(0.1,)),
            cr.CreepParams.log_spaced(0.01, 0.1, 1e3, 12)]  # 73 modes: beyond the hoisted gains
    for _ in range(4):
        n = int(rng.integers(1, 12))
        tau = np.sort(rng.uniform(1e-4, 1e5, n))
        sets.append(cr.CreepParams(tau=tuple(tau), c=tuple(rng.uniform(0, 0.5 / n, n)),
                                  t_ref=float(rng.uniform(0.0, 1.0))))
    blocks = [s.as_array() for s in sets]
    blocks.append(np.array([0.0, 0.1]))  # no modes
    return blocks


CREEP_SETS = _creep_sets()


@pytest.mark.parametrize("k", range(len(CREEP_SETS)))
def test_creep_bit_identical(k: int) -> None:
    p = CREEP_SETS[k]
    n = int(p[cr.CREEP_N])
    rng = np.random.default_rng(RNG_SEED + 80 + k)
    u = np.repeat(rng.uniform(-1e-4, 4e-4, 60), 10)
    u[7] = -0.0
    for dt in (1e-4, 0.0, 1e-7, 3.0, 1e9):
        z0 = rng.uniform(-1e-4, 4e-4, n)
        z_ref, z = z0.copy(), z0.copy()
        x_ref = _refs.creep_apply(u, dt, z_ref, p)
        x = truth.creep_apply(u, dt, z, p)
        assert _same(x, x_ref) and _same(z, z_ref)
        for uk in (u[0], np.nan, np.inf, 0.0):
            assert _same(truth.creep_output(z, uk, p), _refs.creep_output(z, float(uk), p))
            z_ref, z2 = z.copy(), z.copy()
            _refs.creep_step(z_ref, float(uk), dt, p)
            assert truth.creep_step(z2, uk, dt, p) is None
            assert _same(z2, z_ref)
    # empty input: nothing written, the lags untouched
    z = np.ones(n)
    assert truth.creep_apply(np.zeros(0), 1e-4, z, p).shape == (0,) and _same(z, np.ones(n))


def test_linear_creep_runs_the_c_kernel() -> None:
    rng = np.random.default_rng(RNG_SEED + 95)
    model = cr.LinearCreep()
    u = np.cumsum(rng.normal(0.0, 1e-6, 600))
    x, z = model.apply_with_state(u, 1e-4)
    z_ref = model.settled_state(float(u[0]))
    assert _same(x, _refs.creep_apply(u, 1e-4, z_ref, model.p)) and _same(z, z_ref)


@pytest.mark.parametrize("k", [0, 3, 4, 5])
def test_creep_follows_its_step_response(k: int) -> None:
    # theory: from rest at 0, a unit step held from t = 0 gives x(t) = step_response(t)
    # = 1 + sum_k c_k (e^{-t_ref/tau_k} - e^{-t/tau_k}) at every sample t = j dt; the
    # kernel accumulates z_j = 1 - (1 - g)^j, a relative error of a few ulps per step
    # (j steps: j * 4 eps), the closed form is evaluated by numpy in a few ulps
    params = [cr.CreepParams(), cr.CreepParams(t_ref=math.inf),
              cr.CreepParams(t_ref=0.0), cr.CreepParams.log_spaced(0.02, 1e-3, 1e4, 2),
              cr.CreepParams(tau=(0.5,), c=(0.1,)),
              cr.CreepParams.log_spaced(0.01, 0.1, 1e3, 12)][k]
    p = params.as_array()
    for dt, n in ((1e-3, 400), (0.37, 200)):
        z = np.zeros(int(p[cr.CREEP_N]))
        x = truth.creep_apply(np.ones(n), dt, z, p)
        expected = params.step_response(np.arange(n) * dt)
        tol = (4.0 * n + 8.0) * np.finfo(np.float64).eps * (1.0 + float(np.sum(params.c)))
        np.testing.assert_allclose(x, expected, rtol=0.0, atol=tol)


# --- argument checks ----------------------------------------------------------------------


def test_bouc_wen_argument_errors() -> None:
    p = BW_SETS[0]
    v = np.linspace(0.0, 1.0, 5)
    with pytest.raises(TypeError, match="takes 4 arguments"):
        truth.bw_advance(0.0, 1.0, p)  # type: ignore[call-arg]
    with pytest.raises(TypeError, match="v_prev must be a real number"):
        truth.bw_advance(0.0, "1", 2.0, p)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="14 elements"):
        truth.bw_position(1.0, 0.0, p[:-1])
    with pytest.raises(ValueError, match="14 elements"):
        truth.bw_apply(v, 0.0, np.concatenate([p, p]))
    with pytest.raises(TypeError, match="float64"):
        truth.bw_apply(v.astype(np.float32), 0.0, p)
    with pytest.raises(TypeError, match="float64"):
        truth.bw_apply(np.arange(5), 0.0, p)
    with pytest.raises(TypeError, match="C-contiguous"):
        truth.bw_apply(np.linspace(0, 1, 10)[::2], 0.0, p)
    with pytest.raises(ValueError, match="dimension"):
        truth.bw_apply(v.reshape(1, 5), 0.0, p)
    with pytest.raises(TypeError, match="C-contiguous"):
        truth.bw_apply([0.0, 1.0], 0.0, p)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="same length"):
        truth.bw_position_many(v, v[:-1], p)
    with pytest.raises(TypeError, match="takes 3 arguments"):
        truth.bw_position_many(v, v)  # type: ignore[call-arg]
    with pytest.raises(TypeError, match="real number"):
        truth.f_ext(0.0, 0.0, 0.0, 0.0, None)  # type: ignore[arg-type]
    # numpy scalars and ints are real numbers
    assert truth.bw_position(np.float64(3.0), 0, p) == _refs.bw_position(3.0, 0.0, p)


def test_creep_argument_errors() -> None:
    p = CREEP_SETS[0]
    n = int(p[0])
    u = np.zeros(4)
    with pytest.raises(ValueError, match="one lag state per mode"):
        truth.creep_apply(u, 1e-4, np.zeros(n + 1), p)
    with pytest.raises(TypeError, match="writable"):
        z = np.zeros(n)
        z.setflags(write=False)
        truth.creep_step(z, 0.0, 1e-4, p)
    for bad_n in (n + 0.5, -1.0, np.nan, np.inf, n + 1.0):
        q = p.copy()
        q[cr.CREEP_N] = bad_n
        with pytest.raises(ValueError, match=r"mode count|elements"):
            truth.creep_output(np.zeros(n), 0.0, q)
    with pytest.raises(ValueError, match="2 \\+ 3n"):
        truth.creep_apply(u, 1e-4, np.zeros(n), np.concatenate([p, [0.0]]))
    with pytest.raises(ValueError, match="at least 2"):
        truth.creep_apply(u, 1e-4, np.zeros(0), np.zeros(1))


def test_read_only_inputs_are_taken() -> None:
    p, cp = BW_SETS[0].copy(), CREEP_SETS[0].copy()
    v, z = np.linspace(0.0, 50.0, 11), np.full(int(cp[0]), 1e-5)
    for a in (p, cp, v, z):
        a.setflags(write=False)
    assert _same(truth.bw_apply(v, 0.0, p)[0], _refs.bw_apply(v, 0.0, p)[0])
    assert _same(truth.bw_position_many(v, v * 1e-7, p),
                 [_refs.bw_position(float(a), float(a) * 1e-7, p) for a in v])
    assert _same(truth.creep_output(z, 2e-5, cp), _refs.creep_output(z, 2e-5, cp))


def test_loops_release_the_gil() -> None:
    # two threads on one long bw_apply each: same results as serially (smoke test of the
    # GIL release around the loops; speed is the benchmark's business)
    p = BW_SETS[0]
    v = _voltages(np.random.default_rng(RNG_SEED + 120), 200000)[1]
    ref = truth.bw_apply(v, 0.0, p)
    res: list[object] = []
    threads = [threading.Thread(target=lambda: res.append(truth.bw_apply(v, 0.0, p)))
               for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(res) == 2 and all(_same(r[0], ref[0]) for r in res)  # type: ignore[index]
