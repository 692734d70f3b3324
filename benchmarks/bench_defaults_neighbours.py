"""Is any one-gain change of a controller's defaults no worse than them everywhere?
Prints one JSON object.

Usage::

    python benchmarks/bench_defaults_neighbours.py [--controllers a,b] [--factors 0.8,1.25,1.6]

For each controller, each of its default gains (non-zero) scaled alone by each factor is
judged by ``benchmarks/tune_shipped.py``'s choice rule: no worse than the defaults,
within half the transfer tolerance, on the noise seeds 0 and 1, on every built-in tracking
scenario and on each fault scenario with its fault moved by -0.8, -0.4, +0.4, +0.8 s
(``tune_shipped.select_setups``).  Per candidate: whether it passes, the first scenario
that rejects it (and by how much), and its nominal and robust (``delay-mck``, ratio
penalty) workload costs [µm] beside the defaults'.  With wall and CPU time.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import tune_shipped as ts
from piezodob.experiments.gains import gain_specs
from piezodob.experiments.registry import CONTROLLERS, default_gains
from piezodob.studies.evaluate import Variant, evaluate
from piezodob.studies.tuning import (
    DEFAULT_WORKLOAD,
    build_workload,
    default_variants,
    workload_cost,
)


def study(name: str, factors: list[float], setups: dict[str, Any]) -> dict[str, Any]:
    """The one-gain neighbours of one controller's defaults (module docstring)."""
    wl = build_workload(DEFAULT_WORKLOAD)
    first = wl.setups[0]
    base = default_gains(name, first.model, first.bench.Ts, 0)
    dflt = {s.name: float(base[s.name]) for s in gain_specs(name)}
    cands = [(f"{k} x{f:g}", {**dflt, k: v * f}) for k, v in dflt.items() if v > 0
             for f in factors]
    gl = [g for _, g in cands]
    ok = np.ones(len(gl), dtype=bool)
    why = [""] * len(gl)
    for scen, setup in setups.items():
        s0 = int(setup.bench.seed)
        sl = [s0 + i for i in range(ts.SEEDS)]
        ev = evaluate(setup, name, [{}] * len(sl) + gl + gl,
                      seeds=sl + [s0] * len(gl) + [s0 + 1] * len(gl))
        rms = np.where(np.asarray(ev.diverged, dtype=bool), np.inf, ev.rms_error)
        lim = 1 + ts.SELECT_MARGIN * ts.tolerance(list(rms[:len(sl)]))
        t0, t1 = rms[len(sl):len(sl) + len(gl)], rms[len(sl) + len(gl):]
        bad = (t0 > rms[0] * lim) | (t1 > rms[1] * lim)
        for i in np.nonzero(bad & ok)[0]:
            r = max(t0[i] / rms[0], t1[i] / rms[1])
            why[i] = f"{scen} x{r:.3f}"
        ok &= ~bad
    models = wl.cost_models(None)
    nom = workload_cost(wl, name, [dflt, *gl], [Variant()], models, None, None) * 1e6
    rob = workload_cost(wl, name, [dflt, *gl], list(default_variants(ts.ROBUST)), models,
                        None, ts.RATIO) * 1e6
    return {"defaults": dflt, "nominal_um": float(nom[0]), "robust_um": float(rob[0]),
            "candidates": [{"change": lb, "passes": bool(k), "rejected_by": w,
                            "nominal_um": float(a), "robust_um": float(b)}
                           for (lb, _), k, w, a, b in zip(cands, ok, why, nom[1:], rob[1:],
                                                          strict=True)],
            "any_passes": bool(ok.any())}


def main(argv: list[str] | None = None) -> int:
    """Run the study; print it as JSON."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--controllers", default=",".join(c for c in CONTROLLERS if gain_specs(c)))
    p.add_argument("--factors", default="0.8,1.25,1.6")
    args = p.parse_args(argv)
    t0, c0 = time.monotonic(), time.process_time()
    setups = ts.select_setups()
    factors = [float(f) for f in args.factors.split(",")]
    out = {}
    for name in args.controllers.split(","):
        print(f"[{time.monotonic() - t0:6.1f} s] {name}", file=sys.stderr, flush=True)
        out[name] = study(name, factors, setups)
    print(json.dumps({"controllers": out, "wall_s": time.monotonic() - t0,
                      "cpu_s": time.process_time() - c0}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
