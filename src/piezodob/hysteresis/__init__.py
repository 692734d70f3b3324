"""Hysteresis layer: play operator, Prandtl–Ishlinskii models, exact inverses,
identification, and the "true" actuator hysteresis used in simulation.

This layer knows nothing of plants, controllers or the simulator.
"""

from piezodob.hysteresis.base import ChainArrays, PlayHysteresis
from piezodob.hysteresis.deadzone import DeadZone
from piezodob.hysteresis.identify import FitReport, PIFit, fit_pi, fit_report, uniform_thresholds
from piezodob.hysteresis.modified import InverseModifiedPI, ModifiedPI
from piezodob.hysteresis.pi import PrandtlIshlinskii
from piezodob.hysteresis.play import chain_apply, chain_step, play

__all__ = [
    "ChainArrays",
    "DeadZone",
    "FitReport",
    "InverseModifiedPI",
    "ModifiedPI",
    "PIFit",
    "PlayHysteresis",
    "PrandtlIshlinskii",
    "chain_apply",
    "chain_step",
    "fit_pi",
    "fit_report",
    "play",
    "uniform_thresholds",
]
