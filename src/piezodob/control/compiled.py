"""The built-in controllers' ``kind`` codes and the classes that implement them.

Each compiled ``kind`` is one C law (``src/piezodob/_c/include/pzd_law_*.h``, dispatched
on ``kind`` by ``pzd_ctrl_step`` in ``pzd_control.h``), which the simulator's C loop
inlines and which :func:`piezodob._c._control.step` runs one tick of from Python (the
``step`` methods of the built-in controllers call it).  This module is the one place
kinds are matched to their Python classes: :data:`COMPILED_KINDS`,
:func:`builtin_classes`, :func:`builtin_class`.  Two kinds wrap another:
:class:`~piezodob.control.shaping.Shaped` and :class:`~piezodob.control.shaping.Repetitive`
(the reference shaped, then the inner built-in controller's law on its block of the
vectors: ``pzd_law_shaping.h``).
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

from piezodob.control.adrc import KIND_ADRC_FF, ADRC1Feedforward, ADRCFeedforward
from piezodob.control.basic import (
    KIND_INVERSE_FEEDFORWARD,
    KIND_LINEAR_FEEDBACK,
    KIND_OPEN_LOOP,
    InverseFeedforward,
    LinearFeedback,
    OpenLoop,
)
from piezodob.control.pid import KIND_PID_FF, PIDFeedforward
from piezodob.control.piezo_smc import KIND_PIEZO_SMC, PiezoSMC, PiezoSMC1
from piezodob.control.shaping import KIND_REPETITIVE, KIND_SHAPED, Repetitive, Shaped

__all__ = ["COMPILED_KINDS", "builtin_class", "builtin_classes"]

# each kind: the classes whose instances may run its C law (see builtin_classes)
_CLASSES: Mapping[int, tuple[type, ...]] = MappingProxyType({
    KIND_OPEN_LOOP: (OpenLoop,),
    KIND_LINEAR_FEEDBACK: (LinearFeedback,),
    KIND_INVERSE_FEEDFORWARD: (InverseFeedforward,),
    KIND_PIEZO_SMC: (PiezoSMC, PiezoSMC1),
    KIND_PID_FF: (PIDFeedforward,),
    KIND_ADRC_FF: (ADRCFeedforward, ADRC1Feedforward),
    KIND_SHAPED: (Shaped,),
    KIND_REPETITIVE: (Repetitive,),
})
#: kind codes the compiled loop knows
COMPILED_KINDS = frozenset(_CLASSES)


def builtin_classes(kind: int) -> tuple[type, ...]:
    """The built-in controller classes that implement compiled ``kind`` (empty if none).

    The compiled loop reads a controller's parameter and state vectors at the offsets
    its C law declares, so only a genuine instance of one of these classes may run
    there: a Python class that merely claims a compiled ``kind`` would hand it vectors
    of another layout.  Two classes share a law where the reduced-order design is a
    mode of it: :class:`~piezodob.control.piezo_smc.PiezoSMC1` (kind 3) and
    :class:`~piezodob.control.adrc.ADRC1Feedforward` (kind 5).
    """
    return _CLASSES.get(kind, ())


def builtin_class(kind: int) -> type | None:
    """The primary built-in controller class of compiled ``kind`` (None if none); every
    class that may run that law: :func:`builtin_classes`."""
    classes = builtin_classes(kind)
    return classes[0] if classes else None
