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

from piezodob.control.baselines import KIND_ADRC_FF, KIND_PID_FF, adrc_ff_step, pid_ff_step
from piezodob.control.basic import (
    KIND_INVERSE_FEEDFORWARD,
    KIND_LINEAR_FEEDBACK,
    KIND_OPEN_LOOP,
    inverse_feedforward_step,
    linear_feedback_step,
    open_loop_step,
)
from piezodob.control.piezo_smc import KIND_PIEZO_SMC, piezo_smc_step

__all__ = ["COMPILED_KINDS", "controller_step"]

#: kind codes the compiled loop knows
COMPILED_KINDS = frozenset(
    {KIND_OPEN_LOOP, KIND_LINEAR_FEEDBACK, KIND_INVERSE_FEEDFORWARD, KIND_PIEZO_SMC,
     KIND_PID_FF, KIND_ADRC_FF}
)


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
