"""The identification experiment (paper Fig. 8) on the simulated bench.

1. The quasi-static decreasing triangle is applied to the true actuator through the
   sampled loop (DAC, amplifier, sensor noise and ADC); the voltage applied over
   ``[t_k, t_{k+1})`` is paired with the sample taken at ``t_{k+1}``, the response
   to it.
2. ``fit_pi`` identifies the model; the fit report is in % of the output range.
3. Validation: a different quasi-static input with nested minor loops.
4. Hysteresis width of the major loop, open loop (voltage to position) and with the
   inverse compensation (``ff``: desired to measured position), last of two cycles.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from piezodob._resources import check_memory
from piezodob.control.basic import InverseFeedforward, OpenLoop
from piezodob.experiments.bench import Bench
from piezodob.experiments.config import ScenarioError
from piezodob.experiments.metrics import loop_width_pct
from piezodob.hysteresis import decreasing_triangle, fit_pi, fit_report, random_quasistatic
from piezodob.hysteresis.base import PlayHysteresis
from piezodob.hysteresis.identify import fit_bytes
from piezodob.sim import Constant, Sampled, simulate
from piezodob.sim.loop import run_bytes

__all__ = ["IdentificationOutcome", "identified_model", "identify_bench", "run_identification"]

DEFAULTS = {"v_min": -20.0, "v_max": 120.0, "cycles": 10, "period": 20.0,
            "reversals": 20, "rate": 10.0, "val_seed": 1, "operators": 10,
            "kind": "classical"}


@dataclass(frozen=True, eq=False)
class IdentificationOutcome:
    """Model, metrics and traces of the identification experiment."""

    model: PlayHysteresis
    metrics: dict[str, float]
    traces: dict[str, dict[str, np.ndarray]]


def _triangle(lo: float, hi: float, n_half: int, cycles: int) -> np.ndarray:
    up = np.linspace(lo, hi, n_half + 1)
    cycle = np.concatenate([up[:-1], up[::-1][:-1]])
    return np.concatenate([np.tile(cycle, cycles), up[:1]])


def _open_loop(bench: Bench, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Applied voltage and the sample that answers it (``v_k`` -> ``y_{k+1}``); the
    actuator starts at rest at the first voltage."""
    res = simulate(bench.plant, OpenLoop(v), Constant(np.zeros(1)), (v.size + 1) * bench.Ts,
                   v0=float(v[0]), **bench.kwargs())
    return res.v[:-1], res.y[1:]


def run_identification(data: dict[str, Any], bench: Bench, *,
                       workers: int = 1) -> IdentificationOutcome:
    """Run the experiment described by a (timed) identification scenario.

    Parameters
    ----------
    data : dict
        The timed identification scenario.
    bench : Bench
        The simulated bench.
    workers : int, default 1
        Threads for the three open-loop runs (identification, validation, major
        loop), which are independent.  The outcome is the same for any number.

    Returns
    -------
    IdentificationOutcome
    """
    from piezodob.experiments.runner import Job, run_jobs  # runner imports this module

    # open-loop experiments play a voltage table (a wave generator): no computation
    # sits between sample and command, so the bench's computation delay does not apply
    bench = replace(bench, delay=False)

    inp, val, mod = data.get("input", {}), data.get("validation", {}), data.get("model", {})
    v_min = inp.get("v_min", DEFAULTS["v_min"])
    v_max = inp.get("v_max", DEFAULTS["v_max"])
    period = inp.get("period", DEFAULTS["period"])
    for key, v in (("v_min", v_min), ("v_max", v_max)):
        if not bench.plant.v_min <= v <= bench.plant.v_max:
            raise ScenarioError(f"key 'input.{key}' = {v:g} V is outside the amplifier range "
                                f"[{bench.plant.v_min:g}, {bench.plant.v_max:g}] V")
    cycles = inp.get("cycles", DEFAULTS["cycles"])
    reversals = val.get("reversals", DEFAULTS["reversals"])
    rate = val.get("rate", DEFAULTS["rate"])
    # the identification record, the validation record (each reversal sweeps at most
    # the range at ``rate``) and the two-cycle major loop, before anything is allocated
    n_all = (cycles * period + reversals * (v_max - v_min) / rate + 2 * period) / bench.Ts
    check_memory(run_bytes(round(n_all), 8) + fit_bytes(
        round(cycles * period / bench.Ts), mod.get("operators", DEFAULTS["operators"])),
        f"identification: {n_all:.3g} samples (input.cycles {cycles}, input.period "
        f"{period:g} s, validation.reversals {reversals}, validation.rate {rate:g} V/s)",
        "fewer cycles or reversals, a shorter period or a faster rate, or a larger Ts")
    n_ops = mod.get("operators", DEFAULTS["operators"])
    if cycles * period / bench.Ts < 4 * n_ops:
        raise ScenarioError(
            f"the identification record has {cycles * period / bench.Ts:.3g} samples "
            f"(input.cycles {cycles} x input.period {period:g} s / bench.Ts {bench.Ts:g} s), "
            f"too few for model.operators = {n_ops} (at least 4 per operator)")
    _, v_id = decreasing_triangle(v_min, v_max, cycles, period, bench.Ts)
    rng = np.random.default_rng(val.get("seed", DEFAULTS["val_seed"]))
    _, v_val = random_quasistatic(v_min, v_max, reversals, rate, bench.Ts, rng)
    n_half = round(period / (2 * bench.Ts))
    runs = [Job(_open_loop, (bench, v), label=label, cost=v.size) for v, label in (
        (v_id, "identification: open loop"), (v_val, "identification: validation"),
        (_triangle(v_min, v_max, n_half, 2), "identification: major loop"))]
    # all three before the fit: the fit's least squares use the BLAS threads, which
    # compete badly with running simulations
    (va, ya), (vv, yv), (vl, yl) = run_jobs(runs, workers)
    fit = fit_pi(va, ya, mod.get("operators", DEFAULTS["operators"]),
                 model=mod.get("kind", DEFAULTS["kind"]))
    val_rep = fit_report(fit.model, vv, yv)
    # major loops: open loop, and desired -> measured with the inverse compensation
    width_open = loop_width_pct(vl, yl, n_half)
    lo, hi = float(np.min(yl)), float(np.max(yl))
    x_d = _triangle(lo + 0.05 * (hi - lo), hi - 0.05 * (hi - lo), n_half, 2)
    res = simulate(bench.plant, InverseFeedforward(fit.model, Ts=bench.Ts),
                   Sampled(np.append(x_d, x_d[-1]), bench.Ts), (x_d.size + 1) * bench.Ts,
                   **bench.kwargs())
    width_comp = loop_width_pct(x_d, res.y[1:], n_half)
    metrics = {
        "fit_rms_pct": fit.report.rms_error_pct,
        "fit_max_pct": fit.report.max_error_pct,
        "validation_rms_pct": val_rep.rms_error_pct,
        "validation_max_pct": val_rep.max_error_pct,
        "hysteresis_pct_open_loop": width_open,
        "hysteresis_pct_compensated": width_comp,
        "output_range_um": fit.report.output_range * 1e6,
    }
    traces = {
        "identification": {"v": va, "y": ya, "model": np.asarray(fit.model.apply(va))},
        "validation": {"v": vv, "y": yv, "model": np.asarray(fit.model.apply(vv))},
        "loop_open": {"v": vl, "y": yl},
        "loop_compensated": {"x_d": x_d, "y": res.y[1:]},
    }
    return IdentificationOutcome(fit.model, metrics, traces)


def identified_model(data: dict[str, Any], bench: Bench, *,
                     cache: bool = True,
                     progress: Callable[[str], None] | None = None) -> PlayHysteresis:
    """The model :func:`run_identification` identifies for ``data`` on ``bench``, through
    the content-addressed disk cache (:mod:`piezodob.experiments.cache`): a second call
    with the same bench, truth, excitation and seeds (in this process or another) reads
    the model instead of running the experiment, bit for bit the same model.

    Parameters
    ----------
    data : dict
        The timed identification settings (``[input]``, ``[validation]``, ``[model]``).
    bench : Bench
        The simulated bench (its computation delay is not used).
    cache : bool, default True
        Use the cache (``False``: always identify).
    progress : callable, optional
        Told when the model is identified rather than read from the cache (default:
        quiet).

    Returns
    -------
    PlayHysteresis
    """
    from piezodob.experiments.cache import cached_model

    bench = replace(bench, delay=False)  # the open-loop experiment does not use it
    settings = {k: data.get(k, {}) for k in ("input", "validation", "model")}
    model, _ = cached_model(bench, settings, lambda: run_identification(data, bench).model,
                            directory=True if cache else None, progress=progress)
    return model


def identify_bench(*, quick: bool = False, operators: int | None = None,
                   kind: str | None = None, bench: Bench | None = None) -> PlayHysteresis:
    """The model ``piezodob reproduce`` identifies: the built-in ``identification``
    scenario (the paper's Fig. 8 experiment) run on the default simulated bench.

    Parameters
    ----------
    quick : bool, default False
        The scenario's ``--quick`` version (fewer cycles; about a second).
    operators : int, optional
        Play operators of the fit (default the scenario's, 10).
    kind : {"classical", "asymmetric"}, optional
        The model kind (default the scenario's, classical).
    bench : Bench, optional
        Another bench (:func:`~piezodob.experiments.bench.bench_from`); default the
        scenario's.

    Returns
    -------
    PrandtlIshlinskii or ModifiedPI
        The identified model, in SI units (volts to metres).

    Examples
    --------
    >>> from piezodob.experiments import identify_bench
    >>> model = identify_bench(quick=True)
    >>> model.n_operators
    10
    """
    from piezodob.experiments.bench import bench_from
    from piezodob.experiments.config import load_scenario, parse_scenario

    sc = load_scenario("identification")
    data = sc.data
    if operators is not None or kind is not None:
        data = {**data, "model": {**data.get("model", {}),
                                  **({} if operators is None else {"operators": operators}),
                                  **({} if kind is None else {"kind": kind})}}
        sc = parse_scenario(data, f"{sc.source} (identify_bench)")
    timed = sc.timed(quick)
    b = bench if bench is not None else bench_from(timed.get("bench", {}), timed.get("plant"))
    return run_identification(timed, b).model
