"""The exported C left unattended (issue 23): the generated C in closed loop against the
simulated plant (:mod:`piezodob.export.sil`), double and float, with a stuck sensor, a
dropout, a NaN gain set at run time and a tick counter started near its wrap; the
single-precision build, the real-time harness, and the export's refusals.

The voltage bound of the fault runs: the amplifier range always, and after the start
(0.1 s: the law's first ticks may saturate while the stage is far from the reference)
neither rail (no stuck or blind loop runs the stage into a rail).  The jump bound:
:data:`JUMP` per tick: what the post-fault slew limit allows (1 V per tick at 1 kHz), or
the law's own steps in the first ticks of a fault, before the guard rejects the samples
(up to 2.1 V: ``mdob-smc`` with its observer still off, on the faster reference).
"""

from __future__ import annotations

import dataclasses
import json
import platform
import shutil
import subprocess
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest

from piezodob._c import _control
from piezodob.cli import main
from piezodob.control.base import KIND_PYTHON
from piezodob.control.guard import COMMAND, REFERENCE, STUCK
from piezodob.experiments.registry import build_controller, probe_model
from piezodob.export import c_sources
from piezodob.export.sil import STRICT_FLAGS, CController, c_compiler, compile_shared
from piezodob.plants import PiezoActuator
from piezodob.sim import MultiSine, SensorFault, simulate

CC = c_compiler()
pytestmark = pytest.mark.skipif(CC is None, reason="no C compiler (cc, gcc, clang) on PATH")
REF = MultiSine(60e-6, [40e-6], [3.0])
FAST = MultiSine(100e-6, [50e-6], [2 * np.pi * 2.0])  # 0.6 mm/s: a stuck sample hurts
#: one controller per exported kernel (the first-order sliding mode a mode of its own)
NAMES = ("pid-ff", "mdob-smc", "dob-smc1", "adrc-ff")
V_MIN, V_MAX = -20.0, 120.0
JUMP = 2.5  # V per tick (module docstring)
RAIL_MARGIN = 5.0  # V: how close to a rail the voltage may come after the start


def _write(d: Path, files: dict[str, str]) -> None:
    for fname, text in files.items():
        (d / fname).parent.mkdir(parents=True, exist_ok=True)
        (d / fname).write_text(text)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """Each controller's export, compiled once per precision: name -> (ctrl, dir, libs)."""
    out = {}
    for name in NAMES:
        ctrl = build_controller(name, probe_model(), observer_on=0.5)
        d = tmp_path_factory.mktemp(name)
        _write(d, c_sources(ctrl, name))
        libs = {real: compile_shared(d, d / f"lib_{real}.so", real=real)
                for real in ("double", "float")}
        out[name] = (ctrl, d, libs)
    return out


def _c(built, name: str, real: str, start_tick: int = 0,
       start_k0: int | None = None) -> CController:
    ctrl, _, libs = built[name]
    return CController(libs[real], ctrl.params().size, ctrl.initial_state().size,
                       ctrl.signal_names, ctrl.Ts, real=real, start_tick=start_tick,
                       start_k0=start_k0)


def _check_safe(res, t_fault: float) -> tuple[float, float]:
    """The voltage bounds of the module docstring; returns (max |v| after the start, max
    jump per tick from the fault on)."""
    v, t = res.v, res.t
    assert np.isfinite(v).all()
    assert V_MIN <= v.min() and v.max() <= V_MAX
    late = t >= 0.1
    assert V_MIN + RAIL_MARGIN < v[late].min() and v[late].max() < V_MAX - RAIL_MARGIN
    jumps = np.abs(np.diff(v))[t[1:] >= t_fault]
    assert jumps.max() <= JUMP
    return float(np.abs(v[late]).max()), float(jumps.max())


@pytest.mark.parametrize("real", ["double", "float"])
@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize(("kind", "ref"), [("stuck", REF), ("dropout", REF), ("stuck", FAST)],
                         ids=["stuck", "dropout-300ms", "stuck-fast"])
def test_a_stuck_sensor_or_a_dropout_never_reaches_a_rail(built, name, real, kind,
                                                           ref) -> None:
    c = _c(built, name, real)
    res = simulate(PiezoActuator(), c, ref, 1.2, faults=[SensorFault(kind, 0.3, 0.6)])
    _check_safe(res, 0.3)
    codes = res.signals["fault"].astype(int)
    assert (codes[300:600] != 0).sum() >= 270  # the guard saw it within 30 ms
    if kind == "stuck":
        first = int(np.argmax(codes[300:] == STUCK))
        if ref is FAST and name != "mdob-smc":
            # the model's implausibility test, long before the 20 ms one: it is what keeps
            # these off the rail (next test); mdob-smc's law (its observer still off)
            # moves H(v) by less than 20 um before the 20 ms test
            assert first <= 8
        else:  # the 20 ms test at the latest: the 20th equal sample (repeat 19)
            assert first <= 19


def _guard_slot(name: str, field: str) -> int:
    from piezodob.control.adrc import ADRC_PARAMS
    from piezodob.control.guard import GUARD_PARAMS
    from piezodob.control.pid import PID_PARAMS
    from piezodob.control.piezo_smc import SMC_PARAMS

    layout = PID_PARAMS if name == "pid-ff" else ADRC_PARAMS if name.startswith(
        "adrc") else SMC_PARAMS
    return layout.index("guard") + GUARD_PARAMS.index(field)


@pytest.mark.parametrize("name", ["pid-ff", "adrc-ff"])
def test_without_the_model_test_a_stuck_sensor_drives_the_stage_to_a_rail(built,
                                                                          name) -> None:
    # the same fast stuck run as above with plausible_travel = 0: the 20 ms test alone
    # is too late, the voltage reaches the lower rail (what the model's test prevents)
    c = _c(built, name, "double")
    c.set_param(_guard_slot(name, "plausible"), 0.0)
    res = simulate(PiezoActuator(), c, FAST, 1.2, faults=[SensorFault("stuck", 0.3, 0.6)])
    assert res.v[res.t >= 0.1].min() < V_MIN + RAIL_MARGIN
    codes = res.signals["fault"].astype(int)
    assert int(np.argmax(codes[300:] == STUCK)) == 19


class _GainToNaN:
    """A C controller whose parameter slot ``index`` becomes NaN at tick ``at``."""

    kind: ClassVar[int] = KIND_PYTHON
    uses_oracle: ClassVar[bool] = False

    def __init__(self, c: CController, index: int, at: int) -> None:
        self.c, self.index, self.at = c, index, at
        self.signal_names, self.Ts = c.signal_names, c.Ts

    def params(self) -> np.ndarray:
        return np.zeros(0)

    def initial_state(self) -> np.ndarray:
        return self.c.initial_state()

    def step(self, state, k, y, ref, oracle, u_out, sig) -> None:
        if k == self.at:
            self.c.set_param(self.index, np.nan)
        self.c.step(state, k, y, ref, oracle, u_out, sig)


def _gain_slot(name: str) -> int:
    from piezodob.control.adrc import ADRC_PARAMS
    from piezodob.control.basic import IFF_PARAMS
    from piezodob.control.pid import PID_PARAMS
    from piezodob.control.piezo_smc import SMC_PARAMS

    if name == "ff":
        return IFF_PARAMS.index("kp")
    if name == "pid-ff":
        return PID_PARAMS.index("kp")
    if name.startswith("adrc"):
        return ADRC_PARAMS.index("K_x")
    return SMC_PARAMS.index("q1" if name.endswith("1") else "lam")


@pytest.mark.parametrize("real", ["double", "float"])
@pytest.mark.parametrize("name", NAMES)
def test_a_nan_gain_at_run_time_holds_then_ramps_to_safety(built, name, real) -> None:
    """A NaN gain makes the command NaN: the last voltage is held (fault 6, never the
    lower rail as a clamp of NaN would give), then after the 0.1 s timeout ramped to
    v_safe = 0 at 0.1 V per tick."""
    c = _GainToNaN(_c(built, name, real), _gain_slot(name), 400)
    res = simulate(PiezoActuator(), c, REF, 0.9)
    _check_safe(res, 0.3)
    codes = res.signals["fault"].astype(int)
    assert (codes[400:] == COMMAND).all() and (codes[:400] != COMMAND).all()
    v = res.v
    np.testing.assert_allclose(v[400:499], v[399], atol=3e-3)  # held (a DAC step)
    assert np.abs(np.diff(v[500:])).max() <= 0.1 + 3e-3  # the ramp
    assert abs(v[-1]) < abs(v[399]) or abs(v[-1]) < 0.2


@pytest.mark.parametrize("real", ["double", "float"])
@pytest.mark.parametrize("name", ["mdob-smc", "dob-smc1"])
def test_the_tick_counter_near_its_wrap_changes_nothing(built, name, real) -> None:
    """Started 250 ticks before the 32-bit counter wraps, the observer (on at 0.5 s) still
    switches on at tick 500, after the wrap: the run is the one started at 0, bit for
    bit (the comparisons use the unsigned difference k - k0)."""
    near = _c(built, name, real, start_tick=2**32 - 250)
    runs = [simulate(PiezoActuator(), c, REF, 0.8) for c in (_c(built, name, real), near)]
    np.testing.assert_array_equal(runs[1].v, runs[0].v)
    d_hat = runs[1].signals["d_hat"]
    assert (d_hat[:500] == 0).all() and np.abs(d_hat[500:]).max() > 0
    assert near.tick == (2**32 - 250 + 800) % 2**32  # it did wrap
    # elapsed 2**31 - 5 at the start (k0 = k - 2**31 + 5): after 5 ticks pzd_tick's
    # saturation (k0 follows k) holds it at 2**31, and the switch-on, reached from the
    # first tick, stays reached (d_hat active before tick 500 and to the end)
    k = 2**32 - 250
    late = _c(built, name, real, start_tick=k, start_k0=(k - 2**31 + 5) % 2**32)
    res = simulate(PiezoActuator(), late, REF, 0.8)
    assert late.elapsed == 2**31
    d_hat = res.signals["d_hat"]
    assert np.abs(d_hat[1:500]).max() > 0 and (d_hat[-100:] != 0).all()
    assert np.isfinite(res.v).all() and V_MIN <= res.v.min() and res.v.max() <= V_MAX


def _kernel_and_c(built, name: str, y, valid, ref, gain_nan_at: int | None = None):
    ctrl = built[name][0] if name in built else build_controller(name, probe_model())
    p, s = ctrl.params(), ctrl.initial_state()
    n = y.size
    u, sig = np.zeros(1), np.zeros(len(ctrl.signal_names))
    out_k, sig_k = np.zeros(n), np.zeros((n, sig.size))
    for k in range(n):
        if k == gain_nan_at:
            p[_gain_slot(name)] = np.nan
        _control.step(int(ctrl.kind), p, s, k, np.array([y[k], valid[k], 0.0]),
                        ref[k].reshape(3, 1).copy(), np.full(3, np.nan), u, sig)
        out_k[k], sig_k[k] = u[0], sig
    return ctrl, out_k, sig_k


def _stimuli(n: int = 1500):
    k = np.arange(n)
    ref = np.column_stack([60e-6 + 40e-6 * np.sin(3e-3 * k), 120e-6 * np.cos(3e-3 * k),
                           -360e-6 * np.sin(3e-3 * k)])
    y = ref[:, 0] - 1e-6 * np.exp(-k / 50.0)
    ref[700:705, 0] = np.nan  # a reference fault
    ref[900, 1] = np.inf
    return y, np.ones(n), ref


@pytest.mark.parametrize("name", ["ff", *NAMES])
def test_a_non_finite_reference_or_gain_is_a_fault_in_kernel_and_c_alike(
        tmp_path: Path, built, name) -> None:
    """NaN/inf in the reference: fault 7, the last voltage held, the state untouched (the
    ``ff`` integral and play states no longer NaN for good); then a NaN gain: fault 6.
    The kernel and the C build agree bit for bit throughout."""
    y, valid, ref = _stimuli()
    nan_at = 1200
    ctrl, u_k, s_k = _kernel_and_c(built, name, y, valid, ref, gain_nan_at=nan_at)
    if name in built:
        c = _c(built, name, "double")
    else:
        d = tmp_path / name
        d.mkdir()
        _write(d, c_sources(ctrl, name))
        c = CController(compile_shared(d, d / "lib.so"), ctrl.params().size,
                        ctrl.initial_state().size, ctrl.signal_names, ctrl.Ts)
    c.initial_state()
    u, sig = np.zeros(1), np.zeros(len(ctrl.signal_names))
    u_c = np.zeros(y.size)
    for k in range(y.size):
        if k == nan_at:
            c.set_param(_gain_slot(name), np.nan)
        c.step(np.zeros(0), k, np.array([y[k], valid[k]]), ref[k].reshape(3, 1),
               np.zeros(3), u, sig)
        u_c[k] = u[0]
    np.testing.assert_array_equal(u_c, u_k)
    assert np.isfinite(u_k).all()
    fault = s_k[:, list(ctrl.signal_names).index("fault")].astype(int)
    assert (fault[700:705] == REFERENCE).all() and fault[900] == REFERENCE
    np.testing.assert_array_equal(u_k[700:705], u_k[699])  # held
    assert (fault[nan_at:] == COMMAND).all()
    assert not np.isnan(s_k[705:nan_at]).any()  # nothing poisoned after the fault


def test_the_ff_gain_nan_is_a_command_fault(tmp_path: Path) -> None:
    ctrl = build_controller("ff", probe_model())
    p, s = ctrl.params(), ctrl.initial_state()
    p[_gain_slot("ff")] = np.nan
    u, sig = np.zeros(1), np.zeros(len(ctrl.signal_names))
    _control.step(int(ctrl.kind), p, s, 0, np.array([1e-6, 1.0, 0.0]),
                    np.array([[1e-6], [0.0], [0.0]]), np.full(3, np.nan), u, sig)
    assert u[0] == 0.0 and sig[list(ctrl.signal_names).index("fault")] == COMMAND
    assert np.isfinite(s).all()


@pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"),
                    reason="the instruction check reads x86-64 assembly")
@pytest.mark.parametrize("name", NAMES)
def test_the_float_build_has_no_double_arithmetic(built, name) -> None:
    """Single precision for real: no double instruction and no double libm call in the
    float build's code (what runs as soft-double on a Cortex-M4F)."""
    d = built[name][1]
    asm = subprocess.run([CC, *STRICT_FLAGS, "-O2", "-DPZD_REAL=float", "-S", "-o", "-",
                          "piezodob_ctrl.c"], cwd=d, capture_output=True, text=True,
                         check=True).stdout
    words = {w.strip(",") for line in asm.splitlines() for w in line.split()}
    doubles = {w for w in words if w in {"cvtss2sd", "cvtsd2ss", "addsd", "subsd", "mulsd",
                                         "divsd", "sqrtsd", "vaddsd", "vmulsd", "vsubsd",
                                         "vdivsd", "vcvtss2sd", "vcvtsd2ss"}}
    calls = {w for w in words if w in {"sqrt", "fabs", "sqrt@PLT", "fabs@PLT"}}
    assert not doubles and not calls, (doubles, calls)


def _compilers() -> list[str]:
    return list(dict.fromkeys([c for c in (CC, shutil.which("gcc"), shutil.which("clang"))
                               if c]))


@pytest.mark.parametrize("name", NAMES)
def test_every_harness_compiles_under_the_float_flags_with_every_compiler(built,
                                                                          name) -> None:
    """The controller and the Linux harness, both precisions, gcc and clang (each that is
    installed), with a counter started near its wrap too."""
    d = built[name][1]
    cases = [(real, src, []) for real in ("double", "float")
             for src in ("piezodob_ctrl.c", "pzd_linux.c")]
    cases.append(("float", "piezodob_ctrl.c", ["-DPZD_K0=4294967040u"]))
    for cc in _compilers():
        for real, src, extra in cases:
            r = subprocess.run([cc, *STRICT_FLAGS, "-O2", f"-DPZD_REAL={real}", *extra, "-c",
                                src, "-o", "/dev/null"], cwd=d, capture_output=True,
                               text=True, check=False)
            assert r.returncode == 0, (cc, real, src, r.stderr)


def _unprivileged() -> tuple[list[str], object]:
    """A command prefix and a preexec function that take away the real-time privileges
    (rlimits RTPRIO and MEMLOCK 0; for root, CAP_SYS_NICE and CAP_IPC_LOCK dropped)."""
    import os
    import resource

    def limits() -> None:
        resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
        resource.setrlimit(resource.RLIMIT_MEMLOCK, (0, 0))

    prefix: list[str] = []
    if os.geteuid() == 0:
        setpriv = shutil.which("setpriv")
        if setpriv is None:
            pytest.skip("root without setpriv: the privileges cannot be dropped")
        prefix = [setpriv, "--inh-caps=-all", "--bounding-set=-sys_nice,-ipc_lock", "--"]
    return prefix, limits


@pytest.mark.parametrize("real", ["double", "float"])
def test_the_linux_harness_runs_unprivileged_and_says_why(built, real) -> None:
    d = built["mdob-smc"][1]
    exe = d / f"loop_{real}"
    subprocess.run([CC, *STRICT_FLAGS, "-O2", f"-DPZD_REAL={real}", "-o", str(exe),
                    "pzd_linux.c", "piezodob_ctrl.c", "-lm"], cwd=d, check=True)
    prefix, limits = _unprivileged()
    r = subprocess.run([*prefix, str(exe), "5"], capture_output=True, text=True,
                       check=False, preexec_fn=limits, timeout=30)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["ticks"] == 5 and out["realtime"] is False
    assert "SCHED_FIFO not permitted" in r.stderr and "mlockall not permitted" in r.stderr
    assert len(r.stderr.splitlines()) == 2
    bad = subprocess.run([str(exe), "x"], capture_output=True, text=True, check=False)
    assert bad.returncode == 2 and "ticks must be" in bad.stderr


@pytest.mark.parametrize(("controller", "gain"), [
    ("mdob-smc", "lam=1e308"), ("mdob-smc", "eta1=1e308"), ("mdob-smc", "gamma=1e308"),
    ("pid-ff", "kp=1e308"), ("smc", "phi=5e-324"), ("smc1", "phi=5e-324")])
def test_absurd_gains_are_refused_at_export(tmp_path: Path, capsys, controller,
                                            gain) -> None:
    out = tmp_path / "o"
    assert main(["export-c", "--controller", controller, "--set", gain, "--out",
                 str(out)]) == 2
    err = capsys.readouterr().err
    key = gain.split("=")[0]
    assert f"gain {key!r}" in err and "physical range" in err and err.count("\n") == 1
    assert not out.exists()


def test_a_long_controller_name_is_echoed_cut_short(tmp_path: Path, capsys) -> None:
    name = "x" * 100_000
    assert main(["export-c", "--controller", name, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "unknown controller" in err and len(err) < 600 and "x" * 50 in err
    from piezodob.errors import ParameterError

    ctrl = build_controller("ff", probe_model())
    for bad in ("a */ b", "a\nb", "y" * 65, ""):
        with pytest.raises(ParameterError, match="controller name"):
            c_sources(ctrl, bad)


def test_the_export_folder_says_what_it_holds(tmp_path: Path) -> None:
    """No stray files (no lock file left), the model embedded named in export.json, the
    README true about libm and the harness."""
    out = tmp_path / "o"
    model = probe_model()
    from piezodob.export import export_c

    export_c("dob-smc", out, model=model)
    assert {p.name for p in out.iterdir()} == {
        "piezodob_ctrl.h", "piezodob_ctrl.c", "pzd_linux.c", "pzd_teensy", "sfun_pzd.c",
        "README.md", "export.json", "manifest.json"}
    info = json.loads((out / "export.json").read_text())
    assert info["model"]["class"] == "PrandtlIshlinskii"
    assert info["model"]["type"] == "classical" and info["model"]["n_operators"] == 10
    assert info["model"]["weights"] == model.weights.tolist()
    readme = (out / "README.md").read_text()
    code = (out / "piezodob_ctrl.c").read_text()
    assert "for `isfinite` and `fabs` only" not in readme
    assert "PZD_SQRT(" in code and "`sqrt`" in readme and "SCHED_FIFO" in readme
    linux = (out / "pzd_linux.c").read_text()
    assert "sched_setscheduler(0, SCHED_FIFO" in linux and "mlockall(MCL_CURRENT" in linux


def test_a_switch_on_beyond_the_c_horizon_is_refused() -> None:
    from piezodob.errors import ParameterError

    late = build_controller("mdob-smc", probe_model(), observer_on=30 * 86400.0)
    with pytest.raises(ParameterError, match="2\\*\\*31-tick horizon"):
        c_sources(late, "mdob-smc")
    assert "piezodob_ctrl.c" in c_sources(
        build_controller("mdob-smc", probe_model(), observer_on=20 * 86400.0), "mdob-smc")


def test_the_readme_states_the_exported_guard(tmp_path: Path) -> None:
    """The Faults paragraph states the exported controller's own guard figures; ``ff``
    (no guard) says what it does instead."""
    from piezodob.control.guard import Guard
    from piezodob.export.cexport import _readme

    ctrl = build_controller("dob-smc1", probe_model())
    text = _readme("dob-smc1", ctrl, 1, 1, ())
    assert "20 um net" in text and "1000 V/s" in text and "50 ms" in text
    assert "after 0.1 s of bad" in text and "at 100 V/s" in text
    other = dataclasses.replace(ctrl, guard=Guard(plausible_travel=5e-6, timeout=0.2,
                                                  recovery_slew=500.0, ramp_rate=50.0))
    text = _readme("dob-smc1", other, 1, 1, ())
    assert "5 um net" in text and "500 V/s" in text and "0.5 V per tick" in text
    assert "after 0.2 s of bad" in text and "at 50 V/s" in text and "20 um" not in text
    ff = _readme("ff", build_controller("ff", probe_model()), 1, 1, ())
    assert "no measurement guard and no clamp" in ff and "not clamped" in ff
    for figure in ("20 um", "1000 V/s", "50 ms", "0.1 s", "100 V/s"):
        assert figure not in ff


def test_the_linux_harness_refuses_a_tick_count_out_of_range(built) -> None:
    # beyond long long (strtoll's ERANGE), not a number, trailing junk, negative: exit 2
    # with one line (before, a count beyond LONG_MAX ran as LONG_MAX ticks: for ever)
    d = built["pid-ff"][1]
    exe = d / "loop_args"
    subprocess.run([CC, *STRICT_FLAGS, "-O2", "-o", str(exe), "pzd_linux.c",
                    "piezodob_ctrl.c", "-lm"], cwd=d, check=True)
    prefix, limits = _unprivileged()
    for arg in ("99999999999999999999", "-99999999999999999999", "12x", "", "-1"):
        r = subprocess.run([*prefix, str(exe), arg], capture_output=True, text=True,
                           check=False, preexec_fn=limits, timeout=10)
        assert r.returncode == 2, (arg, r.stdout)
        assert r.stderr.count("\n") == 1 and "ticks must be an integer in 0.." in r.stderr
    r = subprocess.run([*prefix, str(exe), "3"], capture_output=True, text=True,
                       check=False, preexec_fn=limits, timeout=10)
    assert r.returncode == 0 and json.loads(r.stdout)["ticks"] == 3
