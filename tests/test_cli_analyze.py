"""piezodob analyze: margins as JSON, one-line errors, the report's files."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from piezodob.cli import main

pytest.importorskip("control")


def test_json_prints_one_object_of_margins(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["analyze", "sine", "--controller", "mdob-smc1", "--json"]) == 0
    out = capsys.readouterr().out
    d = json.loads(out)
    assert {"scenario", "controller", "gains", "Ts", "plant", "delay", "told_delay",
            "nominal", "corners", "delayed", "corners_delayed", "worst"} <= set(d)
    assert len(d["corners"]) == len(d["corners_delayed"]) == 8
    for m in (d["nominal"], d["delayed"], *d["corners"], *d["corners_delayed"], d["worst"]):
        assert {"phase_margin_deg", "gain_margin", "delay_margin_samples",
                "spectral_radius", "stable"} <= set(m)
    assert d["nominal"]["stable"] is True
    # two corners of mdob-smc1 do not survive the unannounced sample (theory §18)
    assert d["worst"]["stable"] is False and d["delayed"]["stable"] is True
    # an unstable loop has no delay margin: none is printed for it, nor for the worst
    for m in (*d["corners_delayed"], d["worst"]):
        if not m["stable"]:
            assert m["delay_margin_samples"] is None


def test_a_delay_the_controller_is_told_is_not_called_unannounced(
        capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["analyze", "sine", "--controller", "mdob-smc1", "--set",
                 "bench.told_delay=true", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["told_delay"] == 1 and d["delayed"] is None and d["corners_delayed"] is None


@pytest.mark.parametrize(("argv", "what"), [
    (["analyze", "sine", "--controller", "nope"], "--controller nope"),
    (["analyze", "sine", "--controller", "ff"], "--controller ff"),
    (["analyze", "no-such-scenario", "--controller", "pid-ff"], "no-such-scenario"),
    (["analyze", "identification", "--controller", "pid-ff"], "tracking scenario"),
    (["analyze", "sine", "--controller", "pid-ff", "--gains", "GAINS"], "unknown gain 'nope'"),
    (["analyze", "sine", "--controller", "smc", "--gains", "PID"], "no [gains.smc] table"),
    (["analyze", "sine", "--controller", "pid-ff", "--set", "plant.m=-1"], "plant.m"),
])
def test_bad_input_exits_2_with_one_line(argv: list[str], what: str, tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    gains = tmp_path / "g.toml"
    gains.write_text("[gains.pid-ff]\nnope = 1.0\n")
    pid = tmp_path / "pid.toml"
    pid.write_text("[gains.pid-ff]\nkp = 5.0\n")
    argv = [{"GAINS": str(gains), "PID": str(pid)}.get(a, a) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("piezodob: error:")
    assert what in err


def test_out_writes_the_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "an"
    assert main(["--quiet", "analyze", "sine", "--controller", "pid-ff", "--gains", "tuned",
                 "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "nominal" in text and "+1 sample delay" in text and "written:" in text
    names = {p.name for p in out.iterdir()}
    assert {"report.html", "margins.json", "manifest.json", "bode_loop.png", "nyquist.png",
            "sensitivity.png", "disturbance.png", "step.png"} <= names
    assert json.loads((out / "margins.json").read_text())["controller"] == "pid-ff"
    page = (out / "report.html").read_text()
    assert "src='http" not in page and page.count("data:image/png;base64,") == 5
    assert "piezodob analyze sine --controller pid-ff --gains tuned --out" in page
