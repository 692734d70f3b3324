"""`hw identify --dynamics` against the simulated PI controller: the servo's loop and
the open loop through the hysteresis inverse, the files, the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from piezodob.cli import main
from piezodob.experiments import identify_bench
from piezodob.experiments.modelio import load_all_dynamics, load_model, save_model
from piezodob.hw.axis import Axis
from piezodob.hw.client import connect
from piezodob.hw.workflows import identify_dynamics

from .conftest import make_server


@pytest.fixture(scope="module")
def model_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("hwdyn") / "model.json"
    save_model(identify_bench(quick=True), p)
    return p


def test_servo_on_identifies_the_controllers_servo(tmp_path: Path, model_file: Path) -> None:
    srv = make_server(speed=200.0)
    try:
        link = connect(*srv.address, client="builtin")
        out = identify_dynamics(Axis(link), tmp_path / "d", model_file, servo="on",
                                duration=2.0, band=(2.0, 50.0))
        link.close()
    finally:
        srv.stop()
    assert out.loop == "servo"
    files = {p.name for p in (tmp_path / "d").iterdir()}
    assert {"model.json", "record.csv", "report.json", "report.md"} <= files
    loops = load_all_dynamics(tmp_path / "d" / "model.json")
    g, info = loops["servo"]
    # a servo with an integrator: unit gain at DC, within the fit's error
    assert abs(g.dc_gain - 1.0) < 0.05
    assert info["servo"] == "on" and info["controller"]
    # the hysteresis model is the one given
    assert load_model(tmp_path / "d" / "model.json").thresholds.tolist() == load_model(
        model_file).thresholds.tolist()
    rep = json.loads((tmp_path / "d" / "report.json").read_text())
    assert rep["loop"] == "servo" and rep["model_written"]


def test_the_cli_servo_off_and_its_errors(tmp_path: Path, model_file: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    srv = make_server(speed=200.0)
    try:
        host, port = srv.address
        base = ["hw", "identify", "--host", host, "--port", str(port), "--dynamics",
                "--client", "builtin"]
        assert main([*base]) == 2  # no model file
        assert "needs --model-file" in capsys.readouterr().err
        rc = main([*base, "--model-file", str(model_file), "--out", str(tmp_path / "o"),
                   "--duration", "2", "--band", "2:100", "--amplitude", "40",
                   "--accept-poor-fit", "--json"])
        assert rc == 0
        rep = json.loads(capsys.readouterr().out)
    finally:
        srv.stop()
    assert rep["loop"] == "open-loop" and rep["identified_from"]["servo"] == "off"
    assert "open-loop" in load_all_dynamics(tmp_path / "o" / "model.json")
