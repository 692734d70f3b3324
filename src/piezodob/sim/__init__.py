"""Simulation layer: the sampled-data loop (ZOH, sub-stepped plant, sensor and
DAC models), its compiled fast path, and :class:`SimulationResult`."""

from piezodob.sim.batch import BatchResult, simulate_batch
from piezodob.sim.components import DAC, Sensor
from piezodob.sim.faults import SensorFault
from piezodob.sim.loop import SimulationDivergedError, simulate
from piezodob.sim.reference import Constant, MultiSine, Reference, Sampled
from piezodob.sim.result import SimulationResult

__all__ = [
    "DAC",
    "BatchResult",
    "Constant",
    "MultiSine",
    "Reference",
    "Sampled",
    "Sensor",
    "SensorFault",
    "SimulationDivergedError",
    "SimulationResult",
    "simulate",
    "simulate_batch",
]
