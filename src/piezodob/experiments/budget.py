"""Error budget of a controller: remove one cause of tracking error at a time.

For a (timed) tracking scenario, the controller runs on the default bench, then
once per cause with only that cause removed:

==========================  ===================================================
cause removed               how
==========================  ===================================================
sensor noise, quantization  ideal sensor and DAC (no noise, no ADC/DAC grid)
hysteresis-model residual   the truth *is* the identified PI model
                            (``PiezoActuator(pi_truth=model)``): exact inverse
creep                       ``PiezoActuator(creep=None)``
sampling and hold           a 10x faster loop (``Ts = 0.1 ms``), with the bench's
                            sensor and with an ideal one (compare with the ideal-
                            sensor row: the faster loop amplifies ADC steps)
velocity estimation         the true velocity (``OracleVelocity``)
observer bandwidth          ``L = 100`` instead of 20 (5x)
==========================  ===================================================

and, as a candidate change to the law, the reference preview ``tau = Ts / 2``
(the hold's average delay) and ``tau = Ts/2 + 1/(2 pi f_c)`` (the hold plus the
velocity filter's lag).  Each row gives the RMS error over the whole run (after
0.5 s) and over the scenario's windows (the second half of the run if it has
none), and the changes from the baseline.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

from piezodob.control.velocity import OracleVelocity
from piezodob.experiments.bench import Bench
from piezodob.experiments.metrics import tracking_metrics
from piezodob.experiments.registry import build_controller
from piezodob.experiments.runner import force_of, reference_of
from piezodob.hysteresis.base import PlayHysteresis
from piezodob.sim import DAC, Sensor, simulate

__all__ = ["error_budget"]


def error_budget(data: dict[str, Any], bench: Bench, model: PlayHysteresis,
                 controller: str = "mdob-smc") -> list[dict[str, Any]]:
    """Rows ``{"cause", "how", "rms_error_um", "change_pct"}``; the first is the baseline."""
    ref, force = reference_of(data), force_of(data)
    obs_on = data.get("observer", {}).get("on", 0.0)
    filt_lag = 1.0 / (2 * math.pi * 50.0)  # the default velocity filter (50 Hz)
    variants = [
        ("baseline", "default bench and law", bench, {}),
        ("sensor noise and quantization", "ideal sensor and DAC",
         replace(bench, sensor=Sensor.ideal(), dac=DAC.ideal()), {}),
        ("hysteresis-model residual", "truth = identified PI model",
         replace(bench, plant=replace(bench.plant, pi_truth=model)), {}),
        ("creep", "no creep", replace(bench, plant=replace(bench.plant, creep=None)), {}),
        ("sampling and zero-order hold", "Ts = 0.1 ms", replace(bench, Ts=bench.Ts / 10), {}),
        ("sampling and hold, ideal sensor", "Ts = 0.1 ms, ideal sensor and DAC",
         replace(bench, Ts=bench.Ts / 10, sensor=Sensor.ideal(), dac=DAC.ideal()), {}),
        ("velocity estimation", "true velocity", bench, {"velocity": OracleVelocity()}),
        ("observer bandwidth", "L = 100 (5x)", bench, {"L": 100.0}),
        ("(law change) reference preview", "tau = Ts/2", bench, {"preview": bench.Ts / 2}),
        ("(law change) reference preview", "tau = Ts/2 + filter lag", bench,
         {"preview": bench.Ts / 2 + filt_lag}),
    ]
    rows: list[dict[str, Any]] = []
    base = None
    for cause, how, b, extra in variants:
        ctrl = build_controller(controller, model, Ts=b.Ts, observer_on=obs_on,
                                gains=data.get("gains"), extra=extra)
        res = simulate(b.plant, ctrl, ref, data["duration"], force=force, **b.kwargs())
        windows = data.get("windows") or {"second_half": [data["duration"] / 2,
                                                          data["duration"]]}
        m = tracking_metrics(res, windows, ref.peak_to_peak)
        row = {"cause": cause, "how": how, "rms_error_um": m["rms_error_um"],
               "windows": {w: v["rms_error_um"] for w, v in m["windows"].items()}}
        base = row if base is None else base
        row["change_pct"] = 100.0 * (row["rms_error_um"] / base["rms_error_um"] - 1.0)
        row["windows_change_pct"] = {w: 100.0 * (v / base["windows"][w] - 1.0)
                                     for w, v in row["windows"].items()}
        rows.append(row)
    return rows
