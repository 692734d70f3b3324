"""The C piezo loop (piezodob._c._piezo): its absolute speed.  Prints JSON.

Every figure is a median over ``--rounds`` rounds, given as ``{"c": value}`` under
``"wall"`` (wall time) and ``"cpu"`` (the thread's CPU time, what a busy machine does
not inflate).  To compare with the engine of an older revision, side by side, run
``benchmarks/compare_revisions.py``.

Figures
-------
loop_ns_per_tick
    Per built-in controller (``CONTROLLERS``) on the Fig. 13 bench (``bench_sim``'s
    case: ``force-dob-on``, the identified model), the loop alone on the bundles
    ``simulate()`` builds (``--ticks`` ticks, every channel recorded).
fig13_steps_per_s
    ``simulate()`` end to end, 5 s of the Fig. 13 loop (mdob-smc)
    (``control_steps_per_s`` of ``bench_sim``).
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

_C_LOOP = sim_piezo.piezo_loop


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


def _median(rows: list[float]) -> dict[str, float]:
    """The median of the rounds' samples, under the engine's key."""
    return {"c": statistics.median(rows)}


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
        _C_LOOP(*_fresh(caps[name]))  # warm: first touches
    wall: dict[str, list[float]] = {n: [] for n in CONTROLLERS}
    cpu: dict[str, list[float]] = {n: [] for n in CONTROLLERS}
    for _ in range(rounds):
        for name in CONTROLLERS:
            a = _fresh(caps[name])
            w, c = _timed(lambda a=a: _C_LOOP(*a))
            wall[name].append(w / ticks * 1e9)
            cpu[name].append(c / ticks * 1e9)
    out["loop_ns_per_tick"] = {n: {"wall": _median(wall[n]), "cpu": _median(cpu[n])}
                               for n in CONTROLLERS}
    # --- Fig. 13 end to end, and the fixed cost
    fig_w, fig_c, fix_w, fix_c = [], [], [], []
    n5 = round(5.0 / ts)
    bench_sim._run(case, 5.0)
    for _ in range(rounds):
        w, c = _timed(lambda: bench_sim._run(case, 5.0))
        fig_w.append(n5 / w)
        fig_c.append(n5 / c)
        one = [_timed(lambda: bench_sim._run(case, ts)) for _ in range(21)]
        fix_w.append(statistics.median(x[0] for x in one) * 1e6)
        fix_c.append(statistics.median(x[1] for x in one) * 1e6)
    out["fig13_steps_per_s"] = {"wall": _median(fig_w), "cpu": _median(fig_c)}
    out["fixed_cost_us"] = {"wall": _median(fix_w), "cpu": _median(fix_c)}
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
