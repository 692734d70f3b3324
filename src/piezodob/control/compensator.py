"""The hysteresis compensator shared by the piezo controllers.

The controller keeps the *forward* model's play states.  Each tick it maps them to
the inverse model's (Kuhnen's state map), evaluates ``v = H^{-1}(x_cmd)``, limits the
voltage (amplifier range, and whatever else the controller imposes), and advances the
forward model with the voltage really applied, which gives ``x_app = H(v)``.  So the
hysteresis memory only ever sees voltages the amplifier produced, and the controller
knows what was applied (anti-windup).

The compensator is C, written once: ``src/piezodob/_c/include/pzd_compensator.h``
(``pzd_inverse_voltage``, ``pzd_apply_voltage``, ``pzd_compensate``, and
``pzd_guarded_voltage``, the compensator behind the guard that drives the PID, ADRC and
sliding-mode laws), inlined into every controller that uses it.  This module packs its
block (:data:`COMPENSATOR`, :func:`compensator_block`, :func:`compensator_state`) and
offers it to your own controllers (:class:`HysteresisCompensator`, which calls that C
through :mod:`piezodob._c._control`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from piezodob._c import _control as _c_control
from piezodob.control.base import check_pi_model
from piezodob.errors import DataError, ParameterError, PiezodobTypeError
from piezodob.hysteresis.modified import ModifiedPI
from piezodob.hysteresis.pi import PrandtlIshlinskii
from piezodob.hysteresis.play import pack_chain
from piezodob.layout import Layout

__all__ = [
    "COMPENSATOR",
    "HysteresisCompensator",
    "compensator_block",
    "compensator_state",
]

#: The compensator block inside a controller's parameter vector (at offset ``h``):
#: amplifier range, number of plays, the Kuhnen map's shift, and the absolute indices
#: of the packed forward chain, the packed inverse chain and the forward play weights
#: in the same vector (the tail).  Its state (at offset ``s0`` of the controller state)
#: is ``[forward play states (n_ops), scratch for the inverse play states (n_ops)]``.
COMPENSATOR = Layout("compensator", ["v_min", "v_max", "n_ops", "shift", "i_fwd", "i_inv",
                                     "i_w"])
def compensator_block(model: Any, v_min: float, v_max: float,
                      head: int) -> tuple[np.ndarray, np.ndarray]:
    """The compensator block (:data:`COMPENSATOR`) and the tail ``[fwd, inv, weights]``
    that starts at index ``head`` of the parameter vector.

    Raises
    ------
    PiezodobTypeError
        If ``model`` is not a :class:`PrandtlIshlinskii` or :class:`ModifiedPI` (whose
        inverse state is Kuhnen's state map of its weights, which the compiled
        compensator evaluates).
    ParameterError
        If the model is not invertible.
    """
    if not isinstance(model, PrandtlIshlinskii | ModifiedPI):
        raise PiezodobTypeError(
            "model must be an identified PI hysteresis model (PrandtlIshlinskii or "
            f"ModifiedPI), got {type(model).__name__}")
    n = model.n_operators
    inverse = model.inverse()  # raises ParameterError for a non-invertible model
    fwd = pack_chain(model.chain_arrays())
    inv = pack_chain(inverse.chain_arrays())
    w = np.asarray(model.weights, dtype=np.float64)
    shift = float(model.inverse_state(np.zeros(n))[0])
    block = COMPENSATOR.pack(v_min=v_min, v_max=v_max, n_ops=n, shift=shift, i_fwd=head,
                             i_inv=head + fwd.size, i_w=head + fwd.size + inv.size)
    return block, np.concatenate([fwd, inv, w])


def compensator_state(model: Any, head: int) -> np.ndarray:
    """A controller's initial state: ``head`` zeros (its own block), then the
    compensator's ``[forward play states (n_ops), scratch (n_ops)]``, the plays at the
    model's initial state."""
    n = model.n_operators
    s = np.zeros(head + 2 * n)
    s[head : head + n] = model.initial_state()
    return s


class HysteresisCompensator:
    """The exact inverse-PI compensator of the built-in controllers, for your own.

    It keeps the *forward* model's memory in a state array that the caller owns (one
    per run, from :meth:`initial_state`), inverts the model for a commanded position,
    and advances the memory with the voltage really applied, so that the memory only
    ever sees voltages the amplifier produced (anti-windup).  Its methods call the C the
    built-in controllers inline (``pzd_compensator.h``), so a controller built on it gives
    the same voltages as the built-in ones.

    Parameters
    ----------
    model : PrandtlIshlinskii or ModifiedPI
        The identified model ``x = H(v)`` (e.g. :func:`piezodob.experiments.identify_bench`
        or :func:`piezodob.experiments.load_model`).
    v_min, v_max : float
        The amplifier range [V] the voltage is clamped to.

    Examples
    --------
    >>> import numpy as np
    >>> from piezodob.hysteresis import PrandtlIshlinskii
    >>> model = PrandtlIshlinskii(np.array([0.0, 20.0]), np.array([1e-6, 0.5e-6]))
    >>> comp = HysteresisCompensator(model)
    >>> s = comp.initial_state()
    >>> v, x_app, sat = comp.compensate(s, 50e-6)   # the voltage for 50 um
    >>> round(v, 9), sat
    (40.0, 0)
    >>> bool(abs(model.apply(np.array([v]))[0] - x_app) < 1e-18)
    True
    """

    def __init__(self, model: Any, v_min: float = -20.0, v_max: float = 120.0) -> None:
        if not v_min < v_max:
            raise ParameterError(f"v_min must be < v_max, got {v_min!r} and {v_max!r}")
        self.model = check_pi_model(model, v_min, v_max)
        block, tail = compensator_block(model, float(v_min), float(v_max), COMPENSATOR.size)
        self._p = np.concatenate([block, tail])
        self._p.setflags(write=False)
        self.v_min, self.v_max = float(v_min), float(v_max)

    @property
    def n_state(self) -> int:
        """Length of the state array: the forward plays, then as many scratch slots."""
        return 2 * int(self.model.n_operators)

    def initial_state(self) -> np.ndarray:
        """The memory at the model's initial (relaxed) state."""
        return compensator_state(self.model, 0)

    def _state(self, state: np.ndarray) -> np.ndarray:
        if type(state) is not np.ndarray or state.dtype != np.float64 or state.shape != (
                self.n_state,) or not state.flags.writeable or not state.flags.c_contiguous:
            raise DataError(f"state must be a writable, C-contiguous float64 array of shape "
                            f"({self.n_state},) from initial_state(), got "
                            f"{getattr(state, 'shape', type(state).__name__)}")
        return state

    def inverse(self, state: np.ndarray, x_cmd: float) -> float:
        """``H^{-1}(x_cmd)`` [V], unclamped; the memory is not changed."""
        return float(_c_control.inverse_voltage(float(x_cmd), self._p, 0,
                                                  self._state(state), 0))

    def apply(self, state: np.ndarray, v: float) -> float:
        """Advance the memory with the applied voltage ``v`` [V]; return ``H(v)`` [m]."""
        return float(_c_control.apply_voltage(float(v), self._p, 0, self._state(state), 0))

    def compensate(self, state: np.ndarray, x_cmd: float) -> tuple[float, float, int]:
        """:meth:`inverse`, clamped to the amplifier range, then :meth:`apply`.

        Returns
        -------
        v : float
            The voltage [V].
        x_app : float
            ``H(v)`` [m], the position that voltage stands for.
        sat : int
            ``+1`` / ``-1`` when the upper / lower limit clamped it, else 0.
        """
        v, x, sat = _c_control.compensate(float(x_cmd), self._p, 0, self._state(state), 0)
        return float(v), float(x), int(sat)
