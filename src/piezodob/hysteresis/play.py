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

from piezodob._c import _play
from piezodob._jit import offset, part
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


_ZERO = offset(0)  # a zero offset as the shared parts take it (piezodob._jit)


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
    _play.play_kernel(v, r, float(z0), out)  # the C kernel (pzd_play.h)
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


@part(_nrt=False)
def _deadzone_at(x: float, q: np.ndarray, i: int, n: int) -> float:
    """:func:`deadzone_eval` of the ``n`` dead zones ``d = q[i:i+n]``, ``g = q[i+n:i+2n]``
    (the same arithmetic, without slicing)."""
    if n == 0:
        return x
    y = 0.0
    for j in range(n):
        dj = q[i + j]
        if dj > 0.0:
            if x > dj:
                y += q[i + n + j] * (x - dj)
        elif dj < 0.0:
            if x < dj:
                y += q[i + n + j] * (x - dj)
        else:
            y += q[i + n + j] * x
    return y


@part(_nrt=False)
def packed_chain_step_at(x: float, z: np.ndarray, zo: int, q: np.ndarray, qo: int) -> float:
    """:func:`chain_step` of the packed chain starting at ``q[qo]`` (:func:`pack_chain`),
    play states ``z[zo : zo + n_play]`` updated in place.

    Written flat (offsets, no array slices): the hot path of every compensator.  The
    arithmetic is that of :func:`chain_step`, in the same order.
    """
    n_pre = int(q[qo + 2])
    n_play = int(q[qo + 3])
    n_post = int(q[qo + 4])
    i = qo + 5
    u = _deadzone_at(x - q[qo], q, i, n_pre)
    i += 2 * n_pre
    p = 0.0
    for j in range(n_play):
        r = q[i + j]
        zi = max(u - r, min(u + r, z[zo + j]))
        z[zo + j] = zi
        p += q[i + n_play + j] * zi
    i += 2 * n_play
    return q[qo + 1] + _deadzone_at(p, q, i, n_post)


@numba.njit(cache=True, _nrt=False)
def packed_chain_step(x: float, z: np.ndarray, q: np.ndarray) -> float:
    """:func:`chain_step` on a packed array (see :func:`pack_chain`); ``z`` in place."""
    return packed_chain_step_at(x, z, _ZERO, q, _ZERO)


def packed_length(q: np.ndarray) -> int:
    """Length of the packed chain that starts at ``q[0]``."""
    return 5 + 2 * int(q[2]) + 2 * int(q[3]) + 2 * int(q[4])


@part(_nrt=False)
def state_map_at(w: np.ndarray, wo: int, n: int, z: np.ndarray, zo: int, shift: float,
                 out: np.ndarray, oo: int) -> None:
    """Kuhnen state map of :func:`state_map` on offsets: weights ``w[wo : wo + n]``,
    forward states ``z[zo : zo + n]``, result in ``out[oo : oo + n]`` (flat, no slices)."""
    tail = 0.0
    for i in range(n - 1, -1, -1):
        out[oo + i] = tail + shift  # sum_{j>i} w_j z_j
        tail += w[wo + i] * z[zo + i]
    partial = 0.0
    for i in range(n):
        partial += w[wo + i]
        out[oo + i] += partial * z[zo + i]


@numba.njit(cache=True, _nrt=False)
def state_map(w: np.ndarray, z: np.ndarray, shift: float, out: np.ndarray) -> None:
    """Compiled Kuhnen state map ``out_i = W_i z_i + sum_{j>i} w_j z_j + shift``
    (forward play states to the inverse model's; ``W_i = sum_{j<=i} w_j``).  The one
    implementation: ``pi.kuhnen_state_map`` calls it."""
    state_map_at(w, _ZERO, w.shape[0], z, _ZERO, shift, out, _ZERO)
