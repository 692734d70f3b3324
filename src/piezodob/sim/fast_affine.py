"""The compiled sampled-data loop for control-affine plants with a built-in kernel.

Same semantics, same arithmetic as ``_simulate_affine``, the Python path of
:mod:`piezodob.sim.loop` (which documents them); only faster.  The plant is one of
the built-in ``f``/``b`` kernels of :mod:`piezodob.plants.general`, selected by its
kind code (:attr:`~piezodob.plants.general.ControlAffinePlant.kind`); the controller
one of the built-in kernels, selected by its ``kind``
(:func:`piezodob.control.compiled.controller_step`).  The disturbance ``d(t)`` is a
Python callable: the caller evaluates it before the run at every time the loop needs
(:func:`disturbance_times`) and passes the values in.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from piezodob.control.compiled import controller_step
from piezodob.plants.general import (
    AFFINE_KIND_TWO_LINK,
    AFFINE_KIND_XY_STAGE,
    two_link_fb,
    xy_stage_fb,
)
from piezodob.sim.components import quantize

__all__ = ["affine_loop", "disturbance_times"]


def disturbance_times(n_ticks: int, Ts: float, n_sub: int) -> np.ndarray:
    """The times at which the loop evaluates the disturbance, shape ``(N, n_sub, 3)``.

    ``[k, j, :] = t_kj + (0, dt/2, dt)`` with ``t_kj = k Ts + j dt`` and
    ``dt = Ts / n_sub``: the stage times of RK4 sub-step ``j`` of period ``k``
    (computed exactly as the loop computes them).  ``[k, 0, 0]`` is the tick time
    ``t_k``.
    """
    dt = Ts / n_sub
    tj = (np.arange(n_ticks) * Ts)[:, None] + np.arange(n_sub) * dt
    return np.stack([tj, tj + 0.5 * dt, tj + dt], axis=-1)


# The plant kernels, inlined at numba-IR level from their Python source (the same code,
# so the same operations as the dispatchers the Python path calls).  Calling the
# dispatchers directly works too, but once they are in numba's on-disk cache they are
# linked as object code, LLVM cannot inline them into the RK4 loop, and the loop runs
# about 4x slower.  (As with every cached caller here, ``affine_loop``'s cache is not
# invalidated when a kernel's source changes: delete the *.nbi/*.nbc files then.)
_two_link_fb = numba.njit(inline="always")(two_link_fb.py_func)
_xy_stage_fb = numba.njit(inline="always")(xy_stage_fb.py_func)


@numba.njit(cache=True, error_model="numpy", inline="always")
def _affine_rhs(kind, p, X, Xd, u, d, f, b, out):
    """``out = [X', f + b u + d]`` for the order-2 state ``[X, X']``; ``f``, ``b``
    scratch; ``X``, ``Xd`` views of the state made once by the caller."""
    if kind == AFFINE_KIND_TWO_LINK:
        _two_link_fb(X, Xd, p, f, b)
    elif kind == AFFINE_KIND_XY_STAGE:
        _xy_stage_fb(X, Xd, p, f, b)
    m = X.shape[0]
    for i in range(m):
        out[i] = Xd[i]
        acc = 0.0
        for j in range(m):
            acc += b[i, j] * u[j]
        out[m + i] = f[i] + acc + d[i]


@numba.njit(cache=True, error_model="numpy", inline="always")
def _period(kind, p, dist_k, n_sub, dt, s, s_X, s_Xd, v, st, st_X, st_Xd, f, b,
            k1, k2, k3, k4):
    """``n_sub`` classical RK4 steps of ``s`` with the input ``v`` held; ``dist_k``
    ``(n_sub, 3, m)`` the disturbance at the stage times.  Inlined where called with
    a constant ``kind``, so the kernel dispatch leaves the inner loop."""
    n = s.shape[0]
    hh = 0.5 * dt
    h6 = dt / 6.0
    for j in range(n_sub):
        _affine_rhs(kind, p, s_X, s_Xd, v, dist_k[j, 0], f, b, k1)
        for i in range(n):
            st[i] = s[i] + hh * k1[i]
        _affine_rhs(kind, p, st_X, st_Xd, v, dist_k[j, 1], f, b, k2)
        for i in range(n):
            st[i] = s[i] + hh * k2[i]
        _affine_rhs(kind, p, st_X, st_Xd, v, dist_k[j, 1], f, b, k3)
        for i in range(n):
            st[i] = s[i] + dt * k3[i]
        _affine_rhs(kind, p, st_X, st_Xd, v, dist_k[j, 2], f, b, k4)
        for i in range(n):
            s[i] = s[i] + h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@numba.njit(cache=True, error_model="numpy")
def affine_loop(
    n_ticks, Ts, n_sub, plant_kind, pp, sensor_p, dac_p, noise, dist, ref, kind, cpar,
    cstate, delay, v_init, s, oracle_on,
    o_x, o_xd, o_y, o_u, o_v, o_f, o_sig,
):
    """Run ``n_ticks`` ticks; returns the number of ticks completed (``< n_ticks`` if
    the state or the command became non-finite).  ``plant_kind`` must be
    ``AFFINE_KIND_TWO_LINK`` or ``AFFINE_KIND_XY_STAGE`` (else ``ValueError``) and
    ``pp`` the plant's ``params``; ``kind``, ``cpar``, ``cstate`` those of a built-in
    controller.

    ``s`` (``2 m``: ``[X, X']``) ends as the plant state at the last completed tick's
    end (the non-finite one on divergence); ``noise`` is ``(N, m)``, ``dist``
    ``(N, n_sub, 3, m)`` (the disturbance at :func:`disturbance_times`; one row
    ``(1, n_sub, 3, m)`` stands for the same values every period, e.g. zero), ``ref``
    ``(N, 3, m)``, ``v_init`` ``(m,)``; the outputs ``(N, m)`` are written per tick.
    """
    m = v_init.shape[0]
    n = 2 * m
    y = np.empty(m)
    u = np.zeros(m)
    oracle = np.full(n + m, np.nan)
    v_app = np.empty(m)
    v_pending = v_init.copy()
    f = np.empty(m)
    b = np.empty((m, m))
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    st = np.empty(n)
    s_X = s[:m]
    s_Xd = s[m:]
    st_X = st[:m]
    st_Xd = st[m:]
    dt = Ts / n_sub
    if plant_kind != AFFINE_KIND_TWO_LINK and plant_kind != AFFINE_KIND_XY_STAGE:
        raise ValueError("affine_loop: unknown plant kind code")
    for k in range(n_ticks):
        for i in range(n):
            if not math.isfinite(s[i]):
                return k
        # --- t_k: sample (noise, then ADC), then the controller
        for i in range(m):
            y[i] = quantize(s[i] + noise[k, i], sensor_p)
        kd = min(k, dist.shape[0] - 1)  # a single row: the same disturbance every period
        d_k = dist[kd, 0, 0]
        if oracle_on:
            for i in range(n):
                oracle[i] = s[i]
            for i in range(m):
                oracle[n + i] = d_k[i]
        controller_step(kind, cpar, cstate, k, y, ref[k], oracle, u, o_sig[k])
        for i in range(m):
            if not math.isfinite(u[i]):
                return k
        # --- DAC and amplifier, optional one-sample delay
        for i in range(m):
            v_cmd = quantize(u[i], dac_p)
            if delay:
                v_app[i] = v_pending[i]
                v_pending[i] = v_cmd
            else:
                v_app[i] = v_cmd
        for i in range(m):
            o_x[k, i] = s[i]
            o_xd[k, i] = s[m + i]
            o_y[k, i] = y[i]
            o_u[k, i] = u[i]
            o_v[k, i] = v_app[i]
            o_f[k, i] = d_k[i]
        # --- (t_k, t_{k+1}): n_sub classical RK4 steps with the input held
        if plant_kind == AFFINE_KIND_TWO_LINK:
            _period(AFFINE_KIND_TWO_LINK, pp, dist[kd], n_sub, dt, s, s_X, s_Xd, v_app,
                    st, st_X, st_Xd, f, b, k1, k2, k3, k4)
        else:
            _period(AFFINE_KIND_XY_STAGE, pp, dist[kd], n_sub, dt, s, s_X, s_Xd, v_app,
                    st, st_X, st_Xd, f, b, k1, k2, k3, k4)
    return n_ticks
