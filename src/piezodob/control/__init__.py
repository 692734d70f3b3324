"""Control layer: discrete-time controllers and observers.

Knows nothing of the simulator: a controller sees sampled measurements and the
reference, one tick at a time (:mod:`piezodob.control.base`).

Piezo actuator: :class:`PiezoSMC` (``smc``, ``dob-smc``, ``mdob-smc``),
:class:`InverseFeedforward` (``ff``), :class:`PIDFeedforward` (``pid-ff``),
:class:`ADRCFeedforward` (``adrc-ff``); reduced-order (first-order model)
designs: :class:`ADRC1Feedforward` (``adrc1-ff``), :class:`PiezoSMC1` (``smc1``,
``dob-smc1``, ``mdob-smc1``).  Loop margins of any of them:
:func:`loop_margins`; the linearised loop as python-control systems (``C``, ``G``,
``L``, ``S``, ``T``, disturbance to error): :class:`LoopPoint`.  Their parts, for
controllers of your own:
:class:`HysteresisCompensator` (the exact inverse with anti-windup memory),
:class:`Guard` (the fault guard's settings), the velocity estimators.
A loop's identified linear dynamics: :class:`DynamicsModel`.
Reference shaping (feedforward tables, repetitive control) around any of them:
:class:`Shaped`, :class:`Repetitive`, :class:`FeedforwardTable`, :func:`save_table`,
:func:`load_table`.
General control-affine plants:
:class:`GeneralSMC` and :func:`smc`, :func:`dob_smc`, :func:`modified_dob_smc`.
"""

from piezodob.control.adrc import ADRC1Feedforward, ADRCFeedforward
from piezodob.control.base import KIND_PYTHON, Controller
from piezodob.control.basic import InverseFeedforward, LinearFeedback, OpenLoop
from piezodob.control.compensator import HysteresisCompensator
from piezodob.control.dynamics import DynamicsModel
from piezodob.control.general import GeneralSMC, dob_smc, modified_dob_smc, smc
from piezodob.control.guard import Guard
from piezodob.control.loop import LoopPoint
from piezodob.control.margins import LoopMargins, loop_margins
from piezodob.control.pid import PIDFeedforward
from piezodob.control.piezo_smc import PiezoSMC, PiezoSMC1
from piezodob.control.shaping import (
    FeedforwardTable,
    Repetitive,
    Shaped,
    load_table,
    save_table,
)
from piezodob.control.velocity import (
    FilteredDifference,
    LevantDifferentiator,
    ModelObserver,
    OracleVelocity,
)

__all__ = [
    "KIND_PYTHON",
    "ADRC1Feedforward",
    "ADRCFeedforward",
    "Controller",
    "DynamicsModel",
    "FeedforwardTable",
    "FilteredDifference",
    "GeneralSMC",
    "Guard",
    "HysteresisCompensator",
    "InverseFeedforward",
    "LevantDifferentiator",
    "LinearFeedback",
    "LoopMargins",
    "LoopPoint",
    "ModelObserver",
    "OpenLoop",
    "OracleVelocity",
    "PIDFeedforward",
    "PiezoSMC",
    "PiezoSMC1",
    "Repetitive",
    "Shaped",
    "dob_smc",
    "load_table",
    "loop_margins",
    "modified_dob_smc",
    "save_table",
    "smc",
]
