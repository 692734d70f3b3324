"""Scan and step metrics (issue 25, item 4) against signals whose answers are known:
constructed per-line errors, an exact second-order step response (overshoot
``exp(-pi zeta / sqrt(1 - zeta^2))``, settling time by a direct search on the closed
form), and a raster on the XY stage whose usable-part error is the PI loop's ramp error."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from piezodob.control import LinearFeedback
from piezodob.errors import DataError, ParameterError
from piezodob.experiments.scan_metrics import line_metrics, step_metrics
from piezodob.plants.examples import xy_stage
from piezodob.sim import simulate
from piezodob.sim.reference import Raster, StepSequence, TriangleScan

# ---- line metrics --------------------------------------------------------------------
# period 0.1 s (lines of 0.05 s), samples at (k + 1/2) Ts, Ts = 0.1 ms: 500 samples per
# line; with usable = 0.8 the usable part of line i is [0.05 i + 0.005, 0.05 i + 0.045),
# samples k = 500 i + 50 ... 500 i + 449 (400 of them, half a sample from each bound)
TS, P, PER_LINE = 1e-4, 0.1, 500


def _grid(n_lines: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    k = np.arange(n_lines * PER_LINE)
    t = (k + 0.5) * TS
    line, j = np.divmod(k, PER_LINE)
    return t, line, j  # j: sample index within its line


def _usable(j: np.ndarray) -> np.ndarray:
    return (j >= 50) & (j < 450)


def test_line_metrics_of_a_known_per_line_error() -> None:
    """Line ``i`` carries ``+-c_i`` alternating sample by sample on its usable part and a
    1 mm error in its turnarounds: per line RMS = max = ``c_i``; over all lines (equal
    sample counts) RMS = ``sqrt(mean c_i^2)``, max = the largest ``c_i``.  ``x`` rides on
    a triangle reference (to rounding: ulp(1e-4 m) is 1e-11 of the smallest c)."""
    t, line, j = _grid()
    c = np.array([3.0, 1.0, 4.0, 1.0, 5.0, 9.0, 2.0, 6.0]) * 1e-9
    e = np.where(_usable(j), c[line] * (-1.0) ** np.arange(t.size), 1e-3)
    ref = TriangleScan(10e-6, 110e-6, P).evaluate(t)[:, 0, 0]
    m = line_metrics(t, ref + e, ref, P)
    assert m["n_lines"] == 8 and m["period_s"] == P and m["usable"] == 0.8
    assert [d["index"] for d in m["lines"]] == list(range(8))
    assert [d["n_samples"] for d in m["lines"]] == [400] * 8
    np.testing.assert_allclose([d["start_s"] for d in m["lines"]], 0.05 * np.arange(8),
                               rtol=1e-15)
    np.testing.assert_allclose([d["rms_error_um"] for d in m["lines"]], c * 1e6, rtol=1e-9)
    np.testing.assert_allclose([d["max_error_um"] for d in m["lines"]], c * 1e6, rtol=1e-9)
    assert m["rms_error_um"] == pytest.approx(np.sqrt(np.mean(c**2)) * 1e6, rel=1e-9)
    assert m["max_error_um"] == pytest.approx(9e-3, rel=1e-9)
    assert m["worst_line"] == 5
    # the whole lines (usable = 1) take in the turnarounds' 1 mm
    assert line_metrics(t, ref + e, ref, P, usable=1.0)["max_error_um"] == pytest.approx(1e3)
    json.dumps(m)  # plain floats, ints and lists


def test_line_metrics_rms_of_a_sine_per_line() -> None:
    """A sine of 3 periods over each usable part (400 samples at the midpoints):
    ``sum sin^2 = N / 2`` exactly (the cosines of ``4 pi m (j + 1/2) / N`` sum to 0 for
    ``2m`` not a multiple of ``N``), so the RMS is ``c / sqrt 2``."""
    t, _, j = _grid(4)
    c = 50e-9
    phase = 2 * np.pi * 3 * (j - 50 + 0.5) / 400
    e = np.where(_usable(j), c * np.sin(phase), 0.0)
    m = line_metrics(t, e, np.zeros_like(e), P)
    np.testing.assert_allclose([d["rms_error_um"] for d in m["lines"]], c / math.sqrt(2) * 1e6,
                               rtol=1e-12)
    peak = c * np.max(np.abs(np.sin(2 * np.pi * 3 * (np.arange(400) + 0.5) / 400)))
    assert m["max_error_um"] == pytest.approx(peak * 1e6, rel=1e-12)


def test_line_metrics_counts_whole_usable_parts_only() -> None:
    """``start`` drops the lines whose usable part begins before it, a record cut inside
    a usable part drops that line, and ``t0`` moves the lines."""
    t, line, j = _grid()
    e = np.where(_usable(j), 1e-9 * (line + 1.0), 0.0)
    zero = np.zeros_like(e)
    m = line_metrics(t, e, zero, P, start=0.1)  # line 2's usable part starts at 0.105
    assert [d["index"] for d in m["lines"]] == [2, 3, 4, 5, 6, 7]
    m = line_metrics(t, e, zero, P, start=0.105)  # to rounding: still line 2
    assert m["lines"][0]["index"] == 2
    cut = 7 * PER_LINE + 300  # the record ends inside line 7's usable part
    assert line_metrics(t[:cut], e[:cut], zero[:cut], P)["n_lines"] == 7
    # lines from t0 = 0.025 s: line 0's usable part [0.03, 0.07) holds 150 samples of
    # the grid's line 0 (1 nm), its 100-sample turnaround (0) and 150 of line 1 (2 nm)
    m = line_metrics(t, e, zero, P, t0=0.025)
    assert m["lines"][0]["index"] == 0 and m["lines"][0]["n_samples"] == 400
    assert m["lines"][0]["rms_error_um"] == pytest.approx(
        np.sqrt((150 * 1 + 150 * 4) / 400) * 1e-3, rel=1e-12)
    assert m["n_lines"] == 7  # the last one, [0.38, 0.42), is past the record


def test_line_metrics_without_lines_and_bad_input() -> None:
    t = np.arange(100) * 1e-4  # 10 ms: shorter than a line of 50 ms
    m = line_metrics(t, np.zeros(100), np.zeros(100), P)
    assert m["n_lines"] == 0 and m["lines"] == [] and m["worst_line"] is None
    assert math.isnan(m["rms_error_um"]) and math.isnan(m["max_error_um"])
    z = np.zeros(100)
    with pytest.raises(ParameterError, match="period must be > 0"):
        line_metrics(t, z, z, 0.0)
    for bad in (0.0, 1.5, -0.2):
        with pytest.raises(ParameterError, match=r"usable must be in \(0, 1\]"):
            line_metrics(t, z, z, P, usable=bad)
    with pytest.raises(DataError, match="same length"):
        line_metrics(t, z[:-1], z, P)
    with pytest.raises(DataError, match=r"t must be strictly increasing; t\[5\]"):
        line_metrics(np.r_[t[:5], t[4:-1]], z, z, P)
    with pytest.raises(DataError, match=r"x\[3\] is nan"):
        line_metrics(t, np.where(np.arange(100) == 3, np.nan, 0.0), z, P)
    with pytest.raises(DataError, match="holds no sample"):  # 0.5 ms usable, 1 s sampling
        line_metrics(np.arange(10.0), np.zeros(10), np.zeros(10), 0.01, usable=0.1)
    with pytest.raises(ParameterError, match="more than 10000000 lines"):
        line_metrics(t, z, z, 1e-300)


# ---- step metrics --------------------------------------------------------------------
ZETA = 0.3
WD = math.pi / 0.01  # damped frequency: the first peak at tau = pi / wd = 10 ms
WN = WD / math.sqrt(1 - ZETA**2)
H = 1e-5  # sampling of the step tests [s]


def _unit_step(tau: np.ndarray) -> np.ndarray:
    """Unit step response of ``wn^2 / (s^2 + 2 zeta wn s + wn^2)``, 0 before 0."""
    s = 1 - np.exp(-ZETA * WN * tau) * (np.cos(WD * tau)
                                        + ZETA / math.sqrt(1 - ZETA**2) * np.sin(WD * tau))
    return np.where(tau >= 0, s, 0.0)


def _second_order_record() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                    np.ndarray]:
    """Levels 30 -> 50 um at 0.1 s (band 1 % = 0.2 um) -> 49.5 um at 0.3 s (band 10 nm):
    the linear system's response, the sum of the two step responses."""
    k = np.arange(50_000)
    t = k * H
    ks = np.array([10_000, 30_000])
    levels = np.array([30e-6, 50e-6, 49.5e-6])
    x = levels[0] + sum(d * _unit_step((k - kk) * H) for d, kk in zip(np.diff(levels), ks,
                                                                        strict=True))
    ref = levels[np.searchsorted(ks, k, side="right")]
    return t, x, ref, t[ks], levels


def _true_settling(delta: float, band: float) -> tuple[float, float]:
    """The last time ``|x - level|`` leaves ``band`` for good, by a direct search of the
    closed form on a 10 ns grid up to the envelope's bound, and how long that last
    excursion stays outside (the sampled metric sees it when it lasts more than H)."""
    env = math.log(abs(delta) / (band * math.sqrt(1 - ZETA**2))) / (ZETA * WN)
    tau = np.arange(0.0, env + 1e-3, 1e-8)
    out = np.abs(delta * (_unit_step(tau) - 1.0)) > band
    last = int(np.flatnonzero(out)[-1])
    first = last
    while out[first - 1]:
        first -= 1
    return tau[last] + 1e-8, (last - first + 1) * 1e-8


def test_step_metrics_of_an_exact_second_order_response() -> None:
    t, x, ref, times, levels = _second_order_record()
    m = step_metrics(t, x, ref, times, levels)
    # what is left of the first step's response 0.2 s later, at most (the envelope)
    left = 20e-6 * math.exp(-ZETA * WN * 0.2) / math.sqrt(1 - ZETA**2)
    assert m["n_steps"] == m["n_settled"] == 2
    os_frac = math.exp(-math.pi * ZETA / math.sqrt(1 - ZETA**2))  # 37.2 %
    for step, delta, band in zip(m["steps"], np.diff(levels), (0.2e-6, 10e-9), strict=True):
        assert step["settled"] is True
        assert step["step_um"] == pytest.approx(delta * 1e6, rel=1e-12)
        assert step["band_um"] == pytest.approx(band * 1e6, rel=1e-12)
        # the first peak is a sample (tau = 1000 H): the overshoot to rounding
        # (plus the first step's remainder on the second)
        assert step["overshoot_um"] == pytest.approx(abs(delta) * os_frac * 1e6, rel=1e-9,
                                                     abs=left * 1e6)
        assert step["overshoot_pct"] == pytest.approx(100 * os_frac, rel=1e-9,
                                                      abs=100 * left / abs(delta))
        # settling: the first sample at or after the true last exit (sample spacing H),
        # and within the envelope bound |delta| e^{-zeta wn tau} / sqrt(1 - zeta^2)
        true, width = _true_settling(delta, band)
        assert width > H  # the last excursion is longer than a sample: the sampled
        assert true - 1e-8 <= step["settling_time_s"] < true + H + 1e-8  # metric sees it
        env = math.log(abs(delta) / (band * math.sqrt(1 - ZETA**2))) / (ZETA * WN)
        assert step["settling_time_s"] <= env + H
    assert m["settling_time_s"] == max(s["settling_time_s"] for s in m["steps"])
    assert m["overshoot_pct"] == pytest.approx(100 * os_frac, rel=1e-9)
    json.dumps(m)


def test_step_metrics_settled_error_and_a_step_that_never_settles() -> None:
    """After the settling sample ``x`` sits at ``level + -c`` (alternating): the settled
    RMS is ``c``; a second step whose ``x`` stays 1.5 to 2.5 bands below its level to
    the end never settles (NaN, and NaN for the worst settling time)."""
    t = np.arange(2000) * 1e-3
    x = np.full(t.size, 0.0)
    ref = np.where(t < 0.5, 0.0, np.where(t < 1.2, 20e-6, 10e-6))
    c = 50e-9  # within the 0.2 um band of the first step
    k = np.arange(t.size)
    x[(t >= 0.5) & (t < 0.6)] = 15e-6  # outside its band until 0.6 s
    first = (t >= 0.6) & (t < 1.2)
    x[first] = 20e-6 + c * (-1.0) ** k[first]
    second = t >= 1.2
    x[second] = 10e-6 - 0.2e-6 - 0.05e-6 * np.cos(2 * np.pi * 5 * (t[second] - 1.2))
    m = step_metrics(t, x, ref, [0.5, 1.2], [0.0, 20e-6, 10e-6])
    s0, s1 = m["steps"]
    assert s0["settled"] and s0["settling_time_s"] == pytest.approx(0.1, abs=1e-12)
    assert s0["settled_rms_error_um"] == pytest.approx(c * 1e6, rel=1e-9)
    assert s0["overshoot_um"] == pytest.approx(c * 1e6, rel=1e-9)  # the +c samples
    assert not s1["settled"] and math.isnan(s1["settling_time_s"])
    assert math.isnan(s1["settled_rms_error_um"])
    # a downward step: its overshoot is below the new level (x dips to 9.75 um)
    assert s1["overshoot_um"] == pytest.approx(0.25, rel=1e-9)
    assert m["n_settled"] == 1 and math.isnan(m["settling_time_s"])
    assert m["settled_rms_error_um"] == pytest.approx(c * 1e6, rel=1e-9)


def test_step_metrics_zero_step_and_band() -> None:
    """A zero step has no direction (overshoot NaN) and the absolute band; a step whose
    1 % is below 10 nm gets the 10 nm band; a record inside the band settles at once."""
    t = np.arange(100) * 1e-3
    x = np.full(100, 5e-6 + 5e-9)
    m = step_metrics(t, x, np.full(100, 5e-6), [0.0, 0.05], [5e-6, 5e-6, 5e-6])
    assert all(math.isnan(s["overshoot_um"]) for s in m["steps"])
    assert math.isnan(m["overshoot_um"]) and math.isnan(m["overshoot_pct"])
    assert [s["band_um"] for s in m["steps"]] == [pytest.approx(0.01)] * 2
    assert [s["settling_time_s"] for s in m["steps"]] == [0.0, 0.0]
    m = step_metrics(t, x, x, [0.05], [4.5e-6, 5e-6], band_abs=0.0, band_rel=0.02)
    assert m["steps"][0]["band_um"] == pytest.approx(0.01, rel=1e-12)


def test_step_metrics_bad_input() -> None:
    t = np.arange(100) * 1e-3
    z = np.zeros(100)
    with pytest.raises(ParameterError, match="levels must have one more value"):
        step_metrics(t, z, z, [0.05], [0.0, 1e-6, 2e-6])
    with pytest.raises(ParameterError, match="step_times must be strictly increasing"):
        step_metrics(t, z, z, [0.05, 0.05], [0.0, 1e-6, 2e-6])
    with pytest.raises(ParameterError, match="band_abs must be >= 0"):
        step_metrics(t, z, z, [0.05], [0.0, 1e-6], band_abs=-1.0)
    with pytest.raises(ParameterError, match="must not both be 0"):
        step_metrics(t, z, z, [0.05], [0.0, 1e-6], band_abs=0.0, band_rel=0.0)
    with pytest.raises(DataError, match="step_times must lie in the record"):
        step_metrics(t, z, z, [0.5], [0.0, 1e-6])
    with pytest.raises(DataError, match="holds no sample"):
        step_metrics(t, z, z, [0.0101, 0.0102], [0.0, 1e-6, 2e-6])


# ---- end to end: a raster on the XY stage --------------------------------------------
def test_raster_on_the_xy_stage_has_the_pi_loops_ramp_error() -> None:
    """On the straight part of a line the PI loop (``u = kp e + ki sum Ts e`` per axis)
    is in its ramp steady state: the command grows by ``Gamma^-1 K v Ts`` a tick, all of
    it from the integral, so the error is ``e = Gamma^-1 K v / ki``: on the fast axis
    ``k v / (ki (1 - kappa^2))``, lagging; on the slow axis the coupling's
    ``-kappa`` times that.  The usable parts (central 60 %, 0.15 s after each turnaround)
    are that to the decay of the turnaround's transient (closed-loop poles below
    -150 1/s: e^-22); the turnarounds add more."""
    r = Raster(10e-6, 110e-6, 20e-6, 50e-6, lines=4, line_rate=1.0, smoothing=0.1)
    res = simulate(xy_stage(), LinearFeedback(kp=1e6, ki=1e8, n_coords=2), r, 4.0)
    kappa, k, ki = 0.05, 7e4, 1e8
    v = 100e-6 / (1.0 - 0.1 + 2 * 0.1 / math.pi)  # the triangle's straight speed
    ex = k * v / (ki * (1 - kappa**2))
    mx = line_metrics(res.t, res.x[:, 0], res.reference[:, 0], r.period, 0.6, start=1.0)
    my = line_metrics(res.t, res.x[:, 1], res.reference[:, 1], r.period, 0.6, start=1.0)
    assert mx["n_lines"] == my["n_lines"] == 3  # lines 1, 2, 3 (line 0 skipped: start-up)
    for m, want in ((mx, ex), (my, kappa * ex)):
        for line in m["lines"]:
            assert line["rms_error_um"] == pytest.approx(want * 1e6, rel=1e-3)
            assert line["max_error_um"] == pytest.approx(want * 1e6, rel=1e-3)
    # signs: x lags (below the reference on the rising line 2, above on 1 and 3)
    for line in mx["lines"]:
        a = line["start_s"] + 0.2
        e = res.error[(res.t >= a) & (res.t < a + 0.6)]
        sign = 1.0 if line["index"] % 2 == 0 else -1.0
        np.testing.assert_allclose(e.mean(axis=0), [-sign * ex, sign * kappa * ex], rtol=1e-3)
    # whole lines take in the turnarounds, where the loop is off its ramp steady state
    whole = line_metrics(res.t, res.x[:, 0], res.reference[:, 0], r.period, 1.0, start=1.0)
    assert whole["max_error_um"] > 1.2 * mx["max_error_um"]


# ---- the step-and-settle reference: StepSequence ---------------------------------------
def test_step_metrics_of_the_minimum_jerk_reference_itself() -> None:
    """``x = x_ref`` = a StepSequence: each transition ``l + dl s(sigma)``,
    ``s = 10 sigma^3 - 15 sigma^4 + 6 sigma^5``, approaches its level monotonically, so it
    enters the band for good at the root ``sigma*`` of ``s = 1 - b / |dl|``: the settling
    time is the first sample at or after ``sigma* T``; no overshoot, no settled error."""
    seq = StepSequence(np.array([50e-6, 70e-6, 70.5e-6, 40e-6]), dwell=0.5, rise_time=0.02)
    h = 1e-5
    t = np.arange(200_000) * h
    x = seq.evaluate(t)[:, 0, 0]
    m = step_metrics(t, x, x, seq.dwell * np.arange(1, 4), seq.levels)
    for step, dl in zip(m["steps"], np.diff(seq.levels), strict=True):
        b = max(10e-9, 0.01 * abs(dl))
        roots = np.roots([6.0, -15.0, 10.0, 0.0, 0.0, -(1.0 - b / abs(dl))])
        sigma = min(r.real for r in roots if abs(r.imag) < 1e-12 and 0 < r.real < 1)
        assert sigma * 0.02 - 1e-12 <= step["settling_time_s"] < sigma * 0.02 + h + 1e-12
        assert step["overshoot_um"] == 0.0 and step["settled_rms_error_um"] == 0.0
    # 0.5 um step: its 1 % (5 nm) is below 10 nm, so the band is 10 nm (2 %)
    assert m["steps"][1]["band_um"] == pytest.approx(0.01, rel=1e-12)


def test_step_metrics_on_the_piezo() -> None:
    """A tracking controller on the default bench (sensor noise, ADC, DAC) settles every
    20 um step of the staircase into its band within the dwell."""
    from piezodob.experiments import build_controller
    from piezodob.hysteresis import BoucWenHysteresis, decreasing_triangle, fit_pi
    from piezodob.plants import PiezoActuator

    _, v = decreasing_triangle(-20.0, 120.0, n_cycles=10, period=2.0, Ts=1e-3)
    model = fit_pi(v, BoucWenHysteresis().apply(v), n_operators=10).model
    seq = StepSequence(np.array([50e-6, 70e-6, 90e-6, 70e-6]), dwell=0.5, rise_time=0.02)
    res = simulate(PiezoActuator(), build_controller("mdob-smc1", model), seq, 2.0)
    m = step_metrics(res.t, res.x, res.reference, seq.dwell * np.arange(1, 4), seq.levels)
    assert m["n_settled"] == 3 and m["settling_time_s"] < seq.dwell
    assert all(s["band_um"] == pytest.approx(0.2) for s in m["steps"])
