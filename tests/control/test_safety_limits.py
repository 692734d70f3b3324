"""Every limit the user sets holds on every path to the DAC (issue 11, item 8): the
slew-rate limit and the amplifier range, under faults, timeouts and the ramp to the
safe voltage, for any guard settings."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from piezodob.control.guard import Guard
from piezodob.control.piezo_smc import PiezoSMC
from piezodob.errors import ParameterError
from piezodob.hysteresis import PrandtlIshlinskii
from piezodob.plants.piezo import PiezoActuator
from piezodob.sim import DAC, MultiSine, simulate
from piezodob.sim.faults import SensorFault

#: a crude model of the default actuator (about 3 µm/V): the limits must hold for any
MODEL = PrandtlIshlinskii([0.0, 20.0, 60.0], [2.6e-6, 0.4e-6, 0.2e-6])
REF = MultiSine(150e-6, [120e-6], [3.0])
TS = 1e-3


def test_the_ramp_obeys_the_slew_limit() -> None:
    assert Guard(max_slew=50.0).effective_ramp_rate == 50.0  # default capped by the limit
    assert Guard().effective_ramp_rate == 100.0
    # the default stays a default: replace() with a slew limit does not trip the check
    import dataclasses

    assert dataclasses.replace(Guard(), max_slew=20.0).effective_ramp_rate == 20.0
    with pytest.raises(ParameterError, match=r"ramp_rate must be <= max_slew = 50.0 V/s"):
        Guard(max_slew=50.0, ramp_rate=80.0)


_fault = st.builds(
    lambda kind, t0, length, every: SensorFault(kind, t0, t0 + length, magnitude=50e-6,
                                                every=every),
    st.sampled_from(["nan", "dropout", "stuck", "spike"]), st.floats(0.0, 0.6),
    st.floats(0.002, 0.5), st.integers(1, 5))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(slew=st.floats(5.0, 5000.0), ramp_frac=st.one_of(st.none(), st.floats(0.01, 1.0)),
       timeout=st.floats(0.002, 0.1), v_safe=st.floats(-20.0, 120.0),
       mode=st.sampled_from(["smc", "dob-smc", "mdob-smc"]),
       faults=st.lists(_fault, min_size=0, max_size=3))
def test_slew_and_range_hold_under_faults(slew: float, ramp_frac: float | None,
                                          timeout: float, v_safe: float, mode: str,
                                          faults: list[SensorFault]) -> None:
    ramp = None if ramp_frac is None else ramp_frac * slew
    guard = Guard(max_slew=slew, timeout=timeout, v_safe=v_safe, ramp_rate=ramp,
                  recovery_slew=max(1000.0, ramp or 0.0))  # an explicit ramp obeys it
    ctrl = PiezoSMC(MODEL, mode=mode, guard=guard)  # type: ignore[arg-type]
    res = simulate(PiezoActuator(), ctrl, REF, 1.2, faults=faults, dac=DAC(bits=None),
                   seed=3)
    u = np.concatenate([[0.0], res.u])  # the slew limit counts from 0 V at start
    step = np.max(np.abs(np.diff(u)))
    assert step <= slew * TS * (1 + 1e-12) + 1e-12
    assert np.all(np.isfinite(res.v))
    assert np.all((res.v >= -20.0) & (res.v <= 120.0))


@pytest.mark.parametrize("cls_mode", [("PiezoSMC", "mdob-smc"), ("PiezoSMC1", "mdob-smc1")])
def test_an_observer_switched_on_beyond_any_run_stays_off(cls_mode) -> None:
    """Issue 11 item 7: a huge observer_on meant 'never', not an int64 overflow that
    switched the observer on at t = 0."""
    import piezodob.control.piezo_smc as smc
    from piezodob.plants import SwitchedForce

    cls = getattr(smc, cls_mode[0])
    for t_on in (1e300, 1e15):
        ctrl = cls(MODEL, mode=cls_mode[1], observer_on=t_on)
        res = simulate(PiezoActuator(), ctrl, REF, 0.2, force=SwitchedForce(3.0, 0.05))
        assert not res.signals["d_hat"].any()
    ctrl = cls(MODEL, mode=cls_mode[1], observer_on=0.1)
    res = simulate(PiezoActuator(), ctrl, REF, 0.2, force=SwitchedForce(3.0, 0.05))
    d = res.signals["d_hat"]
    assert not d[:100].any() and d[150:].all()
