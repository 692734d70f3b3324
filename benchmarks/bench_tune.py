"""Benchmark of ``piezodob tune`` (prints JSON; nothing is asserted).

Usage::

    python benchmarks/bench_tune.py [--budget N] [--controllers a,b] [--skip-targets]

1. ``tune`` on ``sine`` shortened to 10 s, budget 2000, nominal bench, seed 0, for
   every controller with declared gains: wall time (issue 10's target: under 60 s
   here) and the RMS reached.  The first tuning of the process also pays the loading
   of the compiled kernels; ``setup_s`` is the scenario's setup (identification).
2. The issue's accuracy targets, for those gains: the best tuned controller on
   ``sine`` (20 s, <= 0.004 µm), ``multisine`` (<= 0.008 µm) and the whole of
   ``force-dob-on`` (<= 0.006 µm), and tuned ``mdob-smc`` on ``sine`` (<= 0.010 µm);
   each scenario also tuned on itself (budget 1000) for the controller best on sine.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from piezodob.experiments.config import apply_overrides, load_scenario
from piezodob.experiments.gains import gain_specs
from piezodob.experiments.registry import CONTROLLERS
from piezodob.studies.evaluate import TrackingSetup, evaluate
from piezodob.studies.tuning import tune

TARGETS_UM = {"sine": 0.004, "multisine": 0.008, "force-dob-on": 0.006}
MDOB_SINE_TARGET_UM = 0.010


def _rms_um(setup: TrackingSetup, controller: str, gains: dict[str, float]) -> float:
    return float(evaluate(setup, controller, gains).rms_error[0]) * 1e6


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; print one JSON object."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--budget", type=int, default=2000)
    p.add_argument("--controllers", default=None)
    p.add_argument("--skip-targets", action="store_true")
    args = p.parse_args(argv)
    names = (args.controllers.split(",") if args.controllers
             else [c for c in CONTROLLERS if gain_specs(c)])
    t0 = time.monotonic()
    sine10 = TrackingSetup.from_scenario(apply_overrides(load_scenario("sine"),
                                                         ["duration=10"]))
    out: dict[str, object] = {"setup_s": time.monotonic() - t0, "budget": args.budget,
                              "tune_sine_10s": {}}
    tuned: dict[str, dict[str, float]] = {}
    for c in names:
        t1 = time.monotonic()
        r = tune(sine10, c, budget=args.budget, seed=0, sensitivity=False)
        dt = time.monotonic() - t1
        tuned[c] = r.gains
        out["tune_sine_10s"][c] = {  # type: ignore[index]
            "time_s": round(dt, 2), "evaluations": r.evaluations,
            "rms_um": r.metrics["nominal"]["rms_error_um"],
            "default_rms_um": r.default_metrics["nominal"]["rms_error_um"],
            "rms_voltage_rate_v_s": r.metrics["nominal"]["rms_voltage_rate_v_s"],
            "gains": r.gains}
        print(f"{c}: {dt:.1f} s, {r.metrics['nominal']['rms_error_um']:.4g} µm",
              file=sys.stderr, flush=True)
    if not args.skip_targets:
        model = sine10.model
        targets: dict[str, object] = {}
        for scen, target in TARGETS_UM.items():
            setup = TrackingSetup.from_scenario(load_scenario(scen), model=model)
            rms = {c: _rms_um(setup, c, g) for c in names for g in [tuned[c]]}
            best = min(rms, key=rms.__getitem__)
            row: dict[str, object] = {"target_um": target, "sine_tuned_rms_um": rms,
                                      "best": best, "best_rms_um": rms[best]}
            t1 = time.monotonic()
            own = tune(setup, best, budget=1000, seed=0, sensitivity=False)
            row["tuned_on_itself"] = {
                "controller": best, "budget": 1000, "time_s": round(time.monotonic() - t1, 1),
                "rms_um": own.metrics["nominal"]["rms_error_um"], "gains": own.gains}
            reached = min(rms[best], own.metrics["nominal"]["rms_error_um"])
            row["reached_um"] = reached
            row["met"] = reached <= target
            targets[scen] = row
            print(f"{scen}: {reached:.4g} µm (target {target})", file=sys.stderr, flush=True)
        if "mdob-smc" in tuned:
            sine = TrackingSetup.from_scenario(load_scenario("sine"), model=model)
            m = _rms_um(sine, "mdob-smc", tuned["mdob-smc"])
            targets["mdob-smc sine"] = {"target_um": MDOB_SINE_TARGET_UM, "rms_um": m,
                                        "met": m <= MDOB_SINE_TARGET_UM}
        out["targets"] = targets
    out["total_s"] = round(time.monotonic() - t0, 1)
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
