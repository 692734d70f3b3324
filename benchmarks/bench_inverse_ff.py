"""Inverse-dynamics feedforward on the 20 um staircase: every built-in controller with
and without it (prints JSON; nothing is asserted).

Usage::

    python benchmarks/bench_inverse_ff.py [--quick] [--method exact|zpetc]
                                          [--controller NAME ...] [--workers N]

For each controller: the staircase scenario as shipped (``piezodob simulate staircase``)
and with ``[feedforward] kind = "inverse-dynamics"`` (the loop's dynamics identified on
the bench, inverted stably, the controller wrapped in ``Shaped``).  Per run: the RMS
error over the run after 0.5 s [um], the slowest settling into +-10 nm and into +-1 %
of the step (from the start of each 20 ms transition) [ms], how many steps settled into
+-10 nm, the largest error; and whether the issue's target holds: RMS <= 0.020 um and
every step within +-10 nm by 5 ms after its transition (25 ms from its start).  CPU
and wall time of each variant (the feedforward's includes the identification and the
table).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from typing import Any

from piezodob.experiments.config import apply_overrides, load_scenario
from piezodob.experiments.registry import CONTROLLERS
from piezodob.experiments.runner import jsonable, run_scenario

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


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; print one JSON object."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="the scenario's quick version")
    p.add_argument("--method", choices=("exact", "zpetc"), default="exact")
    p.add_argument("--controller", action="append", help="default: every built-in one")
    p.add_argument("--workers", type=int, default=1)
    args = p.parse_args(argv)
    names = args.controller or list(CONTROLLERS)
    base = load_scenario("staircase")
    variants = {"none": base,
                "inverse-dynamics": apply_overrides(
                    base, ["feedforward.kind=inverse-dynamics",
                           f"feedforward.method={args.method}"])}
    out: dict[str, Any] = {"scenario": "staircase", "quick": args.quick,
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
        out["controllers"][name] = row
    out["meeting_target"] = [n for n in names
                             if out["controllers"][n]["inverse-dynamics"]["meets_target"]]
    print(json.dumps(jsonable(out), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
