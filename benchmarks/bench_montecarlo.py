"""Benchmark of Monte Carlo studies (``piezodob montecarlo``); prints one JSON object.

Case: the ``sine`` scenario (150 + 120 sin 3t µm, identified 10-operator PI inverse,
default bench) with ``duration = 10`` s (10 000 ticks a run), controller ``dob-smc``
(``--controller``), the built-in ``default`` spread (±20 % m, c, k; hysteresis ±5 %;
noise x0.5–2; delay 0 or 1 sample), seed 0, the default batch size.  Every study writes
its Parquet store to a temporary directory (the writes are inside the timings).

Keys
----
runs_10000_local_pool_s
    Wall time of ``run_montecarlo`` with ``n = 10000`` on the default local pool
    (``workers`` processes), everything included: starting the worker processes, each
    worker's setup (identification, kernel loading), the runs, the store writes and the
    summary.  Target: < 60 s on this 2-core machine.
runs_per_s_local_pool
    ``10000 / runs_10000_local_pool_s``.
dask_runs, dask_1_worker_s, dask_2_workers_s, dask_speedup
    A study of ``dask_runs`` runs on a Dask ``LocalCluster`` (processes, one thread per
    worker) of 1 and of 2 workers, timed after a warm-up study on the same cluster (so
    each worker has built its setup: the cluster's start and the setup are not inside
    the timing; they are in ``dask_startup_s``).  Target: speedup >= 1.7.
local_1_worker_s, local_2_workers_s, local_speedup
    The ``dask_runs`` study on the local process pool with 1 and 2 processes, the
    pool's start and each process's setup included.
threads_runs, threads_2_s, threads_1_s, threads_speedup
    The same on in-process threads (``pool="threads"``) for comparison: these share the
    interpreter (the runs' Python set-up holds the GIL) and the calling process's
    multi-threaded BLAS.
calibration_2_processes_speedup
    Measured before and after the studies: what two processes gain over one on this
    machine right now, for a pure-Python arithmetic loop (no piezodob, no I/O): the
    ceiling of any 2-worker speedup measured in the same minutes (about 2 on an idle
    2-core machine; about 1 when other work holds one core).
cpu_count, load_average_before, load_average_after
    ``os.cpu_count()`` and ``os.getloadavg()`` (1, 5, 15 min) before and after: the
    timings mean little when other work shares the CPUs (a load above ``cpu_count``).

Usage: ``PYTHONPATH=src python benchmarks/bench_montecarlo.py [--n 10000] [--dask-runs
2000] [--threads-runs 400] [--controller dob-smc]``.
"""

from __future__ import annotations

import argparse
import json
import logging
import multiprocessing
import os
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from piezodob.experiments.config import apply_overrides, load_scenario
from piezodob.studies.montecarlo import MonteCarloStudy, run_montecarlo
from piezodob.studies.spread import load_spread


def _spin(n: int) -> float:
    t0 = time.perf_counter()
    s = 0
    for i in range(n):
        s += i % 7
    return time.perf_counter() - t0


def _calibration(n: int = 6_000_000) -> float:
    """Throughput of 2 processes over 1 for a pure-Python loop (see the keys)."""
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=2, mp_context=ctx) as ex:
        list(ex.map(_spin, [1000, 1000]))  # start both
        t0 = time.perf_counter()
        ex.submit(_spin, n).result()
        one = time.perf_counter() - t0
        t0 = time.perf_counter()
        list(ex.map(_spin, [n, n]))
        two = time.perf_counter() - t0
    return 2.0 * one / two


def _study(n: int, controller: str, duration: float) -> MonteCarloStudy:
    sc = apply_overrides(load_scenario("sine"), [f"duration={duration}"])
    return MonteCarloStudy(sc, controller, n, load_spread("default"), seed=0)


def _timed(study: MonteCarloStudy, tmp: Path, name: str, **kw: object) -> float:
    t0 = time.perf_counter()
    run_montecarlo(study, tmp / name, **kw)
    return time.perf_counter() - t0


def _dask(study: MonteCarloStudy, warm: MonteCarloStudy, tmp: Path, workers: int
          ) -> tuple[float, float]:
    from distributed import Client, LocalCluster

    t0 = time.perf_counter()
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                      host="127.0.0.1", dashboard_address=None,
                      silence_logs=logging.ERROR) as cluster, Client(cluster):
        # warm-up: every worker builds (and caches) the setup
        run_montecarlo(warm, tmp / f"dask-warm-{workers}", dask=cluster.scheduler_address)
        startup = time.perf_counter() - t0
        t = _timed(study, tmp, f"dask-{workers}", dask=cluster.scheduler_address)
    return t, startup


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=10_000)
    p.add_argument("--dask-runs", type=int, default=2000)
    p.add_argument("--threads-runs", type=int, default=400)
    p.add_argument("--controller", default="dob-smc")
    p.add_argument("--duration", type=float, default=10.0)
    a = p.parse_args()
    out: dict[str, object] = {"cpu_count": os.cpu_count(), "controller": a.controller,
                              "duration_s": a.duration, "spread": "default",
                              "load_average_before": [round(x, 2) for x in os.getloadavg()]}
    with tempfile.TemporaryDirectory(prefix="piezodob-bench-mc-") as d:
        tmp = Path(d)
        calib = [_calibration()]
        # the first run (the plants' period matrices), here
        _timed(_study(4, a.controller, a.duration), tmp, "compile", pool="threads", workers=1)
        if a.n:
            t = _timed(_study(a.n, a.controller, a.duration), tmp, "local", workers=2)
            out.update(runs=a.n, runs_10000_local_pool_s=round(t, 2) if a.n == 10_000
                       else None, local_pool_s=round(t, 2), runs_per_s_local_pool=round(a.n / t))
        if a.dask_runs:
            st = _study(a.dask_runs, a.controller, a.duration)
            warm = _study(8, a.controller, a.duration)
            t1, s1 = _dask(st, warm, tmp, 1)
            t2, s2 = _dask(st, warm, tmp, 2)
            out.update(dask_runs=a.dask_runs, dask_1_worker_s=round(t1, 2),
                       dask_2_workers_s=round(t2, 2), dask_speedup=round(t1 / t2, 2),
                       dask_startup_s=[round(s1, 2), round(s2, 2)])
            l1 = _timed(st, tmp, "local-1", workers=1)
            l2 = _timed(st, tmp, "local-2", workers=2)
            out.update(local_1_worker_s=round(l1, 2), local_2_workers_s=round(l2, 2),
                       local_speedup=round(l1 / l2, 2))
        if a.threads_runs:
            st = _study(a.threads_runs, a.controller, a.duration)
            t1 = _timed(st, tmp, "threads-1", pool="threads", workers=1)
            t2 = _timed(st, tmp, "threads-2", pool="threads", workers=2)
            out.update(threads_runs=a.threads_runs, threads_1_s=round(t1, 2),
                       threads_2_s=round(t2, 2), threads_speedup=round(t1 / t2, 2))
    calib.append(_calibration())
    out["calibration_2_processes_speedup"] = [round(x, 2) for x in calib]
    out["load_average_after"] = [round(x, 2) for x in os.getloadavg()]
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
