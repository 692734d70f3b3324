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
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

from piezodob.control.velocity import OracleVelocity
from piezodob.errors import ParameterError
from piezodob.experiments.bench import Bench
from piezodob.experiments.config import gains_for
from piezodob.experiments.metrics import tracking_metrics
from piezodob.experiments.registry import build_controller
from piezodob.experiments.runner import Job, force_of, reference_of, run_jobs
from piezodob.hysteresis.base import PlayHysteresis
from piezodob.sim import DAC, Sensor, SimulationResult, simulate
from piezodob.sim.loop import TS_RANGE

__all__ = ["budget_jobs", "budget_metrics", "budget_rows", "budget_variants", "error_budget"]


def budget_variants(bench: Bench, model: PlayHysteresis
                    ) -> list[tuple[str, str, Bench, dict[str, Any]]]:
    """The budget's runs: ``(cause, how, bench, extra controller arguments)``; the
    first is the baseline (the default bench and law).

    Raises
    ------
    ParameterError
        If the 10x faster loop of the sampling rows would run below the smallest
        period (:data:`piezodob.sim.loop.TS_RANGE`).
    """
    if bench.Ts / 10 < TS_RANGE[0]:
        raise ParameterError(
            f"error budget: its sampling rows run 10x faster, at Ts = {bench.Ts / 10:g} s, "
            f"below the smallest period {TS_RANGE[0]:g} s; the budget needs a bench with "
            f"Ts >= {10 * TS_RANGE[0]:g} s")
    filt_lag = 1.0 / (2 * math.pi * 50.0)  # the default velocity filter (50 Hz)
    return [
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


def _windows(data: dict[str, Any]) -> dict[str, list[float]]:
    return data.get("windows") or {"second_half": [data["duration"] / 2, data["duration"]]}


def budget_metrics(data: dict[str, Any], result: SimulationResult) -> dict[str, Any]:
    """Tracking metrics of one budget run, over the budget's windows (the scenario's,
    or the second half of the run if it has none)."""
    return tracking_metrics(result, _windows(data), reference_of(data).peak_to_peak)


def _budget_run(data: dict[str, Any], bench: Bench, model: PlayHysteresis, controller: str,
                extra: dict[str, Any]) -> dict[str, Any]:
    ctrl = build_controller(controller, model, Ts=bench.Ts, delay=int(bench.delay),
                            observer_on=data.get("observer", {}).get("on", 0.0),
                            gains=gains_for(data, controller), extra=extra)
    res = simulate(bench.plant, ctrl, reference_of(data), data["duration"],
                   force=force_of(data), **bench.kwargs())
    return budget_metrics(data, res)


def budget_jobs(data: dict[str, Any], bench: Bench, model: PlayHysteresis,
                controller: str = "mdob-smc", *,
                baseline: bool = True) -> list[Job[dict[str, Any]]]:
    """One job per budget run (:func:`budget_variants` order), each returning the
    run's :func:`budget_metrics`.

    Parameters
    ----------
    data : dict
        The timed tracking scenario.
    bench : Bench
        The default bench of the scenario.
    model : PlayHysteresis
        The identified model.
    controller : str, default "mdob-smc"
        The controller whose error is budgeted.
    baseline : bool, default True
        Include the baseline run; leave it out when the caller already has it (the
        scenario's own run of ``controller`` on ``bench`` with ``model``, no faults:
        the same run) and passes its :func:`budget_metrics` to :func:`budget_rows`.

    Returns
    -------
    list of Job
    """
    variants = budget_variants(bench, model)[0 if baseline else 1:]
    return [Job(_budget_run, (data, b, model, controller, extra),
                label=f"error budget ({controller}), {data['name']}: {how}",
                cost=data["duration"] / b.Ts * b.n_sub)
            for _, how, b, extra in variants]


def budget_rows(bench: Bench, model: PlayHysteresis,
                metrics: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The budget table from the runs' metrics (baseline first, then the
    :func:`budget_variants` order).

    Returns
    -------
    list of dict
        Rows ``{"cause", "how", "rms_error_um", "windows", "change_pct",
        "windows_change_pct"}``; the first is the baseline.
    """
    rows: list[dict[str, Any]] = []
    base = None
    for (cause, how, _, _), m in zip(budget_variants(bench, model), metrics, strict=True):
        row = {"cause": cause, "how": how, "rms_error_um": m["rms_error_um"],
               "windows": {w: v["rms_error_um"] for w, v in m["windows"].items()}}
        base = row if base is None else base
        row["change_pct"] = 100.0 * (row["rms_error_um"] / base["rms_error_um"] - 1.0)
        row["windows_change_pct"] = {w: 100.0 * (v / base["windows"][w] - 1.0)
                                     for w, v in row["windows"].items()}
        rows.append(row)
    return rows


def error_budget(data: dict[str, Any], bench: Bench, model: PlayHysteresis,
                 controller: str = "mdob-smc", *, baseline: SimulationResult | None = None,
                 workers: int = 1) -> list[dict[str, Any]]:
    """The error budget of ``controller`` on a (timed) tracking scenario.

    Parameters
    ----------
    data : dict
        The timed tracking scenario.
    bench : Bench
        Its default bench.
    model : PlayHysteresis
        The identified model.
    controller : str, default "mdob-smc"
        The controller.
    baseline : SimulationResult, optional
        The baseline run if already done (``controller`` on ``bench`` with
        ``model``, no faults); otherwise it is run.
    workers : int, default 1
        Threads for the runs (see :func:`piezodob.experiments.runner.run_jobs`);
        the rows are the same for any number.

    Returns
    -------
    list of dict
        Rows ``{"cause", "how", "rms_error_um", "change_pct", ...}`` (see
        :func:`budget_rows`); the first is the baseline.
    """
    jobs = budget_jobs(data, bench, model, controller, baseline=baseline is None)
    metrics = run_jobs(jobs, workers)
    if baseline is not None:
        metrics.insert(0, budget_metrics(data, baseline))
    return budget_rows(bench, model, metrics)
