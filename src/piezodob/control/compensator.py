"""The hysteresis compensator shared by the piezo controllers.

The controller keeps the *forward* model's play states.  Each tick it maps them to
the inverse model's (Kuhnen's state map), evaluates ``v = H^{-1}(x_cmd)``, limits the
voltage (amplifier range, and whatever else the controller imposes), and advances the
forward model with the voltage really applied, which gives ``x_app = H(v)``.  So the
hysteresis memory only ever sees voltages the amplifier produced, and the controller
knows what was applied (anti-windup).
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np

from piezodob.errors import PiezodobTypeError
from piezodob.hysteresis.modified import ModifiedPI
from piezodob.hysteresis.pi import PrandtlIshlinskii
from piezodob.hysteresis.play import pack_chain, packed_chain_step_at, state_map_at
from piezodob.layout import Layout

__all__ = [
    "COMPENSATOR",
    "apply_voltage",
    "compensate",
    "compensator_block",
    "compensator_state",
    "inverse_voltage",
]

#: The compensator block inside a controller's parameter vector (at offset ``h``):
#: amplifier range, number of plays, the Kuhnen map's shift, and the absolute indices
#: of the packed forward chain, the packed inverse chain and the forward play weights
#: in the same vector (the tail).  Its state (at offset ``s0`` of the controller state)
#: is ``[forward play states (n_ops), scratch for the inverse play states (n_ops)]``.
COMPENSATOR = Layout("compensator", ["v_min", "v_max", "n_ops", "shift", "i_fwd", "i_inv",
                                     "i_w"])
(CB_VMIN, CB_VMAX, _N, _SHIFT, _FWD, _INV, _W) = COMPENSATOR.indices(
    "v_min", "v_max", "n_ops", "shift", "i_fwd", "i_inv", "i_w"
)


@numba.njit(cache=True, _nrt=False, inline="always")
def inverse_voltage(x_cmd: float, p: np.ndarray, h: int, s: np.ndarray, s0: int) -> float:
    """``H^{-1}(x_cmd)`` from the forward memory ``s[s0:s0+n]`` (not clamped, memory
    unchanged; ``s[s0+n:s0+2n]`` is scratch)."""
    n = int(p[h + _N])
    state_map_at(p, int(p[h + _W]), n, s, s0, p[h + _SHIFT], s, s0 + n)
    return packed_chain_step_at(x_cmd, s, s0 + n, p, int(p[h + _INV]))


@numba.njit(cache=True, _nrt=False, inline="always")
def apply_voltage(v: float, p: np.ndarray, h: int, s: np.ndarray, s0: int) -> float:
    """Advance the forward memory with the applied voltage ``v``; return ``H(v)``."""
    return packed_chain_step_at(v, s, s0, p, int(p[h + _FWD]))


@numba.njit(cache=True, _nrt=False, inline="always")
def compensate(
    x_cmd: float, p: np.ndarray, h: int, s: np.ndarray, s0: int,
) -> tuple[float, float, int]:
    """Exact inverse with amplifier clamping; advances the forward model's memory.

    Parameters
    ----------
    x_cmd : float
        Commanded position [m].
    p : numpy.ndarray
        Controller parameters; the compensator block (:data:`COMPENSATOR`) starts at
        ``p[h]``.
    h : int
        Offset of the block in ``p``.
    s : numpy.ndarray
        Controller state; ``s[s0 : s0 + n]`` are the forward play states (updated),
        ``s[s0 + n : s0 + 2 n]`` scratch for the inverse ones.
    s0 : int
        Offset of the compensator state in ``s``.

    Returns
    -------
    v : float
        ``H^{-1}(x_cmd)`` clamped to ``[v_min, v_max]`` [V].
    x_app : float
        ``H(v)`` [m], the position the applied voltage stands for.
    sat : int
        ``+1`` / ``-1`` if the upper / lower limit clamped the voltage, else 0.
    """
    v = inverse_voltage(x_cmd, p, h, s, s0)
    sat = 0
    if v > p[h + CB_VMAX]:
        v = p[h + CB_VMAX]
        sat = 1
    elif v < p[h + CB_VMIN]:
        v = p[h + CB_VMIN]
        sat = -1
    return v, apply_voltage(v, p, h, s, s0), sat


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
