"""Metrics of runs: tracking errors, windows, chattering, hysteresis loop width."""

from __future__ import annotations

import numpy as np

from piezodob.experiments.config import WINDOW_SKIP
from piezodob.experiments.scan_metrics import reference_metrics
from piezodob.hysteresis.loops import last_cycle
from piezodob.sim.reference import Reference
from piezodob.sim.result import SimulationResult

__all__ = ["fault_metrics", "loop_width_pct", "tracking_metrics", "window_metrics"]

#: smallest recovery level [m] (see fault_metrics)
RECOVERY_ERROR = 1e-6


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(a**2))) if a.size else float("nan")


def window_metrics(res: SimulationResult, start: float, end: float) -> dict[str, float]:
    """RMS and max error [µm] over ``[start + 0.5 s, end)`` (true position)."""
    sl = (res.t >= start + WINDOW_SKIP) & (res.t < end)
    e = res.error[sl]
    return {"rms_error_um": _rms(e) * 1e6,
            "max_error_um": float(np.max(np.abs(e))) * 1e6 if e.size else float("nan")}


def tracking_metrics(res: SimulationResult, windows: dict[str, list[float]],
                     ref_ptp: float, reference: Reference | None = None
                     ) -> dict[str, object]:
    """Metrics of one controller's run (the metrics.json schema, docs/metrics.md).

    Whole-run figures skip the first 0.5 s (the start from rest at 0 V).
    ``rms_error_pct`` is of the reference's peak-to-peak range ``ref_ptp`` [m];
    ``chattering_v`` is the mean absolute change of the applied voltage per sample.
    With the run's ``reference``, the motion metrics it calls for are added
    (:func:`piezodob.experiments.scan_metrics.reference_metrics`: ``lines`` for a
    triangle scan, from 0.5 s on; ``steps`` for a step sequence).
    """
    whole = window_metrics(res, 0.0, float(res.t[-1]) + 1.0)
    sl = res.t >= WINDOW_SKIP
    return {
        "rms_error_um": whole["rms_error_um"],
        "max_error_um": whole["max_error_um"],
        "rms_error_pct": (100.0 * whole["rms_error_um"] * 1e-6 / ref_ptp if ref_ptp > 0
                          else float("nan")),
        "rms_voltage_v": _rms(res.v[sl]),
        "chattering_v": (float(np.mean(np.abs(np.diff(res.v[sl])))) if np.count_nonzero(sl)
                         > 1 else float("nan")),
        "windows": {name: window_metrics(res, a, b) for name, (a, b) in windows.items()},
        **(reference_metrics(res.t, res.x, res.reference, reference, start=WINDOW_SKIP)
           if reference is not None else {}),
    }


def loop_width_pct(u: np.ndarray, y: np.ndarray, n_half: int) -> float:
    """Hysteresis width of the last cycle of a periodic triangle input, in % of the
    cycle's output range (:func:`piezodob.hysteresis.last_cycle`: ``u`` rises over
    ``n_half`` samples and falls over the next ``n_half``)."""
    return last_cycle(u, y, n_half).width_percent


def fault_metrics(res: SimulationResult, fault_start: float, fault_end: float,
                  v_min: float, v_max: float) -> dict[str, object]:
    """What the fault scenarios check: fault counts, command sanity, recovery.

    ``counts`` are the controller's per-kind counts of rejected samples (its
    ``"fault"`` signal), ``injected`` the injected fault ticks per kind;
    ``recovery_s`` is the time after ``fault_end`` until ``|error|`` stays below the
    recovery level for the rest of the run (``None`` if it never does): twice the
    largest error before the fault (after the first 0.5 s), and at least 1 µm.
    """
    from piezodob.control.guard import FAULT_NAMES
    from piezodob.sim.faults import FAULT_CODES

    codes = res.signals.get("fault", np.zeros(res.t.size)).astype(int)
    counts = {name: int(np.sum(codes == i)) for i, name in enumerate(FAULT_NAMES) if i}
    inj = res.injected_faults
    injected = {name: int(np.sum(inj == c)) for name, c in FAULT_CODES.items() if c}
    pre = (res.t >= WINDOW_SKIP) & (res.t < fault_start)
    level = max(RECOVERY_ERROR, 2.0 * float(np.max(np.abs(res.error[pre]))) if pre.any()
                else RECOVERY_ERROR)
    late = np.abs(res.error) >= level
    after = res.t >= fault_end
    bad_after = np.flatnonzero(late & after)
    if bad_after.size == 0:
        recovery = 0.0
    elif bad_after[-1] == res.t.size - 1:
        recovery = float("nan")
    else:
        recovery = float(res.t[bad_after[-1] + 1] - fault_end)
    return {"counts": counts, "injected": injected,
            "v_finite": bool(np.all(np.isfinite(res.v))),
            "v_within_limits": bool(np.all((res.v >= v_min) & (res.v <= v_max))),
            "recovery_s": recovery, "recovery_level_um": level * 1e6,
            "max_error_um_after": float(np.max(np.abs(res.error[after]))) * 1e6}
