"""Make the shipped tuned gains: ``src/piezodob/experiments/tuned.toml``.

Usage::

    python benchmarks/tune_shipped.py [--budget N] [--controllers a,b] [--out FILE]

Every registered controller with declared gains is tuned on ``sine`` (10 s) with the
robust cost over the ``delay-mck`` set (nominal bench with and without the one-sample
computation delay, the 8 corners of ±20 % m, c, k with the delay; cost = P95 over
them, plus ten times its excess over twice the nominal cost: the issue's target
P95 <= 2x nominal), seed 0.  The result is checked on every tracking scenario of ``piezodob
reproduce`` (nominal bench, and the same variants): the nominal RMS error, the P95 and
worst RMS error over the variants, their ratio and any divergence.  The gains file is
written atomically, headed by this command and the check on ``sine``; the whole check
is printed as JSON (stdout).  Progress goes to stderr.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

import numpy as np

from piezodob._io import atomic_write
from piezodob.experiments.config import apply_overrides, load_scenario
from piezodob.experiments.evaluate import TrackingSetup
from piezodob.experiments.gains import gain_specs
from piezodob.experiments.registry import CONTROLLERS
from piezodob.experiments.tuning import (
    CostModel,
    default_variants,
    gains_toml,
    metrics_of,
    tune,
)

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "src" / "piezodob" / "experiments" / "tuned.toml"
CHECK_SCENARIOS = ("sine", "multisine", "force-dob-late", "force-dob-on")
ROBUST = "delay-mck"
#: the issue's robustness target: P95 over the variants <= 2x the nominal error
RATIO = 2.0


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    """Tune, check, write the gains file; print the check as JSON."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--budget", type=int, default=2000)
    p.add_argument("--controllers", default=None, help="comma-separated (default: all "
                   "registered controllers with declared gains)")
    p.add_argument("--out", default=str(DEFAULT_OUT))
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    names = (args.controllers.split(",") if args.controllers
             else [c for c in CONTROLLERS if gain_specs(c)])
    t0 = time.monotonic()
    sine = TrackingSetup.from_scenario(apply_overrides(load_scenario("sine"),
                                                       ["duration=10"]))
    variants = default_variants(ROBUST)
    tables: dict[str, dict[str, float]] = {}
    report: dict[str, object] = {"robust": ROBUST, "budget": args.budget,
                                 "seed": args.seed, "controllers": {}}
    for name in names:
        t1 = time.monotonic()
        res = tune(sine, name, budget=args.budget, robust=variants, seed=args.seed,
                   sensitivity=False, ratio_limit=RATIO,
                   progress=lambda m, n=name: _log(f"[{time.monotonic() - t0:7.1f} s] "
                                                   f"{n}: {m}"))
        tables[name] = res.gains
        report["controllers"][name] = {  # type: ignore[index]
            "gains": res.gains, "tune_cost_um": res.cost * 1e6,
            "default_cost_um": res.default_cost * 1e6,
            "tune_time_s": time.monotonic() - t1}
        _log(f"{name}: cost {res.cost * 1e6:.4g} µm (defaults {res.default_cost * 1e6:.4g})")
    # the check: every tracking scenario of reproduce, nominal and the variants
    model = sine.model
    check: dict[str, dict[str, object]] = {}
    for scen in CHECK_SCENARIOS:
        setup = TrackingSetup.from_scenario(load_scenario(scen), model=model)
        cm = CostModel.for_setup(setup)
        check[scen] = {}
        for name in names:
            _log(f"check {scen}: {name}")
            _, m_tuned = metrics_of(setup, name, tables[name], variants, cm)
            _, m_def = metrics_of(setup, name, {}, variants, cm)
            row = {}
            for label, m in (("default", m_def), ("tuned", m_tuned)):
                v = m["variants"]
                row[label] = {"rms_error_um": m["nominal"]["rms_error_um"],
                              "windows_um": m["nominal"]["windows"],
                              "p95_rms_error_um": v["p95_rms_error_um"],
                              "max_rms_error_um": v["max_rms_error_um"],
                              "p95_over_nominal": v["p95_over_nominal"],
                              "n_diverged": v["n_diverged"]}
            check[scen][name] = row
    report["check"] = check
    command = "python benchmarks/tune_shipped.py" + "".join(
        f" {shlex.quote(a)}" for a in (argv if argv is not None else sys.argv[1:]))
    header = [
        "Tuned gains shipped with piezodob (piezodob simulate ... --gains tuned; piezodob "
        "reproduce shows them beside the defaults).",
        f"made by: {command}",
        f"tuned on sine (10 s), robust set {ROBUST!r} (cost = P95 over 10 variants: "
        "nominal with/without one-sample delay, ±20 % m, c, k corners with delay, "
        f"plus a penalty on a P95 above {RATIO:g}x the nominal cost), "
        f"budget {args.budget}, seed {args.seed}.",
        "check on sine (20 s): nominal RMS / P95 RMS over the variants [µm], ratio, diverged:",
    ]
    for name in names:
        t = check["sine"][name]["tuned"]  # type: ignore[index]
        header.append(f"  {name}: {t['rms_error_um']:.4g} / {t['p95_rms_error_um']:.4g}, "
                      f"x{t['p95_over_nominal']:.2f}, {t['n_diverged']} diverged")
    text = gains_toml(tables, header)
    atomic_write(args.out, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))
    report["written"] = str(args.out)
    report["time_s"] = time.monotonic() - t0
    print(json.dumps(report, indent=2, default=lambda o: float(o) if isinstance(
        o, np.floating) else str(o)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
