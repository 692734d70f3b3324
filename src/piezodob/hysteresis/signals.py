"""Quasi-static input signals for hysteresis identification and validation.

Every generator returns ``(t, v)`` with ``t[k] = k * Ts`` computed from the integer
sample index (never a running float sum) and ``v`` in volts. Turning points fall exactly
on samples, and the voltage is piecewise linear between them.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from piezodob._validation import as_finite_1d, check_finite, check_int, check_positive
from piezodob.errors import ParameterError, PiezodobTypeError

__all__ = ["decreasing_triangle", "random_quasistatic", "turning_points"]


def _check_range(v_min: float, v_max: float) -> tuple[float, float]:
    lo = check_finite("v_min", v_min)
    hi = check_finite("v_max", v_max)
    if lo >= hi:
        raise ParameterError(f"v_min must be < v_max, got v_min={lo!r}, v_max={hi!r}")
    return lo, hi


def decreasing_triangle(
    v_min: float,
    v_max: float,
    n_cycles: int,
    period: float,
    Ts: float,
    *,
    last_peak: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Triangular voltage with decreasing amplitude (the paper's Fig. 8 input).

    The signal starts at ``v_min``; cycle ``i`` (``i = 0 … n_cycles-1``) rises linearly to
    the peak ``p_i`` in ``period/2`` and falls back to ``v_min`` in ``period/2``. The peaks
    decrease linearly from ``p_0 = v_max`` to ``p_{n-1} = last_peak``; by default
    ``last_peak = v_min + (v_max - v_min)/n_cycles``, i.e.
    ``p_i = v_max - i (v_max - v_min)/n_cycles``. All cycles last ``period`` (so the slope
    decreases with the amplitude), and the descending branches from every peak to
    ``v_min`` give the nested first-order reversal curves an identification needs.

    Parameters
    ----------
    v_min, v_max : float
        Lower and upper voltage [V], ``v_min < v_max``.
    n_cycles : int
        Number of cycles, ``>= 1``.
    period : float
        Duration of one cycle [s], ``> 0``; ``period / (2 Ts)`` must be a whole number
        (to ``1e-9`` relative) so that every turning point is a sample.
    Ts : float
        Sample period [s], ``> 0``.
    last_peak : float, optional
        Peak of the last cycle [V], ``v_min < last_peak <= v_max``.

    Returns
    -------
    t : numpy.ndarray
        Sample times ``k * Ts`` [s], ``k = 0 … n_cycles * period / Ts`` (the last sample
        is the final return to ``v_min``).
    v : numpy.ndarray
        Voltage [V].

    Raises
    ------
    ParameterError
        If an argument is out of range.
    """
    lo, hi = _check_range(v_min, v_max)
    n = check_int("n_cycles", n_cycles, minimum=1)
    T = check_positive("period", period)
    dt = check_positive("Ts", Ts)
    half = T / (2.0 * dt)
    m = round(half)
    if m < 1 or abs(half - m) > 1e-9 * half:
        raise ParameterError(
            f"period/(2*Ts) must be a whole number >= 1 so that turning points are "
            f"samples, got period={T!r}, Ts={dt!r} (ratio {half!r})"
        )
    if last_peak is None:
        p_last = lo + (hi - lo) / n
    else:
        p_last = check_finite("last_peak", last_peak)
        if not lo < p_last <= hi:
            raise ParameterError(
                f"last_peak must be in (v_min, v_max] = ({lo!r}, {hi!r}], got {p_last!r}"
            )
    if n == 1:
        peaks = np.array([hi])
    else:
        peaks = hi + (p_last - hi) * np.arange(n) / (n - 1)
    k = np.arange(2 * m * n + 1)
    cycle = np.minimum(k // (2 * m), n - 1)
    j = k - 2 * m * cycle  # 0 … 2m within the cycle
    frac = np.where(j <= m, j, 2 * m - j) / m  # 0 → 1 → 0
    v = lo + (peaks[cycle] - lo) * frac
    t = k * dt
    return t, v


def random_quasistatic(
    v_min: float,
    v_max: float,
    n_reversals: int,
    rate: float,
    Ts: float,
    rng: np.random.Generator,
    *,
    min_amplitude: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Piecewise-linear voltage with random turning points and constant slope.

    The signal starts at ``v_min`` going up and reverses ``n_reversals`` times, so it has
    ``n_reversals + 1`` monotone segments. Each segment's end point is drawn uniformly
    from the levels reachable in its direction at least ``min_amplitude`` away; whenever
    a reversal falls inside the previous segment's span the signal traces a nested minor
    loop, and larger excursions wipe earlier ones out, as validation data should.

    The voltage moves by exactly ``delta = rate * Ts`` per sample, so the slope is
    ``±rate`` everywhere and every turning point is a sample: turning points lie on the
    grid ``v_min + i * delta``, ``0 <= i <= floor((v_max - v_min)/delta)``.

    Parameters
    ----------
    v_min, v_max : float
        Voltage range [V], ``v_min < v_max``.
    n_reversals : int
        Number of direction reversals, ``>= 0``.
    rate : float
        Slope magnitude [V/s], ``> 0``.
    Ts : float
        Sample period [s], ``> 0``.
    rng : numpy.random.Generator
        Source of randomness; the same seed gives the same signal, bit for bit.
    min_amplitude : float, optional
        Smallest segment amplitude [V]; default 2 % of ``v_max - v_min``. At least one
        step ``delta``; at most ``v_max - v_min``.

    Returns
    -------
    t : numpy.ndarray
        Sample times ``k * Ts`` [s].
    v : numpy.ndarray
        Voltage [V], within ``[v_min, v_max]``.

    Raises
    ------
    ParameterError
        If an argument is out of range (including ``rate * Ts`` larger than the range).
    PiezodobTypeError
        If ``rng`` is not a :class:`numpy.random.Generator`.
    """
    lo, hi = _check_range(v_min, v_max)
    n_rev = check_int("n_reversals", n_reversals, minimum=0)
    r = check_positive("rate", rate)
    dt = check_positive("Ts", Ts)
    if not isinstance(rng, np.random.Generator):
        raise PiezodobTypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    delta = r * dt
    n_levels = math.floor((hi - lo) / delta)
    if n_levels < 1:
        raise ParameterError(f"rate*Ts = {delta!r} V must not exceed v_max - v_min = {hi - lo!r} V")
    amp = (
        0.02 * (hi - lo)
        if min_amplitude is None
        else check_positive("min_amplitude", min_amplitude)
    )
    m_a = max(1, math.ceil(amp / delta - 1e-9))
    if m_a > n_levels:
        raise ParameterError(
            f"min_amplitude must be <= v_max - v_min (on the grid of rate*Ts = {delta!r} V), "
            f"got {amp!r}"
        )
    # integer turning levels: up from a -> [a + m_a, L]; down from b -> [0, b - m_a]
    levels = [0]
    for i in range(n_rev + 1):
        cur = levels[-1]
        if i % 2 == 0:
            nxt = int(rng.integers(cur + m_a, n_levels + 1))
        else:
            nxt = int(rng.integers(0, cur - m_a + 1))
        levels.append(nxt)
    lev = np.asarray(levels, dtype=np.int64)
    steps = np.abs(np.diff(lev))
    k_turn = np.concatenate([[0], np.cumsum(steps)])
    k = np.arange(int(k_turn[-1]) + 1)
    # integer level at each sample, by linear interpolation between turning samples
    seg = np.clip(np.searchsorted(k_turn, k, side="right") - 1, 0, len(steps) - 1)
    direction = np.sign(lev[seg + 1] - lev[seg])
    level = lev[seg] + direction * (k - k_turn[seg])
    v = np.minimum(lo + level * delta, hi)  # guard against a last-ulp overshoot of v_max
    t = k * dt
    return t, v


def turning_points(v: npt.ArrayLike) -> np.ndarray:
    """Indices of the strict turning points (direction reversals) of a sampled signal.

    Flat stretches are skipped: a reversal is reported at the first sample where the
    signal stops moving in the old direction. The first and last samples are not
    included.

    Parameters
    ----------
    v : array_like
        1-D signal.

    Returns
    -------
    numpy.ndarray
        Integer indices, increasing.
    """
    va = as_finite_1d("v", v)
    d = np.sign(np.diff(va))
    nz = np.flatnonzero(d)
    if nz.size < 2:
        return np.zeros(0, dtype=np.int64)
    change = np.flatnonzero(d[nz[1:]] != d[nz[:-1]])
    # the reversal happens at the sample between segment nz[i] and the next nonzero one
    return (nz[change] + 1).astype(np.int64)
