"""Hysteresis layer: play operator, Prandtl–Ishlinskii models, exact inverses,
identification, and the "true" actuator hysteresis used in simulation.

This layer knows nothing of plants, controllers or the simulator.
"""

from piezodob.hysteresis.base import PlayHysteresis
from piezodob.hysteresis.boucwen import BoucWenHysteresis, BoucWenParams
from piezodob.hysteresis.creep import CreepParams, LinearCreep
from piezodob.hysteresis.deadzone import DeadZone
from piezodob.hysteresis.diagnose import check_identifiable
from piezodob.hysteresis.identify import (
    FitReport,
    PIFit,
    fit_pi,
    fit_report,
    predict_record,
    uniform_thresholds,
)
from piezodob.hysteresis.lag import LagEstimate, estimate_lag
from piezodob.hysteresis.loops import LoopMetrics, last_cycle, measure_loop
from piezodob.hysteresis.modified import InverseModifiedPI, ModifiedPI
from piezodob.hysteresis.pi import PrandtlIshlinskii
from piezodob.hysteresis.play import play
from piezodob.hysteresis.signals import decreasing_triangle, random_quasistatic

__all__ = [
    "BoucWenHysteresis",
    "BoucWenParams",
    "CreepParams",
    "DeadZone",
    "FitReport",
    "InverseModifiedPI",
    "LagEstimate",
    "LinearCreep",
    "LoopMetrics",
    "ModifiedPI",
    "PIFit",
    "PlayHysteresis",
    "PrandtlIshlinskii",
    "check_identifiable",
    "decreasing_triangle",
    "estimate_lag",
    "fit_pi",
    "fit_report",
    "last_cycle",
    "measure_loop",
    "play",
    "predict_record",
    "random_quasistatic",
    "uniform_thresholds",
]
