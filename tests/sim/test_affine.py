"""The compiled loop of general control-affine plants: agreement with the Python path,
determinism, divergence, engine selection, and the disturbance evaluated up front."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pytest

from piezodob.control import KIND_PYTHON, LinearFeedback
from piezodob.errors import DataError, ParameterError, PiezodobTypeError
from piezodob.plants import ControlAffinePlant, XYStageParams
from piezodob.plants.examples import two_link_manipulator, xy_stage, xy_stage_fb
from piezodob.plants.general import (
    AFFINE_KIND_PYTHON,
    AFFINE_KIND_TWO_LINK,
    AFFINE_KIND_XY_STAGE,
)
from piezodob.sim import (
    DAC,
    Constant,
    Reference,
    Sensor,
    SimulationDivergedError,
    simulate,
)
from piezodob.sim.affine import disturbance_times

FIELDS = ("x", "xdot", "y", "u", "v", "external_force")


@dataclass(frozen=True, eq=False)
class _Sines2(Reference):
    """Two-coordinate reference ``c_i + a_i sin(w_i t)`` with its two derivatives."""

    c: tuple[float, float]
    a: tuple[float, float]
    w: tuple[float, float]

    n_coords: ClassVar[int] = 2

    def evaluate(self, t: np.ndarray) -> np.ndarray:
        c, a, w = (np.asarray(v) for v in (self.c, self.a, self.w))
        arg = np.outer(t, w)
        out = np.empty((t.size, 3, 2))
        out[:, 0] = c + a * np.sin(arg)
        out[:, 1] = a * w * np.cos(arg)
        out[:, 2] = -a * w**2 * np.sin(arg)
        return out


def _xy_dist(t: float) -> np.ndarray:
    return np.array([0.5 * math.sin(20.0 * t), -0.3 + 0.2 * math.cos(7.0 * t)])


def _arm_dist(t: float) -> np.ndarray:
    return np.array([0.3 * math.sin(5.0 * t), 0.1 + 0.05 * math.cos(3.0 * t)])


def _xy_case(**kw: object):
    args = {
        "force": _xy_dist, "sensor": Sensor(noise_rms=2e-9),
        "dac": DAC(bits=16, lo=-100.0, hi=100.0), "seed": 7, **kw,
    }
    ctrl = LinearFeedback(kp=2e5, ki=2e7, n_coords=2)
    ref = _Sines2((100e-6, 150e-6), (40e-6, 60e-6), (3.0, 5.0))
    return simulate(xy_stage(), ctrl, ref, 0.5, **args)


def _arm_case(**kw: object):
    args = {
        "force": _arm_dist,
        "sensor": Sensor(noise_rms=1e-4, bits=None, lo=-math.inf, hi=math.inf),
        "seed": 3, "n_sub": 6, **kw,
    }
    ctrl = LinearFeedback(kp=300.0, ki=100.0, n_coords=2)  # joint friction damps the PI loop
    ref = _Sines2((0.5, 0.3), (0.2, -0.1), (2.0, 3.0))
    return simulate(two_link_manipulator(friction=(30.0, 15.0)), ctrl, ref, 1.0, **args)


def _assert_agree(fast, slow) -> None:
    assert fast.params["engine"] == "compiled" and slow.params["engine"] == "python"
    for name in FIELDS:
        a, b = getattr(fast, name), getattr(slow, name)
        assert a.shape == b.shape
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * np.max(np.abs(b)),
                                   err_msg=name)
    assert fast.signals.keys() == slow.signals.keys() == {"error_0", "error_1"}
    for name, b in slow.signals.items():
        np.testing.assert_allclose(fast.signals[name], b, rtol=1e-12,
                                   atol=1e-12 * np.max(np.abs(b)), err_msg=name)
    assert np.all(np.isnan(fast.actuator_force)) and np.all(np.isnan(slow.actuator_force))


@pytest.mark.parametrize("delay", [False, True])
def test_xy_stage_compiled_matches_python(delay: bool) -> None:
    fast = _xy_case(engine="compiled", delay=delay, v0=[1.5, -2.0])
    slow = _xy_case(engine="python", delay=delay, v0=[1.5, -2.0])
    _assert_agree(fast, slow)
    # a non-trivial run: noise, quantization, a disturbance, tracking
    assert np.min(np.abs(fast.external_force[:, 1])) > 0.05
    assert np.max(np.abs(fast.y - fast.x)) > 1e-9
    assert np.max(np.abs(fast.x - fast.reference)[-100:]) < 5e-6
    if delay:
        np.testing.assert_array_equal(fast.v[0], [1.5, -2.0])


@pytest.mark.parametrize("delay", [False, True])
def test_two_link_compiled_matches_python(delay: bool) -> None:
    fast = _arm_case(engine="compiled", delay=delay)
    slow = _arm_case(engine="python", delay=delay)
    _assert_agree(fast, slow)
    assert np.max(np.abs(fast.x[:, 0] - fast.x[0, 0])) > 0.1  # the arm really moves
    assert np.max(np.abs(fast.x - fast.reference)[-200:]) < 0.15  # and tracks


def test_auto_engine_picks_compiled_for_builtin_kernels() -> None:
    assert _xy_case().params["engine"] == "compiled"
    res = simulate(two_link_manipulator(), LinearFeedback(kp=10.0, n_coords=2),
                   Constant([0.1, 0.2]), 0.01)
    assert res.params["engine"] == "compiled"


def test_seeded_compiled_runs_are_bit_identical_and_seeds_differ() -> None:
    a, b, c = (_xy_case(engine="compiled", seed=s) for s in (11, 11, 12))
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(a.y, c.y)
    assert a.seed == 11


def test_divergence_is_detected_on_the_compiled_path() -> None:
    # a sampled loop gain far beyond stability: the state overflows to inf/NaN
    ctrl = LinearFeedback(kp=1e8, n_coords=2)
    errs = {}
    for engine in ("compiled", "python"):
        with np.errstate(over="ignore", invalid="ignore"), \
                pytest.raises(SimulationDivergedError) as info:
            simulate(xy_stage(), ctrl, Constant([50e-6, 120e-6]), 1.0, engine=engine)
        errs[engine] = info.value
    err = errs["compiled"]
    assert err.result.status == "diverged"
    assert err.result.params["engine"] == "compiled"
    assert 0 < err.result.t.size < 1000
    assert err.t == pytest.approx(err.result.t.size * 1e-3)
    assert not np.all(np.isfinite(err.state))
    assert np.all(np.isfinite(err.result.x))
    # the same tick and the same partial result as the Python path
    assert errs["python"].result.t.size == err.result.t.size
    np.testing.assert_allclose(err.result.x, errs["python"].result.x, rtol=1e-9,
                               atol=1e-9 * np.max(np.abs(errs["python"].result.x)))


def test_non_finite_disturbance_stops_both_paths_at_the_same_tick() -> None:
    def d(t: float) -> np.ndarray:
        return np.array([0.0, math.inf if t > 0.0305 else 0.0])

    ticks = {}
    for engine in ("compiled", "python"):
        with np.errstate(invalid="ignore"), pytest.raises(SimulationDivergedError) as info:
            simulate(xy_stage(), LinearFeedback(kp=1e5, n_coords=2), Constant([0.0, 0.0]),
                     0.1, force=d, engine=engine)
        ticks[engine] = info.value.result.t.size
    assert ticks["compiled"] == ticks["python"] == 31


def test_disturbance_is_evaluated_once_at_every_tick_and_stage_time() -> None:
    seen: list[float] = []

    def d(t: float) -> np.ndarray:
        seen.append(t)
        return np.array([math.sin(t), 2.0])

    N, n_sub = 20, 4
    res = simulate(xy_stage(), LinearFeedback(kp=1e5, n_coords=2), Constant([0.0, 0.0]),
                   N * 1e-3, n_sub=n_sub, force=d)
    assert res.params["engine"] == "compiled"
    times = disturbance_times(N, 1e-3, n_sub)
    assert times.shape == (N, n_sub, 3)
    assert all(type(t) is float for t in seen)
    np.testing.assert_array_equal(seen, times.ravel())  # in loop order, no repeats
    # the stage times are those the loop computes: t_k + j dt + {0, dt/2, dt}
    dt = 1e-3 / n_sub
    k, j = 13, 3
    tj = k * 1e-3 + j * dt
    assert tuple(times[k, j]) == (tj, tj + 0.5 * dt, tj + dt)
    np.testing.assert_array_equal(times[:, 0, 0], np.arange(N) * 1e-3)
    # the tick value is what is recorded
    np.testing.assert_array_equal(res.external_force[:, 0], np.sin(np.arange(N) * 1e-3))
    np.testing.assert_array_equal(res.external_force[:, 1], 2.0)


def test_scalar_disturbance_applies_to_every_coordinate_and_bad_shapes_raise() -> None:
    ctrl = LinearFeedback(kp=1e5, n_coords=2)
    res = simulate(xy_stage(), ctrl, Constant([0.0, 0.0]), 0.01, force=lambda t: 0.25)
    np.testing.assert_array_equal(res.external_force, 0.25)
    ref = simulate(xy_stage(), ctrl, Constant([0.0, 0.0]), 0.01,
                   force=lambda t: np.array([0.25, 0.25]))
    np.testing.assert_array_equal(res.x, ref.x)
    with pytest.raises(DataError, match=r"d must be a scalar or have shape \(2,\)"):
        simulate(xy_stage(), ctrl, Constant([0.0, 0.0]), 0.01, force=lambda t: np.zeros(3))
    with pytest.raises(PiezodobTypeError, match="callable"):
        simulate(xy_stage(), ctrl, Constant([0.0, 0.0]), 0.01, force=1.0)


@dataclass(frozen=True)
class _OracleProbe:
    """A Python-only controller that records the oracle and applies zero input."""

    seen: list

    kind: ClassVar[int] = KIND_PYTHON
    signal_names: ClassVar[tuple[str, ...]] = ()
    uses_oracle: ClassVar[bool] = True
    Ts: ClassVar[None] = None

    def params(self) -> np.ndarray:
        return np.zeros(0)

    def initial_state(self) -> np.ndarray:
        return np.zeros(0)

    def step(self, state, k, y, ref, oracle, u_out, sig) -> None:
        self.seen.append(oracle.copy())
        u_out[:] = 1.0


def test_oracle_is_state_then_disturbance_at_the_tick() -> None:
    seen: list = []
    res = simulate(xy_stage(), _OracleProbe(seen), Constant([0.0, 0.0]), 0.05,
                   force=_xy_dist)
    assert res.params["engine"] == "python"  # a Python controller, a compiled plant
    o = np.array(seen)
    np.testing.assert_array_equal(o[:, 0:2], res.x)
    np.testing.assert_array_equal(o[:, 2:4], res.xdot)
    np.testing.assert_array_equal(o[:, 4:6], res.external_force)
    np.testing.assert_array_equal(res.external_force,
                                  [_xy_dist(t) for t in np.arange(50) * 1e-3])


def _python_plant() -> ControlAffinePlant:
    p = XYStageParams().as_array()

    def f(t: float, Xs: np.ndarray) -> np.ndarray:
        return -(p[2:4] * Xs[1] + p[4:6] * Xs[0]) / p[0:2]

    def b(t: float, Xs: np.ndarray) -> np.ndarray:
        return np.array([[1.0, p[6]], [p[6], 1.0]]) / p[0:2, None]

    return ControlAffinePlant(2, 2, f, b)


def test_plant_kind_codes() -> None:
    assert xy_stage().kind == AFFINE_KIND_XY_STAGE
    assert two_link_manipulator().kind == AFFINE_KIND_TWO_LINK
    assert _python_plant().kind == AFFINE_KIND_PYTHON == -1
    good_f = lambda t, Xs: np.zeros(2)  # noqa: E731
    good_b = lambda t, Xs: np.eye(2)  # noqa: E731
    own = ControlAffinePlant(2, 2, good_f, good_b, fb_kernel=xy_stage_fb,
                             params=XYStageParams().as_array())
    assert own.kind == AFFINE_KIND_XY_STAGE
    # a parameter array of the wrong length: refused (the kernel would refuse it in the
    # run); a subclass: the Python path
    with pytest.raises(ParameterError, match="7 parameters"):
        ControlAffinePlant(2, 2, good_f, good_b, fb_kernel=xy_stage_fb, params=[1.0])

    class Sub(ControlAffinePlant):
        pass

    sub = Sub(2, 2, good_f, good_b, fb_kernel=xy_stage_fb, params=XYStageParams().as_array())
    assert sub.kind == AFFINE_KIND_PYTHON


def test_python_plant_runs_python_and_agrees_with_the_kernel_plant() -> None:
    ctrl = LinearFeedback(kp=2e5, ki=2e7, n_coords=2)
    ref = Constant([50e-6, 120e-6])
    slow = simulate(_python_plant(), ctrl, ref, 0.1, force=_xy_dist)
    fast = simulate(xy_stage(), ctrl, ref, 0.1, force=_xy_dist)
    assert slow.params["engine"] == "python" and fast.params["engine"] == "compiled"
    np.testing.assert_allclose(fast.x, slow.x, rtol=1e-12, atol=1e-12 * np.max(np.abs(slow.x)))


def test_compiled_engine_refuses_unknown_plants_and_python_controllers() -> None:
    ctrl = LinearFeedback(kp=1e5, n_coords=2)
    with pytest.raises(ParameterError, match="built-in fb_kernel"):
        simulate(_python_plant(), ctrl, Constant([0.0, 0.0]), 0.01, engine="compiled")
    with pytest.raises(ParameterError, match="built-in controller"):
        simulate(xy_stage(), _OracleProbe([]), Constant([0.0, 0.0]), 0.01,
                 engine="compiled")
    # the Python engine is always available
    res = simulate(xy_stage(), ctrl, Constant([0.0, 0.0]), 0.01, engine="python")
    assert res.params["engine"] == "python"


def test_linear_feedback_acts_on_each_coordinate() -> None:
    rng = np.random.default_rng(0)
    y = rng.normal(size=(6, 2))
    r = rng.normal(size=(6, 2))
    multi = LinearFeedback(kp=2.0, ki=10.0, Ts=0.1, u0=0.5, g_ff=3.0, n_coords=2)
    single = LinearFeedback(kp=2.0, ki=10.0, Ts=0.1, u0=0.5, g_ff=3.0)
    assert multi.signal_names == ("error_0", "error_1")
    assert single.signal_names == ("error",)
    assert multi.initial_state().shape == (2,)
    s2 = multi.initial_state()
    s1 = [single.initial_state(), single.initial_state()]
    u2, sig2 = np.empty(2), np.empty(2)
    u1, sig1 = np.empty(1), np.empty(1)
    for k in range(6):
        ref = np.zeros((3, 2))
        ref[0] = r[k]
        multi.step(s2, k, y[k], ref, np.full(6, np.nan), u2, sig2)
        for i in range(2):
            single.step(s1[i], k, y[k, i : i + 1], ref[:, i : i + 1], np.full(3, np.nan),
                        u1, sig1)
            assert u2[i] == u1[0] and sig2[i] == sig1[0]
    with pytest.raises(ParameterError, match="n_coords must be >= 1"):
        LinearFeedback(kp=1.0, n_coords=0)
