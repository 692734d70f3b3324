"""A controller of your own: PI feedback through the exact inverse of the hysteresis.

``make`` is the entry point a scenario names (``controllers = ["my_controller:make"]``);
``piezodob`` calls it with the identified model, the period and the computation delay,
and with the scenario's ``[gains."my_controller:make"]`` as keyword arguments.
"""

from typing import ClassVar

import numpy as np

from piezodob.control import KIND_PYTHON, HysteresisCompensator
from piezodob.control.base import Y_APPLIED, Y_VALID, Y_VALUE


class CompensatedPI:
    """``x_cmd = x_d + kp e + I``, ``v = H^-1(x_cmd)`` clamped to the amplifier."""

    kind: ClassVar[int] = KIND_PYTHON  # a Python step, run by the Python engine
    signal_names: ClassVar[tuple[str, ...]] = ("integral",)
    uses_oracle: ClassVar[bool] = False

    def __init__(self, model, Ts=1e-3, kp=0.5, ki=200.0, v_min=-20.0, v_max=120.0):
        self.Ts = Ts  # the period it is designed for: simulate() checks it
        self.kp, self.ki = kp, ki
        self.v_min, self.v_max = v_min, v_max
        self.comp = HysteresisCompensator(model, v_min, v_max)

    def params(self):
        return np.zeros(0)  # only compiled kernels read this

    def initial_state(self):
        # called once per run: [integral I, last good sample, compensator memory...]
        return np.concatenate([[0.0, np.nan], self.comp.initial_state()])

    def step(self, state, k, y, ref, oracle, u_out, sig):
        memory = state[2:]  # a view: the compensator updates it in place
        if k > 0:  # the memory follows the voltage the DAC really output last tick
            self.comp.apply(memory, y[Y_APPLIED])
        if y[Y_VALID] > 0 and np.isfinite(y[Y_VALUE]):
            state[1] = y[Y_VALUE]  # on a dropout or a NaN, hold the last good sample
        x_d = ref[0, 0]
        e = x_d - state[1] if np.isfinite(state[1]) else 0.0
        v = self.comp.inverse(memory, x_d + self.kp * e + state[0])
        if self.v_min < v < self.v_max:  # conditional integration (anti-windup)
            state[0] += self.ki * self.Ts * e
        u_out[0] = min(max(v, self.v_min), self.v_max)
        sig[0] = state[0]


def make(model, Ts, delay, kp=0.5, ki=200.0):
    """The entry point: a :class:`CompensatedPI` for this model and period."""
    return CompensatedPI(model, Ts=Ts, kp=kp, ki=ki)
