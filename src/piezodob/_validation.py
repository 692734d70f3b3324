"""Validation helpers shared by every layer: one place that turns bad input into
clear :class:`~piezodob.errors.ParameterError` / :class:`~piezodob.errors.DataError`
messages (what was wrong, where, and what is allowed)."""

from __future__ import annotations

import math
from numbers import Real
from typing import Any

import numpy as np

from piezodob.errors import DataError, ParameterError, PiezodobTypeError

__all__ = [
    "as_finite_1d",
    "check_finite",
    "check_in_range",
    "check_int",
    "check_nonnegative",
    "check_positive",
    "check_strictly_increasing",
    "describe",
]


def describe(value: object, limit: int = 80) -> str:
    """``repr(value)`` for an error message: one line, at most ``limit`` characters
    (also for an integer too long for ``str``)."""
    try:
        text = " ".join(repr(value).split())  # arrays print on several lines
    except ValueError:  # an int with more digits than sys.get_int_max_str_digits()
        text = f"<{type(value).__name__} too large to display>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _as_float(name: str, value: object) -> float:
    if type(value) is float:  # the common case, without the ABC check's microsecond
        return value
    if isinstance(value, bool) or not isinstance(value, Real | np.floating | np.integer):
        raise PiezodobTypeError(f"{name} must be a real number, got {describe(value)}")
    try:
        return float(value)
    except OverflowError:  # an int (or Fraction) beyond the float range
        raise ParameterError(
            f"{name} must be finite, got {describe(value)} (beyond the float range)"
        ) from None


def check_finite(name: str, value: object) -> float:
    """Return ``value`` as a float; raise if it is not a finite real number."""
    x = _as_float(name, value)
    if not math.isfinite(x):
        raise ParameterError(f"{name} must be finite, got {x!r}")
    return x


def check_positive(name: str, value: object) -> float:
    """Return ``value`` as a float; raise unless it is finite and ``> 0``."""
    x = check_finite(name, value)
    if x <= 0.0:
        raise ParameterError(f"{name} must be > 0, got {x!r}")
    return x


def check_nonnegative(name: str, value: object) -> float:
    """Return ``value`` as a float; raise unless it is finite and ``>= 0``."""
    x = check_finite(name, value)
    if x < 0.0:
        raise ParameterError(f"{name} must be >= 0, got {x!r}")
    return x


def check_in_range(
    name: str, value: object, low: float, high: float, *, closed: bool = True
) -> float:
    """Return ``value`` as a float; raise unless ``low <= value <= high``
    (``low < value < high`` when ``closed`` is false)."""
    x = check_finite(name, value)
    ok = (low <= x <= high) if closed else (low < x < high)
    if not ok:
        br = ("[", "]") if closed else ("(", ")")
        raise ParameterError(f"{name} must be in {br[0]}{low}, {high}{br[1]}, got {x!r}")
    return x


def check_int(
    name: str, value: object, minimum: int | None = None, maximum: int | None = None
) -> int:
    """Return ``value`` as an int; raise unless it is an integer in
    ``[minimum, maximum]`` (either bound may be ``None``)."""
    if type(value) is int:  # the common case first (bool is a subclass, not int itself)
        n = value
    elif isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise PiezodobTypeError(f"{name} must be an integer, got {describe(value)}")
    else:
        n = int(value)
    if minimum is not None and n < minimum:
        raise ParameterError(f"{name} must be >= {minimum}, got {describe(n)}")
    if maximum is not None and n > maximum:
        raise ParameterError(f"{name} must be <= {maximum}, got {describe(n)}")
    return n


def as_finite_1d(
    name: str,
    values: Any,
    *,
    min_length: int = 1,
    error: type[ValueError] = DataError,
) -> np.ndarray:
    """Return ``values`` as a contiguous 1-D float64 array.

    Raises
    ------
    DataError
        (or ``error``) if it is not 1-D, shorter than ``min_length`` or holds
        a NaN/inf (the message names the first bad index).
    """
    try:
        is_complex = np.iscomplexobj(values)  # a cast would silently drop imaginary parts
        arr = None if is_complex else np.ascontiguousarray(values, dtype=np.float64)
    except OverflowError:  # a Python int beyond the float range
        raise error(f"{name} holds a number beyond the float range; all samples must be "
                    "finite") from None
    except (TypeError, ValueError) as exc:
        raise PiezodobTypeError(f"{name} must be an array of real numbers ({exc})") from None
    if arr is None:
        raise PiezodobTypeError(f"{name} must be an array of real numbers, got complex values")
    if arr.ndim != 1:
        raise error(f"{name} must be 1-D, got shape {arr.shape}")
    if arr.size < min_length:
        raise error(f"{name} must have at least {min_length} values, got {arr.size}")
    bad = ~np.isfinite(arr)
    if bad.any():
        i = int(np.argmax(bad))
        raise error(f"{name}[{i}] is {float(arr[i])!r}; all samples must be finite")
    return arr


def check_strictly_increasing(name: str, values: np.ndarray) -> None:
    """Raise unless ``values`` is strictly increasing (names the first bad index)."""
    d = np.diff(values)
    bad = d <= 0
    if bad.any():
        i = int(np.argmax(bad)) + 1
        raise ParameterError(
            f"{name} must be strictly increasing; {name}[{i}] = {float(values[i])!r} "
            f"<= {name}[{i - 1}] = {float(values[i - 1])!r}"
        )
