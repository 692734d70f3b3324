"""The self-contained HTML report (figures embedded as base64 PNG).

The Markdown tables mark the best value of a row (``**value**``) when asked
(``mark_best=True``): :func:`table_html` turns a marked cell into
``<td class='best'>``.  Every table of a page sits in a horizontally scrolling
wrapper, so a table wider than the window scrolls instead of being cut.
"""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import piezodob
from piezodob.errors import ParameterError

__all__ = ["PAGE_STYLE", "ReportSection", "budget_table", "faults_table", "figure_html",
           "markdown_table", "render_report", "table_html", "tuned_table"]

#: the CSS of every piezodob HTML page (tables scroll in their wrapper; best cells bold)
PAGE_STYLE = (
    "<style>body{font-family:sans-serif;max-width:1100px;margin:auto;padding:1em;"
    "line-height:1.4}.table-wrap{overflow-x:auto;max-width:100%;margin:1em 0}"
    "table{border-collapse:collapse}td,th{border:1px solid #bbb;padding:3px 8px;"
    "text-align:right;white-space:nowrap}th{background:#eee}td.best{background:#e6f4ea;"
    "font-weight:bold}td:first-child,th:first-child{text-align:left}"
    "img{max-width:100%;height:auto}pre{overflow-x:auto;white-space:pre}"
    "code.cmd{white-space:nowrap}.claim{border-left:4px solid #bbb;padding:0.1em 0.8em;"
    "margin:0.6em 0}.claim p{margin:0.25em 0}.claim code{font-size:85%;"
    "overflow-wrap:anywhere}.claim.holds{border-color:#2ca02c}.claim.fails{border-color:#d62728}"
    ".claim.unknown{border-color:#bcbd22}.verdict{font-weight:bold}"
    ".holds .verdict{color:#1b7a1b}.fails .verdict{color:#b22222}"
    ".unknown .verdict{color:#7a7a00}</style>")


def _mark(values: Sequence[Any], cells: list[str]) -> list[str]:
    """``cells`` with the smallest finite numeric of ``values`` (each tie too) marked
    ``**cell**``; unchanged when fewer than two values are numbers."""
    nums = [float(v) if isinstance(v, int | float) and not isinstance(v, bool)
            and math.isfinite(v) else None for v in values]
    ok = [v for v in nums if v is not None]
    if len(ok) < 2:
        return cells
    lo = min(ok)
    return [f"**{c}**" if v is not None and v == lo else c
            for v, c in zip(nums, cells, strict=True)]


def _fmt(v: Any) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"
    return str(v)


def markdown_table(metrics: dict[str, Any], *, mark_best: bool = False) -> str:
    """A short Markdown results table (RMS error in µm per scenario and controller).

    Parameters
    ----------
    metrics : dict
        ``metrics.json``'s contents (its ``scenarios``).
    mark_best : bool, default False
        Mark each row's lowest error (and the motion tables' lowest value per row)
        ``**value**``."""
    scen = [s for s, m in metrics["scenarios"].items() if "controllers" in m]
    ctrls: list[str] = []
    for s in scen:
        for c in metrics["scenarios"][s]["controllers"]:
            if c not in ctrls:
                ctrls.append(c)
    lines = ["| RMS error [µm] | " + " | ".join(ctrls) + " |",
             "|---|" + "---|" * len(ctrls)]
    for s in scen:
        row: dict[str, Any] = metrics["scenarios"][s]["controllers"]
        vals = [row.get(c, {}).get("rms_error_um") for c in ctrls]
        cells = [_fmt(v) for v in vals]
        lines.append(f"| {s} | " + " | ".join(_mark(vals, cells) if mark_best else cells)
                     + " |")
        first: dict[str, Any] = next(iter(row.values()), {})
        for w in first.get("windows", {}):
            vals = [row.get(c, {}).get("windows", {}).get(w, {}).get("rms_error_um")
                    for c in ctrls]
            cells = [_fmt(v) for v in vals]
            lines.append(f"| {s} / {w} | " + " | ".join(
                _mark(vals, cells) if mark_best else cells) + " |")
    motion = _motion_table(metrics, scen, mark_best)
    if motion:
        lines += ["", *motion]
    ident = metrics["scenarios"].get("identification")
    if ident:
        lines.append("")
        lines.append("| identification | fit RMS % | validation RMS % | hysteresis open loop %"
                     " | compensated % |")
        lines.append("|---|---|---|---|---|")
        lines.append(f"| PI model | {_fmt(ident['fit_rms_pct'])} | "
                     f"{_fmt(ident['validation_rms_pct'])} | "
                     f"{_fmt(ident['hysteresis_pct_open_loop'])} | "
                     f"{_fmt(ident['hysteresis_pct_compensated'])} |")
    return "\n".join(lines)


#: the rows of the motion table: (group in the metrics, key, row label, scale)
_MOTION_ROWS = (
    ("lines", "rms_error_um", "usable part of the lines: RMS [µm]", 1.0),
    ("lines", "max_error_um", "usable part of the lines: worst max [µm]", 1.0),
    ("steps", "settling_time_abs_s", "slowest settling into ±10 nm [ms]", 1e3),
    ("steps", "settling_time_rel_s", "slowest settling into ±1 % [ms]", 1e3),
    ("steps", "overshoot_um", "largest overshoot [µm]", 1.0),
    ("steps", "settled_rms_error_abs_um", "RMS once within ±10 nm [µm]", 1.0),
)


def _motion_table(metrics: dict[str, Any], scen: list[str],
                  mark_best: bool = False) -> list[str]:
    """Markdown lines of the line-scan and step metrics of the scenarios that have them
    (``–``: not settled, or nothing to measure)."""
    out: list[str] = []
    for s in scen:
        row: dict[str, Any] = metrics["scenarios"][s]["controllers"]
        groups = {g for m in row.values() for g in ("lines", "steps") if g in m}
        if not groups:
            continue
        ctrls = list(row)
        out += [f"| {s} | " + " | ".join(ctrls) + " |", "|---|" + "---|" * len(ctrls)]
        for group, key, label, scale in _MOTION_ROWS:
            if group not in groups:
                continue
            cells, vals = [], []
            for c in ctrls:
                v = row[c].get(group, {}).get(key)
                ok = isinstance(v, int | float) and math.isfinite(v)
                cells.append(_fmt(float(v) * scale) if ok else "–")
                vals.append(float(v) if ok else None)
            if mark_best:
                cells = _mark(vals, cells)
            out.append(f"| {label} | " + " | ".join(cells) + " |")
    return out


def budget_table(rows: list[dict[str, Any]], *, mark_best: bool = False) -> str:
    """Markdown table of an error budget (see ``experiments.budget``); with
    ``mark_best``, each error column's lowest value (the cause whose removal helps
    most) is marked ``**value**``: a row of a budget is one variant, so its best is
    down the column."""
    wins = list(rows[0]["windows"]) if rows else []
    head = "| cause removed | how | RMS [µm] | change | " + " | ".join(
        f"{w} [µm] | change" for w in wins) + " |"
    lines = [head, "|---|---|---|---|" + "---|---|" * len(wins)]
    cols = [[r["rms_error_um"] for r in rows]] + [[r["windows"][w] for r in rows]
                                                  for w in wins]
    marked = [_mark(c, [_fmt(v) for v in c]) if mark_best else [_fmt(v) for v in c]
              for c in cols]
    for i, r in enumerate(rows):
        cells = [r["cause"], r["how"], marked[0][i], f"{r['change_pct']:+.0f} %"]
        for j, w in enumerate(wins):
            cells += [marked[j + 1][i], f"{r['windows_change_pct'][w]:+.0f} %"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def faults_table(faults: dict[str, Any], *, mark_best: bool = False) -> str:
    """Markdown table of the fault-injection runs; with ``mark_best``, the shortest
    recovery and the smallest error after the fault of each scenario's controllers
    are marked ``**value**`` (one row per controller: the comparison is down a
    scenario's rows)."""
    lines = ["| scenario | controller | injected | detected | v finite, in limits | "
             "recovery [s] | max error after [µm] |", "|---|---|---|---|---|---|---|"]
    for scen, ctrls in faults.items():
        ms = list(ctrls.values())
        rec = [_fmt(m["recovery_s"]) for m in ms]
        err = [_fmt(m["max_error_um_after"]) for m in ms]
        if mark_best:
            rec = _mark([m["recovery_s"] for m in ms], rec)
            err = _mark([m["max_error_um_after"] for m in ms], err)
        for i, (c, m) in enumerate(ctrls.items()):
            inj = ", ".join(f"{k} {v}" for k, v in m["injected"].items() if v) or "–"
            det = ", ".join(f"{k} {v}" for k, v in m["counts"].items() if v) or "–"
            ok = "yes" if m["v_finite"] and m["v_within_limits"] else "NO"
            lines.append(f"| {scen} | {c} | {inj} | {det} | {ok} | {rec[i]} | {err[i]} |")
    return "\n".join(lines)


def tuned_table(metrics: dict[str, Any], *, mark_best: bool = False) -> str:
    """Markdown table of the default and the tuned gains' RMS errors [µm] side by side
    (``metrics["tuned"]``, written by ``piezodob reproduce``): ``default → tuned`` per
    scenario (and window) and controller; one row saying so when no controller ships
    tuned gains (their tables are empty: the defaults).  With ``mark_best``, the cell
    of each row whose tuned error is lowest is marked ``**cell**``."""
    tuned = metrics.get("tuned", {}).get("scenarios", {})
    if not tuned:
        return ("| tuned gains | none shipped: each controller's tuned candidate lost to "
                "its defaults on some built-in scenario (see tuned.toml's header), so "
                "--gains tuned runs the defaults |\n|---|---|")
    ctrls: list[str] = []
    for s in tuned.values():
        for c in s["controllers"]:
            if c not in ctrls:
                ctrls.append(c)
    lines = ["| default → tuned [µm] | " + " | ".join(ctrls) + " |",
             "|---|" + "---|" * len(ctrls)]
    for name, s in tuned.items():
        d_row = metrics["scenarios"].get(name, {}).get("controllers", {})
        t_row: dict[str, Any] = s["controllers"]

        def cell(c: str, w: str | None, d_row: Any = d_row,
                 t_row: Any = t_row) -> tuple[str, Any]:
            if c not in t_row:
                return "–", None
            d, t = d_row.get(c, {}), t_row[c]
            if w is not None:
                d, t = d.get("windows", {}).get(w, {}), t.get("windows", {}).get(w, {})
            return (f"{_fmt(d.get('rms_error_um'))} → {_fmt(t.get('rms_error_um'))}",
                    t.get("rms_error_um"))

        def row_of(w: str | None) -> str:
            got = [cell(c, w) for c in ctrls]
            cells = [g[0] for g in got]
            if mark_best:
                cells = _mark([g[1] for g in got], cells)
            return " | ".join(cells)

        lines.append(f"| {name} | " + row_of(None) + " |")
        first: dict[str, Any] = next(iter(t_row.values()), {})
        for w in first.get("windows", {}):
            lines.append(f"| {name} / {w} | " + row_of(w) + " |")
    return "\n".join(lines)


def table_html(md: str) -> str:
    """HTML of the Markdown tables in ``md`` (blank-line separated), each in a
    scrolling wrapper; a cell marked ``**value**`` becomes ``<td class='best'>``."""
    out = []
    for block in md.split("\n\n"):
        rows = [r for r in block.splitlines() if r.strip() and not set(r) <= set("|-")]
        if not rows:
            continue
        out.append("<div class='table-wrap'><table>")
        for i, r in enumerate(rows):
            tag = "th" if i == 0 else "td"
            cells = []
            for c in r.strip().strip("|").split("|"):
                c = c.strip()
                best = len(c) > 4 and c.startswith("**") and c.endswith("**")
                text = html.escape(c[2:-2] if best else c)
                cls = " class='best' title='best of the row'" if best and tag == "td" else ""
                cells.append(f"<{tag}{cls}>{text}</{tag}>")
            out.append("<tr>" + "".join(cells) + "</tr>")
        out.append("</table></div>")
    return "\n".join(out)


def figure_html(name: str, png: bytes) -> str:
    """A figure's ``<h3>`` heading and its PNG embedded as a data URL."""
    b64 = base64.b64encode(png).decode("ascii")
    return (f"<h3>{html.escape(name)}</h3><img alt='{html.escape(name)}' "
            f"src='data:image/png;base64,{b64}'>")


@dataclass(frozen=True)
class ReportSection:
    """An extra section of ``report.html`` (e.g. the loop analysis).

    Parameters
    ----------
    heading : str
        Its ``<h2>`` heading (plain text, escaped).
    html : str
        Its body, HTML as is (the caller escapes what it quotes).
    figures : mapping of str to bytes, optional
        Title -> PNG bytes, embedded after the body, in order.
    """

    heading: str
    html: str
    figures: Mapping[str, bytes] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.heading, str) or not self.heading.strip():
            raise ParameterError(f"ReportSection: heading must be a non-empty string, got "
                                 f"{self.heading!r}")
        if not isinstance(self.html, str):
            raise ParameterError(f"ReportSection {self.heading!r}: html must be a string, "
                                 f"got {type(self.html).__name__}")
        for k, v in self.figures.items():
            if not isinstance(k, str) or not isinstance(v, bytes | bytearray):
                raise ParameterError(f"ReportSection {self.heading!r}: figures must map "
                                     f"titles to PNG bytes, got {k!r}: {type(v).__name__}")

    def render(self) -> str:
        """The section's HTML: heading, body, figures."""
        return "\n".join([f"<h2>{html.escape(self.heading)}</h2>", self.html,
                          *(figure_html(n, bytes(p)) for n, p in self.figures.items())])


def render_report(metrics: dict[str, Any], figures: dict[str, bytes],
                  sections: list[tuple[str, str]], *, narrative: str = "",
                  extra: Sequence[ReportSection] = ()) -> str:
    """HTML text of ``report.html``: title, the package version, the narrative (what
    the paper claims and whether this run bears it out), the results tables with each
    row's best marked, the ``(heading, markdown-table)`` sections, every figure (PNG
    bytes) embedded, then the ``extra`` sections.

    Parameters
    ----------
    metrics : dict
        The contents of ``metrics.json``.
    figures : dict
        Title -> PNG bytes.
    sections : list of (str, str)
        Extra ``(heading, markdown table)`` sections (their best cells marked as given).
    narrative : str, optional
        HTML of the claims section (:func:`piezodob.report.narrative.narrative_html`).
    extra : sequence of ReportSection, optional
        Sections appended after the figures, each with its own HTML and figures: the
        way to add e.g. the loop analysis::

            render_report(metrics, figs, sections,
                          extra=[ReportSection("Loop analysis", body, {"Bode": png})])
    """
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        "<meta name='viewport' content='width=device-width, initial-scale=1'>",
        "<title>piezodob reproduction report</title>", PAGE_STYLE,
        "</head><body>",
        "<h1>piezodob: reproduction of the paper's experiments</h1>",
        f"<p>piezodob {html.escape(piezodob.__version__)}"
        f" (metrics schema {html.escape(str(metrics.get('version')))})"
        f"{', quick mode: shortened runs' if metrics.get('quick') else ''}. "
        "Errors are of the true position; whole-run figures skip the first 0.5 s, "
        "windows skip 0.5 s after each switch. The best value is marked (bold, on green): "
        "of each row of controllers; in an error budget, of each error column (the "
        "cause whose removal helps most); in the fault table, of each scenario's "
        "controllers.</p>",
    ]
    if narrative:
        parts.append(narrative)
    parts += ["<h2>Results</h2>", table_html(markdown_table(metrics, mark_best=True))]
    for heading, md in sections:
        parts += [f"<h2>{html.escape(heading)}</h2>", table_html(md)]
    parts.append("<h2>Figures</h2>")
    for name, png in figures.items():
        parts.append(figure_html(name, png))
    for sec in extra:
        if not isinstance(sec, ReportSection):
            raise ParameterError(f"render_report: extra sections must be ReportSection, "
                                 f"got {type(sec).__name__}")
        parts.append(sec.render())
    parts.append("</body></html>")
    return "\n".join(parts)
