"""The outputs of a learning (``piezodob learn``): the learned table (data), the
metrics as JSON, the per-iteration table and the self-contained ``report.html`` (the
error per iteration, the convergence check over frequency with its bound, the final
tracking error)."""

from __future__ import annotations

import base64
import html
import io
import math
from pathlib import Path
from typing import Any

import numpy as np

from piezodob._io import output_set, write_output
from piezodob.experiments.config import WINDOW_SKIP
from piezodob.experiments.runner import dumps
from piezodob.report.html import PAGE_STYLE, table_html
from piezodob.studies.learning import LearningResult

__all__ = ["TABLE_FILE", "convergence_figure", "error_figure", "iteration_table",
           "iterations_figure", "write_outputs"]

#: the learned table's file name in the output folder
TABLE_FILE = "feedforward.json"


def _fmt(v: Any) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}" if math.isfinite(v) else "–"
    return str(v)


def iteration_table(result: LearningResult) -> str:
    """Markdown table: per iteration the RMS and max error [µm] (true position, after
    the first 0.5 s), the usable lines' RMS (scans), the measured RMS the guard watches
    and the correction's RMS."""
    lines_key = any("lines" in it for it in result.iterations)
    unit = "period" if result.settings.method == "rc" else "trial"
    head = [unit, "RMS [µm]", "max [µm]"]
    if lines_key:
        head.append("lines RMS [µm]")
    head += ["measured RMS [µm]", "correction RMS [µm]"]
    out = ["| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    for it in result.iterations:
        mark = " *" if it["iteration"] == result.best else ""
        cells = [f"{it['iteration']}{mark}", _fmt(it["rms_error_um"]),
                 _fmt(it["max_error_um"])]
        if lines_key:
            cells.append(_fmt(it.get("lines", {}).get("rms_error_um")))
        cells += [_fmt(it.get("measured_rms_error_um")), _fmt(it.get("delta_rms_um"))]
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def _figure(w: float = 7.0, h: float = 3.6) -> tuple[Any, Any]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), layout="constrained")  # every label inside the canvas
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot()


def iterations_figure(result: LearningResult) -> Any:
    """RMS and max error per iteration (log scale)."""
    fig, ax = _figure()
    j = [it["iteration"] for it in result.iterations]
    ax.semilogy(j, [it["rms_error_um"] for it in result.iterations], "o-", ms=4,
                label="RMS")
    ax.semilogy(j, [it["max_error_um"] for it in result.iterations], "s--", ms=3,
                label="max")
    if any("lines" in it for it in result.iterations):
        ax.semilogy(j, [it.get("lines", {}).get("rms_error_um", math.nan)
                        for it in result.iterations], "^:", ms=3, label="usable lines RMS")
    ax.axvline(result.best, color="0.6", ls=":", label="kept")
    ax.xaxis.get_major_locator().set_params(integer=True)
    ax.set_xlabel("period" if result.settings.method == "rc" else "trial")
    ax.set_ylabel("error [µm]")
    ax.set_title(f"Error per iteration: {result.controller} on {result.scenario}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    return fig


def convergence_figure(result: LearningResult) -> Any:
    """``|Q (1 - g L G)|`` and ``|Q| (|1 - g L G| + g |L G| W)`` over frequency, with
    the limit 1 (``None`` without a check: RC)."""
    check = result.check
    if check is None:
        return None
    fig, ax = _figure()
    ax.loglog(check.f_hz, check.rho, label="|Q (1 - g L G)| (nominal)")
    ax.loglog(check.f_hz, check.rho_robust, label="|Q| (|1 - g L G| + g |L G| W)")
    ax.loglog(check.f_hz, np.maximum(check.bound, 1e-6), color="0.6", lw=0.8,
              label="bound W")
    ax.axhline(1.0, color="k", ls="--", lw=0.8)
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("contraction per trial")
    ax.set_ylim(1e-3, max(10.0, float(np.nanmax(check.rho_robust)) * 1.5))
    verdict = "converges monotonically" if check.robust else "NOT monotone"
    ax.set_title(f"Convergence check: {verdict} (peak {check.peak_robust:.3g} at "
                 f"{check.f_peak_hz:.3g} Hz)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def error_figure(result: LearningResult) -> Any:
    """The tracking error (true position) without learning and with the kept table."""
    fig, ax = _figure(7.0, 3.8)
    kept = (f"trial {result.best}" if result.settings.method == "ilc"
            else "with repetitive control")
    for res, label in ((result.baseline, "without learning"), (result.final, kept)):
        e = np.asarray(res.x) - np.asarray(res.reference)
        ax.plot(res.t, (e if e.ndim == 1 else e[:, 0]) * 1e9, lw=0.7, label=label)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("error x - r [nm]")
    rms0 = result.baseline_rms_um
    rmsb = result.iterations[result.best]["rms_error_um"]
    ax.set_title(f"Tracking error: RMS {rms0 * 1e3:.3g} nm -> {rmsb * 1e3:.3g} nm")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fin = result.final  # the limits: the kept run's error after the start skip
    late = np.abs(np.asarray(fin.x) - np.asarray(fin.reference))[fin.t >= WINDOW_SKIP]
    lim = 3.0 * max(float(np.max(late, initial=0.0)) * 1e9, 1.0)
    ax.set_ylim(-lim, lim)
    return fig


def _png(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    return buf.getvalue()


def write_outputs(result: LearningResult, out_dir: str | Path, command: str
                  ) -> dict[str, Path]:
    """Write a learning's outputs into ``out_dir`` as one output set
    (:func:`piezodob._io.output_set`): :data:`TABLE_FILE` (the learned table,
    :func:`piezodob.control.shaping.save_table`), ``metrics.json``
    (:meth:`LearningResult.to_dict` with the command), ``table.md`` and
    ``report.html``.  Returns ``name -> path``."""
    with output_set(out_dir, {"command": "learn", "scenario": result.scenario,
                              "controller": result.controller}) as stage:
        names = _write_into(result, stage, command)
    return {name: Path(out_dir) / name for name in names}


def _write_into(result: LearningResult, out: Path, command: str) -> list[str]:
    from piezodob.control.shaping import save_table

    paths: dict[str, Path] = {}

    def put(name: str, data: bytes | str) -> None:
        paths[name] = write_output(out / name, data)

    save_table(result.table, out / TABLE_FILE)
    paths[TABLE_FILE] = out / TABLE_FILE
    put("metrics.json", dumps({"version": 1, "command": command, **result.to_dict()})
        + "\n")
    table = iteration_table(result)
    put("table.md", table + "\n")
    figs = {"error per iteration": iterations_figure(result),
            "convergence check": convergence_figure(result),
            "tracking error": error_figure(result)}
    conv = result.convergence_summary()
    s = result.settings
    if conv is not None and conv["law"] == "rc":
        check = (f"<p>Repetitive control: period {result.extra.get('period_ticks')} ticks, "
                 f"gain {conv['gain']:g}, lead {conv['lead']}, Q {conv['q']}. Before the "
                 "run: max<sub>f</sub> |Q (1 - g z<sup>lead</sup> G)| = "
                 f"{conv['peak_rho']:.3g}, with the bound W "
                 f"{conv['peak_rho_robust']:.3g} at {conv['f_peak_hz']:.4g} Hz: "
                 f"{'stable' if conv['robust'] else 'NOT shown stable'}.</p>")
    elif conv is not None:
        check = (f"<p>Learning law <b>{html.escape(conv['law'])}</b>, gain {conv['gain']:g}, "
                 f"Q cutoff {conv['q_cutoff_hz']:.4g} Hz, lead {conv['lead']}. Before "
                 "learning: max<sub>f</sub> |Q (1 - g L G)| = "
                 f"{conv['peak_rho']:.3g}, with the uncertainty bound W "
                 "max<sub>f</sub> |Q| (|1 - g L G| + g |L G| W) = "
                 f"{conv['peak_rho_robust']:.3g} at {conv['f_peak_hz']:.4g} Hz: "
                 f"{'monotone convergence' if conv['robust'] else 'NOT monotone'}"
                 f"{'' if conv['robust'] else ' (learned anyway: --allow-nonmonotone)'}."
                 "</p>")
    else:
        check = (f"<p>Repetitive control: period {result.extra.get('period_ticks')} ticks, "
                 f"gain {result.extra.get('rc_gain')}, lead {result.extra.get('rc_lead')}.</p>")
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        "<meta name='viewport' content='width=device-width, initial-scale=1'>",
        f"<title>piezodob learn: {html.escape(result.controller)} on "
        f"{html.escape(result.scenario)}</title>", PAGE_STYLE,
        "</head><body>",
        f"<h1>Learning ({html.escape(s.method)}): {html.escape(result.controller)} on "
        f"{html.escape(result.scenario)}</h1>",
        f"<pre>{html.escape(command)}</pre>",
        f"<p>RMS error {_fmt(result.baseline_rms_um)} µm without learning, "
        f"{_fmt(result.iterations[result.best]['rms_error_um'])} µm at iteration "
        f"{result.best} ({_fmt(result.improvement)}x lower); {html.escape(result.stopped)}"
        f"; loop model {html.escape(result.model_source)}; {result.wall_s:.1f} s. Errors "
        "are of the true position after the first 0.5 s of each run; the learning and "
        "its guard see only the measured position.</p>",
        check,
        "<h2>Per iteration</h2>", table_html(table),
        "<h2>Figures</h2>",
    ]
    for name, fig in figs.items():
        if fig is None:
            continue
        b64 = base64.b64encode(_png(fig)).decode("ascii")
        parts.append(f"<h3>{html.escape(name)}</h3><img alt='{html.escape(name)}' "
                     f"src='data:image/png;base64,{b64}'>")
    parts.append("</body></html>")
    put("report.html", "\n".join(parts))
    return list(paths)
