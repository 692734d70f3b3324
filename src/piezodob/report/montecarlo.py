"""The Monte Carlo report page: ``montecarlo.html`` (self-contained, figures as PNG).

Histograms of each metric with its P50/P95/P99, the probability of divergence and of
saturation, and the worst samples, each with the command that re-runs it.
"""

from __future__ import annotations

import base64
import html
import io
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from piezodob._io import atomic_write

__all__ = ["histogram_figure", "render_montecarlo", "write_montecarlo_report"]

#: (store column, axis label, scale to the shown unit)
_PANELS = (("rms_error_m", "RMS error [µm]", 1e6), ("max_error_m", "max error [µm]", 1e6),
           ("rms_voltage_rate_v_per_s", "RMS voltage rate [V/s]", 1.0),
           ("saturated_ticks", "saturated ticks", 1.0))
_LINES = ((50.0, "#2ca02c", "P50"), (95.0, "#ff7f0e", "P95"), (99.0, "#d62728", "P99"))


def histogram_figure(columns: Mapping[str, np.ndarray], title: str = "") -> Figure:
    """Histograms of the per-run metrics of the runs that did not diverge, with their
    P50 / P95 / P99 marked."""
    fig = Figure(figsize=(10.0, 6.4), dpi=90)
    FigureCanvasAgg(fig)
    fig.subplots_adjust(left=0.07, right=0.98, bottom=0.09, top=0.9, hspace=0.38, wspace=0.2)
    ok = ~np.asarray(columns.get("diverged", np.zeros(0, bool)), dtype=bool)
    for j, (col, label, scale) in enumerate(_PANELS):
        ax = fig.add_subplot(2, 2, j + 1)
        x = np.asarray(columns.get(col, np.zeros(0)), dtype=np.float64)[ok] * scale
        x = x[np.isfinite(x)]
        if x.size:
            bins = min(60, max(5, int(np.sqrt(x.size)))) if np.ptp(x) > 0 else 1
            ax.hist(x, bins=bins, color="#1f77b4", alpha=0.8)
            for q, color, name in _LINES:
                v = float(np.percentile(x, q))
                ax.axvline(v, color=color, lw=1.2, label=f"{name} {v:.3g}")
            ax.legend(fontsize=8, loc="upper right")
        ax.set_xlabel(label)
        ax.set_ylabel("runs")
    if title:
        fig.suptitle(title)
    return fig


def _png(fig: Figure) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def _fmt(v: Any) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def render_montecarlo(summary: Mapping[str, Any], png: bytes) -> str:
    """The page's HTML text from a study's summary and its histogram PNG."""
    e = html.escape
    s = summary
    parts = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'>",
        f"<title>piezodob Monte Carlo: {e(str(s['scenario']))} / {e(str(s['controller']))}"
        "</title>",
        "<style>body{font-family:sans-serif;max-width:1100px;margin:auto;padding:1em}"
        "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;"
        "padding:3px 8px;text-align:right}th{background:#eee}img{max-width:100%}"
        "code{font-size:90%}</style></head><body>",
        f"<h1>Monte Carlo: {e(str(s['scenario']))}, controller {e(str(s['controller']))}</h1>",
        f"<p>{s['completed']} of {s['n']} runs, spread <b>{e(str(s['spread']))}</b>, seed "
        f"{s['seed']}{' (quick mode)' if s.get('quick') else ''}. Errors are of the true "
        "position after the first 0.5 s; percentiles are over the runs that did not "
        "diverge.</p>",
    ]
    if s.get("completed"):
        parts.append(
            f"<p>Probability of divergence: <b>{s['p_diverged']:.4g}</b> ({s['diverged']} "
            f"runs); of saturation (any clipped tick): <b>{s['p_saturated']:.4g}</b> "
            f"({s['saturated']} runs).</p>")
        parts.append("<h2>Metrics</h2><table><tr><th>metric</th><th>P50</th><th>P95</th>"
                     "<th>P99</th><th>max</th><th>mean</th></tr>")
        rows = list(s["metrics"].items()) + [
            (f"window {w}: rms_error_um", v["rms_error_um"]) for w, v in s["windows"].items()]
        for name, st in rows:
            parts.append(f"<tr><td>{e(name)}</td>" + "".join(
                f"<td>{_fmt(st[k])}</td>" for k in ("p50", "p95", "p99", "max", "mean"))
                + "</tr>")
        parts.append("</table>")
        b64 = base64.b64encode(png).decode("ascii")
        parts.append(f"<h2>Histograms</h2><img alt='histograms' src='data:image/png;base64,"
                     f"{b64}'>")
        parts.append("<h2>Worst samples</h2><table><tr><th>sample</th><th>RMS error [µm]</th>"
                     "<th>max error [µm]</th><th>diverged</th><th>saturated ticks</th>"
                     "<th>m, c, k, hysteresis, creep, noise</th><th>delay</th>"
                     "<th style='text-align:left'>re-run</th></tr>")
        for w in s["worst"]:
            v = w["variant"]
            scales = ", ".join(f"{v[p]:.3f}" for p in ("m", "c", "k", "hysteresis", "creep",
                                                        "noise"))
            parts.append(
                f"<tr><td>{w['sample']}</td><td>{_fmt(w['rms_error_um'])}</td>"
                f"<td>{_fmt(w['max_error_um'])}</td><td>{'yes' if w['diverged'] else 'no'}"
                f"</td><td>{w['saturated_ticks']}</td><td>{scales}</td>"
                f"<td>{'1 sample' if v['delay'] else 'none'}</td>"
                f"<td style='text-align:left'><code>{e(w['command'])}</code></td></tr>")
        parts.append("</table>")
    parts.append("</body></html>")
    return "\n".join(parts)


def write_montecarlo_report(out: str | os.PathLike[str], summary: Mapping[str, Any],
                            columns: Mapping[str, np.ndarray]) -> Path:
    """Write ``montecarlo.html`` into the directory ``out`` (atomically); return its path."""
    title = f"{summary['scenario']} / {summary['controller']}: {summary['completed']} runs"
    text = render_montecarlo(summary, _png(histogram_figure(columns, title)))
    path = Path(out) / "montecarlo.html"
    atomic_write(path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))
    return path
