"""Reference trajectories, evaluated with their derivatives at the sample times."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from piezodob._validation import as_finite_1d, check_finite, check_int
from piezodob.errors import DataError, ParameterError

__all__ = ["Constant", "MultiSine", "Reference", "Sampled"]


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
        with np.errstate(over="ignore"):
            bounds = (abs(self.offset) + float(np.sum(np.abs(a))),
                      float(np.sum(np.abs(a * w))), float(np.sum(np.abs(a * w**2))))
        if not np.isfinite(bounds).all():
            raise ParameterError(
                "amplitudes and omegas must keep the reference, its velocity and its "
                f"acceleration within float64; bounds {bounds[0]!r}, {bounds[1]!r}, "
                f"{bounds[2]!r}"
            )
        object.__setattr__(self, "amplitudes", a)
        object.__setattr__(self, "omegas", w)
        object.__setattr__(self, "phases", ph)

    @property
    def peak_to_peak(self) -> float:
        """Upper bound ``2 sum |a_i|`` of the peak-to-peak range [m]."""
        return float(2.0 * np.sum(np.abs(self.amplitudes)))

    def evaluate(self, t: np.ndarray) -> np.ndarray:
        """``(N, 3, 1)``: value, velocity, acceleration."""
        t = np.asarray(t, dtype=np.float64)
        arg = np.outer(t, self.omegas) + self.phases
        s, c = np.sin(arg), np.cos(arg)
        out = np.empty((t.size, 3, 1))
        out[:, 0, 0] = self.offset + s @ self.amplitudes
        out[:, 1, 0] = c @ (self.amplitudes * self.omegas)
        out[:, 2, 0] = -(s @ (self.amplitudes * self.omegas**2))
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

    Derivatives are second-order central differences (``numpy.gradient``); past the
    last sample the last value is held (and before ``t = 0`` the first).

    Parameters
    ----------
    values : array_like, shape (N,)
        ``x_d(k Ts)`` [m].
    Ts : float
        Sampling period [s].
    """

    values: np.ndarray
    Ts: float = 1e-3

    def __post_init__(self) -> None:
        v = as_finite_1d("values", self.values, min_length=2, error=ParameterError)
        object.__setattr__(self, "values", v)
        ts = check_finite("Ts", self.Ts)
        if ts <= 0:
            raise ParameterError(f"Ts must be > 0, got {ts!r}")
        object.__setattr__(self, "Ts", ts)

    def evaluate(self, t: np.ndarray) -> np.ndarray:
        """``(N, 3, 1)``: value, velocity, acceleration at the ticks nearest ``t``."""
        tt = np.asarray(t, dtype=np.float64)
        if np.isnan(tt).any():
            raise DataError("t must not contain NaN")
        with np.errstate(over="ignore"):  # a huge t / Ts is clipped to the last sample
            k = np.rint(tt / self.Ts)
        # before t = 0 the first sample, past the end the last one is held
        idx = np.clip(k, 0, self.values.size - 1).astype(int)
        v1 = np.gradient(self.values, self.Ts)
        v2 = np.gradient(v1, self.Ts)
        out = np.empty((idx.size, 3, 1))
        out[:, 0, 0] = self.values[idx]
        out[:, 1, 0] = v1[idx]
        out[:, 2, 0] = v2[idx]
        return out
