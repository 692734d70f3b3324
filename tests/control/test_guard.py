"""Measurement faults: one test per kind, the safe ramp, the slew limit (piezo SMC)."""

from __future__ import annotations

import numpy as np
import pytest

from piezodob.control.guard import FAULT_NAMES, STUCK, Guard
from piezodob.control.piezo_smc import PiezoSMC
from piezodob.errors import ParameterError
from piezodob.experiments.metrics import fault_metrics
from piezodob.hysteresis import BoucWenHysteresis, decreasing_triangle, fit_pi
from piezodob.plants import SwitchedForce
from piezodob.plants.piezo import PiezoActuator
from piezodob.sim import Constant, MultiSine, simulate
from piezodob.sim.faults import SensorFault

REF = MultiSine(150e-6, [120e-6], [3.0])
T0, RECOVERY_BOUND = 1.5, 0.3  # fault start [s]; stated recovery time after it ends [s]
#: after a ramp to a far safe voltage, the way back at the post-fault slew limit (1 V per
#: tick) and its 50 ms settle add up to 0.1 s more
RAMP_RECOVERY_BOUND = 0.4
#: a stuck sensor: the 20 ms detector needs 20 repeats (200 injected ticks give 181
#: detected ones); the model's implausibility test catches it sooner where the command
#: moves the stage by 20 um over four equal samples
STUCK_200 = (181, 197)


@pytest.fixture(scope="module")
def model():
    _, v = decreasing_triangle(-20.0, 120.0, 6, 2.0, 1e-3)
    return fit_pi(v, BoucWenHysteresis().apply(v), 10).model


def _run(model, fault: SensorFault, guard: Guard | None = None, duration: float = 3.0,
         mode: str = "mdob-smc", engine: str = "auto"):
    ctrl = PiezoSMC(model, mode=mode, guard=guard or Guard())
    return simulate(PiezoActuator(), ctrl, REF, duration, faults=[fault], engine=engine)


def _check(res, fault: SensorFault, expected: dict, bound: float = RECOVERY_BOUND) -> dict:
    """Fault metrics; ``expected`` counts, a ``(lo, hi)`` pair for a range."""
    m = fault_metrics(res, fault.t_start, fault.t_end, -20.0, 120.0)
    assert m["v_finite"] and m["v_within_limits"]
    assert np.all(np.isfinite(res.u))
    want = dict.fromkeys(FAULT_NAMES[1:], 0) | expected
    for key, value in want.items():
        if isinstance(value, tuple):
            assert value[0] <= m["counts"][key] <= value[1], (key, m["counts"][key])
        else:
            assert m["counts"][key] == value, (key, m["counts"][key])
    assert m["recovery_s"] is not None and m["recovery_s"] <= bound
    return m


@pytest.mark.parametrize("mode", ["smc", "dob-smc", "mdob-smc"])
def test_nan_burst(model, mode: str) -> None:
    f = SensorFault("nan", T0, T0 + 0.05)
    res = _run(model, f, mode=mode)
    assert int(np.sum(res.injected_faults == 1)) == 50
    _check(res, f, {"nan": 50})


def test_dropout_freezes_the_observer(model) -> None:
    f = SensorFault("dropout", T0, T0 + 0.05)
    res = _run(model, f)
    _check(res, f, {"dropout": 50})
    dh = res.signals["d_hat"]
    k0, k1 = 1500, 1550
    assert np.all(dh[k0 + 1 : k1] == dh[k0])  # held while blind


def test_stuck_sensor_is_detected_after_stuck_time(model) -> None:
    # the first stuck sample repeats the last one; the stuck_time = 20 ms detection
    # needs 20 repeats, so 200 injected ticks give 200 - 19 detected ones
    f = SensorFault("stuck", T0, T0 + 0.2)
    res = _run(model, f)
    _check(res, f, {"stuck": 181})


def test_spikes_are_rejected(model) -> None:
    f = SensorFault("spike", T0, T0 + 0.1, magnitude=30e-6, every=10)
    res = _run(model, f)
    _check(res, f, {"spike": 10})
    clean = _run(model, SensorFault("spike", T0, T0 + 0.1, magnitude=0.0))
    # a rejected spike barely moves the trajectory (the prediction replaces it)
    assert np.max(np.abs(res.x - clean.x)) < 0.2e-6


def test_out_of_range_samples(model) -> None:
    f = SensorFault("spike", T0, T0 + 0.03, magnitude=1e-3)  # beyond the ADC's rail
    res = _run(model, f)
    _check(res, f, {"range": 30})


def test_timeout_ramps_to_the_safe_voltage_then_recovers(model) -> None:
    g = Guard(timeout=0.05, v_safe=60.0, ramp_rate=400.0)
    f = SensorFault("nan", T0, T0 + 0.3)
    res = _run(model, f, guard=g)
    k_ramp = 1500 + 50
    dv = np.diff(res.v[k_ramp : 1800])
    dac_lsb = 140.0 / (2**16 - 1)
    assert np.all(np.abs(dv) <= 400.0 * 1e-3 + dac_lsb)  # ramp rate respected
    assert abs(res.v[k_ramp] - 60.0) > 10.0  # it started far from v_safe
    assert res.v[1799] == pytest.approx(60.0, abs=dac_lsb)  # and reached it
    m = _check(res, f, {"nan": 300})
    assert m["max_error_um_after"] > 10.0  # it really was left alone, then recovered


def test_slew_rate_limit(model) -> None:
    g = Guard(max_slew=2000.0)  # 2 V per tick
    res = simulate(PiezoActuator(), PiezoSMC(model, guard=g), Constant([200e-6]), 0.5)
    dac_lsb = 140.0 / (2**16 - 1)
    steps = np.abs(np.diff(np.concatenate([[0.0], res.v])))  # from 0 V at rest
    assert np.max(steps) <= 2.0 + dac_lsb
    assert np.all(steps[:5] == pytest.approx(2.0, abs=dac_lsb))  # it did bind


def test_saturating_force_recovers(model) -> None:
    force = SwitchedForce(25.0, 1.0, 2.0, rise_time=0.01)
    res = simulate(PiezoActuator(), PiezoSMC(model), Constant([300e-6]), 4.0, force=force)
    assert np.max(res.v) == 120.0
    m = fault_metrics(res, 1.0, 2.0, -20.0, 120.0)
    assert m["recovery_s"] <= RECOVERY_BOUND
    assert np.max(np.abs(res.signals["d_hat"][res.t > 2.5])) < 5.0  # no diverging estimate


def test_fault_handling_is_the_same_in_both_engines(model) -> None:
    f = SensorFault("stuck", 0.2, 0.35)
    a = _run(model, f, duration=0.6, engine="compiled")
    b = _run(model, f, duration=0.6, engine="python")
    np.testing.assert_array_equal(a.signals["fault"], b.signals["fault"])
    np.testing.assert_allclose(a.v, b.v, rtol=1e-12, atol=1e-9)


def test_without_guard_a_nan_poisons_the_observer(model) -> None:
    # what the guard prevents: one NaN sample makes the observer state NaN for good
    # (the clamp then hides it as a rail voltage)
    res = _run(model, SensorFault("nan", 0.1, 0.101), guard=Guard(enabled=False),
               duration=0.3)
    assert np.isnan(res.signals["d_hat"][-1])
    assert np.all(np.isfinite(_run(model, SensorFault("nan", 0.1, 0.101),
                                   duration=0.3).signals["d_hat"]))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"y_min": 1.0, "y_max": 0.0}, "y_min must be < y_max"),
     ({"spike_threshold": 0.0}, "spike_threshold must be > 0"),
     ({"max_slew": -1.0}, "max_slew must be >= 0"),
     ({"enabled": "yes"}, "enabled must be True or False"),
     ({"v_safe": float("nan")}, "v_safe must be finite"),
     ({"v_safe": float("inf")}, "v_safe must be finite"),
     ({"ramp_rate": 2000.0}, r"recovery_slew must be 0 \(off\) or >= ramp_rate = "
                             r"2000.0 V/s.*got 1000.0"),
     ({"ramp_rate": 100.0, "recovery_slew": 50.0}, r"recovery_slew .* >= ramp_rate = 100.0")],
)
def test_bad_guard_settings(kwargs: dict, match: str) -> None:
    with pytest.raises(ParameterError, match=match):
        Guard(**kwargs)


def test_a_ramp_within_the_recovery_slew_is_accepted() -> None:
    assert Guard(ramp_rate=1000.0).effective_ramp_rate == 1000.0
    assert Guard(ramp_rate=5000.0, recovery_slew=0.0).effective_ramp_rate == 5000.0
    assert Guard(recovery_slew=10.0, max_slew=10.0).effective_ramp_rate == 10.0
    # the default ramp is capped by the recovery limit as by max_slew
    assert Guard(recovery_slew=50.0).effective_ramp_rate == 50.0
    assert Guard(recovery_slew=50.0, max_slew=20.0).effective_ramp_rate == 20.0


@pytest.mark.parametrize("name", ["mdob-smc", "smc1", "pid-ff", "adrc-ff"])
@pytest.mark.parametrize("v_safe", [1e308, -21.0, 120.5])
def test_a_safe_voltage_beyond_the_amplifier_is_refused(model, name: str,
                                                         v_safe: float) -> None:
    # the default amplifier range is -20..120 V
    with pytest.raises(ParameterError, match="v_safe must lie within the amplifier range"):
        if name == "mdob-smc":
            PiezoSMC(model, mode=name, guard=Guard(v_safe=v_safe))
        else:
            _reduced(name, model, Guard(v_safe=v_safe))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"kind": "glitch"}, "fault kind must be one of"),
     ({"t_start": 2.0, "t_end": 1.0}, "t_end must be > t_start"),
     ({"every": 0}, "every must be >= 1")],
)
def test_bad_fault_events(kwargs: dict, match: str) -> None:
    args = {"kind": "nan", "t_start": 0.0, "t_end": 1.0} | kwargs
    with pytest.raises(ParameterError, match=match):
        SensorFault(**args)


@pytest.mark.parametrize("name", ["ff", "pid-ff", "adrc-ff"])
@pytest.mark.parametrize("kind", ["nan", "dropout"])
def test_baselines_never_output_nan(model, name: str, kind: str) -> None:
    from piezodob.experiments.registry import build_controller

    ctrl = build_controller(name, model)
    f = SensorFault(kind, T0, T0 + 0.05)
    res = simulate(PiezoActuator(), ctrl, REF, 3.0, faults=[f])
    m = fault_metrics(res, f.t_start, f.t_end, -20.0, 120.0)
    assert m["v_finite"] and m["v_within_limits"]
    assert m["recovery_s"] is not None and m["recovery_s"] <= RECOVERY_BOUND


def _reduced(name: str, model, guard: Guard):
    from piezodob.control import ADRC1Feedforward, ADRCFeedforward, PIDFeedforward, PiezoSMC1

    if name == "pid-ff":
        return PIDFeedforward.for_bandwidth(model, guard=guard)
    if name == "adrc1-ff":
        return ADRC1Feedforward(model, guard=guard)
    if name == "adrc-ff":
        return ADRCFeedforward(model, guard=guard)
    return PiezoSMC1(model, mode=name, guard=guard)


@pytest.mark.parametrize("name", ["pid-ff", "adrc-ff", "adrc1-ff", "smc1", "dob-smc1",
                                  "mdob-smc1"])
@pytest.mark.parametrize(("fault", "expected"), [
    (SensorFault("nan", T0, T0 + 0.05), {"nan": 50}),
    (SensorFault("dropout", T0, T0 + 0.05), {"dropout": 50}),
    (SensorFault("stuck", T0, T0 + 0.2), {"stuck": STUCK_200}),
    (SensorFault("spike", T0, T0 + 0.1, magnitude=30e-6, every=10), {"spike": 10}),
])
def test_guarded_designs_handle_every_fault(model, name: str, fault, expected) -> None:
    # the ESO controllers and the first-order SMCs have the same supervision as PiezoSMC
    res = simulate(PiezoActuator(), _reduced(name, model, Guard()), REF, 3.0, faults=[fault])
    _check(res, fault, expected)
    if fault.kind in ("nan", "dropout") and name == "pid-ff":
        i = res.signals["integral"]
        assert np.all(i[1500:1550] == i[1499])  # the integral is frozen
    elif fault.kind in ("nan", "dropout") and name != "smc1":
        dh = res.signals["d_hat"]
        assert np.all(dh[1501:1550] == dh[1500])  # the disturbance estimate is frozen


@pytest.mark.parametrize("name", ["pid-ff", "adrc1-ff", "mdob-smc1"])
def test_guarded_designs_ramp_to_the_safe_voltage_then_recover(model, name: str) -> None:
    g = Guard(timeout=0.05, v_safe=60.0, ramp_rate=400.0)
    f = SensorFault("nan", T0, T0 + 0.3)
    res = simulate(PiezoActuator(), _reduced(name, model, g), REF, 3.0, faults=[f])
    dac_lsb = 140.0 / (2**16 - 1)
    assert np.all(np.abs(np.diff(res.v[1550:1800])) <= 400.0 * 1e-3 + dac_lsb)
    assert res.v[1799] == pytest.approx(60.0, abs=dac_lsb)
    m = _check(res, f, {"nan": 300}, RAMP_RECOVERY_BOUND)
    assert m["max_error_um_after"] > 10.0


@pytest.fixture(scope="module")
def guard_parts(tmp_path_factory):
    """The C guard's parts (pzd_guard.h: guard_sample, guard_model) as the engine
    inlines them, compiled with the engine's flags into a small library (ctypes)."""
    import ctypes
    import shutil
    import subprocess

    from piezodob._c import include_dir

    cc = shutil.which("gcc") or shutil.which("cc") or shutil.which("clang")
    if cc is None:
        pytest.skip("no C compiler on PATH")
    d = tmp_path_factory.mktemp("guard_parts")
    (d / "parts.c").write_text(
        '#include "pzd_guard.h"\n'
        "int sample(const double *q, double *g, double y, double valid, double ref_speed,\n"
        "           double Ts);\n"
        "void model(double *g, double x);\n"
        "int sample(const double *q, double *g, double y, double valid, double ref_speed,\n"
        "           double Ts) { return pzd_guard_sample(q, 0, g, 0, y, valid, ref_speed, Ts); }\n"
        "void model(double *g, double x) { pzd_guard_model(g, 0, x); }\n", encoding="utf-8")
    subprocess.run([cc, "-std=c99", "-O2", "-ffp-contract=off", "-fno-math-errno", "-fPIC",
                    "-shared", f"-I{include_dir()}", str(d / "parts.c"), "-o",
                    str(d / "parts.so"), "-lm"], check=True, capture_output=True)
    lib = ctypes.CDLL(str(d / "parts.so"))
    ptr = ctypes.POINTER(ctypes.c_double)
    lib.sample.argtypes = [ptr, ptr] + [ctypes.c_double] * 4
    lib.sample.restype = ctypes.c_int
    lib.model.argtypes = [ptr, ctypes.c_double]
    lib.model.restype = None
    return lib, ptr


def _model_test(parts, x_model: np.ndarray, guard: Guard | None = None) -> np.ndarray:
    """The guard's codes for a constant valid sample while the model of the applied
    voltages is at ``x_model[k]`` after tick ``k`` (the guard's parts alone)."""
    from piezodob.control.guard import GUARD_PARAMS, GUARD_STATE, guard_start

    lib, ptr = parts
    q = np.ascontiguousarray((guard or Guard()).array(1e-3), dtype=np.float64)
    assert q.size == GUARD_PARAMS.size
    g = np.zeros(GUARD_STATE.size)
    guard_start(g, 0)
    g[GUARD_STATE.index("x_model")] = 100e-6  # the stage at rest at the sample's value
    qp, gp = q.ctypes.data_as(ptr), g.ctypes.data_as(ptr)
    codes = np.empty(x_model.size, dtype=np.int64)
    for k, x in enumerate(x_model):
        codes[k] = lib.sample(qp, gp, 100e-6, 1.0, 0.0, 1e-3)
        lib.model(gp, float(x))
    return codes


def test_a_command_chattering_at_rest_is_not_a_stuck_sensor(guard_parts) -> None:
    # a law chattering by +-3 um of H(v) around rest while the quantized sample repeats
    # (2 s: 12 mm of path, no net motion): the implausibility test judges the net
    # displacement, so no stuck fault (the path summed gave one after 4 ticks)
    x = 100e-6 + 3e-6 * (-1.0) ** np.arange(2000)
    codes = _model_test(guard_parts, x, Guard(stuck_time=10.0))
    assert not (codes == STUCK).any()


def test_a_feedback_running_away_on_a_stuck_sample_is_caught(guard_parts) -> None:
    # the model moving 6 um per tick one way: at tick 4 (repeat 4) it has moved 24 um
    # net since the run began (18 um at tick 3), and stays caught
    codes = _model_test(guard_parts, 100e-6 + 6e-6 * np.arange(1, 41),
                        Guard(stuck_time=10.0))
    assert (codes[:4] == 0).all() and (codes[4:] == STUCK).all()
    # with the test off only the 20 ms stuck-time test would catch it, and not at rest
    assert not (_model_test(guard_parts, 100e-6 + 6e-6 * np.arange(1, 41),
                            Guard(stuck_time=10.0, plausible_travel=0.0)) == STUCK).any()


def test_a_stuck_run_stays_stuck_until_the_value_changes(guard_parts) -> None:
    """Once the run of equal samples is called stuck (the model ran away 24 um), it
    stays stuck even when the model comes back to the frozen value (a law holding the
    stage near it while blind) and across a dropout; the first new value clears it."""
    from piezodob.control.guard import GUARD_PARAMS, GUARD_STATE, guard_start

    lib, ptr = guard_parts
    q = np.ascontiguousarray(Guard(stuck_time=10.0).array(1e-3), dtype=np.float64)
    assert q.size == GUARD_PARAMS.size
    g = np.zeros(GUARD_STATE.size)
    guard_start(g, 0)
    g[GUARD_STATE.index("x_model")] = 100e-6
    qp, gp = q.ctypes.data_as(ptr), g.ctypes.data_as(ptr)

    def tick(y: float, x_model: float, valid: float = 1.0) -> int:
        code = int(lib.sample(qp, gp, y, valid, 0.0, 1e-3))
        lib.model(gp, x_model)
        return code

    codes = [tick(100e-6, 100e-6 + 6e-6 * k) for k in range(1, 6)]
    assert codes[-1] == STUCK
    # the model back at the frozen value: the implausibility test alone would release
    assert [tick(100e-6, 100e-6) for _ in range(5)] == [STUCK] * 5
    assert tick(np.nan, 100e-6, valid=0.0) != 0  # a dropout: a fault of its own
    assert tick(100e-6, 100e-6) == STUCK  # the same frozen value after it: still stuck
    assert tick(101e-6, 101e-6) == 0  # a new value: valid again
    assert g[GUARD_STATE.index("stuck")] == 0.0


def test_one_reference_rule_for_every_kernel() -> None:
    # the rule of fault 7 is one function (pzd_ref_finite: the tick's column of the
    # reference and its two derivatives), used by every law of the C engine
    import re
    from pathlib import Path

    from piezodob._c import _control, include_dir
    from piezodob.control.guard import REFERENCE
    from piezodob.experiments.registry import CONTROLLERS, build_controller, probe_model

    model = probe_model()
    for name in CONTROLLERS:
        ctrl = build_controller(name, model)
        fault = list(ctrl.signal_names).index("fault")

        def code(ref: np.ndarray, ctrl=ctrl, fault=fault) -> int:
            s, u, sig = ctrl.initial_state(), np.zeros(1), np.zeros(len(ctrl.signal_names))
            _control.step(int(ctrl.kind), ctrl.params(), s, 0, np.array([60e-6, 1.0, 0.0]),
                          ref, np.full(3, np.nan), u, sig)
            return int(sig[fault])

        ref = np.zeros((3, 2))
        ref[0] = 60e-6
        assert code(ref) != REFERENCE, name
        for i in range(3):
            for bad in (np.nan, np.inf, -np.inf):
                r = ref.copy()
                r[i, 0] = bad
                assert code(r) == REFERENCE, (name, i, bad)
        r = ref.copy()
        r[:, 1] = np.nan  # only the tick's column counts
        assert code(r) != REFERENCE, name
    for law in ("ff", "pid", "adrc", "smc"):  # the laws of the registry's controllers
        src = (Path(include_dir()) / f"pzd_law_{law}.h").read_text(encoding="utf-8")
        assert "pzd_ref_finite(r0, r1, r2)" in src, law
        assert not re.search(r"isfinite\(r[0-2]\)", src), law
