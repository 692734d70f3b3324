"""``piezodob learn``: outputs, ``--json``'s shape, exit 2 on bad input (quick runs)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from piezodob.cli import main
from piezodob.control.dynamics import DynamicsModel

#: a rough model of a fast tracking loop (unit DC gain); the CLI takes it with --model
ROUGH = DynamicsModel(num=(0.7,), den=(1.0, -0.3), delay=0, Ts=1e-3)


@pytest.fixture(scope="module")
def model_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A model file (modelio's format) holding the loop dynamics of dob-smc."""
    from piezodob.experiments.modelio import save_model
    from piezodob.experiments.registry import probe_model

    p = tmp_path_factory.mktemp("model") / "model.json"
    save_model(probe_model(), p, dynamics={"dob-smc": ROUGH})
    return p


def _err(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


def test_learn_json_and_outputs(tmp_path: Path, model_file: Path,
                                capsys: pytest.CaptureFixture[str]) -> None:
    from piezodob.control.shaping import load_table

    out = tmp_path / "out"
    rc = main(["learn", "triangle", "--controller", "dob-smc", "--iterations", "2",
               "--quick", "--model", str(model_file), "--out", str(out), "--json"])
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    assert d["scenario"] == "triangle" and d["controller"] == "dob-smc"
    assert [it["iteration"] for it in d["iterations"]] == [0, 1, 2]
    for it in d["iterations"]:
        assert isinstance(it["rms_error_um"], float) and isinstance(it["max_error_um"], float)
        assert "lines" in it  # the scan metrics simulate gives a triangle
    assert d["iterations"][2]["rms_error_um"] < d["iterations"][0]["rms_error_um"]
    assert d["convergence"]["robust"] is True and d["model_source"] == "given"
    names = {p.name for p in out.iterdir()}
    assert {"feedforward.json", "metrics.json", "table.md", "report.html"} <= names
    table = load_table(out / "feedforward.json")
    assert table.meta["controller"] == "dob-smc" and not table.periodic
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") == 3 and "src='http" not in html
    m = json.loads((out / "metrics.json").read_text())
    assert m["iterations"] == d["iterations"]


def test_learn_prints_the_error_per_iteration(tmp_path: Path, model_file: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["learn", "triangle", "--controller", "dob-smc", "--iterations", "1",
               "--quick", "--model", str(model_file), "--out", str(tmp_path / "o")])
    assert rc == 0
    text = capsys.readouterr().out
    assert "| trial | RMS [µm] |" in text and "convergence check" in text


@pytest.mark.parametrize(("argv", "word"), [
    (["--iterations", "0"], "iterations"),
    (["--gain", "2.5"], "gain"),
    (["--method", "lms"], "invalid choice"),
    (["--law", "x"], "invalid choice"),
    (["--set", "nope=1"], "nope"),
])
def test_learn_bad_input_exits_2(argv: list[str], word: str, tmp_path: Path,
                                 model_file: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["learn", "triangle", "--controller", "dob-smc", "--quick", "--model",
               str(model_file), "--out", str(tmp_path / "o"), *argv])
    assert rc == 2
    assert word in _err(capsys)


def test_learn_bad_scenario_controller_model(tmp_path: Path, model_file: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    base = ["--quick", "--out", str(tmp_path / "o")]
    assert main(["learn", "identification", "--controller", "dob-smc", *base]) == 2
    assert "tracking scenario" in _err(capsys)
    assert main(["learn", "triangle", "--controller", "lqr", "--model", str(model_file),
                 *base]) == 2
    assert "unknown controller" in _err(capsys)
    assert main(["learn", "triangle", "--controller", "pid-ff", "--model", str(model_file),
                 *base]) == 2
    assert "no dynamics of loop 'pid-ff'" in _err(capsys)
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    assert main(["learn", "triangle", "--controller", "dob-smc", "--model", str(bad),
                 *base]) == 2
    assert "bad.json" in _err(capsys)
    assert main(["learn", "triangle", "--controller", "dob-smc", "--model",
                 str(tmp_path / "missing.json"), *base]) == 2
    assert "missing.json" in _err(capsys)
    assert not (tmp_path / "o").exists()


def test_simulate_replays_the_learned_table(tmp_path: Path, model_file: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    """`simulate --feedforward FILE` runs the controller with the learned table: the same
    scenario, the same bench, another noise realisation, so about the learned error."""
    out = tmp_path / "out"
    assert main(["learn", "triangle", "--controller", "dob-smc", "--iterations", "3",
                 "--quick", "--model", str(model_file), "--out", str(out), "--json"]) == 0
    learned = json.loads(capsys.readouterr().out)
    assert main(["simulate", "triangle", "--quick", "--controller", "dob-smc",
                 "--feedforward", str(out / "feedforward.json"), "--json"]) == 0
    m = json.loads(capsys.readouterr().out)["scenarios"]["triangle"]["controllers"]["dob-smc"]
    best = learned["iterations"][learned["best_iteration"]]["rms_error_um"]
    assert m["rms_error_um"] < 0.5 * learned["iterations"][0]["rms_error_um"]
    assert abs(m["rms_error_um"] - best) < 0.5 * best
