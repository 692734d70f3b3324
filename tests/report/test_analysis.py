"""The loop analysis of a scenario's controller and its figures (report/analysis.py)."""

from __future__ import annotations

import json
import math

import pytest

from piezodob.control.margins import corner_margins, loop_margins
from piezodob.errors import ParameterError
from piezodob.report.analysis import (
    FIGURES,
    LoopAnalysis,
    analysis_section,
    loop_analysis,
)
from piezodob.report.palette import color_of

pytest.importorskip("control")
pytest.importorskip("matplotlib")


@pytest.fixture(scope="module")
def pid() -> LoopAnalysis:
    return loop_analysis("sine", "pid-ff")


def test_the_analysis_is_the_scenarios_loop(pid: LoopAnalysis) -> None:
    d = pid.to_dict()
    assert d["scenario"] == "sine" and d["controller"] == "pid-ff"
    assert d["plant"] == {"m": 2.0, "c": 3000.0, "k": 70000.0} and d["delay"] == 0
    ctrl = pid.nominal.controller
    lm = loop_margins(ctrl, 0)
    assert d["nominal"]["phase_margin_deg"] == lm.phase_margin_deg
    assert d["nominal"]["crossover_hz"] == pytest.approx(lm.crossover_rad_s / (2 * math.pi))
    assert [c["phase_margin_deg"] for c in d["corners"]] == pytest.approx(
        [m.phase_margin_deg for _, m in corner_margins(ctrl, 0.2, n_freq=4000)], rel=1e-9)
    assert d["delayed"]["phase_margin_deg"] == pytest.approx(
        loop_margins(ctrl, 1).phase_margin_deg)
    assert [c["phase_margin_deg"] for c in d["corners_delayed"]] == pytest.approx(
        [m.phase_margin_deg for _, m in corner_margins(ctrl, 0.2, 1, n_freq=4000)], rel=1e-9)
    every = [d["nominal"], *d["corners"], d["delayed"], *d["corners_delayed"]]
    assert d["worst"]["phase_margin_deg"] == min(m["phase_margin_deg"] for m in every)
    assert d["worst"]["stable"] is True
    json.dumps(d, allow_nan=False)  # plain JSON: no inf, no NaN


def test_feedforward_alone_is_refused() -> None:
    with pytest.raises(ParameterError, match="no loop"):
        loop_analysis("sine", "ff")


def test_section_embeds_the_figures_and_the_table(pid: LoopAnalysis) -> None:
    other = loop_analysis("sine", "smc1")
    html, figs = analysis_section([pid, other], heading="Loop analysis", level=3,
                                  variants=False)
    assert list(figs) == [f"analysis-{f}.png" for f in FIGURES]
    assert all(png.startswith(b"\x89PNG") for png in figs.values())
    assert html.startswith("<h3>Loop analysis</h3>")
    assert html.count("data:image/png;base64,") == len(FIGURES)
    assert html.count("<table>") == 1 and "+1 sample delay" in html
    for name in ("pid-ff", "smc1"):
        assert f"color:{color_of(name)}" in html
    with pytest.raises(ParameterError, match="level"):
        analysis_section([pid], level=7)
