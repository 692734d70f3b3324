r"""Metrics of scans and steps: the error over the usable part of each line, settling
time, overshoot (issue 25, item 4).

Pure numpy on sampled signals ``t, x, x_ref`` (one coordinate, SI units in, the
results in the units of their keys: ``_um`` micrometres, ``_s`` seconds, ``_pct``
percent), as plain dicts of floats, ints, lists and bools that ``json.dumps`` writes
(a quantity that does not exist is ``NaN``, as in :mod:`piezodob.experiments.metrics`).
The definitions and their derivation are in ``docs/theory.md`` §12 and
``docs/user-guide.md`` §9 ("Scanning references and their metrics").

Line scans (:func:`line_metrics`)
    A periodic line scan of period ``P`` (a triangle: one rise and one fall) is cut
    into *lines* of ``P / 2``, line ``i`` from ``t0 + i P / 2``; the *usable part*
    of a line is its central fraction ``usable``,
    ``[t0 + (i + (1 - usable) / 2) P / 2, t0 + (i + (1 + usable) / 2) P / 2)``, which
    leaves out the turnarounds at both ends.
Steps (:func:`step_metrics`)
    Step ``i`` starts at ``step_times[i]`` and moves from ``levels[i]`` to
    ``levels[i + 1]``; its settling band is ``max(band_abs, band_rel |step|)``
    about the new level; it settles at the first sample after which ``|x - level|``
    stays within the band until the next step (or the end of the record).
"""

from __future__ import annotations

import math

import numpy as np

from piezodob._validation import as_finite_1d, check_finite, check_nonnegative, check_positive
from piezodob.errors import DataError, ParameterError

__all__ = ["MAX_LINES", "line_metrics", "step_metrics"]

_UM = 1e6
#: most lines :func:`line_metrics` cuts one record into
MAX_LINES = 10_000_000
#: lines whose usable part starts this fraction of a line before ``start`` (or ends
#: after the record) still count: rounding of ``t0 + i P / 2``
_LINE_TOL = 1e-9


def _signals(t: object, x: object, x_ref: object) -> tuple[np.ndarray, np.ndarray,
                                                             np.ndarray]:
    """``t``, ``x`` and the error ``x - x_ref``, checked (1-D, finite, same length,
    ``t`` strictly increasing)."""
    tt = as_finite_1d("t", t)
    xx = as_finite_1d("x", x)
    rr = as_finite_1d("x_ref", x_ref)
    if not tt.size == xx.size == rr.size:
        raise DataError(f"t, x and x_ref must have the same length, got {tt.size}, "
                        f"{xx.size}, {rr.size}")
    bad = np.diff(tt) <= 0
    if bad.any():
        i = int(np.argmax(bad)) + 1
        raise DataError(f"t must be strictly increasing; t[{i}] = {tt[i]!r} <= "
                        f"t[{i - 1}] = {tt[i - 1]!r}")
    return tt, xx, xx - rr


def _rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(e**2))) if e.size else math.nan


def line_metrics(t: object, x: object, x_ref: object, period: float, usable: float = 0.8,
                 *, t0: float = 0.0, start: float = 0.0) -> dict[str, object]:
    """Error over the usable (linear) part of each line of a periodic line scan.

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times [s], strictly increasing.
    x, x_ref : array_like, shape (N,)
        Position and reference of one coordinate [m] (for a
        :class:`~piezodob.sim.reference.Raster`, column 0 of the result's ``x`` and
        ``reference`` is the fast axis, column 1 the slow one).
    period : float
        Period ``P`` of the scan [s] (two lines), ``> 0``.
    usable : float, default 0.8
        Central fraction of each line that is measured, in ``(0, 1]``.  To leave out
        the turnarounds of a smoothed triangle choose at most
        ``1 - 2 smoothing / period`` (:attr:`Raster.linear_fraction
        <piezodob.sim.reference.Raster.linear_fraction>`).
    t0 : float, default 0
        A time at which a line starts (a vertex of the triangle) [s];
        :class:`~piezodob.sim.reference.TriangleScan` and ``Raster`` start lines at 0.
    start : float, default 0
        Only lines whose usable part starts at or after ``start`` count (skip the
        start-up transient) [s].

    Returns
    -------
    dict
        ``n_lines`` (lines whose whole usable part lies in ``[start, t[-1]]`` and in
        the record), ``rms_error_um`` (RMS of ``x - x_ref`` over all usable samples
        of those lines), ``max_error_um`` (the worst line's max ``|x - x_ref|``),
        ``worst_line`` (that line's ``index``, ``None`` without lines), ``period_s``,
        ``usable`` and ``lines``: per line, ``index`` (``i``, counted from ``t0``),
        ``start_s`` (``t0 + i P / 2``), ``n_samples``, ``rms_error_um``,
        ``max_error_um``.  Without lines the totals are ``NaN``.

    Raises
    ------
    DataError
        For signals that are not 1-D, finite and of one length, times that do not
        increase, or a counted line whose usable part holds no sample.
    ParameterError
        For ``period``, ``usable``, ``t0`` or ``start`` out of range.

    Examples
    --------
    >>> t = np.arange(4000) * 1e-3 + 5e-4          # 4 s, two periods of 2 s
    >>> e = np.where(np.abs(np.mod(t, 1.0) - 0.5) > 0.4, 1e-3, 20e-9)  # big at the vertices
    >>> m = line_metrics(t, e, np.zeros_like(t), period=2.0)
    >>> m["n_lines"], round(m["rms_error_um"], 9), round(m["max_error_um"], 9)
    (4, 0.02, 0.02)
    """
    tt, _, e = _signals(t, x, x_ref)
    P = check_positive("period", period)
    u = check_finite("usable", usable)
    if not 0.0 < u <= 1.0:
        raise ParameterError(f"usable must be in (0, 1] (a fraction of the line), got {u!r}")
    t0 = check_finite("t0", t0)
    start = check_finite("start", start)
    half = P / 2
    lead = (1.0 - u) / 2 * half  # from a line's start to its usable part
    lower = max(start, float(tt[0]))
    tol = _LINE_TOL * half
    q = ((lower - t0 - lead) / half, (float(tt[-1]) - t0 - lead - u * half) / half)
    if not (math.isfinite(q[0]) and math.isfinite(q[1]) and q[1] - q[0] <= MAX_LINES):
        raise ParameterError(f"period {P!r} cuts the record into more than {MAX_LINES} lines")
    if max(abs(q[0]), abs(q[1])) > 2.0**52:
        raise ParameterError(f"t0 = {t0!r} s is more than 2**52 lines from the record")
    first, last = math.floor(q[0]) - 1, math.ceil(q[1]) + 1
    if last - first > MAX_LINES + 4:
        raise ParameterError(f"period {P!r} cuts the record into more than {MAX_LINES} lines")
    idx = np.arange(first, max(first, last + 1))
    a = t0 + idx * half + lead
    b = a + u * half
    keep = (a >= lower - tol) & (b <= float(tt[-1]) + tol)
    idx, a, b = idx[keep], a[keep], b[keep]
    lo = np.searchsorted(tt, a, side="left")
    hi = np.searchsorted(tt, b, side="left")
    empty = np.flatnonzero(hi <= lo)
    if empty.size:
        j = int(empty[0])
        raise DataError(f"the usable part [{a[j]!r}, {b[j]!r}) s of line {int(idx[j])} holds "
                        "no sample; sample faster or choose a larger usable")
    n = hi - lo
    # the usable parts do not overlap (usable <= 1): reduce over [lo_i, hi_i), the even
    # segments of the interleaved bounds (a trailing 0 keeps hi = N a valid bound)
    bounds = np.ravel(np.column_stack([lo, hi]))
    sq = np.add.reduceat(np.r_[e**2, 0.0], bounds)[::2] if idx.size else np.zeros(0)
    peak = (np.maximum.reduceat(np.r_[np.abs(e), 0.0], bounds)[::2] if idx.size
            else np.zeros(0))
    rms = np.sqrt(sq / np.maximum(n, 1))
    lines = [{"index": int(i), "start_s": float(t0 + i * half), "n_samples": int(k),
              "rms_error_um": float(r) * _UM, "max_error_um": float(m) * _UM}
             for i, k, r, m in zip(idx, n, rms, peak, strict=True)]
    total = math.sqrt(float(np.sum(sq)) / float(np.sum(n))) if idx.size else math.nan
    return {
        "period_s": P,
        "usable": u,
        "n_lines": len(lines),
        "rms_error_um": total * _UM,
        "max_error_um": float(np.max(peak)) * _UM if idx.size else math.nan,
        "worst_line": int(idx[np.argmax(peak)]) if idx.size else None,
        "lines": lines,
    }


def step_metrics(t: object, x: object, x_ref: object, step_times: object, levels: object,
                 band_abs: float = 10e-9, band_rel: float = 0.01) -> dict[str, object]:
    """Settling time, overshoot and settled error of each step of a step sequence.

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times [s], strictly increasing.
    x, x_ref : array_like, shape (N,)
        Position and reference of one coordinate [m].
    step_times : array_like, shape (n,)
        Start of each step (of its transition, for a smooth one) [s], strictly
        increasing, within ``[t[0], t[-1]]``.  For a
        :class:`~piezodob.sim.reference.StepSequence`:
        ``dwell * numpy.arange(1, len(levels))``.
    levels : array_like, shape (n + 1,)
        Set points [m]: ``levels[0]`` before the first step, ``levels[i + 1]`` after
        step ``i`` (a ``StepSequence``'s ``levels`` as they are).
    band_abs, band_rel : float, default 10e-9 and 0.01
        Settling band ``max(band_abs, band_rel |levels[i + 1] - levels[i]|)`` [m]
        (±10 nm and ±1 % of the step); both ``>= 0``, not both zero.

    Returns
    -------
    dict
        ``steps``: per step, ``time_s``, ``step_um`` (signed size), ``band_um``,
        ``settled`` (bool), ``settling_time_s`` (from ``time_s`` to the first sample
        after which ``|x - level| <= band`` holds up to the next step or the end of
        the record; ``NaN`` when the last sample before then is outside the band:
        it never settles), ``overshoot_um`` and ``overshoot_pct`` (the largest
        excursion beyond the new level in the direction of the step over the step's
        samples, ``>= 0``, and in % of ``|step|``; ``NaN`` for a zero step) and
        ``settled_rms_error_um`` (RMS of ``x - x_ref`` from the settling sample to
        the next step; ``NaN`` if it never settles).  Totals: ``n_steps``,
        ``n_settled``, ``settling_time_s`` (the largest; ``NaN`` if any step never
        settles), ``overshoot_um`` and ``overshoot_pct`` (the largest over nonzero
        steps), ``settled_rms_error_um`` (RMS over every settled sample).

    Raises
    ------
    DataError
        For signals that are not 1-D, finite and of one length, times that do not
        increase, a step outside the record or a step that holds no sample.
    ParameterError
        For ``levels`` of the wrong length, step times that do not increase, or a bad
        band.

    Examples
    --------
    >>> t = np.arange(1000) * 1e-3
    >>> x = np.where(t < 0.5, 0.0, 20e-6 * (1 - np.exp(-(t - 0.5) / 0.01)))
    >>> m = step_metrics(t, x, np.where(t < 0.5, 0.0, 20e-6), [0.5], [0.0, 20e-6])
    >>> round(m["settling_time_s"], 9), m["overshoot_um"]  # 1 %: e^(-tau/10 ms) <= 0.01
    (0.047, 0.0)
    """
    tt, xx, e = _signals(t, x, x_ref)
    ts = as_finite_1d("step_times", step_times, error=ParameterError)
    bad = np.diff(ts) <= 0
    if bad.any():
        i = int(np.argmax(bad)) + 1
        raise ParameterError(f"step_times must be strictly increasing; step_times[{i}] = "
                             f"{ts[i]!r} <= step_times[{i - 1}] = {ts[i - 1]!r}")
    lv = as_finite_1d("levels", levels, min_length=2, error=ParameterError)
    if lv.size != ts.size + 1:
        raise ParameterError(f"levels must have one more value than step_times (the level "
                             f"before the first step, then one per step): got {lv.size} "
                             f"levels for {ts.size} step times")
    b_abs = check_nonnegative("band_abs", band_abs)
    b_rel = check_nonnegative("band_rel", band_rel)
    if b_abs == 0.0 and b_rel == 0.0:
        raise ParameterError("band_abs and band_rel must not both be 0 (no settling band)")
    if ts[0] < tt[0] or ts[-1] > tt[-1]:
        raise DataError(f"step_times must lie in the record [{tt[0]!r}, {tt[-1]!r}] s, got "
                        f"{ts[0]!r} to {ts[-1]!r}")
    bounds = np.searchsorted(tt, ts, side="left")
    ends = np.r_[bounds[1:], tt.size]
    steps: list[dict[str, object]] = []
    settled_parts: list[np.ndarray] = []
    times: list[float] = []
    overs: list[tuple[float, float]] = []  # (um, pct) of the nonzero steps
    for i, (lo, hi) in enumerate(zip(bounds, ends, strict=True)):
        if hi <= lo:
            raise DataError(f"step {i} at {ts[i]!r} s holds no sample before the next step")
        level, size = float(lv[i + 1]), float(lv[i + 1] - lv[i])
        band = max(b_abs, b_rel * abs(size))
        dev = xx[lo:hi] - level
        outside = np.flatnonzero(np.abs(dev) > band)
        settled = not (outside.size and outside[-1] == dev.size - 1)
        k = (int(outside[-1]) + 1 if outside.size else 0) if settled else hi - lo
        settle = float(tt[lo + k] - ts[i]) if settled else math.nan
        over_um = over_pct = math.nan
        if size != 0.0:
            over = max(0.0, float(np.max(math.copysign(1.0, size) * dev)))
            over_um, over_pct = over * _UM, 100.0 * over / abs(size)
            overs.append((over_um, over_pct))
        tail = e[lo + k:hi]
        settled_parts.append(tail)
        times.append(settle)
        steps.append({"time_s": float(ts[i]), "step_um": size * _UM, "band_um": band * _UM,
                      "settled": settled, "settling_time_s": settle,
                      "overshoot_um": over_um, "overshoot_pct": over_pct,
                      "settled_rms_error_um": _rms(tail) * _UM})
    every = np.concatenate(settled_parts)
    n_settled = sum(1 for v in times if not math.isnan(v))
    return {
        "n_steps": len(steps),
        "n_settled": n_settled,
        "settling_time_s": max(times) if n_settled == len(times) else math.nan,
        "overshoot_um": max((o[0] for o in overs), default=math.nan),
        "overshoot_pct": max((o[1] for o in overs), default=math.nan),
        "settled_rms_error_um": _rms(every) * _UM,
        "steps": steps,
    }
