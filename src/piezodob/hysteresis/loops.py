"""The hysteresis loop of a system driven by a triangle: its branches and width.

:func:`last_cycle` reads the loop off a recorded response (the experiments' figures and
metrics), :func:`measure_loop` drives a system to record one; both give a
:class:`LoopMetrics`, whose ``width`` is the one definition of the hysteresis width.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from piezodob._validation import as_finite_1d, check_finite, check_int
from piezodob.errors import DataError, ParameterError

__all__ = ["LoopMetrics", "last_cycle", "measure_loop"]


@dataclass(frozen=True, eq=False)
class LoopMetrics:
    """Steady major loop of a hysteretic system and its hysteresis width.

    Attributes
    ----------
    u : numpy.ndarray
        Input grid, ascending from ``u_min`` to ``u_max``.
    y_up, y_down : numpy.ndarray
        Output on the ascending and descending branch of the last cycle, at ``u``.
    output_range : float
        ``max - min`` of the output over the last cycle.
    width : float
        ``max over u of |y_down - y_up|`` (same unit as the output).
    closure : float
        ``|y`` at the end of the last cycle ``-`` ``y`` at its start ``|``: how far the
        loop is from closed (should be negligible against ``width``).
    """

    u: np.ndarray
    y_up: np.ndarray
    y_down: np.ndarray
    output_range: float
    width: float
    closure: float

    @property
    def width_ratio(self) -> float:
        """Hysteresis width as a fraction of the output range."""
        return self.width / self.output_range

    @property
    def width_percent(self) -> float:
        """Hysteresis width in percent of the output range."""
        return 100.0 * self.width / self.output_range


def last_cycle(u: np.ndarray, y: np.ndarray, n_half: int) -> LoopMetrics:
    """The loop of the last cycle of a periodic triangle input.

    Parameters
    ----------
    u, y : numpy.ndarray
        Input and response; the input's last ``2 n_half + 1`` samples are one cycle that
        rises over ``n_half`` samples and falls back over the next ``n_half``.
    n_half : int
        Samples per half cycle.

    Returns
    -------
    LoopMetrics
        ``width = max over u of |y_down - y_up|``, ``output_range`` the cycle's.

    Raises
    ------
    DataError
        If the input's last cycle is not a symmetric triangle.
    """
    last_u = u[-(2 * n_half + 1):]
    last = y[-(2 * n_half + 1):]
    if not np.allclose(last_u[: n_half + 1], last_u[n_half:][::-1]):
        raise DataError("the input's last cycle is not a symmetric triangle")
    y_up = last[: n_half + 1].copy()
    y_down = last[n_half:][::-1].copy()
    return LoopMetrics(
        u=last_u[: n_half + 1].copy(),
        y_up=y_up,
        y_down=y_down,
        output_range=float(last.max() - last.min()),
        width=float(np.max(np.abs(y_down - y_up))),
        closure=float(abs(last[-1] - last[0])),
    )


def measure_loop(
    system: Callable[[np.ndarray], np.ndarray],
    u_min: float,
    u_max: float,
    *,
    n_points: int = 2001,
    n_cycles: int = 3,
) -> LoopMetrics:
    """Measure the major loop ``u_min -> u_max -> u_min`` of a hysteretic system.

    The system is driven with ``n_cycles`` triangular cycles sampled on a uniform grid
    of ``n_points`` per half cycle, and the last cycle is kept (the first ascending
    branch from the virgin state is not part of the loop).

    Parameters
    ----------
    system : callable
        Maps a whole 1-D input signal to the output signal (same length), starting
        from the system's initial state, e.g. ``BoucWenHysteresis(...).apply``. For a
        rate-independent system the sampling does not matter; otherwise the grid is a
        quasi-static path.
    u_min, u_max : float
        Input range, ``u_min < u_max``.
    n_points : int, optional
        Grid points per half cycle (``>= 3``).
    n_cycles : int, optional
        Number of cycles (``>= 2``).

    Returns
    -------
    LoopMetrics
        Branches, output range and width of the last cycle.
    """
    lo = check_finite("u_min", u_min)
    hi = check_finite("u_max", u_max)
    if lo >= hi:
        raise ParameterError(f"u_min must be < u_max, got u_min={lo!r}, u_max={hi!r}")
    n = check_int("n_points", n_points, minimum=3)
    nc = check_int("n_cycles", n_cycles, minimum=2)
    grid = np.linspace(lo, hi, n)
    cycle = np.concatenate([grid[:-1], grid[::-1][:-1]])  # 2(n-1) samples, starts at lo
    u = np.concatenate([np.tile(cycle, nc), grid[:1]])
    y = as_finite_1d("system output", system(u))
    if y.shape != u.shape:
        raise ParameterError(
            f"system must return one output per input sample: got shape {y.shape} "
            f"for input shape {u.shape}"
        )
    return last_cycle(u, y, n - 1)
