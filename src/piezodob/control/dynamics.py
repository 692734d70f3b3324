r"""A loop's linear dynamics as identified: a discrete transfer function with a delay and
a frequency-wise uncertainty bound.

"The loop's dynamics" ``G`` map the loop's input (the reference a controller is given;
for the open loop, the hysteresis-compensated command ``x_cmd``) to the measured
position, both in metres, sampled every ``Ts``:

.. math::

    G(z) = z^{-d}\,\frac{b_0 + b_1 z^{-1} + \dots + b_m z^{-m}}
                        {1 + a_1 z^{-1} + \dots + a_n z^{-n}},

with ``b_0 != 0`` (the delay ``d`` is the whole pure delay: :meth:`DynamicsModel.
from_transfer` moves leading zeros of a numerator into it) and every pole strictly
inside the unit circle (an unstable fit is refused).  The uncertainty is a relative
bound at a few frequencies, ``|G_true - G| / |G| <= bound_rel`` (what the
identification measured, :mod:`piezodob.experiments.dynamics_id`), interpolated
linearly in ``log f`` and held constant beyond its first and last frequency.

The model is data: :meth:`DynamicsModel.to_dict` / :meth:`DynamicsModel.from_dict`
round-trip it bit for bit through JSON (floats are written with ``repr`` precision by
:mod:`json`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from piezodob._validation import as_finite_1d, check_int, describe
from piezodob.errors import ModelFileError, ParameterError, PiezodobTypeError

__all__ = ["TS_MAX", "TS_MIN", "DynamicsModel", "delayed_filter"]

#: the sampling periods a model may have [s] (0.1 us to 1 s)
TS_MIN = 1e-7
TS_MAX = 1.0

#: the poles' largest allowed modulus (strictly stable, with a margin for rounding)
_STABLE = 1.0 - 1e-12


def delayed_filter(num: Any, den: Any, delay: int, u: np.ndarray) -> np.ndarray:
    """``z^-delay num(z^-1) / den(z^-1)`` applied to ``u`` from rest (the output has
    ``u``'s length): the one implementation of :meth:`DynamicsModel.response`, also for
    coefficients not (yet) validated, as the identification's iterations have them."""
    import scipy.signal  # here: its import (0.3-0.7 s) would delay every command

    y = np.zeros(u.size)
    if delay < u.size:
        y[delay:] = scipy.signal.lfilter(num, den, u[: u.size - delay])
    return y


def _coefficients(name: str, values: Any) -> tuple[float, ...]:
    try:
        arr = as_finite_1d(name, values, error=ParameterError)
    except PiezodobTypeError as exc:
        raise ParameterError(str(exc)) from None
    return tuple(float(v) for v in arr)


@dataclass(frozen=True)
class DynamicsModel:
    """A stable discrete transfer function with a delay and an uncertainty bound.

    Parameters
    ----------
    num : tuple of float
        ``b_0 .. b_m`` (``b_0 != 0``; the unit of ``G`` is m/m).
    den : tuple of float
        ``1, a_1 .. a_n`` (``den[0] == 1``; poles strictly inside the unit circle).
    delay : int
        The pure delay ``d >= 0`` [samples].
    Ts : float
        The sampling period [s], in ``[TS_MIN, TS_MAX]``.
    bound_freq_hz : tuple of float, default ()
        Frequencies of the uncertainty bound [Hz], positive and strictly ascending.
    bound_rel : tuple of float, default ()
        ``|G_true - G| / |G|`` at those frequencies (positive), as many as
        ``bound_freq_hz``.

    Raises
    ------
    ParameterError
        Naming the field: a non-finite coefficient, ``den[0] != 1``, ``b_0 == 0``, an
        unstable pole, a negative delay, ``Ts`` out of range, bound arrays of unequal
        length, not positive or not ascending.

    Examples
    --------
    A first-order lag with one sample of delay, unit DC gain:

    >>> g = DynamicsModel(num=(0.5,), den=(1.0, -0.5), delay=1, Ts=1e-3)
    >>> g.dc_gain
    1.0
    >>> g.response([1.0, 1.0, 1.0]).tolist()
    [0.0, 0.5, 0.75]
    """

    num: tuple[float, ...]
    den: tuple[float, ...]
    delay: int
    Ts: float
    bound_freq_hz: tuple[float, ...] = ()
    bound_rel: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        num = _coefficients("num", self.num)
        den = _coefficients("den", self.den)
        if den[0] != 1.0:
            raise ParameterError(f"den[0] must be 1 (a normalised denominator), got {den[0]!r}")
        if num[0] == 0.0:
            raise ParameterError(
                "num[0] must be nonzero (a leading zero is a delay: use "
                "DynamicsModel.from_transfer, which moves it into `delay`)")
        set_(self, "num", num)
        set_(self, "den", den)
        set_(self, "delay", check_int("delay", self.delay, minimum=0, maximum=10**6))
        try:
            ts = float(self.Ts)
        except (TypeError, ValueError):
            raise ParameterError(f"Ts must be a number, got {describe(self.Ts)}") from None
        if not (TS_MIN <= ts <= TS_MAX):
            raise ParameterError(f"Ts must be in [{TS_MIN}, {TS_MAX}] s, got {ts!r}")
        set_(self, "Ts", ts)
        if len(den) > 1:
            poles = np.roots(den)
            r = float(np.max(np.abs(poles)))
            if not r < _STABLE:
                raise ParameterError(
                    f"den has a pole of modulus {r:.6g} (poles {describe(poles.tolist())}); "
                    "a model must be stable: every pole strictly inside the unit circle")
        fb = tuple(float(v) for v in np.atleast_1d(np.asarray(self.bound_freq_hz, float)))
        rb = tuple(float(v) for v in np.atleast_1d(np.asarray(self.bound_rel, float)))
        if len(fb) != len(rb):
            raise ParameterError(
                f"bound_freq_hz and bound_rel must have the same length, got {len(fb)} "
                f"and {len(rb)}")
        for name, vals in (("bound_freq_hz", fb), ("bound_rel", rb)):
            for i, v in enumerate(vals):
                if not (math.isfinite(v) and v > 0.0):
                    raise ParameterError(f"{name}[{i}] must be finite and > 0, got {v!r}")
        for i in range(1, len(fb)):
            if not fb[i] > fb[i - 1]:
                raise ParameterError(
                    f"bound_freq_hz must be strictly ascending; bound_freq_hz[{i}] = "
                    f"{fb[i]!r} <= bound_freq_hz[{i - 1}] = {fb[i - 1]!r}")
        set_(self, "bound_freq_hz", fb)
        set_(self, "bound_rel", rb)

    @classmethod
    def from_transfer(cls, num: npt.ArrayLike, den: npt.ArrayLike, Ts: float, *,
                      delay: int = 0, bound_freq_hz: npt.ArrayLike = (),
                      bound_rel: npt.ArrayLike = ()) -> DynamicsModel:
        """A model from any ``num(z^-1) / den(z^-1)``: leading zeros of ``num`` join
        ``delay``, and both are divided by ``den[0]``.

        Parameters
        ----------
        num, den : array_like
            Coefficients in ascending powers of ``z^-1`` (as :func:`scipy.signal.lfilter`
            takes them; e.g. from :func:`scipy.signal.cont2discrete`, flattened).
        Ts : float
            The sampling period [s].
        delay : int, default 0
            An extra pure delay [samples].
        bound_freq_hz, bound_rel : array_like, default ()
            The uncertainty bound (see the class).

        Raises
        ------
        ParameterError
            A numerator of zeros only, ``den[0] == 0``, or what the class refuses.
        """
        b = np.atleast_1d(np.asarray(num, dtype=float)).ravel()
        a = np.atleast_1d(np.asarray(den, dtype=float)).ravel()
        nz = np.flatnonzero(b)
        if nz.size == 0:
            raise ParameterError("num must have a nonzero coefficient, got only zeros")
        if a.size == 0 or a[0] == 0.0 or not math.isfinite(float(a[0])):
            raise ParameterError(f"den[0] must be finite and nonzero, got {describe(a)}")
        lead = int(nz[0])
        b = np.trim_zeros(b[lead:], "b")
        a = np.trim_zeros(a, "b")
        return cls(num=tuple((b / a[0]).tolist()), den=tuple((a / a[0]).tolist()),
                   delay=check_int("delay", delay, minimum=0) + lead, Ts=Ts,
                   bound_freq_hz=tuple(np.asarray(bound_freq_hz, float).ravel().tolist()),
                   bound_rel=tuple(np.asarray(bound_rel, float).ravel().tolist()))

    # -- evaluation --------------------------------------------------------------

    @property
    def order(self) -> tuple[int, int]:
        """``(n, m)``: the denominator's and the numerator's degree in ``z^-1``."""
        return len(self.den) - 1, len(self.num) - 1

    @property
    def dc_gain(self) -> float:
        """``G(1) = sum(num) / sum(den)`` (finite: a stable model has no pole at 1)."""
        return math.fsum(self.num) / math.fsum(self.den)

    @property
    def poles(self) -> np.ndarray:
        """The poles in the ``z`` plane (complex, ``n`` of them)."""
        return np.roots(self.den) if len(self.den) > 1 else np.zeros(0, complex)

    @property
    def zeros(self) -> np.ndarray:
        """The finite zeros in the ``z`` plane (complex, ``m`` of them)."""
        return np.roots(self.num) if len(self.num) > 1 else np.zeros(0, complex)

    def frequency_response(self, f_hz: npt.ArrayLike) -> np.ndarray:
        """``G(e^{j 2 pi f Ts})`` at the frequencies ``f_hz`` [Hz] (complex, same shape).

        Raises
        ------
        DataError
            A frequency that is not finite.
        """
        f = np.asarray(f_hz, dtype=float)
        as_finite_1d("f_hz", f.ravel(), min_length=0)
        q = np.exp(-2j * np.pi * f * self.Ts)  # z^-1 on the unit circle
        b = np.polyval(np.asarray(self.num[::-1]), q)
        a = np.polyval(np.asarray(self.den[::-1]), q)
        out: np.ndarray = q ** self.delay * b / a
        return out

    def uncertainty(self, f_hz: npt.ArrayLike) -> np.ndarray:
        """The relative bound at ``f_hz`` [Hz]: ``bound_rel`` interpolated linearly in
        ``log f``, held constant beyond its ends (also at ``f <= 0``); zeros if the
        model has no bound."""
        f = np.asarray(f_hz, dtype=float)
        if not self.bound_rel:
            return np.zeros(f.shape)
        lf = np.log(np.maximum(np.abs(f), self.bound_freq_hz[0]))
        out: np.ndarray = np.interp(lf, np.log(self.bound_freq_hz), self.bound_rel)
        return out

    def response(self, u: npt.ArrayLike) -> np.ndarray:
        """``y = G u`` from rest: :func:`scipy.signal.lfilter` then ``delay`` samples of
        delay (the output has the length of ``u``).

        Raises
        ------
        DataError
            ``u`` not 1-D or not finite.
        """
        return delayed_filter(self.num, self.den, self.delay, as_finite_1d("u", u, min_length=0))

    # -- data --------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """The model as JSON-ready data (lists of floats; round-trips bit for bit)."""
        return {"num": list(self.num), "den": list(self.den), "delay": self.delay,
                "Ts": self.Ts, "bound_freq_hz": list(self.bound_freq_hz),
                "bound_rel": list(self.bound_rel)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str) -> DynamicsModel:
        """The model from :meth:`to_dict`'s data.

        Parameters
        ----------
        d : mapping
            ``num``, ``den``, ``delay``, ``Ts`` and optionally ``bound_freq_hz``,
            ``bound_rel``.
        where : str
            Where the data came from, for the message (e.g. ``"model.json: dynamics.
            open-loop"``).

        Raises
        ------
        ModelFileError
            (a :class:`~piezodob.errors.DataError`) naming ``where`` and the key: not a
            mapping, a missing or unknown key, a value of the wrong type, or a model the
            class refuses.
        """
        if not isinstance(d, Mapping):
            raise ModelFileError(f"{where}: must be an object, got {describe(d)}")
        required = ("num", "den", "delay", "Ts")
        optional = ("bound_freq_hz", "bound_rel")
        for key in required:
            if key not in d:
                raise ModelFileError(f"{where}: missing key {key!r} (required: "
                                     f"{', '.join(required)})")
        unknown = sorted(set(d) - set(required) - set(optional))
        if unknown:
            raise ModelFileError(f"{where}: unknown key {unknown[0]!r} (allowed: "
                                 f"{', '.join(required + optional)})")
        kw: dict[str, Any] = {}
        for key in ("num", "den", *optional):
            v = d.get(key, [])
            if not isinstance(v, list | tuple) or not all(
                    isinstance(x, int | float) and not isinstance(x, bool) for x in v):
                raise ModelFileError(f"{where}.{key}: must be a list of numbers, got "
                                     f"{describe(v)}")
            kw[key] = tuple(float(x) for x in v)
        delay = d["delay"]
        if not isinstance(delay, int) or isinstance(delay, bool):
            raise ModelFileError(f"{where}.delay: must be an integer, got {describe(delay)}")
        ts = d["Ts"]
        if not isinstance(ts, int | float) or isinstance(ts, bool):
            raise ModelFileError(f"{where}.Ts: must be a number, got {describe(ts)}")
        try:
            return cls(delay=delay, Ts=float(ts), **kw)
        except (ParameterError, PiezodobTypeError) as exc:
            raise ModelFileError(f"{where}: {exc}") from None
