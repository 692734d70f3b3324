"""Metrics of runs: tracking errors, windows, chattering, hysteresis loop width."""

from __future__ import annotations

import numpy as np

from piezodob.experiments.config import WINDOW_SKIP
from piezodob.sim.result import SimulationResult

__all__ = ["loop_width_pct", "tracking_metrics", "window_metrics"]


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(a**2))) if a.size else float("nan")


def window_metrics(res: SimulationResult, start: float, end: float) -> dict[str, float]:
    """RMS and max error [µm] over ``[start + 0.5 s, end)`` (true position)."""
    sl = (res.t >= start + WINDOW_SKIP) & (res.t < end)
    e = res.error[sl]
    return {"rms_error_um": _rms(e) * 1e6,
            "max_error_um": float(np.max(np.abs(e))) * 1e6 if e.size else float("nan")}


def tracking_metrics(res: SimulationResult, windows: dict[str, list[float]],
                     ref_ptp: float) -> dict[str, object]:
    """Metrics of one controller's run (the metrics.json schema, docs/metrics.md).

    Whole-run figures skip the first 0.5 s (the start from rest at 0 V).
    ``rms_error_pct`` is of the reference's peak-to-peak range ``ref_ptp`` [m];
    ``chattering_v`` is the mean absolute change of the applied voltage per sample.
    """
    whole = window_metrics(res, 0.0, float(res.t[-1]) + 1.0)
    sl = res.t >= WINDOW_SKIP
    return {
        "rms_error_um": whole["rms_error_um"],
        "max_error_um": whole["max_error_um"],
        "rms_error_pct": 100.0 * whole["rms_error_um"] * 1e-6 / ref_ptp,
        "rms_voltage_v": _rms(res.v[sl]),
        "chattering_v": float(np.mean(np.abs(np.diff(res.v[sl])))),
        "windows": {name: window_metrics(res, a, b) for name, (a, b) in windows.items()},
    }


def loop_width_pct(u: np.ndarray, y: np.ndarray, n_half: int) -> float:
    """Hysteresis width of the last cycle of a periodic triangle input.

    ``u`` rises over ``n_half`` samples and falls over the next ``n_half``; the last
    ``2 n_half + 1`` samples form the cycle.  Width = max over the input grid of
    ``|y_down - y_up|``, in % of the cycle's output range.
    """
    last_u = u[-(2 * n_half + 1):]
    last_y = y[-(2 * n_half + 1):]
    up = last_y[: n_half + 1]
    down = last_y[n_half:][::-1]
    if not np.allclose(last_u[: n_half + 1], last_u[n_half:][::-1]):
        raise ValueError("loop_width_pct: the input's last cycle is not a symmetric triangle")
    return float(100.0 * np.max(np.abs(down - up)) / np.ptp(last_y))
