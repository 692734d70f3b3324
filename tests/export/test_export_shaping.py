"""The C export of the reference-shaping wrappers (issue 25): a Shaped controller (the
table baked into PZD_PARAMS) and a Repetitive one, compiled with the system C compiler
under the strict flags in both precisions, run through software in the loop in the
simulator: bit for bit against the engine (double).  Skipped without a compiler."""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from piezodob.cli import main
from piezodob.control import FeedforwardTable, Repetitive, Shaped, load_table, save_table
from piezodob.experiments.registry import build_controller, probe_model
from piezodob.export import c_sources, export_c
from piezodob.export.csource import real_literal
from piezodob.export.sil import STRICT_FLAGS, CController, c_compiler, compile_shared
from piezodob.plants import PiezoActuator
from piezodob.sim import MultiSine, SensorFault, simulate

CC = c_compiler()
pytestmark = pytest.mark.skipif(CC is None, reason="no C compiler (cc, gcc, clang) on PATH")
N_RC = 200
W = 2 * np.pi / (N_RC * 1e-3)
REF = MultiSine(120e-6, [100e-6, 20e-6], [W, 3 * W], [-np.pi / 2, 0.3])


def _table(periodic: bool) -> FeedforwardTable:
    rng = np.random.default_rng(3)
    return FeedforwardTable(rng.normal(size=(150, 3)) * [2e-7, 1e-4, 0.1], 1e-3, periodic,
                            {"method": "test"})


def _cases():
    pid = build_controller("pid-ff", probe_model())
    smc = build_controller("mdob-smc1", probe_model())
    adrc = build_controller("adrc1-ff", probe_model())
    return {"shaped-pid-ff": Shaped(pid, _table(True)),
            "shaped-adrc1-ff": Shaped(adrc, _table(False)),
            "rc-mdob-smc1": Repetitive(smc, N_RC, gain=0.3, lead=1),
            "rc-pid-ff": Repetitive(pid, N_RC, gain=0.3, lead=2, q=(0.1, 0.2, 0.4, 0.2, 0.1))}


CASES = _cases()


def _write(d: Path, files: dict[str, str]) -> None:
    for fname, text in files.items():
        (d / fname).parent.mkdir(parents=True, exist_ok=True)
        (d / fname).write_text(text)


@pytest.mark.parametrize("case", list(CASES))
def test_exported_wrapper_is_the_engine_bit_for_bit(tmp_path: Path, case: str) -> None:
    """The export, loaded with ctypes as a controller of the simulator (faults
    included: a NaN burst, a dropout), gives the engine's voltages, positions and
    signals bit for bit; r_shaped differs from the target (the shaping is on)."""
    ctrl = CASES[case]
    if isinstance(ctrl, Shaped):  # a table as a learning run leaves it: through its file
        save_table(ctrl.table, tmp_path / "table.json")
        ctrl = Shaped(ctrl.inner, load_table(tmp_path / "table.json"))
        assert ctrl.params().tobytes() == CASES[case].params().tobytes()
    d = tmp_path / case
    d.mkdir()
    _write(d, c_sources(ctrl, case.split("-", 1)[1]))
    lib = compile_shared(d, d / "lib.so")
    c = CController(lib, ctrl.params().size, ctrl.initial_state().size, ctrl.signal_names,
                    ctrl.Ts)
    faults = [SensorFault("nan", 0.3, 0.33), SensorFault("dropout", 0.5, 0.52)]
    a = simulate(PiezoActuator(), ctrl, REF, 0.9, faults=faults)
    b = simulate(PiezoActuator(), c, REF, 0.9, faults=faults)
    assert a.params["engine"] == "compiled" and b.params["engine"] == "python"
    assert a.v.tobytes() == b.v.tobytes() and a.x.tobytes() == b.x.tobytes()
    for s in ctrl.signal_names:
        assert a.signals[s].tobytes() == b.signals[s].tobytes(), s
    assert not np.array_equal(a.signals["r_shaped"], a.reference)
    text = (d / "piezodob_ctrl.c").read_text()
    assert "pzd_law_shaping.h: piezodob's engine source, verbatim" in text
    assert re.search(r"pzd_shape_(table|repetitive)\(q, s->x", text)
    # the whole parameter vector, the table included, is baked in
    baked = re.findall(r"-?PZD_K\([^)]*\)", text.split("const pzd_params_t PZD_PARAMS")[1]
                       .split("};")[0])
    assert baked == [real_literal(v) for v in ctrl.params()]


@pytest.mark.parametrize("case", ["shaped-pid-ff", "rc-mdob-smc1"])
def test_exported_wrapper_compiles_strictly_in_both_precisions(tmp_path: Path,
                                                                case: str) -> None:
    import shutil

    ctrl = CASES[case]
    d = tmp_path / case
    d.mkdir()
    _write(d, c_sources(ctrl, case.split("-", 1)[1]))
    compilers = [CC, *(c for c in (shutil.which("gcc"), shutil.which("clang")) if c)]
    for cc in dict.fromkeys(compilers):
        for real in ("double", "float"):
            r = subprocess.run([cc, *STRICT_FLAGS, "-O2", f"-DPZD_REAL={real}", "-c",
                                "piezodob_ctrl.c", "-o", "/dev/null"], cwd=d,
                               capture_output=True, text=True, check=False)
            assert r.returncode == 0, (cc, real, r.stderr)
    cf = CController(compile_shared(d, d / "lib_float.so", real="float"),
                     ctrl.params().size, ctrl.initial_state().size, ctrl.signal_names,
                     ctrl.Ts, real="float")
    a = simulate(PiezoActuator(), ctrl, REF, 0.6)
    b = simulate(PiezoActuator(), cf, REF, 0.6)
    # single precision (every parameter, state and sample rounded to float; the DAC's
    # rounding and the sliding mode amplify a difference to volts at times): it tracks as
    # well as the double build, within 10 % and 1 nm RMS
    rms_d = float(np.sqrt(np.mean((a.x - a.reference) ** 2)))
    rms_f = float(np.sqrt(np.mean((b.x - b.reference) ** 2)))
    assert rms_f <= 1.1 * rms_d + 1e-9, (rms_f, rms_d)


def test_export_command_feedforward_and_rc(tmp_path: Path, capsys) -> None:
    """`export-c --feedforward FILE` and `--rc-period-ticks N --rc-gain G --rc-lead L`:
    the files, export.json's shaping record, the same parameters as the objects; bad
    input exits 2 with one line."""
    from piezodob.experiments.modelio import save_model

    t = _table(True)
    save_table(t, tmp_path / "ff.json")
    save_model(probe_model(), tmp_path / "model.json")
    model = ["--model", str(tmp_path / "model.json")]  # not the bench's identification
    out = tmp_path / "ff"
    assert main(["export-c", "--controller", "pid-ff", *model, "--feedforward",
                 str(tmp_path / "ff.json"), "--out", str(out)]) == 0
    info = json.loads((out / "export.json").read_text())
    assert info["shaping"]["kind"] == "shaped" and info["shaping"]["n_rows"] == 150
    text = (out / "piezodob_ctrl.c").read_text()
    baked = re.findall(r"-?PZD_K\([^)]*\)", text.split("const pzd_params_t PZD_PARAMS")[1]
                       .split("};")[0])
    assert baked[-t.delta.size:] == [real_literal(v) for v in t.delta.ravel()]
    assert "Reference shaping" in (out / "README.md").read_text()
    out = tmp_path / "rc"
    assert main(["export-c", "--controller", "mdob-smc1", *model, "--rc-period-ticks", "500",
                 "--rc-gain", "0.25", "--rc-lead", "2", "--out", str(out)]) == 0
    info = json.loads((out / "export.json").read_text())
    assert info["shaping"] == {"kind": "repetitive", "period_ticks": 500, "gain": 0.25,
                               "lead": 2, "q": [0.25, 0.5, 0.25], "limit": 10e-6}
    capsys.readouterr()
    for argv, msg in (
            (["--feedforward", str(tmp_path / "missing.json")], "missing.json"),
            (["--rc-period-ticks", "1"], "period_ticks"),
            (["--rc-gain", "0.5"], "need its period"),
            (["--rc-period-ticks", "100", "--feedforward", str(tmp_path / "ff.json")],
             "cannot be exported together"),
            (["--Ts", "2e-3", "--feedforward", str(tmp_path / "ff.json")], "period")):
        assert main(["export-c", "--controller", "pid-ff", *model, *argv, "--out",
                     str(tmp_path / "bad")]) == 2, argv
        err = capsys.readouterr().err
        assert msg in err and err.count("\n") == 1, (argv, err)
    with pytest.raises(Exception, match="FeedforwardTable"):
        export_c("pid-ff", tmp_path / "w", model=probe_model(), feedforward=np.zeros((3, 3)))
