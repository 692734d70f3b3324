r"""Loop analysis of a controller on a scenario's bench: ``piezodob analyze``.

:func:`loop_analysis` linearises a built-in controller, built as the scenario builds
it (its gains, delay, sampling period), into :class:`~piezodob.control.loop.LoopPoint`
objects: the nominal plant of the scenario's bench with the delay the bench applies,
the ``2^3`` corners ``(m, c, k) (1 +/- 20 %)``, and the one-sample delay the
controller is not told (when the bench has none).  :func:`analysis_figures` draws

* ``bode_loop``: the Bode diagram of ``L = -C G z^-d`` with the crossover marked;
* ``sensitivity``: ``|S|`` and ``|T|``;
* ``disturbance``: ``|e / F|``, a force at the plant input to the position error
  [nm/N];
* ``nyquist``: ``L`` around ``-1`` with the unit circle, the phase-margin point (the
  gain crossover) and the gain-margin point (``-1 / GM`` on the real axis);
* ``step``: the linear closed loop's step response ``T``;

each with the nominal loop solid (the controller's fixed colour,
:func:`piezodob.report.palette.color_of`), the corners thin and the delayed loop
dashed (several controllers: nominal and delayed of each).
:func:`write_analysis_report` writes ``report.html`` (figures embedded), ``margins.json``
and the PNGs as one output set; :func:`analysis_section` returns the HTML section and
its PNGs for another report.

python-control and matplotlib are imported inside the functions.
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from piezodob._io import output_set, write_output
from piezodob.control.loop import LoopPoint
from piezodob.control.margins import LoopMargins
from piezodob.errors import ParameterError
from piezodob.hysteresis.pi import PrandtlIshlinskii
from piezodob.report.html import PAGE_STYLE
from piezodob.report.palette import color_of

__all__ = ["FIGURES", "LoopAnalysis", "analysis_figures", "analysis_section",
           "loop_analysis", "margins_dict", "write_analysis_report"]

#: the figures of :func:`analysis_figures`, in order (their PNG file is ``<name>.png``)
FIGURES: tuple[str, ...] = ("bode_loop", "sensitivity", "disturbance", "nyquist", "step")
#: the relative spread of the corners
SPREAD = 0.2
_N_FREQ = 600
_DPI = 90


@dataclass(frozen=True)
class LoopAnalysis:
    """The linearised loops of one controller on one scenario (module docstring).

    Attributes
    ----------
    scenario : str
    controller : str
        The controller's name (its colour in every figure).
    gains : dict of str to float
        The gains the controller was built with (the scenario's, then the given ones).
    nominal : LoopPoint
        The scenario's bench: its plant and the delay it applies.
    corners : tuple of LoopPoint
        The 8 plants ``(m, c, k) (1 +/- 20 %)``, same delay (the two uniform scalings,
        all -20 % and all +20 %, are the nominal loop again: ``G`` depends on ``m / k``
        and ``c / k`` only).
    delayed : LoopPoint or None
        The nominal plant with one sample of delay the controller is not told;
        ``None`` when the bench already applies one (the analysis covers 0 or 1).
    corners_delayed : tuple of LoopPoint
        The corners with that delay (derived; empty without ``delayed``): the cliff
        check's variants (``piezodob tune``).
    margins : tuple of LoopMargins
        Of :meth:`points`, in order (computed at construction).
    """

    scenario: str
    controller: str
    gains: dict[str, float]
    nominal: LoopPoint
    corners: tuple[LoopPoint, ...]
    delayed: LoopPoint | None
    corners_delayed: tuple[LoopPoint, ...] = field(init=False, repr=False, compare=False)
    margins: tuple[LoopMargins, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if len(self.corners) != 8:
            raise ParameterError(f"corners must be the 8 corners of (m, c, k), got "
                                 f"{len(self.corners)}")
        object.__setattr__(self, "corners_delayed", () if self.delayed is None else tuple(
            p.with_delay(self.delayed.d) for p in self.corners))
        object.__setattr__(self, "margins", tuple(p.margins() for _, p in self.points()))

    def points(self) -> list[tuple[str, LoopPoint]]:
        """``(label, point)`` of the nominal loop, the corners, the delayed loop and the
        delayed corners."""
        out = [("nominal", self.nominal)]
        out += [(_corner_label(self.nominal, p), p) for p in self.corners]
        if self.delayed is not None:
            out.append(("+1 sample delay", self.delayed))
            out += [(_corner_label(self.nominal, p) + ", +1 sample delay", p)
                    for p in self.corners_delayed]
        return out

    def to_dict(self) -> dict[str, Any]:
        """The margins as one JSON-able object (``margins.json``, ``analyze --json``).

        Returns
        -------
        dict
            ``scenario``, ``controller``, ``gains``, ``Ts``, ``plant`` (``m, c, k``),
            ``delay`` (the bench's), ``told_delay``, ``nominal``, ``corners`` (8, each
            with its ``m, c, k``), ``delayed`` (or ``None``), ``corners_delayed`` (8, or
            ``None``), ``worst`` (smallest margins and largest spectral radius over all
            of them; ``stable``: all are); each set of margins as :func:`margins_dict`.
        """
        nom = self.nominal
        every = [margins_dict(m) for m in self.margins]
        corners = [{"m": p.m, "c": p.c, "k": p.k, **m}
                   for p, m in zip(self.corners, every[1:9], strict=True)]
        delayed = every[9] if self.delayed is not None else None
        corners_delayed = None if self.delayed is None else [
            {"m": p.m, "c": p.c, "k": p.k, **m}
            for p, m in zip(self.corners_delayed, every[10:], strict=True)]

        return {"scenario": self.scenario, "controller": self.controller,
                "gains": dict(self.gains), "Ts": nom.Ts,
                "plant": {"m": nom.m, "c": nom.c, "k": nom.k}, "delay": nom.d,
                "told_delay": int(getattr(nom.controller, "delay", 0)),
                "nominal": every[0], "corners": corners, "delayed": delayed,
                "corners_delayed": corners_delayed,
                "worst": {k: v for k, v in _worst(every).items() if k != "crossover_hz"}}


def _corner_label(nom: LoopPoint, p: LoopPoint) -> str:
    return ", ".join(f"{n} {'+' if getattr(p, n) > getattr(nom, n) else '-'}"
                     f"{SPREAD * 100:.0f} %" for n in ("m", "c", "k")) if p is not nom else ""


def margins_dict(lm: LoopMargins) -> dict[str, Any]:
    """A :class:`~piezodob.control.margins.LoopMargins` as JSON-able numbers.

    Parameters
    ----------
    lm : LoopMargins

    Returns
    -------
    dict
        ``phase_margin_deg``, ``gain_margin``, ``delay_margin_samples``,
        ``crossover_rad_s``, ``crossover_hz``, ``spectral_radius``, ``stable``; an
        infinite or undefined margin (no crossover) is ``None``, and so is the delay
        margin of an unstable loop (it has none: no extra delay is needed to
        destabilise it).
    """
    def num(x: float) -> float | None:
        return float(x) if math.isfinite(x) else None

    return {"phase_margin_deg": num(lm.phase_margin_deg), "gain_margin": num(lm.gain_margin),
            "delay_margin_samples": num(lm.delay_margin_samples) if lm.stable else None,
            "crossover_rad_s": num(lm.crossover_rad_s),
            "crossover_hz": num(lm.crossover_rad_s / (2 * math.pi)),
            "spectral_radius": float(lm.spectral_radius), "stable": bool(lm.stable)}


def loop_analysis(scenario: Any, controller: str,
                  gains: Mapping[str, float] | None = None) -> LoopAnalysis:
    """Linearise ``controller`` as ``scenario`` builds it (module docstring).

    Parameters
    ----------
    scenario : str, path or Scenario
        A tracking scenario (built-in name, TOML file, or a loaded
        :class:`~piezodob.experiments.config.Scenario`).
    controller : str
        A built-in feedback controller (``ff`` has no loop: an error).
    gains : mapping, optional
        Gains over the scenario's (checked against the declared ones).

    Returns
    -------
    LoopAnalysis

    Raises
    ------
    ParameterError
        ``ff`` (no feedback), an unknown controller or gain, a scenario that is not a
        tracking one.
    """
    from piezodob.experiments.config import Scenario, load_scenario, parse_scenario
    from piezodob.studies.evaluate import TrackingSetup

    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    if controller == "ff":
        raise ParameterError("controller ff is the feedforward alone: it has no loop to "
                             "analyse (choose a feedback controller, e.g. pid-ff, mdob-smc1)")
    if "feedforward" in sc.data:  # the reference's shaping is outside the loop
        data = {k: v for k, v in sc.data.items() if k != "feedforward"}
        sc = parse_scenario(data, sc.source, sc.folder)
    # the controller's own model is replaced by the linear one anyway (margins.linearize):
    # give the setup a linear model and skip the identification
    setup = TrackingSetup.from_scenario(sc, model=PrandtlIshlinskii(np.array([0.0]),
                                                                    np.array([3e-6])))
    all_gains = setup.gains(controller, gains)
    ctrl = setup.controller(controller, gains)
    p = setup.bench.plant
    nominal = LoopPoint(ctrl, m=p.m, c=p.c, k=p.k, delay=int(setup.delay()))
    # one sample more than the bench applies, unannounced: only where the controller is
    # told of none (a controller told of a delay the bench lacks has it announced)
    told = int(getattr(ctrl, "delay", 0))
    delayed = nominal.with_delay(1) if nominal.d == 0 and told == 0 else None
    return LoopAnalysis(sc.name, controller, all_gains, nominal,
                        tuple(nominal.corners(SPREAD)), delayed)


# =========================================================================================
# figures
# =========================================================================================
@dataclass(frozen=True)
class _Curve:
    """One drawn loop: its point, margins, style and sampled responses."""

    kind: str  # nominal, corner, delayed
    point: LoopPoint
    margins: LoopMargins
    style: dict[str, Any]
    label: str
    f: np.ndarray  # [Hz]
    L: np.ndarray
    S: np.ndarray
    E: np.ndarray  # force to error [m/N]


def _grid(Ts: float) -> np.ndarray:
    return np.geomspace(0.1 / (2 * math.pi), 0.5 / Ts * (1 - 1e-6), _N_FREQ)  # [Hz]


def _curves(analyses: Sequence[LoopAnalysis], variants: bool) -> list[_Curve]:
    many = len(analyses) > 1
    out = []
    for a in analyses:
        col = color_of(a.controller)
        name = a.controller
        lms = dict(zip((id(p) for _, p in a.points()), a.margins, strict=True))
        todo: list[tuple[str, LoopPoint, dict[str, Any], str]] = [
            ("nominal", a.nominal, {"color": col, "lw": 1.8},
             name if many else f"{name}: nominal")]
        if variants:
            todo += [("corner", p, {"color": col, "lw": 0.7, "alpha": 0.45},
                      f"±{SPREAD * 100:.0f} % m, c, k corners" if i == 0 else "")
                     for i, p in enumerate(a.corners)]
        if a.delayed is not None:
            todo.append(("delayed", a.delayed, {"color": col, "lw": 1.2, "ls": "--"},
                         "" if many else "+1 sample delay (unannounced)"))
        for kind, p, st, label in todo:
            f = _grid(p.Ts)
            out.append(_Curve(kind, p, lms[id(p)], st, label, f,
                              *p.responses(2 * math.pi * f)))
    return out


def _figure(width: float, height: float) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height))
    FigureCanvasAgg(fig)
    return fig


def _title(analyses: Sequence[LoopAnalysis], what: str) -> str:
    if len(analyses) == 1:
        a = analyses[0]
        return f"{what}: {a.controller} on {a.scenario}"
    return f"{what}: {', '.join(sorted({a.scenario for a in analyses}))}"


def _legend(ax: Any, curves: Sequence[_Curve], loc: str = "best") -> None:
    """One entry per labelled curve; with several controllers, outside the axes on the
    right (one per controller, and one saying what the dashed lines are)."""
    if _single(curves):
        ax.legend(fontsize=8, loc=loc)
        return
    if any(cv.kind == "delayed" for cv in curves):
        ax.plot([], [], color="0.3", ls="--", lw=1.2, label="dashed: +1 sample delay")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))


def _single(curves: Sequence[_Curve]) -> bool:
    return sum(cv.kind == "nominal" for cv in curves) == 1


def _db(x: np.ndarray) -> np.ndarray:
    return 20 * np.log10(np.maximum(np.abs(x), 1e-300))


def _bode_loop(analyses: Sequence[LoopAnalysis], curves: list[_Curve]) -> Any:
    fig = _figure(8.0, 5.6)
    ax_m, ax_p = fig.subplots(2, 1, sharex=True)
    for cv in curves:
        ax_m.semilogx(cv.f, _db(cv.L), label=cv.label, **cv.style)
        ax_p.semilogx(cv.f, np.degrees(np.unwrap(np.angle(cv.L))), **cv.style)
        lm = cv.margins
        if cv.kind == "nominal" and math.isfinite(lm.crossover_rad_s):
            fc = lm.crossover_rad_s / (2 * math.pi)
            # the phase at the crossover on the drawn (unwrapped) branch
            ph = float(np.interp(math.log(fc), np.log(cv.f),
                                 np.degrees(np.unwrap(np.angle(cv.L)))))
            col = cv.style["color"]
            ax_m.plot([fc], [0.0], "o", color=col, ms=5)
            ax_p.plot([fc], [ph], "o", color=col, ms=5)
            if _single(curves):  # several: the table gives the numbers
                ax_p.annotate(f"PM {lm.phase_margin_deg:.1f}° at {fc:.3g} Hz", (fc, ph),
                              textcoords="offset points", xytext=(6, 6), fontsize=8,
                              color=col)
    ax_m.axhline(0.0, color="0.4", lw=0.8)
    for a in (ax_m, ax_p):
        a.grid(True, which="both", alpha=0.3)
    ax_m.set_ylabel("|L| [dB]")
    ax_p.set_ylabel("phase of L [deg]")
    ax_p.set_xlabel("frequency [Hz]")
    ax_m.set_title(_title(analyses, "Loop L = -C G z^-d"))
    _legend(ax_m, curves)
    return fig


def _sensitivity(analyses: Sequence[LoopAnalysis], curves: list[_Curve]) -> Any:
    fig = _figure(8.0, 5.6)
    ax_s, ax_t = fig.subplots(2, 1, sharex=True)
    for cv in curves:
        ax_s.semilogx(cv.f, _db(cv.S), label=cv.label, **cv.style)
        ax_t.semilogx(cv.f, _db(1.0 - cv.S), **cv.style)  # T = 1 - S
    for a, name in ((ax_s, "|S| [dB]"), (ax_t, "|T| [dB]")):
        a.axhline(0.0, color="0.4", lw=0.8)
        a.grid(True, which="both", alpha=0.3)
        a.set_ylabel(name)
    ax_t.set_xlabel("frequency [Hz]")
    ax_s.set_title(_title(analyses, "S = 1/(1+L) and T = L/(1+L)"))
    _legend(ax_s, curves)
    return fig


def _disturbance(analyses: Sequence[LoopAnalysis], curves: list[_Curve]) -> Any:
    fig = _figure(8.0, 3.8)
    ax = fig.add_subplot(1, 1, 1)
    for cv in curves:
        ax.loglog(cv.f, np.maximum(np.abs(cv.E) * 1e9, 1e-300), label=cv.label, **cv.style)
    ax.grid(True, which="both", alpha=0.3)
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("|e / F| [nm/N]")
    ax.set_title(_title(analyses, "Force at the plant input to position error"))
    _legend(ax, curves)
    return fig


def _nyquist(analyses: Sequence[LoopAnalysis], curves: list[_Curve]) -> Any:
    fig = _figure(6.4, 6.0)
    ax = fig.add_subplot(1, 1, 1)
    th = np.linspace(0, 2 * math.pi, 361)
    ax.plot(np.cos(th), np.sin(th), color="0.6", lw=0.8, label="unit circle")
    ax.plot([-1.0], [0.0], "k+", ms=12, mew=2)
    single = _single(curves)
    for cv in curves:
        st = cv.style
        ax.plot(cv.L.real, cv.L.imag, label=cv.label, **st)
        if single:  # the negative frequencies, faint
            ax.plot(cv.L.real, -cv.L.imag, **{**st, "alpha": 0.25 * st.get("alpha", 1.0)})
        if cv.kind != "nominal":
            continue
        lm, col = cv.margins, st["color"]
        if math.isfinite(lm.crossover_rad_s):
            Lc = cv.point.responses(np.array([lm.crossover_rad_s]))[0][0]
            ax.plot([0, Lc.real], [0, Lc.imag], color=col, lw=0.8, ls=":")
            ax.plot([Lc.real], [Lc.imag], "o", color=col, ms=6)
            if single:
                ax.annotate(f"PM {lm.phase_margin_deg:.1f}°", (Lc.real, Lc.imag),
                            textcoords="offset points", xytext=(6, -12), fontsize=8,
                            color=col)
        if math.isfinite(lm.gain_margin):
            x = -1.0 / lm.gain_margin
            ax.plot([x], [0.0], "s", color=col, ms=6)
            if single:
                ax.annotate(f"GM {lm.gain_margin:.2f}", (x, 0.0), textcoords="offset points",
                            xytext=(4, 6), fontsize=8, color=col)
    ax.set_xlim(-2.5, 1.5)
    ax.set_ylim(-2.0, 2.0)
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)
    ax.set_xlabel("Re L")
    ax.set_ylabel("Im L")
    ax.set_title(_title(analyses, "Nyquist of L (-1 marked +)"))
    _legend(ax, curves, loc="lower left")
    return fig


def _step_length(curves: Sequence[_Curve]) -> int:
    """Samples for the step: six time constants of the slowest stable nominal
    closed-loop pole (50 to 3000)."""
    n = 50
    for cv in curves:
        rho = cv.margins.spectral_radius
        if cv.kind == "nominal" and 0.0 < rho < 1.0:
            n = max(n, math.ceil(-6.0 / math.log(rho)))
    return min(n, 3000)


def _step(analyses: Sequence[LoopAnalysis], curves: list[_Curve]) -> Any:
    fig = _figure(8.0, 3.8)
    ax = fig.add_subplot(1, 1, 1)
    n = _step_length(curves)
    for cv in curves:
        t, y = cv.point.step_response(n)
        ax.plot(t * 1e3, np.clip(np.nan_to_num(y), -10.0, 10.0), drawstyle="steps-post",
                label=cv.label, **cv.style)
    ax.axhline(1.0, color="0.4", lw=0.8)
    ax.grid(True, alpha=0.3)
    ax.set_xlabel("time [ms]")
    ax.set_ylabel("output / step")
    ax.set_title(_title(analyses, "Closed-loop step response T (linear)"))
    _legend(ax, curves)
    return fig


def analysis_figures(analyses: Sequence[LoopAnalysis], *, variants: bool | None = None,
                     figures: Sequence[str] = FIGURES) -> dict[str, Any]:
    """The loop-analysis figures (module docstring) of one or more analyses.

    Parameters
    ----------
    analyses : sequence of LoopAnalysis
        Drawn in their controllers' colours.
    variants : bool, optional
        Draw the corners too; default: with one analysis only.
    figures : sequence of str, default FIGURES
        Which of :data:`FIGURES` to draw, in that order.

    Returns
    -------
    dict of str to matplotlib.figure.Figure
        Keyed by the names of ``figures``.
    """
    if not analyses:
        raise ParameterError("analysis_figures: no analysis given")
    unknown = [f for f in figures if f not in FIGURES]
    if unknown or not figures:
        raise ParameterError(f"analysis_figures: figures must be some of "
                             f"{', '.join(FIGURES)}, got {list(figures)!r}")
    curves = _curves(analyses, len(analyses) == 1 if variants is None else variants)
    draw = {"bode_loop": _bode_loop, "sensitivity": _sensitivity,
            "disturbance": _disturbance, "nyquist": _nyquist, "step": _step}
    return {name: draw[name](analyses, curves) for name in FIGURES if name in figures}


def _png(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=_DPI, bbox_inches="tight", pad_inches=0.15)
    return buf.getvalue()


def _fmt(x: Any, spec: str) -> str:
    return "–" if x is None else format(x, spec)


def _worst(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Smallest margins, largest spectral radius of ``rows`` (:func:`margins_dict`; a
    margin ``None``, infinite, counts only if all are; with an unstable row the delay
    margin is ``None``: there is none)."""
    def low(key: str) -> float | None:
        return min((r[key] for r in rows if r[key] is not None), default=None)

    stable = all(r["stable"] for r in rows)
    return {"phase_margin_deg": low("phase_margin_deg"), "gain_margin": low("gain_margin"),
            "delay_margin_samples": low("delay_margin_samples") if stable else None,
            "crossover_hz": None,
            "spectral_radius": max(r["spectral_radius"] for r in rows), "stable": stable}


def _margins_table(analyses: Sequence[LoopAnalysis]) -> str:
    rows = ["<div class='table-wrap'><table><tr><th>controller</th><th>loop</th>"
            "<th>phase margin [deg]</th>"
            "<th>gain margin</th><th>delay margin [samples]</th><th>crossover [Hz]</th>"
            "<th>closed-loop spectral radius</th><th>stable</th></tr>"]
    for a in analyses:
        d = a.to_dict()
        entries = [("nominal", d["nominal"]),
                   ("worst of the ±20 % corners", _worst(d["corners"]))]
        if d["delayed"] is not None:
            entries += [("+1 sample delay (unannounced)", d["delayed"]),
                        ("worst corner, +1 sample delay", _worst(d["corners_delayed"]))]
        entries.append(("worst of all", {**d["worst"], "crossover_hz": None}))
        for label, m in entries:
            rows.append(
                f"<tr><td style='color:{color_of(a.controller)}'><b>"
                f"{html.escape(a.controller)}</b></td><td>{html.escape(label)}</td>"
                f"<td>{_fmt(m['phase_margin_deg'], '.1f')}</td>"
                f"<td>{_fmt(m['gain_margin'], '.2f')}</td>"
                f"<td>{_fmt(m['delay_margin_samples'] if m['stable'] else None, '.2f')}</td>"
                f"<td>{_fmt(m['crossover_hz'], '.1f')}</td>"
                f"<td>{m['spectral_radius']:.4f}</td>"
                f"<td>{'yes' if m['stable'] else '<b>NO</b>'}</td></tr>")
    rows.append("</table></div>")
    return "\n".join(rows)


def analysis_section(analyses: Sequence[LoopAnalysis], *, heading: str = "Loop analysis",
                     level: int = 2, variants: bool | None = None,
                     prefix: str = "analysis-",
                     figures: Sequence[str] = FIGURES) -> tuple[str, dict[str, bytes]]:
    """The loop analysis of one or more controllers as an HTML section for a report.

    Parameters
    ----------
    analyses : sequence of LoopAnalysis
        One per controller (:func:`loop_analysis`); ``ff`` has none, leave it out.
    heading : str, default "Loop analysis"
        The section's heading; empty: none (the caller gives it, e.g. a
        :class:`~piezodob.report.html.ReportSection`).
    level : int, default 2
        The heading's level (``<h2>``; the figures' titles one below).
    variants : bool, optional
        As :func:`analysis_figures` (default: the corners with one analysis only).
    prefix : str, default "analysis-"
        Of the figures' file names in the returned dict.
    figures : sequence of str, default FIGURES
        Which figures (:func:`analysis_figures`).

    Returns
    -------
    html : str
        The section: heading, a short explanation, the margins table (nominal, worst
        corner, the delayed loop, worst of all, per controller), the figures embedded
        as base64 PNG.
    figures : dict of str to bytes
        ``<prefix><figure>.png`` -> PNG bytes, for writing beside the report.
    """
    level = int(level)
    if not 1 <= level <= 5:
        raise ParameterError(f"level must be 1 to 5 (an HTML heading), got {level!r}")
    figs = {f"{prefix}{name}.png": _png(fig)
            for name, fig in analysis_figures(analyses, variants=variants,
                                              figures=figures).items()}
    a0 = analyses[0].nominal
    parts = [f"<h{level}>{html.escape(heading)}</h{level}>"] if heading else []
    parts += ["<p>Each controller linearised from its compiled kernel about rest (linear "
             "hysteresis model, no clamping or switching beyond the boundary layer) on the "
             f"ZOH actuator m = {a0.m:g} kg, c = {a0.c:g} N s/m, k = {a0.k:g} N/m at "
             f"Ts = {a0.Ts * 1e3:g} ms; the loop L = -C G z<sup>-d</sup> is broken at the "
             "plant input. Margins at the nominal plant, over the 8 corners ±20 % m, c, k "
             "and with one sample of delay the controller is not told. The delay margin is "
             "the extra delay that destabilises the loop (below 1 sample, one unannounced "
             "sample does; an unstable loop has none: –).</p>",
             _margins_table(analyses)]
    h = min(level + 1, 6)
    for name, png in figs.items():
        b64 = base64.b64encode(png).decode("ascii")
        title = name[len(prefix):-4]
        parts.append(f"<h{h}>{html.escape(title)}</h{h}><img alt='{html.escape(title)}' "
                     f"src='data:image/png;base64,{b64}'>")
    return "\n".join(parts), figs


def write_analysis_report(analysis: LoopAnalysis, out_dir: str | Path,
                          command: str) -> dict[str, Path]:
    """Write ``report.html``, ``margins.json`` and the figures' PNGs into ``out_dir`` as
    one output set (:func:`piezodob._io.output_set`: locked, staged, ``manifest.json``
    last).

    Parameters
    ----------
    analysis : LoopAnalysis
    out_dir : path-like
    command : str
        The command line, printed in the report.

    Returns
    -------
    dict of str to pathlib.Path
        File name -> its path in ``out_dir``.
    """
    section, figs = analysis_section([analysis], heading="Margins", prefix="")
    text = json.dumps(analysis.to_dict(), indent=2) + "\n"
    a = analysis
    page = "\n".join([
        "<!DOCTYPE html><html><head><meta charset='utf-8'>",
        f"<title>piezodob analyze: {html.escape(a.controller)} on "
        f"{html.escape(a.scenario)}</title>",
        PAGE_STYLE,
        "</head><body>",
        f"<h1>Loop analysis: {html.escape(a.controller)} on {html.escape(a.scenario)}</h1>",
        f"<p><code>{html.escape(command)}</code></p>",
        "<p>gains: " + html.escape(", ".join(f"{k} = {v:g}" for k, v in a.gains.items())
                                   or "defaults") + "</p>",
        section, "</body></html>"])
    names = ["report.html", "margins.json", *figs]
    with output_set(out_dir, {"command": command, "controller": a.controller,
                              "scenario": a.scenario}) as stage:
        write_output(stage / "report.html", page)
        write_output(stage / "margins.json", text)
        for name, png in figs.items():
            write_output(stage / name, png)
    return {n: Path(out_dir) / n for n in names}
