"""The Bouc–Wen truth and the creep model in C (piezodob._c._truth) against numba; JSON.

Both run in this process on the same inputs, in interleaved rounds (C, numba, C, ...);
each figure is the median over the rounds of the calling thread's CPU time
(``time.thread_time``: on a shared machine, wall time also counts the waits for a
core), after one warm-up call of each (numba's compile or cache load is not timed).

The voltage sequence is a closed loop's: ``simulate()`` of the default bench
(``PiezoActuator()``, an ``InverseFeedforward`` on a PI model fitted to the Bouc–Wen
major loop, ``MultiSine`` of 3 and 41 rad/s) at 10 kHz for 100 s, 1 000 000 samples
(sensor noise and DAC quantisation included).  ``--synthetic`` uses a seeded random walk
instead (no simulation, quicker).

Keys (per kernel: ``c_s``, ``numba_s`` [s per call] and ``speedup`` = numba / c)
----
bw_apply
    The Bouc–Wen model along the 1 000 000 samples (allocates x and h).
bw_advance_call
    One call from Python of ``bw_advance`` (C binding vs numba's cached entry point):
    the fixed cost of a call.
creep_apply
    The default creep (7 modes) along 1 000 000 held samples.
variants
    ``pzd_bw_relax`` built with ``-DPZD_BW_ONE_EXP`` (one exp, ``1 - e`` from it) and
    ``-DPZD_BW_ONE_EXPM1`` (one expm1): ``bw_apply_s`` beside the default build's, and
    the deviation of their outputs from the default's: ``max_rel_x`` = max over samples
    of ``|x_var - x| / |x|`` (samples with ``|x| >= 1e-3`` of the travel),
    ``max_abs_x_over_travel``, ``max_abs_h_over_hmax`` and ``n_differ`` (samples whose x
    differs at all).
fig13_variants (with ``--fig13 TICKS``)
    The C piezo loop (``piezodob._c._piezo``, built here three times from mod_piezo.c:
    default, ``-DPZD_BW_ONE_EXP``, ``-DPZD_BW_ONE_EXPM1``) on the Fig. 13 bench
    (mdob-smc, ``bench_c_loop``'s capture of what ``simulate()`` passes it), TICKS
    ticks: ``ns_per_tick`` (CPU, median), ``speedup`` over the default, and the
    deviation of the metric sums (``met_max_rel``) and of the recorded channels
    (``rec_max_over_range``) from the default build's.
bit_identical
    Every C output above equal bit for bit to numba's.

Run: ``python benchmarks/bench_c_truth.py [--synthetic] [--rounds N] [--fig13 TICKS]``.
"""

from __future__ import annotations

import argparse
import importlib.machinery
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import sysconfig
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from piezodob._c import _truth as c_truth
from piezodob._c import include_dir, source_dir
from piezodob.hysteresis import boucwen as nb_bw
from piezodob.hysteresis import creep as nb_creep
from piezodob.hysteresis.boucwen import BoucWenHysteresis
from piezodob.hysteresis.creep import CreepParams

N = 1_000_000


def _interleaved(fns: dict[str, Callable[[], object]], rounds: int) -> dict[str, float]:
    """Median CPU time of this thread per call (the machine may be shared: CPU time is
    not inflated by waiting for a core as wall time is), after one warm-up call each."""
    times: dict[str, list[float]] = {k: [] for k in fns}
    for fn in fns.values():
        fn()
    for _ in range(rounds):
        for k, fn in fns.items():
            t0 = time.thread_time()
            fn()
            times[k].append(time.thread_time() - t0)
    return {k: statistics.median(v) for k, v in times.items()}


def _pair(c: Callable[[], object], nb: Callable[[], object], rounds: int) -> dict[str, float]:
    t = _interleaved({"c": c, "numba": nb}, rounds)
    return {"c_s": t["c"], "numba_s": t["numba"], "speedup": t["numba"] / t["c"]}


def _closed_loop_voltage() -> np.ndarray:
    from piezodob.control import InverseFeedforward
    from piezodob.hysteresis.identify import fit_pi
    from piezodob.plants.piezo import PiezoActuator
    from piezodob.sim import MultiSine, simulate

    v = np.concatenate([np.linspace(-20.0, 120.0, 2001), np.linspace(120.0, -20.0, 2001)])
    fit = fit_pi(v, BoucWenHysteresis().apply(v), n_operators=10)
    res = simulate(PiezoActuator(), InverseFeedforward(fit.model, kp=0.5, ki=200.0, Ts=1e-4),
                   MultiSine(150e-6, [120e-6, 20e-6], [3.0, 41.0]), duration=N * 1e-4,
                   Ts=1e-4, n_sub=2, record=["v"])
    return np.ascontiguousarray(res.v, dtype=np.float64)


def _synthetic_voltage() -> np.ndarray:
    rng = np.random.default_rng(24)
    return np.clip(50.0 + np.cumsum(rng.normal(0.0, 0.1, N)), -20.0, 120.0)


def _build_variant(define: str, out_dir: Path, module: str = "truth") -> ModuleType:
    """mod_<module>.c compiled with -D<define> (the setup.py flags; "" for none), loaded
    under a name of its own."""
    tag = define or "default"
    so = out_dir / f"{module}_{tag}" / (f"_{module}" + sysconfig.get_config_var("EXT_SUFFIX"))
    so.parent.mkdir()
    cc = os.environ.get("CC", "cc")
    subprocess.run([cc, "-shared", "-fPIC", "-std=c99", "-O2", "-ffp-contract=off",
                    "-fno-math-errno", *([f"-D{define}"] if define else []),
                    f"-I{include_dir()}", f"-I{source_dir()}",
                    f"-I{sysconfig.get_paths()['include']}",
                    str(source_dir() / f"mod_{module}.c"), "-o", str(so), "-lm"], check=True)
    name = f"_{module}_{tag.lower()}._{module}"
    loader = importlib.machinery.ExtensionFileLoader(name, str(so))
    spec = importlib.util.spec_from_file_location(name, str(so), loader=loader)
    assert spec is not None
    mod = importlib.util.module_from_spec(spec)
    loader.exec_module(mod)
    return mod


def _deviation(x: np.ndarray, h: np.ndarray, xv: np.ndarray, hv: np.ndarray,
               travel: float, h_max: float) -> dict[str, Any]:
    big = np.abs(x) >= 1e-3 * travel
    return {
        "max_rel_x": float(np.max(np.abs(xv[big] - x[big]) / np.abs(x[big]))),
        "max_abs_x_over_travel": float(np.max(np.abs(xv - x)) / travel),
        "max_abs_h_over_hmax": float(np.max(np.abs(hv - h)) / h_max),
        "n_differ": int(np.count_nonzero(xv != x)),
    }


def _fig13_variants(ticks: int, rounds: int) -> dict[str, Any]:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import bench_c_loop
    import bench_sim
    from piezodob.experiments.registry import build_controller

    case = bench_sim._build_case()
    ctrl = build_controller("mdob-smc", case["model"], Ts=case["Ts"], observer_on=0.0)
    cap = bench_c_loop._capture(case, ctrl, ticks * case["Ts"])
    out: dict[str, Any] = {"ticks": ticks}
    with tempfile.TemporaryDirectory() as tmp:
        mods = {d or "default": _build_variant(d, Path(tmp), "piezo")
                for d in ("", "PZD_BW_ONE_EXP", "PZD_BW_ONE_EXPM1")}
        runs = {}
        for k, mod in mods.items():
            a = bench_c_loop._fresh(cap)
            mod.piezo_loop(*a)
            runs[k] = a[4]
        fields = type(runs["default"])._fields
        met0 = np.asarray(runs["default"][fields.index("met")])
        rec0 = np.asarray(runs["default"][fields.index("rec")])
        times: dict[str, list[float]] = {k: [] for k in mods}
        for _ in range(rounds):
            for k, mod in mods.items():
                a = bench_c_loop._fresh(cap)
                t0 = time.thread_time()
                mod.piezo_loop(*a)
                times[k].append(time.thread_time() - t0)
    ns = {k: statistics.median(v) / ticks * 1e9 for k, v in times.items()}
    for k in mods:
        met = np.asarray(runs[k][fields.index("met")])
        rec = np.asarray(runs[k][fields.index("rec")])
        nz = met0 != 0.0
        span = np.nanmax(rec0, axis=0) - np.nanmin(rec0, axis=0)
        span[~(span > 0.0)] = 1.0
        out[k] = {"ns_per_tick": ns[k], "speedup": ns["default"] / ns[k],
                  "met_max_rel": float(np.max(np.abs(met[nz] - met0[nz]) / np.abs(met0[nz]),
                                              initial=0.0)),
                  "rec_max_over_range": float(np.nanmax(np.abs(rec - rec0) / span,
                                                        initial=0.0))}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--synthetic", action="store_true", help="a random walk, no simulation")
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--fig13", type=int, default=0, metavar="TICKS",
                    help="also the piezo loop built with the variants, TICKS ticks")
    args = ap.parse_args(argv)
    v = _synthetic_voltage() if args.synthetic else _closed_loop_voltage()
    model = BoucWenHysteresis()
    p = model.p
    rounds = args.rounds
    out: dict[str, Any] = {"n_samples": int(v.size), "voltage": "synthetic" if args.synthetic
                           else "closed loop (simulate, 10 kHz)",
                           "median_abs_dv": float(np.median(np.abs(np.diff(v)))),
                           "rounds": rounds, "load_before": os.getloadavg()[0]}
    same = True

    x, h = c_truth.bw_apply(v, 0.0, p)
    xn, hn = nb_bw.bw_apply(v, 0.0, p)
    same &= bool(np.array_equal(x, xn) and np.array_equal(h, hn))
    out["bw_apply"] = _pair(lambda: c_truth.bw_apply(v, 0.0, p),
                            lambda: nb_bw.bw_apply(v, 0.0, p), rounds)

    from piezodob._jit import entry

    nb_adv = entry(nb_bw.bw_advance)
    same &= c_truth.bw_advance(1e-6, 10.0, 30.0, p) == nb_adv(1e-6, 10.0, 30.0, p)

    def calls(fn: Callable[..., float]) -> Callable[[], None]:
        def run() -> None:
            for _ in range(10_000):
                fn(1e-6, 10.0, 30.0, p)
        return run

    t = _pair(calls(c_truth.bw_advance), calls(nb_adv), rounds)
    out["bw_advance_call"] = {k: (val / 10_000 if k != "speedup" else val)
                              for k, val in t.items()}

    cp = CreepParams().as_array()
    u = np.ascontiguousarray(x)
    z_c, z_n = np.full(7, u[0]), np.full(7, u[0])
    same &= bool(np.array_equal(c_truth.creep_apply(u, 1e-4, z_c, cp),
                                nb_creep.creep_apply(u, 1e-4, z_n, cp))
                 and np.array_equal(z_c, z_n))
    out["creep_apply"] = _pair(lambda: c_truth.creep_apply(u, 1e-4, z_c.copy(), cp),
                               lambda: nb_creep.creep_apply(u, 1e-4, z_n.copy(), cp), rounds)

    travel = float(np.ptp(x))
    variants: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        mods = {d: _build_variant(d, Path(tmp)) for d in ("PZD_BW_ONE_EXP", "PZD_BW_ONE_EXPM1")}
        fns: dict[str, Callable[[], object]] = {"default": lambda: c_truth.bw_apply(v, 0.0, p)}
        for d, mod in mods.items():
            xv, hv = mod.bw_apply(v, 0.0, p)
            variants[d] = _deviation(x, h, xv, hv, travel, model.h_max)
            fns[d] = (lambda m: lambda: m.bw_apply(v, 0.0, p))(mod)
        times = _interleaved(fns, rounds)
    variants["bw_apply_s"] = times
    out["variants"] = variants
    if args.fig13 > 0:
        out["fig13_variants"] = _fig13_variants(args.fig13, rounds)
    out["bit_identical"] = bool(same)
    json.dump(out, sys.stdout, indent=2)
    print()
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
