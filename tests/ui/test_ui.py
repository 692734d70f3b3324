"""The live tuning page, ``piezodob ui``: its computations, its token gate, and the page
itself driven in Debian's Chromium through playwright (skipped where /usr/bin/chromium is
missing, unless the environment variable CI is set: then a missing browser fails).

One server for the module (in-process, port 0, in a thread), one browser; the live tab
runs against a simulated controller started here on loopback.
"""

from __future__ import annotations

import json
import math
import os
import signal
import statistics
import subprocess
import sys
import time
import tomllib
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from piezodob.control.margins import loop_margins
from piezodob.errors import UsageError
from piezodob.experiments.gains import check_gain_table
from piezodob.ui.app import UIServer
from piezodob.ui.engine import TuningEngine, bode_margins, gains_toml
from piezodob.ui.live import LiveStage
from tests._browser import launch_chromium

SCENARIO, CONTROLLER = "sine", "mdob-smc1"


# ---- computations (no browser) -------------------------------------------------------
@pytest.fixture(scope="module")
def engine() -> TuningEngine:
    return TuningEngine()


@pytest.mark.parametrize("name", ["pid-ff", "adrc1-ff", "mdob-smc", "mdob-smc1"])
def test_grid_margins_agree_with_loop_margins(engine: TuningEngine, name: str) -> None:
    """The page's margins are margins_on on its 400-point grid: the crossovers it
    brackets, refined on the exact response (Brent, relative tolerance 1e-12), the same
    crossings as loop_margins' 4000-point grid finds; they agree to the refinement's
    tolerance, not the grid's spacing."""
    s = engine.setup(SCENARIO)
    ctrl = s.controller(name)
    p = s.plant()
    ref = loop_margins(ctrl, 0, m=p.m, c=p.c, k=p.k)
    got = bode_margins(ctrl, 0, p.m, p.c, p.k)
    assert got.stable == ref.stable
    assert got.spectral_radius == pytest.approx(ref.spectral_radius, rel=1e-12)
    assert got.phase_margin_deg == pytest.approx(ref.phase_margin_deg, rel=1e-8, abs=1e-8)
    assert got.crossover_hz == pytest.approx(ref.crossover_rad_s / (2 * math.pi), rel=1e-8)
    assert got.gain_margin_db == pytest.approx(20 * math.log10(ref.gain_margin), rel=1e-8)
    assert got.delay_margin_samples == pytest.approx(ref.delay_margin_samples, rel=1e-8)


def test_evaluate_answers_and_refuses(engine: TuningEngine) -> None:
    d = engine.evaluate(SCENARIO, CONTROLLER, {"L": 500.0}, 1.0)
    t = d["time"]
    assert t["t"][-1] == pytest.approx(1.5, abs=3e-3)  # skip + window, every 2nd tick
    assert len(t["t"]) == 750
    assert t["t"][t["error_start"]] >= 0.5 > t["t"][t["error_start"] - 1]
    assert len(t["error_nm"]) == len(t["t"]) - t["error_start"]
    assert d["bode"]["stable"] and d["gains"] == {"L": 500.0}
    with pytest.raises(ValueError, match="'L' must be > 0"):
        engine.evaluate(SCENARIO, CONTROLLER, {"L": -1.0})
    with pytest.raises(ValueError, match="unknown gain 'bogus'"):
        engine.evaluate(SCENARIO, CONTROLLER, {"bogus": 1.0})
    with pytest.raises(ValueError, match="window"):
        engine.evaluate(SCENARIO, CONTROLLER, {}, 0.0)


def test_gains_toml_reads_back_exactly() -> None:
    g = {"eta1": 123456.789, "L": 1.0 / 3.0}
    data = tomllib.loads(gains_toml(CONTROLLER, g))
    assert check_gain_table("<ui>", CONTROLLER, data["gains"][CONTROLLER]) == g


def test_live_stage_refuses_without_connection_or_arming() -> None:
    live = LiveStage()
    assert live.state() == {"connected": False, "armed": False}
    with pytest.raises(UsageError, match="not connected"):
        live.move(10.0)
    with pytest.raises(UsageError, match="not connected"):
        live.arm(True)


def test_non_loopback_host_is_refused() -> None:
    with pytest.raises(UsageError, match="--allow-remote"):
        UIServer("0.0.0.0", 0)
    from piezodob.cli import main

    assert main(["ui", "--host", "0.0.0.0", "--no-browser"]) == 2


# ---- the server ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def server() -> Iterator[UIServer]:
    srv = UIServer("127.0.0.1", 0, scenario=SCENARIO).start()
    yield srv
    srv.stop()


def _status(url: str, data: bytes | None = None, headers: dict[str, str] | None = None
            ) -> int:
    req = urllib.request.Request(url, data=data, headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=30) as r:
            return int(r.status)
    except urllib.error.HTTPError as exc:
        return int(exc.code)


def test_every_request_needs_the_token(server: UIServer) -> None:
    base = server.url.split("?")[0]
    post = json.dumps({"scenario": SCENARIO, "controller": CONTROLLER}).encode()
    json_h = {"Content-Type": "application/json"}
    for path, data in (("", None), ("static/app.js", None),
                       ("static/vendor/uPlot.iife.min.js", None), ("api/scenarios", None),
                       ("api/live/state", None), ("api/evaluate", post),
                       ("api/live/move", json.dumps({"target_um": 1.0}).encode())):
        assert _status(base + path, data, json_h) == 403, path
        assert _status(f"{base}{path}?token=wrong", data, json_h) == 403, path
        assert _status(base + path, data, {**json_h, "X-Piezodob-Token": "x"}) == 403, path
        # a token that is no latin-1 text is refused too, not a server error
        assert _status(f"{base}{path}?token=%E2%82%AC", data, json_h) == 403, path
    assert _status(server.url) == 200
    assert _status(f"{base}static/app.js?token={server.token}") == 200
    assert _status(f"{base}api/scenarios", None, {"X-Piezodob-Token": server.token}) == 200


def test_the_command_prints_its_url_and_stops_on_ctrl_c() -> None:
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[2] / "src")}
    proc = subprocess.Popen([sys.executable, "-m", "piezodob", "ui", "--no-browser",
                             "--port", "0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert line.startswith("piezodob ui: http://127.0.0.1:"), line
        url = line.split(": ", 1)[1].strip()
        assert _status(url) == 200
        assert _status(url.split("?")[0]) == 403
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


# ---- the page, in Chromium -------------------------------------------------------------
@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    yield from launch_chromium()


@pytest.fixture(scope="module")
def page(browser: Any, server: UIServer) -> Iterator[Any]:
    # the page's CSP forbids eval, which playwright's string predicates use: bypassed for
    # the test's own probes only
    ctx = browser.new_context(accept_downloads=True, bypass_csp=True,
                              viewport={"width": 1400, "height": 1000})
    pg = ctx.new_page()
    errors: list[str] = []
    # console errors but the 400s of requests the page is meant to see refused (a bad
    # gain, a move while disarmed), which Chromium logs as failed loads
    pg.on("console", lambda m: errors.append(m.text) if m.type == "error" and
          "status of 400" not in m.text else None)
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.goto(server.url)
    pg.wait_for_function("window.piezodobUI && window.piezodobUI.ready && "
                         "window.piezodobUI.rounds.length >= 1", timeout=30_000)
    pg.errors = errors
    yield pg
    ctx.close()


def test_the_page_without_its_token_is_403(browser: Any, server: UIServer) -> None:
    ctx = browser.new_context()
    pg = ctx.new_page()
    assert pg.goto(server.url.split("?")[0]).status == 403
    assert pg.goto(server.url.replace("token=", "token=x")).status == 403
    ctx.close()


def _move(page: Any, gain: str, position: int) -> float:
    """Set the slider of ``gain`` and wait for the page to redraw; the round trip [ms]
    the page measured (performance.now from the input event to the last plot's draw)."""
    n = page.evaluate("window.piezodobUI.rounds.length")
    page.eval_on_selector(f"#gain-{gain}", "(el, v) => { el.value = v; "
                          "el.dispatchEvent(new Event('input', {bubbles: true})); }",
                          position)
    page.wait_for_function(f"window.piezodobUI.rounds.length > {n}", timeout=10_000)
    return float(page.evaluate("window.piezodobUI.rounds.at(-1).ms"))


def test_a_slider_moves_the_plots_within_100_ms(page: Any) -> None:
    assert page.input_value("#controller") == CONTROLLER
    before = page.evaluate("[window.piezodobUI.plots.error.data[1].slice(),"
                           " window.piezodobUI.plots.mag.data[1].slice()]")
    _move(page, "L", 100)
    after = page.evaluate("[window.piezodobUI.plots.error.data[1].slice(),"
                          " window.piezodobUI.plots.mag.data[1].slice()]")
    assert after[0] != before[0] and after[1] != before[1]
    assert page.evaluate("window.piezodobUI.last.gains.L") == pytest.approx(
        page.evaluate("Number(document.querySelector('#gain-L-value').value)"))
    times = [_move(page, "L", 150 + 50 * (i % 12)) for i in range(15)]
    median = statistics.median(times)
    print(f"\nui round trip over {len(times)} slider moves: median {median:.1f} ms, "
          f"max {max(times):.1f} ms")
    assert median < 100.0
    assert page.text_content("#m-stable") in ("stable", "UNSTABLE")
    assert page.errors == []


def test_a_bad_gain_shows_an_error_and_the_server_carries_on(page: Any) -> None:
    page.fill("#gain-L-value", "-5")
    page.dispatch_event("#gain-L-value", "change")
    page.wait_for_function("window.piezodobUI.error.includes('must be > 0')")
    assert "must be > 0" in page.text_content("#error")
    _move(page, "L", 500)  # a good value again: answered
    assert page.text_content("#error") == ""


def test_saved_toml_runs_through_simulate(page: Any, tmp_path: Path) -> None:
    _move(page, "eta1", 400)
    with page.expect_download() as dl:
        page.click("#save")
    path = tmp_path / "gains.toml"
    dl.value.save_as(path)
    data = tomllib.loads(path.read_text())
    gains = page.evaluate("window.piezodobUI.last.gains")
    assert data["gains"][CONTROLLER] == gains
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[2] / "src")}
    r = subprocess.run([sys.executable, "-m", "piezodob", "--quiet", "simulate", SCENARIO,
                        "--controller", CONTROLLER, "--gains", str(path), "--quick",
                        "--json"], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    assert CONTROLLER in json.loads(r.stdout)["scenarios"][SCENARIO]["controllers"]


def test_live_tab_reads_a_sim_controller_and_refuses_a_move_while_disarmed(
        page: Any) -> None:
    from piezodob.experiments.bench import bench_from
    from piezodob.hw.server import SimController
    from piezodob.hw.stage import SimulatedStage

    srv = SimController(SimulatedStage(bench_from({})), "127.0.0.1", 0, speed=1.0).start()
    try:
        page.click("#tab-live")
        page.fill("#live-port", str(srv.address[1]))
        page.click("#live-connect")
        page.wait_for_function("window.piezodobUI.live && window.piezodobUI.live.connected",
                               timeout=10_000)
        page.wait_for_function("document.querySelector('#live-pos').textContent"
                               ".includes('µm')")
        assert "E-727" in page.text_content("#live-idn")
        assert page.text_content("#live-mode") == "read-only"
        page.fill("#live-target", "100")
        page.click("#live-move")
        page.wait_for_function("document.querySelector('#live-error').textContent"
                               ".includes('not armed')")
        assert srv.stage.target_um == 0.0 and not srv.stage.servo
        page.click("#live-arm")
        page.wait_for_function("window.piezodobUI.live.armed")
        page.click("#live-servo-on")
        page.wait_for_function("window.piezodobUI.live.servo")
        page.click("#live-move")
        page.wait_for_function("window.piezodobUI.live.target_um === 100")
        page.fill("#live-target", "1e6")  # beyond the travel: refused before sending
        page.click("#live-move")
        page.wait_for_function("document.querySelector('#live-error').textContent"
                               ".includes('outside the travel')")
        assert srv.stage.target_um == 100.0
        page.click("#live-disconnect")
        page.wait_for_function("!window.piezodobUI.live.connected")
        assert not page.is_checked("#live-arm")
    finally:
        srv.stop()
    assert page.errors == []


def test_the_static_files_are_package_data() -> None:
    """Every file of the page is declared in pyproject.toml's package data, so that an
    installed wheel serves it (the page loads nothing from elsewhere)."""
    import fnmatch

    root = Path(__file__).parents[2]
    patterns = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"][
        "package-data"]["piezodob"]
    static = root / "src" / "piezodob" / "ui" / "static"
    files = [p.relative_to(root / "src" / "piezodob").as_posix()
             for p in static.rglob("*") if p.is_file()]
    assert len(files) >= 6
    for f in files:
        assert any(fnmatch.fnmatch(f, pat) and f.count("/") == pat.count("/")
                   for pat in patterns), f


def test_live_stage_disarms_a_page_that_stopped_polling() -> None:
    from piezodob.experiments.bench import bench_from
    from piezodob.hw.server import SimController
    from piezodob.hw.stage import SimulatedStage

    with SimController(SimulatedStage(bench_from({})), "127.0.0.1", 0, speed=1.0) as srv:
        # a command first after the lapse: refused, disarmed
        live = LiveStage(arm_timeout=1.0)
        assert live.connect(*srv.address)["connected"]
        live.arm(True)
        live.set_servo(True)
        time.sleep(2.0)  # no state() meanwhile
        with pytest.raises(UsageError, match="had not polled"):
            live.move(50.0)
        assert not live.armed and srv.stage.target_um != 50.0
        # a poll first after the lapse (a throttled background tab resuming): it reports
        # the stage disarmed, and the next command is refused
        live.arm(True)
        time.sleep(2.0)
        assert live.state()["armed"] is False
        with pytest.raises(UsageError, match="not armed"):
            live.move(50.0)
        assert srv.stage.target_um != 50.0
        live.disconnect()
        assert live.state() == {"connected": False, "armed": False}
