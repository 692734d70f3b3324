"""The lag between a record's input and output (amplifier, sensor and mechanics).

A measured ``x`` trails the voltage that caused it: a rate-independent model fitted to
the unshifted pair mistakes the lag for hysteresis (a wider loop) and predicts another
record badly.  :func:`estimate_lag` finds the shift ``L`` (in samples) for which
``v[k]`` paired with ``x[k + L]`` is best explained by a classical PI model: the lag
that minimises the fit's residual.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from piezodob._c._play import operator_outputs
from piezodob._validation import as_finite_1d, check_int
from piezodob.errors import DataError, ParameterError
from piezodob.hysteresis.identify import (
    _fit_classical_scaled,
    first_reversal,
    uniform_thresholds,
)

__all__ = ["LagEstimate", "estimate_lag"]


@dataclass(frozen=True, eq=False)
class LagEstimate:
    """Result of :func:`estimate_lag`.

    Attributes
    ----------
    lag : int
        The lag [samples] with the smallest residual.
    lags : numpy.ndarray
        The lags evaluated.
    rms : numpy.ndarray
        The fit's RMS residual at each, in % of the output range.
    """

    lag: int
    lags: np.ndarray
    rms: np.ndarray


def estimate_lag(v: np.ndarray, x: np.ndarray, max_lag: int, *,
                 n_operators: int = 10,
                 progress: Callable[[str], None] | None = None) -> LagEstimate:
    """The lag of ``x`` behind ``v`` that minimises a classical PI fit's residual.

    The residual is taken from the input's first reversal on (the first branch depends
    on the unknown initial memory, not on the lag).  Lags ``0..max_lag`` are searched
    on a grid of about 25 values, then every lag next to the best one.

    Parameters
    ----------
    v, x : array_like, shape (N,)
        The record.
    max_lag : int
        The largest lag tried [samples], below ``N / 2``.
    n_operators : int, default 10
        Play operators of the fit.
    progress : callable, optional
        Called with a one-line message after each lag evaluated (default: quiet).

    Returns
    -------
    LagEstimate

    Raises
    ------
    DataError
        Data that cannot be fitted (see :func:`~piezodob.hysteresis.fit_pi`).
    ParameterError
        ``max_lag`` out of range.
    """
    va = as_finite_1d("v", v, min_length=3)
    xa = as_finite_1d("x", x, min_length=3)
    if va.size != xa.size:
        raise DataError(f"v and x must have the same length, got {va.size} and {xa.size}")
    n = va.size
    L_max = check_int("max_lag", max_lag, minimum=0)
    if L_max >= n // 2:
        raise ParameterError(f"max_lag must be < N / 2 = {n // 2}, got {L_max}")
    vs, xs = float(np.ptp(va)), float(np.ptp(xa))
    if vs <= 0.0 or xs <= 0.0:
        raise DataError("v and x must both vary to estimate a lag")
    r = uniform_thresholds(va, check_int("n_operators", n_operators, minimum=1))
    F = operator_outputs(va / vs, r / vs, np.zeros(r.size))
    y = xa / xs
    k1 = min(first_reversal(va), n // 4)

    cache: dict[int, float] = {}

    def rms(L: int) -> float:
        if L not in cache:
            A, b = F[k1 : n - L], y[k1 + L :]
            w, c = _fit_classical_scaled(A, b)
            e = A @ w + c - b
            cache[L] = 100.0 * float(np.sqrt(np.mean(e * e)))
            if progress is not None:
                progress(f"lag search: {len(cache)} of about {planned} lags fitted "
                         f"(0..{L_max} samples)")
        return cache[L]

    step = max(1, L_max // 24)
    coarse = list(range(0, L_max + 1, step))
    planned = len(coarse) + 2 * step
    best = min(coarse, key=rms)
    for L in range(max(0, best - step), min(L_max, best + step) + 1):
        rms(L)
    lags = np.array(sorted(cache))
    values = np.array([cache[L] for L in lags])
    return LagEstimate(int(lags[int(np.argmin(values))]), lags, values)
