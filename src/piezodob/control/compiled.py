"""Dispatch of built-in controllers inside the compiled simulation loop.

:data:`STEP_PARTS` holds the step kernel of each compiled ``kind`` as a part
(:mod:`piezodob._jit`, a twin of the cached entry point the Python ``step`` methods
call: the same Python function).  The simulation's loops are made once per kind and
call ``controller_step(kind, ...)`` with ``kind`` a literal, which compiles to that
kind's part alone, so each loop contains (and compiles) only its own controller.  With
a ``kind`` known only at run time (a kernel of a test or benchmark that runs several
kinds) it dispatches among all of them.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

import numpy as np
from numba.core import types
from numba.extending import overload

from piezodob._jit import part_of
from piezodob.control.adrc import KIND_ADRC_FF, ADRC1Feedforward, ADRCFeedforward, adrc_ff_step
from piezodob.control.basic import (
    KIND_INVERSE_FEEDFORWARD,
    KIND_LINEAR_FEEDBACK,
    KIND_OPEN_LOOP,
    InverseFeedforward,
    LinearFeedback,
    OpenLoop,
    inverse_feedforward_step,
    linear_feedback_step,
    open_loop_step,
)
from piezodob.control.pid import KIND_PID_FF, PIDFeedforward, pid_ff_step
from piezodob.control.piezo_smc import KIND_PIEZO_SMC, PiezoSMC, PiezoSMC1, piezo_smc_step

__all__ = ["COMPILED_KINDS", "STEP_PARTS", "builtin_class", "builtin_classes",
           "controller_step"]

# each kind: the cached entry point of its step kernel (what the Python ``step`` methods
# call) and the classes whose instances may run it (see builtin_classes); the one place
# kinds are matched to kernels
_KINDS: dict[int, tuple[object, tuple[type, ...]]] = {
    KIND_OPEN_LOOP: (open_loop_step, (OpenLoop,)),
    KIND_LINEAR_FEEDBACK: (linear_feedback_step, (LinearFeedback,)),
    KIND_INVERSE_FEEDFORWARD: (inverse_feedforward_step, (InverseFeedforward,)),
    KIND_PIEZO_SMC: (piezo_smc_step, (PiezoSMC, PiezoSMC1)),
    KIND_PID_FF: (pid_ff_step, (PIDFeedforward,)),
    KIND_ADRC_FF: (adrc_ff_step, (ADRCFeedforward, ADRC1Feedforward)),
}
_STEP_ENTRIES: Mapping[int, Any] = MappingProxyType({k: v[0] for k, v in _KINDS.items()})
_CLASSES: Mapping[int, tuple[type, ...]] = MappingProxyType(
    {k: v[1] for k, v in _KINDS.items()})
#: kind codes the compiled loop knows
COMPILED_KINDS = frozenset(_STEP_ENTRIES)
#: The step kernel of each compiled kind as a part (:mod:`piezodob._jit`), what
#: ``controller_step`` compiles to in a loop made for that kind.
STEP_PARTS = {kind: part_of(step) for kind, step in _STEP_ENTRIES.items()}
# the parts by name, for the run-time dispatch below (numba does not index a dict)
(_open_loop, _linear_feedback, _inverse_feedforward, _piezo_smc, _pid_ff, _adrc_ff) = (
    STEP_PARTS[k] for k in (KIND_OPEN_LOOP, KIND_LINEAR_FEEDBACK, KIND_INVERSE_FEEDFORWARD,
                            KIND_PIEZO_SMC, KIND_PID_FF, KIND_ADRC_FF))


def builtin_classes(kind: int) -> tuple[type, ...]:
    """The built-in controller classes that implement compiled ``kind`` (empty if none).

    The compiled loop reads a controller's parameter and state vectors at the offsets
    its kernel declares, so only a genuine instance of one of these classes may run
    there: a Python class that merely claims a compiled ``kind`` would make it read out
    of bounds.  Two classes share a kernel where the reduced-order design is a mode of
    it: :class:`~piezodob.control.piezo_smc.PiezoSMC1` (kind 3) and
    :class:`~piezodob.control.adrc.ADRC1Feedforward` (kind 5).
    """
    return _CLASSES.get(kind, ())


def builtin_class(kind: int) -> type | None:
    """The primary built-in controller class of compiled ``kind`` (None if none); every
    class that may run that kernel: :func:`builtin_classes`."""
    classes = builtin_classes(kind)
    return classes[0] if classes else None


def controller_step(
    kind: int, p: np.ndarray, s: np.ndarray, k: int, y: np.ndarray, ref: np.ndarray,
    oracle: np.ndarray, u_out: np.ndarray, sig: np.ndarray,
) -> None:
    """Run one tick of the built-in controller ``kind`` (see :mod:`..base`).

    In a kernel, a literal ``kind`` (a module constant, or the loop factory's closure
    variable) compiles to that controller's step alone (:data:`STEP_PARTS`); any other
    ``kind`` dispatches at run time.  Called from Python it runs the step's cached
    entry point.
    """
    _STEP_ENTRIES[int(kind)](p, s, k, y, ref, oracle, u_out, sig)


@overload(controller_step, prefer_literal=True, inline="always")
def _controller_step_kernel(kind, p, s, k, y, ref, oracle, u_out, sig):
    """``controller_step`` in kernels (numba typing: called with argument types)."""
    if isinstance(kind, types.IntegerLiteral):
        step = STEP_PARTS[kind.literal_value]

        def one(kind, p, s, k, y, ref, oracle, u_out, sig):
            step(p, s, k, y, ref, oracle, u_out, sig)

        return one

    def any_kind(kind, p, s, k, y, ref, oracle, u_out, sig):
        if kind == KIND_OPEN_LOOP:
            _open_loop(p, s, k, y, ref, oracle, u_out, sig)
        elif kind == KIND_LINEAR_FEEDBACK:
            _linear_feedback(p, s, k, y, ref, oracle, u_out, sig)
        elif kind == KIND_INVERSE_FEEDFORWARD:
            _inverse_feedforward(p, s, k, y, ref, oracle, u_out, sig)
        elif kind == KIND_PIEZO_SMC:
            _piezo_smc(p, s, k, y, ref, oracle, u_out, sig)
        elif kind == KIND_PID_FF:
            _pid_ff(p, s, k, y, ref, oracle, u_out, sig)
        elif kind == KIND_ADRC_FF:
            _adrc_ff(p, s, k, y, ref, oracle, u_out, sig)

    return any_kind
