"""The reduced-order designs' trade-off: nominal error, the cliff, and the transfer rule.

Usage::

    python benchmarks/bench_reduced_cliff.py [--tunes FILE.json] [--controllers a,b]

Issue 26 asks two things of every shipped gain set: no worse than the controller's
defaults on any built-in tracking scenario, and a P95 within twice the nominal error over
the cliff check's 17 variants (the unannounced one-sample delay, the ±20 % ``m, c, k``
corners with and without it).  For the reduced-order designs (``smc1``, ``dob-smc1``,
``mdob-smc1``, ``adrc1-ff``) this script walks one-parameter families of gains and prints,
per point, what both targets need:

* the log-gain path from the defaults (``a = 0``) to the robust tuner's optimum
  (``a = 1``, read from ``--tunes``, the file ``benchmarks/tune_shipped.py --tunes``
  writes), and beyond nothing;
* a sweep of the design's bandwidth gain alone (``L`` of the observer designs,
  ``omega_c`` of ``adrc1-ff``, ``eta1`` of ``smc1``), the others at their defaults.

Per point: on each scenario of the default workload (``sine`` 10 s, ``staircase``,
``force-dob-on`` quick; the tuner's errors) the nominal RMS error [µm] and P95/nominal
over the 17 variants, divergences; and on every built-in tracking scenario (quick, its
seed) the RMS error over the defaults', and the number of scenarios where the point
loses by more than the transfer tolerance (``tune_shipped.tolerance``).  One JSON object
on stdout, with wall and CPU time.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import tune_shipped as ts
from piezodob.experiments.registry import default_gains
from piezodob.studies.evaluate import Variant, evaluate
from piezodob.studies.tuning import (
    DEFAULT_WORKLOAD,
    build_workload,
    check_variants,
)

REDUCED = ("smc1", "dob-smc1", "mdob-smc1", "adrc1-ff")
#: the bandwidth gain swept alone, and its values
SWEEP = {"smc1": ("eta1", (2e5, 5e5, 1e6, 2e6, 4e6)),
         "dob-smc1": ("L", (20.0, 40.0, 75.0, 150.0, 250.0, 375.0, 600.0)),
         "mdob-smc1": ("L", (20.0, 35.0, 75.0, 150.0, 250.0, 375.0, 600.0)),
         "adrc1-ff": ("omega_c", (50.0, 100.0, 200.0, 300.0, 400.0, 600.0))}
PATH = (0.0, 0.1, 0.25, 0.5, 0.75, 1.0)


def _mix(d: dict[str, float], t: dict[str, float], a: float) -> dict[str, float]:
    return {k: (d[k] ** (1 - a) * t[k] ** a if d[k] > 0 and t[k] > 0
                else (1 - a) * d[k] + a * t[k]) for k in t}


def study(name: str, tuned: dict[str, float] | None) -> dict[str, Any]:
    """The points of one controller (module docstring)."""
    wl = build_workload(DEFAULT_WORKLOAD)
    first = wl.setups[0]
    base = default_gains(name, first.model, first.bench.Ts, 0)
    points: list[tuple[str, dict[str, float]]] = []
    if tuned:
        d = {k: float(base[k]) for k in tuned}
        points += [(f"path a={a:g}", _mix(d, tuned, a)) for a in PATH]
    key, values = SWEEP[name]
    points += [(f"{key}={v:g}", {key: float(v)}) for v in values]
    gl = [g for _, g in points]
    vl = [Variant(), *check_variants()]
    rows: list[dict[str, Any]] = [{"point": lb, "gains": g, "workload": {}, "transfer": {}}
                                  for lb, g in points]
    for label, setup, cm in zip(wl.labels, wl.setups, wl.cost_models(None), strict=True):
        ev = evaluate(setup, name, [g for g in gl for _ in vl], vl * len(gl))
        div1 = np.asarray(ev.diverged, dtype=bool)
        e = (np.where(div1, np.inf, np.nan_to_num(cm.error(ev), nan=np.inf)).reshape(
            len(gl), len(vl)) * 1e6)
        div = div1.reshape(len(gl), len(vl))
        for i, row in enumerate(rows):
            nom, p95 = float(e[i, 0]), float(np.percentile(e[i, 1:], 95))
            row["workload"][label] = {
                "nominal_um": nom, "p95_um": p95 if math.isfinite(p95) else None,
                "p95_over_nominal": p95 / nom if math.isfinite(p95) and nom > 0 else None,
                "n_diverged": int(div[i, 1:].sum())}
    for scen, setup in ts.check_setups().items():
        seed0 = int(setup.bench.seed)
        sl = [seed0, *[seed0 + 1 + i for i in range(ts.SEEDS - 1)]]
        ev = evaluate(setup, name, [{}] * len(sl) + gl, seeds=[*sl, *([seed0] * len(gl))])
        rms = np.where(np.asarray(ev.diverged, dtype=bool), np.inf,
                       np.asarray(ev.rms_error, dtype=float))
        tol = ts.tolerance(list(rms[:len(sl)]))
        for i, row in enumerate(rows):
            ratio = float(rms[len(sl) + i] / rms[0])
            row["transfer"][scen] = {"ratio": ratio, "pass": bool(ratio <= 1 + tol)}
    for row in rows:
        row["worst_p95_over_nominal"] = max(
            (w["p95_over_nominal"] or math.inf) for w in row["workload"].values())
        row["n_worse_than_defaults"] = sum(not t["pass"] for t in row["transfer"].values())
        row["both_targets"] = bool(row["worst_p95_over_nominal"] <= ts.RATIO
                                   and row["n_worse_than_defaults"] == 0)
    return {"defaults": {k: float(v) for k, v in base.items()
                         if isinstance(v, int | float)}, "points": rows,
            "any_point_meets_both": any(r["both_targets"] for r in rows)}


def main(argv: list[str] | None = None) -> int:
    """Run the study; print it as JSON."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tunes", default=None, help="tune_shipped.py's --tunes file (the "
                   "path to its optimum); without it, the sweeps only")
    p.add_argument("--controllers", default=",".join(REDUCED))
    args = p.parse_args(argv)
    t0, c0 = time.monotonic(), time.process_time()
    tunes = json.loads(Path(args.tunes).read_text(encoding="utf-8")) if args.tunes else {}
    out: dict[str, Any] = {}
    for name in args.controllers.split(","):
        print(f"[{time.monotonic() - t0:6.1f} s] {name}", file=sys.stderr, flush=True)
        out[name] = study(name, tunes.get(name, {}).get("gains"))
    print(json.dumps({"controllers": out, "wall_s": time.monotonic() - t0,
                      "cpu_s": time.process_time() - c0}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
