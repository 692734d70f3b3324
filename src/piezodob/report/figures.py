"""The paper's figures (8-13) and a controller comparison, from experiment outcomes.

Every function returns a :class:`matplotlib.figure.Figure` built without pyplot
(no display needed) on the Agg canvas with matplotlib's constrained layout (every
label, tick label and legend inside the canvas); positions in µm, time in s; every
controller drawn in its fixed colour (:func:`piezodob.report.palette.color_of`).

Long traces (a 75 s run at 1 kHz is 75 000 samples per line) are decimated before
plotting by :func:`decimate`: per bucket of consecutive samples, only the samples
holding each column's minimum and maximum are kept, so every extreme, and with it
the drawn envelope, survives.  With ``DECIMATE_BUCKETS`` = 1000 buckets (about one
per pixel column at the report's 90 dpi) a time series keeps at most about
4000 points.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from piezodob.errors import DataError, ParameterError
from piezodob.report.palette import color_of

__all__ = ["DECIMATE_BUCKETS", "best_controllers", "comparison_figure", "decimate",
           "identification_figure", "monitor_figure", "overlay_figure", "png_bytes",
           "stage_feedforward_figure", "stage_identification_figure", "standard_figures",
           "tracking_figure", "write_standard_figures"]

UM = 1e6
NM = 1e9
#: buckets per line of :func:`decimate` (the figures are about 900 px wide at 90 dpi)
DECIMATE_BUCKETS = 1000


def decimate(*columns: np.ndarray,
             buckets: int = DECIMATE_BUCKETS) -> tuple[np.ndarray, ...]:
    """Thin equally long 1-D arrays for plotting, keeping every bucket's extremes.

    The samples are split into ``buckets`` runs of ``ceil(n / buckets)`` consecutive
    samples (the last run may be shorter); in each run, the samples holding the minimum and the
    maximum of *each* column are kept, in their original order.  For a time series
    ``decimate(t, y)`` this keeps each run's first and last sample (``t`` is
    increasing) and ``y``'s extremes; for a parametric curve ``decimate(v, y)`` the
    extremes of both coordinates.

    Parameters
    ----------
    *columns : numpy.ndarray
        1-D arrays of one length ``n`` (NaN allowed: it is ignored when picking an
        extreme, and an all-NaN run keeps a NaN sample, drawn as a gap).
    buckets : int, default DECIMATE_BUCKETS
        Number of runs.

    Returns
    -------
    tuple of numpy.ndarray
        The kept samples of each column (the inputs themselves if ``n`` is at most
        ``2 * len(columns) * buckets``, too few to gain anything).
    """
    if not columns:
        return ()
    cols = [np.asarray(c) for c in columns]
    n = cols[0].size
    if any(c.ndim != 1 or c.size != n for c in cols):
        raise DataError("decimate: columns must be 1-D arrays of one length")
    if buckets < 1:
        raise ParameterError(f"decimate: buckets must be >= 1, got {buckets}")
    if n <= 2 * len(cols) * buckets:
        return tuple(cols)
    size = -(-n // buckets)  # ceil: the last run is padded with the last sample
    runs = -(-n // size)
    base = np.arange(runs) * size
    keep = [np.array([0, n - 1])]
    for c in cols:
        head = np.concatenate([c, np.repeat(c[-1:], runs * size - n)]).reshape(runs, size)
        nan = np.isnan(head)
        if nan.any():
            keep += [base + np.where(nan, np.inf, head).argmin(axis=1),
                     base + np.where(nan, -np.inf, head).argmax(axis=1)]
        else:
            keep += [base + head.argmin(axis=1), base + head.argmax(axis=1)]
    idx = np.unique(np.minimum(np.concatenate(keep), n - 1))
    return tuple(c[idx] for c in cols)


def _figure(size: tuple[float, float], rows: int = 1, cols: int = 1, *,
            sharex: bool = False, height_ratios: list[float] | None = None
            ) -> tuple[Figure, Any]:
    """A figure on the Agg canvas with constrained layout and its grid of axes."""
    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    kw = {"height_ratios": height_ratios} if height_ratios else None
    return fig, fig.subplots(rows, cols, sharex=sharex, gridspec_kw=kw)


def png_bytes(fig: Figure, dpi: int = 90) -> bytes:
    """The figure as PNG bytes (at ``dpi``)."""
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def identification_figure(traces: dict[str, dict[str, np.ndarray]]) -> Figure:
    """Fig. 8: identification voltage, measured vs model loops, and compensation.

    Parameters
    ----------
    traces : dict
        The identification outcome's traces (``IdentificationOutcome.traces``)."""
    fig, ax = _figure((11, 7.5), 2, 2)
    idt = traces["identification"]
    t = np.arange(idt["v"].size) * 1e-3
    ax[0, 0].plot(*decimate(t, idt["v"]), lw=0.8)
    ax[0, 0].set(xlabel="time [s]", ylabel="voltage [V]",
                 title="quasi-static identification input (Fig. 8)")
    ax[0, 1].plot(*decimate(idt["v"], idt["y"] * UM), lw=0.8, label="measured")
    ax[0, 1].plot(*decimate(idt["v"], idt["model"] * UM), "--", lw=0.8, label="PI model")
    ax[0, 1].set(xlabel="voltage [V]", ylabel="position [µm]", title="identification fit")
    ax[0, 1].legend()
    val = traces["validation"]
    ax[1, 0].plot(*decimate(val["v"], val["y"] * UM), lw=0.8, label="measured")
    ax[1, 0].plot(*decimate(val["v"], val["model"] * UM), "--", lw=0.8, label="PI model")
    ax[1, 0].set(xlabel="voltage [V]", ylabel="position [µm]",
                 title="validation with minor loops")
    ax[1, 0].legend()
    comp = traces["loop_compensated"]
    ax[1, 1].plot(*decimate(comp["x_d"] * UM, comp["y"] * UM), lw=0.8, label="with inverse")
    ax[1, 1].plot(*decimate(comp["x_d"] * UM, comp["x_d"] * UM), "k:", lw=0.8,
                  label="identity")
    ax[1, 1].set(xlabel="desired position [µm]", ylabel="position [µm]",
                 title="inverse-compensated major loop")
    ax[1, 1].legend()
    for a in ax.flat:
        a.grid(True, alpha=0.3)
    return fig


def best_controllers(metrics: dict[str, Any], n: int = 2) -> list[str]:
    """The ``n`` controllers of a scenario's metrics with the lowest whole-run RMS error
    (ties: the first listed), best first."""
    ok = [(float(m["rms_error_um"]), i, c) for i, (c, m) in enumerate(metrics.items())
          if isinstance(m.get("rms_error_um"), int | float)
          and np.isfinite(m["rms_error_um"])]
    return [c for _, _, c in sorted(ok)[:n]]


def _error_limit(errors_um: list[np.ndarray], skip: int = 500) -> float:
    """A symmetric error axis holding 99.5 % of each trace after ``skip`` samples."""
    lims = [float(np.nanpercentile(np.abs(e[skip:] if e.size > skip else e), 99.5))
            for e in errors_um if e.size]
    lim = max([x for x in lims if np.isfinite(x)] or [1.0])
    return 1.5 * lim if lim > 0 else 1.0


def tracking_figure(outcome: Any, title: str, controllers: list[str] | None = None,
                    show_voltage: bool = False,
                    switches: list[float] | None = None,
                    best: list[str] | None = None) -> Figure:
    """Tracking and error of selected controllers (Figs. 9, 10, 12, 13); with
    ``show_voltage`` also the applied voltage (Fig. 11).

    The position and the error [µm] panels show ``controllers`` and ``best``; below
    them, each of ``best`` has its own error panel in nm, at its own scale (an error
    of a few nm is a flat line on the µm scale of ``ff``).

    Parameters
    ----------
    outcome : TrackingOutcome
        A tracking scenario's runs.
    title : str
        The figure's title.
    controllers : list of str, optional
        Which runs (default all).
    show_voltage : bool, default False
        Add the applied voltage.
    switches : list of float, optional
        Times [s] marked with vertical lines (force switches).
    best : list of str, optional
        Controllers (e.g. :func:`best_controllers`) whose error gets its own nm panel."""
    best = [b for b in (best or []) if b in outcome.results]
    names = list(controllers or list(outcome.results))
    names += [b for b in best if b not in names]
    rows = 2 + len(best) + (1 if show_voltage else 0)
    ratios = [1.4, 1.0] + [0.8] * len(best) + ([1.0] if show_voltage else [])
    fig, axes = _figure((11, 1.5 + 2.2 * rows), rows, sharex=True, height_ratios=ratios)
    first = outcome.results[names[0]]
    axes[0].plot(*decimate(first.t, first.reference * UM), "k--", lw=1.0, label="reference")
    for n in names:
        r = outcome.results[n]
        axes[0].plot(*decimate(r.t, r.x * UM), lw=0.8, color=color_of(n), label=n)
        axes[1].plot(*decimate(r.t, r.error * UM), lw=0.8, color=color_of(n), label=n)
    axes[0].set(ylabel="position [µm]")
    axes[0].set_title(title)
    axes[1].set(ylabel="error [µm]")
    lim = _error_limit([outcome.results[n].error * UM for n in names])
    axes[1].set_ylim(-lim, lim)
    for i, b in enumerate(best):
        r = outcome.results[b]
        ax = axes[2 + i]
        ax.plot(*decimate(r.t, r.error * NM), lw=0.8, color=color_of(b), label=b)
        lim = _error_limit([r.error * NM])
        ax.set_ylim(-lim, lim)
        ax.set(ylabel=f"{b}\nerror [nm]")
    if show_voltage:
        for n in names:
            r = outcome.results[n]
            axes[-1].plot(*decimate(r.t, r.v), lw=0.6, color=color_of(n), label=n)
        axes[-1].set(ylabel="voltage [V]")
    axes[-1].set_xlabel("time [s]")
    for a in axes:
        for s in switches or []:
            a.axvline(s, color="k", lw=0.6, alpha=0.4)
        a.grid(True, alpha=0.3)
    # one legend beside the panels (it hides no line); the nm panels name their run
    axes[0].legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    for i in range(len(best)):
        axes[2 + i].legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    return fig


def overlay_figure(default: Any, tuned: Any, title: str, controller: str) -> Figure:
    """A controller's run with its default and its tuned gains, overlaid: position and
    reference [µm], error [nm] and voltage [V] against time [s].

    Parameters
    ----------
    default, tuned : SimulationResult
        The two runs of one controller on one scenario.
    title : str
        The figure's title.
    controller : str
        Its name: the tuned run is drawn in its colour, the default one in dark grey."""
    fig, ax = _figure((11, 8.0), 3, 1, sharex=True, height_ratios=[1.2, 1.0, 0.8])
    ax[0].plot(*decimate(default.t, default.reference * UM), "k--", lw=1.0,
               label="reference")
    # the tuned run in the controller's colour, the default one dark grey under it
    for r, label, colour, alpha in ((default, f"{controller}, default gains", "#333333", 0.6),
                                    (tuned, f"{controller}, tuned gains",
                                     color_of(controller), 0.9)):
        style = "-"
        ax[0].plot(*decimate(r.t, r.x * UM), style, lw=0.8, color=colour, alpha=alpha,
                   label=label)
        ax[1].plot(*decimate(r.t, r.error * NM), style, lw=0.8, color=colour, alpha=alpha,
                   label=label)
        ax[2].plot(*decimate(r.t, r.v), style, lw=0.6, color=colour, alpha=alpha,
                   label=label)
    lim = _error_limit([default.error * NM, tuned.error * NM])
    ax[1].set_ylim(-lim, lim)
    ax[0].set(ylabel="position [µm]")
    ax[0].set_title(title)
    ax[1].set(ylabel="error [nm]")
    ax[2].set(xlabel="time [s]", ylabel="voltage [V]")
    for a in ax:
        a.grid(True, alpha=0.3)
    ax[0].legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    return fig


def comparison_figure(metrics: dict[str, dict[str, Any]]) -> Figure:
    """RMS tracking error [µm] of every controller in every tracking scenario (log).

    Parameters
    ----------
    metrics : dict
        ``metrics.json``'s ``scenarios`` table."""
    scen = [s for s, m in metrics.items() if "controllers" in m]
    ctrls: list[str] = []
    for s in scen:
        for c in metrics[s]["controllers"]:
            if c not in ctrls:
                ctrls.append(c)
    fig, ax = _figure((11, 4.5))
    width = 0.8 / max(len(ctrls), 1)
    x = np.arange(len(scen))
    for i, c in enumerate(ctrls):
        vals = [metrics[s]["controllers"].get(c, {}).get("rms_error_um", np.nan) for s in scen]
        ax.bar(x + (i - (len(ctrls) - 1) / 2) * width, vals, width, label=c,
               color=color_of(c))
    ax.set_xticks(x, scen)
    ax.set_yscale("log")
    ax.set(ylabel="RMS error [µm]", title="controller comparison (whole run after 0.5 s)")
    ax.grid(True, axis="y", alpha=0.3)
    # beside the axes, not over them: no bar is hidden
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    return fig


def monitor_figure(t: np.ndarray, x_um: np.ndarray, v: np.ndarray) -> Figure:
    """``piezodob hw monitor --plot``: position [µm] and voltage [V] against time [s]."""
    fig, ax = _figure((9, 5), 2, 1, sharex=True)
    ax[0].plot(t, x_um, lw=0.8)
    ax[0].set(ylabel="position [µm]", title="hw monitor")
    ax[1].plot(t, v, lw=0.8, color="#d62728")  # not a controller: the voltage
    ax[1].set(xlabel="time [s]", ylabel="voltage [V]")
    for a in ax:
        a.grid(True, alpha=0.3)
    return fig


def stage_identification_figure(t: np.ndarray, v: np.ndarray, x: np.ndarray,
                                x_model: np.ndarray) -> Figure:
    """``piezodob hw identify``: the voltage played and the measured loops with the
    fitted model's (positions [m], NaN where the model has no prediction)."""
    fig, ax = _figure((11, 4.2), 1, 2)
    ax[0].plot(*decimate(t, v), lw=0.8)
    ax[0].set(xlabel="time [s]", ylabel="voltage [V]", title="played on the stage")
    ax[1].plot(*decimate(v, x * UM), lw=0.8, label="measured")
    ok = np.isfinite(x_model)
    ax[1].plot(*decimate(v[ok], x_model[ok] * UM), "--", lw=0.8, label="PI model")
    ax[1].set(xlabel="voltage [V]", ylabel="position [µm]", title="identification fit")
    ax[1].legend()
    for a in ax:
        a.grid(True, alpha=0.3)
    return fig


def stage_feedforward_figure(t: np.ndarray, x_d: np.ndarray, x_inverse: np.ndarray,
                             x_linear: np.ndarray) -> Figure:
    """``piezodob hw feedforward``: the positions [m] against time and against the
    desired position (the paper's Figs. 5/7 on the stage)."""
    fig, ax = _figure((11, 4.2), 1, 2)
    ax[0].plot(*decimate(t, x_d * UM), "k:", lw=0.8, label="desired")
    ax[0].plot(*decimate(t, x_linear * UM), lw=0.8, color="#7f7f7f",
               label="linear drive")
    ax[0].plot(*decimate(t, x_inverse * UM), lw=0.8, color="#d62728",
               label="inverse feedforward")
    ax[0].set(xlabel="time [s]", ylabel="position [µm]", title="tracking on the stage")
    ax[0].legend()
    ax[1].plot(*decimate(x_d * UM, x_linear * UM), lw=0.8, color="#7f7f7f",
               label="linear drive")
    ax[1].plot(*decimate(x_d * UM, x_inverse * UM), lw=0.8, color="#d62728",
               label="inverse feedforward")
    ax[1].plot(*decimate(x_d * UM, x_d * UM), "k:", lw=0.8, label="identity")
    ax[1].set(xlabel="desired position [µm]", ylabel="position [µm]",
              title="hysteresis loops")
    ax[1].legend()
    for a in ax:
        a.grid(True, alpha=0.3)
    return fig


def standard_figures(outcome: Any, title: str) -> dict[str, Figure]:
    """The standard figures of a tracking run (``piezodob simulate --plot``), every
    controller of ``outcome`` in its colour: ``tracking.png`` (reference and
    positions [µm]), ``error_nm.png`` (each controller's error [nm] in a panel of its
    own, at its own scale) and ``voltage.png`` (the applied voltage [V])."""
    names = list(outcome.results)
    first = outcome.results[names[0]]
    track, ax = _figure((11, 4.5))
    ax.plot(*decimate(first.t, first.reference * UM), "k--", lw=1.0, label="reference")
    for n in names:
        r = outcome.results[n]
        ax.plot(*decimate(r.t, r.x * UM), lw=0.8, color=color_of(n), label=n)
    ax.set(xlabel="time [s]", ylabel="position [µm]", title=f"{title}: tracking")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    err, axes = _figure((11, 1.2 + 1.9 * len(names)), len(names), 1, sharex=True)
    axes = np.atleast_1d(axes)
    for a, n in zip(axes, names, strict=True):
        r = outcome.results[n]
        a.plot(*decimate(r.t, r.error * NM), lw=0.8, color=color_of(n))
        lim = _error_limit([r.error * NM])
        a.set_ylim(-lim, lim)
        a.set_ylabel(f"{n}\n[nm]")
        a.grid(True, alpha=0.3)
    axes[0].set_title(f"{title}: error of the true position [nm]")
    axes[-1].set_xlabel("time [s]")
    volt, ax = _figure((11, 4.5))
    for n in names:
        r = outcome.results[n]
        ax.plot(*decimate(r.t, r.v), lw=0.6, color=color_of(n), label=n)
    ax.set(xlabel="time [s]", ylabel="voltage [V]", title=f"{title}: control input")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    return {"tracking.png": track, "error_nm.png": err, "voltage.png": volt}


def write_standard_figures(out: Any, outcome: Any, title: str) -> list[Any]:
    """Write :func:`standard_figures` as PNG files into the directory ``out``
    (atomically); return their paths."""
    from pathlib import Path

    from piezodob._io import atomic_write

    def writer(data: bytes) -> Any:
        return lambda tmp: Path(tmp).write_bytes(data)

    paths = []
    for name, fig in standard_figures(outcome, title).items():
        path = Path(out) / name
        atomic_write(path, writer(png_bytes(fig)))
        paths.append(path)
    return paths
