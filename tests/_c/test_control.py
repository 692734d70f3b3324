"""The C controllers (piezodob._c._control, pzd_control.h).

The control laws themselves are checked by the recorded golden sequences (here without
a compiler, and in tests/export with the exported C) and by the behaviour tests of
tests/control.  Here: the binding ``_control.step`` equals each controller's Python
``step`` bit for bit (the same C through two paths: every registry controller, the open
loop, the linear feedback and the estimator / delay / oracle variants, over a few
thousand ticks of noisy samples with dropouts, NaNs, spikes, a stuck stretch,
out-of-range samples, saturation, reference faults (7) and a NaN gain (command faults,
6), the guard's fault codes observed); the compensator functions against the
compensator's formula in plain Python (tests/_c/_refs.py); then the binding's argument
errors."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from piezodob._c import _control
from piezodob.control import (
    LevantDifferentiator,
    LinearFeedback,
    ModelObserver,
    OpenLoop,
    OracleVelocity,
    PiezoSMC,
)
from piezodob.control.compensator import HysteresisCompensator
from piezodob.control.guard import Guard
from piezodob.experiments.registry import CONTROLLERS, build_controller, probe_model

from . import _refs

N = 2500


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    """Bit for bit (a NaN equals a NaN, +0 differs from -0)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.shape != b.shape:
        return False
    na, nb = np.isnan(a), np.isnan(b)
    return bool(np.array_equal(na, nb)
                and np.array_equal(a[~na].view(np.int64), b[~nb].view(np.int64)))


def _stimuli(seed: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = np.arange(N) * 1e-3
    ref = np.stack([60e-6 + 50e-6 * np.sin(2 * np.pi * 3 * t),
                    50e-6 * 2 * np.pi * 3 * np.cos(2 * np.pi * 3 * t),
                    -50e-6 * (2 * np.pi * 3) ** 2 * np.sin(2 * np.pi * 3 * t)], axis=1)
    y = ref[:, 0] - 1e-6 + rng.normal(0.0, 2e-8, N)
    y = np.round(y / 6.7e-9) * 6.7e-9  # quantized: repeats happen
    valid = np.ones(N)
    y[300:340] = np.nan  # NaN burst
    valid[500:530] = 0.0  # dropout
    y[700:1000:37] += 40e-6  # spikes
    y[1100:1250] = y[1100]  # stuck
    y[1300:1305] = 500e-6  # out of range
    y[1400:1600] -= 150e-6  # a large error: saturation
    y[1650:1900] = np.nan  # a long blind stretch: timeout, ramp to safety
    ref[2000:2004, 0] = np.nan  # reference faults
    ref[2010, 1] = np.inf
    ref[2020, 2] = -np.inf
    y[2100] = np.inf
    ref[2200:2300, 0] += 200e-6  # beyond the range: saturation
    return y, valid, ref, rng.normal(0.0, 1e-3, (N, 3))


def _gain_slot(ctrl) -> int | None:
    from piezodob.control.adrc import ADRC_PARAMS
    from piezodob.control.basic import IFF_PARAMS
    from piezodob.control.pid import PID_PARAMS
    from piezodob.control.piezo_smc import SMC_PARAMS

    kind = int(ctrl.kind)
    if kind == 3:  # the first-order modes use q1, not eta1
        first = ctrl.params()[SMC_PARAMS.index("mode")] >= 3
        return SMC_PARAMS.index("q1" if first else "eta1")
    return {2: IFF_PARAMS.index("kp"), 4: PID_PARAMS.index("kp"),
            5: ADRC_PARAMS.index("K_x")}.get(kind)


def _run(step, kind: int, p: np.ndarray, s0: np.ndarray, n_sig: int, y, valid, ref, oracle,
         nan_gain: tuple[int, int] | None = None, n_coords: int = 1):
    s = np.array(s0, dtype=np.float64)
    u, sig = np.zeros(n_coords), np.zeros(n_sig)
    us, sigs = np.zeros((N, n_coords)), np.zeros((N, n_sig))
    states = np.zeros((N, s.size))
    p_bad = p.copy()
    slot = None
    if nan_gain is not None:
        slot = nan_gain[2] if len(nan_gain) > 2 else None
        if slot is not None:
            p_bad[slot] = np.nan
    for k in range(N):
        pk = p_bad if (nan_gain is not None and slot is not None
                       and nan_gain[0] <= k < nan_gain[1]) else p
        yk = np.array([y[k], valid[k], 0.0]) if n_coords == 1 else y[k] + np.zeros(n_coords)
        rk = ref[k].reshape(3, 1).copy() if n_coords == 1 else np.repeat(
            ref[k].reshape(3, 1), n_coords, axis=1)
        step(kind, pk, s, k, yk, rk, oracle[k].copy(), u, sig)
        us[k], sigs[k], states[k] = u, sig, s
    return us, sigs, states


def _cases() -> dict[str, object]:
    model = probe_model()
    cases: dict[str, object] = {name: build_controller(name, model) for name in CONTROLLERS}
    for name in ("pid-ff", "mdob-smc", "adrc-ff", "adrc1-ff", "mdob-smc1", "ff", "smc"):
        cases[f"{name}-delay1"] = build_controller(name, model, delay=1)
    for mode in ("smc", "dob-smc", "mdob-smc"):
        cases[f"{mode}-oracle"] = PiezoSMC(model, mode=mode, velocity=OracleVelocity())
        cases[f"{mode}-levant"] = PiezoSMC(model, mode=mode, velocity=LevantDifferentiator(1.0))
        cases[f"{mode}-observer"] = PiezoSMC(model, mode=mode, velocity=ModelObserver(600.0))
    cases["dob-smc-slew"] = PiezoSMC(model, mode="dob-smc",
                                     guard=Guard(max_slew=2000.0, plausible_travel=0.0))
    cases["dob-smc-noguard"] = PiezoSMC(model, mode="dob-smc", guard=Guard(enabled=False))
    cases["dob-smc-late"] = build_controller("dob-smc", model, observer_on=0.5)
    cases["pid-ff-noaw"] = dataclasses.replace(cases["pid-ff"], anti_windup=False)
    cases["open-loop"] = OpenLoop(np.linspace(-5.0, 80.0, N // 2))
    cases["linear-feedback"] = LinearFeedback(kp=2.0, ki=30.0, u0=1.0, g_ff=0.5)
    return cases


CASES = _cases()


def _method_step(ctrl):
    """The controller's Python ``step`` in ``_control.step``'s signature: the parameters
    passed are checked to be the controller's own (the NaN gain is then a copy of it)."""
    def step(kind, p, s, k, y, ref, oracle, u, sig):
        assert kind == int(ctrl.kind)
        if not _same(p, ctrl.params()):
            return _control.step(kind, p, s, k, y, ref, oracle, u, sig)
        ctrl.step(s, k, y, ref, oracle, u, sig)
        return None
    return step


@pytest.mark.parametrize("name", list(CASES))
def test_c_step_equals_the_python_step_bit_for_bit(name: str) -> None:
    ctrl = CASES[name]
    kind, p, s0 = int(ctrl.kind), ctrl.params(), ctrl.initial_state()
    n_sig = len(ctrl.signal_names)
    y, valid, ref, oracle = _stimuli()
    slot = _gain_slot(ctrl)
    nan_gain = (2400, 2430, slot) if slot is not None else None
    a = _run(_method_step(ctrl), kind, p, s0, n_sig, y, valid, ref, oracle, nan_gain)
    b = _run(_control.step, kind, p, s0, n_sig, y, valid, ref, oracle, nan_gain)
    for what, x_n, x_c in zip(("u", "sig", "state"), a, b, strict=True):
        differ = ~((x_n == x_c) | (np.isnan(x_n) & np.isnan(x_c)))
        assert _same(x_n, x_c), (name, what, np.argwhere(differ)[:3])
    if kind in (3, 4, 5) and "noguard" not in name:  # the guard's faults and the clamps
        fault = b[1][:, list(ctrl.signal_names).index("fault")].astype(int)
        assert {1, 2, 4, 5, 6, 7} <= set(fault), (name, sorted(set(fault)))
        assert np.isfinite(b[0]).all()


def test_linear_feedback_of_several_coordinates() -> None:
    ctrl = LinearFeedback(kp=1.5, ki=10.0, n_coords=3)
    y, _, ref, oracle = _stimuli(2)
    y = np.nan_to_num(y)
    ref = np.nan_to_num(ref, posinf=0.0, neginf=0.0)
    args = (int(ctrl.kind), ctrl.params(), ctrl.initial_state(), 3, y, np.ones(N), ref,
            oracle)
    a = _run(_method_step(ctrl), *args, n_coords=3)
    b = _run(_control.step, *args, n_coords=3)
    for x_n, x_c in zip(a, b, strict=True):
        assert _same(x_n, x_c)


def test_a_bare_sample_and_a_short_oracle_are_valid_and_unknown() -> None:
    # a bare [value] is a valid sample with no applied value, a short oracle NaN
    ctrl = CASES["pid-ff"]
    p, s_n, s_c = ctrl.params(), ctrl.initial_state(), ctrl.initial_state()
    u_n, u_c, g_n, g_c = np.zeros(1), np.zeros(1), np.zeros(6), np.zeros(6)
    ref = np.array([[50e-6], [0.0], [0.0]])
    for k in range(50):
        y = np.array([49e-6 + 1e-8 * k])
        _control.step(4, p, s_n, k, np.array([y[0], 1.0, np.nan]), ref, np.full(3, np.nan),
                      u_n, g_n)
        _control.step(4, p, s_c, k, y, ref, np.zeros(0), u_c, g_c)
        assert _same(u_n, u_c) and _same(g_n, g_c) and _same(s_n, s_c)


def test_the_compensator_functions_equal_the_formula() -> None:
    # v = H^-1(x) through Kuhnen's state map of the forward memory, the clamp, then the
    # forward memory advanced with v: the plain-Python formula, bit for bit
    comp = HysteresisCompensator(probe_model())
    rng = np.random.default_rng(5)
    s_n, s_c = comp.initial_state(), comp.initial_state()
    p = comp._p
    sats = set()
    for x in rng.uniform(-30e-6, 500e-6, 150):
        x = float(x)
        assert _same(_refs.inverse_voltage(x, p, 0, s_n, 0), _control.inverse_voltage(x, p, 0,
                                                                                   s_c, 0))
        ref = _refs.compensate(x, p, 0, s_n, 0)
        assert _same(np.array(ref, dtype=float),
                     np.array(_control.compensate(x, p, 0, s_c, 0), dtype=float))
        sats.add(ref[2])
        v = float(rng.uniform(-20.0, 120.0))
        assert _same(_refs.apply_voltage(v, p, 0, s_n, 0), _control.apply_voltage(v, p, 0, s_c, 0))
        assert _same(s_n, s_c)
    assert sats == {-1, 0, 1}


def _golden():
    from tests.export import test_cexport as cx

    return cx


@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_the_c_step_reproduces_the_golden_sequences(name: str) -> None:
    """Each registry controller on its recorded golden (tests/export/golden: inputs,
    parameters, initial state, outputs) within that file's tolerance logic
    (tests/export/test_cexport.py: golden_tolerance), no compiler needed."""
    cx = _golden()
    g = cx._read_golden(name)
    ctrl = build_controller(name, probe_model())
    assert int(ctrl.kind) == g["kind"]
    u = cx._kernel_outputs(g["kind"], g["params"], g["initial_state"], g["y"], g["valid"],
                           g["ref"])
    tol = cx.golden_tolerance(g["kind"], g["params"], g["initial_state"], g["y"], g["valid"],
                              g["ref"], g["u"])
    assert float(np.max(np.abs(u - g["u"]))) <= tol, (name, tol)


def _args(name: str = "pid-ff"):
    ctrl = CASES[name]
    return [int(ctrl.kind), ctrl.params(), ctrl.initial_state(), 0,
            np.array([1e-6, 1.0, 0.0]), np.zeros((3, 1)), np.zeros(3), np.zeros(1),
            np.zeros(len(ctrl.signal_names))]


@pytest.mark.parametrize("i, bad, exc, match", [
    (0, 99, ValueError, "not a built-in controller kind"),
    (0, 1.5, TypeError, "kind must be an int"),
    (3, -1, ValueError, "k must be >= 0"),
    (3, True, TypeError, "k must be an int"),
    (1, np.zeros(3), ValueError, "shorter than the controller"),
    (1, np.zeros(40, dtype=np.float32), TypeError, "p must be an array of float64"),
    (2, np.zeros(5), ValueError, "state is too short|shorter"),
    (4, np.zeros(0), ValueError, "y must have"),
    (4, np.zeros((3, 1)), ValueError, "y must have 1 dimension"),
    (5, np.zeros((2, 1)), ValueError, "ref must have at least 3 rows"),
    (5, np.zeros((3, 0)), ValueError, "ref must have"),
    (5, np.zeros((3, 4))[:, ::2], TypeError, "ref must be a C-contiguous"),
    (7, np.zeros(0), ValueError, "u_out must have"),
    (8, np.zeros(2), ValueError, "too few signals"),
    (2, "nope", TypeError, "s must be a C-contiguous"),
])
def test_bad_arguments_raise(i: int, bad, exc, match: str) -> None:
    args = _args()
    args[i] = bad
    with pytest.raises(exc, match=match):
        _control.step(*args)


def test_read_only_outputs_and_arity_raise() -> None:
    args = _args()
    ro = np.zeros(1)
    ro.setflags(write=False)
    args[7] = ro
    with pytest.raises(TypeError, match="u_out must be a C-contiguous, writable"):
        _control.step(*args)
    with pytest.raises(TypeError, match="takes 9 arguments"):
        _control.step(*args[:8])


def test_offsets_stored_in_the_parameters_are_checked() -> None:
    from piezodob.control.pid import PID_PARAMS

    args = _args()
    cb = PID_PARAMS.index("cb")
    for field, value, match in (("i_fwd", 1e9, "forward chain"), ("i_inv", -1.0, "inverse"),
                                ("i_w", 0.5, "weights"), ("n_ops", 1e6, "number of plays"),
                                ("n_ops", np.nan, "number of plays")):
        p = args[1].copy()
        p[cb + ["v_min", "v_max", "n_ops", "shift", "i_fwd", "i_inv", "i_w"].index(field)] = value
        with pytest.raises(ValueError, match=match):
            _control.step(4, p, *args[2:])
    p = args[1].copy()
    i_fwd = int(p[cb + 4])
    p[i_fwd + 3] = 1e4  # the forward chain claims more plays than it holds
    with pytest.raises(ValueError, match="forward chain"):
        _control.step(4, p, *args[2:])
    smc = _args("dob-smc")
    from piezodob.control.piezo_smc import SMC_PARAMS

    for field, value, match in (("mode", 7.0, "mode"), ("vel_kind", 4.0, "velocity"),
                                ("k_on", np.nan, "switch-on"), ("k_on", -1.0, "switch-on")):
        p = smc[1].copy()
        p[SMC_PARAMS.index(field)] = value
        with pytest.raises(ValueError, match=match):
            _control.step(3, p, *smc[2:])
    assert _control.check(3, smc[1], smc[2].size, 5) is None
    assert "signals" in _control.check(3, smc[1], smc[2].size, 4)
    with pytest.raises(ValueError, match="open loop has no command"):
        _control.step(0, np.zeros(0), np.zeros(0), 0, np.zeros(3), np.zeros((3, 1)),
                      np.zeros(3), np.zeros(1), np.zeros(0))


def test_compensator_arguments_are_checked() -> None:
    comp = HysteresisCompensator(probe_model())
    s = comp.initial_state()
    with pytest.raises(ValueError, match="state is too short"):
        _control.inverse_voltage(1e-6, comp._p, 0, s[:3].copy(), 0)
    with pytest.raises(ValueError, match="compensator block"):
        _control.apply_voltage(1.0, comp._p, comp._p.size, s, 0)
    with pytest.raises(TypeError, match="x must be a float"):
        _control.compensate("a", comp._p, 0, s, 0)
    with pytest.raises(ValueError, match="s0 must be >= 0"):
        _control.compensate(1e-6, comp._p, 0, s, -1)


@pytest.mark.parametrize("name", ["pid-ff", "dob-smc", "adrc1-ff", "ff", "open-loop",
                                  "linear-feedback"])
def test_the_python_step_runs_the_c_step_with_any_strides(name: str) -> None:
    """``controller.step`` equals ``_control.step``, on C-contiguous arrays and on
    strided views (copied through)."""
    ctrl = CASES[name]
    kind, p = int(ctrl.kind), ctrl.params()
    n_sig = len(ctrl.signal_names)
    y, valid, ref, oracle = _stimuli(3)
    s_n, s_c = ctrl.initial_state(), ctrl.initial_state()
    wide = np.zeros((s_c.size, 2))
    wide[:, 0] = s_c
    s_strided = wide[:, 0]
    u_n, g_n = np.zeros(1), np.zeros(n_sig)
    u_c, g_c = np.zeros((1, 2))[:, 0], np.zeros((max(n_sig, 1), 2))[:n_sig, 0]
    for k in range(600):
        yk = np.array([y[k], valid[k], 0.0])
        rk = np.repeat(ref[k].reshape(3, 1), 2, axis=1)[:, :1]  # a strided column
        _control.step(kind, p, s_n, k, yk, rk.copy(), oracle[k], u_n, g_n)
        target = s_strided if k % 2 else s_c
        if k % 2:
            s_strided[:] = s_c
        ctrl.step(target, k, yk, rk, oracle[k], u_c, g_c)
        if k % 2:
            s_c[:] = s_strided
        assert _same(u_n, u_c) and _same(g_n, g_c) and _same(s_n, s_c), (name, k)
