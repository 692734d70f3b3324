"""Hypothesis strategies shared by the hysteresis tests."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st


def polyline(points: list[float], counts: int | list[int] = 20) -> np.ndarray:
    """Piecewise-linear samples through ``points``; segment ``j`` gets ``counts[j]``
    new samples (``counts`` may be one int for all), ending exactly at each point."""
    n_seg = len(points) - 1
    per = [counts] * n_seg if isinstance(counts, int) else list(counts)
    pieces = [np.array(points[:1], dtype=float)]
    for j in range(n_seg):
        pieces.append(np.linspace(points[j], points[j + 1], per[j] + 1)[1:])
    return np.concatenate(pieces)


@st.composite
def turning_point_signals(draw: st.DrawFn, max_points: int = 12) -> np.ndarray:
    """A piecewise-linear signal through random turning points.

    The points are drawn so that the signal has nested minor loops (each
    reversal may or may not pass the previous extremum), and each monotone
    segment gets a random number of samples.
    """
    pts = draw(
        st.lists(
            st.floats(-100.0, 100.0, allow_nan=False, allow_infinity=False),
            min_size=2,
            max_size=max_points,
        )
    )
    counts = draw(st.lists(st.integers(1, 15), min_size=len(pts) - 1, max_size=len(pts) - 1))
    return polyline(pts, counts)


@st.composite
def invertible_pi_params(draw: st.DrawFn, max_ops: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Thresholds ``0 = r_0 < ...`` and weights whose partial sums stay > 0
    (some weights negative, so the test covers saturating shapes too)."""
    n = draw(st.integers(1, max_ops))
    gaps = draw(st.lists(st.floats(0.5, 20.0), min_size=n - 1, max_size=n - 1))
    r = np.concatenate([[0.0], np.cumsum(gaps)])
    # partial sums W_i drawn directly in [0.2, 3], weights are their differences
    partial = np.array(draw(st.lists(st.floats(0.2, 3.0), min_size=n, max_size=n)))
    w = np.diff(partial, prepend=0.0)
    return r, w


@st.composite
def invertible_deadzones(draw: st.DrawFn, max_side: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Dead-zone thresholds (one is 0) and weights with every slope in [0.2, 3]."""
    n_pos = draw(st.integers(0, max_side))
    n_neg = draw(st.integers(0, max_side))
    pos = np.cumsum(draw(st.lists(st.floats(1.0, 30.0), min_size=n_pos, max_size=n_pos)))
    neg = -np.cumsum(draw(st.lists(st.floats(1.0, 30.0), min_size=n_neg, max_size=n_neg)))
    s0 = draw(st.floats(0.2, 3.0))
    sp = np.array(draw(st.lists(st.floats(0.2, 3.0), min_size=n_pos, max_size=n_pos)))
    sn = np.array(draw(st.lists(st.floats(0.2, 3.0), min_size=n_neg, max_size=n_neg)))
    gp = np.diff(np.concatenate([[s0], sp]))
    gn = np.diff(np.concatenate([[s0], sn]))
    d = np.concatenate([neg[::-1], [0.0], pos])
    g = np.concatenate([gn[::-1], [s0], gp])
    return d, g
