"""``piezodob reproduce``: every scenario, then metrics.json, traces, figures, report.

Outputs (all written atomically: temporary file, then rename)::

    DIR/metrics.json           schema in docs/metrics.md (with the error budget and the
                               fault-injection results)
    DIR/traces/<scenario>.csv  t, reference and, per controller, x, v (and d_hat)
    DIR/figures/*.png          fig08 ... fig13 and the controller comparison
    DIR/report.html            self-contained (figures embedded)
"""

from __future__ import annotations

import io
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

import piezodob
from piezodob._io import atomic_write
from piezodob.experiments.bench import bench_from
from piezodob.experiments.budget import error_budget
from piezodob.experiments.config import load_scenario
from piezodob.experiments.metrics import fault_metrics
from piezodob.experiments.runner import TrackingOutcome, jsonable, run_scenario
from piezodob.report.figures import comparison_figure, identification_figure, tracking_figure
from piezodob.report.html import budget_table, faults_table, markdown_table, render_report

__all__ = ["METRICS_VERSION", "TRACKING_SCENARIOS", "reproduce"]

METRICS_VERSION = 1
TRACKING_SCENARIOS = ("sine", "multisine", "force-dob-late", "force-dob-on")
BUDGET_SCENARIOS = ("sine", "force-dob-on")
FAULT_SCENARIOS = ("faults-nan", "faults-dropout", "faults-stuck", "faults-spike",
                   "faults-saturation")

Progress = Callable[[str], None]


def _write_text(path: Path, text: str) -> None:
    atomic_write(path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))


def _write_png(path: Path, fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    data = buf.getvalue()
    atomic_write(path, lambda tmp: Path(tmp).write_bytes(data))
    return data


def _write_traces(path: Path, outcome: TrackingOutcome) -> None:
    first = next(iter(outcome.results.values()))
    cols = {"t": first.t, "reference_um": first.reference * 1e6}
    for name, r in outcome.results.items():
        cols[f"{name}:x_um"] = r.x * 1e6
        cols[f"{name}:v_V"] = r.v
        if "d_hat" in r.signals:
            cols[f"{name}:d_hat_N"] = r.signals["d_hat"]
    data = np.column_stack(list(cols.values()))

    def write(tmp: str) -> None:
        with open(tmp, "w", encoding="utf-8") as fh:
            np.savetxt(fh, data, delimiter=",", header=",".join(cols), comments="",
                       fmt="%.10g")

    atomic_write(path, write)


def _switches(data: dict[str, Any]) -> list[float]:
    s = []
    f = data.get("force") or {}
    if "t_on" in f:
        s.append(f["t_on"])
    if f.get("t_off", float("inf")) != float("inf"):
        s.append(f["t_off"])
    if data.get("observer", {}).get("on"):
        s.append(data["observer"]["on"])
    return s


def _run_faults(quick: bool, model: Any, progress: Progress | None) -> dict[str, Any]:
    """Run the faults-* scenarios; per scenario and controller, fault_metrics."""
    out: dict[str, Any] = {}
    for name in FAULT_SCENARIOS:
        sc = load_scenario(name)
        oc = run_scenario(sc, quick=quick, identified=model, progress=progress)
        d = oc.data
        span = d.get("fault") or {"t_start": d["force"]["t_on"], "t_end": d["force"]["t_off"]}
        out[name] = {c: fault_metrics(r, span["t_start"], span["t_end"], -20.0, 120.0)
                     | {"windows": oc.metrics[c]["windows"]}
                     for c, r in oc.results.items()}
    return out


def reproduce(out_dir: str | Path, *, quick: bool = False,
              progress: Progress | None = None) -> dict[str, Any]:
    """Run every scenario and write the outputs; return the metrics dictionary."""
    out = Path(out_dir)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    (out / "traces").mkdir(parents=True, exist_ok=True)
    for stale in [*out.glob(".*.tmp"), *out.glob("*/.*.tmp")]:  # left by a killed run
        stale.unlink(missing_ok=True)
    metrics: dict[str, Any] = {"version": METRICS_VERSION,
                               "piezodob_version": piezodob.__version__,
                               "quick": quick, "scenarios": {}}
    figures: dict[str, bytes] = {}
    ident = run_scenario(load_scenario("identification"), quick=quick, progress=progress)
    metrics["scenarios"]["identification"] = ident.metrics
    figures["fig08 identification"] = _write_png(out / "figures" / "fig08_identification.png",
                                                 identification_figure(ident.traces))
    outcomes: dict[str, TrackingOutcome] = {}
    for name in TRACKING_SCENARIOS:
        sc = load_scenario(name)
        oc = run_scenario(sc, quick=quick, identified=ident.model, progress=progress)
        outcomes[name] = oc
        metrics["scenarios"][name] = {"title": sc.data.get("title", name),
                                      "controllers": oc.metrics}
        _write_traces(out / "traces" / f"{name}.csv", oc)
    sel = ["ff", "smc", "mdob-smc"]
    specs = [
        ("fig09 sine", "fig09_sine.png", "sine", "Fig. 9: x_d = 150 + 120 sin 3t µm", False),
        ("fig10 multisine", "fig10_multisine.png", "multisine",
         "Fig. 10: multi-frequency tracking", False),
        ("fig11 control input", "fig11_control_input.png", "multisine",
         "Fig. 11: control input, multi-frequency tracking", True),
        ("fig12 force, observer late", "fig12_force_dob_late.png", "force-dob-late",
         "Fig. 12: force at 23 s, observer switched on at 47 s", False),
        ("fig13 force, observer on", "fig13_force_dob_on.png", "force-dob-on",
         "Fig. 13: force from 25 s to 50 s, observer on", False),
    ]
    for label, fname, scen, title, volt in specs:
        oc = outcomes[scen]
        figures[label] = _write_png(
            out / "figures" / fname,
            tracking_figure(oc, title, [c for c in sel if c in oc.results], volt,
                            _switches(oc.data)))
    if progress:
        progress("error budget (mdob-smc): sine, force-dob-on")
    budget = {name: error_budget(outcomes[name].data, bench_from(outcomes[name].data.get(
        "bench", {})), ident.model) for name in BUDGET_SCENARIOS}
    metrics["error_budget"] = {"controller": "mdob-smc", "scenarios": budget}
    metrics["faults"] = _run_faults(quick, ident.model, progress)
    figures["controller comparison"] = _write_png(
        out / "figures" / "comparison.png", comparison_figure(metrics["scenarios"]))
    _write_text(out / "metrics.json", json.dumps(jsonable(metrics), indent=2) + "\n")
    sections = [(f"Error budget, mdob-smc, {name}", budget_table(rows))
                for name, rows in budget.items()]
    sections.append(("Fault injection", faults_table(metrics["faults"])))
    _write_text(out / "report.html", render_report(metrics, figures, sections))
    metrics["markdown"] = markdown_table(metrics) + "\n\n" + "\n\n".join(
        f"Error budget, mdob-smc, {name}:\n\n{budget_table(rows)}" for name, rows in
        budget.items()) + "\n\nFault injection:\n\n" + faults_table(metrics["faults"])
    return metrics
