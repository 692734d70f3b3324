"""Robustness: bad input gives a documented error and loses nothing.

* public constructors and ``fit_pi`` fuzzed with random arguments: they succeed or
  raise a ``ValueError``/``TypeError`` subclass (never ``KeyError``, ``IndexError``,
  ``OverflowError``, ``ZeroDivisionError``, ...), and what they build can be used;
* the command line on malformed files: exit code 2, one line on stderr, no traceback;
* an interrupted ``reproduce`` (SIGKILL) leaves only complete files, and an
  interrupted rerun keeps the earlier complete outputs complete;
* :func:`piezodob._io.atomic_write` leaves the previous file when the writer fails.

(The file parsers are fuzzed in ``tests/experiments/test_parsers_fuzz.py``.)
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from piezodob._io import atomic_write
from piezodob.cli import main
from piezodob.control.basic import LinearFeedback, OpenLoop
from piezodob.hysteresis import (
    BoucWenHysteresis,
    BoucWenParams,
    DeadZone,
    LinearCreep,
    ModifiedPI,
    PrandtlIshlinskii,
    decreasing_triangle,
    fit_pi,
)
from piezodob.hysteresis.creep import CREEP_T_REF, CreepParams
from piezodob.plants.examples import TwoLinkParams, XYStageParams
from piezodob.plants.forces import ContactForce, SineForce, SwitchedForce
from piezodob.plants.piezo import PiezoActuator, SecondMode
from piezodob.sim.components import DAC, Sensor
from piezodob.sim.reference import Constant, MultiSine, Sampled

FUZZ = settings(max_examples=400, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
HUGE_INTS = [2**63, -(2**63) - 1, 10**400, -(10**400), 10**4000]

# --- random arguments -----------------------------------------------------------------
special_floats = st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 1e-308,
                                  5e-324, 0.0, -0.0, 1.0, -1.0])
numbers = st.one_of(st.floats(), special_floats, st.integers(), st.sampled_from(HUGE_INTS),
                    st.booleans(), st.floats(width=32).map(np.float32))
arrays = hnp.arrays(
    dtype=st.sampled_from([np.float64, np.int64, np.complex128, np.bool_, np.float32]),
    shape=hnp.array_shapes(min_dims=0, max_dims=2, min_side=0, max_side=5),
)
anything = st.one_of(
    st.none(), numbers, st.text(max_size=5), arrays,
    st.lists(st.one_of(numbers, st.text(max_size=2)), max_size=5),
    st.lists(st.lists(st.floats(), max_size=3), max_size=3),  # ragged and 2-D
    st.dictionaries(st.text(max_size=2), numbers, max_size=2),
    st.tuples(numbers, numbers),
)

# counts and orders: small integers or not integers at all (a huge count is a legitimate
# request for a huge allocation: Constant(order=10**9).evaluate needs 24 GB)
not_int = st.one_of(st.floats(), special_floats, st.booleans(), st.none(),
                    st.text(max_size=3), arrays, st.just(2.0))


def real(lo: float = -1e3, hi: float = 1e3) -> st.SearchStrategy[Any]:
    """A plausible number half of the time, anything the other half."""
    return st.one_of(st.floats(lo, hi), anything)


def vector(lo: float = -10.0, hi: float = 10.0, min_size: int = 0,
           max_size: int = 6) -> st.SearchStrategy[Any]:
    return st.one_of(st.lists(st.floats(lo, hi), min_size=min_size, max_size=max_size),
                     anything)


@st.composite
def pi_params(draw: st.DrawFn) -> tuple[Any, Any]:
    """Thresholds ``0 = r_0 < r_1 < ...`` and weights (often plausible, sometimes not)."""
    n = draw(st.integers(1, 6))
    gaps = draw(st.lists(st.floats(1e-3, 50.0), min_size=n - 1, max_size=n - 1))
    r = [0.0, *np.cumsum(gaps).tolist()]
    w = draw(st.lists(st.floats(-2.0, 5.0), min_size=n, max_size=n))
    return draw(st.one_of(st.just(r), vector())), draw(st.one_of(st.just(w), vector()))


@st.composite
def dz_params(draw: st.DrawFn) -> tuple[Any, Any]:
    neg = sorted(draw(st.lists(st.floats(-50.0, -1e-3), max_size=3, unique=True)))
    pos = sorted(draw(st.lists(st.floats(1e-3, 50.0), max_size=3, unique=True)))
    d = [*neg, 0.0, *pos]
    g = draw(st.lists(st.floats(-1.0, 3.0), min_size=len(d), max_size=len(d)))
    return draw(st.one_of(st.just(d), vector())), draw(st.one_of(st.just(g), vector()))


SMALL_INPUT = np.array([0.0, 1.0, -1.0, 0.5])


def _use_pi(m: PrandtlIshlinskii | ModifiedPI) -> None:
    y = m.apply(SMALL_INPUT)
    assert y.shape == SMALL_INPUT.shape
    m.inverse()  # ParameterError if not invertible: allowed


def _use_deadzone(dz: DeadZone) -> None:
    dz(SMALL_INPUT)
    dz.inverse()


def _use_boucwen(p: BoucWenParams) -> None:
    arr = p.as_array()
    assert np.isfinite(arr).all(), f"non-finite parameter array {arr} for {p}"
    x = BoucWenHysteresis(p).apply(np.linspace(p.v_min, p.v_max, 5))
    assert np.isfinite(x).all(), f"non-finite output {x} for {p}"


def _use_creep(p: CreepParams) -> None:
    arr = np.delete(p.as_array(), CREEP_T_REF)  # t_ref may be inf (informational)
    assert np.isfinite(arr).all(), f"non-finite parameter array {arr} for {p}"
    x = LinearCreep(p).apply([0.0, 1.0, 1.0], 1e-3)
    assert np.isfinite(x).all()


def _use_force(f: SwitchedForce | SineForce | ContactForce) -> None:
    assert f.table().shape == (1, 8)
    for t in (0.0, 1.0, 1e9):
        f(t, 0.0, 0.0)


def _use_reference(r: MultiSine | Constant | Sampled) -> None:
    out = r.evaluate(np.array([0.0, 1e-3, 2e-3]))
    assert out.shape[0] == 3


CASES: dict[str, tuple[Callable[..., Any], dict[str, st.SearchStrategy[Any]],
                       Callable[[Any], None] | None]] = {
    "PrandtlIshlinskii": (
        lambda rw, offset: PrandtlIshlinskii(*rw, offset=offset),
        {"rw": pi_params(), "offset": real()}, _use_pi),
    "ModifiedPI": (
        lambda rw, dz, offset: ModifiedPI(*rw, *dz, offset=offset),
        {"rw": pi_params(), "dz": dz_params(), "offset": real()}, _use_pi),
    "DeadZone": (lambda dz: DeadZone(*dz), {"dz": dz_params()}, _use_deadzone),
    "BoucWenParams": (
        BoucWenParams,
        {"d_p": real(1e-9, 1e-3), "A": real(1e-9, 1e-3), "beta": real(-1.0, 1.0),
         "gamma": real(-1.0, 1.0), "asymmetry": real(-1.0, 1.0),
         "saturation": real(0.0, 1.0), "v_min": real(), "v_max": real()}, _use_boucwen),
    "CreepParams": (
        CreepParams,
        {"tau": vector(1e-4, 1e4, 1), "c": vector(0.0, 0.5, 1),
         "t_ref": st.one_of(st.floats(0.0, 10.0), st.just(math.inf), anything)}, _use_creep),
    "PiezoActuator": (
        PiezoActuator,
        {"m": real(), "c": real(), "k": real(),
         "hysteresis": st.one_of(st.just(BoucWenParams()), anything),
         "creep": st.one_of(st.none(), st.just(CreepParams()), anything),
         "second_mode": st.one_of(st.none(), st.just(SecondMode()), anything),
         "pi_truth": st.one_of(st.none(), st.just(PrandtlIshlinskii([0.0, 1.0], [1.0, 0.5])),
                               anything)},
        lambda p: (p.params_array(), p.rest_state(p.v_min))),
    "SecondMode": (SecondMode, {"mass": real(), "frequency_hz": real(),
                                "damping_ratio": real()}, None),
    "SwitchedForce": (
        SwitchedForce,
        {"magnitude": real(), "t_on": real(), "t_off": st.one_of(real(), st.just(math.inf)),
         "rise_time": real(0.0, 10.0)}, _use_force),
    "SineForce": (
        SineForce,
        {"amplitude": real(), "frequency_hz": real(), "phase": real(), "offset": real(),
         "t_on": real(), "t_off": st.one_of(real(), st.just(math.inf))}, _use_force),
    "ContactForce": (ContactForce, {"wall_position": real(), "stiffness": real(),
                                    "damping": real()}, _use_force),
    "Sensor": (
        Sensor,
        {"noise_rms": real(), "bits": st.one_of(st.integers(-2, 70), st.none(), anything),
         "lo": st.one_of(real(), st.just(-math.inf)), "hi": st.one_of(real(), st.just(math.inf))},
        lambda s: (s.array(), s.lsb)),
    "DAC": (
        DAC,
        {"bits": st.one_of(st.integers(-2, 70), st.none(), anything),
         "lo": st.one_of(st.none(), real(), st.just(-math.inf)),
         "hi": st.one_of(st.none(), real(), st.just(math.inf))},
        lambda d: d.array(-20.0, 120.0)),
    "MultiSine": (
        MultiSine,
        {"offset": real(), "amplitudes": vector(), "omegas": vector(),
         "phases": st.one_of(st.none(), vector())}, _use_reference),
    "Constant": (Constant, {"value": vector(min_size=1),
                            "order": st.one_of(st.integers(-2, 4), not_int)}, _use_reference),
    "Sampled": (Sampled, {"values": vector(min_size=2), "Ts": real(1e-6, 1.0)},
                _use_reference),
    "OpenLoop": (OpenLoop, {"commands": vector(min_size=1)}, lambda c: c.params()),
    "LinearFeedback": (
        LinearFeedback,
        {"kp": real(), "ki": real(), "Ts": real(1e-6, 1.0), "u0": real(), "g_ff": real(),
         "n_coords": st.one_of(st.integers(-2, 5), not_int, st.just(np.int64(3)))},
        lambda c: c.params()),
    "TwoLinkParams": (
        TwoLinkParams,
        {"m1": real(), "m2": real(), "l1": real(), "l2": real(), "g": real(),
         "friction": st.one_of(st.tuples(real(), real()), anything)},
        lambda p: p.as_array()),
    "XYStageParams": (
        XYStageParams,
        {"m": st.one_of(st.tuples(real(), real()), anything),
         "c": st.one_of(st.tuples(real(), real()), anything),
         "k": st.one_of(st.tuples(real(), real()), anything), "coupling": real(-1.5, 1.5)},
        lambda p: p.as_array()),
}


def _check_outcome(fn: Callable[[], Any]) -> Any:
    """Success, or a ValueError/TypeError with a one-line message."""
    try:
        return fn()
    except (ValueError, TypeError) as exc:
        msg = str(exc)
        assert msg and "\n" not in msg, f"{type(exc).__name__} message not one line: {msg!r}"
        return None


@pytest.mark.parametrize("name", sorted(CASES))
@FUZZ
@given(data=st.data())
def test_constructors_accept_or_raise_value_or_type_error(name: str, data: st.DataObject) -> None:
    build, strategies, use = CASES[name]
    kwargs = {k: data.draw(s, label=k) for k, s in strategies.items()}
    obj = _check_outcome(lambda: build(**kwargs))
    if obj is not None and use is not None:
        _check_outcome(lambda: use(obj))


@pytest.mark.parametrize(
    ("build", "match"),
    [
        (lambda: PrandtlIshlinskii([0.0, 1.0], [1.0, 1.0], offset=10**400), "offset"),
        (lambda: PrandtlIshlinskii([0, 10**400], [1.0, 1.0]), "thresholds"),
        (lambda: PrandtlIshlinskii(np.array([0.0, 1j]), [1.0, 1.0]), "thresholds"),
        (lambda: CreepParams(t_ref=10**400), "t_ref"),
        (lambda: BoucWenParams(d_p=1e-300, A=1e-302, v_min=0.0, v_max=1e-30), "travel"),
        (lambda: BoucWenParams(d_p=1e300, A=1e-6, v_min=-1e10, v_max=1e10), "travel"),
        (lambda: Sensor(bits=2000), "bits"),
        (lambda: DAC(bits=10**6, lo=-1.0, hi=1.0), "bits"),
        (lambda: Sensor(lo=-1e308, hi=1e308), "step"),
        (lambda: Constant([1.0], order=math.inf), "order"),
        (lambda: Constant([1.0], order="two"), "order"),
        (lambda: TwoLinkParams(friction={"a": 0.0, "b": 0.0}), "friction"),
        (lambda: MultiSine(0.0, [10**400], [1.0]), "amplitudes"),
    ],
)
def test_found_failures_now_raise_parameter_errors(build: Callable[[], Any], match: str) -> None:
    """Inputs that used to raise OverflowError/ZeroDivisionError/KeyError (or give
    silently non-finite models) now raise a clear ValueError/TypeError."""
    with pytest.raises((ValueError, TypeError), match=match):
        build()


def test_second_mode_with_an_overflowing_stiffness() -> None:
    with pytest.raises(ValueError, match="second mode stiffness"):
        SecondMode(mass=1.0, frequency_hz=1e200)


def test_run_length_is_bounded() -> None:
    from piezodob.control import OpenLoop
    from piezodob.sim import Constant, simulate

    with pytest.raises(ValueError, match="ticks is too many"):
        simulate(PiezoActuator(), OpenLoop([0.0]), Constant([0.0]), 1e12)
    with pytest.raises(ValueError, match="n_sub must be <= 10000"):
        simulate(PiezoActuator(), OpenLoop([0.0]), Constant([0.0]), 0.01, n_sub=10**9)


# --- fit_pi ----------------------------------------------------------------------------
@st.composite
def vx_data(draw: st.DrawFn) -> tuple[Any, Any]:
    kind = draw(st.sampled_from(["plausible", "elements", "anything"]))
    if kind == "plausible":
        n = draw(st.integers(3, 40))
        v = np.sin(np.linspace(0.0, draw(st.floats(0.5, 20.0)), n)) * draw(st.floats(1e-3, 1e3))
        x = np.tanh(v) + draw(st.floats(-1e3, 1e3))
        return v, x
    if kind == "elements":
        shape = draw(st.one_of(st.integers(0, 12), st.tuples(st.integers(0, 6),
                                                             st.integers(1, 3))))
        els = st.one_of(st.floats(), special_floats)
        return (draw(hnp.arrays(np.float64, shape, elements=els)),
                draw(hnp.arrays(np.float64, shape, elements=els)))
    return draw(anything), draw(anything)


@FUZZ
@given(
    vx=vx_data(),
    n_operators=st.one_of(st.integers(-2, 12), st.integers(), st.sampled_from(HUGE_INTS[:4]),
                          anything),
    model=st.one_of(st.sampled_from(["classical", "asymmetric"]), anything),
    thresholds=st.one_of(st.none(), vector(0.0, 5.0)),
    n_deadzone=st.one_of(st.integers(0, 6), st.integers(), anything),
    dz_thresholds=st.one_of(st.none(), vector()),
)
@example(vx=(np.array([0.0, 1.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.2, 1.0])),
         n_operators=10**9, model="classical", thresholds=None, n_deadzone=4,
         dz_thresholds=None)
@example(vx=(np.array([0.0, 1.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.2, 1.0])),
         n_operators=2, model="asymmetric", thresholds=None, n_deadzone=10**12,
         dz_thresholds=None)
@example(vx=(np.array([0.0, 1.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.2, 1.0])),
         n_operators=2, model="asymmetric", thresholds=None, n_deadzone=4,
         dz_thresholds=[0, 10**400])
@example(vx=(np.array([-1e308, 1e308, -1e308]), np.array([0.0, 1.0, 0.2])),
         n_operators=2, model="classical", thresholds=None, n_deadzone=4, dz_thresholds=None)
@example(vx=(np.array([0.0, 3.1047976e81, 0.0]), np.array([1.72710099e-221, 0.0, 0.0])),
         n_operators=1, model="classical", thresholds=None, n_deadzone=4, dz_thresholds=None)
@example(vx=(np.array([1.0, 0.0, 1.0]), np.array([1.89615038e154, 0.0, 0.0])),
         n_operators=1, model="classical", thresholds=None, n_deadzone=4, dz_thresholds=None)
def test_fit_pi_accepts_or_raises_value_or_type_error(
        vx: tuple[Any, Any], n_operators: Any, model: Any, thresholds: Any, n_deadzone: Any,
        dz_thresholds: Any) -> None:
    v, x = vx
    fit = _check_outcome(lambda: fit_pi(v, x, n_operators, model, thresholds=thresholds,
                                        n_deadzone=n_deadzone, dz_thresholds=dz_thresholds))
    if fit is not None:
        rep = fit.report
        assert math.isfinite(rep.rms_error) and math.isfinite(rep.max_error)
        fit.model.inverse()  # invertible by construction


# --- command line ------------------------------------------------------------------------
def _one_line_error(capsys: pytest.CaptureFixture[str], rc: int) -> str:
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "Traceback" not in err
    lines = err.strip("\n").splitlines()
    assert len(lines) == 1, err
    return lines[0]


def _tracking_toml(tmp: Path, model_file: str) -> Path:
    f = tmp / f"with-{Path(model_file).stem}.toml"
    f.write_text(
        'name = "m"\nkind = "tracking"\nduration = 1.0\ncontrollers = ["ff"]\n'
        "[reference]\noffset_um = 150.0\namplitudes_um = [120.0]\nomegas = [3.0]\n"
        f"[model]\nfile = {json.dumps(model_file)}\n", encoding="utf-8")
    return f


def _cli_cases(tmp: Path) -> list[tuple[list[str], str]]:
    garbage = tmp / "garbage.toml"
    garbage.write_bytes(bytes(range(256)) * 4)
    deep = tmp / "deep.toml"
    deep.write_text("v = " + "[" * 5000 + "]" * 5000, encoding="utf-8")
    bigint = tmp / "bigint.toml"
    bigint.write_text('name = "x"\nkind = "tracking"\nduration = 1' + "0" * 5000 + "\n")
    latin1 = tmp / "latin1.csv"
    latin1.write_bytes("v,x\n0,0\n1,1 µm\n0,0.5\n".encode("latin-1"))
    bom_bad = tmp / "bom-bad.csv"
    bom_bad.write_bytes(b"\xef\xbb\xbfv,x\n0,0\n1,one\n0,0.5\n")
    longfield = tmp / "long.csv"
    longfield.write_text("v,x\n0," + "1" * 200_000 + "\n1,1\n0,0.5\n")
    as_list = tmp / "list.json"
    as_list.write_text("[1, 2, 3]\n")
    deep_json = tmp / "deep.json"
    deep_json.write_text("[" * 100_000 + "]" * 100_000)
    a_dir = tmp / "a-dir.csv"
    a_dir.mkdir()
    dir_toml = tmp / "a-dir.toml"
    dir_toml.mkdir()
    return [
        (["simulate", str(garbage), "--quick"], "garbage.toml"),
        (["simulate", str(deep), "--quick"], "nested too deeply"),
        (["simulate", str(bigint), "--quick"], "bigint.toml"),
        (["simulate", "sine", "--quick", "--set", "duration=" + "9" * 400], "duration"),
        (["identify", str(latin1)], "latin1.csv"),
        (["identify", str(bom_bad)], "line 3, column 'x'"),
        (["identify", str(longfield)], "line 2"),
        (["identify", str(a_dir)], "cannot read"),
        (["identify", str(tmp / "missing.csv")], "cannot read"),
        (["simulate", str(_tracking_toml(tmp, "list.json")), "--quick"], "JSON object"),
        (["simulate", str(_tracking_toml(tmp, "deep.json")), "--quick"], "nested too deeply"),
        (["simulate", str(_tracking_toml(tmp, str(a_dir))), "--quick"], "cannot read"),
        (["simulate", str(dir_toml), "--quick"], "no such scenario file"),
    ]


def test_cli_malformed_inputs_exit_2_with_one_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for argv, match in _cli_cases(tmp_path):
        line = _one_line_error(capsys, main(argv))
        assert match in line, (argv, line)


def test_cli_identify_with_too_many_operators_is_a_usage_error(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _, v = decreasing_triangle(-20.0, 120.0, n_cycles=2, period=2.0, Ts=1e-2)
    x = BoucWenHysteresis().apply(v)
    f = tmp_path / "data.csv"
    f.write_text("v,x\n" + "\n".join(f"{a:.17g},{b:.17g}" for a, b in zip(v, x, strict=True)))
    line = _one_line_error(capsys, main(["identify", str(f), "--operators", "1000000000"]))
    assert "n_operators" in line


def test_cli_identify_accepts_a_csv_with_a_bom(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _, v = decreasing_triangle(-20.0, 120.0, n_cycles=2, period=2.0, Ts=1e-2)
    x = BoucWenHysteresis().apply(v)
    f = tmp_path / "excel.csv"
    text = "v,x\n" + "\n".join(f"{a:.17g},{b:.17g}" for a, b in zip(v, x, strict=True)) + "\n"
    f.write_bytes(b"\xef\xbb\xbf" + text.encode("utf-8"))
    assert main(["identify", str(f), "--operators", "4", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["operators"] == 4


# --- atomic_write ------------------------------------------------------------------------
def test_atomic_write_keeps_the_previous_file_when_the_writer_fails(tmp_path: Path) -> None:
    target = tmp_path / "metrics.json"
    target.write_text('{"old": true}\n')

    def failing(tmp: str) -> None:
        with open(tmp, "w") as fh:
            fh.write('{"new": tr')  # half written, then the writer dies
            fh.flush()
            raise RuntimeError("disk on fire")

    with pytest.raises(RuntimeError, match="disk on fire"):
        atomic_write(target, failing)
    assert target.read_text() == '{"old": true}\n'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.json"]

    def interrupted(tmp: str) -> None:
        Path(tmp).write_text("partial")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(target, interrupted)
    assert target.read_text() == '{"old": true}\n'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.json"]

    atomic_write(target, lambda tmp: Path(tmp).write_text('{"new": true}\n'))
    assert target.read_text() == '{"new": true}\n'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.json"]
    assert (target.stat().st_mode & 0o777) == 0o644


def test_atomic_write_into_a_missing_directory_creates_nothing(tmp_path: Path) -> None:
    with pytest.raises(OSError):
        atomic_write(tmp_path / "no" / "file.txt", lambda tmp: Path(tmp).write_text("x"))
    assert list(tmp_path.iterdir()) == []


# --- interrupted reproduce -------------------------------------------------------------
PNG_END = b"IEND\xaeB`\x82"
SRC = Path(__file__).resolve().parents[1] / "src"


def _start_reproduce(out: Path) -> subprocess.Popen[bytes]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(SRC), env.get("PYTHONPATH", "")])
    return subprocess.Popen([sys.executable, "-m", "piezodob.cli", "reproduce", "--quick",
                             "--out", str(out)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, env=env)


def _wait_for(cond: Callable[[], bool], proc: subprocess.Popen[bytes],
              timeout: float = 60.0) -> bool:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if cond():
            return True
        if proc.poll() is not None:
            return cond()
        time.sleep(0.005)
    return False


def _kill(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.kill()  # SIGKILL: no cleanup handler runs
    proc.wait(timeout=30)


def _traces(out: Path) -> list[Path]:
    d = out / "traces"
    return [p for p in d.iterdir() if not p.name.endswith(".tmp")] if d.is_dir() else []


def _tmp_files(out: Path) -> list[Path]:
    return [p for p in out.rglob("*") if p.name.endswith(".tmp")]


def _check_complete(path: Path) -> None:
    """Raise AssertionError unless ``path`` is a complete output file."""
    data = path.read_bytes()
    assert data, f"{path} is empty"
    if path.suffix == ".json":
        json.loads(data)
    elif path.suffix == ".csv":
        text = data.decode("utf-8")
        assert text.endswith("\n"), f"{path}: truncated last line"
        n_cols = len(text.splitlines()[0].split(","))
        arr = np.genfromtxt(path, delimiter=",", skip_header=1, invalid_raise=True)
        arr = arr.reshape(-1, n_cols) if arr.ndim == 1 else arr
        assert arr.shape[1] == n_cols and arr.shape[0] >= 1, f"{path}: shape {arr.shape}"
        assert all(len(ln.split(",")) == n_cols for ln in text.splitlines())
    elif path.suffix == ".png":
        assert data.startswith(b"\x89PNG\r\n\x1a\n") and data.endswith(PNG_END), \
            f"{path}: not a complete PNG"
    elif path.suffix == ".html":
        assert data.decode("utf-8").rstrip().endswith("</html>"), f"{path}: truncated"
    else:
        raise AssertionError(f"unexpected output file {path}")


def test_check_complete_detects_truncated_files(tmp_path: Path) -> None:
    """The checks of the interrupted-run test do catch partial files."""
    bad = {"a.json": b'{"x": [1, 2', "b.csv": b"t,x\n0,1\n1,", "c.png": b"\x89PNG\r\n\x1a\nxx",
           "d.html": b"<html><body>", "e.csv": b"t,x\n0,1\n1,2,3\n"}
    for name, data in bad.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises((AssertionError, ValueError)):
            _check_complete(tmp_path / name)


def _staging(out: Path) -> list[Path]:
    return [p for p in out.glob(".staging-*") if p.is_dir()]


def _staged_trace(out: Path) -> bool:
    return any(any((d / "traces").glob("*.csv")) for d in _staging(out))


def _visible(out: Path) -> dict[str, bytes]:
    """The visible files of ``out`` (each checked complete) and their contents."""
    contents = {}
    for p in sorted(out.rglob("*")):
        rel = p.relative_to(out)
        if p.is_dir() or any(part.startswith(".") for part in rel.parts):
            continue
        _check_complete(p)
        contents[str(rel)] = p.read_bytes()
    return contents


def _check_manifest(out: Path) -> dict[str, bytes]:
    """``out`` holds exactly the set its manifest lists, byte for byte."""
    files = _visible(out)
    manifest = json.loads(files.pop("manifest.json"))
    assert set(manifest["files"]) == set(files), "files and manifest differ"
    for name, entry in manifest["files"].items():
        assert hashlib.sha256(files[name]).hexdigest() == entry["sha256"], name
    return files


@pytest.mark.parametrize("extra_delay", [0.0, 0.3])
def test_killed_reproduce_leaves_no_partial_set(tmp_path: Path, extra_delay: float) -> None:
    """SIGKILL while the outputs are staged: nothing of the run is visible in --out;
    the next run removes the dead run's staging directory and writes a complete set."""
    out = tmp_path / "out"
    proc = _start_reproduce(out)
    try:
        assert _wait_for(lambda: _staged_trace(out), proc), "no staged trace within 60 s"
        time.sleep(extra_delay)
    finally:
        _kill(proc)
    if _visible(out):  # the run had finished just before the kill: a complete set
        _check_manifest(out)
    else:
        assert not (out / "manifest.json").exists()
    proc = _start_reproduce(out)
    assert proc.wait(timeout=300) == 0
    assert not _staging(out) and not _tmp_files(out)
    assert "metrics.json" in _check_manifest(out)


def test_interrupted_rerun_keeps_the_previous_set(tmp_path: Path) -> None:
    """SIGKILL, SIGTERM or SIGINT during a rerun: --out keeps the previous complete set
    byte for byte, never a mix; SIGTERM and SIGINT also remove the staging directory."""
    out = tmp_path / "out"
    proc = _start_reproduce(out)
    assert proc.wait(timeout=300) == 0
    before = _check_manifest(out)
    assert "report.html" in before
    for sig, code in ((signal.SIGKILL, -signal.SIGKILL), (signal.SIGTERM, 143),
                      (signal.SIGINT, 130)):
        stale = set(_staging(out))  # left by the SIGKILL: removed by the next run
        proc = _start_reproduce(out)
        try:
            assert _wait_for(lambda s=stale: bool(set(_staging(out)) - s), proc), \
                "no staging directory"
            time.sleep(0.5)  # inside the identification or the simulations
            proc.send_signal(sig)
            assert proc.wait(timeout=120) == code
        finally:
            _kill(proc)
        assert _check_manifest(out) == before
        if sig != signal.SIGKILL:
            assert not _staging(out)


def test_a_second_run_into_one_directory_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "out"
    first = _start_reproduce(out)
    try:
        assert _wait_for(lambda: bool(_staging(out)), first), "first run did not start"
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join([str(SRC), env.get("PYTHONPATH", "")])
        second = subprocess.run([sys.executable, "-m", "piezodob.cli", "reproduce",
                                 "--out", str(out)], capture_output=True, text=True,
                                env=env, timeout=120)
        assert second.returncode == 2
        assert f"another piezodob run (pid {first.pid}) is writing here" in second.stderr
        assert first.wait(timeout=300) == 0
    finally:
        _kill(first)
    _check_manifest(out)
