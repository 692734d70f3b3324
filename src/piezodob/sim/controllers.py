"""What the simulator takes from a controller, checked before a run.

A compiled kernel trusts its vectors: it reads the parameter and state vectors at
the offsets its layout declares (:mod:`piezodob.layout`) and writes as many signals
as its class declares.  A controller only *says* what it is (``kind``,
``initial_state()``, ``params()``, ``signal_names``), so before a run
:func:`plan_controller` and :func:`run_arrays` check what it says against the kernel
it would run:

* ``kind`` is :data:`~piezodob.control.base.KIND_PYTHON` or the kind of a built-in
  controller (:data:`~piezodob.control.compiled.COMPILED_KINDS`), and a compiled kind
  is claimed only by an instance of a class of that kind;
* ``step``, ``params`` and ``initial_state`` are callable;
* an instance of a built-in class itself is trusted (its vectors are built by its own
  code, so the run pays nothing more);
* an instance of a *subclass* of a built-in class (whose methods may have been
  overridden) keeps the layout of the kernel it inherits: its ``kind`` is the
  class's or ``KIND_PYTHON``, ``initial_state()`` has the size the class's own
  ``initial_state`` gives, ``signal_names`` the class's count; to run compiled it
  overrides neither ``step`` nor ``_kernel_step``; and whenever the kernel it inherits
  runs (compiled, or called by the Python engine: ``kind`` the class's or
  ``KIND_PYTHON``, ``step`` not overridden) its ``params()`` is the vector the class
  builds, and the kernel runs on that checked vector (other values could point the
  kernel's offsets anywhere: what cannot be checked is refused).

Everything else runs its own ``step`` from Python; an exception raised there (or in
its ``initial_state``), ``SystemExit`` included, is the user's: it is re-raised as a
:class:`~piezodob.errors.ControllerError` naming the class, the tick and the
exception, with the original as ``__cause__``.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np

from piezodob._c._control import step as _c_step
from piezodob._validation import describe
from piezodob.control.base import KIND_PYTHON, controller_state
from piezodob.control.compiled import COMPILED_KINDS, builtin_classes
from piezodob.errors import (
    ControllerError,
    DataError,
    ParameterError,
    PiezodobError,
    PiezodobTypeError,
)

__all__ = ["ControllerPlan", "plan_controller", "run_arrays"]

#: every built-in class with a compiled kernel, and its kind
_BUILTIN: Mapping[type, int] = MappingProxyType(
    {cls: kind for kind in sorted(COMPILED_KINDS) for cls in builtin_classes(kind)})
_KINDS_TEXT = ", ".join(str(k) for k in sorted(COMPILED_KINDS))

Step = Callable[[np.ndarray, int, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                 np.ndarray], None]


@dataclass(frozen=True)
class ControllerPlan:
    """How a controller runs (:func:`plan_controller`).

    Attributes
    ----------
    base : type or None
        The built-in class whose kernel it has (itself or inherited), else None.
    compiled : bool
        It may run in the compiled loop of its kind.
    kernel_step : bool
        Its ``step`` is the built-in kernel's (the Python driver calls that kernel
        directly, unchecked).
    """

    base: type | None
    compiled: bool
    kernel_step: bool


#: the plan of each built-in class itself (immutable)
_TRUSTED: Mapping[type, ControllerPlan] = MappingProxyType(
    {cls: ControllerPlan(cls, True, True) for cls in _BUILTIN})


def _builtin_base(cls: type) -> type | None:
    for c in cls.__mro__[1:]:
        if c in _BUILTIN:
            return c
    return None


def _base_attr(base: type, controller: object, name: str) -> Any:
    """Attribute ``name`` of ``controller`` as ``base``'s own code gives it (a property
    of ``base`` evaluated on ``controller``, whatever a subclass overrides)."""
    attr = inspect.getattr_static(base, name)
    if isinstance(attr, property) and attr.fget is not None:
        return attr.fget(controller)
    return attr


def _ours(cls: type) -> bool:
    """Whether ``cls`` is piezodob's own (its errors are the package's)."""
    return cls.__module__.startswith("piezodob.")


def _overrides(cls: type, base: type, name: str) -> bool:
    """Whether ``cls`` defines ``name`` itself (between it and ``base``)."""
    return inspect.getattr_static(cls, name, None) is not inspect.getattr_static(
        base, name, None)


def plan_controller(controller: Any) -> ControllerPlan:
    """Check what a controller declares, without calling it (the first check of a run).

    Parameters
    ----------
    controller : Controller
        A controller that passed :func:`~piezodob.control.base.check_controller`.

    Returns
    -------
    ControllerPlan

    Raises
    ------
    PiezodobTypeError
        A ``step``, ``params`` or ``initial_state`` that is not callable; a compiled
        kind claimed by a class that does not have that kernel.
    ParameterError
        A ``kind`` that no kernel has; a subclass of a built-in controller that
        declares another kernel's kind.
    DataError
        A subclass of a built-in controller that overrides ``step`` while declaring
        the compiled kind, or declares another number of signals than its kernel
        writes.
    """
    cls = type(controller)
    kind = controller.kind
    own = _BUILTIN.get(cls)
    if own is not None:  # a built-in controller: its vectors are its own code's
        if kind != own:
            raise ParameterError(f"{cls.__name__}.kind is {kind}; its kernel is kind {own}")
        return _TRUSTED[cls]
    name = cls.__name__
    for member in ("step", "params", "initial_state"):
        if not callable(getattr(controller, member)):
            raise PiezodobTypeError(f"{name}.{member} must be a method, got "
                                    f"{describe(getattr(controller, member), 40)}")
    if kind != KIND_PYTHON and kind not in COMPILED_KINDS:
        raise ParameterError(f"{name}.kind is {describe(kind, 40)}: a controller declares "
                        f"KIND_PYTHON ({KIND_PYTHON}, its step runs from Python) or the "
                        f"kind of a built-in controller ({_KINDS_TEXT})")
    base = _builtin_base(cls)
    if base is None:
        if kind != KIND_PYTHON:
            owner = " or ".join(c.__name__ for c in builtin_classes(int(kind)))
            raise PiezodobTypeError(
                f"{name} declares kind {kind}, the compiled kernel of {owner}, but is not "
                "one; a controller written in Python declares kind = KIND_PYTHON "
                "(piezodob.control.base)")
        return ControllerPlan(None, False, False)
    own = _BUILTIN[base]
    if kind not in (own, KIND_PYTHON):
        raise ParameterError(f"{name} (a {base.__name__}) declares kind {kind}; the kernel it "
                        f"inherits is kind {own} (or declare KIND_PYTHON = {KIND_PYTHON} "
                        "to run a step of its own from Python)")
    n_sig, n_own = len(controller.signal_names), len(_base_attr(base, controller,
                                                                "signal_names"))
    if n_sig != n_own:
        raise DataError(f"{name}.signal_names has {n_sig} names; the kernel of "
                        f"{base.__name__} it inherits writes {n_own} signals")
    custom = _overrides(cls, base, "step") or _overrides(cls, base, "_kernel_step")
    if custom and kind == own:
        raise DataError(f"{name} overrides step but declares kind {kind}, the compiled "
                        f"kernel of {base.__name__}, which would run instead; declare "
                        f"kind = KIND_PYTHON ({KIND_PYTHON}) to run its own step")
    return ControllerPlan(base, kind == own, not custom)


def _sized(name: str, what: str, a: object, n: int, base: type) -> np.ndarray:
    if type(a) is not np.ndarray or a.dtype != np.float64 or a.ndim != 1:
        raise DataError(f"{name}.{what} must return a 1-D float64 array, got "
                        f"{describe(a, 60)}")
    if a.size != n:
        raise DataError(f"{name}.{what} has {a.size} entries; the kernel of "
                        f"{base.__name__} it inherits needs {n} (its declared layout)")
    return a


def _call(controller: Any, plan: ControllerPlan, what: str, fn: Callable[[], Any]) -> Any:
    """``fn()``; an exception of a controller that is not piezodob's own is the user's."""
    try:
        return fn()
    except PiezodobError:
        raise
    except (Exception, SystemExit) as exc:  # SystemExit too: never a silent exit 0
        if _ours(type(controller)):
            raise
        raise ControllerError(f"{type(controller).__name__}.{what} raised "
                              f"{_what(exc)}", type(controller).__name__) from exc


def _what(exc: BaseException) -> str:
    """``Type: first line of the message`` (at most 200 characters of it)."""
    try:
        text = str(exc).splitlines()[0] if str(exc) else ""
    except Exception:  # a __str__ that raises
        text = ""
    text = text if len(text) <= 200 else text[:197] + "..."
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def run_arrays(controller: Any, plan: ControllerPlan, compiled: bool, Ts: float
               ) -> tuple[np.ndarray, np.ndarray, Step]:
    """The run's state, the compiled kernel's parameters and the step the Python driver
    calls (the last check of a run: ``initial_state()`` is called here, once).

    Parameters
    ----------
    controller : Controller
        The controller, planned by :func:`plan_controller`.
    plan : ControllerPlan
        Its plan.
    compiled : bool
        It will run compiled (``plan.compiled`` and the engine allows it).
    Ts : float
        The loop's period [s] (for messages).

    Returns
    -------
    state : numpy.ndarray
        A fresh copy of ``initial_state()``.
    params : numpy.ndarray
        ``params()`` for a compiled run, else empty.
    step : callable
        What the Python driver calls each tick: the kernel's own for a built-in (for
        a subclass, its inherited kernel on the checked ``params()``), else the
        controller's ``step``, whose exceptions become ControllerError.

    Raises
    ------
    DataError
        A state or parameter vector that is not its kernel's (subclasses of built-in
        controllers).
    ControllerError
        ``initial_state()`` of a user's controller raised.
    """
    state = _call(controller, plan, "initial_state()", lambda: controller_state(controller))
    base: Any = plan.base
    name = type(controller).__name__
    if base is not None and base is not type(controller):
        _sized(name, "initial_state()", state, base.initial_state(controller).size, base)
        if compiled or plan.kernel_step:  # the kernel reads params(), in either engine
            p = _base_params(controller, plan, base, name)
            return state, (p if compiled else np.zeros(0)), _kernel_of(_BUILTIN[base], p)
    params = controller.params() if compiled else np.zeros(0)
    if plan.kernel_step:
        return state, params, controller._kernel_step
    if _ours(type(controller)):
        return state, params, controller.step
    return state, params, _users_step(controller.step, name, Ts)


def _base_params(controller: Any, plan: ControllerPlan, base: Any, name: str
                 ) -> np.ndarray:
    """``params()`` of a subclass of ``base`` that runs ``base``'s kernel, checked to be
    the vector ``base``'s own code builds from its fields (size and values)."""
    own = base.params(controller)
    p = _sized(name, "params()", _call(controller, plan, "params()", controller.params),
               own.size, base)
    if not np.array_equal(p, own):
        raise DataError(
            f"{name}.params() differs from the vector {base.__name__} builds from "
            "its fields, which its kernel reads (offsets included); change the "
            "fields (dataclasses.replace) or override step (kind = KIND_PYTHON) to run "
            "a step of its own")
    return p.copy()


def _kernel_of(kind: int, p: np.ndarray) -> Step:
    """The Python driver's step for a subclass that inherits the C law of ``kind``: that
    law (:func:`piezodob._c._control.step`) with the checked vector ``p`` (never what a
    later ``params()`` returns)."""

    def kernel_step(state: np.ndarray, k: int, y: np.ndarray, ref: np.ndarray,
                    oracle: np.ndarray, u: np.ndarray, sig: np.ndarray) -> None:
        _c_step(kind, p, state, k, y, ref, oracle, u, sig)

    return kernel_step


def _users_step(step: Step, name: str, Ts: float) -> Step:
    """``step`` with its exceptions reported as the user's (ControllerError)."""

    def users_step(state: np.ndarray, k: int, y: np.ndarray, ref: np.ndarray,
                   oracle: np.ndarray, u: np.ndarray, sig: np.ndarray) -> None:
        try:
            step(state, k, y, ref, oracle, u, sig)
        except (Exception, SystemExit) as exc:  # not KeyboardInterrupt: Ctrl-C stops
            raise ControllerError(f"{name}.step raised {_what(exc)} (tick {k}, t = "
                                  f"{k * Ts:.6g} s)", name, k) from exc

    return users_step
