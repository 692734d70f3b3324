"""The self-contained HTML report (figures embedded as base64 PNG)."""

from __future__ import annotations

import base64
import html
import math
from typing import Any

__all__ = ["budget_table", "faults_table", "markdown_table", "render_report", "table_html",
           "tuned_table"]


def _fmt(v: Any) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"
    return str(v)


def markdown_table(metrics: dict[str, Any]) -> str:
    """A short Markdown results table (RMS error in µm per scenario and controller)."""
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
        lines.append(f"| {s} | " + " | ".join(
            _fmt(row.get(c, {}).get("rms_error_um")) for c in ctrls) + " |")
        first: dict[str, Any] = next(iter(row.values()), {})
        for w in first.get("windows", {}):
            lines.append(f"| {s} / {w} | " + " | ".join(
                _fmt(row.get(c, {}).get("windows", {}).get(w, {}).get("rms_error_um"))
                for c in ctrls) + " |")
    motion = _motion_table(metrics, scen)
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


def _motion_table(metrics: dict[str, Any], scen: list[str]) -> list[str]:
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
            cells = []
            for c in ctrls:
                v = row[c].get(group, {}).get(key)
                ok = isinstance(v, int | float) and math.isfinite(v)
                cells.append(_fmt(float(v) * scale) if ok else "–")
            out.append(f"| {label} | " + " | ".join(cells) + " |")
    return out


def budget_table(rows: list[dict[str, Any]]) -> str:
    """Markdown table of an error budget (see ``experiments.budget``)."""
    wins = list(rows[0]["windows"]) if rows else []
    head = "| cause removed | how | RMS [µm] | change | " + " | ".join(
        f"{w} [µm] | change" for w in wins) + " |"
    lines = [head, "|---|---|---|---|" + "---|---|" * len(wins)]
    for r in rows:
        cells = [r["cause"], r["how"], _fmt(r["rms_error_um"]), f"{r['change_pct']:+.0f} %"]
        for w in wins:
            cells += [_fmt(r["windows"][w]), f"{r['windows_change_pct'][w]:+.0f} %"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def faults_table(faults: dict[str, Any]) -> str:
    """Markdown table of the fault-injection runs."""
    lines = ["| scenario | controller | injected | detected | v finite, in limits | "
             "recovery [s] | max error after [µm] |", "|---|---|---|---|---|---|---|"]
    for scen, ctrls in faults.items():
        for c, m in ctrls.items():
            inj = ", ".join(f"{k} {v}" for k, v in m["injected"].items() if v) or "–"
            det = ", ".join(f"{k} {v}" for k, v in m["counts"].items() if v) or "–"
            ok = "yes" if m["v_finite"] and m["v_within_limits"] else "NO"
            lines.append(f"| {scen} | {c} | {inj} | {det} | {ok} | {_fmt(m['recovery_s'])} |"
                         f" {_fmt(m['max_error_um_after'])} |")
    return "\n".join(lines)


def tuned_table(metrics: dict[str, Any]) -> str:
    """Markdown table of the default and the tuned gains' RMS errors [µm] side by side
    (``metrics["tuned"]``, written by ``piezodob reproduce``): ``default → tuned`` per
    scenario (and window) and controller; one row saying so when no controller ships
    tuned gains (their tables are empty: the defaults)."""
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

        def cell(c: str, w: str | None, d_row: Any = d_row, t_row: Any = t_row) -> str:
            if c not in t_row:
                return "–"
            d, t = d_row.get(c, {}), t_row[c]
            if w is not None:
                d, t = d.get("windows", {}).get(w, {}), t.get("windows", {}).get(w, {})
            return f"{_fmt(d.get('rms_error_um'))} → {_fmt(t.get('rms_error_um'))}"

        lines.append(f"| {name} | " + " | ".join(cell(c, None) for c in ctrls) + " |")
        first: dict[str, Any] = next(iter(t_row.values()), {})
        for w in first.get("windows", {}):
            lines.append(f"| {name} / {w} | " + " | ".join(cell(c, w) for c in ctrls) + " |")
    return "\n".join(lines)


def table_html(md: str) -> str:
    out = []
    for block in md.split("\n\n"):
        rows = [r for r in block.splitlines() if r.strip() and not set(r) <= set("|-")]
        if not rows:
            continue
        out.append("<table>")
        for i, r in enumerate(rows):
            cells = [html.escape(c.strip()) for c in r.strip("|").split("|")]
            tag = "th" if i == 0 else "td"
            out.append("<tr>" + "".join(f"<{tag}>{c}</{tag}>" for c in cells) + "</tr>")
        out.append("</table>")
    return "\n".join(out)


def render_report(metrics: dict[str, Any], figures: dict[str, bytes],
                  sections: list[tuple[str, str]]) -> str:
    """HTML text: title, the results tables, extra ``(heading, markdown-table)``
    sections, then every figure (PNG bytes) embedded.

    Parameters
    ----------
    metrics : dict
        The contents of ``metrics.json``.
    figures : dict
        Title -> PNG bytes.
    sections : list of (str, str)
        Extra ``(heading, markdown table)`` sections."""
    parts = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'>",
        "<title>piezodob reproduction report</title>",
        "<style>body{font-family:sans-serif;max-width:1100px;margin:auto;padding:1em}"
        "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;"
        "padding:3px 8px;text-align:right}th{background:#eee}img{max-width:100%}</style>",
        "</head><body>",
        "<h1>piezodob: reproduction of the paper's experiments</h1>",
        f"<p>piezodob {html.escape(str(metrics.get('piezodob_version', 'unknown')))}"
        f" (metrics schema {html.escape(str(metrics.get('version')))})"
        f"{', quick mode: shortened runs' if metrics.get('quick') else ''}. "
        "Errors are of the true position; whole-run figures skip the first 0.5 s, "
        "windows skip 0.5 s after each switch.</p>",
        "<h2>Results</h2>", table_html(markdown_table(metrics)),
    ]
    for heading, md in sections:
        parts += [f"<h2>{html.escape(heading)}</h2>", table_html(md)]
    parts.append("<h2>Figures</h2>")
    for name, png in figures.items():
        b64 = base64.b64encode(png).decode("ascii")
        parts.append(f"<h3>{html.escape(name)}</h3><img alt='{html.escape(name)}' "
                     f"src='data:image/png;base64,{b64}'>")
    parts.append("</body></html>")
    return "\n".join(parts)
