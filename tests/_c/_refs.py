"""Independent references of the C kernels, in plain Python floats (IEEE double).

Each is the defining formula written out in the order of operations the C documents
(its header), so a C result equal to one of these bit for bit is the formula's value;
Python's ``max``/``min`` are the semantics ``pzd_max``/``pzd_min`` copy (NaN and signed
zeros included).  Kept short: the tests run them on short sequences.
"""

from __future__ import annotations

import math

import numpy as np

from piezodob.control.compensator import COMPENSATOR
from piezodob.hysteresis import boucwen as bw
from piezodob.hysteresis.creep import CREEP_HEADER, CREEP_N

CB_VMIN, CB_VMAX, CB_N, CB_SHIFT, CB_FWD, CB_INV, CB_W = COMPENSATOR.indices(
    "v_min", "v_max", "n_ops", "shift", "i_fwd", "i_inv", "i_w")


# --- play operator, dead zones, chains, Kuhnen's state map ------------------------------

def play(v, r: float, z: float, out) -> float:
    """``z_k = max(v_k - r, min(v_k + r, z_{k-1}))`` into ``out``; the last state."""
    for k in range(len(v)):
        vk = float(v[k])
        z = max(vk - r, min(vk + r, z))
        out[k] = z
    return z


def deadzone(x: float, d, g) -> float:
    """``sum_i g_i D_{d_i}(x)``: ``D_0(x) = x``, ``D_d(x) = max(x - d, 0)`` (d > 0),
    ``min(x - d, 0)`` (d < 0), summed only where nonzero; the identity when empty."""
    if len(d) == 0:
        return x
    y = 0.0
    for di, gi in zip(d, g, strict=True):
        di, gi = float(di), float(gi)
        if di > 0.0:
            if x > di:
                y += gi * (x - di)
        elif di < 0.0:
            if x < di:
                y += gi * (x - di)
        else:
            y += gi * x
    return y


def chain_step(x: float, z, c_in, pre_d, pre_g, r, w, post_d, post_g, c_out) -> float:
    """``c_out + S_post[sum_i w_i F_{r_i}[S_pre[x - c_in]]]``, one sample, ``z`` in place."""
    u = deadzone(x - c_in, pre_d, pre_g)
    p = 0.0
    for i in range(len(r)):
        zi = max(u - float(r[i]), min(u + float(r[i]), float(z[i])))
        z[i] = zi
        p += float(w[i]) * zi
    return c_out + deadzone(p, post_d, post_g)


def unpack(q, qo: int = 0) -> tuple:
    """The chain arrays of a packed chain ``[c_in, c_out, n_pre, n_play, n_post, pre_d,
    pre_g, r, w, post_d, post_g]`` starting at ``q[qo]``."""
    n_pre, n_play, n_post = int(q[qo + 2]), int(q[qo + 3]), int(q[qo + 4])
    i = qo + 5
    parts = []
    for m in (n_pre, n_pre, n_play, n_play, n_post, n_post):
        parts.append([float(t) for t in q[i:i + m]])
        i += m
    return (float(q[qo]), *parts[:4], *parts[4:], float(q[qo + 1]))


def packed_step_at(x: float, z, zo: int, q, qo: int) -> float:
    c_in, pre_d, pre_g, r, w, post_d, post_g, c_out = unpack(q, qo)
    zz = [float(t) for t in z[zo:zo + len(r)]]
    y = chain_step(x, zz, c_in, pre_d, pre_g, r, w, post_d, post_g, c_out)
    z[zo:zo + len(r)] = zz
    return y


def state_map_at(w, wo: int, n: int, z, zo: int, shift: float, out, oo: int) -> None:
    """Kuhnen's map ``out_i = W_i z_i + (sum_{j>i} w_j z_j + shift)``, ``W_i =
    sum_{j<=i} w_j``: the tail sums accumulated from the last operator down, the partial
    weights from the first up."""
    zs = [float(z[zo + i]) for i in range(n)]
    ws = [float(w[wo + i]) for i in range(n)]
    res = [0.0] * n
    tail = 0.0
    for i in range(n - 1, -1, -1):
        res[i] = tail + shift
        tail += ws[i] * zs[i]
    partial = 0.0
    for i in range(n):
        partial += ws[i]
        res[i] += partial * zs[i]
    out[oo:oo + n] = res


# --- the compensator (inverse by the state map, clamp, forward memory) ------------------

def inverse_voltage(x: float, p, h: int, s, s0: int) -> float:
    n = int(p[h + CB_N])
    state_map_at(p, int(p[h + CB_W]), n, s, s0, float(p[h + CB_SHIFT]), s, s0 + n)
    return packed_step_at(x, s, s0 + n, p, int(p[h + CB_INV]))


def apply_voltage(v: float, p, h: int, s, s0: int) -> float:
    return packed_step_at(v, s, s0, p, int(p[h + CB_FWD]))


def compensate(x: float, p, h: int, s, s0: int) -> tuple[float, float, int]:
    v = inverse_voltage(x, p, h, s, s0)
    sat = 0
    if v > p[h + CB_VMAX]:
        v, sat = float(p[h + CB_VMAX]), 1
    elif v < p[h + CB_VMIN]:
        v, sat = float(p[h + CB_VMIN]), -1
    return v, apply_voltage(v, p, h, s, s0), sat


# --- libm as C calls it (Python's math raises where C returns inf/NaN) -------------------

def exp(x: float) -> float:
    try:
        return math.exp(x)
    except OverflowError:
        return math.inf


def expm1(x: float) -> float:
    try:
        return math.expm1(x)
    except OverflowError:
        return math.inf


def log1p(x: float) -> float:
    try:
        return math.log1p(x)
    except ValueError:
        return -math.inf if x == -1.0 else math.nan


# --- Bouc-Wen truth (hysteresis/boucwen.py's docstring: the exact update) ------------

def f_poly(xi: float, a: float, s: float) -> float:
    """``f(xi) = xi + a xi^2 - (s/3) xi^3``."""
    return xi + a * xi * xi - (s / 3.0) * xi * xi * xi


def f_slope(xi: float, a: float, s: float) -> float:
    """``f'(xi) = 1 + 2 a xi - s xi^2``."""
    return 1.0 + 2.0 * a * xi - s * xi * xi


def f_ext(xi: float, a: float, s: float, lo: float, hi: float) -> float:
    """``f`` on ``[lo, hi]``, its tangent lines outside."""
    if xi < lo:
        return f_poly(lo, a, s) + f_slope(lo, a, s) * (xi - lo)
    if xi > hi:
        return f_poly(hi, a, s) + f_slope(hi, a, s) * (xi - hi)
    return f_poly(xi, a, s)


def relax(h: float, sA: float, lam: float, u: float) -> float:
    """``h(u)`` of ``dh/du = sA - lam h``: ``h e^{-lam u} + sA (1 - e^{-lam u}) / lam``
    (``h + sA u`` for ``lam = 0``)."""
    if lam == 0.0:
        return h + sA * u
    return h * exp(-lam * u) + sA * (-expm1(-lam * u) / lam)


def bw_advance(h: float, v0: float, v1: float, p) -> float:
    """The exact update along a monotone move ``v0 -> v1``: towards ``h = 0`` at rate
    ``beta - gamma`` up to the crossing ``u0 = log1p(lam |h| / A) / lam`` (``|h| / A``
    for ``lam = 0``), then away from it at rate ``beta + gamma``."""
    dv = v1 - v0
    if dv == 0.0:
        return h
    s = 1.0 if dv > 0.0 else -1.0
    u = abs(dv)
    A, beta, gamma = float(p[bw.BW_A]), float(p[bw.BW_BETA]), float(p[bw.BW_GAMMA])
    if h * s < 0.0:
        lam = beta - gamma
        ah = abs(h)
        u0 = ah / A if lam == 0.0 else log1p(lam * ah / A) / lam
        if u <= u0:
            return relax(h, s * A, lam, u)
        u -= u0
        h = 0.0
    return relax(h, s * A, beta + gamma, u)


def bw_position(v: float, h: float, p) -> float:
    """``x = R (F(xi) - F(xi_0))``, ``xi = (d_p v - h - y_c) / R``."""
    R = float(p[bw.BW_R])
    xi = (float(p[bw.BW_D_P]) * v - h - float(p[bw.BW_Y_C])) / R
    f = f_ext(xi, float(p[bw.BW_ASYMMETRY]), float(p[bw.BW_SATURATION]),
              float(p[bw.BW_XI_LO]), float(p[bw.BW_XI_HI]))
    return R * (f - float(p[bw.BW_G_OFFSET]))


def bw_apply(v, h0: float, p) -> tuple[np.ndarray, np.ndarray]:
    n = len(v)
    x, hs = np.empty(n), np.empty(n)
    h = h0
    for k in range(n):
        if k > 0:
            h = bw_advance(h, float(v[k - 1]), float(v[k]), p)
        hs[k] = h
        x[k] = bw_position(float(v[k]), h, p)
    return x, hs


# --- creep: first-order lags, exact discretisation of a held input ----------------------

def creep_step(z, u: float, dt: float, p) -> None:
    """``z_k += (1 - e^{-dt/tau_k}) (u - z_k)`` (the exact lag over ``dt``)."""
    n = int(p[CREEP_N])
    for k in range(n):
        z[k] = float(z[k]) + -expm1(-dt / float(p[CREEP_HEADER + k])) * (u - float(z[k]))


def creep_output(z, u: float, p) -> float:
    """``x = u + sum_k c_k (z_k - w_k u)``, summed in mode order."""
    n = int(p[CREEP_N])
    x = u
    for k in range(n):
        c, w = float(p[CREEP_HEADER + n + k]), float(p[CREEP_HEADER + 2 * n + k])
        x += c * (float(z[k]) - w * u)
    return x


def creep_apply(u, dt: float, z, p) -> np.ndarray:
    x = np.empty(len(u))
    for k in range(len(u)):
        x[k] = creep_output(z, float(u[k]), p)
        creep_step(z, float(u[k]), dt, p)
    return x


def bits_equal(a, b) -> bool:
    """Bit for bit, every NaN one pattern (+0 differs from -0)."""
    a = np.array(a, dtype=np.float64, copy=True)
    b = np.array(b, dtype=np.float64, copy=True)
    if a.shape != b.shape:
        return False
    a[np.isnan(a)] = np.nan
    b[np.isnan(b)] = np.nan
    return bool(np.array_equal(a.view(np.int64), b.view(np.int64)))
