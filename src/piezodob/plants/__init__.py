"""Plants layer: continuous-time plants (the general control-affine form of the
paper's eqs. 1–3 and its examples) and the external forces on the actuator.

This layer may use :mod:`piezodob.hysteresis`; it knows nothing of controllers or
the simulator.
"""

from piezodob.plants.examples import (
    TwoLinkParams,
    XYStageParams,
    two_link_energy,
    two_link_manipulator,
    two_link_mass_matrix,
    xy_stage,
)
from piezodob.plants.forces import (
    ContactForce,
    Force,
    ForceSum,
    NoForce,
    SineForce,
    SwitchedForce,
)
from piezodob.plants.general import ControlAffinePlant
from piezodob.plants.piezo import PiezoActuator

__all__ = [
    "ContactForce",
    "ControlAffinePlant",
    "Force",
    "ForceSum",
    "NoForce",
    "PiezoActuator",
    "SineForce",
    "SwitchedForce",
    "TwoLinkParams",
    "XYStageParams",
    "two_link_energy",
    "two_link_manipulator",
    "two_link_mass_matrix",
    "xy_stage",
]
