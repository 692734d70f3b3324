"""Reference trajectories, evaluated with their derivatives at the sample times."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import cast

import numpy as np

from piezodob._c import _reference
from piezodob._validation import (
    as_finite_1d,
    check_finite,
    check_int,
    check_nonnegative,
    check_positive,
    describe,
)
from piezodob.errors import DataError, ParameterError

__all__ = ["RASTER_MAX_LINES", "RASTER_SLOW_MODES", "SAMPLED_DERIVATIVES", "Constant",
           "Lissajous", "MultiSine", "Raster", "Reference", "Sampled", "Spiral", "StepSequence",
           "TriangleScan"]

#: How :class:`Sampled` estimates the derivatives of its samples.
SAMPLED_DERIVATIVES = ("central", "filtered", "none")


def _require_finite(bounds: tuple[float, ...], names: str, what: str) -> None:
    """Refuse parameters (``names``) whose bounds on ``what``, its velocity and its
    acceleration (and, as a fourth, the squared angular rate) are not finite."""
    if not np.isfinite(bounds).all():
        extra = f" (omega^2 {bounds[3]!r})" if len(bounds) > 3 else ""
        raise ParameterError(
            f"{names} must keep {what}, its velocity and its acceleration within float64; "
            f"bounds {bounds[0]!r}, {bounds[1]!r}, {bounds[2]!r}{extra}")


class Reference:
    """Base of references: ``evaluate(t)`` returns ``(len(t), order + 1, n_coords)``
    (rows: value, first derivative, ... ; SI units)."""

    order: int = 2
    n_coords: int = 1

    def evaluate(self, t: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        """Reference and derivatives at times ``t``."""
        raise NotImplementedError


@dataclass(frozen=True, eq=False)
class MultiSine(Reference):
    """``x_d(t) = offset + sum_i a_i sin(omega_i t + phi_i)`` (one coordinate).

    The paper's ``150 + 120 sin 3t`` µm is ``MultiSine(150e-6, [120e-6], [3.0])``.

    Parameters
    ----------
    offset : float
        Constant part [m].
    amplitudes, omegas : array_like
        Amplitudes [m] and angular frequencies [rad/s], same length.
    phases : array_like, optional
        Phases [rad]; default zeros.
    """

    offset: float
    amplitudes: np.ndarray
    omegas: np.ndarray
    phases: np.ndarray | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "offset", check_finite("offset", self.offset))
        a = as_finite_1d("amplitudes", self.amplitudes, min_length=0, error=ParameterError)
        w = as_finite_1d("omegas", self.omegas, min_length=0, error=ParameterError)
        ph = (np.zeros_like(a) if self.phases is None else
              as_finite_1d("phases", self.phases, min_length=0, error=ParameterError))
        if not (a.shape == w.shape == ph.shape):
            raise ParameterError(
                f"amplitudes, omegas and phases must have the same length, got "
                f"{a.size}, {w.size}, {ph.size}"
            )
        with np.errstate(over="ignore", invalid="ignore"):  # 0 * inf: NaN, refused below
            bounds = (abs(self.offset) + float(np.sum(np.abs(a))),
                      float(np.sum(np.abs(a * w))), float(np.sum(np.abs(a * w**2))))
        _require_finite(bounds, "amplitudes and omegas", "the reference")
        object.__setattr__(self, "amplitudes", a)
        object.__setattr__(self, "omegas", w)
        object.__setattr__(self, "phases", ph)

    @property
    def peak_to_peak(self) -> float:
        """Upper bound ``2 sum |a_i|`` of the peak-to-peak range [m]."""
        return float(2.0 * np.sum(np.abs(self.amplitudes)))

    def evaluate(self, t: np.ndarray) -> np.ndarray:
        """``(N, 3, 1)``: value, velocity, acceleration."""
        t = np.require(t, np.float64, ["C", "A"]).ravel()  # the kernel's layout
        out = np.empty((t.size, 3, 1))
        _reference.multisine(t, self.offset, self.amplitudes, self.omegas,
                             cast(np.ndarray, self.phases), out)
        return out


@dataclass(frozen=True, eq=False)
class Constant(Reference):
    """A constant reference (derivatives zero), any number of coordinates.

    Parameters
    ----------
    value : array_like
        The set point(s).
    order : int, default 2
        Order of the plant (number of derivative rows is ``order + 1``).
    """

    value: np.ndarray
    order: int = 2

    def __post_init__(self) -> None:
        v = as_finite_1d("value", np.atleast_1d(self.value), error=ParameterError)
        object.__setattr__(self, "value", v)
        object.__setattr__(self, "order", check_int("order", self.order, minimum=1))

    @property
    def n_coords(self) -> int:  # type: ignore[override]
        """Number of coordinates."""
        return int(self.value.size)

    def evaluate(self, t: np.ndarray) -> np.ndarray:
        """``(N, order + 1, n_coords)``."""
        out = np.zeros((np.size(t), self.order + 1, self.value.size))
        out[:, 0, :] = self.value
        return out


@dataclass(frozen=True, eq=False)
class Sampled(Reference):
    """A reference given by its samples at the tick times ``k Ts`` (one coordinate).

    Past the last sample the last value is held (and before ``t = 0`` the first).  The
    derivatives the controllers get (their laws use ``x_d'`` and ``x_d''``) are
    estimated as ``derivatives`` says:

    ``"central"`` (default)
        Second-order central differences of the samples (``numpy.gradient``): exact to
        ``O(Ts^2)`` for smooth samples, but a step of height ``h`` becomes a velocity
        of ``h / (2 Ts)`` on the two ticks around it.
    ``"filtered"``
        The central differences of the samples low-passed forward and backward (zero
        phase; a second-order Butterworth at ``bandwidth`` rad/s, applied twice): a
        step's velocity is spread over about ``1 / bandwidth`` and still integrates to
        the step.  The value row stays the samples.
    ``"none"``
        Zero derivatives.

    Parameters
    ----------
    values : array_like, shape (N,)
        ``x_d(k Ts)`` [m].
    Ts : float
        Sampling period [s].
    derivatives : {"central", "filtered", "none"}, default "central"
        How the derivatives are estimated.
    bandwidth : float, optional
        Cut-off of ``"filtered"`` [rad/s], in ``(0, pi / Ts)``.

    Examples
    --------
    >>> import numpy as np
    >>> step = np.r_[np.zeros(5), np.full(5, 20e-6)]
    >>> Sampled(step, 1e-3).evaluate(np.arange(10) * 1e-3)[3:7, 1, 0]  # m/s
    array([0.  , 0.01, 0.01, 0.  ])
    """

    values: np.ndarray
    Ts: float = 1e-3
    derivatives: str = "central"
    bandwidth: float | None = None

    def __post_init__(self) -> None:
        v = as_finite_1d("values", self.values, min_length=2, error=ParameterError)
        object.__setattr__(self, "values", v)
        ts = check_finite("Ts", self.Ts)
        if ts <= 0:
            raise ParameterError(f"Ts must be > 0, got {ts!r}")
        object.__setattr__(self, "Ts", ts)
        if self.derivatives not in SAMPLED_DERIVATIVES:
            raise ParameterError(f"derivatives must be one of {SAMPLED_DERIVATIVES}, got "
                                 f"{self.derivatives!r}")
        if self.derivatives == "filtered":
            if self.bandwidth is None:
                raise ParameterError("derivatives='filtered': a bandwidth is needed [rad/s]")
            bw = check_finite("bandwidth", self.bandwidth)
            if not 0.0 < bw < math.pi / ts:
                raise ParameterError(f"bandwidth must be in (0, pi / Ts) = (0, "
                                     f"{math.pi / ts:g}) rad/s, got {bw!r}")
            object.__setattr__(self, "bandwidth", bw)

    def _derivatives(self) -> tuple[np.ndarray, np.ndarray]:
        x = self.values
        if self.derivatives == "none":
            return np.zeros(x.size), np.zeros(x.size)
        if self.derivatives == "filtered":
            from scipy.signal import butter, sosfiltfilt

            sos = butter(2, float(cast(float, self.bandwidth)) * self.Ts / math.pi,
                         output="sos")
            x = sosfiltfilt(sos, x, padlen=min(x.size - 1, 3 * (2 * len(sos) + 1)))
        with np.errstate(over="ignore", invalid="ignore"):  # a tiny Ts: non-finite rows,
            v1 = np.gradient(x, self.Ts)                     # refused by the simulator
            v2 = np.gradient(v1, self.Ts)
        return v1, v2

    def evaluate(self, t: np.ndarray) -> np.ndarray:
        """``(N, 3, 1)``: value, velocity, acceleration at the ticks nearest ``t``."""
        tt = np.asarray(t, dtype=np.float64)
        if np.isnan(tt).any():
            raise DataError("t must not contain NaN")
        with np.errstate(over="ignore"):  # a huge t / Ts is clipped to the last sample
            k = np.rint(tt / self.Ts)
        # before t = 0 the first sample, past the end the last one is held
        idx = np.clip(k, 0, self.values.size - 1).astype(int)
        v1, v2 = self._derivatives()
        out = np.empty((idx.size, 3, 1))
        out[:, 0, 0] = self.values[idx]
        out[:, 1, 0] = v1[idx]
        out[:, 2, 0] = v2[idx]
        return out


@dataclass(frozen=True, eq=False)
class TriangleScan(Reference):
    r"""A periodic triangle scan between ``low`` and ``high`` with smoothed turnarounds.

    The scan starts at ``low`` at rest, at ``t = 0``, the centre of a turnaround.  Each
    turnaround lasts ``smoothing`` (``T_r``) and is centred on a vertex of the
    triangle; in it the velocity turns as a sine, ``x' = \pm v \sin(\pi s / T_r)``
    (``s`` the time from the vertex), so the acceleration is continuous (peak
    ``\pi v / T_r`` at the vertex, zero where the straight segments start) and the scan
    reaches exactly ``low`` and ``high``.  The straight segments run at

    .. math:: v = \frac{\mathrm{high} - \mathrm{low}}{P/2 - T_r + 2 T_r / \pi},

    ``P`` the period (``T_r = 0``: the plain triangle, ``v = 2 (high - low) / P``).

    Parameters
    ----------
    low, high : float
        Turning points [m], ``low < high``.
    period : float
        Period [s], > 0 (one rise and one fall).
    smoothing : float, default 0
        Turnaround duration [s], ``0 <= smoothing <= period / 2``.
    """

    low: float
    high: float
    period: float
    smoothing: float = 0.0

    def __post_init__(self) -> None:
        lo = check_finite("low", self.low)
        hi = check_finite("high", self.high)
        if not lo < hi:
            raise ParameterError(f"low must be < high, got {lo!r} and {hi!r}")
        P = check_finite("period", self.period)
        if not P > 0:
            raise ParameterError(f"period must be > 0, got {P!r}")
        tr = check_nonnegative("smoothing", self.smoothing)
        if tr > P / 2:
            raise ParameterError(f"smoothing must be <= period / 2 = {P / 2!r}, got {tr!r}")
        for name, value in (("low", lo), ("high", hi), ("period", P), ("smoothing", tr)):
            object.__setattr__(self, name, value)

    @property
    def peak_to_peak(self) -> float:
        """``high - low`` [m]."""
        return self.high - self.low

    @property
    def speed(self) -> float:
        """Speed ``v`` of the straight segments [m/s]."""
        P, tr = self.period, self.smoothing
        return (self.high - self.low) / (P / 2 - tr + 2 * tr / np.pi)

    @property
    def linear_fraction(self) -> float:
        """Central fraction of each line (half period) where the scan runs straight at
        :attr:`speed`: ``1 - 2 smoothing / period`` (a turnaround takes ``smoothing / 2``
        of each line it ends or starts)."""
        return 1.0 - 2.0 * self.smoothing / self.period

    def evaluate(self, t: np.ndarray) -> np.ndarray:
        """``(N, 3, 1)``: value, velocity, acceleration."""
        t = np.asarray(t, dtype=np.float64)
        P, tr, v = self.period, self.smoothing, self.speed
        tau = np.mod(t, P)
        rising = tau < P / 2
        u = np.where(rising, tau, P - tau)  # the fall mirrors the rise
        x = self.low + v * tr / np.pi + v * (u - tr / 2)
        xd = np.full_like(u, v)
        xdd = np.zeros_like(u)
        if tr > 0:
            for vertex, base, sign in ((0.0, self.low, 1.0), (P / 2, self.high, -1.0)):
                s = u - vertex
                near = np.abs(s) <= tr / 2
                arg = np.pi * s[near] / tr
                x[near] = base + sign * v * tr / np.pi * (1.0 - np.cos(arg))
                xd[near] = sign * v * np.sin(arg)
                xdd[near] = sign * v * np.pi / tr * np.cos(arg)
        out = np.empty((t.size, 3, 1))
        out[:, 0, 0] = x
        out[:, 1, 0] = np.where(rising, xd, -xd)
        out[:, 2, 0] = xdd
        return out


@dataclass(frozen=True, eq=False)
class StepSequence(Reference):
    r"""Set points held for ``dwell`` each, joined by minimum-jerk transitions.

    ``x_d = l_0`` from ``t = 0``; at ``t_i = i \cdot dwell`` (``i >= 1``) the reference
    moves from ``l_{i-1}`` to ``l_i`` in ``rise_time`` ``T`` along
    ``l_{i-1} + (l_i - l_{i-1}) (10 \sigma^3 - 15 \sigma^4 + 6 \sigma^5)``,
    ``\sigma = (t - t_i) / T`` (zero velocity and acceleration at both ends; peak
    velocity ``1.875 |\Delta l| / T``, peak acceleration ``5.77 |\Delta l| / T^2``);
    after the last transition the last level is held.  ``rise_time = 0``: steps.

    Parameters
    ----------
    levels : array_like
        Set points [m], at least one.
    dwell : float
        Time between the starts of two transitions [s], > 0.
    rise_time : float, default 0
        Transition time [s], ``0 <= rise_time <= dwell``.
    """

    levels: np.ndarray
    dwell: float
    rise_time: float = 0.0

    def __post_init__(self) -> None:
        lv = as_finite_1d("levels", self.levels, min_length=1, error=ParameterError)
        d = check_finite("dwell", self.dwell)
        if not d > 0:
            raise ParameterError(f"dwell must be > 0, got {d!r}")
        tr = check_nonnegative("rise_time", self.rise_time)
        if tr > d:
            raise ParameterError(f"rise_time must be <= dwell = {d!r}, got {tr!r}")
        object.__setattr__(self, "levels", lv)
        object.__setattr__(self, "dwell", d)
        object.__setattr__(self, "rise_time", tr)

    @property
    def peak_to_peak(self) -> float:
        """``max(levels) - min(levels)`` [m]."""
        return float(np.ptp(self.levels))

    def evaluate(self, t: np.ndarray) -> np.ndarray:
        """``(N, 3, 1)``: value, velocity, acceleration."""
        t = np.asarray(t, dtype=np.float64)
        lv, d, T = self.levels, self.dwell, self.rise_time
        with np.errstate(over="ignore", invalid="ignore"):
            i = np.clip(np.floor(t / d), 0, lv.size - 1).astype(np.int64)
        out = np.zeros((t.size, 3, 1))
        out[:, 0, 0] = lv[i]
        if T > 0 and lv.size > 1:
            moving = (i >= 1) & (t - i * d < T)
            j = i[moving]
            a, b = lv[j - 1], lv[j]
            sg = (t[moving] - j * d) / T
            dl = b - a
            out[moving, 0, 0] = a + dl * sg**3 * (10 - 15 * sg + 6 * sg**2)
            out[moving, 1, 0] = dl / T * 30 * sg**2 * (1 - sg) ** 2
            out[moving, 2, 0] = dl / T**2 * 60 * sg * (1 - sg) * (1 - 2 * sg)
        return out


# ---- scanning references (issue 25, item 4) ------------------------------------------
#: How :class:`Raster` moves its slow axis between lines.
RASTER_SLOW_MODES = ("stepped", "ramped")
#: Most lines of a :class:`Raster` frame (its slow axis holds ``2 lines`` levels).
RASTER_MAX_LINES = 1_000_000
#: Shortest nonzero ``smoothing`` of a stepped :class:`Raster` [s]: StepSequence's
#: acceleration divides by ``smoothing**2``, which below this underflows (to a
#: subnormal or 0, and ``inf * 0 = NaN`` at a transition's ends).
_MIN_STEPPED_SMOOTHING = float(np.sqrt(np.finfo(np.float64).tiny))


@dataclass(frozen=True, eq=False)
class Raster(Reference):
    r"""A serpentine raster scan of two coordinates: a triangle on ``x``, lines on ``y``.

    A *line* is one sweep of the fast axis, from one turning point to the other (the
    trace and the retrace are two lines).  The fast axis ``x`` is the
    :class:`TriangleScan` from ``x_low`` to ``x_high`` with period
    ``P = 2 / line_rate`` and turnarounds of ``smoothing`` ``T_r``: it starts at
    ``x_low`` at ``t = 0`` and line ``i`` runs from the vertex at ``i P / 2`` to the one
    at ``(i + 1) P / 2``.  A *frame* is ``lines`` lines; the slow axis ``y`` goes up
    one frame from ``y_low`` to ``y_high``, then down the next frame, and so on (the
    raster is periodic with period ``lines * P``):

    ``slow="stepped"`` (default)
        Line ``i`` is held at ``y_{j(i)} = y_low + j(i) (y_high - y_low) / (lines - 1)``,
        ``j(i) = i mod (2 lines)`` on the way up and ``2 lines - 1 - (i mod (2 lines))``
        on the way down (the first and last line of a frame are traced twice, once in each
        direction).  Between two lines ``y`` moves by the
        :class:`StepSequence` minimum-jerk transition that fills the fast axis's
        turnaround, ``[i P / 2 - T_r / 2, i P / 2 + T_r / 2]``; so ``y`` is constant
        wherever ``x`` runs straight.  ``smoothing = 0``: ``y`` jumps at the vertices
        (no derivatives).
    ``slow="ramped"``
        ``y`` is the :class:`TriangleScan` from ``y_low`` to ``y_high`` with period
        ``lines * P`` and the same turnarounds ``T_r``: a constant slow speed
        ``(y_high - y_low) / (lines P / 2 - T_r + 2 T_r / pi)`` except in the
        turnarounds at the frame's ends, which coincide with turnarounds of ``x``.

    The derivation is in ``docs/theory.md`` §12.  The straight
    part of each line is its central fraction :attr:`linear_fraction`; pass a
    ``usable`` at most that to :func:`piezodob.experiments.scan_metrics.line_metrics`
    (with ``period=`` :attr:`period`).

    Parameters
    ----------
    x_low, x_high : float
        Turning points of the fast axis [m], ``x_low < x_high``.
    y_low, y_high : float
        First and last line of the slow axis [m], ``y_low < y_high``.
    lines : int
        Lines per frame, ``2 <= lines <=`` :data:`RASTER_MAX_LINES`.
    line_rate : float
        Lines per second [Hz], ``> 0`` (an AFM "scan rate" of ``f`` Hz, trace plus
        retrace, is ``line_rate = 2 f``).
    smoothing : float, default 0
        Turnaround duration ``T_r`` of the fast axis [s], ``0 <= smoothing <=
        1 / line_rate`` (the duration of a line); for ``slow="stepped"`` either 0 or at
        least ``sqrt`` of the smallest normal float64, 1.49e-154 s (the slow axis's
        acceleration divides by ``smoothing**2``).
    slow : {"stepped", "ramped"}, default "stepped"
        How the slow axis moves (above).

    Examples
    --------
    >>> r = Raster(0.0, 100e-6, 0.0, 50e-6, lines=6, line_rate=20.0, smoothing=5e-3)
    >>> r.period, r.linear_fraction, r.line_pitch
    (0.1, 0.9, 1e-05)
    >>> r.evaluate([0.025, 0.075, 0.125])[:, 0, :] * 1e6  # mid-line positions [um]
    array([[50.,  0.],
           [50., 10.],
           [50., 20.]])
    """

    x_low: float
    x_high: float
    y_low: float
    y_high: float
    lines: int
    line_rate: float
    smoothing: float = 0.0
    slow: str = "stepped"

    @property
    def n_coords(self) -> int:  # type: ignore[override]
        """Number of coordinates: 2 (``x``, ``y``)."""
        return 2

    def __post_init__(self) -> None:
        for lo_name, hi_name in (("x_low", "x_high"), ("y_low", "y_high")):
            lo = check_finite(lo_name, getattr(self, lo_name))
            hi = check_finite(hi_name, getattr(self, hi_name))
            if not lo < hi:
                raise ParameterError(f"{lo_name} must be < {hi_name}, got {lo!r} and {hi!r}")
            object.__setattr__(self, lo_name, lo)
            object.__setattr__(self, hi_name, hi)
        object.__setattr__(self, "lines", check_int("lines", self.lines, minimum=2,
                                                    maximum=RASTER_MAX_LINES))
        rate = check_positive("line_rate", self.line_rate)
        tr = check_nonnegative("smoothing", self.smoothing)
        if not np.isfinite(2.0 / rate * self.lines):
            raise ParameterError(f"line_rate must keep the frame's period lines * 2 / "
                                 f"line_rate finite, got {rate!r}")
        if tr > 1.0 / rate:
            raise ParameterError(f"smoothing must be <= 1 / line_rate = {1.0 / rate!r} s "
                                 f"(the duration of a line), got {tr!r}")
        if self.slow not in RASTER_SLOW_MODES:
            raise ParameterError(f"slow must be one of {RASTER_SLOW_MODES}, got "
                                 f"{describe(self.slow)}")
        if self.slow == "stepped" and 0.0 < tr < _MIN_STEPPED_SMOOTHING:
            raise ParameterError(
                f"smoothing must be 0 or >= {_MIN_STEPPED_SMOOTHING!r} s with slow='stepped' "
                "(the slow axis's acceleration divides by smoothing**2, which must not "
                f"underflow float64), got {tr!r}")
        object.__setattr__(self, "line_rate", rate)
        object.__setattr__(self, "smoothing", tr)
        with np.errstate(over="ignore", invalid="ignore"):
            vx = self.fast_axis().speed
            # the slow axis's peak speed: its ramp, or 1.875 pitch / Tr in a step (whose
            # peak acceleration, 5.77 pitch / Tr^2, is below pi times that over Tr)
            vy = (self._slow_ramp().speed if self.slow == "ramped"
                  else 1.875 * self.line_pitch / tr if tr > 0 else 0.0)
            bounds = (max(abs(self.x_low), abs(self.x_high), abs(self.y_low), abs(self.y_high),
                          self.x_high - self.x_low, self.y_high - self.y_low),
                      vx + vy, np.pi * (vx + vy) / tr if tr > 0 else 0.0)
        _require_finite(bounds, "x_low, x_high, y_low, y_high, line_rate and smoothing",
                        "the raster")

    @property
    def period(self) -> float:
        """Period ``P = 2 / line_rate`` of the fast axis [s] (two lines)."""
        return 2.0 / self.line_rate

    @property
    def frame_time(self) -> float:
        """Duration of one frame, ``lines / line_rate`` [s]."""
        return self.lines / self.line_rate

    @property
    def linear_fraction(self) -> float:
        """Central fraction of each line where ``x`` runs straight and ``y`` is still
        (stepped) or ramps at its constant speed: ``1 - smoothing * line_rate``, the
        fast axis's :attr:`TriangleScan.linear_fraction`."""
        return self.fast_axis().linear_fraction

    @property
    def line_pitch(self) -> float:
        """Distance between two lines [m]: ``(y_high - y_low) / (lines - 1)`` for the
        stepped slow axis, the slow speed times the line duration for the ramped one."""
        if self.slow == "stepped":
            return (self.y_high - self.y_low) / (self.lines - 1)
        return self._slow_ramp().speed / self.line_rate

    def fast_axis(self) -> TriangleScan:
        """The fast axis as a one-coordinate :class:`TriangleScan`."""
        return TriangleScan(self.x_low, self.x_high, self.period, self.smoothing)

    def _slow_ramp(self) -> TriangleScan:
        return TriangleScan(self.y_low, self.y_high, self.lines * self.period,
                            self.smoothing)

    def _slow_steps(self) -> StepSequence:
        """The stepped slow axis over one period (``2 lines`` lines) as a
        :class:`StepSequence` whose transitions start ``T_r / 2`` before the vertices:
        evaluate it at ``(t + T_r / 2) mod (lines P)``."""
        n = self.lines
        j = np.r_[np.arange(n), np.arange(n)[::-1]]
        levels = self.y_low + j * ((self.y_high - self.y_low) / (n - 1))
        levels[j == n - 1] = self.y_high  # the last line exactly (no rounding of the sum)
        return StepSequence(levels, self.period / 2, self.smoothing)

    def evaluate(self, t: np.ndarray) -> np.ndarray:
        """``(N, 3, 2)``: value, velocity, acceleration of ``x`` and ``y``."""
        t = np.asarray(t, dtype=np.float64).ravel()
        out = np.empty((t.size, 3, 2))
        out[:, :, 0] = self.fast_axis().evaluate(t)[:, :, 0]
        if self.slow == "ramped":
            out[:, :, 1] = self._slow_ramp().evaluate(t)[:, :, 0]
        else:
            s = np.mod(t + self.smoothing / 2, self.lines * self.period)
            out[:, :, 1] = self._slow_steps().evaluate(s)[:, :, 0]
        return out


@dataclass(frozen=True, eq=False)
class Spiral(Reference):
    r"""An Archimedean spiral at constant angular velocity (two coordinates).

    .. math:: x = c_x + r(t) \cos\theta,\quad y = c_y + r(t) \sin\theta,\quad
              \theta = \omega t + \varphi,\quad
              r(t) = r_0 + (r_1 - r_0)\, t / T \ (0 \le t \le T),

    ``omega = 2 pi frequency``: the radius grows (or shrinks) linearly with the angle
    (Archimedean), by the *pitch* ``|r_1 - r_0| / (|frequency| T)`` per turn.  The
    angular velocity is constant, so each coordinate is a sine of slowly varying
    amplitude at one frequency (a narrow band for the loop to track); the linear speed
    ``sqrt(r'^2 + r^2 omega^2)`` grows with the radius.  Before ``t = 0`` the radius
    is ``r_0``, past ``T`` it is ``r_1`` (the circle goes on): the velocity jumps by
    ``|r_1 - r_0| / T`` at both ends.  The derivatives (``r'' = 0`` inside) are in
    ``docs/theory.md`` §12.

    Parameters
    ----------
    cx, cy : float
        Centre [m].
    r0, r1 : float
        Radius at ``t = 0`` and at ``t = duration`` [m], ``>= 0``.
    duration : float
        ``T`` [s], ``> 0``.
    frequency : float
        Revolutions per second [Hz], finite and nonzero (negative: clockwise).
    phase : float, default 0
        ``varphi`` [rad].

    Examples
    --------
    >>> s = Spiral(0.0, 0.0, 0.0, 40e-6, duration=1.0, frequency=10.0)
    >>> s.turns, round(s.pitch * 1e6, 12)  # pitch in um
    (10.0, 4.0)
    """

    cx: float
    cy: float
    r0: float
    r1: float
    duration: float
    frequency: float
    phase: float = 0.0

    @property
    def n_coords(self) -> int:  # type: ignore[override]
        """Number of coordinates: 2 (``x``, ``y``)."""
        return 2

    def __post_init__(self) -> None:
        for name in ("cx", "cy", "phase"):
            object.__setattr__(self, name, check_finite(name, getattr(self, name)))
        for name in ("r0", "r1"):
            object.__setattr__(self, name, check_nonnegative(name, getattr(self, name)))
        object.__setattr__(self, "duration", check_positive("duration", self.duration))
        f = check_finite("frequency", self.frequency)
        if f == 0.0:
            raise ParameterError("frequency must be nonzero (negative: clockwise), got 0.0")
        object.__setattr__(self, "frequency", f)
        with np.errstate(over="ignore", invalid="ignore"):
            w, rmax = abs(self.omega), max(self.r0, self.r1)
            rate = abs(self.r1 - self.r0) / self.duration
            bounds = (max(abs(self.cx), abs(self.cy)) + rmax, rate + rmax * w,
                      2 * rate * w + rmax * w * w, w * w)
        _require_finite(bounds, "cx, cy, r0, r1, duration and frequency", "the spiral")

    @property
    def omega(self) -> float:
        """Angular velocity ``2 pi frequency`` [rad/s]."""
        return 2.0 * np.pi * self.frequency

    @property
    def turns(self) -> float:
        """Revolutions over ``duration``: ``|frequency| T``."""
        return abs(self.frequency) * self.duration

    @property
    def pitch(self) -> float:
        """Radial distance between two turns [m], ``|r_1 - r_0| / turns``."""
        return abs(self.r1 - self.r0) / self.turns

    def evaluate(self, t: np.ndarray) -> np.ndarray:
        """``(N, 3, 2)``: value, velocity, acceleration of ``x`` and ``y``."""
        t = np.asarray(t, dtype=np.float64).ravel()
        T, w = self.duration, self.omega
        rate = (self.r1 - self.r0) / T
        inside = (t >= 0.0) & (t <= T)
        r = self.r0 + rate * np.clip(t, 0.0, T)
        rd = np.where(inside, rate, 0.0)
        th = w * t + self.phase
        c, s = np.cos(th), np.sin(th)
        out = np.empty((t.size, 3, 2))
        out[:, 0, 0] = self.cx + r * c
        out[:, 0, 1] = self.cy + r * s
        out[:, 1, 0] = rd * c - r * w * s
        out[:, 1, 1] = rd * s + r * w * c
        out[:, 2, 0] = -2.0 * rd * w * s - r * w**2 * c
        out[:, 2, 1] = 2.0 * rd * w * c - r * w**2 * s
        return out


@dataclass(frozen=True, eq=False)
class Lissajous(Reference):
    r"""A Lissajous scan: one sine per coordinate (two coordinates).

    .. math:: x = c_x + a_x \sin(\omega_x t + p_x),\qquad
              y = c_y + a_y \sin(\omega_y t + p_y),\qquad \omega = 2 \pi f.

    Each coordinate is a one-term :class:`MultiSine` (the same closed form and C
    kernel).  With ``f_x / f_y = p / q`` in lowest terms the figure repeats every
    ``p / f_x`` seconds.

    Parameters
    ----------
    cx, cy : float
        Centre [m].
    ax, ay : float
        Amplitudes [m].
    fx, fy : float
        Frequencies [Hz], ``> 0``.
    px, py : float, default 0
        Phases [rad].

    Examples
    --------
    >>> r = Lissajous(0.0, 0.0, 10e-6, 10e-6, fx=3.0, fy=2.0, px=np.pi / 2)
    >>> r.evaluate([0.0])[0, 0] * 1e6  # x = 10 um, y = 0 at t = 0
    array([10.,  0.])
    """

    cx: float
    cy: float
    ax: float
    ay: float
    fx: float
    fy: float
    px: float = 0.0
    py: float = 0.0

    @property
    def n_coords(self) -> int:  # type: ignore[override]
        """Number of coordinates: 2 (``x``, ``y``)."""
        return 2

    def __post_init__(self) -> None:
        for name in ("cx", "cy", "ax", "ay", "px", "py"):
            object.__setattr__(self, name, check_finite(name, getattr(self, name)))
        for name in ("fx", "fy"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name)))
        for c, a, f in (("cx", "ax", "fx"), ("cy", "ay", "fy")):
            amp, w = abs(getattr(self, a)), 2.0 * np.pi * getattr(self, f)
            with np.errstate(over="ignore", invalid="ignore"):
                bounds = (abs(getattr(self, c)) + amp, amp * w, amp * w * w, w * w)
            _require_finite(bounds, f"{c}, {a} and {f}", "the coordinate")

    def _axes(self) -> tuple[MultiSine, MultiSine]:
        return (MultiSine(self.cx, np.array([self.ax]), np.array([2.0 * np.pi * self.fx]),
                          np.array([self.px])),
                MultiSine(self.cy, np.array([self.ay]), np.array([2.0 * np.pi * self.fy]),
                          np.array([self.py])))

    def evaluate(self, t: np.ndarray) -> np.ndarray:
        """``(N, 3, 2)``: value, velocity, acceleration of ``x`` and ``y``."""
        t = np.asarray(t, dtype=np.float64).ravel()
        out = np.empty((t.size, 3, 2))
        for i, axis in enumerate(self._axes()):
            out[:, :, i] = axis.evaluate(t)[:, :, 0]
        return out
