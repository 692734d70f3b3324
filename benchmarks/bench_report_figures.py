"""CPU and wall time of the report's figures, drawn and saved as PNG (prints JSON).

Usage::

    python benchmarks/bench_report_figures.py [--repeats N] [--seconds S]

Synthetic traces of five controllers (``S`` seconds at 1 kHz each, default 30, the
length of the force scenarios of a full ``reproduce``): the tracking figure as
``reproduce`` draws it (three controllers, the two best with their own nm panels; with
and without the voltage), the same with its layout engine switched off (what the
constrained layout costs), the comparison chart and ``simulate --plot``'s three
figures.  Medians over ``N`` repeats (default 3), with the one-minute load average.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import statistics
import time
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

import numpy as np

from piezodob.report.figures import comparison_figure, standard_figures, tracking_figure

SCALES = {"ff": 1e-5, "smc": 3e-7, "mdob-smc": 2e-7, "adrc1-ff": 5e-9, "mdob-smc1": 4e-9}


def _outcome(seconds: float) -> SimpleNamespace:
    n = int(seconds * 1000)
    t = np.arange(n) * 1e-3
    ref = 150e-6 + 120e-6 * np.sin(3 * t)
    res = {}
    for i, (c, s) in enumerate(SCALES.items()):
        err = s * np.random.default_rng(i).standard_normal(n)
        res[c] = SimpleNamespace(t=t, reference=ref, x=ref - err, error=err,
                                 v=60 + 40 * np.sin(3 * t), signals={})
    return SimpleNamespace(results=res)


def _save(fig: Any) -> None:
    fig.savefig(io.BytesIO(), format="png", dpi=90)


def _time(fn: Callable[[], None], repeats: int) -> dict[str, float]:
    wall, cpu = [], []
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    return {"wall_s": round(statistics.median(wall), 3),
            "cpu_s": round(statistics.median(cpu), 3)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=30.0)
    a = ap.parse_args()
    oc = _outcome(a.seconds)
    paper, best = ["ff", "smc", "mdob-smc"], ["mdob-smc1", "adrc1-ff"]

    def no_layout(volt: bool) -> None:
        fig = tracking_figure(oc, "t", paper, volt, best=best)
        fig.set_layout_engine("none")
        _save(fig)

    metrics = {"s": {"controllers": {c: {"rms_error_um": 1.0} for c in SCALES}}}
    cases: dict[str, Callable[[], None]] = {
        "tracking_figure": lambda: _save(tracking_figure(oc, "t", paper, best=best)),
        "tracking_figure, voltage": lambda: _save(
            tracking_figure(oc, "t", paper, True, best=best)),
        "tracking_figure, no layout engine": lambda: no_layout(False),
        "tracking_figure, voltage, no layout engine": lambda: no_layout(True),
        "comparison_figure": lambda: _save(comparison_figure(metrics)),
        "standard_figures (simulate --plot)": lambda: [
            _save(f) for f in standard_figures(oc, "sine").values()] and None,
    }
    out = {"seconds": a.seconds, "repeats": a.repeats, "load1": os.getloadavg()[0],
           "figures": {k: _time(fn, a.repeats) for k, fn in cases.items()}}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
