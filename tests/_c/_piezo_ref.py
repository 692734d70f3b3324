"""The piezo loop in plain Python floats: a reference of the C loop that needs no numba.

The tick (``pzd_piezo_tick.h``) and the plant (``pzd_piezo.h``) written out in the order
of operations the C documents (the numba kernels' order), around the controller's C
step (``piezodob._c._control.step``, tested on its own in test_control.py) and the
Bouc-Wen and play references of ``_refs``.  Python floats are IEEE doubles and
``math``'s functions are libm's, so a C run equal to this one bit for bit computes the
formulas.  Slow (tens of microseconds a tick): for runs of a few thousand ticks.
"""

from __future__ import annotations

import math
from typing import Any

from piezodob._c import _control
from piezodob.control.base import PIEZO_ORACLE, Y_APPLIED, Y_VALID, Y_VALUE
from piezodob.plants.forces import FORCE_CONTACT, FORCE_SINE, FORCE_SWITCHED, FORCE_ZERO
from piezodob.plants.piezo import (
    CREEP_MODE,
    PS_CREEP,
    PS_V1,
    PS_V2,
    PS_X1,
    PS_X2,
    PZ_C,
    PZ_C2,
    PZ_CREEP,
    PZ_HAS2,
    PZ_K,
    PZ_K2,
    PZ_M,
    PZ_M2,
    PZ_NCREEP,
)
from piezodob.sim.faults import FAULT_CODES
from piezodob.sim.piezo import CHANNELS, LOOP_PARAMS, LOOP_STATE, WINDOW_METRICS

from . import _refs

TS, NSUB, DELAY, ORACLE, EXACT, DEC = LOOP_PARAMS.indices(
    "Ts", "n_sub", "delay", "oracle_on", "exact", "decimate")
VPREV, VPEND, STUCK, FTICK, FEXT = LOOP_STATE.indices(
    "v_prev", "v_pending", "stuck", "f_tick", "f_ext")
CH = CHANNELS.indices("x", "xdot", "y", "u", "v", "actuator_force", "external_force")
M_E2, M_MAX, M_N, M_DV2, M_SAT = WINDOW_METRICS.indices(
    "sum_e2", "max_abs_e", "count", "sum_dv2", "n_sat")
O_X, O_XD, O_F = PIEZO_ORACLE.indices("x", "xdot", "f_ext")
CM = CREEP_MODE.size
CM_INV_TAU, CM_C, CM_W = CREEP_MODE.indices("inv_tau", "c", "w")
NAN_CODE, DROPOUT, STUCK_CODE, SPIKE = (FAULT_CODES[n] for n in
                                        ("nan", "dropout", "stuck", "spike"))
I64 = 9223372036854775808.0


def trunc(x: float) -> int:
    """int() as the C (and numba) compute it: INT64_MIN for NaN and outside int64."""
    return int(x) if -I64 <= x < I64 else -(1 << 63)


def quantize(x: float, p: Any) -> float:
    lo, hi, lsb = float(p[0]), float(p[1]), float(p[2])
    if x < lo:
        x = lo
    elif x > hi:
        x = hi
    if lsb > 0.0:
        t = (x - lo) / lsb + 0.5
        f = float(math.floor(t)) if -I64 <= t < I64 else -I64
        x = lo + f * lsb
        if x > hi:
            x = hi
    return x


def apply_fault(code: int, value: float, x_noisy: float, y: Any, stuck: float, sp: Any) -> None:
    x = quantize(x_noisy + value if code == SPIKE else x_noisy, sp)
    if code == NAN_CODE:
        y[Y_VALUE], y[Y_VALID] = math.nan, 1.0
    elif code == DROPOUT:
        y[Y_VALID] = 0.0
    elif code == STUCK_CODE:
        y[Y_VALUE], y[Y_VALID] = stuck, 1.0
    else:
        y[Y_VALUE], y[Y_VALID] = x, 1.0


def force_eval(tab: Any, t: float, x: float, xd: float) -> float:
    total = 0.0
    for row in tab:
        r = [float(v) for v in row]
        kind = trunc(r[0])
        if kind == FORCE_ZERO:
            continue
        if kind == FORCE_SWITCHED:
            mag, t_on, t_off, rise = r[1:5]
            if t < t_on:
                f = 0.0
            elif rise > 0.0:
                s = 1.0
                if t < t_on + rise:
                    s = 0.5 * (1.0 - math.cos(math.pi * (t - t_on) / rise))
                if t >= t_off:
                    tau = t - t_off
                    s = 0.5 * (1.0 + math.cos(math.pi * tau / rise)) if tau < rise else 0.0
                f = mag * s
            else:
                f = 0.0 if t >= t_off else mag
            total += f
        elif kind == FORCE_SINE:
            amp, freq, phase, offset, t_on, t_off = r[1:7]
            total += (0.0 if t < t_on or t >= t_off
                      else offset + amp * math.sin(2.0 * math.pi * freq * t + phase))
        elif kind == FORCE_CONTACT:
            wall, k, c = r[1:4]
            if x > wall:
                f = k * (x - wall) + c * xd
                total += f if f > 0.0 else 0.0
            else:
                total += 0.0
        else:
            return math.nan
    return total


def static_position_at(x_h: float, s: Any, pp: Any) -> float:
    x = x_h
    for i in range(trunc(float(pp[PZ_NCREEP]))):
        j = PZ_CREEP + CM * i
        x += float(pp[j + CM_C]) * (float(s[PS_CREEP + i]) - float(pp[j + CM_W]) * x_h)
    return x


def mech(t: float, x1: float, v1: float, x2: float, v2: float, x_s: float, pp: Any,
         tab: Any) -> tuple[float, float, float, float]:
    m, c, k = float(pp[PZ_M]), float(pp[PZ_C]), float(pp[PZ_K])
    f = k * x_s - force_eval(tab, t, x1, v1) - c * v1 - k * x1
    if float(pp[PZ_HAS2]) > 0.0:
        f2 = float(pp[PZ_K2]) * (x1 - x2) + float(pp[PZ_C2]) * (v1 - v2)
        f -= f2
        return v1, f / m, v2, f2 / float(pp[PZ_M2])
    return v1, f / m, 0.0, 0.0


def rk4_period(t: float, dt: float, n_sub: int, s: Any, xs: list[float], pp: Any,
               tab: Any) -> None:
    has2 = float(pp[PZ_HAS2]) > 0.0
    x1, v1, x2, v2 = (float(s[i]) for i in (PS_X1, PS_V1, PS_X2, PS_V2))
    hh, h6 = 0.5 * dt, dt / 6.0
    for j in range(n_sub):
        tj = t + j * dt
        a1, b1, c1, d1 = mech(tj, x1, v1, x2, v2, xs[2 * j], pp, tab)
        a2, b2, c2, d2 = mech(tj + hh, x1 + hh * a1, v1 + hh * b1, x2 + hh * c1,
                              v2 + hh * d1, xs[2 * j + 1], pp, tab)
        a3, b3, c3, d3 = mech(tj + hh, x1 + hh * a2, v1 + hh * b2, x2 + hh * c2,
                              v2 + hh * d2, xs[2 * j + 1], pp, tab)
        a4, b4, c4, d4 = mech(tj + dt, x1 + dt * a3, v1 + dt * b3, x2 + dt * c3,
                              v2 + dt * d3, xs[2 * j + 2], pp, tab)
        x1 = x1 + h6 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        v1 = v1 + h6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        if has2:
            x2 = x2 + h6 * (c1 + 2.0 * c2 + 2.0 * c3 + c4)
            v2 = v2 + h6 * (d1 + 2.0 * d2 + 2.0 * d3 + d4)
    s[PS_X1], s[PS_V1], s[PS_X2], s[PS_V2] = x1, v1, x2, v2


def advance_exact(M: Any, e: Any, s: Any, x_h: float, f0: float, f1: float, f2: float) -> None:
    nm, n = M.shape[0], e.shape[0]
    b = nm + n
    st = [float(s[i]) for i in range(nm)]
    z = [float(s[PS_CREEP + i]) for i in range(n)]
    out = []
    for r in range(nm):
        row = [float(v) for v in M[r]]
        acc = row[0] * st[0]
        for j in range(1, nm):
            acc = acc + row[j] * st[j]
        for i in range(n):
            acc += row[nm + i] * z[i]
        acc += row[b] * x_h + row[b + 1] * f0 + row[b + 2] * f1 + row[b + 3] * f2
        out.append(acc)
    for r in range(nm):
        s[r] = out[r]
    for i in range(n):
        s[PS_CREEP + i] = x_h + (z[i] - x_h) * float(e[i])


def truth_advance(hv: Any, v_prev: float, v_new: float, bwp: Any, tq: Any) -> float:
    if tq.shape[0] > 0:
        return _refs.packed_step_at(v_new, hv, 1, tq, 0)
    h = _refs.bw_advance(float(hv[0]), v_prev, v_new, bwp)
    hv[0] = h
    return _refs.bw_position(v_new, h, bwp)


def loop(kind: int, n_ticks: int, b: Any, sc: Any, r: Any, cp: Any, cs: Any) -> int:
    """The C piezo_loop's ticks (same arguments), in plain Python; returns the ticks run."""
    lp, pp, bwp, tq, ftab, sp, dp, M, e, ce = b
    noise, fcode, fvalue, ref = sc
    s, hv, ls, y, oracle, u_out, sig, xs, rec, chan, win, met = r
    Ts = float(lp[TS])
    for k in range(n_ticks):
        # --- tick_sense
        x1, xd1 = float(s[PS_X1]), float(s[PS_V1])
        if not (math.isfinite(x1) and math.isfinite(xd1)):
            return k
        code = int(fcode[k])
        if code == STUCK_CODE and (k == 0 or int(fcode[k - 1]) != STUCK_CODE):
            ls[STUCK] = y[Y_VALUE]
        apply_fault(code, float(fvalue[k]), x1 + float(noise[k]), y, float(ls[STUCK]), sp)
        f = force_eval(ftab, k * Ts, x1, xd1)
        ls[FTICK] = f
        if float(pp[PZ_HAS2]) > 0.0:
            f += (float(pp[PZ_K2]) * (x1 - float(s[PS_X2]))
                  + float(pp[PZ_C2]) * (xd1 - float(s[PS_V2])))
        ls[FEXT] = f
        if float(lp[ORACLE]) > 0.0:
            oracle[O_X], oracle[O_XD], oracle[O_F] = x1, xd1, f
        # --- the controller
        _control.step(kind, cp, cs, k, y, ref[k], oracle, u_out, sig)
        # --- tick_apply
        u = float(u_out[0])
        if not math.isfinite(u):
            return k
        t = k * Ts
        v_cmd = quantize(u, dp)
        y[Y_APPLIED] = v_cmd
        if float(lp[DELAY]) > 0.0:
            v_app = float(ls[VPEND])
            ls[VPEND] = v_cmd
        else:
            v_app = v_cmd
        v_prev = float(ls[VPREV])
        x_h = truth_advance(hv, v_prev, v_app, bwp, tq)
        if float(lp[EXACT]) > 0.0:
            f_act = float(pp[PZ_K]) * static_position_at(x_h, s, pp)
            fb = force_eval(ftab, t + 0.5 * Ts, x1, xd1)
            fc = force_eval(ftab, (k + 1) * Ts, x1, xd1)
            fa = float(ls[FTICK])
            f1 = (-3.0 * fa + 4.0 * fb - fc) / Ts
            f2 = 2.0 * (fa - 2.0 * fb + fc) / (Ts * Ts)
            advance_exact(M, e, s, x_h, fa, f1, f2)
        else:
            n_sub = int(lp[NSUB])
            nq = ce.shape[1]
            xq = [x_h] * nq
            for i in range(ce.shape[0]):
                j = PZ_CREEP + CM * i
                ci, wx = float(pp[j + CM_C]), float(pp[j + CM_W]) * x_h
                dz = float(s[PS_CREEP + i]) - x_h
                for q in range(nq):
                    xq[q] += ci * (x_h + dz * float(ce[i, q]) - wx)
            xs[:nq] = xq
            f_act = float(pp[PZ_K]) * xq[0]
            rk4_period(t, Ts / n_sub, n_sub, s, xq, pp, ftab)
            for i in range(ce.shape[0]):
                s[PS_CREEP + i] = x_h + (float(s[PS_CREEP + i]) - x_h) * float(ce[i, nq - 1])
        ls[VPREV] = v_app
        dec = int(lp[DEC])
        if dec == 1 or (dec > 1 and k % dec == 0):
            row = k if dec == 1 else k // dec
            vals = (x1, xd1, float(y[Y_VALUE]), u, v_app, f_act, float(ls[FEXT]))
            for c_i, v in zip(CH, vals, strict=True):
                if chan[c_i] >= 0:
                    rec[row, chan[c_i]] = v
            for j in range(sig.shape[0]):
                if chan[CHANNELS.size + j] >= 0:
                    rec[row, chan[CHANNELS.size + j]] = sig[j]
        err = x1 - float(ref[k, 0, 0])
        dv = (v_app - v_prev) / Ts
        sat = 1.0 if (u < float(dp[0]) or u > float(dp[1])) else 0.0
        for w in range(win.shape[0]):
            if win[w, 0] <= k < win[w, 1]:
                met[w, M_E2] += err * err
                ae = abs(err)
                if ae > met[w, M_MAX]:
                    met[w, M_MAX] = ae
                met[w, M_N] += 1.0
                met[w, M_DV2] += dv * dv
                met[w, M_SAT] += sat
    return n_ticks
