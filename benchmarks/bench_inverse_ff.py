"""Inverse-dynamics feedforward on the 20 um staircase: every built-in controller with
and without it (prints JSON; nothing is asserted).

Usage::

    python benchmarks/bench_inverse_ff.py [--quick] [--method exact|zpetc]
                                          [--controller NAME ...] [--workers N]
                                          [--set KEY=VALUE ...] [--budget]
                                          [--reference-id]
                                          [--weighting uniform|reference]

For each controller: the staircase scenario as shipped (``piezodob simulate staircase``)
and with ``[feedforward] kind = "inverse-dynamics"`` (the loop's dynamics identified on
the bench, inverted stably, the controller wrapped in ``Shaped``).  Per run: the RMS
error over the run after 0.5 s [um], the slowest settling into +-10 nm and into +-1 %
of the step (from the start of each 20 ms transition) [ms], how many steps settled into
+-10 nm, the largest error; and whether the issue's target holds: RMS <= 0.020 um and
every step within +-10 nm by 5 ms after its transition (25 ms from its start).  CPU
and wall time of each variant (the feedforward's includes the identification and the
table).

``--set`` overrides the scenario as ``piezodob simulate --set`` does (another step
workload: ``--set 'reference.levels_um=[30,40,50,60,70,60,50,40,30]' --set
reference.dwell=0.3 --set reference.rise_time=0.01``; a gain: ``--set
gains.mdob-smc1.L=2000``).

``--budget``: the error budget of the feedforward run (``piezodob.experiments.budget``'s
idea, one cause removed at a time, the loop re-identified on each bench): the default
bench; an ideal sensor and DAC; no creep; the truth's hysteresis equal to the identified
PI model (the compensator exact); the three together.  Per row: RMS, the slowest and
the median settling into +-10 nm, with and without the feedforward.

``--weighting`` (default ``uniform``) is the identification's ``[feedforward]
weighting`` (``piezodob.experiments.feedforward.identify_loop``; theory §15).

``--reference-id`` (an experiment, not a library option): the loop's linear model
fitted to the run's own motion instead of the multisines -- the reference played once
through the loop without shaping, the error ``e = r - x_meas`` fitted output-error
(Steiglitz-McBride) as ``e = D(q^-1) / A(q^-1) (1 - q^-1) r`` (so ``G = 1 - (1 - q^-1)
D / A`` and ``G(1) = 1`` by construction; ``A`` of order 4, ``D`` of degree 3), then
inverted like the multisine model.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from dataclasses import replace
from typing import Any

import numpy as np
import scipy.signal

from piezodob.control.dynamics import DynamicsModel
from piezodob.control.inversion import inverse_table
from piezodob.control.shaping import FeedforwardTable, Shaped
from piezodob.experiments.bench import Bench, bench_from
from piezodob.experiments.config import Scenario, apply_overrides, gains_for, load_scenario
from piezodob.experiments.feedforward import FeedforwardSpec, feedforward_table
from piezodob.experiments.metrics import tracking_metrics
from piezodob.experiments.registry import CONTROLLERS, build_controller
from piezodob.experiments.runner import (
    jsonable,
    model_for,
    reference_of,
    run_scenario,
    told_delay,
)
from piezodob.hysteresis.base import PlayHysteresis
from piezodob.sim import DAC, Sensor, simulate

#: the issue's target: RMS [um] and settling time from the transition's start [s]
TARGET_RMS_UM = 0.020
TARGET_SETTLE_S = 0.020 + 0.005


def _row(m: dict[str, Any]) -> dict[str, Any]:
    st = m.get("steps", {})
    settle = st.get("settling_time_abs_s", math.nan)
    ok = (m["rms_error_um"] <= TARGET_RMS_UM and st.get("n_settled_abs") == st.get("n_steps")
          and settle <= TARGET_SETTLE_S)
    out = {"rms_error_um": m["rms_error_um"], "max_error_um": m["max_error_um"],
           "settling_abs_ms": settle * 1e3, "settling_rel_ms":
           st.get("settling_time_rel_s", math.nan) * 1e3,
           "settled_abs": f"{st.get('n_settled_abs')}/{st.get('n_steps')}",
           "meets_target": bool(ok)}
    ident = m.get("feedforward", {}).get("identification")
    if ident:
        out["loop_order"] = ident.get("order")
        out["loop_validation_rel_rms"] = ident.get("validation_rel_rms")
    return out


def _settling(m: dict[str, Any]) -> dict[str, Any]:
    """RMS [nm], the slowest and the median settling into +-10 nm [ms], settled/steps."""
    st = m.get("steps", {})
    each = np.array([x["settling_time_abs_s"] for x in st.get("steps", [])], float)
    fin = each[np.isfinite(each)]
    return {"rms_nm": m["rms_error_um"] * 1e3,
            "settling_max_ms": float(np.max(each)) * 1e3 if each.size else math.nan,
            "settling_median_ms": float(np.median(fin)) * 1e3 if fin.size else math.nan,
            "settled": f"{st.get('n_settled_abs')}/{st.get('n_steps')}"}


def _run(data: dict[str, Any], bench: Bench, model: PlayHysteresis, name: str,
         table: FeedforwardTable | None) -> tuple[Any, dict[str, Any]]:
    """One run of ``name`` on ``bench`` (shaped by ``table`` if given), its metrics."""
    ref = reference_of(data)
    ctrl: Any = build_controller(name, model, Ts=bench.Ts, delay=int(told_delay(data)),
                                 gains=gains_for(data, name))
    if table is not None:
        ctrl = Shaped(ctrl, table)
    res = simulate(bench.plant, ctrl, ref, data["duration"], **bench.kwargs())
    return res, tracking_metrics(res, {}, ref.peak_to_peak, ref)


def _lag(x: np.ndarray, s: int) -> np.ndarray:
    return np.r_[np.zeros(s), x[:x.size - s]] if s else x


def reference_model(r: np.ndarray, e: np.ndarray, Ts: float, n: int = 4, p: int = 3,
                    iterations: int = 30) -> DynamicsModel:
    """``G = 1 - (1 - q^-1) D / A`` with ``e ~ D / A (1 - q^-1) r`` fitted output-error
    (Steiglitz-McBride iterations: least squares on the data filtered by ``1 / A``
    of the previous iteration; stopped before a step that would leave ``A``
    unstable)."""
    dr = np.r_[0.0, np.diff(r)]
    a, d = np.ones(1), np.zeros(p + 1)
    for _ in range(iterations):
        xf, ef = scipy.signal.lfilter([1.0], a, dr), scipy.signal.lfilter([1.0], a, e)
        cols = [-_lag(ef, i) for i in range(1, n + 1)] + [_lag(xf, j) for j in range(p + 1)]
        th = np.linalg.lstsq(np.array(cols).T, ef, rcond=None)[0]
        a_new = np.r_[1.0, th[:n]]
        if np.max(np.abs(np.roots(a_new))) >= 1.0:
            break
        a, d = a_new, th[n:]
    c = np.convolve([1.0, -1.0], d)
    size = max(a.size, c.size)
    num = np.pad(a, (0, size - a.size)) - np.pad(c, (0, size - c.size))
    return DynamicsModel.from_transfer(tuple(num.tolist()), tuple(a.tolist()), Ts, delay=0)


def _reference_id_table(data: dict[str, Any], bench: Bench, model: PlayHysteresis,
                        name: str) -> FeedforwardTable:
    """``--reference-id``: the run without shaping, the model fitted to its error after
    the first dwell's start-up (0.9 of a dwell), inverted."""
    res, _ = _run(data, bench, model, name, None)
    r = np.asarray(res.reference, float).reshape(-1)
    e = r - np.asarray(res.y, float).reshape(-1)
    e[:round(0.9 * data["reference"]["dwell"] / bench.Ts)] = 0.0
    g = reference_model(r, e, bench.Ts)
    return inverse_table(g, reference_of(data), data["duration"], bench.Ts)


def _budget(sc: Scenario, quick: bool, name: str, weighting: str
            ) -> list[dict[str, Any]]:
    """``--budget`` for one controller (module docstring)."""
    data = sc.timed(quick)
    bench = bench_from(data.get("bench", {}), data.get("plant"))
    model = model_for(data, None, bench, sc.source, sc.folder)
    plant = bench.plant
    rows = [("default bench", bench),
            ("ideal sensor and DAC", replace(bench, sensor=Sensor.ideal(), dac=DAC.ideal())),
            ("no creep", replace(bench, plant=replace(plant, creep=None))),
            ("truth = identified PI model", replace(bench, plant=replace(
                plant, pi_truth=model))),
            ("truth = PI model, no creep, ideal sensor", replace(
                bench, plant=replace(plant, pi_truth=model, creep=None),
                sensor=Sensor.ideal(), dac=DAC.ideal()))]
    spec = FeedforwardSpec("inverse-dynamics", weighting=weighting)
    out = []
    for how, b in rows:
        w0, c0 = time.perf_counter(), time.process_time()
        _, m0 = _run(data, b, model, name, None)
        table, _ = feedforward_table(spec, b, model, name, reference_of(data),
                                     data["duration"], gains=gains_for(data, name))
        _, m1 = _run(data, b, model, name, table)
        out.append({"bench": how, "without": _settling(m0), "inverse-dynamics": _settling(m1),
                    "wall_s": time.perf_counter() - w0, "cpu_s": time.process_time() - c0})
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; print one JSON object."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="the scenario's quick version")
    p.add_argument("--method", choices=("exact", "zpetc"), default="exact")
    p.add_argument("--controller", action="append", help="default: every built-in one")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override the scenario (as piezodob simulate --set)")
    p.add_argument("--budget", action="store_true",
                   help="the feedforward run's error budget (module docstring)")
    p.add_argument("--weighting", choices=("uniform", "reference"), default="uniform",
                   help="the identification's line weighting (feedforward.weighting)")
    p.add_argument("--reference-id", action="store_true",
                   help="also: the model fitted to the run's own motion (an experiment)")
    args = p.parse_args(argv)
    names = args.controller or list(CONTROLLERS)
    base = apply_overrides(load_scenario("staircase"), args.set)
    if args.budget:
        budget = {n: _budget(base, args.quick, n, args.weighting) for n in names}
        print(json.dumps(jsonable({"scenario": "staircase", "quick": args.quick,
                                   "set": args.set, "weighting": args.weighting,
                                   "budget": budget}), indent=2))
        return 0
    variants = {"none": base,
                "inverse-dynamics": apply_overrides(
                    base, ["feedforward.kind=inverse-dynamics",
                           f"feedforward.method={args.method}",
                           f"feedforward.weighting={args.weighting}"])}
    out: dict[str, Any] = {"scenario": "staircase", "quick": args.quick, "set": args.set,
                           "weighting": args.weighting,
                           "method": args.method, "target": {
                               "rms_error_um": TARGET_RMS_UM,
                               "settling_abs_ms": TARGET_SETTLE_S * 1e3},
                           "cpu_count": os.cpu_count(), "controllers": {}, "time": {}}
    results: dict[str, dict[str, Any]] = {}
    for label, sc in variants.items():
        w0, c0 = time.perf_counter(), time.process_time()
        outcome = run_scenario(sc, quick=args.quick, controllers=names, workers=args.workers)
        out["time"][label] = {"wall_s": time.perf_counter() - w0,
                              "cpu_s": time.process_time() - c0}
        results[label] = outcome.metrics
    for name in names:
        row = {label: _row(results[label][name]) for label in variants}
        row["improvement"] = (results["none"][name]["rms_error_um"]
                              / results["inverse-dynamics"][name]["rms_error_um"])
        for label in variants:
            row[label].update(_settling(results[label][name]))
        if args.reference_id:
            data = base.timed(args.quick)
            bench = bench_from(data.get("bench", {}), data.get("plant"))
            model = model_for(data, None, bench, base.source, base.folder)
            w0, c0 = time.perf_counter(), time.process_time()
            _, m = _run(data, bench, model, name,
                        _reference_id_table(data, bench, model, name))
            row["reference-id"] = {**_row(m), **_settling(m),
                                   "wall_s": time.perf_counter() - w0,
                                   "cpu_s": time.process_time() - c0}
        out["controllers"][name] = row
    out["meeting_target"] = [n for n in names
                             if out["controllers"][n]["inverse-dynamics"]["meets_target"]]
    print(json.dumps(jsonable(out), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
