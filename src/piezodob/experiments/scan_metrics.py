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
    ``levels[i + 1]``; it has two settling bands about the new level, reported
    separately: ``band_abs`` (±10 nm) and ``band_rel |step|`` (±1 %).  In each it
    settles at the first sample from which ``|x - level|`` stays within the band for
    at least ``hold`` (the on-target rule of a motion controller: PI's ``ONT?`` reports
    a position within its window for the settle time), before the next step (or the
    end of the record).
"""

from __future__ import annotations

import math

import numpy as np

from piezodob._validation import as_finite_1d, check_finite, check_nonnegative, check_positive
from piezodob.errors import DataError, ParameterError
from piezodob.sim.reference import Raster, StepSequence, TriangleScan

__all__ = ["MAX_LINES", "SCAN_USABLE", "line_metrics", "reference_metrics", "step_metrics"]

_UM = 1e6
#: most lines :func:`line_metrics` cuts one record into
MAX_LINES = 10_000_000
#: the central fraction of each line :func:`reference_metrics` measures (at most the
#: scan's straight part): the turnarounds and the error they leave at the line's ends
#: are what a scan's user crops
SCAN_USABLE = 0.8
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


def _settling(tt: np.ndarray, lo: int, hi: int, dev: np.ndarray, band: float, t_step: float,
              hold: float) -> tuple[bool, float, int]:
    """Settling into ``|dev| <= band`` over samples ``lo:hi``: ``(settled, settling time
    from t_step or NaN, index of the settling sample counted from lo)``; the settling
    sample is the first of the first stay in the band that spans at least ``hold``
    (a controller's on-target rule)."""
    inside = np.abs(dev) <= band
    edges = np.diff(np.r_[0, inside.view(np.int8), 0])
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)  # [a, b)
    span = tt[lo + stops - 1] - tt[lo + starts]
    long = np.flatnonzero(span >= hold)
    if long.size == 0:
        return False, math.nan, dev.size
    k = int(starts[long[0]])
    return True, float(tt[lo + k] - t_step), k


def step_metrics(t: object, x: object, x_ref: object, step_times: object, levels: object,
                 band_abs: float = 10e-9, band_rel: float = 0.01,
                 hold: float = 0.01) -> dict[str, object]:
    """Settling times, overshoot and settled error of each step of a step sequence.

    Two settling bands are measured, each on its own: the absolute band
    ``|x - level| <= band_abs`` and the relative band ``|x - level| <= band_rel
    |step|`` (suffixes ``_abs`` and ``_rel`` in the keys).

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
    band_abs : float, default 10e-9
        Half-width of the absolute band [m], ``> 0`` (±10 nm).
    band_rel : float, default 0.01
        Half-width of the relative band as a fraction of ``|step|``, ``> 0`` (±1 %).
        A zero step has no relative band (its ``_rel`` values are ``None``/``NaN``).
    hold : float, default 0.01
        How long [s] ``x`` must stay in a band, without leaving it, for the step to
        count as settled there, ``>= 0``: a response that passes through the band
        (ringing) has not settled; a later excursion (the noise of a settled stage, or
        the next move's preview) does not undo the settling.

    Returns
    -------
    dict
        ``steps``: per step, ``time_s``, ``step_um`` (signed size), ``band_rel_um``
        (``band_rel |step|``; ``NaN`` for a zero step), and for each band ``B`` in
        ``abs``, ``rel``: ``settled_B`` (bool; ``None`` for the relative band of a zero
        step), ``settling_time_B_s`` (from ``time_s`` to the first sample of the first stay of
        ``|x - level|`` in the band that lasts at least ``hold``; ``NaN`` when there is
        none before the next step or the end of the record) and ``settled_rms_error_B_um`` (RMS
        of ``x - x_ref`` from that settling sample to the next step; ``NaN`` if not
        settled); ``overshoot_um`` and ``overshoot_pct`` (the largest excursion beyond
        the new level in the direction of the step over the step's samples, ``>= 0``,
        and in % of ``|step|``; ``NaN`` for a zero step).  Totals: ``n_steps``,
        ``n_nonzero_steps``, ``band_abs_um``, ``band_rel``, ``hold_s`` (the
        parameters), ``n_settled_abs`` (of all steps), ``n_settled_rel`` (of the
        nonzero steps), ``settling_time_abs_s`` and ``settling_time_rel_s`` (the
        largest over the steps that have the band; ``NaN`` if any of them is not
        settled, or there is none), ``settled_rms_error_abs_um`` and
        ``settled_rms_error_rel_um`` (RMS over every settled sample), ``overshoot_um``
        and ``overshoot_pct`` (the largest over nonzero steps).

    Raises
    ------
    DataError
        For signals that are not 1-D, finite and of one length, times that do not
        increase, a step outside the record or a step that holds no sample.
    ParameterError
        For ``levels`` of the wrong length, step times that do not increase, a band
        that is not ``> 0`` or a negative ``hold``.

    Examples
    --------
    >>> t = np.arange(1000) * 1e-3
    >>> x = np.where(t < 0.5, 0.0, 20e-6 * (1 - np.exp(-(t - 0.5) / 0.01)))
    >>> m = step_metrics(t, x, np.where(t < 0.5, 0.0, 20e-6), [0.5], [0.0, 20e-6])
    >>> # 1 % of 20 um: e^(-tau / 10 ms) <= 0.01; 10 nm: e^(-tau / 10 ms) <= 5e-4
    >>> round(m["settling_time_rel_s"], 9), round(m["settling_time_abs_s"], 9)
    (0.047, 0.077)
    >>> m["overshoot_um"]
    0.0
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
    b_abs = check_finite("band_abs", band_abs)
    if not b_abs > 0:
        raise ParameterError(f"band_abs must be > 0 (a band of zero width is never entered "
                             f"by a measured signal, and a zero step has only this band), "
                             f"got {b_abs!r}")
    b_rel = check_finite("band_rel", band_rel)
    if not b_rel > 0:
        raise ParameterError(f"band_rel must be > 0 (a fraction of the step), got {b_rel!r}")
    hold = check_nonnegative("hold", hold)
    if ts[0] < tt[0] or ts[-1] > tt[-1]:
        raise DataError(f"step_times must lie in the record [{tt[0]!r}, {tt[-1]!r}] s, got "
                        f"{ts[0]!r} to {ts[-1]!r}")
    bounds = np.searchsorted(tt, ts, side="left")
    ends = np.r_[bounds[1:], tt.size]
    steps: list[dict[str, object]] = []
    parts: dict[str, list[np.ndarray]] = {"abs": [], "rel": []}
    times: dict[str, list[float]] = {"abs": [], "rel": []}
    overs: list[tuple[float, float]] = []  # (um, pct) of the nonzero steps
    for i, (lo, hi) in enumerate(zip(bounds, ends, strict=True)):
        if hi <= lo:
            raise DataError(f"step {i} at {ts[i]!r} s holds no sample before the next step")
        level, size = float(lv[i + 1]), float(lv[i + 1] - lv[i])
        dev = xx[lo:hi] - level
        step: dict[str, object] = {"time_s": float(ts[i]), "step_um": size * _UM,
                                   "band_rel_um": b_rel * abs(size) * _UM if size else math.nan}
        for name, band in (("abs", b_abs), ("rel", b_rel * abs(size))):
            if name == "rel" and size == 0.0:
                step.update({"settled_rel": None, "settling_time_rel_s": math.nan,
                             "settled_rms_error_rel_um": math.nan})
                continue
            settled, settle, k = _settling(tt, int(lo), int(hi), dev, band, float(ts[i]),
                                           hold)
            tail = e[lo + k:hi] if settled else e[:0]
            parts[name].append(tail)
            times[name].append(settle)
            step.update({f"settled_{name}": settled, f"settling_time_{name}_s": settle,
                         f"settled_rms_error_{name}_um": _rms(tail) * _UM})
        over_um = over_pct = math.nan
        if size != 0.0:
            over = max(0.0, float(np.max(math.copysign(1.0, size) * dev)))
            over_um, over_pct = over * _UM, 100.0 * over / abs(size)
            overs.append((over_um, over_pct))
        step.update({"overshoot_um": over_um, "overshoot_pct": over_pct})
        steps.append(step)
    out: dict[str, object] = {"n_steps": len(steps), "n_nonzero_steps": len(overs),
                              "band_abs_um": b_abs * _UM, "band_rel": b_rel, "hold_s": hold}
    for name in ("abs", "rel"):
        ok = [v for v in times[name] if not math.isnan(v)]
        out[f"n_settled_{name}"] = len(ok)
        out[f"settling_time_{name}_s"] = (max(ok) if ok and len(ok) == len(times[name])
                                          else math.nan)
        every = np.concatenate(parts[name]) if parts[name] else np.zeros(0)
        out[f"settled_rms_error_{name}_um"] = _rms(every) * _UM
    out["overshoot_um"] = max((o[0] for o in overs), default=math.nan)
    out["overshoot_pct"] = max((o[1] for o in overs), default=math.nan)
    out["steps"] = steps
    return out


def reference_metrics(t: object, x: object, x_ref: object, reference: object,
                      start: float = 0.0) -> dict[str, object]:
    """The motion metrics a run's reference calls for, keyed as ``metrics.json`` has
    them: ``{"lines": line_metrics(...)}`` for a line scan, ``{"steps":
    step_metrics(...)}`` for a step sequence, ``{}`` for any other reference.

    - :class:`~piezodob.sim.reference.TriangleScan`: its lines, ``usable`` the smaller
      of :data:`SCAN_USABLE` and the scan's :attr:`linear_fraction
      <piezodob.sim.reference.TriangleScan.linear_fraction>` (the turnarounds left
      out), lines from ``start`` on; none when that part of a line is no longer
      than the widest sampling interval (``smoothing`` near ``period / 2``: a sample
      might not see it).
    - :class:`~piezodob.sim.reference.Raster`: the same on its fast axis (column 0 of
      ``x`` and ``x_ref``).
    - :class:`~piezodob.sim.reference.StepSequence`: every transition that starts
      before the record's last sample (at ``i dwell``, ``i >= 1``), with the default
      bands and hold; none when ``dwell`` is no longer than the widest sampling
      interval.

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times [s].
    x, x_ref : array_like, shape (N,) or (N, m)
        Position and reference [m] (a run's ``x`` and ``reference``).
    reference : Reference
        The run's reference.
    start : float, default 0
        Line scans: only lines whose usable part starts at or after ``start`` [s].

    Returns
    -------
    dict
        As above.
    """
    if isinstance(reference, Raster):  # its fast axis: column 0
        x, x_ref = np.asarray(x, dtype=np.float64), np.asarray(x_ref, dtype=np.float64)
        if x.ndim != 2 or x_ref.ndim != 2:
            raise DataError(f"a Raster run's x and reference have two columns, got shapes "
                            f"{x.shape} and {x_ref.shape}")
        return reference_metrics(t, x[:, 0], x_ref[:, 0], reference.fast_axis(), start)
    if not isinstance(reference, TriangleScan | StepSequence):
        return {}
    tt = as_finite_1d("t", t)
    # a stretch longer than the widest sampling interval holds a sample
    gap = float(np.max(np.diff(tt))) if tt.size > 1 else math.inf
    if isinstance(reference, TriangleScan):
        usable = min(SCAN_USABLE, reference.linear_fraction)
        if not usable * reference.period / 2 > gap:  # no straight part a sample sees
            return {}
        return {"lines": line_metrics(tt, x, x_ref, reference.period, usable,
                                      start=start)}
    if not reference.dwell > gap:  # steps closer than the samples
        return {}
    levels = reference.levels
    times = reference.dwell * np.arange(1, levels.size)
    n = int(np.count_nonzero(times < tt[-1]))
    if n == 0:
        return {}
    return {"steps": step_metrics(tt, x, x_ref, times[:n], levels[:n + 1])}
