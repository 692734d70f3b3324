"""The compiled sampled-data loop for the piezo actuator and built-in controllers.

Same semantics, same arithmetic as the Python path of :mod:`piezodob.sim.loop`
(which documents them); only faster.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from piezodob.control.compiled import controller_step
from piezodob.plants.forces import force_eval
from piezodob.plants.piezo import (
    PZ_C,
    PZ_C2,
    PZ_HAS2,
    PZ_K,
    PZ_K2,
    PZ_M,
    PZ_M2,
    creep_advance,
    creep_decay_table,
    piezo_mech,
    static_positions,
    truth_advance,
)
from piezodob.sim.components import quantize
from piezodob.sim.faults import apply_fault

__all__ = ["piezo_loop"]


@numba.njit(cache=True, error_model="numpy")
def _period_piezo(t, dt, n_sub, s, xs, m, c, k, has2, m2, c2, k2, ftab):
    """``n_sub`` RK4 steps of the mechanical state ``s[0:4]`` over one period;
    ``xs`` holds the static position at the stage offsets (``q = 0..2 n_sub``)."""
    x1 = s[0]
    v1 = s[1]
    x2 = s[2]
    v2 = s[3]
    hh = 0.5 * dt
    h6 = dt / 6.0
    if has2:
        for j in range(n_sub):
            tj = t + j * dt
            a1, b1, c1, d1, _ = piezo_mech(tj, x1, v1, x2, v2, xs[2 * j],
                                           m, c, k, True, m2, c2, k2, ftab)
            a2, b2, c2_, d2, _ = piezo_mech(tj + hh, x1 + hh * a1, v1 + hh * b1,
                                            x2 + hh * c1, v2 + hh * d1, xs[2 * j + 1],
                                            m, c, k, True, m2, c2, k2, ftab)
            a3, b3, c3, d3, _ = piezo_mech(tj + hh, x1 + hh * a2, v1 + hh * b2,
                                           x2 + hh * c2_, v2 + hh * d2, xs[2 * j + 1],
                                           m, c, k, True, m2, c2, k2, ftab)
            a4, b4, c4, d4, _ = piezo_mech(tj + dt, x1 + dt * a3, v1 + dt * b3,
                                           x2 + dt * c3, v2 + dt * d3, xs[2 * j + 2],
                                           m, c, k, True, m2, c2, k2, ftab)
            x1 = x1 + h6 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
            v1 = v1 + h6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
            x2 = x2 + h6 * (c1 + 2.0 * c2_ + 2.0 * c3 + c4)
            v2 = v2 + h6 * (d1 + 2.0 * d2 + 2.0 * d3 + d4)
        s[2] = x2
        s[3] = v2
    else:  # x2, v2 have zero derivative: integrate the 2 states of the first mass only
        for j in range(n_sub):
            tj = t + j * dt
            a1, b1, _, _, _ = piezo_mech(tj, x1, v1, x2, v2, xs[2 * j],
                                         m, c, k, False, m2, c2, k2, ftab)
            a2, b2, _, _, _ = piezo_mech(tj + hh, x1 + hh * a1, v1 + hh * b1, x2, v2,
                                         xs[2 * j + 1], m, c, k, False, m2, c2, k2, ftab)
            a3, b3, _, _, _ = piezo_mech(tj + hh, x1 + hh * a2, v1 + hh * b2, x2, v2,
                                         xs[2 * j + 1], m, c, k, False, m2, c2, k2, ftab)
            a4, b4, _, _, _ = piezo_mech(tj + dt, x1 + dt * a3, v1 + dt * b3, x2, v2,
                                         xs[2 * j + 2], m, c, k, False, m2, c2, k2, ftab)
            x1 = x1 + h6 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
            v1 = v1 + h6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
    s[0] = x1
    s[1] = v1


@numba.njit(cache=True, error_model="numpy")
def piezo_loop(
    n_ticks, Ts, n_sub, pp, bwp, tq, ftab, sensor_p, dac_p, noise, fcode, fvalue, ref, kind,
    cpar, cstate, delay, v_init, s, hv, oracle_on,
    o_x, o_xd, o_y, o_u, o_v, o_force, o_fext, o_sig,
):
    """Run ``n_ticks`` ticks; returns the number of ticks completed (``< n_ticks``
    if the state or the command became non-finite).  ``s`` and ``hv`` (true
    hysteresis memory, ``PiezoActuator.truth_state``) end as
    the plant state at the last completed tick's end; outputs are written per tick.
    """
    y = np.zeros(2)  # [value, valid]
    stuck = 0.0
    u = np.empty(1)
    oracle = np.full(3, np.nan)
    v_prev = v_init
    v_pending = v_init
    dt = Ts / n_sub
    e = creep_decay_table(pp, dt, n_sub)
    xs = np.empty(2 * n_sub + 1)
    m = pp[PZ_M]
    c = pp[PZ_C]
    kk = pp[PZ_K]
    has2 = pp[PZ_HAS2] > 0.0
    m2 = pp[PZ_M2]
    c2 = pp[PZ_C2]
    k2 = pp[PZ_K2]
    for k in range(n_ticks):
        t = k * Ts
        x1 = s[0]
        if not (math.isfinite(x1) and math.isfinite(s[1])):
            return k
        # --- t_k: sample (noise, then ADC), then the controller
        if fcode[k] == 3 and (k == 0 or fcode[k - 1] != 3):
            stuck = y[0]
        apply_fault(fcode[k], fvalue[k], x1 + noise[k], y, stuck, sensor_p)
        f_ext = force_eval(ftab, t, x1, s[1])
        if has2:
            f_ext += k2 * (x1 - s[2]) + c2 * (s[1] - s[3])
        if oracle_on:
            oracle[0] = x1
            oracle[1] = s[1]
            oracle[2] = f_ext
        controller_step(kind, cpar, cstate, k, y, ref[k], oracle, u, o_sig[k])
        if not math.isfinite(u[0]):
            return k
        v_cmd = quantize(u[0], dac_p)
        if delay:
            v_app = v_pending
            v_pending = v_cmd
        else:
            v_app = v_cmd
        # --- t_k^+: the held voltage jumps; the hysteresis follows it exactly
        x_h = truth_advance(hv, v_prev, v_app, bwp, tq)
        o_x[k] = x1
        o_xd[k] = s[1]
        o_y[k] = y[0]
        o_u[k] = u[0]
        o_v[k] = v_app
        # --- (t_k, t_{k+1}): n_sub RK4 steps of the mechanics with the voltage held;
        # the creep lags solved exactly (xs: static position at the stage times)
        static_positions(x_h, s, pp, e, xs)
        o_force[k] = kk * xs[0]
        o_fext[k] = f_ext
        _period_piezo(t, dt, n_sub, s, xs, m, c, kk, has2, m2, c2, k2, ftab)
        creep_advance(x_h, s, e)
        v_prev = v_app
    return n_ticks
