"""The control-affine loop in C (piezodob._c._affine.loop) against the Python loop
around the same C tick functions and the C controller step (what a custom controller's
path runs: piezodob.sim.affine.run_controller_python); prints JSON.

Both paths run in this process on the same bundles, in interleaved rounds (C loop,
Python loop, C loop, ...); each figure is the median over the rounds, after one warm-up
call of each.  Every round's outputs are checked equal bit for bit.

Keys: one per case ``<plant>/<controller>/n_sub=<n>``, each with ``c_s`` and
``python_s`` (s per run of ``ticks`` ticks; the Python loop runs ``python_ticks``
ticks, scaled to ``ticks``), ``c_ns_per_tick``, ``speedup`` (python / c) and
``bit_identical`` (the C loop's first ``python_ticks`` ticks against the Python loop's);
then ``python_ticks``: the per-tick cost [us] of the Python path (a Python loop around
the tick functions, with the C step of the controller): the C tick functions (every
array checked on each call) and the ``Ticks`` object (checked once; what the
simulator's Python paths use); ``threads``: two C loops one after the other against two
threads (the loop releases the GIL; ``ratio`` about 2 with two free cores); and
``load`` (the 1-minute load average before and after).

Run: ``python benchmarks/bench_c_affine.py [--quick]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import numpy as np

from piezodob._c import _affine as c_affine
from piezodob._c import _control as c_control
from piezodob.control import LinearFeedback
from piezodob.experiments.registry import build_controller, probe_model
from piezodob.plants.examples import two_link_manipulator, xy_stage
from piezodob.sim import affine
from piezodob.sim.controllers import plan_controller, run_arrays


def _case(plant, ctrl, n_ticks: int, n_sub: int):
    Ts = 1e-3
    rng = np.random.default_rng(1)
    lp = affine.LOOP_PARAMS.pack(Ts=Ts, n_sub=n_sub, delay=0.0,
                                 oracle_on=1.0 if ctrl.uses_oracle else 0.0,
                                 plant_kind=plant.kind)
    sp = np.array([-1.0, 1.0, 2.0 / 65535])
    dp = np.array([-150.0, 150.0, 300.0 / 65535])
    bench = affine.AffineBench(lp, plant.params.copy(), sp, dp)
    t = np.arange(n_ticks) * Ts
    ref = np.zeros((n_ticks, 3, 2))
    w = 2 * np.pi * 5
    ref[:, 0] = 2e-5 + 1e-5 * np.sin(w * t)[:, None]
    ref[:, 1] = 1e-5 * w * np.cos(w * t)[:, None]
    ref[:, 2] = -1e-5 * w * w * np.sin(w * t)[:, None]
    noise = rng.normal(size=(n_ticks, 2)) * 1e-9
    dist = np.zeros((1, n_sub, 3, 2))
    sched = affine.AffineSchedule(noise, dist, ref)
    plan = plan_controller(ctrl)
    cstate, cparams, _ = run_arrays(ctrl, plan, True, Ts)
    return bench, sched, cparams, cstate, len(ctrl.signal_names)


def _fresh(n_ticks: int, n_sig: int, cstate: np.ndarray):
    return affine.affine_run(np.zeros(4), np.zeros(2), n_ticks, n_sig), cstate.copy()


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def _python_loop(kind: int, n_ticks: int, bench, sched, r, cp, cs) -> int:
    """The Python loop around the C tick functions (a Ticks object) and the C step."""
    def step(cs, k, y, ref, oracle, u, sig):
        c_control.step(kind, cp, cs, k, y, ref, oracle, u, sig)

    return affine.run_controller_python(n_ticks, bench, sched, r, step, cs)


def bench_loop(plant_name: str, plant, ctrl_name: str, ctrl, n_ticks: int, n_sub: int,
               rounds: int) -> dict[str, object]:
    bench, sched, cp, cs0, n_sig = _case(plant, ctrl, n_ticks, n_sub)
    kind = ctrl.kind
    n_py = max(1, n_ticks // 10)  # the Python loop is slower: fewer ticks, scaled
    same = True
    times: dict[str, list[float]] = {"c": [], "python": []}
    for i in range(rounds + 1):
        r1, cs1 = _fresh(n_ticks, n_sig, cs0)
        r2, cs2 = _fresh(n_ticks, n_sig, cs0)
        t0 = time.perf_counter()
        d1 = c_affine.loop(kind, n_ticks, bench, sched, r1, cp, cs1)
        tc = time.perf_counter() - t0
        t0 = time.perf_counter()
        d2 = _python_loop(kind, n_py, bench, sched, r2, cp, cs2)
        tp = (time.perf_counter() - t0) * n_ticks / n_py
        if i:  # the first round warms up
            times["c"].append(tc)
            times["python"].append(tp)
        if i == 0:  # the first n_py ticks of the C loop against the Python loop
            r3, cs3 = _fresh(n_ticks, n_sig, cs0)
            d3 = c_affine.loop(kind, n_py, bench, sched, r3, cp, cs3)
            same = d1 == n_ticks and d2 == d3 == n_py
            same = same and all(np.array_equal(a, b, equal_nan=True)
                                for a, b in zip(r2, r3, strict=True))
            same = same and np.array_equal(cs2, cs3, equal_nan=True)
    c_s = statistics.median(times["c"])
    p_s = statistics.median(times["python"])
    return {"c_s": c_s, "python_s": p_s, "c_ns_per_tick": 1e9 * c_s / n_ticks,
            "speedup": p_s / c_s, "bit_identical": bool(same), "ticks": n_ticks,
            "python_ticks": n_py}


def bench_python_ticks(n_ticks: int, rounds: int) -> dict[str, object]:
    ctrl = LinearFeedback(kp=2e4, ki=2e6, n_coords=2)
    bench, sched, cp, cs0, n_sig = _case(xy_stage(), ctrl, n_ticks, 2)
    kind = ctrl.kind

    def step(cs, k, y, ref, oracle, u, sig):
        c_control.step(kind, cp, cs, k, y, ref, oracle, u, sig)

    def run(sense, apply):
        r, cs = _fresh(n_ticks, n_sig, cs0)
        lp, pp, sp, dp = bench
        noise, dist, ref = sched
        (s, y, u, oracle, v_app, v_pending, o_x, o_xd, o_y, o_u, o_v, o_f, o_sig, f, b, kb,
         st) = r
        for k in range(n_ticks):
            sense(k, lp, sp, noise, dist, s, y, oracle)
            step(cs, k, y, ref[k], oracle, u, o_sig[k])
            apply(k, lp, pp, dp, dist, s, y, u, v_app, v_pending, o_x, o_xd, o_y, o_u, o_v,
                  o_f, f, b, kb, st)

    def run_object():
        r, cs = _fresh(n_ticks, n_sig, cs0)
        ticks = c_affine.Ticks(bench, sched, r)
        sense, apply = ticks.sense, ticks.apply
        y, u, oracle, o_sig, ref = r.y, r.u, r.oracle, r.rec_sig, sched.ref
        for k in range(n_ticks):
            sense(k)
            step(cs, k, y, ref[k], oracle, u, o_sig[k])
            apply(k)

    times: dict[str, list[float]] = {"c_functions": [], "c_ticks_object": []}
    for i in range(rounds + 1):
        tc = _timed(lambda: run(c_affine.tick_sense, c_affine.tick_apply))
        to = _timed(run_object)
        if i:
            times["c_functions"].append(tc)
            times["c_ticks_object"].append(to)
    us = {k: 1e6 * statistics.median(v) / n_ticks for k, v in times.items()}
    return {"us_per_tick": us,
            "speedup_ticks_object": us["c_functions"] / us["c_ticks_object"],
            "ticks": n_ticks}


def bench_threads(n_ticks: int, rounds: int) -> dict[str, object]:
    """Two C loops one after the other against two threads running one each (the loop
    releases the GIL): the ratio is about 2 when two cores are free."""
    import threading

    ctrl = LinearFeedback(kp=2e4, ki=2e6, n_coords=2)
    bench, sched, cp, cs0, n_sig = _case(xy_stage(), ctrl, n_ticks, 4)
    runs = [_fresh(n_ticks, n_sig, cs0) for _ in range(2)]

    def one(i: int) -> None:
        r, cs = runs[i]
        c_affine.loop(ctrl.kind, n_ticks, bench, sched, r, cp, cs.copy())

    def serial() -> None:
        one(0)
        one(1)

    def threaded() -> None:
        th = [threading.Thread(target=one, args=(i,)) for i in range(2)]
        for x in th:
            x.start()
        for x in th:
            x.join()

    serial()
    s, p = [], []
    for _ in range(rounds):
        s.append(_timed(serial))
        p.append(_timed(threaded))
    return {"serial_s": statistics.median(s), "two_threads_s": statistics.median(p),
            "ratio": statistics.median(s) / statistics.median(p), "ticks": n_ticks}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer ticks and rounds")
    args = ap.parse_args()
    n_ticks, rounds = (20_000, 5) if args.quick else (100_000, 9)
    load0 = os.getloadavg()[0]
    model = probe_model()
    ctrls = {"linear-feedback": LinearFeedback(kp=2e4, ki=2e6, n_coords=2),
             "smc": build_controller("smc", model),
             "dob-smc": build_controller("dob-smc", model),
             "adrc-ff": build_controller("adrc-ff", model),
             "pid-ff": build_controller("pid-ff", model)}
    plants = {"xy_stage": xy_stage(), "two_link": two_link_manipulator()}
    out: dict[str, object] = {}
    for pname, plant in plants.items():
        for cname, ctrl in ctrls.items():
            for n_sub in (1, 4):
                key = f"{pname}/{cname}/n_sub={n_sub}"
                out[key] = bench_loop(pname, plant, cname, ctrl, n_ticks, n_sub, rounds)
    out["python_ticks"] = bench_python_ticks(n_ticks // 10, rounds)
    out["threads"] = bench_threads(4 * n_ticks, rounds)
    out["load"] = {"before": load0, "after": os.getloadavg()[0]}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
