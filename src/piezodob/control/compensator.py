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

from piezodob.errors import ParameterError
from piezodob.hysteresis.play import pack_chain, packed_chain_step, state_map

__all__ = [
    "CB_LEN",
    "CB_VMAX",
    "CB_VMIN",
    "apply_voltage",
    "compensate",
    "compensator_block",
    "inverse_voltage",
]

# ---- the hysteresis compensator block ---------------------------------------------------
# Seven parameter slots, at offset h of a controller's parameter vector:
#   [v_min, v_max, n_ops, shift, i_fwd, i_inv, i_w]
# i_fwd / i_inv / i_w: absolute indices of the packed forward chain, the packed inverse
# chain and the forward play weights (for the state map).  State slots at offset s0:
#   [forward play states (n_ops), scratch for the inverse play states (n_ops)].
CB_VMIN, CB_VMAX, CB_N, CB_SHIFT, CB_FWD, CB_INV, CB_W = range(7)
CB_LEN = 7


@numba.njit(cache=True)
def inverse_voltage(x_cmd: float, p: np.ndarray, h: int, s: np.ndarray, s0: int) -> float:
    """``H^{-1}(x_cmd)`` from the forward memory ``s[s0:s0+n]`` (not clamped, memory
    unchanged; ``s[s0+n:s0+2n]`` is scratch)."""
    n = int(p[h + CB_N])
    zf = s[s0 : s0 + n]
    zi = s[s0 + n : s0 + 2 * n]
    i_w = int(p[h + CB_W])
    state_map(p[i_w : i_w + n], zf, p[h + CB_SHIFT], zi)
    return packed_chain_step(x_cmd, zi, p[int(p[h + CB_INV]) :])


@numba.njit(cache=True)
def apply_voltage(v: float, p: np.ndarray, h: int, s: np.ndarray, s0: int) -> float:
    """Advance the forward memory with the applied voltage ``v``; return ``H(v)``."""
    n = int(p[h + CB_N])
    return packed_chain_step(v, s[s0 : s0 + n], p[int(p[h + CB_FWD]) :])


@numba.njit(cache=True)
def compensate(
    x_cmd: float, p: np.ndarray, h: int, s: np.ndarray, s0: int,
) -> tuple[float, float, int]:
    """Exact inverse with amplifier clamping; advances the forward model's memory.

    Parameters
    ----------
    x_cmd : float
        Commanded position [m].
    p : numpy.ndarray
        Controller parameters; the compensator block starts at ``p[h]`` (layout in the
        module source: ``[v_min, v_max, n_ops, shift, i_fwd, i_inv, i_w]``).
    s : numpy.ndarray
        Controller state; ``s[s0 : s0 + n]`` are the forward play states (updated),
        ``s[s0 + n : s0 + 2 n]`` scratch for the inverse ones.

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
    """The compensator block (7 values) and the tail ``[fwd, inv, weights]`` that
    starts at index ``head`` of the parameter vector."""
    n = model.n_operators
    inverse = model.inverse()  # raises ParameterError for a non-invertible model
    fwd = pack_chain(model.chain_arrays())
    inv = pack_chain(inverse.chain_arrays())
    w = np.asarray(model.weights, dtype=np.float64)
    shift = float(model.inverse_state(np.zeros(n))[0])
    # the compiled state map must reproduce the model's own (Kuhnen) map
    z = np.linspace(-1.0, 1.0, n) * (1.0 + np.abs(w).sum())
    mapped = np.empty(n)
    state_map(w, z, shift, mapped)
    if not np.allclose(mapped, model.inverse_state(z), rtol=1e-12, atol=1e-15):
        raise ParameterError(
            f"model {type(model).__name__}: its inverse state is not Kuhnen's state map "
            "of its weights; use a PrandtlIshlinskii or ModifiedPI model"
        )
    block = np.array([v_min, v_max, n, shift, head, head + fwd.size,
                      head + fwd.size + inv.size], dtype=np.float64)
    return block, np.concatenate([fwd, inv, w])
