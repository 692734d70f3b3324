"""How the exact discretisation changes the reproduced metrics; prints one JSON object.

For each tracking scenario of ``piezodob reproduce`` (full length, or ``--quick``) and
each built-in controller, the whole-run RMS tracking error (after 0.5 s, as in
metrics.json) with the period integrated by 10 RK4 sub-steps (``integrator="rk4"``,
the engine's former and only scheme: the new engine reproduces the old one bit for
bit on this path) and exactly (``integrator="exact"``, the default now), on

* the default bench (1 nm noise, 16-bit ADC and DAC), and
* the same bench with the ADC and DAC grids removed (``bits=None``, noise kept).

Keys: ``bench.<scenario>.<controller>`` and ``unquantized.<scenario>.<controller>``,
each ``{"rk4_um", "exact_um", "rel_change"}``, and per group ``max_rel_change``.

Reading it: the two schemes differ by about 1e-12 m per period in open loop (RK4's
truncation error; the exact scheme has none for the quadratic-held force).  On the
default bench such a difference occasionally moves a sample across an ADC code
boundary (6.9 nm), the controllers react to a different code, and the closed-loop
trajectories decorrelate at the nanometre level: the metrics change by the run-to-run
spread of a quantised loop (0.1-1 % for the chattering sliding-mode laws), not by the
discretisation error.  Without the grids the same runs agree to many more digits.

Run: ``python benchmarks/compare_integrators.py [--quick]``.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace

import numpy as np

from piezodob.experiments.bench import bench_from
from piezodob.experiments.config import load_scenario
from piezodob.experiments.identification import run_identification
from piezodob.experiments.registry import build_controller
from piezodob.experiments.runner import faults_of, force_of, reference_of
from piezodob.sim import DAC, SimulationResult, simulate

SCENARIOS = ("sine", "multisine", "force-dob-late", "force-dob-on")


def _rms(res: SimulationResult) -> float:
    k0 = round(0.5 / float(res.params["Ts"]))
    e = res.x[k0:] - res.reference[k0:]
    return float(np.sqrt(np.mean(e * e)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the scenarios' quick lengths")
    args = parser.parse_args()
    ident = load_scenario("identification").timed(args.quick)
    model = run_identification(ident, bench_from(ident.get("bench", {}))).model
    out: dict[str, dict] = {"bench": {}, "unquantized": {}}
    for name in SCENARIOS:
        data = load_scenario(name).timed(args.quick)
        bench = bench_from(data.get("bench", {}))
        grids = {"bench": bench,
                 "unquantized": replace(bench, sensor=replace(bench.sensor, bits=None),
                                        dac=DAC(bits=None))}
        for group, b in grids.items():
            row = out[group].setdefault(name, {})
            for ctrl_name in data["controllers"]:
                ctrl = build_controller(ctrl_name, model, Ts=b.Ts,
                                        observer_on=data.get("observer", {}).get("on", 0.0),
                                        gains=data.get("gains"))
                rms = {integ: _rms(simulate(b.plant, ctrl, reference_of(data),
                                            data["duration"], force=force_of(data),
                                            faults=faults_of(data), integrator=integ,
                                            **b.kwargs()))
                       for integ in ("rk4", "exact")}
                row[ctrl_name] = {"rk4_um": rms["rk4"] * 1e6, "exact_um": rms["exact"] * 1e6,
                                  "rel_change": rms["exact"] / rms["rk4"] - 1.0}
    for group in ("bench", "unquantized"):
        out[f"max_rel_change_{group}"] = max(
            abs(c["rel_change"]) for s in out[group].values() for c in s.values())
    out["quick"] = args.quick
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
