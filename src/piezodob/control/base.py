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

from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np

from piezodob.errors import DataError, PiezodobTypeError
from piezodob.layout import Layout

__all__ = ["KIND_PYTHON", "PIEZO_ORACLE", "PIEZO_SAMPLE", "Y_VALID", "Y_VALUE", "Controller",
           "KernelStep", "check_step_args", "is_controller"]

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


_K_MAX = 2**63 - 1


def _array(name: str, a: object, ndim: int, writable: bool) -> np.ndarray:
    if type(a) is not np.ndarray:
        raise PiezodobTypeError(f"step(): {name} must be a numpy array, got "
                                f"{type(a).__name__}")
    if a.dtype != np.float64 or a.ndim != ndim:
        raise DataError(f"step(): {name} must be a float64 array with {ndim} dimension(s), "
                        f"got dtype {a.dtype}, shape {a.shape}")
    if writable and not a.flags.writeable:
        raise DataError(f"step(): {name} must be writable")
    return a


def check_step_args(controller: Any, state: object, k: object, y: object, ref: object,
                    oracle: object, u_out: object, sig: object, *, n_coords: int = 1,
                    ref_rows: int = 3, n_oracle: int = PIEZO_ORACLE.size) -> None:
    """Check the arguments of a built-in controller's ``step`` before they reach its
    compiled kernel, which trusts them (module docstring for their meaning).

    ``state`` must have exactly ``controller.initial_state()``'s size, ``sig`` at least
    ``len(signal_names)`` entries, ``y`` and ``u_out`` at least ``n_coords``, ``ref`` at
    least ``ref_rows`` rows of ``n_coords`` columns, ``oracle`` at least ``n_oracle``;
    all float64 (any strides: the kernels index them), the written ones writable; ``k``
    an int >= 0.

    Raises
    ------
    PiezodobTypeError
        A non-array argument, a non-integer ``k``.
    DataError
        A wrong dtype, shape or size, or a read-only output.
    """
    sizes = controller.__dict__.get("_checked_sizes")
    if sizes is None:  # the sizes of a frozen controller never change: computed once
        sizes = (int(np.size(controller.initial_state())), len(controller.signal_names))
        object.__setattr__(controller, "_checked_sizes", sizes)
    n_state, n_sig = sizes
    if isinstance(k, bool) or not isinstance(k, int | np.integer) or not 0 <= k <= _K_MAX:
        raise PiezodobTypeError(f"step(): k must be an int in [0, 2**63 - 1], got {k!r}")
    st = _array("state", state, 1, True)
    if st.shape[0] != n_state:
        raise DataError(f"step(): state has {st.shape[0]} entries; "
                        f"{type(controller).__name__}.initial_state() has {n_state}")
    for name, a, n, w in (("y", y, n_coords, False), ("u_out", u_out, n_coords, True),
                          ("sig", sig, n_sig, True), ("oracle", oracle, n_oracle, False)):
        arr = _array(name, a, 1, w)
        if arr.shape[0] < n:
            raise DataError(f"step(): {name} has {arr.shape[0]} entries, at least {n} "
                            "are needed")
    r = _array("ref", ref, 2, False)
    if r.shape[0] < ref_rows or r.shape[1] < n_coords:
        raise DataError(f"step(): ref must have at least {ref_rows} rows (reference and "
                        f"derivatives) of {n_coords} column(s), got shape {r.shape}")


class KernelStep:
    """The ``step`` of every built-in controller: :func:`check_step_args`, then the
    class's ``_kernel_step`` (its compiled kernel, which the simulator's Python engine
    calls directly with its own arrays).  A class whose arrays are not the piezo's
    overrides :meth:`_step_sizes`."""

    def _step_sizes(self) -> dict[str, int]:
        """Keyword arguments of :func:`check_step_args` besides the state and signal
        sizes (default: the piezo's one coordinate, three reference rows, the oracle)."""
        return {}

    def step(self, state: np.ndarray, k: int, y: np.ndarray, ref: np.ndarray,
             oracle: np.ndarray, u_out: np.ndarray, sig: np.ndarray) -> None:
        """See :mod:`piezodob.control.base`."""
        check_step_args(self, state, k, y, ref, oracle, u_out, sig, **self._step_sizes())
        self._kernel_step(state, int(k), y, ref, oracle, u_out, sig)

    def _kernel_step(self, state: np.ndarray, k: int, y: np.ndarray, ref: np.ndarray,
                     oracle: np.ndarray, u_out: np.ndarray, sig: np.ndarray) -> None:
        """The compiled kernel call, unchecked (each built-in class defines it)."""
        raise NotImplementedError
