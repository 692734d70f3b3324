"""Dispatch of built-in controllers inside the compiled simulation loop.

``controller_step(kind, ...)`` calls the numba kernel of the controller whose
``kind`` code is given; the Python ``step`` methods call the same kernels.  It is
inlined into its caller; the simulation's loops are compiled once per controller kind
with ``kind`` a compile-time constant, so numba prunes the other branches and each loop
contains (and compiles) only its own controller.
"""

from __future__ import annotations

import numba
import numpy as np

from piezodob.control.adrc import KIND_ADRC_FF, adrc_ff_step
from piezodob.control.basic import (
    KIND_INVERSE_FEEDFORWARD,
    KIND_LINEAR_FEEDBACK,
    KIND_OPEN_LOOP,
    inverse_feedforward_step,
    linear_feedback_step,
    open_loop_step,
)
from piezodob.control.pid import KIND_PID_FF, pid_ff_step
from piezodob.control.piezo_smc import KIND_PIEZO_SMC, piezo_smc_step

__all__ = ["COMPILED_KINDS", "builtin_class", "builtin_classes", "controller_step"]

#: kind codes the compiled loop knows
COMPILED_KINDS = frozenset(
    {KIND_OPEN_LOOP, KIND_LINEAR_FEEDBACK, KIND_INVERSE_FEEDFORWARD, KIND_PIEZO_SMC,
     KIND_PID_FF, KIND_ADRC_FF}
)


def builtin_classes(kind: int) -> tuple[type, ...]:
    """The built-in controller classes that implement compiled ``kind`` (empty if none).

    The compiled loop reads a controller's parameter and state vectors at the offsets
    its kernel declares, so only a genuine instance of one of these classes may run
    there: a Python class that merely claims a compiled ``kind`` would make it read out
    of bounds.  Two classes share a kernel where the reduced-order design is a mode of
    it: :class:`~piezodob.control.piezo_smc.PiezoSMC1` (kind 3) and
    :class:`~piezodob.control.adrc.ADRC1Feedforward` (kind 5).
    """
    from piezodob.control.adrc import ADRC1Feedforward, ADRCFeedforward
    from piezodob.control.basic import InverseFeedforward, LinearFeedback, OpenLoop
    from piezodob.control.pid import PIDFeedforward
    from piezodob.control.piezo_smc import PiezoSMC, PiezoSMC1

    return {KIND_OPEN_LOOP: (OpenLoop,), KIND_LINEAR_FEEDBACK: (LinearFeedback,),
            KIND_INVERSE_FEEDFORWARD: (InverseFeedforward,),
            KIND_PIEZO_SMC: (PiezoSMC, PiezoSMC1), KIND_PID_FF: (PIDFeedforward,),
            KIND_ADRC_FF: (ADRCFeedforward, ADRC1Feedforward)}.get(kind, ())


def builtin_class(kind: int) -> type | None:
    """The primary built-in controller class of compiled ``kind`` (None if none); every
    class that may run that kernel: :func:`builtin_classes`."""
    classes = builtin_classes(kind)
    return classes[0] if classes else None


@numba.njit(cache=True, inline="always")
def controller_step(
    kind: int, p: np.ndarray, s: np.ndarray, k: int, y: np.ndarray, ref: np.ndarray,
    oracle: np.ndarray, u_out: np.ndarray, sig: np.ndarray,
) -> None:
    """Run one tick of the built-in controller ``kind`` (see :mod:`..base`)."""
    if kind == KIND_OPEN_LOOP:
        open_loop_step(p, s, k, y, ref, oracle, u_out, sig)
    elif kind == KIND_LINEAR_FEEDBACK:
        linear_feedback_step(p, s, k, y, ref, oracle, u_out, sig)
    elif kind == KIND_INVERSE_FEEDFORWARD:
        inverse_feedforward_step(p, s, k, y, ref, oracle, u_out, sig)
    elif kind == KIND_PIEZO_SMC:
        piezo_smc_step(p, s, k, y, ref, oracle, u_out, sig)
    elif kind == KIND_PID_FF:
        pid_ff_step(p, s, k, y, ref, oracle, u_out, sig)
    elif kind == KIND_ADRC_FF:
        adrc_ff_step(p, s, k, y, ref, oracle, u_out, sig)
