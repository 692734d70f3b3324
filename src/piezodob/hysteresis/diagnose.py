"""Checks that a record can identify a PI model, and what a poor fit likely means.

A Prandtl–Ishlinskii model with positive weights is monotone: its output rises with
its input.  Real records break that in a few common ways, each with a clear remedy,
which :func:`check_identifiable` names before a fit (instead of returning a constant
model with an enormous inverse gain):

* the output falls as the input rises (a sensor mounted the other way round);
* the output follows ``|v - v_mid|`` (a bipolar ferroelectric "butterfly" strain loop);
* the output hardly follows the input at all (swapped or wrong columns).

After a fit, :func:`poor_fit_reasons` explains an RMS error above
:data:`POOR_FIT_PCT` % of range: lag, a butterfly, or rate dependence and creep.
"""

from __future__ import annotations

import numpy as np

from piezodob.errors import DataError

__all__ = ["POOR_FIT_PCT", "check_identifiable", "poor_fit_reasons"]

#: a fit whose RMS error exceeds this [% of the output range] is a poor one
POOR_FIT_PCT = 5.0
#: below this correlation with v the output does not follow the input
_MIN_CORRELATION = 0.3


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    sa, sb = float(np.std(a)), float(np.std(b))
    if sa == 0.0 or sb == 0.0:
        return 0.0
    return float(np.mean((a - a.mean()) * (b - b.mean())) / (sa * sb))


def _butterfly(v: np.ndarray, x: np.ndarray) -> tuple[float, float]:
    """The correlation of ``x`` with ``|v - v_mid|`` (and ``v_mid``)."""
    mid = 0.5 * (float(v.min()) + float(v.max()))
    return _corr(np.abs(v - mid), x), mid


def check_identifiable(v: np.ndarray, x: np.ndarray) -> None:
    """Refuse a record from which a PI model cannot be identified (module docstring).

    Parameters
    ----------
    v, x : numpy.ndarray
        The record (finite, same length, both varying).

    Raises
    ------
    DataError
        Saying what was seen and what to do.
    """
    c = _corr(v, x)
    if c <= -_MIN_CORRELATION:
        raise DataError(f"x falls as v rises (correlation {c:.2f} between v and x): flip "
                        "the sign of x (piezodob identify --invert-x) or check the "
                        "sensor's sign convention")
    if c < _MIN_CORRELATION:
        b, mid = _butterfly(v, x)
        if b >= 0.7:
            raise DataError(f"x follows |v - {mid:.4g}| rather than v (correlation {b:.2f}): "
                            "a butterfly loop (bipolar strain of a ferroelectric) is not a "
                            "Prandtl-Ishlinskii hysteresis; identify a unipolar record, or "
                            "each polarity separately")
        raise DataError(f"x hardly follows v (correlation {c:.2f}): check the columns "
                        "(piezodob identify --columns v=COL,x=COL) and that the record "
                        "drives the stage")


def poor_fit_reasons(v: np.ndarray, x: np.ndarray, residual: np.ndarray,
                     dt: float = 1.0, lag: tuple[int, float, float] | None = None
                     ) -> list[str]:
    """Likely reasons for a poor fit, most likely first.

    Parameters
    ----------
    v, x : numpy.ndarray
        The record the model was fitted to.
    residual : numpy.ndarray
        ``model(v) - x``.
    dt : float, default 1
        The sampling period (only the sign of the rates matters).
    lag : (int, float, float), optional
        ``(L, rms at lag 0, rms at lag L)`` [samples, % of range] from
        :func:`~piezodob.hysteresis.lag.estimate_lag`, when it was searched.

    Returns
    -------
    list of str
    """
    reasons = []
    if lag is not None and lag[0] > 0 and lag[2] < 0.7 * lag[1]:
        reasons.append(f"x lags v by about {lag[0]} samples (the residual falls from "
                       f"{lag[1]:.3g} % to {lag[2]:.3g} % of range with it): pass --lag auto")
    elif lag is None and abs(_corr(residual, np.gradient(x, dt))) >= 0.5:
        reasons.append("x lags v (the error follows dx/dt): estimate the lag "
                       "(piezodob identify --lag auto)")
    b, mid = _butterfly(v, x)
    if b >= 0.5:
        reasons.append(f"x partly follows |v - {mid:.4g}| (a butterfly loop)")
    reasons.append("rate dependence or creep: the excitation may be too fast (or too "
                   "slow) for a rate-independent model; use a slower triangle")
    return reasons
