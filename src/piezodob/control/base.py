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

Built-in controllers also have a ``kind`` code: each kind is one C law
(``src/piezodob/_c/include/pzd_law_*.h``, dispatched by ``pzd_ctrl_step`` in
``pzd_control.h``; the classes of each kind: :mod:`piezodob.control.compiled`), which
the simulator's C loop inlines and which the Python ``step`` calls
(:func:`piezodob._c._control.step`), so both paths give the same numbers.
Custom controllers set ``kind = KIND_PYTHON`` and run through the Python path.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Protocol, cast, runtime_checkable

import numpy as np

from piezodob.errors import DataError, ParameterError, PiezodobTypeError, TimebaseError
from piezodob.hysteresis.base import PlayHysteresis
from piezodob.layout import Layout

__all__ = ["KIND_PYTHON", "KIND_REPETITIVE", "KIND_SHAPED", "PIEZO_ORACLE", "PIEZO_SAMPLE",
           "Y_APPLIED", "Y_VALID", "Y_VALUE",
           "Controller", "KernelStep", "check_controller", "check_pi_model", "check_step_args",
           "controller_state", "is_controller"]

#: ``kind`` of a controller that only has a Python ``step`` (no compiled kernel).
KIND_PYTHON = -1
#: ``kind`` of :class:`~piezodob.control.shaping.Shaped` (a built-in controller given the
#: reference shaped by a feedforward table; ``pzd_law_shaping.h``)
KIND_SHAPED = 6
#: ``kind`` of :class:`~piezodob.control.shaping.Repetitive` (plug-in repetitive control
#: around a built-in controller; ``pzd_law_shaping.h``)
KIND_REPETITIVE = 7

#: The oracle of the piezo loop: true position, velocity and external force at ``t_k``
#: (general plants: ``[state, d(t_k)]``, see the module docstring).
PIEZO_ORACLE = Layout("piezo_oracle", ["x", "xdot", "f_ext"])
#: What the piezo loop delivers to the controller each tick: the sensor's sample, its
#: data-valid flag (0 on a dropout), and the voltage the DAC actually output for the
#: previous command (after quantisation and the DAC's and amplifier's limits; ``v0`` at
#: the first tick; with a computation delay it reaches the actuator one tick later).
#: A built-in controller also accepts a bare ``[value]`` (valid).
PIEZO_SAMPLE = Layout("piezo_sample", ["value", "valid", "applied"])
Y_VALUE = PIEZO_SAMPLE.index("value")
Y_VALID = PIEZO_SAMPLE.index("valid")
Y_APPLIED = PIEZO_SAMPLE.index("applied")


@runtime_checkable
class Controller(Protocol):
    """Protocol of a discrete-time controller (see the module docstring)."""

    @property
    def kind(self) -> int:
        """``KIND_PYTHON`` for a controller written in Python; a built-in code otherwise."""
        ...

    @property
    def signal_names(self) -> tuple[str, ...]:
        """The internal signals ``step`` writes into ``sig`` (distinct names)."""
        ...

    @property
    def uses_oracle(self) -> bool:
        """Whether ``step`` receives the true plant state in ``oracle`` (verification)."""
        ...

    @property
    def Ts(self) -> float | None:  # noqa: N802 - the sampling period's usual name
        """The sampling period the controller was designed for [s]; ``None`` for one
        that does not depend on it (a command table played one value per tick)."""
        ...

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


_MEMBERS = ("kind", "signal_names", "uses_oracle", "Ts", "params", "initial_state", "step")


#: The default amplifier range [V] the model check sweeps when a controller has none.
DEFAULT_AMPLIFIER_RANGE = (-20.0, 120.0)
#: Largest ``|offset| / span`` accepted: beyond it float64 keeps fewer than about six
#: significant digits of the hysteresis under the offset.
MAX_OFFSET_TO_SPAN = 1e9


def check_pi_model(model: object, v_min: float = DEFAULT_AMPLIFIER_RANGE[0],
                   v_max: float = DEFAULT_AMPLIFIER_RANGE[1]) -> PlayHysteresis:
    """Check a controller's hysteresis model; the one check every built-in controller
    that compensates hysteresis runs.

    The model must be a PI model (classical or modified) that is invertible, whose
    output over a sweep of the amplifier range ``[v_min, v_max]`` (up and down, from
    the relaxed state) is finite and not constant, and whose offset is at most
    :data:`MAX_OFFSET_TO_SPAN` times that output's span (a larger offset leaves the
    hysteresis below float64's resolution).

    Returns
    -------
    PlayHysteresis
        ``model``.

    Raises
    ------
    PiezodobTypeError
        ``model`` is not a PI model.
    ParameterError
        Not invertible, a non-finite or constant output, an offset too large.
    """
    if not isinstance(model, PlayHysteresis) or not hasattr(model, "weights"):
        raise PiezodobTypeError(
            "model must be an identified PI hysteresis model (PrandtlIshlinskii or "
            f"ModifiedPI), got {type(model).__name__}")
    model.inverse()  # raises ParameterError when it is not invertible
    sweep = np.concatenate([np.linspace(v_min, v_max, 65), np.linspace(v_max, v_min, 65)])
    offset = float(model.offset)
    with np.errstate(all="ignore"):  # the span of the hysteresis itself, offset apart
        y = dataclasses.replace(model, offset=0.0).apply(sweep)  # type: ignore[type-var]
        span = float(np.ptp(y))
    if not (np.isfinite(y).all() and math.isfinite(span)) or span <= 0.0:
        raise ParameterError(
            f"the model's output over the amplifier range [{v_min:g}, {v_max:g}] V is "
            f"{'constant' if span == 0.0 else 'not finite'}; check its weights")
    if abs(offset) > MAX_OFFSET_TO_SPAN * span:
        raise ParameterError(
            f"model offset {offset:.6g} is more than {MAX_OFFSET_TO_SPAN:g} times the "
            f"model's output span over [{v_min:g}, {v_max:g}] V ({span:.6g}): float64 "
            "cannot resolve the hysteresis under it; check the offset's units")
    return model


def is_controller(obj: object) -> bool:
    """Whether ``obj`` has the members of :class:`Controller` (the same test as
    ``isinstance(obj, Controller)``, without the typing machinery's cost, which is tens
    of microseconds a call)."""
    return all(hasattr(obj, name) for name in _MEMBERS)


_K_MAX = 2**63 - 1


def check_controller(controller: object, Ts: float | None = None, *,
                     with_state: bool = True) -> np.ndarray:
    """Check that ``controller`` keeps the :class:`Controller` protocol, before a run.

    ``signal_names`` must be a tuple (or list) of distinct strings, ``uses_oracle`` a
    bool, ``kind`` an int, ``Ts`` ``None`` or the loop's period ``Ts`` (when given; to
    a relative 1e-9), and ``initial_state()`` (called once per run) must return a 1-D
    float64 numpy array.

    Parameters
    ----------
    controller : object
        The controller.
    Ts : float, optional
        The loop's period [s].
    with_state : bool, default True
        Call ``initial_state()`` (once) and check it; without, the members only (the
        result is then an empty array).

    Returns
    -------
    numpy.ndarray
        A fresh, writable, C-contiguous copy of ``initial_state()``: the run's state.

    Raises
    ------
    PiezodobTypeError
        A missing member or one of the wrong type.
    DataError
        Duplicate signal names, a state of the wrong dtype or shape.
    TimebaseError
        The controller was designed for another sampling period than the loop's.
    """
    memo = getattr(controller, "__dict__", {}).get(_CHECKED)
    if memo is not None and memo == (Ts,) and not with_state:
        return np.zeros(0)  # an immutable controller of ours, checked with this Ts
    name = type(controller).__name__
    if not is_controller(controller):
        missing = [m for m in _MEMBERS if not hasattr(controller, m)]
        raise PiezodobTypeError(f"controller must implement the Controller interface; "
                                f"{name} has no {', '.join(missing)}")
    c: Any = controller
    names = c.signal_names
    if (isinstance(names, str) or not isinstance(names, tuple | list)
            or not all(isinstance(n, str) for n in names)):
        raise PiezodobTypeError(f"{name}.signal_names must be a tuple of strings, got "
                                f"{names!r:.80}")
    if len(set(names)) != len(names):
        raise DataError(f"{name}.signal_names has duplicates: {tuple(names)!r:.120}")
    if not isinstance(c.uses_oracle, bool | np.bool_):
        raise PiezodobTypeError(f"{name}.uses_oracle must be True or False, got "
                                f"{c.uses_oracle!r:.40}")
    kind = c.kind
    if isinstance(kind, bool) or not isinstance(kind, int | np.integer):
        raise PiezodobTypeError(f"{name}.kind must be an int, got {kind!r:.40}")
    cts: Any = c.Ts
    if cts is not None:  # a positive finite period, compared with the loop's
        if isinstance(cts, bool) or not isinstance(cts, int | float | np.floating) or not (
                math.isfinite(cts) and cts > 0):
            raise PiezodobTypeError(f"{name}.Ts must be a period > 0 [s] or None, got "
                                    f"{cts!r:.40}")
        if Ts is not None and abs(float(cts) - Ts) > 1e-9 * Ts:
            raise TimebaseError(
                f"{name} was designed for Ts = {cts:g} s but the loop runs at Ts = {Ts:g} "
                f"s; build the controller with Ts={Ts:g} or run the loop with Ts={cts:g}")
    if not with_state:
        if _immutable_ours(controller):
            object.__setattr__(controller, _CHECKED, (Ts,))
        return np.zeros(0)
    return controller_state(controller)


#: where :func:`check_controller` notes that an immutable controller passed it
_CHECKED = "_piezodob_checked"


def _immutable_ours(controller: object) -> bool:
    """A frozen dataclass of the package's own (its members cannot change, so a check
    holds for its lifetime)."""
    cls = type(controller)
    params = getattr(cls, "__dataclass_params__", None)
    return (cls.__module__.startswith("piezodob.") and params is not None
            and params.frozen and hasattr(controller, "__dict__"))


def controller_state(controller: object) -> np.ndarray:
    """The run's state of a controller that passed :func:`check_controller`: a fresh,
    writable, C-contiguous float64 copy of ``initial_state()`` (called once).

    Raises
    ------
    PiezodobTypeError
        If ``initial_state()`` does not return a numpy array.
    DataError
        For a state that is not a 1-D float64 array.
    """
    name = type(controller).__name__
    state = cast(Any, controller).initial_state()
    if type(state) is not np.ndarray:
        raise PiezodobTypeError(f"{name}.initial_state() must return a numpy array, got "
                                f"{type(state).__name__}")
    if state.dtype != np.float64 or state.ndim != 1:
        raise DataError(f"{name}.initial_state() must return a 1-D float64 array, got dtype "
                        f"{state.dtype}, shape {state.shape}")
    return np.array(state, dtype=np.float64, order="C", copy=True)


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
    class's ``_kernel_step`` (its C law through :func:`piezodob._c._control.step`,
    which the simulator's Python engine calls directly with its own arrays).  A class
    whose arrays are not the piezo's overrides :meth:`_step_sizes`."""

    def _step_sizes(self) -> dict[str, int]:
        """Keyword arguments of :func:`check_step_args` besides the state and signal
        sizes (default: the piezo's one coordinate, three reference rows, the oracle)."""
        return {}

    def step(self, state: np.ndarray, k: int, y: np.ndarray, ref: np.ndarray,
             oracle: np.ndarray, u_out: np.ndarray, sig: np.ndarray) -> None:
        """See :mod:`piezodob.control.base`."""
        check_step_args(self, state, k, y, ref, oracle, u_out, sig, **self._step_sizes())
        arrays = (state, y, ref, oracle, u_out, sig)
        if all(a.flags.c_contiguous for a in arrays):
            self._kernel_step(state, int(k), y, ref, oracle, u_out, sig)
            return
        # any strides: the C step takes C-contiguous arrays, so through copies, the
        # written ones copied back
        st, uo, sg = (np.ascontiguousarray(a) for a in (state, u_out, sig))
        self._kernel_step(st, int(k), np.ascontiguousarray(y), np.ascontiguousarray(ref),
                          np.ascontiguousarray(oracle), uo, sg)
        state[...], u_out[...], sig[...] = st, uo, sg

    def _kernel_step(self, state: np.ndarray, k: int, y: np.ndarray, ref: np.ndarray,
                     oracle: np.ndarray, u_out: np.ndarray, sig: np.ndarray) -> None:
        """The C step (:mod:`piezodob._c._control`), on C-contiguous arrays (each
        built-in class defines it)."""
        raise NotImplementedError
