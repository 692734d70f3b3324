"""The play kernels in C (piezodob._c._play) against numba (hysteresis.play); prints JSON.

Both run in this process on the same inputs, in interleaved rounds (C, numba, C, ...);
each figure is the median over the rounds, after one warm-up call of each (numba's
compile or cache load is not timed).

Keys (per kernel: ``c_s``, ``numba_s`` [s per call] and ``speedup`` = numba / c)
----
operator_outputs
    20 operators x 100 000 samples (identification's regressor matrix, allocated by
    the call): bound by writing the 16 MB result (see ``np_ones_same_shape_s``, the
    time of ``np.ones`` of that shape).
operator_outputs_10k
    The same on the first 10 000 samples (a result that stays in the cache).
chain_apply_pi
    A classical PI of 20 operators over 100 000 samples.
chain_apply_modified
    A modified PI, 20 operators and 6 dead zones after them, 100 000 samples.
play_kernel
    One operator over 1 000 000 samples.
packed_chain_step_call
    One call from Python of the packed chain step (20 operators): the fixed cost of a
    call (argument checks included).
bit_identical
    Every output above equal bit for bit between the two.

Run: ``python benchmarks/bench_c_play.py [--quick]``.
"""

from __future__ import annotations

import argparse
import importlib
import json
import statistics
import time
from collections.abc import Callable

import numpy as np

from piezodob._c import _play as c_play
from piezodob.hysteresis.play import pack_chain

nb_play = importlib.import_module("piezodob.hysteresis.play")


def _interleaved(fns: dict[str, Callable[[], object]], rounds: int) -> dict[str, float]:
    times: dict[str, list[float]] = {k: [] for k in fns}
    for fn in fns.values():
        fn()
    for _ in range(rounds):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t0)
    return {k: statistics.median(v) for k, v in times.items()}


def _pair(c: Callable[[], object], nb: Callable[[], object], rounds: int) -> dict[str, float]:
    t = _interleaved({"c": c, "numba": nb}, rounds)
    return {"c_s": t["c"], "numba_s": t["numba"], "speedup": t["numba"] / t["c"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer rounds")
    args = parser.parse_args()
    rounds = 5 if args.quick else 21
    rng = np.random.default_rng(0)
    n, m = 100_000, 20
    v = np.cumsum(rng.normal(size=n)) * 0.05 + np.sin(np.arange(n) * 2e-3) * 10
    r = np.linspace(0.0, 8.0, m)
    w = rng.uniform(0.1, 1.0, size=m)
    z0 = np.zeros(m)
    e = np.zeros(0)
    pi = (0.1, e, e, r, w, e, e, 0.2)
    dz_d = np.array([-6.0, -3.0, 0.0, 2.0, 4.0, 7.0])
    mod = (0.0, e, e, r, w, dz_d, rng.uniform(0.1, 1.0, size=6), 0.2)
    out: dict[str, object] = {"n_samples": n, "n_operators": m, "rounds": rounds}
    same = []

    out["operator_outputs"] = _pair(lambda: c_play.operator_outputs(v, r, z0),
                                    lambda: nb_play.operator_outputs(v, r, z0), rounds)
    same.append(np.array_equal(c_play.operator_outputs(v, r, z0),
                               nb_play.operator_outputs(v, r, z0)))
    vs = v[:10_000]
    out["operator_outputs_10k"] = _pair(lambda: c_play.operator_outputs(vs, r, z0),
                                        lambda: nb_play.operator_outputs(vs, r, z0), rounds)
    out["np_ones_same_shape_s"] = _interleaved({"x": lambda: np.ones((n, m))}, rounds)["x"]

    for key, arrays in (("chain_apply_pi", pi), ("chain_apply_modified", mod)):
        oc, on = np.empty(n), np.empty(n)

        def run_c(arrays: tuple = arrays, oc: np.ndarray = oc) -> None:
            c_play.chain_apply(v, np.zeros(m), *arrays, oc)

        def run_nb(arrays: tuple = arrays, on: np.ndarray = on) -> None:
            nb_play.chain_apply(v, np.zeros(m), *arrays, on)

        out[key] = _pair(run_c, run_nb, rounds)
        same.append(np.array_equal(oc, on))

    v1 = np.cumsum(rng.normal(size=10 * n))
    oc, on = np.empty(v1.size), np.empty(v1.size)
    out["play_kernel"] = _pair(lambda: c_play.play_kernel(v1, 0.5, 0.0, oc),
                               lambda: nb_play.play_kernel(v1, 0.5, 0.0, on), rounds)
    same.append(np.array_equal(oc, on))

    q = pack_chain(pi)
    zc, zn = np.zeros(m), np.zeros(m)
    calls = 2000

    def step_c() -> None:
        for k in range(calls):
            c_play.packed_chain_step(float(k % 7), zc, q)

    def step_nb() -> None:
        for k in range(calls):
            nb_play.packed_chain_step(float(k % 7), zn, q)

    t = _pair(step_c, step_nb, rounds)
    out["packed_chain_step_call"] = {"c_s": t["c_s"] / calls, "numba_s": t["numba_s"] / calls,
                                     "speedup": t["speedup"]}
    same.append(np.array_equal(zc, zn))
    out["bit_identical"] = bool(all(same))
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
