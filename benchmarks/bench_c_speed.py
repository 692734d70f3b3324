"""The C piezo loop's own cost per tick, per built-in controller, for one or more builds of
``piezodob._c._piezo`` side by side in one process.  Prints JSON.

Each build (a path to a ``_piezo*.so``; the installed one when none is given) is loaded
under its own file name, so an old and a new build run in interleaved rounds (build A, B,
A, B, ...) on the same captured bundles (the Fig. 13 bench of ``bench_sim``: the
identified model, ``force-dob-on``, every channel recorded): a slow spell of the shared
machine hits all alike.  Figures: the thread's CPU time per tick (median and minimum
over the rounds; the wall time's median beside it), and for two builds or more the
median paired ratio of the first build's time to each other's (above 1: the other is
faster).  The loop's results (state, record, metrics) of every build are compared with
the first's, bit for bit (a difference is reported on stderr: a measurement variant
that changes results may still be timed).

Run: ``python benchmarks/bench_c_speed.py [--rounds N] [--ticks N] [--only a,b] [so ...]``
(Fig. 13, mdob-smc with the observer on from the scenario's time, is always timed too).
"""

from __future__ import annotations

import argparse
import importlib.machinery
import importlib.util
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from typing import Any

import numpy as np

import bench_sim
import piezodob.sim.piezo as sim_piezo
from bench_c_loop import _capture, _fresh
from piezodob.experiments.registry import CONTROLLERS, build_controller


def _load(path: str, j: int, tmp: str) -> Any:
    """Build ``path`` loaded from a private copy (the file the package imported, loaded
    again under its own path, does not give a module of its own)."""
    path = shutil.copy(path, os.path.join(tmp, f"b{j}_{os.path.basename(path)}"))
    loader = importlib.machinery.ExtensionFileLoader("piezodob._c._piezo", path)
    spec = importlib.util.spec_from_file_location("piezodob._c._piezo", path, loader=loader)
    assert spec is not None
    mod = importlib.util.module_from_spec(spec)
    loader.exec_module(mod)
    return mod


def _run(mod: Any, a: tuple) -> tuple[float, float, tuple]:
    kind, n, b, sc, r, cp, cs = _fresh(a)
    w0, c0 = time.perf_counter(), time.thread_time()
    done = mod.piezo_loop(kind, n, b, sc, r, cp, cs)
    w, c = time.perf_counter() - w0, time.thread_time() - c0
    return w, c, (done, tuple(r), cs)


def _same(x: tuple, y: tuple) -> bool:
    if x[0] != y[0]:
        return False
    arrs = [*zip(x[1], y[1], strict=True), (x[2], y[2])]
    return all(np.array_equal(p, q, equal_nan=True) for p, q in arrs)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("so", nargs="*", help="builds of _piezo (default: the installed one)")
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--ticks", type=int, default=20_000)
    ap.add_argument("--only", default="", help="controllers, comma-separated (default: all)")
    args = ap.parse_args()
    tmp = tempfile.mkdtemp(prefix="bench_c_speed_")
    mods = [_load(p, j, tmp) for j, p in enumerate(args.so)] or [sim_piezo._cpiezo]
    names = [f"{j}:{os.path.basename(p)}" for j, p in enumerate(args.so)] or ["installed"]
    ctrls = [n for n in args.only.split(",") if n] or list(CONTROLLERS)
    case = bench_sim._build_case()
    ts = case["Ts"]
    out: dict[str, Any] = {"rounds": args.rounds, "ticks": args.ticks, "builds": names,
                           "load_avg_start": os.getloadavg()[0]}
    caps = {}
    for name in [*ctrls, "fig13"]:
        ctrl = (case["controller"] if name == "fig13"
                else build_controller(name, case["model"], Ts=ts, observer_on=0.0))
        caps[name] = _capture(case, ctrl, args.ticks * ts)
        ref = None
        for mod in mods:  # warm, and the results of every build equal
            res = _run(mod, caps[name])[2]
            if ref is None:
                ref = res
            elif not _same(ref, res):
                print(f"{name}: the builds' results differ", file=sys.stderr)
    cpu: dict[str, list[list[float]]] = {n: [] for n in caps}
    wall: dict[str, list[list[float]]] = {n: [] for n in caps}
    for _ in range(args.rounds):
        for name, a in caps.items():
            row_c, row_w = [], []
            for mod in mods:
                w, c, _res = _run(mod, a)
                row_c.append(c / args.ticks * 1e9)
                row_w.append(w / args.ticks * 1e9)
            cpu[name].append(row_c)
            wall[name].append(row_w)
    res: dict[str, Any] = {}
    for name in caps:
        ent: dict[str, Any] = {}
        for j, b in enumerate(names):
            ent[b] = {"cpu_ns": statistics.median(r[j] for r in cpu[name]),
                      "cpu_ns_min": min(r[j] for r in cpu[name]),
                      "wall_ns": statistics.median(r[j] for r in wall[name])}
            if j > 0:
                ent[b]["ratio_cpu"] = statistics.median(r[0] / r[j] for r in cpu[name])
        res[name] = ent
    shutil.rmtree(tmp, ignore_errors=True)  # the builds stay mapped
    out["loop_ns_per_tick"] = res
    out["load_avg_end"] = os.getloadavg()[0]
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
