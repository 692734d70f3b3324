"""Exception types of piezodob.

Every error raised on bad input subclasses :class:`ValueError` or
:class:`TypeError`, so callers can catch the builtin types; the message names
the bad value, where it was found, and what is allowed.
"""

from __future__ import annotations

__all__ = ["DataError", "ParameterError", "PiezodobTypeError"]


class ParameterError(ValueError):
    """A model or controller parameter is out of its allowed range."""


class DataError(ValueError):
    """A data array (measurement, signal) is unusable: NaN, wrong shape, too short."""


class PiezodobTypeError(TypeError):
    """An argument has the wrong type."""
