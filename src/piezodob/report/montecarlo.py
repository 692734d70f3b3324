"""The Monte Carlo report page: ``montecarlo.html`` (self-contained, figures as PNG).

Histograms of each metric with its P50/P95/P99 (a heavy-tailed metric on a log axis; a
metric equal in every run is stated in words, not drawn as one bar), a scatter of each
metric against each sampled parameter of the spread (a parameter equal in every run is
stated as such), the probability of divergence and of saturation, and the worst
samples, each with the command that re-runs it (one command a line, never wrapped).
"""

from __future__ import annotations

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
from piezodob.report.html import PAGE_STYLE, figure_html
from piezodob.report.palette import color_of

__all__ = ["HEAVY_TAIL_RATIO", "PARAMETERS", "constant_columns", "heavy_tailed",
           "histogram_figure", "render_montecarlo", "sampled_parameters", "scatter_figure",
           "write_montecarlo_report"]

#: (store column, axis label, scale to the shown unit)
_PANELS = (("rms_error_m", "RMS error [µm]", 1e6), ("max_error_m", "max error [µm]", 1e6),
           ("rms_voltage_rate_v_per_s", "RMS voltage rate [V/s]", 1.0),
           ("saturated_ticks", "saturated ticks", 1.0))
_LINES = ((50.0, "#2ca02c", "P50"), (95.0, "#ff7f0e", "P95"), (99.0, "#d62728", "P99"))
#: the spread's parameters as the store has them (column, label); ``delay`` is boolean
PARAMETERS = (("m", "m scale"), ("c", "c scale"), ("k", "k scale"),
              ("hysteresis", "hysteresis scale"), ("creep", "creep scale"),
              ("noise", "noise scale"), ("delay", "unannounced delay [samples]"))
#: a positive metric whose P99 exceeds this multiple of its P50 is drawn on a log axis
HEAVY_TAIL_RATIO = 10.0


def _ok(columns: Mapping[str, np.ndarray]) -> np.ndarray:
    n = len(columns.get("sample", ()))
    return ~np.asarray(columns.get("diverged", np.zeros(n, bool)), dtype=bool)


def _values(columns: Mapping[str, np.ndarray], col: str, scale: float = 1.0
            ) -> np.ndarray:
    """The column over the runs that did not diverge, scaled (NaN where not finite)."""
    x = np.asarray(columns.get(col, np.zeros(0)), dtype=np.float64)
    ok = _ok(columns)
    if x.size != ok.size:
        return np.zeros(0)
    x = x[ok] * scale
    return np.where(np.isfinite(x), x, np.nan)


def constant_columns(columns: Mapping[str, np.ndarray]) -> dict[str, float]:
    """The metrics (``_PANELS``' columns) with one value in every run that did not
    diverge: column -> that value (in the shown unit)."""
    out = {}
    for col, _, scale in _PANELS:
        x = _values(columns, col, scale)
        x = x[np.isfinite(x)]
        if x.size and np.ptp(x) == 0:
            out[col] = float(x[0])
    return out


def heavy_tailed(x: np.ndarray) -> bool:
    """Whether positive samples ``x`` have a tail worth a log axis (P99 >
    :data:`HEAVY_TAIL_RATIO` x P50)."""
    x = x[np.isfinite(x)]
    if x.size < 2 or np.any(x <= 0):
        return False
    return bool(np.percentile(x, 99) > HEAVY_TAIL_RATIO * np.percentile(x, 50))


def sampled_parameters(columns: Mapping[str, np.ndarray]) -> tuple[list[str], dict[str, Any]]:
    """The spread's parameters that vary over the runs (store columns, in
    :data:`PARAMETERS` order), and those that do not: column -> their one value."""
    varying, fixed = [], {}
    for col, _ in PARAMETERS:
        if col not in columns or len(columns[col]) == 0:
            continue
        x = np.asarray(columns[col])
        if np.unique(x).size > 1:
            varying.append(col)
        else:
            fixed[col] = bool(x[0]) if x.dtype == bool else float(x[0])
    return varying, fixed


def histogram_figure(columns: Mapping[str, np.ndarray], title: str = "",
                     color: str = "#1f77b4") -> Figure | None:
    """Histograms of the per-run metrics of the runs that did not diverge, with their
    P50 / P95 / P99 marked; a heavy-tailed metric (:func:`heavy_tailed`) on a log axis
    with log-spaced bins.  The metrics equal in every run (:func:`constant_columns`)
    are left out (the page states them); None if none is left."""
    const = constant_columns(columns)
    panels = [p for p in _PANELS if p[0] not in const
              and np.isfinite(_values(columns, p[0], p[2])).any()]
    if not panels:
        return None
    cols = 2 if len(panels) > 1 else 1
    rows = -(-len(panels) // cols)
    fig = Figure(figsize=(10.0, 3.2 * rows + 0.4), dpi=90, layout="constrained")
    FigureCanvasAgg(fig)
    for j, (col, label, scale) in enumerate(panels):
        ax = fig.add_subplot(rows, cols, j + 1)
        x = _values(columns, col, scale)
        x = x[np.isfinite(x)]
        n_bins = min(60, max(5, int(np.sqrt(x.size))))
        if heavy_tailed(x):
            bins: Any = np.geomspace(x.min(), x.max(), n_bins + 1)
            ax.set_xscale("log")
            label += " (log axis)"
        else:
            bins = n_bins
        ax.hist(x, bins=bins, color=color, alpha=0.8)
        for q, c, name in _LINES:
            v = float(np.percentile(x, q))
            ax.axvline(v, color=c, lw=1.2, label=f"{name} {v:.3g}")
        ax.legend(fontsize=8, loc="upper right")
        ax.set_xlabel(label)
        ax.set_ylabel("runs")
    if title:
        fig.suptitle(title)
    return fig


def scatter_figure(columns: Mapping[str, np.ndarray], title: str = "",
                   color: str = "#1f77b4") -> Figure | None:
    """Each metric (rows; those not equal in every run) against each sampled parameter
    (columns; :func:`sampled_parameters`), one dot per run that did not diverge; the
    delay's two values are spread a little sideways so the dots do not hide each other;
    a heavy-tailed metric on a log axis.  None when nothing varies."""
    params, _ = sampled_parameters(columns)
    const = constant_columns(columns)
    metrics = [p for p in _PANELS if p[0] not in const
               and np.isfinite(_values(columns, p[0], p[2])).any()]
    if not params or not metrics:
        return None
    labels = dict(PARAMETERS)
    fig = Figure(figsize=(max(6.0, 2.3 * len(params) + 1.0), 2.1 * len(metrics) + 0.8),
                 dpi=90, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(metrics), len(params), squeeze=False, sharex="col",
                        sharey="row")
    ok = _ok(columns)
    jitter = np.random.default_rng(0).uniform(-0.15, 0.15, int(ok.sum()))
    for i, (col, label, scale) in enumerate(metrics):
        y = _values(columns, col, scale)
        log = heavy_tailed(y)
        for j, p in enumerate(params):
            ax = axes[i, j]
            x = np.asarray(columns[p])[ok].astype(np.float64)
            if p == "delay":
                x = x + jitter
                ax.set_xticks([0, 1], ["0", "1"])
            ax.plot(x, y, ".", ms=3, color=color, alpha=0.6)
            if log:
                ax.set_yscale("log")
            ax.grid(True, alpha=0.3)
            if i == len(metrics) - 1:
                ax.set_xlabel(labels[p])
            if j == 0:
                ax.set_ylabel(label)
    if title:
        fig.suptitle(title)
    return fig


def _png(fig: Figure) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    return buf.getvalue()


def _fmt(v: Any) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _words(columns: Mapping[str, np.ndarray]) -> list[str]:
    """Sentences for what is equal in every run (a constant metric, a fixed parameter)."""
    out = []
    labels = {c: lab for c, lab, _ in _PANELS}
    for col, v in constant_columns(columns).items():
        out.append(f"{labels[col]} is {v:.4g} in every run that did not diverge (no "
                   "histogram drawn)")
    _, fixed = sampled_parameters(columns)
    names = dict(PARAMETERS)
    for col, v in fixed.items():
        shown = ("1 sample" if v else "none") if isinstance(v, bool) else f"{v:.4g}"
        out.append(f"the {names[col]} is {shown} in every run (not sampled by this "
                   "spread)")
    return out


def render_montecarlo(summary: Mapping[str, Any], png: bytes | None,
                      scatter: bytes | None = None,
                      columns: Mapping[str, np.ndarray] | None = None) -> str:
    """The page's HTML text from a study's summary, its histogram PNG (None: every
    metric was constant), its scatter PNG and the store's columns (for the sentences on
    what is equal in every run)."""
    e = html.escape
    s = summary
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        "<meta name='viewport' content='width=device-width, initial-scale=1'>",
        f"<title>piezodob Monte Carlo: {e(str(s['scenario']))} / {e(str(s['controller']))}"
        "</title>", PAGE_STYLE, "</head><body>",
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
        parts.append("<h2>Metrics</h2><div class='table-wrap'><table><tr><th>metric</th>"
                     "<th>P50</th><th>P95</th><th>P99</th><th>max</th><th>mean</th></tr>")
        rows = list(s["metrics"].items()) + [
            (f"window {w}: rms_error_um", v["rms_error_um"]) for w, v in s["windows"].items()]
        for name, st in rows:
            parts.append(f"<tr><td>{e(name)}</td>" + "".join(
                f"<td>{_fmt(st[k])}</td>" for k in ("p50", "p95", "p99", "max", "mean"))
                + "</tr>")
        parts.append("</table></div>")
        words = _words(columns) if columns is not None else []
        if words:
            parts.append("<p>Equal in every run: " + "; ".join(e(w) for w in words)
                         + ".</p>")
        parts.append("<h2>Histograms</h2>")
        parts.append(figure_html("metrics over the runs", png) if png is not None else
                     "<p>Every metric is equal in every run: nothing to draw.</p>")
        parts.append("<h2>Metrics against the sampled parameters</h2>")
        parts.append(figure_html("each metric against each sampled parameter", scatter)
                     if scatter is not None else
                     "<p>No parameter varies over the runs (or no metric does): nothing "
                     "to scatter.</p>")
        parts.append("<h2>Worst samples</h2><div class='table-wrap'><table><tr>"
                     "<th>sample</th><th>RMS error [µm]</th><th>max error [µm]</th>"
                     "<th>diverged</th><th>saturated ticks</th>"
                     "<th>m, c, k, hysteresis, creep, noise</th><th>delay</th></tr>")
        for w in s["worst"]:
            v = w["variant"]
            scales = ", ".join(f"{v[p]:.3f}" for p in ("m", "c", "k", "hysteresis", "creep",
                                                        "noise"))
            parts.append(
                f"<tr><td>{w['sample']}</td><td>{_fmt(w['rms_error_um'])}</td>"
                f"<td>{_fmt(w['max_error_um'])}</td><td>{'yes' if w['diverged'] else 'no'}"
                f"</td><td>{w['saturated_ticks']}</td><td>{scales}</td>"
                f"<td>{'1 sample' if v['delay'] else 'none'}</td></tr>")
        parts.append("</table></div>")
        parts.append("<p>Each of them re-runs with (one command a line):</p><pre>"
                     + "\n".join(f"# sample {w['sample']}\n{e(w['command'])}"
                                  for w in s["worst"]) + "</pre>")
    parts.append("</body></html>")
    return "\n".join(parts)


def write_montecarlo_report(out: str | os.PathLike[str], summary: Mapping[str, Any],
                            columns: Mapping[str, np.ndarray]) -> Path:
    """Write ``montecarlo.html`` into the directory ``out`` (atomically); return its path."""
    title = f"{summary['scenario']} / {summary['controller']}: {summary['completed']} runs"
    colour = color_of(str(summary["controller"]))
    hist = histogram_figure(columns, title, colour)
    scat = scatter_figure(columns, title, colour)
    text = render_montecarlo(summary, None if hist is None else _png(hist),
                             None if scat is None else _png(scat), columns)
    path = Path(out) / "montecarlo.html"
    atomic_write(path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))
    return path
