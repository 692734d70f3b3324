"""The C99 export of every built-in controller: the engine's own C sources (issue 24),
checked byte for byte against them, and against the golden sequences (issue 14).
Compiled with the system C compiler under ``-std=c99 -Wall -Wextra -Werror -pedantic``;
skipped, with the reason, without one."""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from piezodob._c import _control
from piezodob.cli import main
from piezodob.experiments.registry import build_controller, probe_model
from piezodob.export import EXPORTED, c_sources, export_c
from piezodob.export.sil import STRICT_FLAGS, CController, c_compiler, compile_shared
from piezodob.plants import PiezoActuator
from piezodob.sim import MultiSine, SensorFault, simulate

CC = c_compiler()
pytestmark = pytest.mark.skipif(CC is None, reason="no C compiler (cc, gcc, clang) on PATH")
N = 3000
REF = MultiSine(60e-6, [40e-6], [3.0])


def _stimuli() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed-loop samples of the engine's controller on the bench, then faults on top: a
    NaN burst, a dropout, spikes, a stuck stretch, a NaN and an infinite reference (the
    references' three rows)."""
    res = simulate(PiezoActuator(), build_controller("pid-ff", probe_model()), REF, N * 1e-3)
    y = res.y.copy()
    valid = np.ones(N)
    y[1000:1050] = np.nan
    valid[1500:1530] = 0.0
    y[2000:2300:50] += 30e-6
    y[2500:2600] = y[2500]
    ref = REF.evaluate(np.arange(N) * 1e-3)[:, :, 0]
    ref[2700:2705, 0] = np.nan  # reference faults: held, the state untouched
    ref[2710, 1] = np.inf
    return y, valid, ref


def _python_run(ctrl, y, valid, ref) -> tuple[np.ndarray, np.ndarray]:
    s = ctrl.initial_state()
    u, sig = np.zeros(1), np.zeros(len(ctrl.signal_names))
    us, sigs = np.zeros(N), np.zeros((N, sig.size))
    for k in range(N):
        ctrl.step(s, k, np.array([y[k], valid[k], 0.0]), ref[k].reshape(3, 1).copy(),
                  np.full(3, np.nan), u, sig)
        us[k], sigs[k] = u[0], sig
    return us, sigs


def _c_run(lib: CController, y, valid, ref) -> tuple[np.ndarray, np.ndarray]:
    lib.initial_state()
    u, sig = np.zeros(1), np.zeros(len(lib.signal_names))
    us, sigs = np.zeros(N), np.zeros((N, sig.size))
    for k in range(N):
        lib.step(np.zeros(0), k, np.array([y[k], valid[k]]), ref[k].reshape(3, 1), np.zeros(3),
                 u, sig)
        us[k], sigs[k] = u[0], sig
    return us, sigs


def _write(d: Path, files: dict[str, str]) -> None:
    for fname, text in files.items():
        (d / fname).parent.mkdir(parents=True, exist_ok=True)
        (d / fname).write_text(text)


def _build(tmp_path: Path, name: str, real: str = "double"):
    ctrl = build_controller(name, probe_model())
    d = tmp_path / name
    d.mkdir()
    _write(d, c_sources(ctrl, name))
    lib = compile_shared(d, d / f"lib_{real}.so", real=real)
    return ctrl, d, lib


ENGINE_INCLUDE = Path(__file__).resolve().parents[2] / "src" / "piezodob" / "_c" / "include"
_MARK = re.compile(r"/\* ==== (pzd_[a-z0-9_]+\.h): piezodob's engine source, verbatim ==== \*/\n"
                   r"(.*?)/\* ==== end of \1 ==== \*/\n", re.DOTALL)
_LAW = {"ff": "pzd_law_ff.h", "pid-ff": "pzd_law_pid.h", "adrc-ff": "pzd_law_adrc.h",
        "adrc1-ff": "pzd_law_adrc.h"}


@pytest.mark.parametrize("name", [*EXPORTED, "smc-levant", "smc-model-observer",
                                  "pid-ff-delay1", "mdob-smc1-delay1"])
def test_the_export_is_the_engines_source_byte_for_byte(name: str) -> None:
    """The law, guard, compensator, velocity estimators, play chain, layouts and common
    definitions in ``piezodob_ctrl.h`` / ``.c`` are the engine's headers (the files the
    simulator is built from, ``src/piezodob/_c/include``), byte for byte but for their
    ``#include "pzd_....h"`` lines (commented out: the header is embedded above), every
    header they include is embedded, and no other C function of the export is ``static
    inline`` (what the export adds is the thin API: the tick counter, pzd_init,
    pzd_reset, pzd_step)."""
    files = c_sources(_ctrl_case(name), name)
    text = files["piezodob_ctrl.h"] + files["piezodob_ctrl.c"]
    found = _MARK.findall(text)
    names = [n for n, _ in found]
    law = _LAW.get(name.removesuffix("-delay1"), "pzd_law_smc.h")
    assert names[0] == "pzd_common.h" and names[-1] == law and len(set(names)) == len(names)
    assert {"pzd_layouts.h", "pzd_play.h", "pzd_guard.h"} <= set(names)
    for hname, body in found:
        engine = (ENGINE_INCLUDE / hname).read_bytes().decode("utf-8")
        restored = re.sub(r'^/\* #include "(pzd_[a-z0-9_]+\.h)": embedded above \*/$',
                          r'#include "\1"', body, flags=re.MULTILINE)
        assert restored == engine, hname
        for dep in re.findall(r'^#include "(pzd_[a-z0-9_]+\.h)"$', engine, re.MULTILINE):
            assert names.index(dep) < names.index(hname), (hname, dep)
    outside = _MARK.sub("", text)
    assert "static inline" not in outside
    assert f"PZD_REAL v = {law.removesuffix('.h')}(" in outside


@pytest.mark.parametrize("name", EXPORTED)
def test_software_in_the_loop_reproduces_the_metrics(tmp_path: Path, name: str) -> None:
    ctrl, _, lib = _build(tmp_path, name)
    c = CController(lib, ctrl.params().size, ctrl.initial_state().size, ctrl.signal_names,
                    ctrl.Ts)
    faults = [SensorFault("nan", 1.0, 1.05)]
    a = simulate(PiezoActuator(), ctrl, REF, 2.0, faults=faults)
    b = simulate(PiezoActuator(), c, REF, 2.0, faults=faults)
    assert b.params["engine"] == "python"
    np.testing.assert_array_equal(a.v, b.v)
    np.testing.assert_array_equal(a.x, b.x)


@pytest.mark.parametrize("name", EXPORTED)
def test_every_file_compiles_strictly_in_both_precisions(tmp_path: Path, name: str) -> None:
    import shutil

    _, d, _ = _build(tmp_path, name)
    compilers = [CC, *(c for c in (shutil.which("gcc"), shutil.which("clang")) if c)]
    for cc in dict.fromkeys(compilers):  # gcc, and clang when present
        for real in ("double", "float"):
            r = subprocess.run([cc, *STRICT_FLAGS, "-O2", f"-DPZD_REAL={real}", "-c",
                                "piezodob_ctrl.c", "-o", "/dev/null"], cwd=d,
                               capture_output=True, text=True, check=False)
            assert r.returncode == 0, (cc, r.stderr)
    r = subprocess.run([CC, *STRICT_FLAGS, "-O2", "-o", "loop", "pzd_linux.c",
                        "piezodob_ctrl.c", "-lm"], cwd=d, capture_output=True, text=True,
                       check=False)
    assert r.returncode == 0, r.stderr


def test_sanitizers_on_the_double_build(tmp_path: Path) -> None:
    """The step under -fsanitize=address,undefined in a standalone driver (a Python
    process cannot load an ASan library without preloading the runtime)."""
    _, d, _ = _build(tmp_path, "pid-ff")
    (d / "drive.c").write_text(
        '#include <math.h>\n#include <stdio.h>\n#include "piezodob_ctrl.h"\n'
        "int main(void) { pzd_state_t s; int k; double v = 0;\n"
        "  pzd_init(&s, &PZD_PARAMS);\n"
        "  for (k = 0; k < 5000; ++k) { double y = 60e-6 + 40e-6 * sin(3e-3 * k);\n"
        "    if (k > 1000 && k < 1100) { y = NAN; }\n"
        "    v = pzd_step(&s, &PZD_PARAMS, y, k % 97 != 0, 60e-6, 0, 0); }\n"
        '  printf("%.17g\\n", v); return 0; }\n')
    r = subprocess.run([CC, *STRICT_FLAGS, "-O1", "-g", "-fsanitize=address,undefined",
                        "-fno-sanitize-recover=all", "-o", "drive", "drive.c",
                        "piezodob_ctrl.c", "-lm"], cwd=d, capture_output=True, text=True,
                       check=False)
    if r.returncode != 0 and any(s in r.stderr for s in ("sanitize", "asan", "ubsan")):
        pytest.skip(f"the compiler has no sanitizers: {r.stderr.splitlines()[0]}")
    assert r.returncode == 0, r.stderr
    run = subprocess.run([str(d / "drive")], capture_output=True, text=True, check=False)
    assert run.returncode == 0 and np.isfinite(float(run.stdout)), run.stderr


def test_export_command_and_bad_input(tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    assert main(["export-c", "--controller", "pid-ff", "--out", str(out)]) == 0
    assert {p.name for p in out.iterdir()} >= {"piezodob_ctrl.h", "piezodob_ctrl.c",
                                               "pzd_linux.c", "README.md", "manifest.json"}
    capsys.readouterr()
    assert main(["export-c", "--controller", "nope", "--out", str(tmp_path / "x")]) == 2
    assert "unknown controller 'nope'" in capsys.readouterr().err
    from piezodob.control import OracleVelocity, PiezoSMC
    from piezodob.errors import ParameterError

    with pytest.raises(ParameterError, match="OracleVelocity cannot be exported"):
        c_sources(PiezoSMC(probe_model(), velocity=OracleVelocity()), "smc")
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "notes.txt").write_text("mine")
    assert main(["export-c", "--controller", "ff", "--out", str(tmp_path / "busy")]) == 2
    assert "holds other files (notes.txt)" in capsys.readouterr().err
    assert not (tmp_path / "busy" / "piezodob_ctrl.c").exists()
    assert main(["export-c", "--controller", "pid-ff", "--set", "kp=-1", "--out",
                 str(tmp_path / "z")]) == 2
    assert "kp" in capsys.readouterr().err
    with pytest.raises(Exception, match="unknown controller"):
        export_c("nope", tmp_path / "w")


def _ctrl_case(case: str):
    from piezodob.control import LevantDifferentiator, ModelObserver, PiezoSMC

    model = probe_model()
    if case == "smc-levant":
        return PiezoSMC(model, mode="dob-smc", velocity=LevantDifferentiator(1.0))
    if case == "smc-model-observer":
        return PiezoSMC(model, mode="mdob-smc", velocity=ModelObserver(600.0))
    if not case.endswith("-delay1"):
        return build_controller(case, model)
    return build_controller(case.removesuffix("-delay1"), model, delay=1)


# ---- golden sequences: committed inputs, parameters and outputs ------------------------
# Bit-identity is a property of our code only where both sides run in one process on the
# same inputs and parameters (C against kernel, below and in the back-to-back tests).  The
# committed outputs are compared with a tolerance: the inputs are recomputed with numpy's
# sin/cos/exp and the probe model with np.geomspace, whose last bits vary with the numpy
# version and the CPU (SIMD libm), and the controllers amplify such ulps.
GOLDEN = Path(__file__).with_name("golden")
G_N = 200
G_SAFETY = 10.0  # the tolerance: this times the deviation of the reference computation
G_ULPS = 4  # perturbation of the reference computation, and the floor, in ulps
G_RUNS = 3  # perturbed runs of the reference computation


def _golden_inputs() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Deterministic stimuli (no simulator): a sine with a small deterministic ripple,
    a NaN, a dropout, a spike and a NaN reference."""
    k = np.arange(G_N)
    ref = np.column_stack([60e-6 + 40e-6 * np.sin(3e-3 * k), 40e-6 * 3.0 * np.cos(3e-3 * k),
                           -40e-6 * 9.0 * np.sin(3e-3 * k)])
    y = ref[:, 0] - 2e-6 * np.exp(-k / 50.0) + 3e-9 * np.sin(0.7 * k)
    valid = np.ones(G_N)
    y[80] = np.nan
    valid[120:124] = 0.0
    y[150] += 30e-6
    ref[170, 0] = np.nan
    return y, valid, ref


def _kernel_outputs(kind: int, p: np.ndarray, s0: np.ndarray, y: np.ndarray,
                    valid: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """The compiled kernel ``kind`` on parameters ``p`` from state ``s0`` (copied)."""
    s = np.array(s0, dtype=np.float64)
    u, sig, out = np.zeros(1), np.zeros(16), np.zeros(y.size)
    for k in range(y.size):
        _control.step(kind, p, s, k, np.array([y[k], valid[k], 0.0]),
                        ref[k].reshape(3, 1).copy(), np.full(3, np.nan), u, sig)
        out[k] = u[0]
    return out


def _ulp_perturbed(a: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``a`` with every finite non-integer entry moved by up to ``G_ULPS`` ulps (integer
    entries are counts, offsets and switches of the layouts: left alone)."""
    a = np.array(a, dtype=np.float64)
    move = np.isfinite(a) & (a != np.round(a))
    a[move] += rng.integers(-G_ULPS, G_ULPS + 1, int(move.sum())) * np.spacing(a[move])
    return a


def golden_tolerance(kind: int, p: np.ndarray, s0: np.ndarray, y: np.ndarray,
                     valid: np.ndarray, ref: np.ndarray, u: np.ndarray) -> float:
    """The tolerance of a golden comparison, from a reference computation: ``G_SAFETY``
    times the largest output deviation of ``G_RUNS`` kernel runs whose inputs, parameters
    and initial state are perturbed by up to ``G_ULPS`` ulps (what another libm or numpy
    does to them), plus a floor of ``G_ULPS`` ulps of the output range."""
    rng = np.random.default_rng(23)
    dev = 0.0
    for _ in range(G_RUNS):
        u_p = _kernel_outputs(kind, _ulp_perturbed(p, rng), _ulp_perturbed(s0, rng),
                              _ulp_perturbed(y, rng), valid, _ulp_perturbed(ref, rng))
        dev = max(dev, float(np.max(np.abs(u_p - u))))
    floor = G_ULPS * float(np.finfo(np.float64).eps) * float(np.max(np.abs(u)))
    return G_SAFETY * dev + floor


def _nan_free(a: np.ndarray) -> list:
    return [None if not np.isfinite(v) else float(v) for v in np.asarray(a).ravel()]


def _nan_back(a: list) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in a], dtype=np.float64)


def write_golden() -> None:
    """Regenerate the golden files (``PIEZODOB_WRITE_GOLDEN=1 python -m pytest -k
    golden``): a reviewed change of a controller's arithmetic or defaults.  Each records
    the versions that produced it, the exact inputs (NaN as null), the parameter vector
    and initial state, the outputs and the tolerance measured when it was written."""
    import platform
    import sys

    import scipy

    GOLDEN.mkdir(exist_ok=True)
    y, valid, ref = _golden_inputs()
    for name in EXPORTED:
        ctrl = build_controller(name, probe_model())
        p, s0 = ctrl.params(), ctrl.initial_state()
        u = _kernel_outputs(int(ctrl.kind), p, s0, y, valid, ref)
        tol = golden_tolerance(int(ctrl.kind), p, s0, y, valid, ref, u)
        (GOLDEN / f"{name}.json").write_text(json.dumps(
            {"controller": name, "model": "experiments.registry.probe_model()",
             "inputs": "tests/export/test_cexport.py:_golden_inputs",
             "versions": {"python": platform.python_version(), "numpy": np.__version__,
                          "scipy": scipy.__version__, "engine": "piezodob._c._control",
                          "machine": platform.machine(), "platform": sys.platform},
             "kind": int(ctrl.kind), "tolerance_when_written": tol,
             "y": _nan_free(y), "valid": valid.tolist(), "ref": [_nan_free(r) for r in ref.T],
             "params": _nan_free(p), "initial_state": _nan_free(s0), "u": u.tolist()},
            indent=1) + "\n")


def _read_golden(name: str) -> dict:
    g = json.loads((GOLDEN / f"{name}.json").read_text())
    g["y"], g["params"], g["initial_state"], g["u"] = (
        _nan_back(g[key]) for key in ("y", "params", "initial_state", "u"))
    g["valid"] = np.array(g["valid"], dtype=np.float64)
    g["ref"] = np.column_stack([_nan_back(r) for r in g["ref"]])
    return g


def _c_outputs(c: CController, y, valid, ref) -> np.ndarray:
    c.initial_state()
    u, sig = np.zeros(1), np.zeros(len(c.signal_names))
    out = np.zeros(y.size)
    for k in range(y.size):
        c.step(np.zeros(0), k, np.array([y[k], valid[k]]), ref[k].reshape(3, 1), np.zeros(3),
               u, sig)
        out[k] = u[0]
    return out


@pytest.mark.parametrize("name", EXPORTED)
def test_golden_sequences(tmp_path: Path, name: str) -> None:
    """(a) the C build equals the kernel bit for bit on this run's inputs and parameters;
    (b) the kernel on the golden's recorded inputs and parameters, and on this run's
    freshly computed ones (numpy's sin/exp/geomspace), reproduces the recorded outputs
    within :func:`golden_tolerance` (10 x the deviation of a 4-ulp perturbation, plus 4
    ulps of the output range)."""
    import os

    if os.environ.get("PIEZODOB_WRITE_GOLDEN") == "1":
        write_golden()
    g = _read_golden(name)
    ctrl = build_controller(name, probe_model())
    kind, p, s0 = int(ctrl.kind), ctrl.params(), ctrl.initial_state()
    assert kind == g["kind"] and p.size == g["params"].size
    y, valid, ref = _golden_inputs()
    np.testing.assert_array_equal(valid, g["valid"])
    u = _kernel_outputs(kind, p, s0, y, valid, ref)
    # (a) the C against the kernel, same process, same inputs: bit for bit
    d = tmp_path / name
    d.mkdir()
    _write(d, c_sources(ctrl, name))
    c = CController(compile_shared(d, d / "lib.so"), p.size, s0.size, ctrl.signal_names,
                    ctrl.Ts)
    np.testing.assert_array_equal(_c_outputs(c, y, valid, ref), u)
    # (b) against the committed outputs, within the computation's own sensitivity
    tol = golden_tolerance(kind, g["params"], g["initial_state"], g["y"], g["valid"],
                           g["ref"], g["u"])
    u_rec = _kernel_outputs(kind, g["params"], g["initial_state"], g["y"], g["valid"],
                            g["ref"])
    assert float(np.max(np.abs(u_rec - g["u"]))) <= tol, (name, tol, g["versions"])
    assert float(np.max(np.abs(u - g["u"]))) <= tol, (name, tol, g["versions"])


def _one_gain(name: str, p: np.ndarray) -> int:
    """The slot of one gain of each law (``ff`` has none of its own: the first play
    weight of its inverse model)."""
    from piezodob.control.adrc import ADRC_PARAMS
    from piezodob.control.basic import IFF_PARAMS
    from piezodob.control.pid import PID_PARAMS
    from piezodob.control.piezo_smc import SMC_PARAMS

    if name == "ff":
        h = IFF_PARAMS.size
        return h + 5 + 2 * int(p[h + 2]) + int(p[h + 3])
    if name == "pid-ff":
        return PID_PARAMS.index("kp")
    if name.startswith("adrc"):
        return ADRC_PARAMS.index("K_x")
    return SMC_PARAMS.index("q1" if name.endswith("1") else "lam")


@pytest.mark.parametrize("name", EXPORTED)
def test_golden_tolerance_detects_a_change_of_one_gain(name: str) -> None:
    """The tolerance is not vacuous: the law with one gain changed by 1e-9 relative
    misses the committed outputs."""
    g = _read_golden(name)
    p = g["params"].copy()
    i = _one_gain(name, p)
    assert p[i] != 0
    tol = golden_tolerance(g["kind"], p, g["initial_state"], g["y"], g["valid"], g["ref"],
                           g["u"])
    p[i] *= 1 + 1e-9
    u = _kernel_outputs(g["kind"], p, g["initial_state"], g["y"], g["valid"], g["ref"])
    assert float(np.max(np.abs(u - g["u"]))) > tol, (name, tol)


def test_the_arduino_sketch_compiles_against_an_arduino_stub(tmp_path: Path) -> None:
    """The Teensy sketch as the Arduino IDE builds it (C++), against a stub of the few
    Arduino names it uses; the S-function needs MATLAB's simstruc.h (not here)."""
    import shutil

    cxx = shutil.which("g++") or shutil.which("c++") or shutil.which("clang++")
    if cxx is None:
        pytest.skip("no C++ compiler for the Arduino sketch")
    _, d, _ = _build(tmp_path, "mdob-smc1")
    (d / "arduino_stub.h").write_text(
        "#define A0 14\n#define A14 40\nint analogRead(int pin);\n"
        "void analogWrite(int pin, int value);\n"
        "class IntervalTimer { public: bool begin(void (*f)(), unsigned long us); };\n")
    r = subprocess.run([cxx, "-std=c++11", "-Wall", "-Wextra", "-Werror", "-x", "c++",
                        "-include", str(d / "arduino_stub.h"), "-I", str(d), "-c",
                        str(d / "pzd_teensy" / "pzd_teensy.ino"), "-o", "/dev/null"],
                       capture_output=True, text=True, check=False)
    assert r.returncode == 0, r.stderr
    assert "mex sfun_pzd.c piezodob_ctrl.c" in (d / "sfun_pzd.c").read_text()


@pytest.mark.parametrize(("scenario", "name"), [("sine", "mdob-smc1"),
                                                ("force-dob-on", "mdob-smc")])
def test_sil_reproduces_the_scenario_metrics(tmp_path: Path, scenario: str, name: str) -> None:
    """The C controller in piezodob's loop on the built-in scenarios (quick), metrics
    against those of the engine's controller: the same to 9 significant digits (bit-identical
    runs give the same to the last digit)."""
    from piezodob.experiments.bench import bench_from
    from piezodob.experiments.config import load_scenario
    from piezodob.experiments.metrics import tracking_metrics
    from piezodob.experiments.runner import force_of, reference_of

    data = load_scenario(scenario).timed(True)
    bench = bench_from(data.get("bench", {}), data.get("plant"))
    model = probe_model()
    ctrl = build_controller(name, model, Ts=bench.Ts,
                            observer_on=data.get("observer", {}).get("on", 0.0))
    d = tmp_path / name
    d.mkdir()
    _write(d, c_sources(ctrl, name))
    c = CController(compile_shared(d, d / "lib.so"), ctrl.params().size,
                    ctrl.initial_state().size, ctrl.signal_names, ctrl.Ts)
    ref = reference_of(data)
    runs = [simulate(bench.plant, x, ref, data["duration"], force=force_of(data),
                     **bench.kwargs()) for x in (ctrl, c)]
    m = [tracking_metrics(r, data.get("windows", {}), ref.peak_to_peak) for r in runs]
    for key in ("rms_error_um", "max_error_um", "rms_voltage_v"):
        assert m[1][key] == pytest.approx(m[0][key], rel=1e-9)
    for w in m[0]["windows"]:
        assert m[1]["windows"][w]["rms_error_um"] == pytest.approx(
            m[0]["windows"][w]["rms_error_um"], rel=1e-9)


def test_a_model_file_that_is_not_invertible_is_refused(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"schema": "piezodob.model/2", "type": "classical",
                               "thresholds": [0.0, 10.0], "weights": [-1e-6, 2e-6]}))
    assert main(["export-c", "--controller", "ff", "--model", str(bad), "--out",
                 str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "bad.json" in err and "weights" in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


def _f32(a: np.ndarray) -> np.ndarray:
    return np.asarray(a, dtype=np.float32).astype(np.float64)


@pytest.mark.parametrize("name", EXPORTED)
def test_float_build_within_the_effect_of_float_storage(tmp_path: Path, name: str) -> None:
    """The float build's deviation from the double kernel, bounded by a reference
    computation: 10 times the deviation of the double kernel run on parameters, state
    and inputs rounded to float (what storing them in float alone does), plus 10 float
    ulps of the amplifier range."""
    ctrl, d, _ = _build(tmp_path, name)
    cf = CController(compile_shared(d, d / "lib_float.so", real="float"), ctrl.params().size,
                     ctrl.initial_state().size, ctrl.signal_names, ctrl.Ts, real="float")
    y, valid, ref = _stimuli()
    u_d, _ = _python_run(ctrl, y, valid, ref)
    u_f, _ = _c_run(cf, y, valid, ref)
    p, s = _f32(ctrl.params()), _f32(ctrl.initial_state())
    u, sig, u_p = np.zeros(1), np.zeros(len(ctrl.signal_names)), np.zeros(N)
    for k in range(N):
        _control.step(int(ctrl.kind), p, s, k, np.array([_f32(y[k : k + 1])[0], valid[k]]),
                        _f32(ref[k]).reshape(3, 1), np.full(3, np.nan), u, sig)
        u_p[k] = u[0]
    storage = float(np.max(np.abs(u_p - u_d)))
    bound = 10.0 * storage + 10.0 * float(np.finfo(np.float32).eps) * 140.0
    assert float(np.max(np.abs(u_f - u_d))) <= bound


@pytest.mark.parametrize("name", EXPORTED)
def test_back_to_back_under_sanitizers(tmp_path: Path, name: str) -> None:
    """The back-to-back stimuli through the double build compiled with
    -fsanitize=address,undefined (a standalone driver: a Python process cannot load an
    ASan library without preloading its runtime); the outputs are the kernel's."""
    ctrl, d, _ = _build(tmp_path, name)
    y, valid, ref = _stimuli()
    np.column_stack([y, valid, ref]).astype("<f8").tofile(d / "in.bin")
    (d / "b2b.c").write_text(
        '#include <stdio.h>\n#include "piezodob_ctrl.h"\n'
        "int main(void) { double row[5]; pzd_state_t s; FILE *fi = fopen(\"in.bin\", \"rb\");\n"
        '  FILE *fo = fopen("out.bin", "wb");\n'
        "  if (!fi || !fo) { return 2; }\n  pzd_init(&s, &PZD_PARAMS);\n"
        "  while (fread(row, sizeof row, 1, fi) == 1) {\n"
        "    double v = pzd_step(&s, &PZD_PARAMS, row[0], row[1] > 0.5, row[2], row[3], row[4]);\n"
        "    fwrite(&v, sizeof v, 1, fo); }\n  fclose(fi); fclose(fo); return 0; }\n")
    r = subprocess.run([CC, *STRICT_FLAGS, "-O1", "-g", "-fsanitize=address,undefined",
                        "-fno-sanitize-recover=all", "-o", "b2b", "b2b.c", "piezodob_ctrl.c",
                        "-lm"], cwd=d, capture_output=True, text=True, check=False)
    if r.returncode != 0 and any(s in r.stderr for s in ("sanitize", "asan", "ubsan")):
        pytest.skip(f"the compiler has no sanitizers: {r.stderr.splitlines()[0]}")
    assert r.returncode == 0, r.stderr
    run = subprocess.run([str(d / "b2b")], cwd=d, capture_output=True, text=True, check=False)
    assert run.returncode == 0, run.stderr
    u_py, _ = _python_run(ctrl, y, valid, ref)
    np.testing.assert_array_equal(np.fromfile(d / "out.bin", dtype="<f8"), u_py)
