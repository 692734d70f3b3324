"""Benchmark of the exact one-period piezo update; prints one JSON object.

Plants: ``PiezoActuator()`` (7 creep lags) without and with ``SecondMode()``,
``Ts = 1 ms``. Every figure is wall time per simulated period, median of repeats, of a
Python loop calling the C kernels through their bindings (``piezodob._c._piezo``, the
kernels the simulation loop runs): each figure includes the bindings' call overhead
(about a microsecond per call here), so the speedups understate the kernels' own ratio.

Keys
----
advance_exact_ns
    One :func:`piezodob.plants.piezo_exact.advance_exact` call (fixed force
    coefficients), loop of ``n_exact`` calls (2e5; 2e4 with ``--quick``).
exact_period_sine_ns
    One period of the exact scheme with a force: three ``force_eval`` of a
    ``SineForce`` table, ``force_quadratic`` and ``advance_exact``.
rk4_period_ns, rk4_period_sine_ns
    One period of the previous integrator, ``n_sub = 10`` RK4 sub-steps
    (``static_positions``, the RK4 kernel, ``creep_advance``, as in the C loop),
    without a force (empty table) and with the same sine; loop of ``n_rk4`` periods.
    The kernel is ``piezodob.plants.piezo.rk4_period`` (named in ``rk4_kernel``).
speedup, speedup_sine
    ``rk4_period_ns / advance_exact_ns`` and the same with the sine force.
compile_seconds
    First calls of the timing loops (warm-up), reported separately.

Run: ``python benchmarks/bench_exact.py [--quick]``.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable

import numpy as np

from _timing import median_time
from piezodob._c import _piezo as _cpiezo
from piezodob.plants.forces import NoForce, SineForce
from piezodob.plants.piezo import PZ_NCREEP, PiezoActuator, SecondMode
from piezodob.plants.piezo_exact import period_matrices

advance_exact = _cpiezo.advance_exact
force_eval = _cpiezo.force_eval
force_quadratic = _cpiezo.force_quadratic

TS = 1e-3
N_SUB = 10


def _loop_exact(M: np.ndarray, e: np.ndarray, s: np.ndarray, n: int) -> float:
    for i in range(n):
        advance_exact(M, e, s, 100e-6, 1e-3 * (i & 7), 0.5, -200.0)
    return float(s[0])


def _loop_exact_force(M: np.ndarray, e: np.ndarray, s: np.ndarray, ftab: np.ndarray,
                      n: int) -> float:
    half = 0.5 * TS
    for i in range(n):
        t = i * TS
        fa = force_eval(ftab, t, s[0], s[1])
        fb = force_eval(ftab, t + half, s[0], s[1])
        fc = force_eval(ftab, t + TS, s[0], s[1])
        f0, f1, f2 = force_quadratic(fa, fb, fc, TS)
        advance_exact(M, e, s, 100e-6, f0, f1, f2)
    return float(s[0])


def _rk4_loop() -> tuple[Callable[..., float], str]:
    """The RK4 integrator's per-period work (``pzd_rk4_period``, the C loop's path for
    state-dependent forces and its only scheme before the exact one), and the kernel's
    name."""

    def loop(pp: np.ndarray, s: np.ndarray, ftab: np.ndarray, n: int) -> float:
        dt = TS / N_SUB
        e = np.empty((int(pp[PZ_NCREEP]), 2 * N_SUB + 1))
        _cpiezo.creep_decay_table(pp, dt, N_SUB, e)
        xs = np.empty(2 * N_SUB + 1)
        for i in range(n):
            _cpiezo.static_positions(100e-6, s, pp, e, xs)
            _cpiezo.rk4_period(i * TS, dt, N_SUB, s, xs, pp, ftab)
            _cpiezo.creep_advance(100e-6, s, e)
        return float(s[0])

    return loop, "piezodob._c._piezo.rk4_period"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller sizes, fewer repeats")
    args = parser.parse_args()
    n_exact = 20_000 if args.quick else 200_000
    n_rk4 = 10_000 if args.quick else 100_000
    repeats = 3 if args.quick else 5
    plants = {"creep": PiezoActuator(), "creep_mode2": PiezoActuator(second_mode=SecondMode())}
    sine = SineForce(2.0, 50.0).table()
    zero = NoForce().table()
    rk4, rk4_kernel = _rk4_loop()

    out: dict[str, object] = {"Ts": TS, "n_exact": n_exact, "repeats": repeats}
    keys = ("advance_exact_ns", "exact_period_sine_ns", "rk4_period_ns", "rk4_period_sine_ns",
            "speedup", "speedup_sine")
    res: dict[str, dict[str, float]] = {k: {} for k in keys}
    t0 = time.perf_counter()
    for plant in plants.values():
        pp = plant.params_array()
        M, e = period_matrices(pp, TS)
        s = np.zeros(plant.n_state)
        _loop_exact(M, e, s, 10)
        _loop_exact_force(M, e, s, sine, 10)
        if rk4 is not None:
            rk4(pp, s, zero, 10)
            rk4(pp, s, sine, 10)
    out["compile_seconds"] = time.perf_counter() - t0

    for name, plant in plants.items():
        pp = plant.params_array()
        M, e = period_matrices(pp, TS)
        s = np.zeros(plant.n_state)
        t = median_time(lambda: _loop_exact(M, e, s, n_exact), repeats)  # noqa: B023
        res["advance_exact_ns"][name] = t / n_exact * 1e9
        s = np.zeros(plant.n_state)
        t = median_time(lambda: _loop_exact_force(M, e, s, sine, n_exact), repeats)  # noqa: B023
        res["exact_period_sine_ns"][name] = t / n_exact * 1e9
        for key, tab in (("rk4_period_ns", zero), ("rk4_period_sine_ns", sine)):
            s = np.zeros(plant.n_state)
            t = median_time(lambda: rk4(pp, s, tab, n_rk4), repeats)  # noqa: B023
            res[key][name] = t / n_rk4 * 1e9
        res["speedup"][name] = res["rk4_period_ns"][name] / res["advance_exact_ns"][name]
        res["speedup_sine"][name] = (res["rk4_period_sine_ns"][name]
                                     / res["exact_period_sine_ns"][name])
    out["n_rk4"] = n_rk4
    out["n_sub"] = N_SUB
    out["rk4_kernel"] = rk4_kernel
    out.update({k: v for k, v in res.items() if v})
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
