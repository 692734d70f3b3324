"""Play (backlash) operator and the compiled kernels every play-based model uses.

The play operator of threshold ``r >= 0`` maps an input sequence ``v_k`` to

.. math:: z_k = \\max\\bigl(v_k - r,\\ \\min(v_k + r,\\ z_{k-1})\\bigr),

which is the paper's eq. 27 in its exact discrete form: ``z_{-1}`` is the
initial state (the paper's ``y_0``), and the first output is made consistent
with ``v_0`` by the same formula.  The output depends only on the sequence of
input values, never on the time between them, so the operator is
rate-independent by construction.

All play-based hysteresis models of this package (classical and modified
Prandtl–Ishlinskii, and their inverses) are special cases of one chain

.. math:: y = c_\\text{out} + S_\\text{post}\\Bigl[\\sum_i w_i F_{r_i}\\bigl[
          S_\\text{pre}[x - c_\\text{in}]\\bigr]\\Bigr],

where ``S_pre`` and ``S_post`` are static dead-zone superpositions (identity
when empty).  :func:`chain_step` evaluates one sample of that chain and
:func:`chain_apply` a whole signal; both update the play states in place.

The kernels are C, written once in ``src/piezodob/_c/include/pzd_play.h`` (the
compensator of every controller and the exported C use the same functions) and bound
here from :mod:`piezodob._c._play`, with the C's argument checks (float64,
C-contiguous; sizes, and every count and offset stored in a packed chain, within the
arrays):

``play_kernel(v, r, z0, out)``
    ``F_r[v]`` from state ``z0`` into ``out``; returns the final state.
``deadzone_eval(x, d, g)``
    The dead-zone superposition ``sum_i g_i D_{d_i}(x)`` (``D_0(x) = x``,
    ``D_d(x) = max(x - d, 0)`` for ``d > 0`` and ``min(x - d, 0)`` for ``d < 0``; an
    empty ``d`` is the identity).
``chain_step(x, z, c_in, pre_d, pre_g, r, w, post_d, post_g, c_out)``
    One sample of the chain; ``z`` updated in place.
``chain_apply(x, z, c_in, pre_d, pre_g, r, w, post_d, post_g, c_out, out)``
    The chain over a whole signal; ``z`` ends as the final state.
``operator_outputs(v, r, z0)``
    The matrix ``out[k, i] = F_{r_i}[v](k)`` of unit-weight plays (identification's
    regressors); ``z0`` is not modified.
``packed_chain_step(x, z, q)``, ``packed_chain_step_at(x, z, zo, q, qo)``
    :func:`chain_step` of a packed chain (:func:`pack_chain`) at ``q[qo]``, play states
    ``z[zo:]``.
``state_map(w, z, shift, out)``, ``state_map_at(w, wo, n, z, zo, shift, out, oo)``
    Kuhnen's state map ``out_i = W_i z_i + sum_{j>i} w_j z_j + shift`` (forward play
    states to the inverse model's; ``W_i = sum_{j<=i} w_j``); ``pi.kuhnen_state_map``
    calls it.
"""

from __future__ import annotations

import numpy as np

from piezodob._c import _play
from piezodob._validation import as_finite_1d, check_nonnegative

__all__ = [
    "chain_apply",
    "chain_step",
    "deadzone_eval",
    "operator_outputs",
    "pack_chain",
    "packed_chain_step",
    "packed_chain_step_at",
    "packed_length",
    "play",
    "play_kernel",
    "state_map",
    "state_map_at",
]


# the C kernels (module docstring), under the names the package has always used
play_kernel = _play.play_kernel
deadzone_eval = _play.deadzone_eval
chain_step = _play.chain_step
chain_apply = _play.chain_apply
operator_outputs = _play.operator_outputs
packed_chain_step = _play.packed_chain_step
packed_chain_step_at = _play.packed_chain_step_at
state_map = _play.state_map
state_map_at = _play.state_map_at


def play(v: np.ndarray, r: float, z0: float = 0.0) -> np.ndarray:
    """Play (backlash) operator of the paper's eq. 27, unit weight.

    Parameters
    ----------
    v : array_like, shape (N,)
        Input samples.
    r : float
        Threshold (half the backlash width), ``r >= 0``.
    z0 : float, default 0.0
        Initial state ``z_{-1}`` (the paper's ``y_0``); the first output is
        ``max(v[0] - r, min(v[0] + r, z0))``.

    Returns
    -------
    numpy.ndarray, shape (N,)
        The operator output; its last element is the final state.
    """
    v = as_finite_1d("v", v)
    r = check_nonnegative("r", r)
    out = np.empty_like(v)
    play_kernel(v, r, float(z0), out)
    return out


def pack_chain(arrays: tuple) -> np.ndarray:
    """Pack a model's chain arrays (``model.chain_arrays()``) into one float array.

    Layout: ``[c_in, c_out, n_pre, n_play, n_post, pre_d, pre_g, r, w, post_d,
    post_g]`` (the counts stored as floats).  A compiled controller carries the
    packed array among its parameters and evaluates it with
    :func:`packed_chain_step`.
    """
    c_in, pre_d, pre_g, r, w, post_d, post_g, c_out = arrays
    head = np.array([c_in, c_out, pre_d.size, r.size, post_d.size], dtype=np.float64)
    return np.concatenate([head, pre_d, pre_g, r, w, post_d, post_g])


def packed_length(q: np.ndarray) -> int:
    """Length of the packed chain that starts at ``q[0]``."""
    return 5 + 2 * int(q[2]) + 2 * int(q[3]) + 2 * int(q[4])

