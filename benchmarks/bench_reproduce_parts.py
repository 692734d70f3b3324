"""Where the CPU time of a warm ``piezodob reproduce`` goes (prints JSON; nothing is
asserted).

Usage::

    python benchmarks/bench_reproduce_parts.py [--quick] [--repeats N]

A child process times ``import piezodob.report.reproduce`` (everything the command
imports: numpy, scipy, matplotlib and the package, bytecode cached), twice, and the
second is reported.  Then, in this process, ``reproduce()`` runs ``--repeats`` times
(default workers: one thread per CPU) with the CPU time of the calling thread or of
the worker thread measured (``time.thread_time``) around:

- ``engine``: every call of the C piezo loop (``piezodob.sim.piezo.piezo_loop``), the
  simulator proper, on whichever worker thread runs it;
- ``figures``: building the matplotlib figures and writing them as PNG (main thread);
- ``traces``: writing the trace CSVs (main thread);
- ``identification``: the identification scenario, as process CPU over its span (its
  jobs run on the worker threads while the main thread waits);

and ``total`` is the process CPU and wall time of the whole call.  ``serial_main_s``
adds what only the main thread can do one after the other (the imports, the
identification's span, the figures and the traces), a lower bound on the wall time
whatever the engine's speed.  Medians over the repeats.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

IMPORT_PROBE = (
    "import json, time\n"
    "t0, c0 = time.perf_counter(), time.process_time()\n"
    "import piezodob.report.reproduce\n"
    "print(json.dumps([time.perf_counter() - t0, time.process_time() - c0]))\n")


def _import_seconds() -> tuple[float, float]:
    """Wall and CPU seconds of the command's imports in a fresh process (the second of
    two runs: bytecode caches written by the first)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    out: list[float] = [0.0, 0.0]
    for _ in range(2):
        p = subprocess.run([sys.executable, "-c", IMPORT_PROBE], capture_output=True,
                           text=True, check=True, env=env)
        out = json.loads(p.stdout.strip().splitlines()[-1])
    return out[0], out[1]


class _Meter:
    """Thread CPU seconds accumulated per part, from any thread."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.cpu: dict[str, float] = {}

    def wrap(self, part: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def timed(*args: Any, **kwargs: Any) -> Any:
            c0 = time.thread_time()
            try:
                return fn(*args, **kwargs)
            finally:
                dt = time.thread_time() - c0
                with self.lock:
                    self.cpu[part] = self.cpu.get(part, 0.0) + dt
        return timed


def _one_run(quick: bool) -> dict[str, float]:
    import piezodob.report.reproduce as rep
    import piezodob.sim.piezo as spiezo

    meter = _Meter()
    saved = {(spiezo, "piezo_loop"): spiezo.piezo_loop,
             (rep, "_write_png"): rep._write_png, (rep, "write_traces"): rep.write_traces,
             (rep, "tracking_figure"): rep.tracking_figure,
             (rep, "identification_figure"): rep.identification_figure,
             (rep, "comparison_figure"): rep.comparison_figure,
             (rep, "run_scenario"): rep.run_scenario}
    ident: dict[str, float] = {}

    def run_scenario(*args: Any, **kwargs: Any) -> Any:  # the identification only
        c0 = time.process_time()
        try:
            return saved[(rep, "run_scenario")](*args, **kwargs)
        finally:
            ident["cpu"] = time.process_time() - c0

    spiezo.piezo_loop = meter.wrap("engine", spiezo.piezo_loop)  # type: ignore[assignment]
    for name in ("_write_png", "tracking_figure", "identification_figure",
                 "comparison_figure"):
        setattr(rep, name, meter.wrap("figures", getattr(rep, name)))
    rep.write_traces = meter.wrap("traces", rep.write_traces)  # type: ignore[assignment]
    rep.run_scenario = run_scenario  # type: ignore[assignment]
    try:
        with tempfile.TemporaryDirectory() as tmp:
            t0, c0 = time.perf_counter(), time.process_time()
            rep.reproduce(Path(tmp) / "out", quick=quick)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    finally:
        for (mod, name), fn in saved.items():
            setattr(mod, name, fn)
    return {"total_wall_s": wall, "total_cpu_s": cpu,
            "engine_cpu_s": meter.cpu.get("engine", 0.0),
            "figures_cpu_s": meter.cpu.get("figures", 0.0),
            "traces_cpu_s": meter.cpu.get("traces", 0.0),
            "identification_cpu_s": ident.get("cpu", 0.0)}


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; print one JSON object."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="reproduce --quick")
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args(argv)
    load = os.getloadavg()[0]
    imp_wall, imp_cpu = _import_seconds()
    _one_run(args.quick)  # warm: period matrices, file caches
    runs = [_one_run(args.quick) for _ in range(args.repeats)]
    med = {k: round(statistics.median(r[k] for r in runs), 3) for k in runs[0]}
    med["import_wall_s"] = round(imp_wall, 3)
    med["import_cpu_s"] = round(imp_cpu, 3)
    med["serial_main_s"] = round(imp_wall + med["identification_cpu_s"] / 2
                                 + med["figures_cpu_s"] + med["traces_cpu_s"], 3)
    med["engine_share_of_cpu"] = round(med["engine_cpu_s"]
                                       / (med["total_cpu_s"] + imp_cpu), 3)
    print(json.dumps({"cpus": os.cpu_count(), "load1_before": round(load, 2),
                      "quick": args.quick, "repeats": args.repeats, "median": med,
                      "runs": runs}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
