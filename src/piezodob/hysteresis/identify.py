"""Identification of Prandtl–Ishlinskii models from measured voltage and displacement.

``fit_pi`` places play thresholds over the input range and fits the weights by
constrained least squares, so the result always has an exact inverse:

* classical model: linear least squares ``x ≈ c + sum_i w_i F_{r_i}[v]`` with
  ``w_0 > 0`` and ``w_i >= 0`` (bounded-variable least squares);
* modified (asymmetric) model ``x ≈ c + S[sum_i w_i F_{r_i}[v]]``: starts from
  the classical fit, then minimises the output error over the play weights,
  the segment slopes of ``S`` (each kept ``> 0``, so ``S`` stays invertible)
  and the offset with a bounded Gauss–Newton method (``scipy.optimize.least_squares``,
  analytic Jacobian).  The slope of ``S`` around zero is fixed to 1, which
  removes the scale ambiguity between ``S`` and the play weights.

Both work in scaled units (input and output divided by their ranges) so the
problem is well conditioned whatever the units of the data.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from piezodob._c._play import operator_outputs
from piezodob._resources import check_memory, check_time
from piezodob._validation import as_finite_1d, check_int, describe
from piezodob.errors import DataError, ParameterError
from piezodob.hysteresis.base import PlayHysteresis
from piezodob.hysteresis.deadzone import DeadZone
from piezodob.hysteresis.diagnose import check_identifiable
from piezodob.hysteresis.modified import ModifiedPI
from piezodob.hysteresis.pi import PrandtlIshlinskii

__all__ = ["FitReport", "PIFit", "first_reversal", "fit_bytes", "fit_pi", "fit_report",
           "history_state", "predict_record", "reversals", "uniform_thresholds"]

_MODELS = ("classical", "asymmetric")
_INITIAL_STATES = ("relaxed", "estimate", "warmup")
#: lower bound of w_0 and of the dead-zone slopes, in scaled units; keeps the
#: inverse's gains bounded (w'_0 = 1/w_0).
_MIN_SCALED_GAIN = 1e-6
_MIN_SLOPE = 1e-3


@dataclass(frozen=True)
class FitReport:
    """How well a model reproduces measured data.

    Attributes
    ----------
    rms_error, max_error : float
        RMS and maximum absolute error, in the data's unit.
    rms_error_pct, max_error_pct : float
        The same in % of the measured output range ``max(x) - min(x)``.
    output_range : float
        ``max(x) - min(x)``.
    n_samples : int
        Number of samples compared.
    rms_error_pct_settled, max_error_pct_settled : float
        The errors in % of range without the first branch (from the first reversal of
        the input on), where an unknown initial memory matters most (NaN without a
        reversal).
    """

    rms_error: float
    max_error: float
    rms_error_pct: float
    max_error_pct: float
    output_range: float
    n_samples: int
    rms_error_pct_settled: float = math.nan
    max_error_pct_settled: float = math.nan

    def __str__(self) -> str:
        return (
            f"RMS error {self.rms_error:.4g} ({self.rms_error_pct:.3f} % of range), "
            f"max error {self.max_error:.4g} ({self.max_error_pct:.3f} % of range), "
            f"range {self.output_range:.4g}, {self.n_samples} samples; after the first "
            f"reversal {self.rms_error_pct_settled:.3f} % / {self.max_error_pct_settled:.3f} %"
        )


@dataclass(frozen=True, eq=False)
class PIFit:
    """Result of :func:`fit_pi`.

    Attributes
    ----------
    model : PrandtlIshlinskii or ModifiedPI
        The fitted, invertible model.
    report : FitReport
        Fit quality on the identification data (after the lag; from the state at the
        first sample).
    initial_state : numpy.ndarray or None
        The model's state at the first sample the fit used (``None``: relaxed).
    lag : int
        The lag [samples] the fit used.
    first_sample : int
        Index of the first sample of the record the report compares (``warmup``: after
        the first cycle; else 0).
    """

    model: PrandtlIshlinskii | ModifiedPI
    report: FitReport
    initial_state: np.ndarray | None = None
    lag: int = 0
    first_sample: int = 0


def fit_report(
    model: PlayHysteresis, v: np.ndarray, x: np.ndarray, state: np.ndarray | None = None
) -> FitReport:
    """Compare ``model`` evaluated along ``v`` (from ``state``) with measured ``x``.

    Parameters
    ----------
    model : PlayHysteresis
        The model ``x = H(v)``.
    v, x : array_like, shape (N,)
        The measured input and output.
    state : array_like, optional
        The model's state at the first sample (default its relaxed state)."""
    va, xa = _check_data(v, x, min_length=1)
    err = np.asarray(model.apply(va, state)) - xa
    rng = float(np.ptp(xa))
    if rng <= 0.0:
        raise DataError("x is constant; the output range must be > 0 to report errors in %")
    rms, mx = _rms_max(err)
    k1 = first_reversal(va)
    rms1, mx1 = _rms_max(err[k1:]) if k1 < va.size else (math.nan, math.nan)
    return FitReport(rms, mx, 100.0 * rms / rng, 100.0 * mx / rng, rng, int(xa.size),
                     100.0 * rms1 / rng, 100.0 * mx1 / rng)


def _rms_max(err: np.ndarray) -> tuple[float, float]:
    mx = float(np.max(np.abs(err)))
    # scaled by the largest error so that err**2 cannot overflow
    rms = mx * float(np.sqrt(np.mean((err / mx) ** 2))) if mx > 0.0 else 0.0
    return rms, mx


def reversals(v: np.ndarray) -> np.ndarray:
    """Indices where the input changes direction (the sample at the extremum)."""
    d = np.sign(np.diff(v))
    nz = np.flatnonzero(d)
    if nz.size < 2:
        return np.zeros(0, dtype=np.int64)
    ds = d[nz]
    flips = np.flatnonzero(ds[1:] != ds[:-1])
    return nz[flips + 1].astype(np.int64)


def first_reversal(v: np.ndarray) -> int:
    """Index of the first reversal of the input's direction (``len(v)`` if none)."""
    r = reversals(np.asarray(v, dtype=np.float64))
    return int(r[0]) if r.size else int(np.size(v))


def uniform_thresholds(v: np.ndarray, n_operators: int) -> np.ndarray:
    """``r_i = i (max v - min v) / (2 n)`` for ``i = 0..n-1``.

    The largest threshold stays below half the input span, so every play
    operator moves on the major loop of the data.

    Parameters
    ----------
    v : array_like
        The input record (only its range matters).
    n_operators : int
        The number of thresholds ``n``, ``r_0 = 0`` included.
    """
    n = check_int("n_operators", n_operators, minimum=1)
    return np.arange(n) * float(np.ptp(v)) / (2.0 * n)


def _check_data(v: object, x: object, min_length: int) -> tuple[np.ndarray, np.ndarray]:
    va = as_finite_1d("v", v, min_length=min_length)
    xa = as_finite_1d("x", x, min_length=min_length)
    if va.shape != xa.shape:
        raise DataError(f"v and x must have the same length, got {va.size} and {xa.size}")
    return va, xa


def fit_pi(
    v: np.ndarray,
    x: np.ndarray,
    n_operators: int = 10,
    model: Literal["classical", "asymmetric"] = "classical",
    *,
    thresholds: np.ndarray | None = None,
    n_deadzone: int = 4,
    dz_thresholds: np.ndarray | None = None,
    time_limit: float | None = 60.0,
    initial_state: Literal["relaxed", "estimate", "warmup"] = "relaxed",
    lag: int = 0,
) -> PIFit:
    """Identify a PI model from measured input ``v`` and output ``x``.

    Parameters
    ----------
    v, x : array_like, shape (N,)
        Measured voltage and displacement (any consistent units), finite,
        with at least one reversal of the input's direction.
    n_operators : int, default 10
        Number of play operators, the linear ``r_0 = 0`` one included;
        ignored when ``thresholds`` is given.
    model : {"classical", "asymmetric"}
        Classical PI (:class:`PrandtlIshlinskii`) or Kuhnen's modified PI
        (:class:`ModifiedPI`).
    thresholds : array_like, optional
        Play thresholds ``0 = r_0 < r_1 < ...``; default :func:`uniform_thresholds`.
    n_deadzone : int, default 4
        Asymmetric model only: number of dead-zone thresholds besides 0,
        spread uniformly over the range of the play sum.
    dz_thresholds : array_like, optional
        Asymmetric model only: explicit dead-zone thresholds (one must be 0).
    time_limit : float or None, default 60
        Refuse a fit estimated (:func:`fit_seconds`) to take longer [s]; ``None``
        accepts any.
    initial_state : {"relaxed", "estimate", "warmup"}, default "relaxed"
        The model's memory at the first sample.  ``"relaxed"``: every play at zero (a
        record started from a demagnetised, never-driven actuator).  ``"estimate"``:
        the memory left by a history that rose from the relaxed state to a turning
        point ``v_t`` and came back to the first sample (or fell to it), ``v_t`` found
        with the weights (a record started on a branch of a loop; exact for a record
        cut from a longer one that started relaxed and had one turning point before
        the cut).  ``"warmup"``: the record's first cycle (up to its second reversal)
        only settles the memory and is left out of the fit (robust whatever the
        history, at the cost of those samples).
    lag : int, default 0
        Samples by which ``x`` lags ``v`` (amplifier, sensor, dynamics): ``v[k]`` is
        paired with ``x[k + lag]`` (:func:`~piezodob.hysteresis.lag.estimate_lag`
        finds it).

    Returns
    -------
    PIFit
        ``.model`` (invertible by construction: ``w_0 > 0``, ``w_i >= 0``,
        dead-zone slopes ``> 0``) and ``.report``.

    Raises
    ------
    DataError
        NaN/inf in the data (names the index), mismatched lengths, fewer
        than 3 samples, an input with no reversal of direction, a data range
        beyond float64, or ranges of ``v`` and ``x`` so far apart that the fitted
        model cannot be inverted in float64.
    ParameterError
        ``n_operators`` (or ``n_deadzone``) below 1 (0) or above the number of
        samples, bad thresholds, unknown ``model``.
    ResourceError
        The fit would need more memory than is available, or more time than
        ``time_limit``.
    """
    from threadpoolctl import threadpool_limits

    # tall, skinny least squares (N x at most a few tens): BLAS threads only contend, and
    # on a busy machine they slow the fit tens of times; one thread whatever the setting
    with threadpool_limits(limits=1, user_api="blas"):
        return _fit_pi(v, x, n_operators, model, thresholds, n_deadzone, dz_thresholds,
                       time_limit, initial_state, lag)


def _fit_pi(v: np.ndarray, x: np.ndarray, n_operators: int, model: str,
            thresholds: np.ndarray | None, n_deadzone: int, dz_thresholds: np.ndarray | None,
            time_limit: float | None, initial_state: str, lag: int) -> PIFit:
    """The body of :func:`fit_pi` (arguments checked there and here)."""
    if model not in _MODELS:
        raise ParameterError(f"model must be one of {_MODELS}, got {describe(model)}")
    va, xa = _check_data(v, x, min_length=3)
    with np.errstate(over="ignore"):  # the sign of a difference survives an overflow
        dv = np.diff(va)
    if not ((dv > 0).any() and (dv < 0).any()):
        raise DataError(
            "v has no reversal of direction; a monotone input cannot identify hysteresis"
        )
    with np.errstate(over="ignore"):
        vs = float(np.ptp(va))
        xs = float(np.ptp(xa))
    if xs <= 0.0:
        raise DataError("x is constant; there is nothing to identify")
    for name, span in (("v", vs), ("x", xs)):
        if not math.isfinite(span):
            raise DataError(f"the range max({name}) - min({name}) overflows float64; "
                            "rescale the data")
    check_identifiable(va / vs, xa / xs)
    if thresholds is None:
        n = check_int("n_operators", n_operators, minimum=1)
        if n > va.size:
            raise ParameterError(
                f"n_operators must be <= the number of samples ({va.size}), got {describe(n)}"
            )
        r = uniform_thresholds(va, n)
    else:
        r = PrandtlIshlinskii(thresholds, np.ones(np.size(thresholds))).thresholds
    what = f"fit_pi: {va.size} samples x {r.size} operators"
    hint = "use fewer operators (10 to 50 are typical), or decimate the record"
    check_memory(fit_bytes(va.size, r.size), what, hint)
    if initial_state not in _INITIAL_STATES:
        raise ParameterError(f"initial_state must be one of {_INITIAL_STATES}, got "
                             f"{describe(initial_state)}")
    seconds = fit_seconds(va.size, r.size)
    if initial_state == "estimate":  # about 85 fits of the record's beginning
        seconds += 85 * fit_seconds(min(va.size, ESTIMATE_SAMPLES), r.size)
    check_time(seconds, time_limit, what, hint)
    L = check_int("lag", lag, minimum=0)
    if L > va.size - 3:
        raise ParameterError(f"lag must leave at least 3 samples (<= {va.size - 3}), got {L}")
    if L:  # v[k] with x[k + lag]
        va, xa = va[: va.size - L], xa[L:]
    # scaled problem: v/vs, x/xs
    vsc, ysc = va / vs, xa / xs
    z0 = np.zeros(r.size)
    rows = slice(None)
    first = 0
    if initial_state == "estimate":
        z0 = _estimate_history(vsc, ysc, r / vs)
    elif initial_state == "warmup":
        rv = reversals(vsc)
        if rv.size < 2:
            raise DataError("initial_state='warmup' needs at least two reversals of v (a "
                            "first cycle to settle the memory)")
        first = int(rv[1])
        rows = slice(first, None)
    F = operator_outputs(vsc, r / vs, z0)
    w_s, c_s = _fit_classical_scaled(F[rows], ysc[rows])
    if model == "classical":
        fitted: PrandtlIshlinskii | ModifiedPI = PrandtlIshlinskii(
            r, w_s * xs / vs, offset=c_s * xs
        )
    else:
        fitted = _fit_asymmetric_scaled(F[rows], ysc[rows], w_s, c_s, r, vs, xs, n_deadzone,
                                        dz_thresholds)
    try:  # invertible by construction, unless rescaling to the data's units under/overflows
        fitted.inverse()
    except ParameterError:
        raise DataError(
            f"the identified model is not numerically invertible: the ranges of x ({xs!r}) "
            f"and v ({vs!r}) are too far apart for float64; rescale the data"
        ) from None
    z_first = z0 * vs if initial_state == "estimate" else None
    if first:  # warmup: the state the first cycle left, the report from there on
        _, z_first = fitted.apply(va[: first + 1], return_state=True)
        return PIFit(fitted, fit_report(fitted, va[first + 1:], xa[first + 1:], z_first),
                     z_first, L, first + 1)
    return PIFit(fitted, fit_report(fitted, va, xa, z_first), z_first, L, 0)


def history_state(r: np.ndarray, v_turn: float, v_first: float) -> np.ndarray:
    """The play states after the input rose (or fell) from the relaxed state to the
    turning point ``v_turn`` and then went monotonically to ``v_first``: the memory of
    a record that starts on a branch of a loop (thresholds ``r``, input units)."""
    z = np.zeros(r.size)
    for u in (v_turn, v_first):
        z = np.maximum(u - r, np.minimum(u + r, z))
    return z


def _best_turning_point(v0: float, span: float, cost: Callable[[float], float]) -> float:
    """The turning point ``v_t`` that minimises ``cost``: a coarse grid over twice the
    input span either side of ``v0``, then a bounded scalar minimisation around the
    best point, to ``1e-12`` of the span."""
    from scipy.optimize import minimize_scalar

    grid = v0 + span * np.linspace(-2.0, 2.0, 81)
    costs = np.array([cost(float(g)) for g in grid])
    i = int(np.argmin(costs))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    best = minimize_scalar(cost, bounds=(lo, hi), method="bounded",
                           options={"xatol": 1e-12 * span, "maxiter": 200})
    return float(best.x) if best.fun <= costs[i] else float(grid[i])


#: the turning-point search of ``initial_state="estimate"`` fits the first this many
#: samples (or up to the third reversal, if later): the initial memory shows there
ESTIMATE_SAMPLES = 20_000


def _estimate_history(v: np.ndarray, y: np.ndarray, r: np.ndarray) -> np.ndarray:
    """The ``history_state`` whose turning point minimises the classical fit's residual
    (scaled units), searched on the record's beginning (:data:`ESTIMATE_SAMPLES`)."""
    v0 = float(v[0])
    if v.size > ESTIMATE_SAMPLES:
        rv = reversals(v)
        n = max(ESTIMATE_SAMPLES, int(rv[2]) + 1 if rv.size > 2 else v.size)
        v, y = v[:n], y[:n]

    def cost(vt: float) -> float:
        F = operator_outputs(v, r, history_state(r, vt, v0))
        w, c = _fit_classical_scaled(F, y)
        e = F @ w + c - y
        return float(e @ e)

    return history_state(r, _best_turning_point(v0, float(np.ptp(v)), cost), v0)


def predict_record(model: PrandtlIshlinskii | ModifiedPI, v: np.ndarray, x: np.ndarray, *,
                   lag: int = 0, reoffset: bool = False) -> tuple[FitReport, np.ndarray, float]:
    """How well a fitted model predicts another record of the same stage.

    The model's memory at the record's first sample is estimated as in
    ``fit_pi(initial_state="estimate")`` (the weights stay those of the model); with
    ``reoffset`` the output offset is re-estimated too (a drift of the sensor's zero
    between recordings).

    Parameters
    ----------
    model : PrandtlIshlinskii or ModifiedPI
        The fitted model.
    v, x : array_like, shape (N,)
        The other record.
    lag : int, default 0
        Samples by which ``x`` lags ``v`` (as in :func:`fit_pi`).
    reoffset : bool, default False
        Re-estimate the output offset (least squares).

    Returns
    -------
    report : FitReport
        The prediction's errors.
    state : numpy.ndarray
        The estimated memory at the first sample.
    offset_change : float
        The offset re-estimated minus the model's (0 without ``reoffset``).
    """
    import dataclasses

    va, xa = _check_data(v, x, min_length=3)
    L = check_int("lag", lag, minimum=0)
    if L > va.size - 3:
        raise ParameterError(f"lag must leave at least 3 samples (<= {va.size - 3}), got {L}")
    if L:
        va, xa = va[: va.size - L], xa[L:]
    bare = dataclasses.replace(model, offset=0.0)
    r = model.thresholds

    def fit_offset(z: np.ndarray) -> tuple[np.ndarray, float]:
        y = np.asarray(bare.apply(va, z))
        c = float(np.mean(xa - y)) if reoffset else float(model.offset)
        return y + c - xa, c

    def cost(vt: float) -> float:
        e, _ = fit_offset(history_state(r, vt, float(va[0])))
        return float(e @ e)

    z = history_state(r, _best_turning_point(float(va[0]), float(np.ptp(va)), cost),
                      float(va[0]))
    _, c = fit_offset(z)
    shifted = dataclasses.replace(model, offset=c)
    return fit_report(shifted, va, xa, z), z, c - float(model.offset)


def fit_bytes(n_samples: int, n_operators: int) -> float:
    """Estimated memory of :func:`fit_pi` [bytes]: the operator outputs and the bounded
    least-squares problem's copies of them (about four ``n_samples x (n_operators +
    1)`` float64 matrices)."""
    return 4.0 * 8.0 * n_samples * (n_operators + 1)


#: Measured cost of the bounded least squares per ``n_samples * (n_operators + 1)**2``
#: [s] on the 2-core reference machine with one BLAS thread (4e-10 s; 800 to 3200
#: operators on 6000 samples gave 2e-10 to 4.2e-10 s).
FIT_SECONDS_PER_UNIT = 4e-10


def fit_seconds(n_samples: int, n_operators: int) -> float:
    """Estimated time of :func:`fit_pi` [s]: the bounded least squares (BVLS), whose
    cost grows as ``n_samples * (n_operators + 1)**2`` (:data:`FIT_SECONDS_PER_UNIT`)."""
    return FIT_SECONDS_PER_UNIT * n_samples * (n_operators + 1) ** 2


def _fit_classical_scaled(F: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, float]:
    n = F.shape[1]
    A = np.hstack([F, np.ones((F.shape[0], 1))])
    lb = np.zeros(n + 1)
    lb[0] = _MIN_SCALED_GAIN
    lb[-1] = -np.inf
    ub = np.full(n + 1, np.inf)
    from scipy.optimize import lsq_linear  # imported on use: scipy.optimize takes 0.3 s

    sol = lsq_linear(A, y, bounds=(lb, ub), method="bvls", tol=1e-13)
    return sol.x[:n], float(sol.x[-1])


class _Segments:
    """The dead-zone map ``S`` parameterised by its segment slopes.

    ``d`` are the sorted thresholds (one is 0).  Segment 0 is the central one
    around zero (slope fixed to 1); the others are listed outward, positive
    side first.
    """

    def __init__(self, d: np.ndarray) -> None:
        self.d = d
        i0 = int(np.flatnonzero(d == 0.0)[0])
        self.pos = d[i0 + 1 :]
        self.neg = d[:i0][::-1]  # outward: d_{-1}, d_{-2}, ...
        self.n_free = self.pos.size + self.neg.size

    def basis(self, p: np.ndarray) -> np.ndarray:
        """Matrix ``B`` with ``S(p) = B @ [1, s_free...]`` (signed overlaps)."""
        lo = self.neg[0] if self.neg.size else -np.inf
        hi = self.pos[0] if self.pos.size else np.inf
        cols = [np.clip(p, lo, hi)]
        for j, dj in enumerate(self.pos):
            nxt = self.pos[j + 1] if j + 1 < self.pos.size else np.inf
            cols.append(np.clip(p - dj, 0.0, nxt - dj))
        for j, dj in enumerate(self.neg):
            nxt = self.neg[j + 1] if j + 1 < self.neg.size else -np.inf
            cols.append(np.clip(p - dj, nxt - dj, 0.0))
        return np.column_stack(cols)

    def slope_at(self, p: np.ndarray, slopes: np.ndarray) -> np.ndarray:
        """``S'(p)`` for the full slope vector ``[1, s_free...]``."""
        s = np.full(p.shape, slopes[0])
        for j, dj in enumerate(self.pos):
            s[p > dj] = slopes[1 + j]
        for j, dj in enumerate(self.neg):
            s[p < dj] = slopes[1 + self.pos.size + j]
        return s

    def weights(self, slopes: np.ndarray) -> np.ndarray:
        """Kuhnen dead-zone weights (aligned with ``d``) from segment slopes."""
        sp = np.concatenate([[slopes[0]], slopes[1 : 1 + self.pos.size]])
        sn = np.concatenate([[slopes[0]], slopes[1 + self.pos.size :]])
        gp = np.diff(sp, prepend=0.0)  # g_0, g_1, ... outward
        gn = np.diff(sn)  # g_{-1}, g_{-2}, ...
        return np.concatenate([gn[::-1], gp])


def _default_dz_thresholds(p: np.ndarray, n_deadzone: int) -> np.ndarray:
    n = check_int("n_deadzone", n_deadzone, minimum=0)
    if n > p.size:
        raise ParameterError(
            f"n_deadzone must be <= the number of samples ({p.size}), got {describe(n)}"
        )
    lo, hi = float(p.min()), float(p.max())
    step = (hi - lo) / (n + 1)
    cand = lo + step * np.arange(1, n + 1)
    cand = cand[np.abs(cand) > 0.5 * step]
    return np.sort(np.append(cand, 0.0))


def _fit_asymmetric_scaled(
    F: np.ndarray,
    y: np.ndarray,
    w0: np.ndarray,
    c0: float,
    r: np.ndarray,
    vs: float,
    xs: float,
    n_deadzone: int,
    dz_thresholds: np.ndarray | None,
) -> ModifiedPI:
    n = F.shape[1]
    if dz_thresholds is None:
        d = _default_dz_thresholds(F @ w0, n_deadzone)
    else:
        d = as_finite_1d("dz_thresholds", dz_thresholds, error=ParameterError) / xs
        DeadZone(d, np.ones(d.size) / d.size)  # validates the thresholds
    seg = _Segments(d)

    def unpack(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        return theta[:n], np.concatenate([[1.0], theta[n : n + seg.n_free]]), float(theta[-1])

    def residual(theta: np.ndarray) -> np.ndarray:
        w, slopes, c = unpack(theta)
        return c + seg.basis(F @ w) @ slopes - y

    def jac(theta: np.ndarray) -> np.ndarray:
        w, slopes, _ = unpack(theta)
        p = F @ w
        J = np.empty((F.shape[0], n + seg.n_free + 1))
        J[:, :n] = seg.slope_at(p, slopes)[:, None] * F
        J[:, n : n + seg.n_free] = seg.basis(p)[:, 1:]
        J[:, -1] = 1.0
        return J

    theta0 = np.concatenate([w0, np.ones(seg.n_free), [c0]])
    lb = np.concatenate([np.zeros(n), np.full(seg.n_free, _MIN_SLOPE), [-np.inf]])
    lb[0] = _MIN_SCALED_GAIN
    ub = np.full(theta0.size, np.inf)
    theta0 = np.maximum(theta0, lb)
    from scipy.optimize import least_squares  # imported on use (0.3 s)

    sol = least_squares(
        residual, theta0, jac=jac, bounds=(lb, ub), method="trf", x_scale="jac",
        xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=200,
    )
    w, slopes, c = unpack(sol.x)
    return ModifiedPI(r, w * xs / vs, d * xs, seg.weights(slopes), offset=c * xs)
