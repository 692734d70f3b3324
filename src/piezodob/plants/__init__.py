"""Plants layer: continuous-time plants (the general control-affine form of the
paper's eqs. 1–3 and its examples) and the external forces on the actuator.

This layer may use :mod:`piezodob.hysteresis`; it knows nothing of controllers or
the simulator.
"""

from piezodob.plants.forces import (
    FORCE_CONTACT,
    FORCE_SINE,
    FORCE_SWITCHED,
    FORCE_TABLE_WIDTH,
    FORCE_ZERO,
    ContactForce,
    Force,
    ForceSum,
    NoForce,
    SineForce,
    SwitchedForce,
    force_eval,
)
from piezodob.plants.general import (
    ControlAffinePlant,
    TwoLinkParams,
    XYStageParams,
    two_link_energy,
    two_link_fb,
    two_link_manipulator,
    two_link_mass_matrix,
    xy_stage,
    xy_stage_fb,
)

__all__ = [
    "FORCE_CONTACT",
    "FORCE_SINE",
    "FORCE_SWITCHED",
    "FORCE_TABLE_WIDTH",
    "FORCE_ZERO",
    "ContactForce",
    "ControlAffinePlant",
    "Force",
    "ForceSum",
    "NoForce",
    "SineForce",
    "SwitchedForce",
    "TwoLinkParams",
    "XYStageParams",
    "force_eval",
    "two_link_energy",
    "two_link_fb",
    "two_link_manipulator",
    "two_link_mass_matrix",
    "xy_stage",
    "xy_stage_fb",
]
