"""Run scenarios: the identification experiment and the tracking comparisons."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from piezodob.experiments.bench import Bench, bench_from
from piezodob.experiments.config import Scenario, ScenarioError
from piezodob.experiments.identification import IdentificationOutcome, run_identification
from piezodob.experiments.metrics import tracking_metrics
from piezodob.experiments.modelio import load_model
from piezodob.experiments.registry import build_controller
from piezodob.hysteresis import ModifiedPI
from piezodob.hysteresis.base import PlayHysteresis
from piezodob.plants.forces import NoForce, SwitchedForce
from piezodob.sim import MultiSine, SimulationResult, simulate
from piezodob.sim.faults import SensorFault

__all__ = ["TrackingOutcome", "run_scenario", "run_tracking"]

Progress = Callable[[str], None]


@dataclass(eq=False)
class TrackingOutcome:
    """Per-controller results and metrics of a tracking scenario."""

    scenario: str
    data: dict[str, Any]
    results: dict[str, SimulationResult] = field(default_factory=dict)
    metrics: dict[str, dict[str, Any]] = field(default_factory=dict)


def reference_of(data: dict[str, Any]) -> MultiSine:
    """The scenario's reference (µm in the file, metres inside)."""
    r = data["reference"]
    return MultiSine(r["offset_um"] * 1e-6, np.array(r["amplitudes_um"]) * 1e-6,
                     np.array(r["omegas"], dtype=float))


def force_of(data: dict[str, Any]) -> SwitchedForce | NoForce:
    """The scenario's external force (none if absent)."""
    f = data.get("force")
    if not f:
        return NoForce()
    return SwitchedForce(f["magnitude_n"], f["t_on"], f.get("t_off", math.inf),
                         rise_time=f.get("rise_time", 0.0))


def faults_of(data: dict[str, Any]) -> tuple[SensorFault, ...]:
    """The scenario's injected measurement fault (none if absent)."""
    f = data.get("fault")
    if not f:
        return ()
    return (SensorFault(f["kind"], f["t_start"], f["t_end"],
                        magnitude=f.get("magnitude_um", 0.0) * 1e-6, every=f.get("every", 1)),)


def run_tracking(data: dict[str, Any], bench: Bench, model: PlayHysteresis,
                 controllers: list[str] | None = None,
                 progress: Progress | None = None) -> TrackingOutcome:
    """Run each controller of a (timed) tracking scenario on the bench."""
    ref = reference_of(data)
    force = force_of(data)
    ptp = ref.peak_to_peak
    out = TrackingOutcome(data["name"], data)
    for name in controllers or data["controllers"]:
        if progress:
            progress(f"{data['name']}: {name}")
        ctrl = build_controller(name, model, Ts=bench.Ts,
                                observer_on=data.get("observer", {}).get("on", 0.0),
                                gains=data.get("gains"))
        res = simulate(bench.plant, ctrl, ref, data["duration"], force=force,
                       faults=faults_of(data), **bench.kwargs())
        out.results[name] = res
        out.metrics[name] = tracking_metrics(res, data.get("windows", {}), ptp)
    return out


def model_for(data: dict[str, Any], identified: PlayHysteresis | None, bench: Bench,
              source: str) -> PlayHysteresis:
    """The model a tracking scenario uses: its ``[model].file``; else ``identified``
    when it matches the scenario's ``[model]`` settings (operators, kind); else a
    fresh identification with those settings."""
    mod = data.get("model", {})
    if "file" in mod:
        path = Path(mod["file"])
        if not path.is_absolute() and not source.startswith("<"):
            path = Path(source).parent / path
        return load_model(path)
    if identified is not None:
        kind = "asymmetric" if isinstance(identified, ModifiedPI) else "classical"
        if (mod.get("operators", identified.n_operators) == identified.n_operators
                and mod.get("kind", kind) == kind):
            return identified
    return run_identification({"model": mod}, bench).model


def run_scenario(scenario: Scenario, *, quick: bool = False, controllers: list[str] | None
                 = None, identified: PlayHysteresis | None = None,
                 progress: Progress | None = None) -> IdentificationOutcome | TrackingOutcome:
    """Run one scenario (``quick`` shortens it)."""
    data = scenario.timed(quick)
    bench = bench_from(data.get("bench", {}))
    if scenario.kind == "identification":
        if progress:
            progress(f"{scenario.name}: fit and validation")
        return run_identification(data, bench)
    if controllers:
        from piezodob.experiments.registry import CONTROLLERS

        for c in controllers:
            if c not in CONTROLLERS:
                raise ScenarioError(f"unknown controller {c!r}; known: {', '.join(CONTROLLERS)}")
    model = model_for(data, identified, bench, scenario.source)
    return run_tracking(data, bench, model, controllers, progress)


def jsonable(obj: Any) -> Any:
    """Floats that JSON can hold (NaN/inf become None)."""
    if isinstance(obj, dict):
        return {k: jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if isinstance(obj, float | np.floating):
        f = float(obj)
        return f if math.isfinite(f) else None
    return obj


def dumps(obj: Any) -> str:
    """JSON text of ``obj`` (see :func:`jsonable`)."""
    return json.dumps(jsonable(obj), indent=2)
