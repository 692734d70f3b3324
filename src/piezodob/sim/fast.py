"""The compiled sampled-data loop for the piezo actuator and built-in controllers.

Same semantics, same arithmetic as the Python path of :mod:`piezodob.sim.loop`
(which documents them); only faster.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from piezodob.control.compiled import controller_step
from piezodob.hysteresis.boucwen import bw_advance, bw_position
from piezodob.plants.forces import force_eval
from piezodob.plants.piezo import PZ_C2, PZ_HAS2, PZ_K, PZ_K2, _static_position, piezo_rhs
from piezodob.sim.components import quantize

__all__ = ["piezo_loop"]


@numba.njit(cache=True, error_model="numpy")
def _rk4_piezo(t, s, h, x_h, pp, ftab, k1, k2, k3, k4, tmp):
    n = s.shape[0]
    piezo_rhs(t, s, x_h, pp, ftab, k1)
    for i in range(n):
        tmp[i] = s[i] + 0.5 * h * k1[i]
    piezo_rhs(t + 0.5 * h, tmp, x_h, pp, ftab, k2)
    for i in range(n):
        tmp[i] = s[i] + 0.5 * h * k2[i]
    piezo_rhs(t + 0.5 * h, tmp, x_h, pp, ftab, k3)
    for i in range(n):
        tmp[i] = s[i] + h * k3[i]
    piezo_rhs(t + h, tmp, x_h, pp, ftab, k4)
    for i in range(n):
        s[i] = s[i] + (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@numba.njit(cache=True, error_model="numpy")
def piezo_loop(
    n_ticks, Ts, n_sub, pp, bwp, ftab, sensor_p, dac_p, noise, ref, kind, cpar, cstate,
    delay, v_init, s, hv, oracle_on,
    o_x, o_xd, o_y, o_u, o_v, o_force, o_fext, o_sig,
):
    """Run ``n_ticks`` ticks; returns the number of ticks completed (``< n_ticks``
    if the state or the command became non-finite).  ``s`` and ``hv[0]`` end as
    the plant state at the last completed tick's end; outputs are written per tick.
    """
    n = s.shape[0]
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    tmp = np.empty(n)
    y = np.empty(1)
    u = np.empty(1)
    oracle = np.full(3, np.nan)
    h = hv[0]
    v_prev = v_init
    v_pending = v_init
    dt = Ts / n_sub
    for k in range(n_ticks):
        t = k * Ts
        x1 = s[0]
        if not (math.isfinite(x1) and math.isfinite(s[1])):
            hv[0] = h
            return k
        # --- t_k: sample (noise, then ADC), then the controller
        y[0] = quantize(x1 + noise[k], sensor_p)
        f_ext = force_eval(ftab, t, x1, s[1])
        if pp[PZ_HAS2] > 0.0:
            f_ext += pp[PZ_K2] * (x1 - s[2]) + pp[PZ_C2] * (s[1] - s[3])
        if oracle_on:
            oracle[0] = x1
            oracle[1] = s[1]
            oracle[2] = f_ext
        controller_step(kind, cpar, cstate, k, y, ref[k], oracle, u, o_sig[k])
        if not math.isfinite(u[0]):
            hv[0] = h
            return k
        v_cmd = quantize(u[0], dac_p)
        if delay:
            v_app = v_pending
            v_pending = v_cmd
        else:
            v_app = v_cmd
        # --- t_k^+: the held voltage jumps; the hysteresis follows it exactly
        h = bw_advance(h, v_prev, v_app, bwp)
        x_h = bw_position(v_app, h, bwp)
        o_x[k] = x1
        o_xd[k] = s[1]
        o_y[k] = y[0]
        o_u[k] = u[0]
        o_v[k] = v_app
        o_force[k] = pp[PZ_K] * _static_position(x_h, s, pp)
        o_fext[k] = f_ext
        # --- (t_k, t_{k+1}): n_sub RK4 steps with the voltage held
        for j in range(n_sub):
            _rk4_piezo(t + j * dt, s, dt, x_h, pp, ftab, k1, k2, k3, k4, tmp)
        v_prev = v_app
    hv[0] = h
    return n_ticks
