"""Experiments layer: scenarios, the identification and tracking experiments on the
simulated bench, metrics.

The public names below are imported on first use (``from piezodob.experiments import
identify_bench`` loads only what it needs), so that the command line starts fast.
Studies over batches of runs (tuning, Monte Carlo, learning, the batch evaluator) are
the layer above, :mod:`piezodob.studies`.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from piezodob.experiments.bench import Bench, bench_from
    from piezodob.experiments.config import Scenario, load_scenario, parse_scenario
    from piezodob.experiments.dynamics_id import identify_bench_dynamics, identify_dynamics
    from piezodob.experiments.identification import identify_bench, run_identification
    from piezodob.experiments.modelio import load_dynamics, load_model, save_model
    from piezodob.experiments.registry import CONTROLLERS, build_controller
    from piezodob.experiments.runner import run_scenario

#: public name -> the module that defines it
_EXPORTS = {
    "Bench": "bench", "bench_from": "bench",
    "Scenario": "config", "load_scenario": "config", "parse_scenario": "config",
    "identify_dynamics": "dynamics_id", "identify_bench_dynamics": "dynamics_id",
    "identify_bench": "identification", "run_identification": "identification",
    "load_model": "modelio", "save_model": "modelio", "load_dynamics": "modelio",
    "CONTROLLERS": "registry", "build_controller": "registry",
    "run_scenario": "runner",
}

__all__ = ["CONTROLLERS", "Bench", "Scenario", "bench_from", "build_controller",
           "identify_bench", "identify_bench_dynamics", "identify_dynamics", "load_dynamics",
           "load_model", "load_scenario", "parse_scenario", "run_identification",
           "run_scenario", "save_model"]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'piezodob.experiments' has no attribute {name!r}")
    return getattr(importlib.import_module(f"piezodob.experiments.{module}"), name)


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS])
