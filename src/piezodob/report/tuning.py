"""The outputs of a gain tuning (``piezodob tune``): the gains as TOML, the
before/after table, the convergence and sensitivity figures and ``report.html``."""

from __future__ import annotations

import base64
import html
import io
import math
from pathlib import Path
from typing import Any

import numpy as np

from piezodob._io import output_set, write_output
from piezodob.experiments.runner import dumps
from piezodob.report.html import table_html
from piezodob.studies.tuning import TuneResult, gains_toml

__all__ = ["before_after_table", "convergence_figure", "sensitivity_figure", "write_outputs"]


def _fmt(v: Any) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if not math.isfinite(v):
            return "–"
        return f"{v:.4g}"
    return str(v)


def _rows_of(d: dict[str, Any], b: dict[str, Any], label: str = ""
             ) -> list[tuple[str, Any, Any]]:
    """Rows of one scenario's metrics (``metrics_of`` layout), default vs tuned."""
    at = f", {label}" if label else ""
    dn, bn = d.get("nominal", {}), b.get("nominal", {})
    rows: list[tuple[str, Any, Any]] = [
        (f"tracking error{at} [µm]", dn.get("tracking_um"), bn.get("tracking_um")),
        (f"penalty{at} [µm]", dn.get("penalty_um"), bn.get("penalty_um")),
        (f"RMS error, whole run{at} [µm]", dn.get("rms_error_um"), bn.get("rms_error_um")),
        (f"max error{at} [µm]", dn.get("max_error_um"), bn.get("max_error_um"))]
    for w in bn.get("windows", {}):
        rows.append((f"RMS error, {w}{at} [µm]", dn.get("windows", {}).get(w),
                     bn["windows"][w]))
    rows += [(f"RMS voltage rate{at} [V/s]", dn.get("rms_voltage_rate_v_s"),
              bn.get("rms_voltage_rate_v_s")),
             (f"saturated ticks{at}", dn.get("saturated_ticks"), bn.get("saturated_ticks")),
             (f"diverged{at}", dn.get("diverged"), bn.get("diverged"))]
    if "variants" in b:
        dv, bv = d.get("variants", {}), b["variants"]
        rows += [(f"P95 tracking error over the robust set{at} [µm]",
                  dv.get("p95_tracking_um"), bv.get("p95_tracking_um")),
                 (f"P95 RMS error over the robust set{at} [µm]", dv.get("p95_rms_error_um"),
                  bv.get("p95_rms_error_um")),
                 (f"worst RMS error over the robust set{at} [µm]", dv.get("max_rms_error_um"),
                  bv.get("max_rms_error_um")),
                 (f"P95 / nominal{at}", dv.get("p95_over_nominal"), bv.get("p95_over_nominal")),
                 (f"robust variants diverged{at}", dv.get("n_diverged"), bv.get("n_diverged"))]
    return rows


def _check_rows(d: dict[str, Any], b: dict[str, Any], label: str = ""
                ) -> list[tuple[str, Any, Any]]:
    """Rows of one scenario's cliff check, default vs tuned."""
    at = f", {label}" if label else ""
    dm, bm = d.get("margins") or {}, b.get("margins") or {}
    return [
        (f"check: unannounced 1-sample delay{at} [µm]", d.get("unannounced_delay_um"),
         b.get("unannounced_delay_um")),
        (f"check: P95, delay and ±20 % m, c, k{at} [µm]", d.get("p95_um"), b.get("p95_um")),
        (f"check: worst{at} [µm]", d.get("worst_um"), b.get("worst_um")),
        (f"check: P95 / nominal{at}", d.get("p95_over_nominal"), b.get("p95_over_nominal")),
        (f"check: diverged (of 17){at}", d.get("n_diverged"), b.get("n_diverged")),
        (f"margins: phase [deg]{at}", dm.get("phase_margin_deg"), bm.get("phase_margin_deg")),
        (f"margins: gain{at}", dm.get("gain_margin"), bm.get("gain_margin")),
        (f"margins: delay [samples]{at}", dm.get("delay_margin_samples"),
         bm.get("delay_margin_samples")),
    ]


def before_after_table(result: TuneResult) -> str:
    """Markdown before/after table of a tuning result: the cost, the gains, then per
    scenario the tracking error and the penalty apart, the metrics, and the cliff check
    (unannounced delay, ±20 % m, c, k, loop margins); the warnings under it."""
    multi = len(result.scenarios) > 1
    rows: list[tuple[str, Any, Any]] = [("cost [µm]", result.default_cost * 1e6,
                                         result.cost * 1e6)]
    for p in result.params:
        rows.append((f"{p}", result.default_gains.get(p), result.gains[p]))
    scenarios = result.scenarios or {result.scenario: {
        "metrics": result.metrics, "default_metrics": result.default_metrics,
        "weight": 1.0, "cost": result.cost, "default_cost": result.default_cost}}
    for label, sc in scenarios.items():
        if multi:
            rows.append((f"cost, {label} (weight {sc['weight']:.3g}) [µm]",
                         sc["default_cost"] * 1e6, sc["cost"] * 1e6))
        rows += _rows_of(sc["default_metrics"], sc["metrics"], label if multi else "")
        chk = result.check.get("scenarios", {}).get(label)
        dchk = result.default_check.get("scenarios", {}).get(label, {})
        if chk is not None:
            rows += _check_rows(dchk, chk, label if multi else "")
    lines = [f"| {result.controller} on {result.scenario} | default | tuned |",
             "|---|---|---|"]
    lines += [f"| {name} | {_fmt(x)} | {_fmt(y)} |" for name, x, y in rows]
    if result.warnings:
        lines += ["", *(f"warning: {w}" for w in result.warnings)]
    return "\n".join(lines)


def convergence_figure(result: TuneResult) -> Any:
    """Best cost per generation (log scale) with the defaults' cost."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 3.6))
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.12, 0.15, 0.84, 0.75))
    h = np.array(result.history) * 1e6
    ax.semilogy(np.arange(h.size), h, "o-", ms=3, label="best so far")
    ax.axhline(result.default_cost * 1e6, color="0.5", ls="--", label="default gains")
    ax.set_xlabel("generation")
    ax.set_ylabel("cost [µm]")
    ax.set_title(f"Convergence: {result.controller} on {result.scenario}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    return fig


def sensitivity_figure(result: TuneResult) -> Any:
    """Cost versus each gain relative to its optimum (one line per gain)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 3.6))
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.12, 0.15, 0.6, 0.75))
    for name, d in result.sensitivity.items():
        best = result.gains[name]
        x = (np.array(d["values"]) / best if best > 0 else np.array(d["values"]))
        ax.plot(x, np.array(d["costs"]) * 1e6, "o-", ms=3, label=name)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("gain / optimum")
    ax.set_ylabel("cost [µm]")
    ax.set_title("One-at-a-time sensitivity")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0))
    return fig


def _budget(rate: float | None) -> str:
    return "no voltage-rate penalty" if rate is None else f"voltage-rate budget {rate:.4g} V/s"


def _png(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    return buf.getvalue()


def write_outputs(result: TuneResult, out_dir: str | Path, command: str) -> dict[str, Path]:
    """Write a tuning's outputs into ``out_dir`` as one output set
    (:func:`piezodob._io.output_set`: locked, staged, ``manifest.json`` last).

    ``<controller>.toml`` (``[gains.<controller>]``, headed by ``command``),
    ``tune.json``, ``table.md``, ``convergence.png``, ``sensitivity.png`` and
    ``report.html``.  Returns ``name -> path``.
    """
    with output_set(out_dir, {"command": command, "controller": result.controller,
                              "scenario": result.scenario}) as stage:
        names = _write_outputs_into(result, stage, command)
    return {name: Path(out_dir) / name for name in names}


def _write_outputs_into(result: TuneResult, out: Path, command: str) -> list[str]:
    """The body of :func:`write_outputs`, writing into the staging directory ``out``."""
    paths: dict[str, Path] = {}

    def put(name: str, data: bytes | str) -> None:
        paths[name] = write_output(out / name, data)

    header = [f"made by: {command}",
              f"cost {result.cost * 1e6:.4g} µm (default gains {result.default_cost * 1e6:.4g}"
              f" µm) on {result.scenario}"]
    put(f"{result.controller}.toml", gains_toml({result.controller: result.gains}, header))
    put("tune.json", dumps(result.to_dict()) + "\n")
    table = before_after_table(result)
    put("table.md", table + "\n")
    figs = {"convergence.png": _png(convergence_figure(result))}
    if result.sensitivity:
        figs["sensitivity.png"] = _png(sensitivity_figure(result))
    for name, data in figs.items():
        put(name, data)
    parts = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'>",
        f"<title>piezodob tune: {html.escape(result.controller)} on "
        f"{html.escape(result.scenario)}</title>",
        "<style>body{font-family:sans-serif;max-width:1100px;margin:auto;padding:1em}"
        "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;"
        "padding:3px 8px;text-align:right}th{background:#eee}img{max-width:100%}</style>",
        "</head><body>",
        f"<h1>Gain tuning: {html.escape(result.controller)} on "
        f"{html.escape(result.scenario)}</h1>",
        f"<p><code>{html.escape(command)}</code></p>",
        f"<p>{result.evaluations} candidates, population {result.settings.get('population')},"
        f" {len(result.variants) or 1} variant(s) each; "
        f"{_budget(result.settings.get('rate_max_v_s'))}; "
        f"{result.settings.get('time_s', 0):.1f} s. Cost = tracking error (RMS over the "
        "windows) + penalty (voltage rate, saturation; divergence 1 mm); robust mode: P95 "
        "over the variants; a workload: the weighted mean of its scenarios' costs. The "
        "check runs the gains with an unannounced one-sample delay and at the ±20 % m, c, "
        "k corners (with and without it); margins of the linearised loop.</p>",
        *([f"<p><b>warning:</b> {html.escape(w)}</p>" for w in result.warnings]),
        "<h2>Before / after</h2>", table_html(table.split("\n\nwarning:")[0]),
        "<h2>Gains (TOML fragment)</h2>",
        f"<pre>{html.escape(gains_toml({result.controller: result.gains}))}</pre>",
        "<h2>Figures</h2>",
    ]
    for name, png in figs.items():
        b64 = base64.b64encode(png).decode("ascii")
        parts.append(f"<h3>{html.escape(name[:-4])}</h3><img alt='{html.escape(name)}' "
                     f"src='data:image/png;base64,{b64}'>")
    parts.append("</body></html>")
    put("report.html", "\n".join(parts))
    return list(paths)
