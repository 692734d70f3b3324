"""The voltage rate a closed loop needs, against the tuner's old budget (prints JSON).

Usage::

    python benchmarks/bench_tune_rates.py [--scenarios sine,staircase,...] [--quick]

For every built-in tracking scenario (or ``--scenarios``): the RMS voltage rate
``(v_k - v_{k-1}) / Ts`` [V/s] of the inverse feedforward alone (``ff``; the old budget
was twice it) and of every controller with declared gains at its default gains, on the
nominal bench, with their RMS error [µm].  This is the measurement behind the tuner's
default (no voltage-rate penalty unless a budget is given: docs/user-guide.md §3).
"""

from __future__ import annotations

import argparse
import json
import time

from piezodob.experiments.config import builtin_names, load_scenario
from piezodob.experiments.gains import gain_specs
from piezodob.experiments.registry import CONTROLLERS
from piezodob.studies.evaluate import TrackingSetup, evaluate


def main(argv: list[str] | None = None) -> int:
    """Run the measurement; print one JSON object."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenarios", default=None)
    p.add_argument("--quick", action="store_true")
    args = p.parse_args(argv)
    t0, c0 = time.monotonic(), time.process_time()
    names = args.scenarios.split(",") if args.scenarios else [
        n for n in builtin_names() if load_scenario(n).kind == "tracking"]
    ctrls = [c for c in CONTROLLERS if c == "ff" or gain_specs(c)]
    out: dict[str, object] = {}
    for name in names:
        setup = TrackingSetup.from_scenario(load_scenario(name), quick=args.quick)
        row = {}
        for c in ctrls:
            ev = evaluate(setup, c)
            row[c] = {"rms_voltage_rate_v_s": round(float(ev.rms_voltage_rate[0]), 1),
                      "rms_error_um": round(float(ev.rms_error[0]) * 1e6, 5)}
        out[name] = row
    out["wall_s"] = round(time.monotonic() - t0, 1)
    out["cpu_s"] = round(time.process_time() - c0, 1)
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
