"""The piezodob command, run for real (quick mode, temporary directories)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from piezodob.cli import main
from piezodob.hysteresis import BoucWenHysteresis, decreasing_triangle
from piezodob.report.reproduce import LOOP_FIGURES as ANALYSIS_FIGURES

CONTROLLERS = {"ff", "pid-ff", "smc", "dob-smc", "mdob-smc", "adrc-ff", "adrc1-ff", "mdob-smc1"}
WINDOWS = {"force-dob-late": {"before_force", "force_no_dob", "force_dob"},
           "force-dob-on": {"before_force", "during_force", "after_force"}}


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict, int]:
    out = tmp_path_factory.mktemp("reproduce")
    rc = main(["reproduce", "--quick", "--out", str(out)])
    return out, json.loads((out / "metrics.json").read_text()), rc


def test_reproduce_writes_every_output(quick_run) -> None:
    out, _, rc = quick_run
    assert rc == 0
    names = {p.name for p in (out / "figures").iterdir()}
    for fig in ("fig08_identification.png", "fig09_sine.png", "fig10_multisine.png",
                "fig11_control_input.png", "fig12_force_dob_late.png",
                "fig13_force_dob_on.png", "comparison.png"):
        assert fig in names
    traces = {p.name for p in (out / "traces").iterdir()}
    assert traces == {"sine.csv", "multisine.csv", "force-dob-late.csv", "force-dob-on.csv",
                      "triangle.csv", "staircase.csv"}
    html = (out / "report.html").read_text()
    # the scanning scenarios' line and step metrics are in the report
    for row in ("usable part of the lines: RMS", "slowest settling into ±10 nm",
                "largest overshoot"):
        assert row in html
    # the paper's 7 figures and the loop analysis (its figures also beside the report)
    assert {f"analysis-{f}.png" for f in ANALYSIS_FIGURES} <= names
    assert html.count("data:image/png;base64,") == 7 + len(ANALYSIS_FIGURES)
    assert "Loop analysis: mdob-smc" in html
    assert "src='http" not in html  # self-contained
    assert not [p for p in out.rglob("*.tmp")]
    import piezodob

    # the header names the package's version, and the metrics schema's as such
    assert f"<p>piezodob {piezodob.__version__} (metrics schema " in html


def test_metrics_schema(quick_run) -> None:
    _, m, _ = quick_run
    assert m["version"] == 1 and m["quick"] is True
    ident = m["scenarios"]["identification"]
    for key in ("fit_rms_pct", "fit_max_pct", "validation_rms_pct",
                "hysteresis_pct_open_loop", "hysteresis_pct_compensated"):
        assert isinstance(ident[key], float)
    for name in ("sine", "multisine", "force-dob-late", "force-dob-on", "triangle",
                 "staircase"):
        ctrls = m["scenarios"][name]["controllers"]
        assert set(ctrls) == CONTROLLERS
        for c in ctrls.values():
            for key in ("rms_error_um", "max_error_um", "rms_error_pct", "rms_voltage_v",
                        "chattering_v"):
                assert isinstance(c[key], float) and c[key] >= 0
            assert set(c["windows"]) == WINDOWS.get(name, set())
            for w in c["windows"].values():
                assert set(w) == {"rms_error_um", "max_error_um"}
            assert ("lines" in c) == (name == "triangle")
            assert ("steps" in c) == (name == "staircase")
    assert set(m["error_budget"]["scenarios"]) == {"sine", "force-dob-on"}


def test_quick_metrics_show_what_the_paper_claims(quick_run) -> None:
    _, m, _ = quick_run
    ident = m["scenarios"]["identification"]
    assert ident["fit_rms_pct"] <= 1.0
    assert ident["validation_rms_pct"] <= 1.5
    assert ident["hysteresis_pct_open_loop"] >= 5 * ident["hysteresis_pct_compensated"]
    late = m["scenarios"]["force-dob-late"]["controllers"]["mdob-smc"]["windows"]
    assert late["force_dob"]["rms_error_um"] <= late["force_no_dob"]["rms_error_um"] / 5
    on = m["scenarios"]["force-dob-on"]["controllers"]
    w = on["mdob-smc"]["windows"]
    assert w["during_force"]["rms_error_um"] <= 2 * w["before_force"]["rms_error_um"]
    smc_during = on["smc"]["windows"]["during_force"]["rms_error_um"]
    assert w["during_force"]["rms_error_um"] * 5 <= smc_during


def test_fault_scenarios_in_metrics(quick_run) -> None:
    # every fault run completes with a finite, in-limits voltage, detects exactly the
    # injected faults (stuck: after its 20 ms detection time at the latest, sooner when
    # the model's implausibility test catches it: 200 injected, 181 to 197 detected) and
    # recovers within 0.3 s
    _, m, _ = quick_run
    expected = {"faults-nan": {"nan": 50}, "faults-dropout": {"dropout": 50},
                "faults-stuck": {"stuck": 181}, "faults-spike": {"spike": 10},
                "faults-saturation": {}}
    assert set(m["faults"]) == set(expected)
    for scen, ctrls in m["faults"].items():
        assert set(ctrls) == {"smc", "dob-smc", "mdob-smc"}
        for r in ctrls.values():
            assert r["v_finite"] and r["v_within_limits"]
            counts = {k: v for k, v in r["counts"].items() if v}
            if scen == "faults-stuck":
                assert set(counts) == {"stuck"} and 181 <= counts["stuck"] <= 197
            else:
                assert counts == expected[scen]
            assert r["recovery_s"] is not None and r["recovery_s"] <= 0.3


def test_scenarios_lists_builtins(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["scenarios"]) == 0
    out = capsys.readouterr().out
    for name in ("identification", "sine", "multisine", "force-dob-late", "force-dob-on"):
        assert name in out


def test_console_script_exit_code_on_bad_scenario() -> None:
    p = subprocess.run([sys.executable, "-m", "piezodob.cli", "simulate", "no-such"],
                       capture_output=True, text=True, check=False)
    assert p.returncode == 2
    assert "unknown scenario 'no-such'" in p.stderr
    assert "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1


def _err(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    return err


def test_unknown_controller(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "sine", "--quick", "--controller", "lqr"]) == 2
    assert "unknown controller 'lqr'" in _err(capsys)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ('name = "x"\nkind = "tracking"\nduration = = 3\n', "line 3"),
        ('name = "x"\nkind = "tracking"\nduration = -1.0\n', "key 'duration'"),
        ('name = "x"\nkind = "tracking"\ncolour = 1\n', "unknown key 'colour'"),
        ('name = "x"\nkind = "tracking"\nduration = 1.0\ncontrollers = ["smc"]\n',
         "missing key 'reference'"),
        ('name = "x"\nkind = "tracking"\nduration = 1.0\ncontrollers = ["smc"]\n'
         '[reference]\noffset_um = 1\namplitudes_um = [1]\nomegas = ["fast"]\n',
         "key 'reference.omegas'"),
        ("", "empty scenario file"),
    ],
)
def test_bad_toml(tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str,
                  match: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text)
    assert main(["simulate", str(f), "--quick"]) == 2
    err = _err(capsys)
    assert match in err and "bad.toml" in err


def test_bad_set_value(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "sine", "--quick", "--set", "force.magnitude_n=strong"]) == 2
    assert "force.magnitude_n" in _err(capsys)


def test_simulate_with_set_and_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["simulate", "force-dob-on", "--quick", "--controller", "mdob-smc",
               "--set", "force.magnitude_n=1.5", "--json", "--out", str(tmp_path)])
    assert rc == 0
    printed = json.loads(capsys.readouterr().out)
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert printed == saved
    assert set(saved["scenarios"]["force-dob-on"]["controllers"]) == {"mdob-smc"}
    assert (tmp_path / "force-dob-on.csv").exists()


def test_simulate_a_staircase_reports_its_steps(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["simulate", "staircase", "--quick", "--controller", "mdob-smc1", "--json"])
    assert rc == 0
    m = json.loads(capsys.readouterr().out)["scenarios"]["staircase"]["controllers"]
    steps = m["mdob-smc1"]["steps"]
    assert steps["n_steps"] == len(steps["steps"]) == 6
    assert {"settling_time_abs_s", "settling_time_rel_s", "overshoot_um"} <= set(steps)
    assert main(["simulate", "triangle", "--quick", "--controller", "mdob-smc1"]) == 0
    table = capsys.readouterr().out
    assert "| usable part of the lines: RMS [µm] |" in table


def _write_csv(path: Path, rows: str) -> Path:
    path.write_text(rows)
    return path


@pytest.mark.parametrize(
    ("content", "match"),
    [
        ("", "empty file"),
        ("t,volts,x\n0,1,2\n", "missing column 'v'"),
        ("v,x\n0,1\n1,abc\n2,3\n", "line 3, column 'x': not a number"),
        ("v,x\n0,1\n1,nan\n2,3\n", "line 3, column 'x'"),
        ("v,x\n0,1\n1\n", "line 3: 1 cells"),
        ("v,x\n0,1\n1,2\n", "at least 3"),
        ("v,x\n0,0\n1,1\n2,2\n3,3\n", "no reversal"),
    ],
)
def test_identify_bad_csv(tmp_path: Path, capsys: pytest.CaptureFixture[str], content: str,
                          match: str) -> None:
    f = _write_csv(tmp_path / "data.csv", content)
    assert main(["identify", str(f)]) == 2
    err = _err(capsys)
    assert match in err and "data.csv" in err


def test_identify_writes_model_and_simulate_uses_it(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _, v = decreasing_triangle(-20.0, 120.0, 4, 2.0, 1e-3)
    x = BoucWenHysteresis().apply(v)
    data = np.column_stack([np.arange(v.size) * 1e-3, v, x])
    csv = tmp_path / "meas.csv"
    np.savetxt(csv, data, delimiter=",", header="t,v,x", comments="")
    model = tmp_path / "model.json"
    assert main(["identify", str(csv), "--operators", "8", "--out", str(model),
                 "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["operators"] == 8 and report["rms_error_pct"] < 1.0
    saved = json.loads(model.read_text())
    assert saved["schema"] == "piezodob.model/2" and saved["type"] == "classical"
    assert saved["units"] == {"input": "V", "output": "m"} and saved["lag"]["samples"] == 0
    assert saved["input_range"] == [float(v.min()), float(v.max())]
    scen = tmp_path / "mine.toml"
    scen.write_text('name = "mine"\nkind = "tracking"\nduration = 1.0\n'
                    'controllers = ["ff"]\n[reference]\noffset_um = 150.0\n'
                    'amplitudes_um = [100.0]\nomegas = [3.0]\n[model]\nfile = "model.json"\n')
    assert main(["simulate", str(scen), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["scenarios"]["mine"]["controllers"]["ff"]["rms_error_um"] < 30.0


def test_model_file_of_another_schema(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "model.json").write_text(json.dumps({"schema": "piezodob.model/99"}))
    scen = tmp_path / "mine.toml"
    scen.write_text('name = "mine"\nkind = "tracking"\nduration = 1.0\n'
                    'controllers = ["ff"]\n[reference]\noffset_um = 150.0\n'
                    'amplitudes_um = [100.0]\nomegas = [3.0]\n[model]\nfile = "model.json"\n')
    assert main(["simulate", str(scen)]) == 2
    assert "key 'schema'" in _err(capsys)


def test_usage_errors(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["frobnicate"]) == 2
    assert "invalid choice" in _err(capsys)
    assert main(["identify", "x.csv", "--operators", "0"]) == 2
    assert "--operators must be >= 1" in _err(capsys)


def test_unusable_out_is_refused_before_any_work(tmp_path: Path, capsys) -> None:
    """Issue 11 items 7 and 11: --out is checked first (no simulation runs)."""
    import time

    a_file = tmp_path / "f.txt"
    a_file.write_text("x")
    for argv, msg in [
        (["simulate", "sine", "--out", ""], "--out must not be empty"),
        (["reproduce", "--out", str(a_file)], "exists and is not a directory"),
        (["simulate", "sine", "--out", str(a_file / "sub")], "is not a writable directory"),
        (["identify", "missing.csv", "--out", "/dev/null"], "exists and is not a regular "
         "file"),
    ]:
        t0 = time.monotonic()
        assert main(argv) == 2
        assert msg in capsys.readouterr().err
        assert time.monotonic() - t0 < 1.0


def test_controller_options_on_an_identification_scenario_are_refused(capsys) -> None:
    assert main(["simulate", "identification", "--controller", "ff"]) == 2
    assert "is an identification scenario: it runs no controller" in capsys.readouterr().err


@pytest.mark.parametrize(("override", "message"), [
    ("reference.amplitudes_um=[1e300]", "'reference.amplitudes_um': 1e+300 is not physical "
     "for a piezo bench; allowed |value| <= 1e+06 um (1 m)"),
    ("force.magnitude_n=-1e200", "'force.magnitude_n': -1e+200 is not physical"),
    ("bench.Ts=30", "'bench.Ts': 30 is not physical for a piezo bench; allowed |value| <= 1 s"),
    ("duration=0.3", "key 'duration': must be > 0.5 s (the metrics skip the first 0.5 s), "
     "got 0.3"),
])
def test_absurd_values_are_refused_without_numpy_warnings(override: str, message: str,
                                                          capsys) -> None:
    """Issue 11 item 9 / issue 12 item 10: values that cannot be physical get a one-line
    error naming the key, not numpy overflow warnings."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert main(["simulate", "sine", "--quick", "--set", override]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1, err


def test_version_quiet_and_module_entry(capsys) -> None:
    """Issue 12, item 10: ``--version``, ``--quiet`` and ``python -m piezodob``."""
    import piezodob

    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"piezodob {piezodob.__version__}"
    assert main(["--quiet", "scenarios"]) == 0
    assert "sine" in capsys.readouterr().out
    p = subprocess.run([sys.executable, "-m", "piezodob", "--version"], capture_output=True,
                       text=True, check=False)
    assert p.returncode == 0 and p.stdout.strip() == f"piezodob {piezodob.__version__}"


def test_a_closed_pipe_is_not_an_error() -> None:
    p = subprocess.Popen([sys.executable, "-m", "piezodob", "scenarios"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert p.stdout is not None and p.stderr is not None
    p.stdout.read(5)
    p.stdout.close()  # the reader goes away, as `| head -c 5` does
    rc = p.wait(timeout=60)
    err = p.stderr.read().decode()
    assert rc in (0, 141) and "error" not in err, (rc, err)


@pytest.mark.parametrize(("signal_error", "error", "code"), [
    ("term", ImportError("initialization failed"), 143),
    ("int", ImportError("initialization failed"), 130),
    ("term", OSError("interrupted write"), 143),
])
def test_a_signal_surfacing_as_another_error_is_an_interruption(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
        signal_error: str, error: Exception, code: int) -> None:
    """A SIGTERM/SIGINT that lands inside the import of a compiled module surfaces as
    that module's ``ImportError: initialization failed`` (seen with a lazy ``import
    scipy.optimize`` during ``reproduce``); with the interrupt as its context it exits
    as interrupted (143/130), not as an internal error (1)."""
    from piezodob import cli

    def dispatch(args: object) -> int:
        try:
            raise cli._Terminated if signal_error == "term" else KeyboardInterrupt
        except KeyboardInterrupt:
            raise error  # noqa: B904 - the interrupt is its context, as in an import

    monkeypatch.setattr(cli, "_dispatch", dispatch)
    assert main(["scenarios"]) == code
    err = capsys.readouterr().err
    assert "interrupted" in err and "internal error" not in err


def test_an_error_without_a_signal_behind_it_stays_an_internal_error(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    from piezodob import cli

    def dispatch(args: object) -> int:
        raise ImportError("initialization failed")

    monkeypatch.setattr(cli, "_dispatch", dispatch)
    assert main(["scenarios"]) == 1
    assert "internal error (ImportError: initialization failed)" in capsys.readouterr().err


def test_the_tuned_table_says_when_no_gains_ship() -> None:
    """An empty shipped table is the controller's defaults: reproduce runs nothing twice
    and its table says that none ship, instead of an empty table."""
    from piezodob.report.html import tuned_table

    text = tuned_table({"tuned": {"scenarios": {}}, "scenarios": {}})
    assert "none shipped" in text and "--gains tuned runs the defaults" in text
