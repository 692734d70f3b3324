"""Make the shipped tuned gains: ``src/piezodob/experiments/tuned.toml``.

Usage::

    python benchmarks/tune_shipped.py [--budget N] [--controllers a,b] [--jobs 2] [--out FILE]
                                      [--nominal a,b] [--tunes FILE.json] [--check FILE.toml]

Every registered controller with declared gains is tuned on the built-in default
workload (``piezodob tune --controller C`` without a scenario: ``sine`` 10 s weight 1,
``staircase`` weight 0.1, ``force-dob-on`` quick weight 0.1 with its error over the
whole run) with the robust cost over the ``delay-mck`` set (the nominal bench with and
without the one-sample computation delay, the 8 corners of ±20 % m, c, k with the
delay; a scenario's cost is the P95 over them, plus ten times its excess over twice the
nominal cost: the issue's target P95 <= 2x nominal), no voltage-rate penalty, optimiser
seed 0.  The budget is ``BUDGET_PER_GAIN`` candidates per tuned gain (15 generations of
the population of 10 per gain), between ``BUDGET_MIN`` and ``BUDGET_MAX``, unless
``--budget`` gives one for all.

``--nominal A,B`` tunes those controllers on the nominal bench instead (no robust set, no
ratio penalty): the reduced-order designs, whose P95 target conflicts with the transfer
rule (``benchmarks/bench_reduced_cliff.py``).

Then the choice, the transfer rule as a constraint (:func:`select`): among
:func:`candidates` between the defaults and the tuner's optimum, the one of least
workload cost (the tuner's own) that is no worse than the defaults, within
``SELECT_MARGIN`` of the tolerance below, on the scenario's noise seed and the next one,
on every check scenario and on each fault scenario with its fault moved by
``FAULT_SHIFTS`` (a fault's response depends on where it falls; a choice made on one
fault time fits that time); a ``--nominal`` design's robust cost may grow at most
``P95_GROWTH`` times.  None better than the defaults: the defaults.  The optimiser
itself is not constrained (a transfer check per candidate would multiply its cost by
the dozens of check scenarios); the choice among candidates is.

Then the transfer check: each controller's chosen gains against its defaults on every
built-in tracking scenario, quick, each on its own noise seed and on ``SEEDS`` seeds
(the defaults' seed-to-seed spread).  A controller's tuned gains ship only if on no
scenario their RMS error (the scenario's seed) exceeds the defaults' by more than the
tolerance :func:`tolerance` (twice the relative seed-to-seed standard deviation of the
defaults' RMS error on that scenario, at least ``TOL_MIN``); otherwise its table is
written empty (``[gains.C]`` with no keys: the controller's own defaults on any bench)
and the header says so.  ``tests/experiments/test_shipped_gains.py`` checks the file
by the same rule.

The gains file is written atomically, headed by the command, the settings, the cliff
check (unannounced delay, ±20 % m, c, k: P95 over nominal, divergences) and the
per-scenario table.  The whole result is printed as JSON (stdout), with wall and CPU
time.  Progress goes to stderr.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import sys
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from piezodob._io import atomic_write
from piezodob.experiments.config import builtin_names, load_scenario
from piezodob.experiments.gains import gain_specs
from piezodob.experiments.registry import CONTROLLERS
from piezodob.studies.evaluate import TrackingSetup, evaluate
from piezodob.studies.tuning import (
    DEFAULT_WORKLOAD,
    build_workload,
    gains_toml,
    read_gains_file,
    tune,
)

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "src" / "piezodob" / "experiments" / "tuned.toml"
ROBUST = "delay-mck"
#: the issue's robustness target: P95 over the variants <= 2x the nominal error
RATIO = 2.0
BUDGET_PER_GAIN = 150
BUDGET_MIN = 300
BUDGET_MAX = 900
#: noise seeds of the defaults' seed-to-seed spread (the transfer tolerance)
SEEDS = 8
#: the smallest transfer tolerance (relative)
TOL_MIN = 0.01


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def tracking_scenarios() -> list[str]:
    """The built-in tracking scenarios (the transfer check's)."""
    return [n for n in builtin_names() if load_scenario(n).kind == "tracking"]


def tolerance(default_rms: Sequence[float]) -> float:
    """Transfer tolerance from the defaults' RMS errors over several noise seeds:
    ``max(TOL_MIN, 2 std/mean)`` (two standard deviations of one seed's error)."""
    r = np.asarray(default_rms, dtype=float)
    return max(TOL_MIN, 2.0 * float(np.std(r, ddof=1) / np.mean(r)))


def check_setups() -> dict[str, TrackingSetup]:
    """The transfer check's setups: every built-in tracking scenario, quick (built
    before the tuning, so that the check runs on the code the tuning ran on)."""
    return {n: TrackingSetup.from_scenario(load_scenario(n), quick=True)
            for n in tracking_scenarios()}


#: the choice's extra scenarios: each fault scenario with its fault moved by these [s]
#: (the fault's response depends on where in the reference it falls, and a choice made
#: on one fault time alone fits that time: tested on other times, see the report)
FAULT_SHIFTS = (-0.8, -0.4, 0.4, 0.8)


def select_setups() -> dict[str, TrackingSetup]:
    """The choice's constraint scenarios (:func:`select`): the check's, plus each
    built-in scenario with a ``[fault]`` table with its fault moved by
    :data:`FAULT_SHIFTS` (same length)."""
    from piezodob.experiments.config import apply_overrides

    out = check_setups()
    for n in tracking_scenarios():
        sc = load_scenario(n)
        fault = sc.data.get("fault")
        if not isinstance(fault, dict) or "t_start" not in fault:
            continue
        a, b = float(fault["t_start"]), float(fault["t_end"])
        for d in FAULT_SHIFTS:
            moved = apply_overrides(sc, [f"fault.t_start={a + d:g}", f"fault.t_end={b + d:g}"])
            out[f"{n} fault at {a + d:g} s"] = TrackingSetup.from_scenario(moved, quick=True)
    return out


def target_setups() -> dict[str, TrackingSetup]:
    """The targets' setups: the scenarios of :data:`TARGETS`, full length."""
    return {n: TrackingSetup.from_scenario(load_scenario(n)) for n in TARGETS}


def transfer_check(tables: Mapping[str, Mapping[str, float]],
                   setups: Mapping[str, TrackingSetup] | None = None, seeds: int = SEEDS,
                   threads: int | None = None) -> dict[str, dict[str, dict[str, Any]]]:
    """Per scenario and controller: default and tuned RMS error [µm] on the
    scenario's seed (quick), the defaults' tolerance over ``seeds`` seeds and whether
    the tuned gains pass (``tuned <= default (1 + tol)``)."""
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for scen, setup in (setups or check_setups()).items():
        seed0 = int(setup.bench.seed)
        sl = [seed0, *[seed0 + 1 + i for i in range(seeds - 1)]]
        out[scen] = {}
        for name, tuned in tables.items():
            ev = evaluate(setup, name, [{}] * len(sl) + [dict(tuned)], seeds=[*sl, seed0],
                          threads=threads)
            rms = np.where(np.asarray(ev.diverged, dtype=bool), np.inf,
                           np.asarray(ev.rms_error, dtype=float)) * 1e6
            d, t = float(rms[0]), float(rms[-1])
            tol = tolerance(list(rms[:len(sl)])) if np.all(np.isfinite(rms[:len(sl)])) else math.inf
            out[scen][name] = {"default_um": d, "tuned_um": t, "ratio": t / d, "tol": tol,
                               "pass": bool(t <= d * (1 + tol))}
    return out


#: the issue's targets: scenario (full length) -> best shipped RMS error [µm]
TARGETS = {"sine": 0.0045, "multisine": 0.010, "force-dob-on": 0.007}


def targets(tables: Mapping[str, Mapping[str, float]],
            setups: Mapping[str, TrackingSetup] | None = None, threads: int | None = None
            ) -> dict[str, dict[str, Any]]:
    """The issue's targets on the full-length scenarios (default bench, its seed): per
    scenario each controller's RMS error [µm] with the defaults and with ``tables``,
    the best shipped one and whether it meets :data:`TARGETS`."""
    out: dict[str, dict[str, Any]] = {}
    for scen, setup in (setups or target_setups()).items():
        limit = TARGETS[scen]
        rows = {}
        for name, g in tables.items():
            ev = evaluate(setup, name, [{}, dict(g)], threads=threads)
            r = np.where(np.asarray(ev.diverged, dtype=bool), np.inf,
                         np.asarray(ev.rms_error, dtype=float)) * 1e6
            rows[name] = {"default_um": float(r[0]), "shipped_um": float(r[1])}
        best = min(rows, key=lambda n: rows[n]["shipped_um"])
        out[scen] = {"controllers": rows, "best": best,
                     "best_um": rows[best]["shipped_um"], "target_um": limit,
                     "met": bool(rows[best]["shipped_um"] <= limit)}
    return out


def _budget(name: str, budget: int | None) -> int:
    if budget is not None:
        return budget
    return min(BUDGET_MAX, max(BUDGET_MIN, BUDGET_PER_GAIN * len(gain_specs(name))))


def _tune_one(name: str, budget: int, seed: int, t0: float, threads: int | None,
              robust: bool = True) -> dict[str, Any]:
    c0 = time.process_time()
    t1 = time.monotonic()
    wl = build_workload(DEFAULT_WORKLOAD)
    res = tune(wl, name, budget=budget, robust=ROBUST if robust else None, seed=seed,
               threads=threads, sensitivity=False, ratio_limit=RATIO if robust else None,
               check=True,
               progress=lambda m: _log(f"[{time.monotonic() - t0:7.1f} s] {name}: {m}"))
    _log(f"[{time.monotonic() - t0:7.1f} s] {name}: cost {res.cost * 1e6:.4g} µm "
         f"(defaults {res.default_cost * 1e6:.4g})")

    def cliff(chk: Mapping[str, Any]) -> dict[str, Any]:
        return {lb: {k: row.get(k) for k in ("nominal_um", "p95_um", "worst_um",
                                              "p95_over_nominal", "n_diverged")}
                for lb, row in chk.get("scenarios", {}).items()}

    return {"gains": res.gains, "default_gains": res.default_gains, "budget": budget,
            "robust": robust,
            "cost_um": res.cost * 1e6, "default_cost_um": res.default_cost * 1e6,
            "cliff": cliff(res.check), "default_cliff": cliff(res.default_check),
            "warnings": list(res.warnings), "wall_s": time.monotonic() - t1,
            "cpu_s": time.process_time() - c0}


#: the selection's path from the defaults (0) to the tuner's optimum (1), in log gain
PATH = (1.0, 0.75, 0.5, 0.35, 0.25, 0.15, 0.1, 0.05)
#: the selection's margin: a candidate is kept only within this fraction of the
#: check's tolerance, on the scenario's seed and on the next one
SELECT_MARGIN = 0.5
#: a design chosen on the nominal bench (``--nominal``) may not let its robust cost
#: (the P95 over the ``delay-mck`` set, the workload's weights) grow beyond this many
#: times the defaults': the nominal gain must not be bought with a much deeper cliff
P95_GROWTH = 1.5


def candidates(defaults: Mapping[str, float], tuned: Mapping[str, float]
               ) -> list[tuple[str, dict[str, float]]]:
    """The selection's candidates between the defaults and the tuner's optimum: the
    log-gain path :data:`PATH` (linear for a gain with a zero end), the optimum with one
    gain reset to its default, and the defaults with one gain tuned."""
    def mix(a: float) -> dict[str, float]:
        out = {}
        for k, t in tuned.items():
            d = float(defaults[k])
            out[k] = (d ** (1 - a) * t ** a if d > 0 and t > 0 else (1 - a) * d + a * t)
        return out

    out = [(f"path {a:g}", mix(a)) for a in PATH]
    out += [(f"tuned but {k}", {**tuned, k: float(defaults[k])}) for k in tuned]
    out += [(f"defaults but {k}", {**defaults, k: float(tuned[k])}) for k in tuned]
    return out


def _select_one(name: str, defaults: Mapping[str, float], tuned: Mapping[str, float],
                threads: int | None, robust: bool = True) -> dict[str, Any]:
    """The transfer-constrained choice for one controller (:func:`select`)."""
    from piezodob.studies.evaluate import Variant
    from piezodob.studies.tuning import cliff_check, default_variants, workload_cost

    c0, t1 = time.process_time(), time.monotonic()
    cands = candidates(defaults, tuned)
    gl = [g for _, g in cands]
    ok = np.ones(len(cands), dtype=bool)
    worst: list[str] = [""] * len(cands)
    for scen, setup in select_setups().items():
        seed0 = int(setup.bench.seed)
        sl = [seed0, *[seed0 + 1 + i for i in range(SEEDS - 1)]]
        ev = evaluate(setup, name, [{}] * len(sl) + gl + gl,
                      seeds=[*sl, *([seed0] * len(gl)), *([seed0 + 1] * len(gl))],
                      threads=threads)
        rms = np.where(np.asarray(ev.diverged, dtype=bool), np.inf,
                       np.asarray(ev.rms_error, dtype=float))
        d0, d1 = rms[0], rms[1]
        tol = tolerance(list(rms[:len(sl)]))
        t0s, t1s = rms[len(sl):len(sl) + len(gl)], rms[len(sl) + len(gl):]
        lim = 1 + SELECT_MARGIN * tol
        bad = (t0s > d0 * lim) | (t1s > d1 * lim)
        for i in np.nonzero(bad & ok)[0]:
            worst[i] = (f"{scen} {d0 * 1e6:.4g} -> {t0s[i] * 1e6:.4g}"
                        if t0s[i] > d0 * lim else
                        f"{scen} (next seed) {d1 * 1e6:.4g} -> {t1s[i] * 1e6:.4g}")
        ok &= ~bad
    wl = build_workload(DEFAULT_WORKLOAD)
    models = wl.cost_models(None, threads)
    var = list(default_variants(ROBUST)) if robust else [Variant()]
    cost = workload_cost(wl, name, [dict(defaults), *gl], var, models, threads,
                         RATIO if robust else None) * 1e6
    c_def = float(cost[0])
    p95 = np.full(len(cands), math.nan)
    p95_def = math.nan
    if not robust:  # the cliff's growth bound (P95_GROWTH)
        rc = workload_cost(wl, name, [dict(defaults), *gl], list(default_variants(ROBUST)),
                           models, threads, None) * 1e6
        p95_def, p95 = float(rc[0]), rc[1:]
        for i in np.nonzero(ok & (p95 > P95_GROWTH * p95_def))[0]:
            worst[i] = f"robust P95 {p95_def:.4g} -> {p95[i]:.4g}"
        ok &= ~(p95 > P95_GROWTH * p95_def)
    rows = [{"label": lb, "gains": g, "cost_um": float(c), "passes": bool(k), "fails": w,
             "robust_p95_um": None if math.isnan(q) else float(q)}
            for (lb, g), c, k, w, q in zip(cands, cost[1:], ok, worst, p95, strict=True)]
    good = [r for r in rows if r["passes"] and r["cost_um"] < c_def]
    best = min(good, key=lambda r: r["cost_um"]) if good else None
    chosen = dict(best["gains"]) if best else {}
    chk = cliff_check(wl, name, {**defaults, **chosen}, None, models=models, threads=threads)
    cliff = {lb: {k: row.get(k) for k in ("nominal_um", "p95_um", "worst_um",
                                          "p95_over_nominal", "n_diverged")}
             for lb, row in chk.get("scenarios", {}).items()}
    return {"robust": robust, "default_cost_um": c_def,
            "default_robust_p95_um": None if math.isnan(p95_def) else p95_def,
            "candidates": rows,
            "chosen": best["label"] if best else None, "gains": chosen,
            "cost_um": best["cost_um"] if best else c_def, "cliff": cliff,
            "wall_s": time.monotonic() - t1, "cpu_s": time.process_time() - c0}


def select(results: Mapping[str, Mapping[str, Any]], jobs: int
           ) -> dict[str, dict[str, Any]]:
    """The transfer rule as a constraint of the tuning: per controller, among
    :func:`candidates` between its defaults and the tuner's optimum, the one of least
    workload cost (the tuner's own, robust set and ratio penalty included) that is no
    worse than the defaults on every check scenario within :data:`SELECT_MARGIN` of
    the check's tolerance, on the scenario's noise seed and on the next; none (the
    defaults) if no candidate beats the defaults' workload cost."""
    names = list(results)
    if jobs > 1:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futs = {n: pool.submit(_select_one, n, results[n]["default_gains"],
                                   results[n]["gains"], 1, results[n].get("robust", True))
                    for n in names}
            return {n: futs[n].result() for n in names}
    return {n: _select_one(n, results[n]["default_gains"], results[n]["gains"], None,
                           results[n].get("robust", True)) for n in names}


def _fmt(x: float) -> str:
    return f"{x:.4g}" if math.isfinite(x) else "inf"


def main(argv: list[str] | None = None) -> int:
    """Tune, check the transfer, write the gains file; print the result as JSON."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--budget", type=int, default=None, help="candidates per controller "
                   f"(default {BUDGET_PER_GAIN} per gain, {BUDGET_MIN} to {BUDGET_MAX})")
    p.add_argument("--controllers", default=None, help="comma-separated (default: all "
                   "registered controllers with declared gains)")
    p.add_argument("--jobs", type=int, default=2, help="controllers tuned in parallel "
                   "(processes, one thread each; 1: in this process, all threads)")
    p.add_argument("--out", default=str(DEFAULT_OUT))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tunes", metavar="FILE.json", default=None, help="where the tuning "
                   "results are saved as soon as they are made; if the file exists, its "
                   "results are used instead of tuning again (same settings)")
    p.add_argument("--check", metavar="FILE.toml", default=None, help="no tuning: the "
                   "transfer check and the targets of a gains file (e.g. the shipped one), "
                   "as JSON")
    p.add_argument("--nominal", default="", metavar="A,B", help="controllers tuned and "
                   "chosen on the nominal bench (no robust set, no ratio penalty), e.g. "
                   "the reduced-order designs, whose P95 target conflicts with the "
                   "transfer rule (benchmarks/bench_reduced_cliff.py)")
    args = p.parse_args(argv)
    names = (args.controllers.split(",") if args.controllers
             else [c for c in CONTROLLERS if gain_specs(c)])
    nominal = {n for n in args.nominal.split(",") if n}
    t0 = time.monotonic()
    c0 = time.process_time()
    csetups, tsetups = check_setups(), target_setups()
    if args.check is not None:
        given = read_gains_file(args.check)
        tabs = {n: given[n] for n in names if n in given}
        chk = transfer_check(tabs, csetups)
        print(json.dumps({"file": args.check, "transfer": chk,
                          "targets": targets(tabs, tsetups),
                          "passes": {n: all(chk[s][n]["pass"] for s in chk) for n in tabs},
                          "wall_s": time.monotonic() - t0,
                          "cpu_s": time.process_time() - c0}, indent=2))
        return 0
    results: dict[str, dict[str, Any]] = {}
    saved = Path(args.tunes) if args.tunes else None
    if saved is not None and saved.is_file():
        results = {n: r for n, r in json.loads(saved.read_text(encoding="utf-8")).items()
                   if n in names and r.get("robust", True) == (n not in nominal)}
        _log(f"tuning results of {', '.join(results)} read from {saved}")
    else:
        results = {}
    todo = [n for n in names if n not in results]
    if args.jobs > 1 and todo:
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            futs = {n: pool.submit(_tune_one, n, _budget(n, args.budget), args.seed, t0, 1,
                                   n not in nominal) for n in todo}
            for n in todo:
                results[n] = futs[n].result()
    else:
        for n in todo:
            results[n] = _tune_one(n, _budget(n, args.budget), args.seed, t0, None,
                                   n not in nominal)
    if saved is not None and todo:
        old_r = (json.loads(saved.read_text(encoding="utf-8")) if saved.is_file() else {})
        text_r = json.dumps({**{k: v for k, v in old_r.items()
                                if k not in results or k not in todo}, **results},
                            default=str)
        atomic_write(saved, lambda tmp: Path(tmp).write_text(text_r, encoding="utf-8"))
    _log(f"[{time.monotonic() - t0:7.1f} s] transfer-constrained choice")
    chosen = select({n: results[n] for n in names}, args.jobs)
    _log(f"[{time.monotonic() - t0:7.1f} s] transfer check")
    tuned = {n: chosen[n]["gains"] for n in names}
    check = transfer_check(tuned, csetups)
    ships = {n: bool(tuned[n]) and all(check[s][n]["pass"] for s in check) for n in names}
    tables: dict[str, dict[str, float]] = {n: (dict(tuned[n]) if ships[n] else {})
                                          for n in names}
    _log(f"[{time.monotonic() - t0:7.1f} s] targets (full-length runs)")
    goals = targets(tables, tsetups)
    cpu_children = (sum(results[n]["cpu_s"] for n in todo)
                    + sum(c["cpu_s"] for c in chosen.values())) if args.jobs > 1 else 0.0
    wall, cpu = time.monotonic() - t0, time.process_time() - c0 + cpu_children
    command = "python benchmarks/tune_shipped.py" + "".join(
        f" {shlex.quote(a)}" for a in (argv if argv is not None else sys.argv[1:]))
    header = [
        "Tuned gains shipped with piezodob (piezodob simulate ... --gains tuned; piezodob "
        "reproduce shows them beside the defaults).",
        f"made by: {command}  ({wall:.0f} s wall, {cpu:.0f} s CPU)",
        "tuned on the default workload (sine 10 s w 1, staircase w 0.1, force-dob-on quick "
        "w 0.1 scored over the whole run), robust set 'delay-mck' (a scenario's cost = P95 "
        "over 10 variants: nominal with/without the one-sample delay, the ±20 % m, c, k "
        f"corners with it, plus {10:g}x its excess over {RATIO:g}x the nominal), no "
        f"voltage-rate penalty, optimiser seed {args.seed}, budget per controller: "
        + ", ".join(f"{n} {results[n]['budget']}" for n in names) + "."
        + (" Tuned and chosen on the nominal bench instead (no robust set; their robust "
           f"cost, the P95 over 'delay-mck', at most {P95_GROWTH:g}x the defaults'): "
           + ", ".join(sorted(nominal & set(names))) + "." if nominal & set(names) else ""),
        "transfer rule as a constraint: among candidates between the defaults and the "
        "tuner's optimum (the log-gain path, the optimum with one gain reset, the defaults "
        "with one gain tuned) the one of least workload cost that is no worse than the "
        f"defaults on every check scenario, and on each fault scenario with its fault moved "
        f"by {', '.join(f'{d:+g}' for d in FAULT_SHIFTS)} s, within {SELECT_MARGIN:g}x the "
        "check's tolerance, on the scenario's noise seed and the next one; chosen: "
        + ", ".join(
            f"{n} {chosen[n]['chosen'] or 'none (defaults)'}" for n in names) + ".",
        "transfer check: every built-in tracking scenario (quick, its own noise seed), "
        "tuned RMS error <= defaults' x (1 + tol), tol = max(1 %, 2x the defaults' "
        f"relative seed-to-seed std over {SEEDS} seeds); a controller failing it on any "
        "scenario ships an empty table (its defaults).",
        "ships tuned: " + (", ".join(n for n in names if ships[n]) or "none"),
        "ships defaults (empty table): " + (", ".join(
            (f"{n} (worse on " + ", ".join(
                f"{s} {_fmt(check[s][n]['default_um'])} -> {_fmt(check[s][n]['tuned_um'])}"
                for s in check if not check[s][n]["pass"]) + ")") if tuned[n] else
            (f"{n} (no candidate both no worse than the defaults everywhere and of less "
             f"workload cost: the tuner's optimum " + ", ".join(
                 r["fails"] for r in chosen[n]["candidates"][:1] if r["fails"]) + ")")
            for n in names if not ships[n]) or "none"),
        "cliff check of the shipped gains on the workload (unannounced delay, ±20 % m, c, "
        "k; 17 variants): P95/nominal per scenario, diverged:",
    ]
    for n in names:
        cl = chosen[n]["cliff"] if ships[n] else results[n]["default_cliff"]
        header.append(f"  {n}: " + ", ".join(
            f"{lb} x{(row['p95_over_nominal'] or math.inf):.2f}/{row['n_diverged']}"
            for lb, row in cl.items()))
    header.append("targets, full-length runs (best shipped RMS error [µm] <= target): " + ", ".join(
        f"{sc} {g['best']} {g['best_um']:.4g} <= {g['target_um']:g}: "
        f"{'met' if g['met'] else 'NOT met'}" for sc, g in goals.items()))
    header.append("RMS error [µm], default -> shipped, per scenario (quick):")
    for s in check:
        header.append(f"  {s}: " + ", ".join(
            f"{n} {_fmt(check[s][n]['default_um'])}"
            f"->{_fmt(check[s][n]['tuned_um'] if ships[n] else check[s][n]['default_um'])}"
            for n in names))
    text = gains_toml(tables, header)
    atomic_write(args.out, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))
    report = {"robust": ROBUST, "seed": args.seed, "jobs": args.jobs,
              "controllers": results, "chosen": chosen, "transfer": check,
              "ships_tuned": ships, "nominal": sorted(nominal),
              "targets": goals,
              "written": str(args.out), "wall_s": wall, "cpu_s": cpu,
              "cpus": os.cpu_count()}
    print(json.dumps(report, indent=2, default=lambda o: float(o) if isinstance(
        o, np.floating) else str(o)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
