"""The shipped tuned gains on variants the choice did not see; prints one JSON object.

Usage::

    python benchmarks/bench_shipped_unseen.py [--gains FILE.toml]

``benchmarks/tune_shipped.py`` chooses each controller's gains under the transfer rule on
the built-in tracking scenarios (noise seeds 0 and 1) and on the fault scenarios with
their fault moved by -0.8, -0.4, +0.4, +0.8 s.  This applies the same rule (RMS error <=
defaults' x (1 + tol), tol from the defaults' spread over 8 seeds, at least 1 %) to every
non-empty table of the file (default: the shipped one) elsewhere:

* every built-in tracking scenario (quick) on noise seeds 2, 3, 4 (the worst ratio);
* ``faults-stuck`` with the fault at 1.5, 2.6 and 3.0 s, ``faults-dropout`` at 1.5 s;
* ``sine`` at half the amplitude and at twice the frequency.

Output: the failing (case, controller) pairs with the worst ratio and the tolerance, the
number of cases, wall and CPU time.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

import numpy as np

from piezodob.experiments.config import apply_overrides, builtin_names, load_scenario
from piezodob.studies.evaluate import TrackingSetup, evaluate
from piezodob.studies.tuning import read_gains_file, shipped_gains

MOVED = [("faults-stuck", ["fault.t_start=1.5", "fault.t_end=1.7"]),
         ("faults-stuck", ["fault.t_start=2.6", "fault.t_end=2.8"]),
         ("faults-stuck", ["fault.t_start=3.0", "fault.t_end=3.2"]),
         ("faults-dropout", ["fault.t_start=1.5", "fault.t_end=1.55"]),
         ("sine", ["reference.amplitudes_um=[60.0]"]),
         ("sine", ["reference.omegas=[6.0]"])]


def main(argv: list[str] | None = None) -> int:
    """Run the cases; print the failures as JSON."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--gains", default=None, help="a gains file (default: the shipped one)")
    args = p.parse_args(argv)
    t0, c0 = time.monotonic(), time.process_time()
    tables = read_gains_file(args.gains) if args.gains else shipped_gains()
    tabs = {c: g for c, g in tables.items() if g}
    cases: list[tuple[str, Any, list[int] | None]] = [
        (f"{n} seeds 2-4", load_scenario(n), [2, 3, 4]) for n in builtin_names()
        if load_scenario(n).kind == "tracking"]
    cases += [(f"{n} {','.join(st)}", apply_overrides(load_scenario(n), st), None)
              for n, st in MOVED]
    out: dict[str, dict[str, Any]] = {}
    for label, sc, seeds in cases:
        setup = TrackingSetup.from_scenario(sc, quick=True)
        s0 = int(setup.bench.seed)
        sl = seeds or [s0]
        for c, g in tabs.items():
            spread = evaluate(setup, c, [{}] * 8, seeds=[s0 + i for i in range(8)]).rms_error
            tol = max(0.01, 2.0 * float(np.std(spread, ddof=1) / np.mean(spread)))
            ev = evaluate(setup, c, [{}] * len(sl) + [g] * len(sl), seeds=sl + sl)
            rms = np.where(np.asarray(ev.diverged, dtype=bool), np.inf, ev.rms_error)
            ratio = float(np.max(rms[len(sl):] / rms[:len(sl)]))
            if ratio > 1 + tol:
                out.setdefault(label, {})[c] = {"worst_ratio": ratio, "tol": tol}
    print(json.dumps({"gains": args.gains or "shipped", "controllers": sorted(tabs),
                      "cases": len(cases), "fails": out,
                      "wall_s": time.monotonic() - t0, "cpu_s": time.process_time() - c0},
                     indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
