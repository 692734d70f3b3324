"""Scanning references (issue 25, item 4): Raster, Spiral, Lissajous against their closed
forms, each coordinate's rows integrating to each other, validation, and runs through
the loop on the XY stage."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from piezodob.control import LinearFeedback
from piezodob.errors import ParameterError
from piezodob.plants.examples import xy_stage
from piezodob.sim import simulate
from piezodob.sim.reference import (
    Lissajous,
    MultiSine,
    Raster,
    Reference,
    Spiral,
    StepSequence,
    TriangleScan,
)
from tests.sim.test_reference import _integrates


class _Coordinate(Reference):
    """One coordinate of a reference, as a one-coordinate reference (``_integrates``
    checks coordinate 0)."""

    def __init__(self, ref: Reference, i: int) -> None:
        self.ref, self.i = ref, i

    def evaluate(self, t: np.ndarray) -> np.ndarray:
        return self.ref.evaluate(t)[:, :, self.i:self.i + 1]


def _integrates_2d(ref: Reference, t: np.ndarray) -> None:
    for i in range(2):
        _integrates(_Coordinate(ref, i), t)


def _time_rounding_tol(t_max: float, slope: float, value: float) -> float:
    """What rounding the time argument can do to a row: evaluating at a time off by
    ``dt`` moves a row by at most ``dt`` times the largest slope of that row (the row is
    continuous), and ``dt`` is a few roundings of numbers of magnitude ``t_max`` (the
    argument's sum, then the reference's own ``mod``, shift and division): 4 ulp of
    ``t_max``; plus 4 ulp of the row's value for its own arithmetic."""
    return 4.0 * (float(np.spacing(t_max)) * slope + float(np.spacing(value)))


# ---- Raster --------------------------------------------------------------------------
def _raster(slow: str = "stepped", smoothing: float = 5e-3) -> Raster:
    # x 10..110 um; 6 lines 10 um apart, y 20..70 um; 20 lines/s (a 10 Hz triangle)
    return Raster(10e-6, 110e-6, 20e-6, 70e-6, lines=6, line_rate=20.0,
                  smoothing=smoothing, slow=slow)


def test_raster_properties() -> None:
    r = _raster()
    assert r.period == 0.1 and r.frame_time == 0.3
    assert r.linear_fraction == pytest.approx(0.9, rel=1e-15)  # 1 - Tr / (P / 2)
    assert r.line_pitch == pytest.approx(10e-6, rel=1e-15)
    assert r.n_coords == 2 and r.order == 2
    assert r.evaluate(np.zeros(4)).shape == (4, 3, 2)


@pytest.mark.parametrize("slow", ["stepped", "ramped"])
def test_raster_fast_axis_is_the_triangle(slow: str) -> None:
    """The fast axis is the TriangleScan of period 2 / line_rate, to the bit."""
    r = _raster(slow)
    t = np.linspace(0.0, 1.3, 13_001)
    want = TriangleScan(10e-6, 110e-6, 0.1, 5e-3).evaluate(t)[:, :, 0]
    np.testing.assert_array_equal(r.evaluate(t)[:, :, 0], want)


def test_raster_stepped_slow_axis_holds_each_line_and_goes_up_then_down() -> None:
    """Line ``i`` (between the vertices ``i P / 2`` and ``(i + 1) P / 2``) is held at
    ``y_low + j(i) pitch`` wherever the fast axis runs straight, ``j`` = 0..5 up, then
    5..0 down; the raster repeats after ``lines * P``."""
    r = _raster()
    half, tr = 0.05, 5e-3
    j = [0, 1, 2, 3, 4, 5, 5, 4, 3, 2, 1, 0, 0, 1]
    for i, ji in enumerate(j):
        # the straight part of line i, sampled densely (off its ends by 1 us: at the
        # ends themselves the rounding of the transition's sigma = 1 leaves ~1e-13)
        t = np.linspace(i * half + tr / 2 + 1e-6, (i + 1) * half - tr / 2 - 1e-6, 501)
        o = r.evaluate(t)
        np.testing.assert_allclose(o[:, 0, 1], 20e-6 + ji * 10e-6, rtol=1e-15, atol=0)
        assert not o[:, 1:, 1].any()  # y at rest: velocity and acceleration exactly 0
        # and the fast axis at its constant speed, alternating in sign
        v = 100e-6 / (half - tr + 2 * tr / math.pi)
        np.testing.assert_allclose(o[:, 1, 0], v * (-1) ** i, rtol=1e-12)
    # the periodicity of a whole up-and-down frame, to the rounding of times up to
    # 1.2 s; the rows' slopes: the velocity, the acceleration, and the jerk, which is
    # largest at the slow step's ends (60 dy / Tr^3; the fast turnaround's v (pi/Tr)^2
    # is below it)
    t = np.linspace(0.0, 0.6, 6001)
    later, now = r.evaluate(t + 0.6), r.evaluate(t)
    jerk = max(60 * 10e-6 / tr**3, 100e-6 / (half - tr + 2 * tr / math.pi) * (math.pi / tr)**2)
    slopes = (np.abs(now[:, 1]).max(), np.abs(now[:, 2]).max(), jerk)
    for row in range(3):
        np.testing.assert_allclose(later[:, row], now[:, row], rtol=0, atol=_time_rounding_tol(
            1.2, slopes[row], np.abs(now[:, row]).max()))


def test_raster_stepped_transition_is_the_minimum_jerk_step() -> None:
    """Between lines 1 and 2 (vertex at 0.1 s) ``y`` moves 10 um along StepSequence's
    minimum-jerk transition over the turnaround ``[0.1 - Tr/2, 0.1 + Tr/2]``: half way
    at the vertex, peak velocity ``1.875 dy / Tr``, peak acceleration
    ``(10 / sqrt 3) dy / Tr^2`` at ``sigma = 1/2 -+ sqrt(3)/6``."""
    r = _raster()
    tr, dy = 5e-3, 10e-6
    s = np.linspace(0.0, tr, 5001)
    o = r.evaluate(0.1 - tr / 2 + s)
    want = StepSequence(np.array([30e-6, 40e-6]), 1.0, tr).evaluate(1.0 + s)
    # to the rounding of times up to 1.0 s (the two are shifted by different amounts);
    # the rows' slopes 1.875 dy / Tr, (10 / sqrt 3) dy / Tr^2, 60 dy / Tr^3 (the jerk
    # 60 (1 - 6 sigma + 6 sigma^2) dy / Tr^3 is largest at the ends)
    slopes = (1.875 * dy / tr, 10 / math.sqrt(3) * dy / tr**2, 60 * dy / tr**3)
    for row in range(3):
        np.testing.assert_allclose(o[:, row, 1], want[:, row, 0], rtol=0, atol=_time_rounding_tol(
            1.0, slopes[row], np.abs(want[:, row, 0]).max()))
    assert r.evaluate(np.array([0.1]))[0, 0, 1] == pytest.approx(35e-6, rel=1e-12)
    assert o[:, 1, 1].max() == pytest.approx(1.875 * dy / tr, rel=1e-6)
    assert np.abs(o[:, 2, 1]).max() == pytest.approx(10 / math.sqrt(3) * dy / tr**2, rel=1e-6)
    # at the frame's top (vertex 0.3 s, lines 5 and 6 both at 70 um) y does not move
    top = r.evaluate(0.3 + np.linspace(-tr, tr, 101))
    np.testing.assert_array_equal(top[:, 0, 1], 70e-6)


@pytest.mark.parametrize("slow", ["stepped", "ramped"])
def test_raster_rows_integrate(slow: str) -> None:
    _integrates_2d(_raster(slow), np.linspace(0.0, 0.7, 700_001))


def test_raster_ramped_slow_axis_runs_at_constant_speed() -> None:
    """Ramped: ``y`` is the TriangleScan from y_low to y_high over a frame (period
    ``lines P``), so on the straight part of every line ``y' = (y_high - y_low) /
    (lines P / 2 - Tr + 2 Tr / pi)``, up in the first frame and down in the next, and
    the line pitch is that speed over ``line_rate``."""
    r = _raster("ramped")
    tr = 5e-3
    v = 50e-6 / (0.3 - tr + 2 * tr / math.pi)
    assert r.line_pitch == pytest.approx(v / 20.0, rel=1e-14)
    t = np.linspace(0.0, 1.2, 120_001)
    o = r.evaluate(t)
    straight = np.abs(np.mod(t + 0.15, 0.3) - 0.15) > tr / 2 + 1e-9  # off the frame's ends
    up = np.mod(t, 0.6) < 0.3
    np.testing.assert_allclose(o[straight & up, 1, 1], v, rtol=1e-12)
    np.testing.assert_allclose(o[straight & ~up, 1, 1], -v, rtol=1e-12)
    assert o[:, 0, 1].min() == pytest.approx(20e-6, abs=1e-15)
    assert o[:, 0, 1].max() == pytest.approx(70e-6, abs=1e-15)
    np.testing.assert_allclose(  # to rounding: the frame's period is 6 * (2 / 20)
        o[:, :, 1], TriangleScan(20e-6, 70e-6, 0.6, tr).evaluate(t)[:, :, 0], rtol=1e-12,
        atol=1e-12 * np.abs(o[:, 2, 1]).max())


def test_raster_shortest_stepped_smoothing_is_finite() -> None:
    """At ``smoothing = sqrt(tiny)`` (the bound) ``smoothing**2`` is the smallest normal
    float64 and StepSequence's ``dl / T**2`` stays finite: at the vertices (the ends
    ``sigma = 0`` of the slow axis's transitions, where it multiplies 0) the
    acceleration is 0, not ``inf * 0 = NaN`` as it was below the bound."""
    tr = math.sqrt(np.finfo(np.float64).tiny)
    assert tr * tr == np.finfo(np.float64).tiny
    r = Raster(0.0, 1e-300, 0.0, 1e-200, lines=4, line_rate=10.0, smoothing=tr)
    o = r.evaluate(0.05 * np.arange(16))  # every vertex of a period
    assert np.isfinite(o).all() and not o[:, 2, 1].any()


def test_raster_without_smoothing_steps_at_the_vertices() -> None:
    r = _raster(smoothing=0.0)
    t = np.array([0.0499, 0.0501, 0.0999, 0.1001])
    o = r.evaluate(t)
    np.testing.assert_allclose(o[:, 0, 1], [20e-6, 30e-6, 30e-6, 40e-6], rtol=1e-15)
    assert not o[:, 1:, 1].any()


# ---- Spiral --------------------------------------------------------------------------
def _spiral(frequency: float = 10.0) -> Spiral:
    return Spiral(5e-6, -3e-6, 10e-6, 50e-6, duration=2.0, frequency=frequency, phase=0.3)


def test_spiral_is_archimedean_at_constant_angular_velocity() -> None:
    """Radius ``r0 + (r1 - r0) t / T``, angle ``omega t + phase``: the distance from the
    centre, the angle, the speed ``sqrt(r'^2 + r^2 omega^2)`` and the acceleration
    ``|a|^2 = (r omega^2)^2 + (2 r' omega)^2`` (r'' = 0), at every time."""
    s = _spiral()
    T, w = 2.0, 2 * math.pi * 10.0
    rate = 40e-6 / T
    assert s.turns == 20.0 and s.pitch == pytest.approx(2e-6, rel=1e-14)
    t = np.linspace(0.0, T, 20_001)
    o = s.evaluate(t)
    dx, dy = o[:, 0, 0] - 5e-6, o[:, 0, 1] + 3e-6
    r = 10e-6 + rate * t
    np.testing.assert_allclose(np.hypot(dx, dy), r, rtol=1e-13)
    ang = np.unwrap(np.arctan2(dy, dx))
    np.testing.assert_allclose(ang - ang[0], w * t, rtol=0, atol=1e-9)
    assert ang[0] == pytest.approx(0.3, abs=1e-14)
    np.testing.assert_allclose(np.hypot(o[:, 1, 0], o[:, 1, 1]),
                               np.sqrt(rate**2 + (r * w) ** 2), rtol=1e-13)
    np.testing.assert_allclose(np.hypot(o[:, 2, 0], o[:, 2, 1]),
                               np.hypot(r * w**2, 2 * rate * w), rtol=1e-13)
    # x at t = 0 and at t = T (the whole turns bring the angle back to the phase)
    end = s.evaluate(np.array([0.0, T]))
    np.testing.assert_allclose(end[:, 0, 0], 5e-6 + np.array([10e-6, 50e-6]) * math.cos(0.3),
                               rtol=1e-12)


def test_spiral_rows_integrate_and_the_circle_goes_on() -> None:
    s = _spiral()
    _integrates_2d(s, np.linspace(0.0, 2.0, 1_000_001))
    # past T the radius stays r1 (and before 0 it is r0): circles at omega
    w = 2 * math.pi * 10.0
    for t, radius in ((np.linspace(2.001, 2.5, 500), 50e-6),
                      (np.linspace(-0.5, -1e-3, 500), 10e-6)):
        o = s.evaluate(t)
        np.testing.assert_allclose(np.hypot(o[:, 0, 0] - 5e-6, o[:, 0, 1] + 3e-6), radius,
                                   rtol=1e-13)
        np.testing.assert_allclose(np.hypot(o[:, 1, 0], o[:, 1, 1]), radius * w, rtol=1e-13)


def test_spiral_velocity_jumps_by_the_radial_rate_at_both_ends() -> None:
    """Outside ``[0, T]`` the radius is held, so at ``t = 0`` and ``t = T`` only the
    radial part ``rdot (cos theta, sin theta)``, ``rdot = (r1 - r0) / T``, of the
    velocity switches: ``v(0) - v(0^-)`` and ``v(T) - v(T^+)`` are that vector (length
    ``|r1 - r0| / T``, pointing outwards).  One-sided values at ``-+ dt``: the circular
    part moves by at most its acceleration ``r omega^2`` times ``dt``."""
    s = _spiral()
    T, w, rate, dt = 2.0, 2 * math.pi * 10.0, 40e-6 / 2.0, 1e-12
    for t_end, side, radius in ((0.0, -dt, 10e-6), (T, dt, 50e-6)):
        o = s.evaluate(np.array([t_end, t_end + side]))
        jump = o[0, 1] - o[1, 1]
        th = w * t_end + 0.3
        tol = radius * w**2 * dt + 8 * float(np.spacing(radius * w))
        np.testing.assert_allclose(jump, rate * np.array([math.cos(th), math.sin(th)]),
                                   rtol=0, atol=tol)
        assert np.hypot(*jump) == pytest.approx(abs(50e-6 - 10e-6) / T, abs=2 * tol)


def test_spiral_direction_and_inward() -> None:
    """A negative frequency turns clockwise (``x y' - y x' < 0`` about the centre);
    ``r1 < r0`` spirals inwards."""
    t = np.linspace(0.0, 1.0, 1001)
    for f, sign in ((10.0, 1.0), (-10.0, -1.0)):
        o = Spiral(0.0, 0.0, 10e-6, 50e-6, 1.0, f).evaluate(t)
        cross = o[:, 0, 0] * o[:, 1, 1] - o[:, 0, 1] * o[:, 1, 0]
        assert np.all(sign * cross > 0)
    o = Spiral(0.0, 0.0, 50e-6, 0.0, 1.0, 5.0).evaluate(np.array([0.0, 0.5, 1.0]))
    np.testing.assert_allclose(np.hypot(o[:, 0, 0], o[:, 0, 1]), [50e-6, 25e-6, 0.0],
                               rtol=1e-13, atol=1e-20)


# ---- Lissajous -----------------------------------------------------------------------
def test_lissajous_is_two_sines() -> None:
    r = Lissajous(100e-6, 150e-6, 40e-6, 30e-6, fx=3.0, fy=2.0, px=0.5, py=-1.0)
    t = np.linspace(0.0, 2.0, 2001)
    o = r.evaluate(t)
    wx, wy = 6 * math.pi, 4 * math.pi
    np.testing.assert_allclose(o[:, 0, 0], 100e-6 + 40e-6 * np.sin(wx * t + 0.5), rtol=1e-14)
    np.testing.assert_allclose(o[:, 0, 1], 150e-6 + 30e-6 * np.sin(wy * t - 1.0), rtol=1e-14)
    np.testing.assert_allclose(o[:, 1, 0], 40e-6 * wx * np.cos(wx * t + 0.5), rtol=1e-12,
                               atol=1e-15)
    np.testing.assert_allclose(o[:, 2, 1], -30e-6 * wy**2 * np.sin(wy * t - 1.0), rtol=1e-12,
                               atol=1e-13)
    # each coordinate is the one-term MultiSine, to the bit
    np.testing.assert_array_equal(o[:, :, 0], MultiSine(100e-6, [40e-6], [wx], [0.5])
                                  .evaluate(t)[:, :, 0])
    # fx / fy = 3 / 2: the figure repeats after 1 s
    np.testing.assert_allclose(r.evaluate(t + 1.0), o, rtol=1e-9, atol=1e-15)
    _integrates_2d(r, np.linspace(0.0, 1.0, 500_001))


# ---- validation ----------------------------------------------------------------------
RASTER = {"x_low": 0.0, "x_high": 1e-4, "y_low": 0.0, "y_high": 1e-4, "lines": 4,
          "line_rate": 10.0}
SPIRAL = {"cx": 0.0, "cy": 0.0, "r0": 0.0, "r1": 1e-4, "duration": 1.0, "frequency": 5.0}
LISSAJOUS = {"cx": 0.0, "cy": 0.0, "ax": 1e-5, "ay": 1e-5, "fx": 3.0, "fy": 2.0}


@pytest.mark.parametrize(("cls", "base", "change", "match"), [
    (Raster, RASTER, {"x_high": 0.0}, "x_low must be < x_high"),
    (Raster, RASTER, {"y_low": 2e-4}, "y_low must be < y_high"),
    (Raster, RASTER, {"lines": 1}, "lines must be >= 2"),
    (Raster, RASTER, {"line_rate": 0.0}, "line_rate must be > 0"),
    (Raster, RASTER, {"smoothing": 0.2}, r"smoothing must be <= 1 / line_rate = 0.1 s"),
    (Raster, RASTER, {"smoothing": -1.0}, "smoothing must be >= 0"),
    (Raster, RASTER, {"slow": "zigzag"}, r"slow must be one of \('stepped', 'ramped'\)"),
    (Raster, RASTER, {"x_low": math.nan}, "x_low must be finite"),
    (Raster, RASTER, {"lines": 2_000_000}, "lines must be <= 1000000"),
    (Raster, RASTER, {"line_rate": 1e-310}, "frame's period"),
    (Raster, RASTER, {"smoothing": 1e-320, "slow": "ramped"},
     "must keep the raster, its velocity and its"),
    (Raster, RASTER, {"smoothing": 1e-163, "y_high": 1e-200},
     r"smoothing must be 0 or >= 1.49\d+e-154 s with slow='stepped'"),
    (Raster, RASTER, {"smoothing": 1e-320}, "smoothing must be 0 or >= "),
    (Raster, RASTER, {"x_low": -1e308, "x_high": 1e308}, "must keep the raster"),
    (Spiral, SPIRAL, {"r0": -1e-6}, "r0 must be >= 0"),
    (Spiral, SPIRAL, {"duration": 0.0}, "duration must be > 0"),
    (Spiral, SPIRAL, {"frequency": 0.0}, "frequency must be nonzero"),
    (Spiral, SPIRAL, {"frequency": 1e200}, "must keep the spiral, its velocity and its"),
    (Spiral, SPIRAL, {"duration": 1e-320}, "must keep the spiral"),
    (Spiral, SPIRAL, {"cx": math.inf}, "cx must be finite"),
    (Lissajous, LISSAJOUS, {"fx": 0.0}, "fx must be > 0"),
    (Lissajous, LISSAJOUS, {"fy": -1.0}, "fy must be > 0"),
    (Lissajous, LISSAJOUS, {"ax": math.nan}, "ax must be finite"),
    (Lissajous, LISSAJOUS, {"ay": 1e300, "fy": 1e200},
     "cy, ay and fy must keep the coordinate, its velocity and its acceleration within"),
])
def test_bad_parameters(cls, base, change, match: str) -> None:
    with pytest.raises(ParameterError, match=match):
        cls(**{**base, **change})


# ---- through the loop ----------------------------------------------------------------
def _slow_raster(slow: str) -> Raster:
    return Raster(10e-6, 110e-6, 20e-6, 70e-6, lines=6, line_rate=4.0, smoothing=0.02,
                  slow=slow)


def _xy_pi_loop(ref: Reference, kp: float, ki: float, n: int,
                Ts: float = 1e-3) -> np.ndarray:
    """The same loop as a linear recursion: the XY stage ``M X'' + C X' + K X = Gamma
    u`` (``xy_stage()``'s defaults) held over each period and discretised exactly
    (``expm``), ``e_k = r_k - X_k``, ``u_k = kp e_k + ki Ts sum_{j<=k} e_j``; the
    positions ``X_k`` at the ticks."""
    m, c, k, kappa = 2.0, 3000.0, 7e4, 0.05
    a = np.zeros((6, 6))
    a[:2, 2:4] = np.eye(2)
    a[2:4, :2], a[2:4, 2:4] = -k / m * np.eye(2), -c / m * np.eye(2)
    a[2:4, 4:] = np.array([[1.0, kappa], [kappa, 1.0]]) / m
    e = expm(a * Ts)
    ad, bd = e[:4, :4], e[:4, 4:]
    r = ref.evaluate(np.arange(n) * Ts)[:, 0, :]
    s, integral, x = np.zeros(4), np.zeros(2), np.empty((n, 2))
    for i in range(n):
        x[i] = s[:2]
        err = r[i] - s[:2]
        integral = integral + Ts * err
        s = ad @ s + bd @ (kp * err + ki * integral)
    return x


@pytest.mark.parametrize("ref", [
    _slow_raster("stepped"), _slow_raster("ramped"), _spiral(1.0),
    Lissajous(50e-6, 50e-6, 20e-6, 20e-6, fx=1.0, fy=1.5),
], ids=["raster-stepped", "raster-ramped", "spiral", "lissajous"])
def test_two_coordinate_references_run_on_the_xy_stage(ref: Reference) -> None:
    """Each runs through ``simulate`` on the XY stage (the compiled loop), and the run is
    the linear loop's exact recursion (:func:`_xy_pi_loop`) to RK4's error: per step
    ``(h lambda)^5 / 120`` of the fastest mode (``lambda = -1476 1/s``, the faster root
    of ``s^2 + (c/m) s + k/m``; ``h = Ts / 10``), remembered over about
    ``1 / (1 - e^{h lambda})`` steps: 4.3e-6, here of the position scale.  Behaviour:
    the loop follows, its late RMS error below a fifth of the reference's RMS about its
    mean (what standing still at the centre would give)."""
    res = simulate(xy_stage(), LinearFeedback(kp=2e5, ki=2e7, n_coords=2), ref, 2.0)
    assert res.params["engine"] == "compiled" and res.reference.shape == (2000, 2)
    np.testing.assert_array_equal(res.reference, ref.evaluate(res.t)[:, 0, :])
    lam = -750.0 - math.sqrt(750.0**2 - 3.5e4)
    hl = 1e-4 * abs(lam)
    rk4 = hl**5 / 120 / (1 - math.exp(-hl))
    assert 4e-6 < rk4 < 4.5e-6
    np.testing.assert_allclose(res.x, _xy_pi_loop(ref, 2e5, 2e7, 2000), rtol=0,
                               atol=rk4 * np.abs(res.x).max())
    late = res.t >= 0.2
    still = np.std(res.reference[late], axis=0)
    assert np.all(np.sqrt(np.mean(res.error[late] ** 2, axis=0)) < 0.2 * still)
