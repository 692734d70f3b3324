"""The discrete-time controller interface the simulator drives.

A controller is a parameter object (a frozen dataclass) plus an explicit state
vector that the caller owns.  Each tick ``k`` the simulator calls, exactly once,

.. code-block:: python

    controller.step(state, k, y, ref, oracle, u_out, sig)

with

``state``
    The controller's state (``initial_state()`` at ``k = 0``), updated in place;
    a reset is ``state = controller.initial_state()``.
``y`` : (n_meas,)
    The sampled, quantized measurement at ``t_k`` (only positions).
``ref`` : (order + 1, n_coords)
    The reference and its derivatives at ``t_k`` (rows ``X_d, X_d', ...``).
``oracle`` : (n_oracle,)
    The true plant quantities at ``t_k`` — ``[X, X', ..., X^(n-1)]`` flattened,
    then the true disturbance — **only** for controllers whose ``uses_oracle``
    is true (verification runs); every other controller receives NaNs.
``u_out`` : (n_inputs,)
    Receives the command (volts for the piezo actuator; before DAC and
    amplifier saturation).
``sig`` : (len(signal_names),)
    Receives the internal signals the controller exposes (disturbance
    estimate, sliding variable, ...), recorded by the simulator.

Built-in controllers also have a ``kind`` code: the compiled loop dispatches
on it (:func:`piezodob.control.compiled.controller_step`) and calls the same
numba kernel the Python ``step`` calls, so both paths give the same numbers.
Custom controllers set ``kind = KIND_PYTHON`` and run through the Python path.
"""

from __future__ import annotations

from typing import ClassVar, Protocol, runtime_checkable

import numpy as np

from piezodob.layout import Layout

__all__ = ["KIND_PYTHON", "PIEZO_ORACLE", "PIEZO_SAMPLE", "Y_VALID", "Y_VALUE", "Controller",
           "is_controller"]

#: ``kind`` of a controller that only has a Python ``step`` (no compiled kernel).
KIND_PYTHON = -1

#: The oracle of the piezo loop: true position, velocity and external force at ``t_k``
#: (general plants: ``[state, d(t_k)]``, see the module docstring).
PIEZO_ORACLE = Layout("piezo_oracle", ["x", "xdot", "f_ext"])
#: What the piezo sensor delivers each tick: the sample and its data-valid flag (0 on a
#: dropout).  A controller also accepts a bare ``[value]`` (valid).
PIEZO_SAMPLE = Layout("piezo_sample", ["value", "valid"])
Y_VALUE = PIEZO_SAMPLE.index("value")
Y_VALID = PIEZO_SAMPLE.index("valid")


@runtime_checkable
class Controller(Protocol):
    """Protocol of a discrete-time controller (see the module docstring)."""

    kind: ClassVar[int]
    signal_names: ClassVar[tuple[str, ...]]
    uses_oracle: ClassVar[bool]

    def params(self) -> np.ndarray:
        """Float parameter array of the compiled kernel (may be empty)."""
        ...

    def initial_state(self) -> np.ndarray:
        """A fresh state vector (the reset state)."""
        ...

    def step(
        self,
        state: np.ndarray,
        k: int,
        y: np.ndarray,
        ref: np.ndarray,
        oracle: np.ndarray,
        u_out: np.ndarray,
        sig: np.ndarray,
    ) -> None:
        """Compute the command of tick ``k``; update ``state`` in place."""
        ...


_MEMBERS = ("kind", "signal_names", "uses_oracle", "params", "initial_state", "step")


def is_controller(obj: object) -> bool:
    """Whether ``obj`` has the members of :class:`Controller` (the same test as
    ``isinstance(obj, Controller)``, without the typing machinery's cost, which is tens
    of microseconds a call)."""
    return all(hasattr(obj, name) for name in _MEMBERS)
