"""The paper's figures (8-13) and a controller comparison, from experiment outcomes.

Every function returns a :class:`matplotlib.figure.Figure` built without pyplot
(no display needed); positions in µm, time in s.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from matplotlib.figure import Figure

__all__ = ["comparison_figure", "identification_figure", "tracking_figure"]

UM = 1e6
COLORS = {"ff": "#7f7f7f", "pid-ff": "#9467bd", "smc": "#1f77b4", "dob-smc": "#ff7f0e",
          "mdob-smc": "#d62728", "adrc-ff": "#2ca02c"}


def identification_figure(traces: dict[str, dict[str, np.ndarray]]) -> Figure:
    """Fig. 8: identification voltage, measured vs model loops, and compensation."""
    fig = Figure(figsize=(11, 7.5), layout="constrained")
    ax = fig.subplots(2, 2)
    idt = traces["identification"]
    t = np.arange(idt["v"].size) * 1e-3
    ax[0, 0].plot(t, idt["v"], lw=0.8)
    ax[0, 0].set(xlabel="time [s]", ylabel="voltage [V]",
                 title="quasi-static identification input (Fig. 8)")
    ax[0, 1].plot(idt["v"], idt["y"] * UM, lw=0.8, label="measured")
    ax[0, 1].plot(idt["v"], idt["model"] * UM, "--", lw=0.8, label="PI model")
    ax[0, 1].set(xlabel="voltage [V]", ylabel="position [µm]", title="identification fit")
    ax[0, 1].legend()
    val = traces["validation"]
    ax[1, 0].plot(val["v"], val["y"] * UM, lw=0.8, label="measured")
    ax[1, 0].plot(val["v"], val["model"] * UM, "--", lw=0.8, label="PI model")
    ax[1, 0].set(xlabel="voltage [V]", ylabel="position [µm]",
                 title="validation with minor loops")
    ax[1, 0].legend()
    comp = traces["loop_compensated"]
    ax[1, 1].plot(comp["x_d"] * UM, comp["y"] * UM, lw=0.8, label="with inverse")
    ax[1, 1].plot(comp["x_d"] * UM, comp["x_d"] * UM, "k:", lw=0.8, label="identity")
    ax[1, 1].set(xlabel="desired position [µm]", ylabel="position [µm]",
                 title="inverse-compensated major loop")
    ax[1, 1].legend()
    for a in ax.flat:
        a.grid(True, alpha=0.3)
    return fig


def tracking_figure(outcome: Any, title: str, controllers: list[str] | None = None,
                    show_voltage: bool = False,
                    switches: list[float] | None = None) -> Figure:
    """Tracking and error of selected controllers (Figs. 9, 10, 12, 13); with
    ``show_voltage`` also the applied voltage (Fig. 11)."""
    names = controllers or list(outcome.results)
    rows = 3 if show_voltage else 2
    fig = Figure(figsize=(11, 2.8 * rows + 0.5), layout="constrained")
    axes = fig.subplots(rows, 1, sharex=True)
    first = outcome.results[names[0]]
    axes[0].plot(first.t, first.reference * UM, "k--", lw=1.0, label="reference")
    for n in names:
        r = outcome.results[n]
        axes[0].plot(r.t, r.x * UM, lw=0.8, color=COLORS.get(n), label=n)
        axes[1].plot(r.t, r.error * UM, lw=0.8, color=COLORS.get(n), label=n)
        if show_voltage:
            axes[2].plot(r.t, r.v, lw=0.6, color=COLORS.get(n), label=n)
    axes[0].set(ylabel="position [µm]", title=title)
    axes[1].set(ylabel="error [µm]")
    lim = max(np.percentile(np.abs(outcome.results[n].error[500:]) * UM, 99.5) for n in names)
    axes[1].set_ylim(-1.5 * lim, 1.5 * lim)
    if show_voltage:
        axes[2].set(ylabel="voltage [V]")
    axes[-1].set_xlabel("time [s]")
    for a in axes:
        for s in switches or []:
            a.axvline(s, color="k", lw=0.6, alpha=0.4)
        a.grid(True, alpha=0.3)
        a.legend(loc="upper right", fontsize=8, ncol=3)
    return fig


def comparison_figure(metrics: dict[str, dict[str, Any]]) -> Figure:
    """RMS tracking error [µm] of every controller in every tracking scenario (log)."""
    scen = [s for s, m in metrics.items() if "controllers" in m]
    ctrls: list[str] = []
    for s in scen:
        for c in metrics[s]["controllers"]:
            if c not in ctrls:
                ctrls.append(c)
    fig = Figure(figsize=(11, 4.5), layout="constrained")
    ax = fig.subplots()
    width = 0.8 / max(len(ctrls), 1)
    x = np.arange(len(scen))
    for i, c in enumerate(ctrls):
        vals = [metrics[s]["controllers"].get(c, {}).get("rms_error_um", np.nan) for s in scen]
        ax.bar(x + (i - (len(ctrls) - 1) / 2) * width, vals, width, label=c,
               color=COLORS.get(c))
    ax.set_xticks(x, scen)
    ax.set_yscale("log")
    ax.set(ylabel="RMS error [µm]", title="controller comparison (whole run after 0.5 s)")
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(ncol=6, fontsize=8)
    return fig
