"""Identification speed (issue 13): the asymmetric fit of 14k samples x 20 operators and
of 1.4 M samples x 10 operators, with the machine's default BLAS threading (the fit
limits BLAS to one thread itself).  Prints one JSON object (seconds; median of repeats).
Targets on the 2-core reference machine: under 2 s and under 20 s.

Run: ``python benchmarks/bench_identify.py [--quick]``.
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np

from piezodob.hysteresis import BoucWenHysteresis, fit_pi
from piezodob.hysteresis.signals import decreasing_triangle


def _record(n: int) -> tuple[np.ndarray, np.ndarray]:
    _, v = decreasing_triangle(-20.0, 120.0, 10, 2.0, 2e-3)
    v = np.resize(v, n)
    return v, BoucWenHysteresis().apply(v)


def _time(v: np.ndarray, x: np.ndarray, n_ops: int, repeats: int) -> tuple[float, float]:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fit = fit_pi(v, x, n_ops, model="asymmetric", time_limit=None)
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), fit.report.rms_error_pct


def main() -> None:
    quick = "--quick" in sys.argv
    v, x = _record(2000)
    fit_pi(v, x, 5, model="asymmetric")  # compile and import once
    out = {}
    for name, n, n_ops, rep in (("asym_14k_x20", 14_000, 20, 5),
                                ("asym_1p4M_x10", 140_000 if quick else 1_400_000, 10, 1)):
        v, x = _record(n)
        t, rms = _time(v, x, n_ops, rep)
        out[name] = {"seconds": t, "rms_error_pct": rms, "n_samples": n,
                     "n_operators": n_ops}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
