"""Identify a stage from a measured record: checks, lag, initial memory, the fit, its
quality, and validation on a second record (what ``piezodob identify`` does)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from piezodob.errors import DataError, ParameterError
from piezodob.experiments.csvdata import VXRecord
from piezodob.hysteresis import fit_pi
from piezodob.hysteresis.diagnose import POOR_FIT_PCT, poor_fit_reasons
from piezodob.hysteresis.identify import PIFit, predict_record
from piezodob.hysteresis.lag import estimate_lag

__all__ = ["MAX_AUTO_LAG_S", "RecordFit", "fit_prediction", "fit_record", "parse_lag",
           "sample_period", "validate_record"]

#: the longest lag ``--lag auto`` looks for [s] (with a time column; else N/4 samples)
MAX_AUTO_LAG_S = 0.2


@dataclass(frozen=True, eq=False)
class RecordFit:
    """The outcome of :func:`fit_record`.

    Attributes
    ----------
    fit : PIFit
        The fit (model, report, state at the first sample, lag).
    dt : float or None
        The sampling period from the ``t`` column [s].
    poor : list of str
        Empty for a good fit; else the likely reasons of an RMS error above
        :data:`~piezodob.hysteresis.diagnose.POOR_FIT_PCT` % of range.
    meta : dict
        The model file's identification metadata (units, ranges, lag, sampling).
    """

    fit: PIFit
    dt: float | None
    poor: list[str]
    meta: dict[str, Any]

    @property
    def lag_seconds(self) -> float | None:
        """The lag [s] (``None`` without a time column)."""
        return None if self.dt is None else self.fit.lag * self.dt

    def report(self) -> dict[str, Any]:
        """The fit's figures, JSON-able (``piezodob identify --json``)."""
        rep = self.fit.report
        return {"operators": self.fit.model.n_operators, "rms_error": rep.rms_error,
                "max_error": rep.max_error, "rms_error_pct": rep.rms_error_pct,
                "max_error_pct": rep.max_error_pct,
                "rms_error_pct_after_first_reversal": _num(rep.rms_error_pct_settled),
                "max_error_pct_after_first_reversal": _num(rep.max_error_pct_settled),
                "output_range": rep.output_range, "n_samples": rep.n_samples,
                "lag_samples": self.fit.lag, "lag_seconds": self.lag_seconds,
                "poor_fit": bool(self.poor), "poor_fit_reasons": self.poor}


def _num(x: float) -> float | None:
    return x if math.isfinite(x) else None


def sample_period(t: np.ndarray | None) -> float | None:
    """The sampling period of a time column [s]: the median step, which must be > 0 and
    hold within 1 % over the record (``None`` without a column)."""
    if t is None:
        return None
    d = np.diff(t)
    dt = float(np.median(d))
    if not dt > 0.0:
        raise DataError(f"the t column does not increase (median step {dt:g} s)")
    if np.max(np.abs(d - dt)) > 0.01 * dt:
        raise DataError(f"the t column is not uniformly sampled (steps {d.min():g} to "
                        f"{d.max():g} s); resample the record at a fixed period")
    return dt


def parse_lag(text: str, dt: float | None) -> int | Literal["auto"]:
    """``--lag``: ``auto``, a number of samples (``12``) or seconds (``0.015s``)."""
    s = str(text).strip().lower()
    if s == "auto":
        return "auto"
    try:
        if s.endswith("s"):
            if dt is None:
                raise ParameterError(f"--lag {text}: a lag in seconds needs a t column")
            return round(float(s[:-1]) / dt)
        value = int(s)
    except ValueError:
        raise ParameterError(f"--lag: expected auto, SAMPLES or SECONDS followed by s, got "
                             f"{text!r}") from None
    if value < 0:
        raise ParameterError(f"--lag must be >= 0, got {text!r}")
    return value


def fit_record(rec: VXRecord, *, operators: int = 10,
               model: Literal["classical", "asymmetric"] = "classical",
               initial_state: Literal["relaxed", "estimate", "warmup"] = "estimate",
               lag: str | int = 0, invert_x: bool = False,
               progress: Callable[[str], None] | None = None) -> RecordFit:
    """Fit a PI model to a measured record.

    Parameters
    ----------
    rec : VXRecord
        The record (:func:`~piezodob.experiments.csvdata.read_record`).
    operators : int, default 10
        Play operators.
    model : {"classical", "asymmetric"}, default "classical"
        The model kind.
    initial_state : {"relaxed", "estimate", "warmup"}, default "estimate"
        The memory at the first sample (:func:`~piezodob.hysteresis.fit_pi`).
    lag : int or str, default 0
        Samples (or ``"auto"``, or ``"0.015s"``) by which ``x`` lags ``v``.
    invert_x : bool, default False
        Flip the sign of ``x`` first (a sensor that reads the other way).
    progress : callable, optional
        Called with a one-line message at each step (the lag search, the fit; default:
        quiet).

    Returns
    -------
    RecordFit
    """
    x = -rec.x if invert_x else rec.x
    dt = sample_period(rec.t)
    L = parse_lag(str(lag), dt)
    searched = L == "auto"
    if L == "auto":
        n = rec.v.size
        cap = n // 4 - 1
        max_lag = min(cap, round(MAX_AUTO_LAG_S / dt)) if dt is not None else cap
        L = estimate_lag(rec.v, x, max(0, max_lag), n_operators=min(operators, 20),
                         progress=progress).lag
    if progress is not None:
        progress(f"fitting the {model} PI model: {rec.v.size} samples, {operators} "
                 f"operators, lag {L}" + (", initial memory estimated (about 85 fits)"
                                          if initial_state == "estimate" else ""))
    fit = fit_pi(rec.v, x, operators, model=model, initial_state=initial_state, lag=L)
    poor: list[str] = []
    if fit.report.rms_error_pct > POOR_FIT_PCT:
        k0 = fit.first_sample
        va, xa = rec.v[: rec.v.size - L], x[L:]
        res = fit_prediction(fit, rec.v)[k0 + L:] - xa[k0:]
        hint = None
        if not searched:  # would a lag explain it?
            est = estimate_lag(rec.v, x, max(0, rec.v.size // 8 - 1),
                               n_operators=min(operators, 20))
            hint = (est.lag, float(est.rms[0]), float(est.rms.min()))
        poor = poor_fit_reasons(va[k0:], xa[k0:], res, dt or 1.0, hint)
    meta = {"units": {"input": "V", "output": "m"},
            "input_range": [float(rec.v.min()), float(rec.v.max())],
            "output_range": [float(x.min()), float(x.max())],
            "lag": {"samples": int(L), "seconds": None if dt is None else L * dt},
            "sampling": {"n_samples": int(rec.v.size), "dt": dt}}
    return RecordFit(fit, dt, poor, meta)


def fit_prediction(fit: PIFit, v: np.ndarray) -> np.ndarray:
    """The fitted model's prediction of ``x`` along the record's voltage ``v``: from its
    estimated memory at the first fitted sample, ``fit.lag`` samples later; NaN where it
    has none (before the first fitted sample plus the lag)."""
    k0, L = fit.first_sample, fit.lag
    out = np.full(v.size, np.nan)
    out[k0 + L:] = np.asarray(fit.model.apply(v[k0:v.size - L], fit.initial_state))
    return out


def validate_record(fitted: RecordFit, rec: VXRecord, *, invert_x: bool = False,
                    reoffset: bool = False) -> dict[str, Any]:
    """Predict another record of the stage with a fitted model (its memory at the first
    sample estimated, the fit's lag, the offset re-estimated with ``reoffset``).

    Parameters
    ----------
    fitted : RecordFit
        The fit.
    rec : VXRecord
        The other record.
    invert_x : bool, default False
        Flip its ``x`` too.
    reoffset : bool, default False
        Re-estimate the output offset (a sensor's zero drifts between recordings).

    Returns
    -------
    dict
        ``rms_error_pct``, ``max_error_pct``, ``rms_error_pct_after_first_reversal``,
        ``n_samples``, ``offset_change`` [m].
    """
    x = -rec.x if invert_x else rec.x
    rep, _, dc = predict_record(fitted.fit.model, rec.v, x, lag=fitted.fit.lag,
                                reoffset=reoffset)
    return {"rms_error_pct": rep.rms_error_pct, "max_error_pct": rep.max_error_pct,
            "rms_error_pct_after_first_reversal": _num(rep.rms_error_pct_settled),
            "n_samples": rep.n_samples, "offset_change": dc}
