"""Progress on stderr (issue 27): the heartbeat of ``_Progress``, results never printed
onto the progress line, the notices and messages of the long steps."""

from __future__ import annotations

import io
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from piezodob import cli
from piezodob.cli import _Progress
from piezodob.experiments.cache import cached_model
from piezodob.hysteresis.lag import estimate_lag
from piezodob.studies.montecarlo import _progress_line


class FakeTTY(io.StringIO):
    """A stderr that says it is a terminal."""

    def isatty(self) -> bool:
        return True


def _line_clear(err: str) -> bool:
    """No progress line is on the terminal: nothing written, or the last write ended
    with a carriage return (the line cleared) or a newline (a whole line)."""
    return err == "" or err.endswith(("\r", "\n"))


class CheckedStdout(io.StringIO):
    """A stdout that records every write made while a progress line is on ``err``."""

    def __init__(self, err: io.StringIO) -> None:
        super().__init__()
        self.err = err
        self.onto_progress: list[str] = []

    def write(self, s: str) -> int:
        if s and not _line_clear(self.err.getvalue()):
            self.onto_progress.append(s)
        return super().write(s)


def _wait_for(cond: Any, timeout: float = 10.0) -> bool:
    """Poll ``cond()`` until true (a generous timeout: nothing here is a timing)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.01)
    return bool(cond())


def test_the_heartbeat_writes_a_log_line_during_a_long_single_step() -> None:
    buf = io.StringIO()
    p = _Progress(True, interval=0.05, stream=buf, tick=0.05)
    p("one long step")  # and no further call: the step runs inside a library
    assert _wait_for(lambda: buf.getvalue().count("\n") >= 2)
    assert all("one long step" in line for line in buf.getvalue().splitlines())
    assert "\r" not in buf.getvalue()
    p.done()
    n = len(buf.getvalue())
    time.sleep(0.2)
    assert len(buf.getvalue()) == n  # stopped


def test_the_heartbeat_moves_the_clock_on_a_terminal_and_done_clears_the_line() -> None:
    tty = FakeTTY()
    p = _Progress(True, stream=tty, tick=0.02)
    p("fitting")
    assert _wait_for(lambda: tty.getvalue().count("\r") >= 3)
    assert not _line_clear(tty.getvalue())
    p.done()
    assert tty.getvalue().endswith("\r") and _line_clear(tty.getvalue())
    p.done()  # idempotent
    quiet = FakeTTY()
    q = _Progress(False, stream=quiet, tick=0.01)
    q("nothing")
    q.done()
    assert quiet.getvalue() == ""


def test_an_error_message_starts_on_a_clear_line(monkeypatch: pytest.MonkeyPatch,
                                                 tmp_path: Path) -> None:
    tty = FakeTTY()
    monkeypatch.setattr("sys.stderr", tty)
    bad = tmp_path / "bad.csv"
    bad.write_text("v,x\n1,2\n")
    assert cli.main(["identify", str(bad)]) == 2
    err = tty.getvalue()
    assert "\rpiezodob: error" in err or err.startswith("piezodob: error"), err


def test_hw_results_are_not_printed_onto_the_progress_line(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    from types import SimpleNamespace

    from piezodob.experiments.identification import identify_bench
    from piezodob.experiments.modelio import save_model
    from tests.hw.conftest import make_server

    model = save_model(identify_bench(quick=True), tmp_path / "model.json", meta={
        "units": {"input": "V", "output": "m"}, "input_range": [-20.0, 120.0],
        "lag": {"samples": 1, "seconds": 0.001}})

    def identify(axis: Any, out: Any, **kw: Any) -> Any:  # the fit's long silence
        kw["progress"]("identify: fitting the record")
        return SimpleNamespace(poor=False, report={
            "model": "classical", "operators": 10, "rms_error_pct": 0.5,
            "max_error_pct": 1.0, "lag_samples": 1})

    monkeypatch.setattr("piezodob.hw.workflows.identify", identify)
    tty = FakeTTY()
    out = CheckedStdout(tty)
    monkeypatch.setattr("sys.stderr", tty)
    monkeypatch.setattr("sys.stdout", out)
    srv = make_server(speed=200.0)
    try:
        host, port = srv.address
        hw = ["--host", host, "--port", str(port), "--client", "builtin"]
        assert cli.main(["hw", "identify", *hw, "--out", str(tmp_path / "id")]) == 0
        assert "\r[" in tty.getvalue()  # the progress line was shown
        assert cli.main(["hw", "feedforward", *hw, "--model", str(model), "--reference",
                         "sine:offset=150um,amplitude=100um,frequency=2", "--cycles", "2",
                         "--out", str(tmp_path / "ff")]) == 0
    finally:
        srv.stop()
    assert "PI, 10 operators" in out.getvalue()
    assert "inverse feedforward: RMS" in out.getvalue()
    assert out.onto_progress == []


def test_simulate_results_are_not_printed_onto_the_progress_line(
        monkeypatch: pytest.MonkeyPatch) -> None:
    tty = FakeTTY()
    out = CheckedStdout(tty)
    monkeypatch.setattr("sys.stderr", tty)
    monkeypatch.setattr("sys.stdout", out)
    assert cli.main(["simulate", "sine", "--quick", "--controller", "smc"]) == 0
    assert "smc" in out.getvalue() and out.onto_progress == []


def test_the_first_run_says_it_identifies_the_model_and_where_it_is_cached(
        tmp_path: Path) -> None:
    from piezodob.experiments.identification import identify_bench

    said: list[str] = []
    calls: list[int] = []

    def compute() -> Any:
        calls.append(1)
        return identify_bench(quick=True)

    bench = {"bench": 1}
    cached_model(bench, {"s": 1}, compute, directory=tmp_path, progress=said.append)
    assert said == [f"identifying the bench's model (first run; cached in {tmp_path})"]
    cached_model(bench, {"s": 1}, compute, directory=tmp_path, progress=said.append)
    assert len(said) == 1 and len(calls) == 1  # the second run reads the cache, quietly


def test_the_lag_search_reports_each_lag() -> None:
    t = np.linspace(0.0, 4.0, 4001)
    v = 50.0 + 40.0 * np.sin(2 * np.pi * t) * np.exp(-t / 3)
    x = np.roll(v, 7) * 1e-7
    said: list[str] = []
    est = estimate_lag(v, x, 100, progress=said.append)
    assert len(said) == est.lags.size and said[-1].startswith("lag search: ")


def test_the_montecarlo_eta_comes_from_the_work_completed_after_the_start_up() -> None:
    # before every worker returned a batch: no rate, no time left
    assert "left" not in _progress_line(8, 100, None)
    assert "left" not in _progress_line(8, 100, (5.0, 8), now=5.0)
    # 20 runs in the 10 s after the mark: 2 runs/s, 70 runs to go: 35 s
    line = _progress_line(30, 100, (10.0, 10), now=20.0)
    assert line.endswith("30/100 runs, 2/s, 35 s left")


def test_a_warning_is_written_on_its_own_line() -> None:
    tty = FakeTTY()
    p = _Progress(True, stream=tty, tick=3600.0)
    p("running")
    p.interject("piezodob: warning: beyond the model's range")
    assert tty.getvalue().endswith("\r" + " " * 72 + "\rpiezodob: warning: beyond the "
                                   "model's range\n")
    p.done()
    assert _line_clear(tty.getvalue())


def test_export_c_prints_on_a_clear_line(monkeypatch: pytest.MonkeyPatch,
                                         tmp_path: Path) -> None:
    tty = FakeTTY()
    out = CheckedStdout(tty)
    monkeypatch.setattr("sys.stderr", tty)
    monkeypatch.setattr("sys.stdout", out)
    assert cli.main(["export-c", "--controller", "smc", "--out", str(tmp_path / "c")]) == 0
    assert "piezodob export-c: starting" in tty.getvalue()
    assert "smc exported" in out.getvalue() and out.onto_progress == []
