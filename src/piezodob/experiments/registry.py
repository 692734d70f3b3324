"""The controllers a scenario can name, and how each is built from the identified model.

==========  =============================================================
name        controller
==========  =============================================================
ff          inverse-PI feedforward alone (open loop)
pid-ff      PID on the linearised actuator, tuned to the sliding-surface
            bandwidth (150 rad/s), with inverse-PI feedforward
smc         the conventional robust controller of the paper's Sec. 4.2
dob-smc     SMC with the observer of eq. 9 and the switching term (Thm 2)
mdob-smc    SMC with the modified observer, no switching term (Thm 3)
adrc-ff     linear ADRC (ESO, bandwidth parameterization) with inverse-PI
            feedforward
adrc1-ff    first-order ADRC (ESO on c x' + k x = k u - d, b0 = k/c) with
            inverse-PI feedforward: the reduced-order design
smc1        first-order sliding-mode control (S = e), no observer
dob-smc1    first-order SMC with the observer and the switching term
mdob-smc1   first-order SMC with the modified observer (Thm 3 analogue)
==========  =============================================================

Every controller is built for the computation delay of the bench it is designed for
(``delay``, 0 or 1 sample; a scenario's ``[bench] delay``): its observers and
predictors account for it (``docs/theory.md`` 7.5).

Every controller's tunable gains are declared in :mod:`piezodob.experiments.gains`;
:func:`build_controller` takes any of them (the others keep their defaults, which
:func:`default_gains` lists).
"""

from __future__ import annotations

import importlib
import re
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from piezodob._validation import describe
from piezodob.control.base import Controller
from piezodob.errors import DataError, ParameterError, PiezodobTypeError, TimebaseError

__all__ = ["CONTROLLERS", "OBSERVER_BASED", "build_controller", "default_gains",
           "is_entry_point", "probe_model", "resolve_entry_point"]

#: A controller named by a Python entry point, ``"package.module:factory"``.
_IDENT = r"[A-Za-z_][A-Za-z0-9_]*"
_ENTRY_POINT = re.compile(rf"{_IDENT}(\.{_IDENT})*:{_IDENT}")

CONTROLLERS = ("ff", "pid-ff", "smc", "dob-smc", "mdob-smc", "adrc-ff", "adrc1-ff", "smc1",
               "dob-smc1", "mdob-smc1")
#: controllers whose disturbance observer can start switched off
OBSERVER_BASED = ("dob-smc", "mdob-smc", "dob-smc1", "mdob-smc1")


def is_entry_point(name: object) -> bool:
    """Whether ``name`` names a controller factory by its Python entry point,
    ``"package.module:factory"``."""
    return isinstance(name, str) and _ENTRY_POINT.fullmatch(name) is not None


def resolve_entry_point(name: str, search: str | Path | None = None) -> Callable[..., Any]:
    """Import the factory an entry point ``"package.module:factory"`` names.

    The module is imported from ``sys.path`` or, failing that (its top-level package is
    not found there), from the directory ``search`` (a scenario file's); importing it
    runs its code, as running a script would.  A module imported once stays imported
    (``sys.modules``).

    Raises
    ------
    ParameterError
        A malformed name, a module that cannot be imported (whatever its code raises,
        ``SystemExit`` included, is reported as the module's, chained for
        ``--debug``), a missing or non-callable attribute.
    """
    if not is_entry_point(name):
        known = ", ".join(CONTROLLERS)
        raise ParameterError(f"controller {name!r} is neither a built-in one ({known}) nor "
                             "an entry point 'package.module:factory'")
    mod_name, attr = name.split(":")
    try:
        try:
            mod = importlib.import_module(mod_name)
        except ModuleNotFoundError as exc:
            if search is None or exc.name != mod_name.split(".")[0]:
                raise
            sys.path.insert(0, str(search))
            try:
                mod = importlib.import_module(mod_name)
            finally:
                sys.path.remove(str(search))
    except (Exception, SystemExit) as exc:  # the user's module: what it raises is theirs
        raise ParameterError(f"controller {name!r}: cannot import {mod_name!r}: "
                             f"{_why(exc)}") from exc
    factory = getattr(mod, attr, None)
    if not callable(factory):
        raise ParameterError(f"controller {name!r}: module {mod_name!r} has no callable "
                             f"{attr!r}")
    return factory


#: errors made of one message, which :func:`_build_entry_point` prefixes with the name
_PLAIN_ERRORS = (ParameterError, DataError, PiezodobTypeError, TimebaseError)


def _why(exc: BaseException) -> str:
    """``Type: first line`` of an exception (one line, bounded)."""
    text = str(exc).splitlines()[0] if str(exc) else ""
    text = text if len(text) <= 200 else text[:197] + "..."
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _build_entry_point(name: str, model: Any, Ts: float, delay: int,
                       gains: Mapping[str, Any], search: str | Path | None) -> Controller:
    from piezodob.control.base import check_controller
    from piezodob.errors import PiezodobError

    factory = resolve_entry_point(name, search)
    for key, value in gains.items():
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ParameterError(f"gains of {name}: {key!r} must be a number, got {value!r}")
    try:
        ctrl = factory(model, Ts=Ts, delay=delay, **{k: float(v) for k, v in gains.items()})
    except PiezodobError:
        raise
    except (Exception, SystemExit) as exc:  # the user's factory: its error is theirs
        raise ParameterError(f"controller {name!r}: {name}(model, Ts={Ts:g}, delay={delay}"
                             f"{''.join(f', {k}=...' for k in gains)}) raised "
                             f"{_why(exc)}") from exc
    try:  # what it returns is checked like any controller (protocol, timebase)
        check_controller(ctrl, Ts)
    except PiezodobError as exc:
        if type(exc) in _PLAIN_ERRORS:  # one-message classes: the name put in front
            raise type(exc)(f"controller {name!r}: {exc}") from exc  # --debug: the chain
        raise
    except (Exception, SystemExit) as exc:  # a member of the user's controller raised
        raise ParameterError(f"controller {name!r}: the {type(ctrl).__name__} that {name} "
                             f"returned raised {_why(exc)} when checked") from exc
    return ctrl


def probe_model() -> Any:
    """A typical identified model of the default bench (10 classical operators over
    0..60 V; slope 1 um/V just after a reversal, 3.4 um/V on a long branch): what a
    scenario's controllers are test-built with when the scenario is read, before the
    real model is identified."""
    import numpy as np

    from piezodob.hysteresis import PrandtlIshlinskii

    return PrandtlIshlinskii(np.linspace(0.0, 60.0, 10), np.geomspace(1.0, 0.05, 10) * 1e-6)


def _ff(model: Any, Ts: float, delay: int, gains: dict[str, Any], observer_on: float,
        extra: dict[str, Any]) -> Controller:
    from piezodob.control.basic import InverseFeedforward

    return InverseFeedforward(model, Ts=Ts, delay=delay)


def _pid(model: Any, Ts: float, delay: int, gains: dict[str, Any], observer_on: float,
         extra: dict[str, Any]) -> Controller:
    from piezodob.control.pid import PIDFeedforward

    if not {"kp", "ki"} <= set(gains):  # the bandwidth rule places the missing ones
        # placed without the delay whatever the delay: told of it, the same gains
        # (placed on the delayed loop they are slower and track worse: theory.md 7.5)
        base = PIDFeedforward.for_bandwidth(model, Ts=Ts, kd=gains.get("kd", 0.0),
                                            tau_d=gains.get("tau_d"))
        if not gains and not delay:
            return base
        gains = {"kp": base.kp, "ki": base.ki, "kd": base.kd, "tau_d": base.tau_d, **gains}
    return PIDFeedforward(model, Ts=Ts, delay=delay, **{"tau_d": Ts, **gains})


def _adrc(model: Any, Ts: float, delay: int, gains: dict[str, Any], observer_on: float,
          extra: dict[str, Any]) -> Controller:
    from piezodob.control.adrc import ADRCFeedforward

    return ADRCFeedforward(model, Ts=Ts, delay=delay, **gains)


def _adrc1(model: Any, Ts: float, delay: int, gains: dict[str, Any], observer_on: float,
           extra: dict[str, Any]) -> Controller:
    from piezodob.control.adrc import ADRC1Feedforward

    return ADRC1Feedforward(model, Ts=Ts, delay=delay, **gains)


def _smc1(mode: str) -> Callable[..., Controller]:
    def build(model: Any, Ts: float, delay: int, gains: dict[str, float],
              observer_on: float, extra: dict[str, Any]) -> Controller:
        from piezodob.control.piezo_smc import PiezoSMC1

        kw: dict[str, Any] = {**gains, **extra}
        if mode in OBSERVER_BASED:
            kw["observer_on"] = observer_on
        return PiezoSMC1(model, mode=mode, Ts=Ts, delay=delay, **kw)  # type: ignore[arg-type]
    return build


def _smc(mode: str) -> Callable[..., Controller]:
    def build(model: Any, Ts: float, delay: int, gains: dict[str, float],
              observer_on: float, extra: dict[str, Any]) -> Controller:
        from piezodob.control.piezo_smc import PiezoSMC
        from piezodob.control.velocity import FilteredDifference

        kw: dict[str, Any] = dict(gains)
        if "vel_hz" in kw:
            kw["velocity"] = FilteredDifference(kw.pop("vel_hz"))
        kw.update(extra)
        if mode in OBSERVER_BASED:
            kw["observer_on"] = observer_on
        return PiezoSMC(model, mode=mode, Ts=Ts, delay=delay, **kw)  # type: ignore[arg-type]
    return build


_BUILDERS: dict[str, Callable[..., Controller]] = {
    "ff": _ff, "pid-ff": _pid, "adrc-ff": _adrc,
    "smc": _smc("smc"), "dob-smc": _smc("dob-smc"), "mdob-smc": _smc("mdob-smc"),
    "adrc1-ff": _adrc1, "smc1": _smc1("smc1"), "dob-smc1": _smc1("dob-smc1"),
    "mdob-smc1": _smc1("mdob-smc1"),
}


def build_controller(name: str, model: Any, *, Ts: float = 1e-3, delay: int = 0,
                     observer_on: float = 0.0, gains: Mapping[str, float] | None = None,
                     extra: dict[str, Any] | None = None,
                     search: str | Path | None = None) -> Controller:
    """Build the controller ``name`` around the identified ``model``.

    Parameters
    ----------
    name : str
        One of :data:`CONTROLLERS`, or a Python entry point ``"package.module:factory"``
        (:func:`resolve_entry_point`): ``factory(model, Ts=..., delay=..., **gains)``
        must return a :class:`~piezodob.control.base.Controller`.
    model : PlayHysteresis
        The identified hysteresis model.
    Ts : float
        Sampling period [s].
    delay : {0, 1}
        Samples of computation delay the controller runs with (bool accepted).
    observer_on : float
        Switch-on time of the observer-based controllers' observer [s].
    gains : mapping, optional
        Any of the controller's declared gains (:func:`~piezodob.experiments.gains.
        gain_specs`); the others keep their defaults.
    extra : dict, optional
        Further keyword arguments of the sliding-mode controllers (velocity estimator,
        guard, ...).
    search : path-like, optional
        Where an entry point's module is looked for after ``sys.path`` (a scenario
        file's folder, :func:`resolve_entry_point`).

    Raises
    ------
    ParameterError
        For an unknown name or gain (and whatever the controller's constructor rejects;
        an entry point's factory that raises anything).
    TimebaseError, PiezodobTypeError, DataError
        An entry point's factory returned a controller designed for another ``Ts``, or
        one that does not keep the controller protocol (the name is in the message).
    """
    from piezodob.experiments.gains import check_gains

    if is_entry_point(name):
        return _build_entry_point(name, model, Ts, int(delay), gains or {}, search)
    builder = _BUILDERS.get(name)
    if builder is None:
        raise ParameterError(f"unknown controller {describe(name, 60)}; known: "
                             f"{', '.join(CONTROLLERS)}")
    g = check_gains(name, gains or {}, f"gains of {name}")
    return builder(model, Ts, int(delay), g, observer_on, dict(extra or {}))


def default_gains(controller: str, model: Any, Ts: float = 1e-3,
                  delay: int = 0) -> dict[str, float]:
    """The value of each declared gain of ``controller`` when none is given (read off
    the controller :func:`build_controller` builds).

    Parameters
    ----------
    controller : str
        A built-in controller name.
    model : PrandtlIshlinskii
        The identified hysteresis model.
    Ts : float
        Sampling period [s].
    delay : {0, 1}
        Samples of computation delay.
    """
    from piezodob.experiments.gains import gain_specs

    ctrl = build_controller(controller, model, Ts=Ts, delay=delay)
    out = {}
    for s in gain_specs(controller):
        if s.name == "vel_hz":
            out[s.name] = float(ctrl.velocity.cutoff_hz)  # type: ignore[attr-defined]
        else:
            out[s.name] = float(getattr(ctrl, s.name))
    return out
