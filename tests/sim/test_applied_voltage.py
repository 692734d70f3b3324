"""The controller is told the voltage the DAC actually output (issue 12, item 3):
``y[Y_APPLIED]`` at tick ``k + 1`` is the previous command after quantisation and the
DAC's and amplifier's limits, on both engines, with and without a computation delay."""

from __future__ import annotations

from typing import ClassVar

import numpy as np
import pytest

from piezodob.control.base import KIND_PYTHON, Y_APPLIED
from piezodob.plants.piezo import PiezoActuator
from piezodob.sim import DAC, MultiSine, simulate

COMMANDS = np.array([10.0, 500.0, -300.0, 33.3333, 60.0, 1e-3, 119.99])


class Recorder:
    """Plays ``COMMANDS`` and records the applied voltage it is told each tick."""

    kind: ClassVar[int] = KIND_PYTHON
    signal_names: ClassVar[tuple[str, ...]] = ("told",)
    uses_oracle: ClassVar[bool] = False
    Ts: ClassVar[None] = None

    def params(self) -> np.ndarray:
        return np.zeros(0)

    def initial_state(self) -> np.ndarray:
        return np.zeros(0)

    def step(self, state, k, y, ref, oracle, u_out, sig) -> None:
        u_out[0] = COMMANDS[min(k, COMMANDS.size - 1)]
        sig[0] = y[Y_APPLIED]


@pytest.mark.parametrize("delay", [False, True])
def test_the_applied_voltage_is_fed_back(delay: bool) -> None:
    dac = DAC(bits=12, lo=-10.0, hi=110.0)
    res = simulate(PiezoActuator(), Recorder(), MultiSine(0.0, [0.0], [0.0]), 0.007,
                   dac=dac, delay=delay, v0=5.0)
    told = res.signals["told"]
    assert told[0] == 5.0  # v0 before any command
    # the DAC's output: its limits, then the nearest point of its 12-bit grid on [lo, hi]
    lsb = 120.0 / (2**12 - 1)
    out = -10.0 + np.floor((np.clip(COMMANDS, -10.0, 110.0) + 10.0) / lsb + 0.5) * lsb
    np.testing.assert_allclose(told[1:], np.minimum(out, 110.0)[:-1], rtol=0, atol=1e-12)
    assert told[2] == 110.0 and told[3] == -10.0
    # it is what reaches the actuator (one tick later with the delay)
    np.testing.assert_array_equal(told[1:], res.v[1:] if delay else res.v[:-1])
