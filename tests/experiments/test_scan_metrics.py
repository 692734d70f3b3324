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
from piezodob.experiments.scan_metrics import (
    SCAN_USABLE,
    line_metrics,
    reference_metrics,
    step_metrics,
)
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
    """Levels 30 -> 50 um at 0.1 s (bands 10 nm and 1 % = 0.2 um) -> 49.5 um at 0.3 s
    (bands 10 nm and 5 nm): the linear system's response, the sum of the two step
    responses."""
    k = np.arange(50_000)
    t = k * H
    ks = np.array([10_000, 30_000])
    levels = np.array([30e-6, 50e-6, 49.5e-6])
    x = levels[0] + sum(d * _unit_step((k - kk) * H) for d, kk in zip(np.diff(levels), ks,
                                                                        strict=True))
    ref = levels[np.searchsorted(ks, k, side="right")]
    return t, x, ref, t[ks], levels


def _envelope_time(delta: float, band: float) -> float:
    """``|x - l| <= |delta| exp(-zeta wn tau) / sqrt(1 - zeta^2) <= band`` from then on."""
    return math.log(abs(delta) / (band * math.sqrt(1 - ZETA**2))) / (ZETA * WN)


def _true_settling(delta: float, band: float) -> tuple[float, float]:
    """The last time ``|x - level|`` leaves ``band`` for good, by a direct search of the
    closed form on a 10 ns grid up to the envelope's bound, and how long that last
    excursion stays outside (the sampled metric sees it when it lasts more than H)."""
    tau = np.arange(0.0, _envelope_time(delta, band) + 1e-3, 1e-8)
    out = np.abs(delta * (_unit_step(tau) - 1.0)) > band
    last = int(np.flatnonzero(out)[-1])
    first = last
    while out[first - 1]:
        first -= 1
    return tau[last] + 1e-8, (last - first + 1) * 1e-8


def test_step_metrics_of_an_exact_second_order_response() -> None:
    """Each band on its own: the 20 um step into 10 nm and into 0.2 um, the -0.5 um step
    into 10 nm and into 5 nm (1 %), each against the closed form's own settling time."""
    t, x, ref, times, levels = _second_order_record()
    m = step_metrics(t, x, ref, times, levels)
    # what is left of the first step's response 0.2 s later, at most (the envelope)
    left = 20e-6 * math.exp(-ZETA * WN * 0.2) / math.sqrt(1 - ZETA**2)
    assert m["n_steps"] == m["n_nonzero_steps"] == 2
    assert m["n_settled_abs"] == m["n_settled_rel"] == 2
    assert m["band_abs_um"] == pytest.approx(0.01) and m["band_rel"] == 0.01
    assert m["hold_s"] == 0.01
    os_frac = math.exp(-math.pi * ZETA / math.sqrt(1 - ZETA**2))  # 37.2 %
    for step, delta in zip(m["steps"], np.diff(levels), strict=True):
        assert step["step_um"] == pytest.approx(delta * 1e6, rel=1e-12)
        assert step["band_rel_um"] == pytest.approx(0.01 * abs(delta) * 1e6, rel=1e-12)
        # the first peak is a sample (tau = 1000 H): the overshoot to rounding
        # (plus the first step's remainder on the second)
        assert step["overshoot_um"] == pytest.approx(abs(delta) * os_frac * 1e6, rel=1e-9,
                                                     abs=left * 1e6)
        assert step["overshoot_pct"] == pytest.approx(100 * os_frac, rel=1e-9,
                                                      abs=100 * left / abs(delta))
        for name, band in (("abs", 10e-9), ("rel", 0.01 * abs(delta))):
            # settling: the first sample at or after the true last exit (spacing H),
            # and within the envelope bound
            assert step[f"settled_{name}"] is True
            true, width = _true_settling(delta, band)
            assert width > H  # the last excursion is longer than a sample: the sampled
            got = step[f"settling_time_{name}_s"]  # metric sees it
            assert true - 1e-8 <= got < true + H + 1e-8
            assert got <= _envelope_time(delta, band) + H
    # the 20 um step: 10 nm is the narrower band, so it settles later
    assert m["steps"][0]["settling_time_abs_s"] > m["steps"][0]["settling_time_rel_s"]
    for name in ("abs", "rel"):
        assert m[f"settling_time_{name}_s"] == max(s[f"settling_time_{name}_s"]
                                                   for s in m["steps"])
    assert m["overshoot_pct"] == pytest.approx(100 * os_frac, rel=1e-9)
    json.dumps(m)


def test_step_metrics_a_record_cut_while_passing_through_the_band_is_not_settled() -> None:
    """The underdamped 20 um step cut at the first sample inside its 0.2 um band (on the
    way up, 37 % overshoot ahead): without a hold that last sample alone made it
    "settled"; with ``hold`` it must stay in the band for ``hold`` at the end: NaN."""
    t, x, ref, times, levels = _second_order_record()
    after = np.flatnonzero((t >= times[0]) & (np.abs(x - levels[1]) <= 0.2e-6))
    cut = int(after[0]) + 1  # the record ends at the first sample in the band
    first_entry = float(t[cut - 1] - times[0])
    assert first_entry < math.pi / WD  # before the first peak: passing through
    args = (t[:cut], x[:cut], ref[:cut], times[:1], levels[:2])
    bare = step_metrics(*args, hold=0.0)["steps"][0]
    assert bare["settled_rel"] is True and bare["settling_time_rel_s"] == first_entry
    m = step_metrics(*args)  # hold = 10 ms
    s = m["steps"][0]
    assert s["settled_rel"] is False and math.isnan(s["settling_time_rel_s"])
    assert math.isnan(s["settled_rms_error_rel_um"])
    assert m["n_settled_rel"] == 0 and math.isnan(m["settling_time_rel_s"])
    assert math.isnan(m["settled_rms_error_rel_um"])
    # the whole record: the true settling time, after the first peak (pi / wd), where
    # the 37 % overshoot has taken x out of its 1 % band again
    whole = step_metrics(t, x, ref, times, levels)["steps"][0]["settling_time_rel_s"]
    true = _true_settling(20e-6, 0.2e-6)[0]
    assert true > math.pi / WD and true - 1e-8 <= whole < true + H + 1e-8


def test_step_metrics_hold_is_measured_to_the_last_sample_of_the_window() -> None:
    """``x`` enters the band at sample 600 and stays to the end (sample 999, 1 ms
    spacing): the stay is 399 ms, settled for a hold up to that and not beyond."""
    t = np.arange(1000) * 1e-3
    x = np.where(t < 0.6 - 5e-4, 0.0, 1e-6)
    stay = float(t[-1] - t[600])
    for hold, settled in ((0.0, True), (stay - 5e-4, True), (stay + 5e-4, False)):
        s = step_metrics(t, x, x, [0.1], [0.0, 1e-6], hold=hold)["steps"][0]
        assert s["settled_abs"] is settled and s["settled_rel"] is settled
        if settled:
            assert s["settling_time_abs_s"] == pytest.approx(0.5, abs=1e-12)


def test_step_metrics_settling_is_the_first_stay_of_hold_not_undone_by_a_later_excursion(
) -> None:
    """``x`` enters the 10 nm band at 0.605 s, leaves it for one sample at 0.62 s (a
    15-sample stay: shorter than the 20 ms hold, so not yet settled), enters again at
    0.621 s and stays 100 ms, then one noise-like sample at 0.8 s lies outside: the
    settling sample is 0.621 s (the first stay of at least ``hold``); the excursion
    after it does not undo it; with a hold longer than every stay it never settles."""
    t = np.arange(1000) * 1e-3
    level = 1e-6
    x = np.where(t < 0.6045, 0.0, level)
    x[(t > 0.6195) & (t < 0.6205)] = level + 30e-9  # one sample out
    x[(t > 0.7995) & (t < 0.8005)] = level - 30e-9  # a late excursion
    s = step_metrics(t, x, np.where(t < 0.5, 0.0, level), [0.5], [0.0, level],
                     hold=0.02)["steps"][0]
    assert s["settled_abs"] is True
    assert s["settling_time_abs_s"] == pytest.approx(0.121, abs=1e-12)
    longest = float(t[-1] - t[801])  # the stay after the late excursion: 198 ms
    s = step_metrics(t, x, x, [0.5], [0.0, level], hold=longest + 5e-4)["steps"][0]
    assert s["settled_abs"] is False and math.isnan(s["settling_time_abs_s"])


def test_step_metrics_settled_error_and_a_step_that_never_settles() -> None:
    """After 0.6 s ``x`` sits at ``20 um +- c`` (alternating), ``c = 50 nm``: inside the
    first step's 0.2 um band (settled, settled RMS ``c``) but outside its 10 nm band
    (never settles there); a second step whose ``x`` stays 1.5 to 2.5 relative bands
    below its level to the end never settles in either band."""
    t = np.arange(2000) * 1e-3
    x = np.full(t.size, 0.0)
    ref = np.where(t < 0.5, 0.0, np.where(t < 1.2, 20e-6, 10e-6))
    c = 50e-9
    k = np.arange(t.size)
    x[(t >= 0.5) & (t < 0.6)] = 15e-6  # outside its band until 0.6 s
    first = (t >= 0.6) & (t < 1.2)
    x[first] = 20e-6 + c * (-1.0) ** k[first]
    second = t >= 1.2
    x[second] = 10e-6 - 0.2e-6 - 0.05e-6 * np.cos(2 * np.pi * 5 * (t[second] - 1.2))
    m = step_metrics(t, x, ref, [0.5, 1.2], [0.0, 20e-6, 10e-6])
    s0, s1 = m["steps"]
    assert s0["settled_rel"] and s0["settling_time_rel_s"] == pytest.approx(0.1, abs=1e-12)
    assert s0["settled_rms_error_rel_um"] == pytest.approx(c * 1e6, rel=1e-9)
    assert s0["settled_abs"] is False and math.isnan(s0["settling_time_abs_s"])
    assert s0["overshoot_um"] == pytest.approx(c * 1e6, rel=1e-9)  # the +c samples
    for name in ("abs", "rel"):
        assert s1[f"settled_{name}"] is False and math.isnan(s1[f"settling_time_{name}_s"])
        assert math.isnan(s1[f"settled_rms_error_{name}_um"])
        assert math.isnan(m[f"settling_time_{name}_s"])
    # a downward step: its overshoot is below the new level (x dips to 9.75 um)
    assert s1["overshoot_um"] == pytest.approx(0.25, rel=1e-9)
    assert m["n_settled_rel"] == 1 and m["n_settled_abs"] == 0
    assert m["settled_rms_error_rel_um"] == pytest.approx(c * 1e6, rel=1e-9)
    assert math.isnan(m["settled_rms_error_abs_um"])


def test_step_metrics_zero_step_has_no_relative_band() -> None:
    """A zero step has no direction (overshoot NaN) and no relative band (``None``, left
    out of the relative totals); it settles in the absolute band; a record inside the
    band from the start settles at once."""
    t = np.arange(100) * 1e-3
    x = np.full(100, 5e-6 + 5e-9)
    m = step_metrics(t, x, np.full(100, 5e-6), [0.0, 0.05], [5e-6, 5e-6, 5e-6])
    assert m["n_nonzero_steps"] == 0
    for s in m["steps"]:
        assert math.isnan(s["overshoot_um"]) and math.isnan(s["band_rel_um"])
        assert s["settled_rel"] is None and math.isnan(s["settling_time_rel_s"])
        assert s["settled_abs"] is True
    assert [s["settling_time_abs_s"] for s in m["steps"]] == [0.0, 0.0]
    assert math.isnan(m["overshoot_um"]) and math.isnan(m["overshoot_pct"])
    assert m["n_settled_rel"] == 0 and math.isnan(m["settling_time_rel_s"])
    assert m["n_settled_abs"] == 2 and m["settling_time_abs_s"] == 0.0
    json.dumps(m)
    # a zero step between nonzero ones leaves the relative totals to those
    m = step_metrics(t, x, x, [0.02, 0.05], [4.5e-6, 5e-6 + 5e-9, 5e-6 + 5e-9])
    assert m["n_nonzero_steps"] == m["n_settled_rel"] == 1
    assert m["settling_time_rel_s"] == m["steps"][0]["settling_time_rel_s"]


def test_step_metrics_bad_input() -> None:
    t = np.arange(100) * 1e-3
    z = np.zeros(100)
    with pytest.raises(ParameterError, match="levels must have one more value"):
        step_metrics(t, z, z, [0.05], [0.0, 1e-6, 2e-6])
    with pytest.raises(ParameterError, match="step_times must be strictly increasing"):
        step_metrics(t, z, z, [0.05, 0.05], [0.0, 1e-6, 2e-6])
    for bad in (0.0, -1.0):
        with pytest.raises(ParameterError, match=r"band_abs must be > 0 \(a band of zero"):
            step_metrics(t, z, z, [0.05], [0.0, 1e-6], band_abs=bad)
        with pytest.raises(ParameterError, match="band_rel must be > 0"):
            step_metrics(t, z, z, [0.05], [0.0, 1e-6], band_rel=bad)
    with pytest.raises(ParameterError, match="hold must be >= 0"):
        step_metrics(t, z, z, [0.05], [0.0, 1e-6], hold=-1e-3)
    with pytest.raises(ParameterError, match="band_abs must be finite"):
        step_metrics(t, z, z, [0.05], [0.0, 1e-6], band_abs=math.inf)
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
def _min_jerk_settling(dl: float, band: float, rise: float) -> float:
    """Time after which the minimum-jerk transition ``l + dl s(sigma)``,
    ``s = 10 sigma^3 - 15 sigma^4 + 6 sigma^5`` (monotone), stays within ``band`` of its
    end: ``sigma* rise``, ``sigma*`` the root of ``s = 1 - band / |dl|`` in (0, 1);
    0 if the band holds the whole step."""
    if band >= abs(dl):
        return 0.0
    roots = np.roots([6.0, -15.0, 10.0, 0.0, 0.0, -(1.0 - band / abs(dl))])
    return rise * min(r.real for r in roots if abs(r.imag) < 1e-12 and 0 < r.real < 1)


def test_step_metrics_of_the_minimum_jerk_reference_itself() -> None:
    """``x = x_ref`` = a StepSequence: each transition approaches its level monotonically,
    so it enters each band for good at ``_min_jerk_settling``: the settling time is the
    first sample at or after it; no overshoot, no settled error."""
    seq = StepSequence(np.array([50e-6, 70e-6, 70.5e-6, 40e-6]), dwell=0.5, rise_time=0.02)
    h = 1e-5
    t = np.arange(200_000) * h
    x = seq.evaluate(t)[:, 0, 0]
    m = step_metrics(t, x, x, seq.dwell * np.arange(1, 4), seq.levels)
    for step, dl in zip(m["steps"], np.diff(seq.levels), strict=True):
        for name, b in (("abs", 10e-9), ("rel", 0.01 * abs(dl))):
            want = _min_jerk_settling(dl, b, 0.02)
            assert want - 1e-12 <= step[f"settling_time_{name}_s"] < want + h + 1e-12
            assert step[f"settled_rms_error_{name}_um"] == 0.0
        assert step["overshoot_um"] == 0.0
    # 0.5 um step: its 1 % (5 nm) is the narrower band there, so it settles later
    s = m["steps"][1]
    assert s["settling_time_rel_s"] > s["settling_time_abs_s"]


def test_step_metrics_on_the_piezo_within_the_reference_bound() -> None:
    """A tracking controller on the default bench (sensor noise, ADC, DAC) on a 20 um
    staircase.  With ``E = max |x - x_ref|`` over a step's window, ``|x - l| <= b``
    wherever ``|x_ref - l| <= b - E``, and ``|x - l| > b`` wherever ``|x_ref - l| > b +
    E``; the reference approaches ``l`` monotonically, so x's sampled settling time
    into ``b`` lies in ``[T_ref(b + E), T_ref(b - E) + h]``, ``T_ref`` the minimum-jerk
    settling time (valid for ``b > E``: the relative band of 5 % = 1 um here, E being
    about 0.5 um)."""
    from piezodob.experiments import build_controller
    from piezodob.hysteresis import BoucWenHysteresis, decreasing_triangle, fit_pi
    from piezodob.plants import PiezoActuator

    _, v = decreasing_triangle(-20.0, 120.0, n_cycles=10, period=2.0, Ts=1e-3)
    model = fit_pi(v, BoucWenHysteresis().apply(v), n_operators=10).model
    seq = StepSequence(np.array([50e-6, 70e-6, 90e-6, 70e-6]), dwell=0.5, rise_time=0.02)
    res = simulate(PiezoActuator(), build_controller("mdob-smc1", model), seq, 2.0)
    times = seq.dwell * np.arange(1, 4)
    m = step_metrics(res.t, res.x, res.reference, times, seq.levels, band_rel=0.05)
    h = float(res.t[1] - res.t[0])
    assert m["n_settled_rel"] == 3
    for i, (step, dl) in enumerate(zip(m["steps"], np.diff(seq.levels), strict=True)):
        window = (res.t >= times[i]) & (res.t < times[i] + seq.dwell)
        big_e = float(np.max(np.abs(res.x - res.reference)[window]))
        b = 0.05 * abs(dl)
        assert b > big_e  # the bound holds
        lo, hi = _min_jerk_settling(dl, b + big_e, 0.02), _min_jerk_settling(dl, b - big_e,
                                                                              0.02)
        assert lo - 1e-12 <= step["settling_time_rel_s"] <= hi + h + 1e-12


# --- reference_metrics: what a scenario's run adds to its metrics ---------------------
def _run_like(ref, duration: float, err: float = 3e-9):
    """``t``, ``x`` and ``x_ref`` of a run tracking ``ref`` with a known error: ``x``
    the reference plus a constant ``err`` (every line's RMS and max is ``err``)."""
    t = np.arange(round(duration / 1e-3)) * 1e-3
    xr = ref.evaluate(t)[:, 0, :]
    xr = xr[:, 0] if xr.shape[1] == 1 else xr
    return t, xr + err, xr


def test_reference_metrics_of_a_triangle_are_its_lines() -> None:
    tri = TriangleScan(30e-6, 270e-6, 1.0, smoothing=0.3)
    t, x, xr = _run_like(tri, 4.0)
    m = reference_metrics(t, x, xr, tri, start=0.5)
    # the straight part (1 - 2 * 0.3 / 1 = 0.4) is less than SCAN_USABLE: it is used
    assert tri.linear_fraction == pytest.approx(0.4, rel=1e-15)
    assert m == {"lines": line_metrics(t, x, xr, 1.0, 0.4, start=0.5)}
    assert m["lines"]["usable"] == pytest.approx(0.4, rel=1e-15)
    # lines of 0.5 s whose usable part is their central 0.2 s, [0.5 i + 0.15, 0.5 i +
    # 0.35): line 0 starts before 0.5 s, lines 1-7 count, line 8 is past the 4 s record
    assert m["lines"]["n_lines"] == 7
    assert m["lines"]["rms_error_um"] == pytest.approx(3e-3, rel=1e-9)
    sharp = TriangleScan(30e-6, 270e-6, 1.0)
    assert reference_metrics(t, x, xr, sharp)["lines"]["usable"] == SCAN_USABLE
    assert reference_metrics(t, x, xr, TriangleScan(0.0, 1e-6, 1.0, smoothing=0.5)) == {}


def test_reference_metrics_of_a_staircase_are_its_steps_in_the_record() -> None:
    seq = StepSequence(np.array([0.0, 20e-6, 40e-6, 20e-6]), dwell=0.5, rise_time=0.02)
    t, x, xr = _run_like(seq, 1.2)  # transitions at 0.5 and 1.0 s are in, 1.5 s is not
    m = reference_metrics(t, x, xr, seq)
    assert m == {"steps": step_metrics(t, x, xr, [0.5, 1.0], [0.0, 20e-6, 40e-6])}
    assert m["steps"]["n_steps"] == 2
    # the error is 3 nm < 10 nm: each step settles as the reference enters the band
    assert m["steps"]["n_settled_abs"] == 2
    assert reference_metrics(t[:400], x[:400], xr[:400], seq) == {}  # no step yet


def test_reference_metrics_of_a_raster_are_its_fast_axis_lines() -> None:
    r = Raster(0.0, 100e-6, 0.0, 20e-6, lines=3, line_rate=20.0, smoothing=0.005)
    t, x, xr = _run_like(r, 0.6)
    m = reference_metrics(t, x, xr, r)
    assert m == reference_metrics(t, x[:, 0], xr[:, 0], r.fast_axis())
    assert m["lines"]["usable"] == pytest.approx(min(SCAN_USABLE, r.linear_fraction))
    with pytest.raises(DataError, match="two columns"):
        reference_metrics(t, x[:, 0], xr[:, 0], r)


@pytest.mark.parametrize("period", [1.0013, 0.7771, 1.2345])
def test_reference_metrics_without_a_sampled_straight_part_are_none(period: float) -> None:
    """A triangle whose usable part of a line is shorter than a sampling interval, or
    steps closer than one, has nothing a sample can measure: no lines, no steps (not an
    error from a line or step without samples)."""
    tri = TriangleScan(30e-6, 270e-6, period, smoothing=period / 2 * 0.9998)
    t, x, xr = _run_like(tri, 4.0)
    assert tri.linear_fraction * period / 2 < 1e-3
    assert reference_metrics(t, x, xr, tri) == {}
    seq = StepSequence(np.array([0.0, 1e-6, 2e-6]), dwell=period * 1e-4)
    t, x, xr = _run_like(seq, 0.1)
    assert reference_metrics(t, x, xr, seq) == {}
    # just over one interval: measured
    tri = TriangleScan(30e-6, 270e-6, 1.0, smoothing=0.5 - 1.5e-3)
    t, x, xr = _run_like(tri, 3.0)
    assert reference_metrics(t, x, xr, tri)["lines"]["n_lines"] > 0


def test_reference_metrics_of_other_references_are_none() -> None:
    from piezodob.sim.reference import Constant, MultiSine

    t = np.arange(100) * 1e-3
    for ref in (MultiSine(1e-6, [1e-6], [3.0]), Constant([0.0])):
        assert reference_metrics(t, np.zeros(100), np.zeros(100), ref) == {}


def test_scenario_metrics_carry_the_motion_metrics() -> None:
    """A tracking scenario with a step reference gets ``steps`` for every controller, as
    ``reference_metrics`` computes them on the run; a sine scenario gets nothing new."""
    from piezodob.experiments.config import load_scenario
    from piezodob.experiments.runner import run_scenario

    out = run_scenario(load_scenario("staircase"), quick=True, controllers=["mdob-smc1"])
    m = out.metrics["mdob-smc1"]
    res = out.results["mdob-smc1"]
    seq = StepSequence(np.arange(30.0, 271.0, 20.0) * 1e-6, 0.5, 0.02)
    assert m["steps"] == reference_metrics(res.t, res.x, res.reference, seq)["steps"]
    assert m["steps"]["n_steps"] == 6  # the quick run's 3.1 s: transitions 0.5 ... 3.0 s
    sine = run_scenario(load_scenario("sine"), quick=True, controllers=["ff"])
    assert "steps" not in sine.metrics["ff"] and "lines" not in sine.metrics["ff"]
