"""The reports' content: best-of-row marks, the palette, the version, units, the claims,
the Monte Carlo scatter and constant columns, labels inside every figure's canvas."""

from __future__ import annotations

import copy
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from matplotlib.colors import to_hex

import piezodob
from piezodob.errors import ParameterError
from piezodob.report.figures import (
    comparison_figure,
    monitor_figure,
    overlay_figure,
    standard_figures,
    tracking_figure,
)
from piezodob.report.html import ReportSection, markdown_table, render_report, table_html
from piezodob.report.montecarlo import (
    histogram_figure,
    scatter_figure,
    write_montecarlo_report,
)
from piezodob.report.narrative import claims, narrative_html
from piezodob.report.palette import color_of


def _c(rms: float, **windows: float) -> dict[str, Any]:
    return {"rms_error_um": rms,
            "windows": {w: {"rms_error_um": v} for w, v in windows.items()}}


#: a hand-built metrics.json, numbers chosen so every claim's verdict is known
METRICS: dict[str, Any] = {
    "version": 1, "piezodob_version": "0.0.0-not-this", "quick": False, "scenarios": {
        "identification": {"fit_rms_pct": 0.6, "validation_rms_pct": 0.9,
                           "hysteresis_pct_open_loop": 14.0,
                           "hysteresis_pct_compensated": 1.0},
        "sine": {"controllers": {"ff": _c(11.0), "pid-ff": _c(0.05), "smc": _c(0.2),
                                 "mdob-smc": _c(0.18), "mdob-smc1": _c(0.004)}},
        "multisine": {"controllers": {"ff": _c(14.0), "mdob-smc": _c(0.6)}},
        "force-dob-late": {"controllers": {
            "smc": _c(4.0, force_no_dob=4.8, force_dob=4.7),
            "mdob-smc": _c(10.0, force_no_dob=18.0, force_dob=0.15)}},
        "force-dob-on": {"controllers": {
            "smc": _c(2.8, before_force=0.2, during_force=4.8),
            "mdob-smc": _c(0.4, before_force=0.18, during_force=0.15)}},
    },
    "error_budget": {"controller": "mdob-smc", "scenarios": {"sine": [
        {"cause": "baseline", "how": "default", "rms_error_um": 0.18, "change_pct": 0.0},
        {"cause": "sensor noise and quantization", "how": "ideal", "rms_error_um": 0.178,
         "change_pct": -1.0},
        {"cause": "hysteresis-model residual", "how": "truth = model",
         "rms_error_um": 0.05, "change_pct": -73.0},
        {"cause": "observer bandwidth", "how": "L = 100 (5x)", "rms_error_um": 0.06,
         "change_pct": -66.0},
        {"cause": "sampling and hold, ideal sensor", "how": "Ts = 0.1 ms",
         "rms_error_um": 0.179, "change_pct": 0.0}]}},
}


# ---- tables ------------------------------------------------------------------------------
def test_best_of_each_row_is_marked() -> None:
    md = markdown_table(METRICS, mark_best=True)
    rows = {r.split("|")[1].strip(): [c.strip() for c in r.strip("|").split("|")[1:]]
            for r in md.splitlines() if r.startswith("| ") and "RMS error" not in r}
    # the controllers' order is the first scenario's: ff, pid-ff, smc, mdob-smc, mdob-smc1
    assert rows["sine"] == ["11", "0.05", "0.2", "0.18", "**0.004**"]
    # a row lists only its own controllers; '–' cells are never marked
    assert rows["multisine"][3] == "**0.6**" and rows["multisine"][1] == "–"
    assert rows["force-dob-late / force_dob"][3] == "**0.15**"
    assert rows["force-dob-on / before_force"][3] == "**0.18**"
    assert "**" not in markdown_table(METRICS)  # the printed table is unmarked
    html = table_html(md)
    # one mark in each of the 8 rows of controllers (the identification table has none)
    assert sum("**" in "".join(v) for v in rows.values()) == 8
    assert html.count("class='best'") == 8 and "**" not in html
    assert "<div class='table-wrap'><table>" in html


def test_ties_are_all_marked_and_a_lone_value_is_not() -> None:
    m = {"scenarios": {"s": {"controllers": {"a": _c(1.0), "b": _c(1.0), "c": _c(2.0)}},
                       "t": {"controllers": {"a": _c(3.0)}}}}
    lines = markdown_table(m, mark_best=True).splitlines()
    assert lines[2] == "| s | **1** | **1** | 2 |"
    assert lines[3] == "| t | 3 | – | – |"


# ---- the page ----------------------------------------------------------------------------
def test_header_prints_the_package_version_and_extra_sections_are_appended() -> None:
    extra = ReportSection("Loop analysis", "<p id='la'>body</p>", {"Bode": b"\x89PNG"})
    text = render_report(METRICS, {}, [], narrative=narrative_html(METRICS), extra=[extra])
    assert f"<p>piezodob {piezodob.__version__} (metrics schema 1)" in text
    assert "0.0.0-not-this" not in text
    assert text.index("<h2>Loop analysis</h2>") > text.index("<h2>Figures</h2>")
    assert "<p id='la'>body</p>" in text and "alt='Bode'" in text
    with pytest.raises(ParameterError, match="heading"):
        ReportSection("", "x")
    with pytest.raises(ParameterError, match="PNG bytes"):
        ReportSection("h", "x", {"fig": "not bytes"})  # type: ignore[dict-item]


def test_claims_are_judged_on_the_run_and_a_contradicted_one_says_so() -> None:
    verdicts = {c.topic: c.holds for c in claims(METRICS)}
    assert all(v is True for v in verdicts.values()), verdicts
    # the observer's effect in force-dob-late: 18 / 0.15 = 120x >= 10x; make it 2x
    worse = copy.deepcopy(METRICS)
    worse["scenarios"]["force-dob-late"]["controllers"]["mdob-smc"]["windows"][
        "force_dob"]["rms_error_um"] = 9.0
    got = {c.topic: c for c in claims(worse)}
    c = got["Observer switched on (Fig. 12)"]
    assert c.holds is False and "18 µm without the observer, 9 µm with it (2x)" in c.evidence
    assert "scenarios.force-dob-late.controllers.mdob-smc.windows.force_dob.rms_error_um" \
        in c.metrics
    assert "does NOT hold in this run" in narrative_html(worse)
    # a metric the run lacks: not measured, not a verdict
    del worse["scenarios"]["multisine"]
    assert got["Observer switched on (Fig. 12)"].holds is False
    assert {c.topic: c.holds for c in claims(worse)}[
        "The error grows with the reference speed"] is None


# ---- figures -----------------------------------------------------------------------------
def _run(n: int, seed: int, scale: float) -> SimpleNamespace:
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 1e-3
    ref = 150e-6 + 120e-6 * np.sin(3 * t)
    err = scale * rng.standard_normal(n)
    return SimpleNamespace(t=t, reference=ref, x=ref - err, error=err,
                           v=60 + 40 * np.sin(3 * t), signals={})


def _outcome() -> SimpleNamespace:
    scales = {"ff": 1e-5, "smc": 3e-7, "mdob-smc": 2e-7, "adrc1-ff": 5e-9, "mdob-smc1": 4e-9}
    return SimpleNamespace(results={c: _run(3000, i, s)
                                    for i, (c, s) in enumerate(scales.items())})


def _inside(fig: Any) -> list[str]:
    """The axes of ``fig`` whose drawn extent (labels, tick labels, title, legend:
    ``Axes.get_tightbbox``) and the figure texts that reach outside its canvas."""
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    w, h = fig.canvas.get_width_height()
    bad = []
    items = [(a.get_ylabel() or a.get_title() or "axes", a.get_tightbbox(r)) for a in fig.axes]
    items += [(t.get_text(), t.get_window_extent(r)) for t in fig.texts if t.get_text()]
    for name, b in items:
        if b is not None and (b.x0 < -1 or b.y0 < -1 or b.x1 > w + 1 or b.y1 > h + 1):
            bad.append(name)
    return bad


def test_every_controller_keeps_its_palette_colour() -> None:
    oc = _outcome()
    fig = tracking_figure(oc, "t", ["ff", "smc", "mdob-smc"], best=["mdob-smc1", "adrc1-ff"])
    for ax in fig.axes:
        for line in ax.get_lines():
            if line.get_label() in oc.results:
                assert to_hex(line.get_color()) == color_of(line.get_label())
    metrics = {"s": {"controllers": {c: {"rms_error_um": 1.0} for c in oc.results}}}
    ax = comparison_figure(metrics).axes[0]
    for cont in ax.containers:
        assert to_hex(cont.patches[0].get_facecolor()) == color_of(cont.get_label())
    # the legend is beside the axes, over no bar
    leg = ax.get_legend().get_window_extent()
    assert leg.x0 >= ax.get_window_extent().x1


def test_best_controllers_get_their_own_nm_panel() -> None:
    fig = tracking_figure(_outcome(), "t", ["ff"], best=["mdob-smc1", "adrc1-ff"])
    labels = [a.get_ylabel() for a in fig.axes]
    assert labels[:2] == ["position [µm]", "error [µm]"]
    assert labels[2:] == ["mdob-smc1\nerror [nm]", "adrc1-ff\nerror [nm]"]
    # at its own scale: 1.5 x the 99.5th percentile of |e| (a 4 nm Gaussian: ~ 2.8 sigma)
    lo, hi = fig.axes[2].get_ylim()
    assert 1.5 * 2.5 * 4 < hi < 1.5 * 3.1 * 4 and lo == -hi


def test_labels_stay_inside_the_canvas_of_every_figure() -> None:
    oc = _outcome()
    t = np.linspace(0, 2, 400)
    # a stage at rest: long tick labels (150.1234), which fixed margins cut off
    figs = [monitor_figure(t, 150.123 + 0.001 * np.sin(t), 100 * np.cos(t)),
            tracking_figure(oc, "t", ["ff", "smc"], True, [0.5], best=["mdob-smc1"]),
            comparison_figure({"s": {"controllers": {c: {"rms_error_um": 1.0}
                                                     for c in oc.results}}}),
            overlay_figure(oc.results["smc"], oc.results["mdob-smc"], "o", "smc"),
            *standard_figures(oc, "sine").values()]
    for fig in figs:
        assert _inside(fig) == []


# ---- Monte Carlo -------------------------------------------------------------------------
def _mc_columns(n: int = 40) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(1)
    m = rng.uniform(0.8, 1.2, n)
    delay = rng.uniform(size=n) < 0.5
    rms = 5e-9 * (1 + delay * rng.uniform(10, 1000, n))  # a heavy tail from the delay
    return {"sample": np.arange(n), "m": m, "c": rng.uniform(0.8, 1.2, n),
            "k": np.ones(n), "hysteresis": np.ones(n), "creep": np.ones(n),
            "noise": np.ones(n), "delay": delay, "rms_error_m": rms,
            "max_error_m": 3 * rms, "rms_voltage_rate_v_per_s": rng.uniform(90, 110, n),
            "saturated_ticks": np.zeros(n, np.int64), "diverged": np.zeros(n, bool)}


def test_montecarlo_scatter_and_constant_columns(tmp_path: Path) -> None:
    cols = _mc_columns()
    scat = scatter_figure(cols)
    assert scat is not None
    xl = {a.get_xlabel() for a in scat.axes} - {""}
    assert xl == {"m scale", "c scale", "unannounced delay [samples]"}  # what varies
    yl = {a.get_ylabel() for a in scat.axes} - {""}
    assert yl == {"RMS error [µm]", "max error [µm]", "RMS voltage rate [V/s]"}
    assert scat.axes[0].get_yscale() == "log"  # the heavy-tailed error
    hist = histogram_figure(cols)
    assert hist is not None and len(hist.axes) == 3  # saturated ticks: not one bar
    assert hist.axes[0].get_xscale() == "log" and hist.axes[2].get_xscale() == "linear"
    summary = {"scenario": "sine", "controller": "mdob-smc1", "n": 40, "completed": 40,
               "spread": "default", "seed": 0, "quick": True, "diverged": 0,
               "saturated": 0, "p_diverged": 0.0, "p_saturated": 0.0,
               "metrics": {"rms_error_um": {k: 1.0 for k in
                                            ("p50", "p95", "p99", "max", "mean")}},
               "windows": {}, "worst": [{
                   "sample": 3, "diverged": False, "rms_error_um": 5.0,
                   "max_error_um": 9.0, "saturated_ticks": 0,
                   "variant": {"m": 1.1, "c": 1.0, "k": 1.0, "hysteresis": 1.0,
                               "creep": 1.0, "noise": 1.0, "delay": True},
                   "command": "piezodob simulate sine --controller mdob-smc1 --spread "
                              "default --seed 0 --sample 3 --quick --json"}]}
    text = write_montecarlo_report(tmp_path, summary, cols).read_text()
    assert "saturated ticks is 0 in every run" in text
    assert "the k scale is 1 in every run (not sampled by this spread)" in text
    assert "alt='each metric against each sampled parameter'" in text
    assert f"<pre># sample 3\n{summary['worst'][0]['command']}</pre>" in text


# ---- tune --------------------------------------------------------------------------------
def _tune_result(variants: tuple[Any, ...] = ()) -> Any:
    from piezodob.studies.tuning import TuneResult

    nominal = {"nominal": {"tracking_um": 0.005, "rms_error_um": 0.005}}
    margins = {"phase_margin_deg": 34.0, "gain_margin": 3.8, "delay_margin_samples": 1.27,
               "crossover_hz": 76.0, "stable": True,
               "spectral_radius_unannounced_delay": 0.99}
    check = {"scenarios": {"sine": {"nominal_um": 0.005, "unannounced_delay_um": 0.5,
                                    "p95_um": 7.0, "margins": margins}}}
    return TuneResult("sine", "mdob-smc1", ("eta1", "L", "gamma"), {},
                      {"eta1": 2e5, "L": 300.0, "gamma": 1e5}, 4e-9, nominal,
                      {"eta1": 1e5, "L": 200.0, "gamma": 1e4}, 5e-9, nominal, (5e-9, 4e-9),
                      {}, 20, variants=variants, check=check,
                      default_check=copy.deepcopy(check))


def test_tune_table_has_units_and_the_mode_is_named_right() -> None:
    from piezodob.report.tuning import before_after_table, check_table, mode_text
    from piezodob.studies.evaluate import Variant

    r = _tune_result()
    table = before_after_table(r)
    # the units mdob-smc1 declares in experiments/gains.py
    for row in ("| eta1 [N/m] |", "| L [1/s] |", "| gamma [N/(m s)] |"):
        assert row in table
    assert mode_text(r).startswith("nominal mode")
    assert mode_text(_tune_result((Variant(), Variant(delay=True)))).startswith(
        "robust mode: the cost is the P95 over 2 variants")
    marked = before_after_table(r, mark_best=True)
    assert "| cost [µm] | 0.005 | **0.004** |" in marked  # the smaller error
    assert "| eta1 [N/m] | 1e+05 | 2e+05 |" in marked  # a gain is no better or worse
    worse = _tune_result()
    worse.default_check["scenarios"]["sine"] = {"margins": {"phase_margin_deg": 50.0}}
    assert "| margins: phase [deg] | **50** | 34 |" in check_table(worse, mark_best=True)
    chk = check_table(r)
    assert "| check: unannounced 1-sample delay [µm] | 0.5 | 0.5 |" in chk
    assert "| margins: delay [samples] | 1.27 | 1.27 |" in chk
    assert "| margins: stable with an unannounced delay (spectral radius < 1) | yes |" in chk


# ---- simulate --plot ---------------------------------------------------------------------
def test_simulate_plot_writes_the_standard_figures(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]
                                                   ) -> None:
    from piezodob.cli import main

    out = tmp_path / "sim"
    assert main(["simulate", "sine", "--quick", "--controller", "ff", "--controller",
                 "mdob-smc1", "--plot", "--out", str(out)]) == 0
    capsys.readouterr()
    for name in ("tracking.png", "error_nm.png", "voltage.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["simulate", "identification", "--plot"]) == 2
    assert "--plot" in capsys.readouterr().err


def test_default_and_tuned_section_says_none_shipped_or_overlays() -> None:
    from piezodob.report.reproduce import _tuned_section

    none = _tuned_section({"tuned": {"scenarios": {}}, "scenarios": {}}, {}).render()
    assert "No tuned gains are shipped" in none and "<img" not in none
    assert "<table" not in none
    m = {"scenarios": {"sine": {"controllers": {"pid-ff": _c(0.05), "adrc-ff": _c(0.15)}}},
         "tuned": {"scenarios": {"sine": {"controllers": {"pid-ff": _c(0.04),
                                                          "adrc-ff": _c(0.1)}}}}}
    some = _tuned_section(m, {"pid-ff on sine: default and tuned gains": b"\x89PNG"}).render()
    assert "0.05 → 0.04" in some and "<td class='best' title='best of the row'>0.05 → 0.04" \
        in some
    assert "alt='pid-ff on sine: default and tuned gains'" in some


def test_overlays_draw_each_tuned_controller_once(tmp_path: Path) -> None:
    from piezodob.report.reproduce import _overlays

    (tmp_path / "figures").mkdir()
    oc = _outcome()
    outcomes = {"sine": oc, "multisine": oc}
    tuned = {"sine": {"smc": oc.results["mdob-smc"]},
             "multisine": {"smc": oc.results["mdob-smc"], "ff": oc.results["smc"]}}
    pngs = _overlays(tmp_path, outcomes, tuned)  # type: ignore[arg-type]
    assert list(pngs) == ["smc on sine: default and tuned gains",
                          "ff on multisine: default and tuned gains"]
    assert sorted(p.name for p in (tmp_path / "figures").iterdir()) == ["tuned_ff.png",
                                                                       "tuned_smc.png"]


def test_claims_of_a_partial_run_are_not_measured_and_never_divide_by_zero() -> None:
    """A run without the proposed controller, or whose error is 0, judges what it can
    and says "not measured" for the rest, instead of taking the report down."""
    from piezodob.report.narrative import claims

    win = {"force_no_dob": {"rms_error_um": 1.0}, "force_dob": {"rms_error_um": 0.0}}
    m = {"scenarios": {"sine": {"controllers": {"pid-ff": {"rms_error_um": 0.01}}},
                       "force-dob-late": {"controllers": {"mdob-smc": {"windows": win}}}}}
    by = {c.topic: c for c in claims(m)}
    assert by["Baselines beat the proposed controller"].holds is None
    assert "not measured" in by["Baselines beat the proposed controller"].evidence
    # no error at all with the observer: an unbounded reduction, which holds
    assert by["Observer switched on (Fig. 12)"].holds is True
    m["scenarios"]["sine"]["controllers"] = {}
    assert claims(m)  # an empty row too
