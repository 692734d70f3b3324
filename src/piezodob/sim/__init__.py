"""Simulation layer: the sampled-data loop (ZOH, sub-stepped plant, sensor and
DAC models), its compiled fast path, and :class:`SimulationResult`."""

from piezodob.sim.components import DAC, Sensor
from piezodob.sim.loop import SimulationDivergedError, simulate
from piezodob.sim.reference import Constant, MultiSine, Reference, Sampled
from piezodob.sim.result import SimulationResult

__all__ = [
    "DAC",
    "Constant",
    "MultiSine",
    "Reference",
    "Sampled",
    "Sensor",
    "SimulationDivergedError",
    "SimulationResult",
    "simulate",
]
