"""The piezo family in C (piezodob._c._piezo) against plain Python, bit for bit.

Every run goes through ``simulate()`` (or ``simulate_batch``): the bundles it builds are
captured, and the loop written out in plain Python (``_piezo_ref.loop``, the reference:
the tick and the plant in Python, the controllers' C step) runs on a copy of them beside
the C loop; every array of the run (state, hysteresis memory, loop state,
sample, oracle, command, signals, records, metric sums), the controller's state and the
ticks completed must be equal bit for bit.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

import piezodob.sim.piezo as sim_piezo
from piezodob._c import _piezo as cpiezo
from piezodob.control.basic import KIND_LINEAR_FEEDBACK, LinearFeedback, OpenLoop
from piezodob.control.velocity import LevantDifferentiator, ModelObserver, OracleVelocity
from piezodob.experiments.registry import CONTROLLERS, build_controller
from piezodob.hysteresis.boucwen import BoucWenHysteresis
from piezodob.hysteresis.identify import fit_pi
from piezodob.hysteresis.signals import decreasing_triangle
from piezodob.plants.forces import (
    ContactForce,
    NoForce,
    SineForce,
    SwitchedForce,
    force_eval,
)
from piezodob.plants.piezo import (
    CREEP_MODE,
    PS_CREEP,
    PZ_CREEP,
    PiezoActuator,
    SecondMode,
    creep_advance,
    creep_decay_table,
    mode2_force,
    piezo_mech,
    piezo_rhs,
    rk4_period,
    static_position_at,
    static_positions,
    truth_advance,
)
from piezodob.plants.piezo_exact import advance_exact, force_quadratic
from piezodob.sim import simulate, simulate_batch
from piezodob.sim.components import DAC, Sensor, quantize
from piezodob.sim.faults import SensorFault, apply_fault
from piezodob.sim.reference import MultiSine, StepSequence

from . import _piezo_ref

N = 2500  # ticks per run
TS = 1e-3
FAULTS = (SensorFault("nan", 0.30, 0.32), SensorFault("dropout", 0.5, 0.56),
          SensorFault("stuck", 0.9, 1.1), SensorFault("spike", 1.4, 1.8, 2e-6, 9),
          SensorFault("stuck", 2.0, 2.05))
WINDOWS = [(0.0, 1.0), (0.4, math.inf), (1.2, 2.2)]
REF = MultiSine(150e-6, np.array([100e-6, 10e-6]), np.array([6.0, 40.0]))


@pytest.fixture(scope="module")
def model() -> Any:
    _, v = decreasing_triangle(-20, 120, 10, 2.0, 1e-3)
    return fit_pi(v, BoucWenHysteresis().apply(v), 8).model


def _copy(bundle: tuple) -> tuple:
    return type(bundle)(*[np.array(a, copy=True) for a in bundle])


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    """Bit for bit (NaNs included)."""
    return a.shape == b.shape and a.tobytes() == b.tobytes()


class Twin:
    """Runs the reference loop on a copy of every loop's bundles beside the C loop."""

    def __init__(self) -> None:
        self.runs = 0
        self.ticks = 0
        self.reference = _piezo_ref.loop

    def __call__(self, kind: int, n: int, b: Any, sc: Any, r: Any, cp: np.ndarray,
                 cs: np.ndarray) -> int:
        r2, cs2 = _copy(r), cs.copy()
        want = int(self.reference(kind, n, b, sc, r2, cp, cs2))
        got = cpiezo.piezo_loop(kind, n, b, sc, r, cp, cs)
        assert got == want
        for name in r._fields:
            assert _same(getattr(r, name), getattr(r2, name)), name
        assert _same(cs, cs2), "controller state"
        self.runs += 1
        self.ticks += got
        return got


@pytest.fixture
def twin(monkeypatch: pytest.MonkeyPatch) -> Iterator[Twin]:
    t = Twin()
    monkeypatch.setattr(sim_piezo, "piezo_loop", t)
    yield t
    assert t.runs > 0


CASES = {
    # integrator, force, second mode, delay, faults, decimate, windows
    "exact": ("exact", SwitchedForce(2.0, 0.6, 1.9, 0.1) + SineForce(0.3, 35.0, 0.2, 0.1),
              False, False, FAULTS, 1, WINDOWS),
    "exact-mode2-delay": ("exact", SineForce(0.5, 20.0), True, True, (), 3, None),
    "rk4-contact": ("rk4", ContactForce(180e-6, 2e5, 30.0) + SwitchedForce(1.0, 0.2),
                    False, True, FAULTS, 4, WINDOWS),
    "rk4-mode2": ("rk4", SineForce(0.4, 25.0), True, False, FAULTS[:2], 1, None),
}


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("name", CONTROLLERS)
def test_loop_bit_identical(twin: Twin, model: Any, name: str, case: str) -> None:
    integ, force, mode2, delay, faults, dec, windows = CASES[case]
    plant = PiezoActuator(second_mode=SecondMode() if mode2 else None)
    ctrl = build_controller(name, model, Ts=TS, delay=int(delay), observer_on=0.3)
    res = simulate(plant, ctrl, REF, N * TS, Ts=TS, n_sub=3, force=force, delay=delay,
                   faults=faults, integrator=integ, decimate=dec, metric_windows=windows,
                   seed=7)
    assert twin.ticks == N and res.t.size == -(-N // dec)


@pytest.mark.parametrize("velocity", [OracleVelocity(), LevantDifferentiator(),
                                      ModelObserver()])
def test_velocity_estimators_and_oracle(twin: Twin, model: Any, velocity: Any) -> None:
    ctrl = build_controller("mdob-smc", model, Ts=TS, extra={"velocity": velocity})
    simulate(PiezoActuator(), ctrl, REF, N * TS, force=SwitchedForce(2.0, 0.5, 2.0, 0.1),
             faults=FAULTS, metric_windows=WINDOWS)
    assert twin.ticks == N


def test_pi_truth_record_subset_and_no_creep(twin: Twin, model: Any) -> None:
    ctrl = build_controller("pid-ff", model, Ts=TS)
    for plant in (PiezoActuator(pi_truth=model), PiezoActuator(creep=None)):
        for integ in ("exact", "rk4"):
            simulate(plant, ctrl, StepSequence(np.array([20e-6, 200e-6, 90e-6]), 0.7, 0.05),
                     N * TS, integrator=integ, record=["x", "u", "error"], decimate=7,
                     sensor=Sensor(noise_rms=3e-9, bits=12), dac=DAC(bits=10))
    assert twin.runs == 4


def test_open_loop_and_linear_feedback(twin: Twin) -> None:
    cmds = 50.0 + 60.0 * np.sin(np.arange(N) * 0.01)
    simulate(PiezoActuator(), OpenLoop(cmds), REF, N * TS, faults=FAULTS, integrator="rk4")
    simulate(PiezoActuator(), LinearFeedback(kp=2e5, ki=5e7), REF, N * TS, delay=True)
    assert twin.runs == 2


def test_divergence_stops_both_alike(twin: Twin) -> None:
    # a command that overflows to inf: both loops stop at the same tick
    from piezodob.sim.loop import SimulationDivergedError

    big = LinearFeedback(kp=1e308, u0=1.5e308)
    with pytest.raises(SimulationDivergedError):
        simulate(PiezoActuator(), big, StepSequence(np.array([0.5]), 1.0), 300 * TS)
    assert twin.runs == 1 and twin.ticks == 0


def test_python_controller_path_equals_compiled(model: Any) -> None:
    for name in ("mdob-smc", "pid-ff", "adrc-ff", "ff"):
        ctrl = build_controller(name, model, Ts=TS)
        kw: dict[str, Any] = dict(force=SwitchedForce(2.0, 0.1, 0.3, 0.05), faults=FAULTS[:1],
                                  metric_windows=[(0.0, 0.3), (0.2, math.inf)], delay=True,
                                  decimate=2 if name == "pid-ff" else 1)
        a = simulate(PiezoActuator(), ctrl, REF, 600 * TS, engine="compiled", **kw)
        b = simulate(PiezoActuator(), ctrl, REF, 600 * TS, engine="python", **kw)
        assert b.params["engine"] == "python"
        for ch in ("x", "xdot", "y", "u", "v", "actuator_force", "external_force"):
            assert _same(getattr(a, ch), getattr(b, ch)), (name, ch)
        for s in a.signals:
            assert _same(a.signals[s], b.signals[s]), (name, s)
        assert a.window_metrics is not None and b.window_metrics is not None
        assert _same(a.window_metrics, b.window_metrics), name


def test_batch_two_threads_equal_one(model: Any) -> None:
    ctrl = build_controller("mdob-smc", model, Ts=TS)
    plants = [PiezoActuator(m=2.0 * (1 + 0.05 * i)) for i in range(4)]
    kw: dict[str, Any] = dict(seeds=[1, 2, 3, 4], force=SwitchedForce(2.0, 0.3, 0.8, 0.05),
                              metric_windows=[(0.0, 0.5), (0.3, math.inf)])
    one = simulate_batch(plants, [ctrl] * 4, REF, 1.0, threads=1, **kw)
    two = simulate_batch(plants, [ctrl] * 4, REF, 1.0, threads=2, **kw)
    assert _same(one.raw, two.raw) and _same(one.completed, two.completed)
    assert np.all(one.completed == 1000)


# --- argument errors: wrong sizes raise, never crash --------------------------------------
def _bundles() -> tuple[Any, ...]:
    got: dict[str, Any] = {}

    def grab(kind: int, n: int, b: Any, sc: Any, r: Any, cp: np.ndarray,
             cs: np.ndarray) -> int:
        got["a"] = (kind, n, b, sc, _copy(r), cp.copy(), cs.copy())
        return cpiezo.piezo_loop(kind, n, b, sc, r, cp, cs)

    mp = pytest.MonkeyPatch()
    mp.setattr(sim_piezo, "piezo_loop", grab)
    try:
        simulate(PiezoActuator(), LinearFeedback(kp=1e5), REF, 20 * TS, integrator="rk4",
                 n_sub=2)
    finally:
        mp.undo()
    return got["a"]


def test_argument_errors() -> None:
    kind, n, b, sc, r, cp, cs = _bundles()
    run = lambda **kw: cpiezo.piezo_loop(kw.pop("kind", kind), kw.pop("n", n),  # noqa: E731
                                    b._replace(**{k[2:]: v for k, v in kw.items()
                                                  if k.startswith("b_")}),
                                    sc._replace(**{k[2:]: v for k, v in kw.items()
                                                   if k.startswith("s_")}),
                                    _copy(r)._replace(**{k[2:]: v for k, v in kw.items()
                                                         if k.startswith("r_")}),
                                    kw.get("cp", cp), kw.get("cs", cs.copy()))
    assert run() == n
    bad_cases: list[dict[str, Any]] = [
        {"n": n + 1}, {"n": -1}, {"kind": 99},
        {"b_lp": b.lp[:3]}, {"b_pp": b.pp[:5]}, {"b_pp": np.r_[b.pp[:7], 9.0, b.pp[8:]]},
        {"b_pp": np.r_[b.pp[:7], 1.5, b.pp[8:]]}, {"b_bwp": b.bwp[:4]},
        {"b_ftab": np.zeros((1, 5))}, {"b_ftab": np.zeros(8)},
        {"b_ce": b.ce[:, :3]}, {"b_sensor_p": b.sensor_p[:2]}, {"b_dac_p": np.zeros(0)},
        {"b_tq": np.array([0.0, 0.0, 0.0, 50.0, 0.0, 1.0])},
        {"b_lp": np.r_[b.lp[:1], 0.0, b.lp[2:]]},
        {"b_lp": np.r_[b.lp[:4], 1.0, b.lp[5:]]},  # exact with no period matrices
        {"s_noise": sc.noise[:-1]}, {"s_fcode": sc.fcode.astype(np.int32)},
        {"s_ref": sc.ref[:, :2]}, {"s_ref": sc.ref[:, :, 0]},
        {"r_s": r.s[:5]}, {"r_xs": r.xs[:2]}, {"r_y": r.y[:2]}, {"r_u": np.zeros(0)},
        {"r_rec": r.rec[:-1]}, {"r_chan": np.r_[r.chan[:3], 99, r.chan[4:]]},
        {"r_chan": r.chan[:7]}, {"r_met": np.zeros((1, 4))}, {"r_win": np.zeros((1, 3),
                                                                              dtype=np.int64)},
        {"r_s": np.asarray(r.s)[::-1][::-1].copy().reshape(1, -1)},
        {"cp": cp[:2]}, {"cs": np.zeros((2, 2))},
    ]
    for kw in bad_cases:
        with pytest.raises((ValueError, TypeError)):
            run(**kw)
    ro = _copy(r)
    ro.s.setflags(write=False)
    with pytest.raises((ValueError, TypeError)):
        cpiezo.piezo_loop(kind, n, b, sc, ro, cp, cs.copy())
    with pytest.raises(TypeError):
        cpiezo.piezo_loop(kind, n, tuple(b)[:-1], sc, _copy(r), cp, cs.copy())
    with pytest.raises(TypeError):
        cpiezo.piezo_loop(kind, n, list(b), sc, _copy(r), cp, cs.copy())
    t = cpiezo.Ticker(b, sc, _copy(r), n)
    with pytest.raises(IndexError):
        t.sense(n)
    with pytest.raises(IndexError):
        t.apply(-1)
    t.close()
    with pytest.raises(RuntimeError):
        t.sense(0)
    with pytest.raises(ValueError):
        cpiezo.Ticker(b, sc._replace(noise=sc.noise[:3]), _copy(r), n)
    assert kind == KIND_LINEAR_FEEDBACK


def test_loop_releases_the_gil() -> None:
    kind, _, b, sc, r, cp, cs = _bundles()
    ticks = 200_000
    sc2 = type(sc)(np.zeros(ticks), np.zeros(ticks, dtype=np.int64), np.zeros(ticks),
                   np.repeat(sc.ref[:1], ticks, axis=0))
    r2 = _copy(r)._replace(rec=np.zeros((0, 0)), chan=np.full(r.chan.size, -1, dtype=np.int64))
    counter = [0]
    done = threading.Event()

    def spin() -> None:
        while not done.is_set():
            counter[0] += 1

    th = threading.Thread(target=spin)
    th.start()
    try:
        before = counter[0]
        cpiezo.piezo_loop(kind, ticks, b, sc2, r2, cp, cs.copy())
        during = counter[0] - before
    finally:
        done.set()
        th.join()
    assert during > 0


def test_bench_cache_keeps_runs_apart(model: Any) -> None:
    # a plant keeps its last benches (sim.loop.piezo_bench): each setting gets its own
    ctrl = build_controller("pid-ff", model, Ts=TS)
    plant = PiezoActuator()
    settings: list[dict[str, Any]] = [
        {"force": SwitchedForce(2.0, 0.1)}, {"force": SineForce(0.5, 20.0)},
        {"force": SwitchedForce(2.0, 0.1), "Ts": 5e-4}, {"integrator": "rk4"},
        {"sensor": Sensor(bits=12)}, {"dac": DAC(bits=8)}, {"force": SwitchedForce(2.0, 0.1)}]
    for kw in settings:
        ts = kw.get("Ts", TS)
        c = ctrl if ts == TS else build_controller("pid-ff", model, Ts=ts)
        a = simulate(plant, c, REF, 0.3, **kw)
        b = simulate(PiezoActuator(), c, REF, 0.3, **kw)
        assert _same(a.x, b.x) and _same(a.u, b.u), kw


SHORT_FAULTS = (SensorFault("nan", 0.10, 0.11), SensorFault("dropout", 0.2, 0.23),
                SensorFault("stuck", 0.3, 0.4), SensorFault("spike", 0.45, 0.6, 2e-6, 7))


@pytest.mark.parametrize("case", ["exact", "rk4-contact", "exact-mode2-delay", "rk4-mode2"])
@pytest.mark.parametrize("name", ["mdob-smc", "pid-ff", "adrc1-ff", "ff", "smc1"])
def test_loop_equals_plain_python(monkeypatch: pytest.MonkeyPatch, model: Any, name: str,
                                  case: str) -> None:
    """The C loop against the loop written out in plain Python."""
    integ, force, mode2, delay, faults, dec, _ = CASES[case]
    twin = Twin()
    monkeypatch.setattr(sim_piezo, "piezo_loop", twin)
    plant = PiezoActuator(second_mode=SecondMode() if mode2 else None)
    ctrl = build_controller(name, model, Ts=TS, delay=int(delay), observer_on=0.1)
    simulate(plant, ctrl, REF, 0.7, Ts=TS, n_sub=2, force=force, delay=delay,
             faults=SHORT_FAULTS if faults else (), integrator=integ, decimate=dec,
             metric_windows=[(0.0, 0.4), (0.25, math.inf)], seed=3)
    assert twin.ticks == 700


def test_plant_kernels_equal_plain_python(model: Any) -> None:
    """The C kernels against their formulas in plain Python (_piezo_ref)."""
    rng = np.random.default_rng(5)
    tab = np.vstack([SwitchedForce(2.0, 0.1, 0.5, 0.05).table(),
                     SineForce(0.7, 13.0, 0.4, 0.1, 0.05, 0.9).table(),
                     ContactForce(1e-4, 1e5, 20.0).table(), NoForce().table()])
    for t, x, v in rng.uniform([-0.1, 0.0, -0.02], [1.2, 2e-4, 0.02], (1000, 3)):
        assert _same(np.float64(cpiezo.force_eval(tab, t, x, v)),
                     np.float64(_piezo_ref.force_eval(tab, t, x, v)))
    for bits in (None, 4, 16, 64):
        p = DAC(bits=bits).grid(-20.0, 120.0)
        for x in [*rng.uniform(-40, 140, 300), math.nan, math.inf, -math.inf, -0.0]:
            assert _same(np.float64(cpiezo.quantize(x, p)), np.float64(_piezo_ref.quantize(x, p)))
    sp = Sensor().array()
    for code in range(5):
        y1, y2 = np.array([1e-5, 1.0, 3.0]), np.array([1e-5, 1.0, 3.0])
        _piezo_ref.apply_fault(code, 1e-6, 2e-5, y1, 7e-6, sp)
        cpiezo.apply_fault(code, 1e-6, 2e-5, y2, 7e-6, sp)
        assert _same(y1, y2)
    for plant in (PiezoActuator(), PiezoActuator(second_mode=SecondMode()),
                  PiezoActuator(pi_truth=model)):
        pp = plant.params_array()
        n = int(pp[7])
        out = np.empty((n, 9))
        cpiezo.creep_decay_table(pp, 1e-4, 4, out)
        inv_tau = pp[8::3]
        want = np.array([[math.exp(-(q * (0.5 * 1e-4)) * float(it)) for q in range(9)]
                         for it in inv_tau])
        assert _same(out, want.reshape(n, 9))
        M, e = plant.period_matrices(TS)
        for _ in range(30):
            s = np.r_[rng.uniform(0, 2e-4), rng.normal(0, 1e-3), rng.uniform(0, 2e-4),
                      rng.normal(0, 1e-3), rng.uniform(0, 2e-4, n)]
            x_h, t = rng.uniform(0, 2e-4), rng.uniform(0, 0.6)
            assert (cpiezo.static_position_at(x_h, s, pp)
                    == _piezo_ref.static_position_at(x_h, s, pp))
            fq = rng.normal(0, 2, 3)
            s1, s2 = s.copy(), s.copy()
            cpiezo.advance_exact(M, e, s1, x_h, *fq)
            _piezo_ref.advance_exact(M, e, s2, x_h, *fq)
            assert _same(s1, s2)
            xs = list(rng.uniform(0, 2e-4, 7))
            s1, s2 = s.copy(), s.copy()
            cpiezo.rk4_period(t, TS / 3, 3, s1, np.array(xs), pp, tab)
            _piezo_ref.rk4_period(t, TS / 3, 3, s2, xs, pp, tab)
            assert _same(s1, s2)
        hv1, hv2 = plant.truth_state(0.0), plant.truth_state(0.0)
        v = 0.0
        for v_new in rng.uniform(-20, 120, 100):
            a = cpiezo.truth_advance(hv1, v, v_new, plant.bw_array(), plant.truth_packed())
            b = _piezo_ref.truth_advance(hv2, v, v_new, plant.bw_array(), plant.truth_packed())
            assert a == b and _same(hv1, hv2)
            v = v_new


def test_plant_api_runs_the_c_as_plain_python(model: Any) -> None:
    """The plant's Python functions (plants.piezo, piezo_exact, forces, sim.components,
    sim.faults) run the C; the kernels the test above does not cover against their
    formulas written out in plain Python."""
    rng = np.random.default_rng(13)
    tab = np.vstack([SwitchedForce(2.0, 0.01, 0.05, 0.01).table(),
                     ContactForce(1e-4, 1e5, 20.0).table()])
    f = SineForce(0.7, 13.0, 0.4, 0.1, 0.05, 0.9) + ContactForce(1e-4, 1e5, 20.0)
    for t, x, v in rng.uniform([-0.1, 0.0, -0.02], [1.2, 2e-4, 0.02], (200, 3)):
        want = _piezo_ref.force_eval(f.table(), t, x, v)
        assert _same(np.float64(f(t, x, v)), np.float64(want))  # Force.__call__
        assert _same(np.float64(force_eval(f.table(), t, x, v)), np.float64(want))
    for kind in (7.0, -1.0, math.nan):
        assert math.isnan(force_eval(np.array([[kind] + [0.0] * 7]), 0.0, 0.0, 0.0))
    p = DAC(bits=8).grid(-20.0, 120.0)
    for x in [*rng.uniform(-40, 140, 100), math.nan, math.inf, -math.inf]:
        assert _same(np.float64(quantize(x, p)), np.float64(_piezo_ref.quantize(x, p)))
    sp = Sensor().array()
    for code in range(5):
        y1, y2 = np.array([1e-5, 1.0, 3.0]), np.array([1e-5, 1.0, 3.0])
        apply_fault(code, 1e-6, 2e-5, y1, 7e-6, sp)
        _piezo_ref.apply_fault(code, 1e-6, 2e-5, y2, 7e-6, sp)
        assert _same(y1, y2)
    for plant in (PiezoActuator(), PiezoActuator(second_mode=SecondMode()),
                  PiezoActuator(pi_truth=model), PiezoActuator(creep=None)):
        pp = plant.params_array()
        n = plant.n_creep
        modes = pp[PZ_CREEP:].reshape(n, CREEP_MODE.size)
        c_k, w_k = modes[:, CREEP_MODE.index("c")], modes[:, CREEP_MODE.index("w")]
        ce = plant.creep_decay_table(TS, 4)
        assert _same(ce, creep_decay_table(pp, TS / 4, 4)) and ce.shape == (n, 9)
        M, e = plant.period_matrices(TS)
        for _ in range(30):
            s = np.r_[rng.uniform(0, 2e-4), rng.normal(0, 1e-3), rng.uniform(0, 2e-4),
                      rng.normal(0, 1e-3), rng.uniform(0, 2e-4, n)]
            t, x_h = rng.uniform(0, 0.06), rng.uniform(0, 2e-4)
            assert (static_position_at(x_h, s, pp) == plant.static_position(x_h, s)
                    == _piezo_ref.static_position_at(x_h, s, pp))
            d = np.full(5, 9.0)
            fx = piezo_rhs(t, s, x_h, pp, tab, d)
            want = _piezo_ref.mech(t, *s[:4], x_h, pp, tab)
            assert _same(d[:4], np.array(want)) and d[4] == 9.0  # only out[0:4] written
            assert _same(np.float64(fx), np.float64(_piezo_ref.force_eval(tab, t, s[0], s[1])))
            mech = piezo_mech(t, *s[:4], x_h, *pp[:PZ_CREEP - 1], tab)
            assert _same(np.array(mech), np.r_[d[:4], fx])
            xs = np.zeros(9)
            static_positions(x_h, s, pp, ce, xs)
            want_xs = [x_h] * 9
            for i in range(n):
                for q in range(9):
                    want_xs[q] += c_k[i] * (x_h + (s[PS_CREEP + i] - x_h) * ce[i, q]
                                            - w_k[i] * x_h)
            assert _same(xs, np.array(want_xs))
            s1, s2 = s.copy(), s.copy()
            rk4_period(t, TS / 4, 4, s1, xs, pp, tab)
            _piezo_ref.rk4_period(t, TS / 4, 4, s2, list(xs), pp, tab)
            assert _same(s1, s2)
            creep_advance(x_h, s1, ce)
            assert _same(s1[PS_CREEP:], x_h + (s2[PS_CREEP:] - x_h) * ce[:, -1])
            assert _same(s1[:PS_CREEP], s2[:PS_CREEP])
            fa, fb, fc = rng.normal(0, 2, 3)
            fq = force_quadratic(fa, fb, fc, TS)
            assert fq == (fa, (-3.0 * fa + 4.0 * fb - fc) / TS,
                          2.0 * (fa - 2.0 * fb + fc) / (TS * TS))
            s1, s2 = s.copy(), s.copy()
            advance_exact(M, e, s1, x_h, *fq)
            _piezo_ref.advance_exact(M, e, s2, x_h, *fq)
            assert _same(s1, s2)
            k2, c2, x1, v1, x2, v2 = rng.normal(0, 1, 6)
            assert mode2_force(k2, c2, x1, v1, x2, v2) == k2 * (x1 - x2) + c2 * (v1 - v2)
        hv1, hv2 = plant.truth_state(0.0), plant.truth_state(0.0)
        v = 0.0
        for v_new in rng.uniform(-20, 120, 50):
            a = truth_advance(hv1, v, v_new, plant.bw_array(), plant.truth_packed())
            b = _piezo_ref.truth_advance(hv2, v, v_new, plant.bw_array(), plant.truth_packed())
            assert a == b and _same(hv1, hv2)
            v = v_new
    # wrong sizes raise, never crash
    pp = PiezoActuator().params_array()
    M, e = PiezoActuator().period_matrices(TS)
    with pytest.raises(ValueError):
        advance_exact(M[:, :-1].copy(), e, np.zeros(11), 0.0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        rk4_period(0.0, 1e-4, 5, np.zeros(11), np.zeros(3), pp, tab)
    with pytest.raises(ValueError):
        piezo_rhs(0.0, np.zeros(2), 0.0, pp, tab, np.zeros(4))
    with pytest.raises(ValueError):
        truth_advance(np.zeros(1), 0.0, 1.0, PiezoActuator(pi_truth=model).bw_array(),
                      PiezoActuator(pi_truth=model).truth_packed())
    with pytest.raises((TypeError, ValueError)):
        force_eval(np.zeros(8), 0.0, 0.0, 0.0)
    with pytest.raises((TypeError, ValueError)):
        static_positions(0.0, np.zeros(11), pp, np.zeros((7, 9)), np.zeros(3))
