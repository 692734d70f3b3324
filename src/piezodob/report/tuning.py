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

from piezodob._io import atomic_write, output_set
from piezodob.experiments.runner import dumps
from piezodob.experiments.tuning import TuneResult, gains_toml
from piezodob.report.html import table_html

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


def before_after_table(result: TuneResult) -> str:
    """Markdown before/after table of a tuning result."""
    d, b = result.default_metrics, result.metrics
    rows: list[tuple[str, Any, Any]] = [("cost [µm]", result.default_cost * 1e6,
                                         result.cost * 1e6)]
    for p in result.params:
        rows.append((f"{p}", result.default_gains.get(p), result.gains[p]))
    dn, bn = d.get("nominal", {}), b.get("nominal", {})
    rows += [("RMS error, whole run [µm]", dn.get("rms_error_um"), bn.get("rms_error_um")),
             ("max error [µm]", dn.get("max_error_um"), bn.get("max_error_um"))]
    for w in bn.get("windows", {}):
        rows.append((f"RMS error, {w} [µm]", dn.get("windows", {}).get(w),
                     bn["windows"][w]))
    rows += [("RMS voltage rate [V/s]", dn.get("rms_voltage_rate_v_s"),
              bn.get("rms_voltage_rate_v_s")),
             ("saturated ticks", dn.get("saturated_ticks"), bn.get("saturated_ticks")),
             ("diverged", dn.get("diverged"), bn.get("diverged"))]
    if "variants" in b:
        dv, bv = d.get("variants", {}), b["variants"]
        rows += [("P95 RMS error over variants [µm]", dv.get("p95_rms_error_um"),
                  bv.get("p95_rms_error_um")),
                 ("worst RMS error over variants [µm]", dv.get("max_rms_error_um"),
                  bv.get("max_rms_error_um")),
                 ("P95 / nominal", dv.get("p95_over_nominal"), bv.get("p95_over_nominal")),
                 ("variants diverged", dv.get("n_diverged"), bv.get("n_diverged"))]
    lines = [f"| {result.controller} on {result.scenario} | default | tuned |",
             "|---|---|---|"]
    lines += [f"| {name} | {_fmt(x)} | {_fmt(y)} |" for name, x, y in rows]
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
        raw = data.encode("utf-8") if isinstance(data, str) else data
        paths[name] = atomic_write(out / name, lambda tmp: Path(tmp).write_bytes(raw))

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
        f" {len(result.variants) or 1} variant(s) each; voltage-rate budget "
        f"{result.settings.get('rate_max_v_s', 0):.4g} V/s; "
        f"{result.settings.get('time_s', 0):.1f} s. Cost = RMS error over the windows + "
        "penalties (voltage rate, saturation, divergence); robust mode: P95 over the "
        "variants.</p>",
        "<h2>Before / after</h2>", table_html(table),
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
