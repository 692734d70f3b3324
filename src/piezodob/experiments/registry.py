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
==========  =============================================================
"""

from __future__ import annotations

from typing import Any

from piezodob.control.base import Controller

__all__ = ["CONTROLLERS", "OBSERVER_BASED", "build_controller"]

CONTROLLERS = ("ff", "pid-ff", "smc", "dob-smc", "mdob-smc", "adrc-ff")
#: controllers whose disturbance observer can start switched off
OBSERVER_BASED = ("dob-smc", "mdob-smc")
_SMC_GAINS = ("lam", "eta1", "eta2", "phi", "L", "gamma")


def build_controller(name: str, model: Any, *, Ts: float = 1e-3, observer_on: float = 0.0,
                     gains: dict[str, float] | None = None,
                     extra: dict[str, Any] | None = None) -> Controller:
    """Build the controller ``name`` around the identified ``model``.

    ``gains`` (the scenario's ``[gains]``) apply to the sliding-mode controllers;
    ``observer_on`` to the observer-based ones; ``extra`` are further keyword
    arguments of the sliding-mode controllers (velocity estimator, preview, ...).
    """
    from piezodob.control.baselines import ADRCFeedforward, PIDFeedforward
    from piezodob.control.basic import InverseFeedforward
    from piezodob.control.piezo_smc import PiezoSMC

    gains = dict(gains or {})
    if name == "ff":
        return InverseFeedforward(model, Ts=Ts)
    if name == "pid-ff":
        return PIDFeedforward.for_bandwidth(model, Ts=Ts)
    if name == "adrc-ff":
        return ADRCFeedforward(model, Ts=Ts)
    if name in ("smc", "dob-smc", "mdob-smc"):
        kw = {k: v for k, v in gains.items() if k in _SMC_GAINS}
        kw.update(extra or {})
        if name in OBSERVER_BASED:
            kw["observer_on"] = observer_on
        return PiezoSMC(model, mode=name, Ts=Ts, **kw)
    raise ValueError(f"unknown controller {name!r}; known: {', '.join(CONTROLLERS)}")
