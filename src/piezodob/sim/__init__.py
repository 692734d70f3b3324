"""Simulation layer: the sampled-data loop (:func:`simulate`: ZOH, the plant advanced
exactly or sub-stepped, sensor and DAC models, faults), each tick written once for the
compiled loops and the Python path (:mod:`piezodob.sim.piezo`, :mod:`piezodob.sim.affine`),
batch runs with in-kernel metrics (:func:`simulate_batch`), and :class:`SimulationResult`."""

from piezodob.sim.batch import BatchResult, simulate_batch
from piezodob.sim.components import DAC, Sensor
from piezodob.sim.faults import SensorFault
from piezodob.sim.loop import SimulationDivergedError, simulate
from piezodob.sim.reference import (
    Constant,
    Lissajous,
    MultiSine,
    Raster,
    Reference,
    Sampled,
    Spiral,
    StepSequence,
    TriangleScan,
)
from piezodob.sim.result import SimulationResult

__all__ = [
    "DAC",
    "BatchResult",
    "Constant",
    "Lissajous",
    "MultiSine",
    "Raster",
    "Reference",
    "Sampled",
    "Sensor",
    "SensorFault",
    "SimulationDivergedError",
    "SimulationResult",
    "Spiral",
    "StepSequence",
    "TriangleScan",
    "simulate",
    "simulate_batch",
]
