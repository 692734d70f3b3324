"""`piezodob identify --dynamics`: a loop of a scenario's bench into model.json."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from piezodob.cli import main
from piezodob.experiments import identify_bench
from piezodob.experiments.modelio import load_all_dynamics, load_dynamics, save_model


@pytest.fixture(scope="module")
def scenario(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("dyn")
    save_model(identify_bench(quick=True), d / "pi.json")
    text = (Path(__file__).parents[2] / "src/piezodob/experiments/scenarios/"
            "triangle-resonant.toml").read_text()
    text = text.replace('kind = "classical"', 'kind = "classical"\nfile = "pi.json"')
    (d / "res.toml").write_text(text.replace('name = "triangle-resonant"', 'name = "res"'))
    return d / "res.toml"


def test_identify_dynamics_writes_then_merges(scenario: Path, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "model.json"
    args = ["identify", "--dynamics", str(scenario), "--duration", "2", "--band", "2:100",
            "--out", str(out), "--json"]
    assert main([*args, "--controller", "mdob-smc1"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["loop"] == "mdob-smc1" and rep["written"] == str(out)
    assert rep["identified_from"]["scenario"] == "res"
    assert rep["identified_from"]["plant"]["mode"]["sensed"] == "payload"
    g = load_dynamics(out, "mdob-smc1")
    assert abs(g.dc_gain - 1.0) < 0.1  # a tracking loop: unit gain at DC within its error
    assert main([*args, "--controller", "pid-ff"]) == 0  # merged beside it
    capsys.readouterr()
    assert sorted(load_all_dynamics(out)) == ["mdob-smc1", "pid-ff"]


@pytest.mark.parametrize("extra, match", [
    (["--controller", "nope"], "--controller: expected open-loop or one of"),
    (["--band", "5:1"], "--band: expected LO:HI with 0 < LO < HI"),
    (["--amplitude", "-1"], "--amplitude must be > 0"),
])
def test_bad_options_exit_2_with_one_line(scenario: Path, extra: list[str],
                                          capsys: pytest.CaptureFixture[str],
                                          match: str) -> None:
    assert main(["identify", "--dynamics", str(scenario), *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert match in err and "\n" not in err
