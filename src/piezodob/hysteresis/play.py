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
"""

from __future__ import annotations

import numba
import numpy as np

from piezodob._validation import as_finite_1d, check_nonnegative

__all__ = [
    "chain_apply",
    "chain_step",
    "deadzone_eval",
    "operator_outputs",
    "pack_chain",
    "packed_chain_step",
    "packed_length",
    "play",
    "play_kernel",
    "state_map",
]


@numba.njit(cache=True)
def play_kernel(v: np.ndarray, r: float, z0: float, out: np.ndarray) -> float:
    """Compiled play operator: write ``F_r[v]`` from state ``z0`` into ``out``.

    Returns the final state (the last output).
    """
    z = z0
    for k in range(v.shape[0]):
        vk = v[k]
        z = max(vk - r, min(vk + r, z))
        out[k] = z
    return z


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


@numba.njit(cache=True)
def deadzone_eval(x: float, d: np.ndarray, g: np.ndarray) -> float:
    """Evaluate a dead-zone superposition ``sum_i g_i D_{d_i}(x)``.

    ``D_0(x) = x``, ``D_d(x) = max(x - d, 0)`` for ``d > 0`` and
    ``min(x - d, 0)`` for ``d < 0``.  An empty ``d`` is the identity.
    """
    if d.shape[0] == 0:
        return x
    y = 0.0
    for i in range(d.shape[0]):
        di = d[i]
        if di > 0.0:
            if x > di:
                y += g[i] * (x - di)
        elif di < 0.0:
            if x < di:
                y += g[i] * (x - di)
        else:
            y += g[i] * x
    return y


@numba.njit(cache=True)
def chain_step(
    x: float,
    z: np.ndarray,
    c_in: float,
    pre_d: np.ndarray,
    pre_g: np.ndarray,
    r: np.ndarray,
    w: np.ndarray,
    post_d: np.ndarray,
    post_g: np.ndarray,
    c_out: float,
) -> float:
    """One sample of the play chain (module docstring); updates ``z`` in place."""
    u = deadzone_eval(x - c_in, pre_d, pre_g)
    p = 0.0
    for i in range(r.shape[0]):
        zi = max(u - r[i], min(u + r[i], z[i]))
        z[i] = zi
        p += w[i] * zi
    return c_out + deadzone_eval(p, post_d, post_g)


@numba.njit(cache=True)
def chain_apply(
    x: np.ndarray,
    z: np.ndarray,
    c_in: float,
    pre_d: np.ndarray,
    pre_g: np.ndarray,
    r: np.ndarray,
    w: np.ndarray,
    post_d: np.ndarray,
    post_g: np.ndarray,
    c_out: float,
    out: np.ndarray,
) -> None:
    """The play chain over a whole signal; ``z`` ends as the final state."""
    for k in range(x.shape[0]):
        out[k] = chain_step(x[k], z, c_in, pre_d, pre_g, r, w, post_d, post_g, c_out)


@numba.njit(cache=True)
def operator_outputs(v: np.ndarray, r: np.ndarray, z0: np.ndarray) -> np.ndarray:
    """Matrix of unit-weight play outputs, ``out[k, i] = F_{r_i}[v](k)``.

    Used by identification (the regressors of the least-squares fit).
    """
    n = v.shape[0]
    m = r.shape[0]
    out = np.empty((n, m))
    z = z0.copy()
    for k in range(n):
        vk = v[k]
        for i in range(m):
            zi = max(vk - r[i], min(vk + r[i], z[i]))
            z[i] = zi
            out[k, i] = zi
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


@numba.njit(cache=True)
def packed_chain_step(x: float, z: np.ndarray, q: np.ndarray) -> float:
    """:func:`chain_step` on a packed array (see :func:`pack_chain`); ``z`` in place."""
    n_pre = int(q[2])
    n_play = int(q[3])
    n_post = int(q[4])
    i = 5
    pre_d = q[i : i + n_pre]
    pre_g = q[i + n_pre : i + 2 * n_pre]
    i += 2 * n_pre
    r = q[i : i + n_play]
    w = q[i + n_play : i + 2 * n_play]
    i += 2 * n_play
    post_d = q[i : i + n_post]
    post_g = q[i + n_post : i + 2 * n_post]
    return chain_step(x, z, q[0], pre_d, pre_g, r, w, post_d, post_g, q[1])


def packed_length(q: np.ndarray) -> int:
    """Length of the packed chain that starts at ``q[0]``."""
    return 5 + 2 * int(q[2]) + 2 * int(q[3]) + 2 * int(q[4])


@numba.njit(cache=True)
def state_map(w: np.ndarray, z: np.ndarray, shift: float, out: np.ndarray) -> None:
    """Compiled Kuhnen state map ``out_i = W_i z_i + sum_{j>i} w_j z_j + shift``
    (forward play states to the inverse model's; see ``pi.kuhnen_state_map``)."""
    n = w.shape[0]
    tail = 0.0
    for i in range(n - 1, -1, -1):
        out[i] = tail + shift  # sum_{j>i} w_j z_j
        tail += w[i] * z[i]
    partial = 0.0
    for i in range(n):
        partial += w[i]
        out[i] += partial * z[i]
