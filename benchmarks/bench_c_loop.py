"""The C piezo loop (piezodob._c._piezo) against the numba loop, side by side.  Prints JSON.

Both engines run in this one process, in interleaved rounds (numba, C, numba, C, ...),
so that a slow spell of the shared machine hits both alike; every figure is a median
over the rounds, and each ratio the median of the rounds' paired ratios (above 1: C
faster).  Wall time and the thread's CPU time are both reported (the CPU time is what
a busy machine does not inflate).

Figures
-------
loop_ns_per_tick
    Per built-in controller (``CONTROLLERS``) on the Fig. 13 bench (``bench_sim``'s
    case: ``force-dob-on``, the identified model), the loop alone on the bundles
    ``simulate()`` builds (``--ticks`` ticks, every channel recorded).
fig13_steps_per_s
    ``simulate()`` end to end, 5 s of the Fig. 13 loop (mdob-smc), with the C loop and
    with the numba loop in its place (``control_steps_per_s`` of ``bench_sim``).
fixed_cost_us
    A 1-tick ``simulate()`` of the Fig. 13 case (median of 21 calls per round).
batch
    ``simulate_batch`` of K = 16 plant variants, 10 s each, on 1 and 2 threads (the C
    loop, GIL released), and the calibration: a pure-compute GIL-free load (hashlib
    over 8 MiB) on 1 and 2 threads, which says how free the second core was.

Run: ``python benchmarks/bench_c_loop.py [--rounds N] [--ticks N] [--quick]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import statistics
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

import bench_sim
import piezodob.sim.piezo as sim_piezo
from piezodob.experiments.registry import CONTROLLERS, build_controller
from piezodob.sim import simulate_batch


def _numba_loop(kind: int, n: int, b: Any, sc: Any, r: Any, cp: np.ndarray,
                cs: np.ndarray) -> int:
    return int(sim_piezo.piezo_loops[kind](n, b, sc, r, cp, cs))


_C_LOOP = sim_piezo.piezo_loop
ENGINES: dict[str, Callable[..., int]] = {"numba": _numba_loop, "c": _C_LOOP}


def _timed(f: Callable[[], Any]) -> tuple[float, float]:
    w0, c0 = time.perf_counter(), time.thread_time()
    f()
    return time.perf_counter() - w0, time.thread_time() - c0


def _capture(case: dict, ctrl: Any, duration: float) -> tuple:
    got: dict[str, tuple] = {}

    def grab(kind: int, n: int, b: Any, sc: Any, r: Any, cp: np.ndarray,
             cs: np.ndarray) -> int:
        got["a"] = (kind, n, b, sc, type(r)(*[a.copy() for a in r]), cp, cs.copy())
        return _C_LOOP(kind, n, b, sc, r, cp, cs)

    sim_piezo.piezo_loop = grab
    try:
        bench_sim._run(case, duration, ctrl)
    finally:
        sim_piezo.piezo_loop = _C_LOOP
    return got["a"]


def _fresh(a: tuple) -> tuple:
    kind, n, b, sc, r, cp, cs = a
    return kind, n, b, sc, type(r)(*[x.copy() for x in r]), cp, cs.copy()


def _median_pair(rows: list[tuple[float, float]]) -> dict[str, float]:
    """rows of (numba, c) samples: medians and the median paired ratio numba / c."""
    return {"numba": statistics.median(r[0] for r in rows),
            "c": statistics.median(r[1] for r in rows),
            "ratio": statistics.median(r[0] / r[1] for r in rows)}


def _with_engine(name: str, f: Callable[[], Any]) -> Callable[[], Any]:
    def run() -> Any:
        sim_piezo.piezo_loop = ENGINES[name]
        try:
            return f()
        finally:
            sim_piezo.piezo_loop = _C_LOOP
    return run


def _hash_load(n: int) -> None:
    buf = bytes(8 << 20)
    for _ in range(n):
        hashlib.sha256(buf).digest()


def _pair_threads(f: Callable[[], Any]) -> float:
    t0 = time.perf_counter()
    with ThreadPoolExecutor(max_workers=2) as pool:
        list(pool.map(lambda _: f(), range(2)))
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--ticks", type=int, default=20_000)
    ap.add_argument("--quick", action="store_true", help="3 rounds, 5000 ticks")
    args = ap.parse_args()
    rounds, ticks = (3, 5000) if args.quick else (args.rounds, args.ticks)
    case = bench_sim._build_case()
    ts = case["Ts"]
    out: dict[str, Any] = {"rounds": rounds, "ticks": ticks,
                           "load_avg_start": os.getloadavg()[0]}
    # --- the loop alone, per controller
    caps = {}
    for name in CONTROLLERS:
        ctrl = build_controller(name, case["model"], Ts=ts, observer_on=0.0)
        caps[name] = _capture(case, ctrl, ticks * ts)
        for eng in ENGINES.values():  # warm: numba's cache, first touches
            eng(*_fresh(caps[name]))
    wall: dict[str, list[tuple[float, float]]] = {n: [] for n in CONTROLLERS}
    cpu: dict[str, list[tuple[float, float]]] = {n: [] for n in CONTROLLERS}
    for _ in range(rounds):
        for name in CONTROLLERS:
            samples = []
            for eng in ("numba", "c"):
                a = _fresh(caps[name])
                samples.append(_timed(lambda e=eng, a=a: ENGINES[e](*a)))
            wall[name].append((samples[0][0] / ticks * 1e9, samples[1][0] / ticks * 1e9))
            cpu[name].append((samples[0][1] / ticks * 1e9, samples[1][1] / ticks * 1e9))
    out["loop_ns_per_tick"] = {n: {"wall": _median_pair(wall[n]), "cpu": _median_pair(cpu[n])}
                               for n in CONTROLLERS}
    out["loop_ratio_min_cpu"] = min(v["cpu"]["ratio"] for v in out["loop_ns_per_tick"].values())
    # --- Fig. 13 end to end, and the fixed cost
    fig_w, fig_c, fix_w, fix_c = [], [], [], []
    n5 = round(5.0 / ts)
    for eng in ENGINES:
        _with_engine(eng, lambda: bench_sim._run(case, 5.0))()
    for _ in range(rounds):
        row_w, row_c, rf_w, rf_c = [], [], [], []
        for eng in ("numba", "c"):
            w, c = _timed(_with_engine(eng, lambda: bench_sim._run(case, 5.0)))
            row_w.append(n5 / w)
            row_c.append(n5 / c)
            one = [_timed(_with_engine(eng, lambda: bench_sim._run(case, ts))) for _ in range(21)]
            rf_w.append(statistics.median(x[0] for x in one) * 1e6)
            rf_c.append(statistics.median(x[1] for x in one) * 1e6)
        fig_w.append((row_w[1], row_w[0]))  # ratio = c rate / numba rate
        fig_c.append((row_c[1], row_c[0]))
        fix_w.append((rf_w[0], rf_w[1]))
        fix_c.append((rf_c[0], rf_c[1]))

    def rates(rows: list[tuple[float, float]]) -> dict[str, float]:
        m = _median_pair(rows)
        return {"numba": m["c"], "c": m["numba"], "ratio": m["ratio"]}

    out["fig13_steps_per_s"] = {"wall": rates(fig_w), "cpu": rates(fig_c)}
    out["fixed_cost_us"] = {"wall": _median_pair(fix_w), "cpu": _median_pair(fix_c)}
    # --- simulate_batch on 1 and 2 threads, with the calibration
    rng = np.random.default_rng(bench_sim.BATCH_SEED)
    plants = [dataclasses.replace(case["plant"], m=case["plant"].m * a, c=case["plant"].c * b,
                                  k=case["plant"].k * c)
              for a, b, c in rng.uniform(0.8, 1.2, (16, 3))]
    bench = case["bench"]
    dur = 2.0 if args.quick else bench_sim.BATCH_DURATION

    def batch(threads: int) -> Any:
        return simulate_batch(plants, [case["controller"]] * len(plants), case["reference"],
                              dur, seeds=list(range(len(plants))), Ts=ts, n_sub=bench.n_sub,
                              sensors=bench.sensor, dac=bench.dac, force=case["force"],
                              threads=threads)

    batch(2)
    b1, b2, h1, h2 = [], [], [], []
    for _ in range(rounds):
        b1.append(_timed(lambda: batch(1))[0])
        b2.append(_timed(lambda: batch(2))[0])
        h1.append(_timed(lambda: _hash_load(8))[0])  # 2 x 4 on one thread
        h2.append(_pair_threads(lambda: _hash_load(4)))
    steps = len(plants) * round(dur / ts)
    out["batch"] = {
        "runs": len(plants), "duration_s": dur,
        "steps_per_s_1": steps / statistics.median(b1),
        "steps_per_s_2": steps / statistics.median(b2),
        "speedup_2_threads": statistics.median(a / b for a, b in zip(b1, b2, strict=True)),
        "calibration_speedup_2_threads": statistics.median(
            a / b for a, b in zip(h1, h2, strict=True)),
    }
    out["load_avg_end"] = os.getloadavg()[0]
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
