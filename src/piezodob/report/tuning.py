"""The outputs of a gain tuning (``piezodob tune``): the gains as TOML, the
before/after table (each gain with its unit, from :mod:`piezodob.experiments.gains`),
the convergence and sensitivity figures, the default-vs-tuned time response on the
tuned scenario, and ``report.html`` with the cliff check (unannounced delay, ±20 % m,
c, k) and the loop margins in a table of their own."""

from __future__ import annotations

import html
import io
import math
from pathlib import Path
from typing import Any

import numpy as np

from piezodob._io import output_set, write_output
from piezodob.errors import PiezodobError
from piezodob.experiments.gains import gain_specs
from piezodob.experiments.runner import dumps
from piezodob.report.html import PAGE_STYLE, figure_html, table_html
from piezodob.report.palette import color_of
from piezodob.studies.tuning import TuneResult, gains_toml

__all__ = ["before_after_table", "check_table", "convergence_figure", "gain_label",
           "mode_text", "overlay_runs", "sensitivity_figure", "write_outputs"]


def gain_label(controller: str, name: str) -> str:
    """``name [unit]`` with the unit the controller's :class:`GainSpec` declares (just
    ``name`` when it declares none, or the gain is not declared)."""
    try:
        specs = {s.name: s for s in gain_specs(controller)}
    except PiezodobError:
        specs = {}
    unit = specs[name].unit if name in specs else ""
    return f"{name} [{unit}]" if unit else name


def mode_text(result: TuneResult) -> str:
    """What the cost was taken over: the nominal bench, or the P95 over the robust set."""
    n = len(result.variants)
    if n:
        return (f"robust mode: the cost is the P95 over {n} variants of the bench "
                "(the nominal one among them)")
    return "nominal mode: the cost is taken on the nominal bench only"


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


#: rows whose larger value is the better one (the loop margins)
_HIGHER_IS_BETTER = ("margins: phase", "margins: gain", "margins: delay")


def _cells(name: str, x: Any, y: Any, mark_best: bool) -> str:
    """``| name | x | y |`` with the better of two numbers marked ``**value**`` (the
    smaller, or the larger for a margin; not for gains, a crossover or yes/no rows)."""
    a, b = _fmt(x), _fmt(y)
    nums = all(isinstance(v, int | float) and not isinstance(v, bool)
               and math.isfinite(v) for v in (x, y))
    if mark_best and nums and x != y and "crossover" not in name:
        higher = name.startswith(_HIGHER_IS_BETTER)
        if (y > x) == higher:
            b = f"**{b}**"
        else:
            a = f"**{a}**"
    return f"| {name} | {a} | {b} |"


def before_after_table(result: TuneResult, *, mark_best: bool = False) -> str:
    """Markdown before/after table of a tuning result: the cost, the gains (with their
    units), then per scenario the tracking error and the penalty apart, the metrics, and
    the cliff check (unannounced delay, ±20 % m, c, k, loop margins); the warnings under
    it.  With ``mark_best``, the better of default and tuned is marked ``**value**`` on
    each row of a metric (the smaller; the larger for a margin)."""
    multi = len(result.scenarios) > 1
    rows: list[tuple[str, Any, Any]] = [("cost [µm]", result.default_cost * 1e6,
                                         result.cost * 1e6)]
    for p in result.params:
        rows.append((gain_label(result.controller, p), result.default_gains.get(p),
                     result.gains[p]))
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
    gains = {gain_label(result.controller, p) for p in result.params}
    lines += [_cells(name, x, y, mark_best and name not in gains) for name, x, y in rows]
    if result.warnings:
        lines += ["", *(f"warning: {w}" for w in result.warnings)]
    return "\n".join(lines)


def check_table(result: TuneResult, *, mark_best: bool = False) -> str:
    """Markdown table of the cliff check and the loop margins alone (default vs tuned,
    per scenario): the unannounced one-sample delay, the ±20 % m, c, k corners with and
    without it, and the phase, gain and delay margins of the linearised loop; a row
    saying so when the tuning carries no check.  ``mark_best`` as in
    :func:`before_after_table`."""
    multi = len(result.scenarios) > 1
    rows: list[tuple[str, Any, Any]] = []
    for label, chk in result.check.get("scenarios", {}).items():
        dchk = result.default_check.get("scenarios", {}).get(label, {})
        at = f", {label}" if multi else ""
        rows.append((f"check: nominal tracking error{at} [µm]", dchk.get("nominal_um"),
                     chk.get("nominal_um")))
        rows += _check_rows(dchk, chk, label if multi else "")
        dm, bm = dchk.get("margins") or {}, chk.get("margins") or {}
        rows += [(f"margins: crossover{at} [Hz]", dm.get("crossover_hz"),
                  bm.get("crossover_hz")),
                 (f"margins: loop stable{at}", dm.get("stable"), bm.get("stable")),
                 (f"margins: stable with an unannounced delay{at} (spectral radius < 1)",
                  _below_one(dm.get("spectral_radius_unannounced_delay")),
                  _below_one(bm.get("spectral_radius_unannounced_delay")))]
    if not rows:
        return "| cliff check | not run for this tuning |\n|---|---|"
    lines = [f"| {result.controller}: check and margins | default | tuned |", "|---|---|---|"]
    lines += [_cells(name, x, y, mark_best) for name, x, y in rows]
    return "\n".join(lines)


def _below_one(radius: Any) -> bool | None:
    return None if not isinstance(radius, int | float) else bool(radius < 1.0)


def overlay_runs(result: TuneResult, setup: Any, threads: int | None = None
                 ) -> tuple[Any, Any]:
    """Run ``result``'s controller on ``setup`` (the tuned scenario's
    :class:`~piezodob.studies.evaluate.TrackingSetup`) with its default and its tuned
    gains; return the two ``SimulationResult`` (traced, for the overlay figure)."""
    from piezodob.experiments.gains import with_gain_tables
    from piezodob.experiments.runner import run_jobs, tracking_jobs

    c = result.controller
    jobs = []
    for gains in (result.default_gains, result.gains):
        data = with_gain_tables(setup.data, {c: dict(gains)})
        jobs += tracking_jobs(data, setup.bench, setup.model, [c])
    (d, _), (t, _) = run_jobs(jobs, threads)
    return d, t


def convergence_figure(result: TuneResult) -> Any:
    """Best cost per generation (log scale) with the defaults' cost."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 3.6), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    h = np.array(result.history) * 1e6
    ax.semilogy(np.arange(h.size), h, "o-", ms=3, color=color_of(result.controller),
                label="best so far")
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

    fig = Figure(figsize=(8, 3.6), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for name, d in result.sensitivity.items():
        best = result.gains[name]
        x = (np.array(d["values"]) / best if best > 0 else np.array(d["values"]))
        ax.plot(x, np.array(d["costs"]) * 1e6, "o-", ms=3,
                label=gain_label(result.controller, name))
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


def write_outputs(result: TuneResult, out_dir: str | Path, command: str,
                  setup: Any = None, threads: int | None = None) -> dict[str, Path]:
    """Write a tuning's outputs into ``out_dir`` as one output set
    (:func:`piezodob._io.output_set`: locked, staged, ``manifest.json`` last).

    ``<controller>.toml`` (``[gains.<controller>]``, headed by ``command``),
    ``tune.json``, ``table.md``, ``convergence.png``, ``sensitivity.png``, with
    ``setup`` also ``overlay.png`` (default vs tuned on it), and ``report.html``.
    Returns ``name -> path``.

    Parameters
    ----------
    result : TuneResult
    out_dir : str or Path
    command : str
        The command line that made it (the TOML's header, the report's).
    setup : TrackingSetup, optional
        The tuned scenario (the workload's first): its default and tuned runs are
        overlaid in time (two traced runs).
    threads : int, optional
        Threads for those two runs.
    """
    runs = overlay_runs(result, setup, threads) if setup is not None else None
    with output_set(out_dir, {"command": command, "controller": result.controller,
                              "scenario": result.scenario}) as stage:
        names = _write_outputs_into(result, stage, command, runs)
    return {name: Path(out_dir) / name for name in names}


def _write_outputs_into(result: TuneResult, out: Path, command: str,
                        runs: tuple[Any, Any] | None = None) -> list[str]:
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
    if runs is not None:
        from piezodob.report.figures import overlay_figure

        figs["overlay.png"] = _png(overlay_figure(
            runs[0], runs[1], f"{result.controller} on {result.scenario}: default and "
            "tuned gains", result.controller))
    for name, data in figs.items():
        put(name, data)
    titles = {"overlay.png": "time response on the tuned scenario: default vs tuned",
              "convergence.png": "convergence", "sensitivity.png": "sensitivity"}
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        "<meta name='viewport' content='width=device-width, initial-scale=1'>",
        f"<title>piezodob tune: {html.escape(result.controller)} on "
        f"{html.escape(result.scenario)}</title>", PAGE_STYLE,
        "</head><body>",
        f"<h1>Gain tuning: {html.escape(result.controller)} on "
        f"{html.escape(result.scenario)}</h1>",
        f"<pre>{html.escape(command)}</pre>",
        f"<p>{result.evaluations} candidates, population {result.settings.get('population')},"
        f" {len(result.variants) or 1} variant(s) each; {html.escape(mode_text(result))}; "
        f"{_budget(result.settings.get('rate_max_v_s'))}; "
        f"{result.settings.get('time_s', 0):.1f} s. Cost = tracking error (RMS over the "
        "windows) + penalty (voltage rate, saturation; divergence 1 mm); a workload: the "
        "weighted mean of its scenarios' costs. Each gain is shown in the unit its "
        "controller declares.</p>",
        *([f"<p><b>warning:</b> {html.escape(w)}</p>" for w in result.warnings]),
        "<h2>Before / after</h2>",
        "<p>The better of default and tuned is marked on each row of a metric.</p>",
        table_html("\n".join(
            r for r in before_after_table(result, mark_best=True).split(
                "\n\nwarning:")[0].splitlines()
            if not r.startswith(("| check:", "| margins:", "| **check:")))),
        "<h2>Delay check and margins</h2>",
        "<p>The check runs both gain sets with an unannounced one-sample delay (the "
        "controller is not told of it) and at the 8 corners of ±20 % m, c, k, with and "
        "without that delay (17 runs with the nominal one); the margins are those of the "
        "loop linearised at the nominal plant (phase margin [deg], gain margin as a "
        "factor, delay margin in samples).</p>", table_html(check_table(result, mark_best=True)),
        "<h2>Gains (TOML fragment)</h2>",
        f"<pre>{html.escape(gains_toml({result.controller: result.gains}))}</pre>",
        "<h2>Figures</h2>",
    ]
    order = [n for n in ("overlay.png", "convergence.png", "sensitivity.png") if n in figs]
    for name in order:
        parts.append(figure_html(titles[name], figs[name]))
    parts.append("</body></html>")
    put("report.html", "\n".join(parts))
    return list(paths)
