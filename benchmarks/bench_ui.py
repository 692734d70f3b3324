"""What one slider move of ``piezodob ui`` costs (prints JSON; nothing is asserted).

Usage::

    python benchmarks/bench_ui.py [--moves N] [--no-browser]

- ``server``: :meth:`piezodob.ui.engine.TuningEngine.evaluate` called directly (the
  short closed loop, the linearisation, the Bode grid and the margins, the JSON-ready
  lists), per controller of the ``sine`` scenario: median wall and CPU time (thread CPU
  time, ``time.thread_time``) over ``--moves`` calls, with one BLAS thread as the
  server runs it;
- ``browser`` (unless ``--no-browser`` or /usr/bin/chromium is missing): the page in
  Debian's Chromium through playwright, the server in this process; the round trip the
  page measures (``performance.now`` from the slider's input event to the last plot's
  draw), its fetch part and the server's share, medians over ``--moves`` moves, and the
  CPU time of this process (server) over them.

The one-minute load average before each part is recorded beside it.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path


def _server(moves: int) -> dict[str, object]:
    from threadpoolctl import threadpool_limits

    from piezodob.ui.engine import TuningEngine

    eng = TuningEngine()
    eng.setup("sine")
    out: dict[str, object] = {"load_1min": os.getloadavg()[0]}
    with threadpool_limits(limits=1, user_api="blas"):
        for name in ("pid-ff", "mdob-smc", "adrc1-ff", "mdob-smc1"):
            eng.evaluate("sine", name, {}, 1.0)  # first call: the controller's first build
            wall, cpu = [], []
            for _ in range(moves):
                w0, c0 = time.perf_counter(), time.thread_time()
                eng.evaluate("sine", name, {}, 1.0)
                wall.append((time.perf_counter() - w0) * 1e3)
                cpu.append((time.thread_time() - c0) * 1e3)
            out[name] = {"wall_ms_median": statistics.median(wall),
                         "cpu_ms_median": statistics.median(cpu)}
    return out


def _browser(moves: int) -> dict[str, object]:
    from playwright.sync_api import sync_playwright

    from piezodob.ui.app import UIServer

    srv = UIServer(scenario="sine").start()
    try:
        with sync_playwright() as p:
            b = p.chromium.launch(executable_path="/usr/bin/chromium", args=[
                "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", "--no-first-run"])
            pg = b.new_context(bypass_csp=True, viewport={"width": 1400, "height": 1000}
                               ).new_page()
            pg.goto(srv.url)
            pg.wait_for_function("window.piezodobUI && window.piezodobUI.ready && "
                                 "window.piezodobUI.rounds.length >= 1", timeout=60_000)
            load = os.getloadavg()[0]
            c0 = time.process_time()
            n0 = pg.evaluate("window.piezodobUI.rounds.length")
            for i in range(moves):
                n = pg.evaluate("window.piezodobUI.rounds.length")
                pg.eval_on_selector("#gain-L", "(el, v) => { el.value = v; el.dispatchEvent("
                                    "new Event('input', {bubbles: true})); }",
                                    150 + 50 * (i % 12))
                pg.wait_for_function(f"window.piezodobUI.rounds.length > {n}")
            cpu = time.process_time() - c0
            rounds = pg.evaluate(f"window.piezodobUI.rounds.slice({n0})")
            b.close()
    finally:
        srv.stop()
    return {"load_1min": load, "moves": len(rounds),
            "round_trip_ms_median": statistics.median(r["ms"] for r in rounds),
            "round_trip_ms_max": max(r["ms"] for r in rounds),
            "fetch_ms_median": statistics.median(r["fetch_ms"] for r in rounds),
            "server_ms_median": statistics.median(r["server_ms"] for r in rounds),
            "server_process_cpu_ms_per_move": cpu / max(1, len(rounds)) * 1e3}


def main() -> None:
    """Print the JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--moves", type=int, default=15)
    ap.add_argument("--no-browser", action="store_true")
    args = ap.parse_args()
    out: dict[str, object] = {"cpus": os.cpu_count(), "server": _server(args.moves)}
    if not args.no_browser and Path("/usr/bin/chromium").exists():
        out["browser"] = _browser(args.moves)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
