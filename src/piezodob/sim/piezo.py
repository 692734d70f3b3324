"""The piezo family of the sampled-data loop: each tick written once.

One tick (semantics in :mod:`piezodob.sim.loop`) is two compiled functions around the
controller:

:func:`tick_sense`
    divergence check, sampling (noise, faults, ADC) and the external force at ``t_k``;
the controller
    a built-in kernel (compiled loops) or any Python ``Controller.step``;
:func:`tick_apply`
    DAC, amplifier and delay, the true hysteresis's jump, one period of the mechanics
    and creep, then recording and the in-kernel metrics.

The compiled loop (:func:`piezo_loop`) and the Python driver (:func:`run_python`, for
controllers without a kernel) call the same two tick functions, written once in C
(``src/piezodob/_c/include/pzd_piezo_tick.h``, module :mod:`piezodob._c._piezo`), so
they cannot drift apart.  The numba kernels below (``tick_sense``, ``tick_apply``,
``piezo_loops``) are the reference the C is tested against bit for bit, until numba
leaves.  Between ticks the mechanics and the creep are advanced exactly
(:mod:`piezodob.plants.piezo_exact`: the held voltage makes them linear with known
input; the external force is held as the quadratic through its values at ``t_k``,
``t_k + Ts/2`` and ``t_{k+1}``) when the force depends on time only, and by ``n_sub``
RK4 steps otherwise (a contact force, which depends on the position), or when asked
(``integrator="rk4"``).

The arrays a tick needs travel in three bundles (namedtuples of arrays, so that numba
can cache the kernels that take them): :class:`PiezoBench` (what does not change
during a run), :class:`PiezoSchedule` (per-tick inputs: noise, faults, reference) and
:class:`PiezoRun` (everything the run updates).  Their scalar blocks are declared
with :class:`~piezodob.layout.Layout`: :data:`LOOP_PARAMS`, :data:`LOOP_STATE`,
:data:`CHANNELS` (the recorded plant channels; the controller's signals follow them)
and :data:`WINDOW_METRICS`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numba
import numpy as np

from piezodob._c import _piezo as _cpiezo
from piezodob._jit import entry, own_index, part
from piezodob.control.base import PIEZO_ORACLE, PIEZO_SAMPLE, Y_APPLIED, Y_VALUE
from piezodob.control.compiled import COMPILED_KINDS, controller_step
from piezodob.layout import Layout
from piezodob.plants.forces import FORCE_CONTACT, force_eval
from piezodob.plants.piezo import (
    PS_V1,
    PS_V2,
    PS_X1,
    PS_X2,
    PZ_C2,
    PZ_HAS2,
    PZ_K,
    PZ_K2,
    creep_advance,
    mode2_force,
    rk4_period,
    static_position_at,
    static_positions,
    truth_advance,
)
from piezodob.plants.piezo_exact import advance_exact, force_quadratic
from piezodob.sim.components import Q_HI, Q_LO, quantize
from piezodob.sim.faults import FAULT_CODES, apply_fault

__all__ = [
    "CHANNELS",
    "LOOP_PARAMS",
    "LOOP_STATE",
    "WINDOW_METRICS",
    "PiezoBench",
    "PiezoRun",
    "PiezoSchedule",
    "force_is_time_only",
    "piezo_loop",
    "piezo_loops",
    "run_python",
    "tick_apply",
    "tick_sense",
]

#: Scalar settings of a run.  ``exact``: 1 for the exact discretisation, 0 for RK4.
LOOP_PARAMS = Layout("piezo_loop_params", ["Ts", "n_sub", "delay", "oracle_on", "exact",
                                           "decimate"])
#: Scalar state of the loop between ticks: the voltage held over the last period, the
#: command waiting out the computation delay, the value a stuck sensor repeats, this
#: tick's external force at ``t_k`` without the second mode's reaction (the exact path
#: holds it as the quadratic's start) and with it (recorded, and the oracle's).
LOOP_STATE = Layout("piezo_loop_state", ["v_prev", "v_pending", "stuck", "f_tick",
                                         "f_ext"])
#: Recorded plant channels, in this order; the controller's signals follow them.
CHANNELS = Layout("piezo_channels", ["x", "xdot", "y", "u", "v", "actuator_force",
                                     "external_force"])
#: Per metric window ``[k0, k1)``: the sums the metrics are made of (tracking error
#: ``x - x_d`` of the true position, voltage rate ``(v_k - v_{k-1}) / Ts``, ticks whose
#: command the amplifier clipped).
WINDOW_METRICS = Layout("window_metrics", ["sum_e2", "max_abs_e", "count", "sum_dv2",
                                           "n_sat"])

(_TS, _NSUB, _DELAY, _ORACLE, _EXACT, _DEC) = LOOP_PARAMS.indices(
    "Ts", "n_sub", "delay", "oracle_on", "exact", "decimate"
)
(_VPREV, _VPEND, _STUCK, _FTICK, _FEXT) = LOOP_STATE.indices(
    "v_prev", "v_pending", "stuck", "f_tick", "f_ext"
)
(_CH_X, _CH_XD, _CH_Y, _CH_U, _CH_V, _CH_FA, _CH_FE) = CHANNELS.indices(
    "x", "xdot", "y", "u", "v", "actuator_force", "external_force"
)
_N_CHANNELS = CHANNELS.size
(_M_E2, _M_MAX, _M_N, _M_DV2, _M_SAT) = WINDOW_METRICS.indices(
    "sum_e2", "max_abs_e", "count", "sum_dv2", "n_sat"
)
_STUCK_CODE = FAULT_CODES["stuck"]
(_O_X, _O_XD, _O_F) = PIEZO_ORACLE.indices(
    "x", "xdot", "f_ext"
)


class PiezoBench(NamedTuple):
    """What does not change during a run (all float64 arrays).

    Attributes
    ----------
    lp : (LOOP_PARAMS.size,)
        Loop settings.
    pp, bwp, tq : arrays
        Plant (``PiezoActuator.params_array()``), Bouc–Wen truth (``bw_array()``) and
        the packed PI truth (``truth_packed()``, empty for Bouc–Wen).
    ftab : (n_terms, 8)
        Force table.
    sensor_p, dac_p : (3,)
        ``[lo, hi, lsb]`` of the ADC and of the DAC/amplifier.
    M, e : arrays
        Exact period matrices (:func:`~piezodob.plants.piezo_exact.period_matrices`);
        ``(0, 0)`` and ``(0,)`` for the RK4 path.
    ce : (n_creep, 2 n_sub + 1)
        Creep decay factors at the RK4 stage offsets (``(n_creep, 0)`` for the exact
        path).
    """

    lp: np.ndarray
    pp: np.ndarray
    bwp: np.ndarray
    tq: np.ndarray
    ftab: np.ndarray
    sensor_p: np.ndarray
    dac_p: np.ndarray
    M: np.ndarray
    e: np.ndarray
    ce: np.ndarray


class PiezoSchedule(NamedTuple):
    """Per-tick inputs: noise ``(N,)`` [m], fault codes ``(N,)`` int64 and values
    ``(N,)`` (:func:`~piezodob.sim.faults.fault_schedule`), reference ``(N, 3, 1)``."""

    noise: np.ndarray
    fcode: np.ndarray
    fvalue: np.ndarray
    ref: np.ndarray


class PiezoRun(NamedTuple):
    """Everything a run updates.

    Attributes
    ----------
    s : (4 + n_creep,)
        Plant state (:mod:`piezodob.plants.piezo` layout).
    hv : array
        True hysteresis memory (``PiezoActuator.truth_state``).
    ls : (LOOP_STATE.size,)
        Loop state.
    y : (PIEZO_SAMPLE.size,)
        The sample delivered to the controller, ``[value, valid, applied]``
        (:data:`~piezodob.control.base.PIEZO_SAMPLE`).
    oracle : (3,)
        ``[x, x', f_ext]`` at ``t_k`` for controllers that declare ``uses_oracle``
        (NaN otherwise).
    u : (1,)
        The controller's command.
    sig : (n_signals,)
        The controller's signals this tick.
    xs : (2 n_sub + 1,)
        Scratch: static positions at the RK4 stage offsets.
    rec : (n_rows, n_kept)
        Recorded channels, one row per ``decimate`` ticks (``(0, 0)``: none).
    chan : (CHANNELS.size + n_signals,) int64
        Column of ``rec`` of each channel, -1 when not kept.
    win : (W, 2) int64
        Metric windows ``[k0, k1)`` in ticks.
    met : (W, WINDOW_METRICS.size)
        Metric sums per window.
    """

    s: np.ndarray
    hv: np.ndarray
    ls: np.ndarray
    y: np.ndarray
    oracle: np.ndarray
    u: np.ndarray
    sig: np.ndarray
    xs: np.ndarray
    rec: np.ndarray
    chan: np.ndarray
    win: np.ndarray
    met: np.ndarray


def initial_sample(v0: float) -> np.ndarray:
    """The sample array of a run before its first tick (:data:`PIEZO_SAMPLE`): no value
    yet, and the DAC at ``v0``."""
    return PIEZO_SAMPLE.pack(value=0.0, valid=0.0, applied=v0)


def force_is_time_only(ftab: np.ndarray) -> bool:
    """Whether the force table depends on time only (no contact row), so that the
    exact discretisation applies."""
    return FORCE_CONTACT not in ftab[:, 0].tolist()


@part(error_model="numpy", _nrt=False)
def tick_sense(k, lp, pp, ftab, sensor_p, noise, fcode, fvalue, s, ls, y, oracle):
    """``t_k``: check the state, deliver the sample ``y`` and set the oracle;
    ``False`` if the state is not finite (the run stops).

    The arguments are the fields of the bundles (:class:`PiezoBench`,
    :class:`PiezoSchedule`, :class:`PiezoRun`) of the same names, unpacked once per
    run by the caller: reading a field of a numba tuple in the hot loop costs a
    reference count each time.  Both tick functions are parts
    (:mod:`piezodob._jit`), inlined into the compiled loop by LLVM (a call would pass
    some 240 words of array structs per tick); the loop, like every hot kernel, is
    compiled without reference counting (``_nrt=False``), so the inlined arguments cost
    nothing.  The Python driver :func:`run_python` calls their cached entry points.
    """
    x1 = s[PS_X1]
    if not (math.isfinite(x1) and math.isfinite(s[PS_V1])):
        return False
    t = k * lp[_TS]
    code = fcode[k]
    if code == _STUCK_CODE and (k == 0 or fcode[k - 1] != _STUCK_CODE):
        ls[_STUCK] = y[Y_VALUE]
    apply_fault(code, fvalue[k], x1 + noise[k], y, ls[_STUCK], sensor_p)
    f = force_eval(ftab, t, x1, s[PS_V1])
    ls[_FTICK] = f
    if pp[PZ_HAS2] > 0.0:
        f += mode2_force(pp[PZ_K2], pp[PZ_C2], x1, s[PS_V1], s[PS_X2], s[PS_V2])
    ls[_FEXT] = f
    if lp[_ORACLE] > 0.0:
        oracle[_O_X] = x1
        oracle[_O_XD] = s[PS_V1]
        oracle[_O_F] = f
    return True


@part(error_model="numpy", _nrt=False)
def tick_apply(k, lp, pp, bwp, tq, ftab, dac_p, M, e, ce, ref, s, hv, ls, y, u_out, sig,
               xs, rec, chan, win, met):
    """After the controller: DAC, amplifier and delay, the truth's jump at ``t_k^+``,
    one period of the plant, recording and metrics; ``False`` if the command is not
    finite (the run stops).  Arguments as in :func:`tick_sense`."""
    u = u_out[0]
    if not math.isfinite(u):
        return False
    Ts = lp[_TS]
    t = k * Ts
    v_cmd = quantize(u, dac_p)
    y[Y_APPLIED] = v_cmd  # told to the controller with the next sample
    if lp[_DELAY] > 0.0:
        v_app = ls[_VPEND]
        ls[_VPEND] = v_cmd
    else:
        v_app = v_cmd
    v_prev = ls[_VPREV]
    x1 = s[PS_X1]
    xd1 = s[PS_V1]
    # --- t_k^+: the held voltage jumps; the hysteresis follows it exactly
    x_h = truth_advance(hv, v_prev, v_app, bwp, tq)
    # --- (t_k, t_{k+1}): the plant over the period with the voltage held
    if lp[_EXACT] > 0.0:
        f_act = pp[PZ_K] * static_position_at(x_h, s, pp)
        fb = force_eval(ftab, t + 0.5 * Ts, x1, xd1)
        fc = force_eval(ftab, (k + 1) * Ts, x1, xd1)
        f0, f1, f2 = force_quadratic(ls[_FTICK], fb, fc, Ts)
        advance_exact(M, e, s, x_h, f0, f1, f2)
    else:
        n_sub = int(lp[_NSUB])
        static_positions(x_h, s, pp, ce, xs)
        f_act = pp[PZ_K] * xs[0]
        rk4_period(t, Ts / n_sub, n_sub, s, xs, pp, ftab)
        creep_advance(x_h, s, ce)
    ls[_VPREV] = v_app
    # --- record (every `decimate` ticks) and the metric sums
    dec = int(lp[_DEC])
    if dec == 1 or (dec > 1 and k % dec == 0):
        row = k if dec == 1 else k // dec
        ch = chan
        if ch[_CH_X] >= 0:
            rec[row, ch[_CH_X]] = x1
        if ch[_CH_XD] >= 0:
            rec[row, ch[_CH_XD]] = xd1
        if ch[_CH_Y] >= 0:
            rec[row, ch[_CH_Y]] = y[Y_VALUE]
        if ch[_CH_U] >= 0:
            rec[row, ch[_CH_U]] = u
        if ch[_CH_V] >= 0:
            rec[row, ch[_CH_V]] = v_app
        if ch[_CH_FA] >= 0:
            rec[row, ch[_CH_FA]] = f_act
        if ch[_CH_FE] >= 0:
            rec[row, ch[_CH_FE]] = ls[_FEXT]
        n0 = _N_CHANNELS
        for j in range(sig.shape[0]):
            c = ch[n0 + j]
            if c >= 0:
                rec[row, c] = sig[j]
    err = x1 - ref[k, 0, 0]
    dv = (v_app - v_prev) / Ts
    sat = 1.0 if (u < dac_p[Q_LO] or u > dac_p[Q_HI]) else 0.0
    for w in range(win.shape[0]):
        if win[w, 0] <= k < win[w, 1]:
            met[w, _M_E2] += err * err
            ae = abs(err)
            if ae > met[w, _M_MAX]:
                met[w, _M_MAX] = ae
            met[w, _M_N] += 1.0
            met[w, _M_DV2] += dv * dv
            met[w, _M_SAT] += sat
    return True


def _make_loop(kind: int):
    """The compiled loop of controller ``kind`` (a literal in the loop, so
    ``controller_step`` resolves to that controller's step alone: each loop compiles
    only its own controller)."""

    def loop(n_ticks, b, sc, r, cp, cs):
        lp, pp, bwp, tq, ftab, sensor_p, dac_p, M, e, ce = b
        noise, fcode, fvalue, ref = sc
        s, hv, ls, y, oracle, u, sig, xs, rec, chan, win, met = r
        for k in range(n_ticks):
            if not tick_sense(k, lp, pp, ftab, sensor_p, noise, fcode, fvalue, s, ls, y,
                              oracle):
                return k
            controller_step(kind, cp, cs, k, y, ref[k], oracle, u, sig)
            if not tick_apply(k, lp, pp, bwp, tq, ftab, dac_p, M, e, ce, ref, s, hv, ls, y,
                              u, sig, xs, rec, chan, win, met):
                return k
        return n_ticks

    compile_ = numba.njit(cache=True, nogil=True, error_model="numpy", _nrt=False)
    return compile_(own_index(loop, f"kind{kind}"))


#: The numba loop of each built-in controller kind (compiled on first use, cached): the
#: reference the C loop (:func:`piezo_loop`) is tested against bit for bit
#: (tests/_c/test_piezo.py), until numba leaves.
piezo_loops = {kind: _make_loop(kind) for kind in sorted(COMPILED_KINDS)}


# cached entry points of the tick functions (the numba reference of the C tick in
# tests/_c/test_piezo.py, until numba leaves)
_tick_sense_py = entry(tick_sense)
_tick_apply_py = entry(tick_apply)


def piezo_loop(kind: int, n_ticks: int, b: PiezoBench, sc: PiezoSchedule, r: PiezoRun,
               cp: np.ndarray, cs: np.ndarray) -> int:
    """Run ``n_ticks`` ticks with the built-in controller ``kind``; return the ticks
    completed (fewer if the state or the command became non-finite).

    The loop is the C one (:mod:`piezodob._c._piezo`, ``pzd_piezo_tick.h``): every
    array's size is checked first (a mismatch raises ``ValueError`` or ``TypeError``),
    then the ticks run with the GIL released."""
    return _cpiezo.piezo_loop(kind, n_ticks, b, sc, r, cp, cs)


def run_python(n_ticks: int, b: PiezoBench, sc: PiezoSchedule, r: PiezoRun,
               step: Callable[..., None], cs: np.ndarray) -> int:
    """The same loop for any controller with a Python ``step`` (``Controller``
    protocol): the tick functions are the C ones of :func:`piezo_loop`.
    ``step`` is what :func:`piezodob.sim.controllers.run_arrays` gives (a built-in's
    unchecked kernel call: the arrays are the loop's own)."""
    ticker = _cpiezo.Ticker(b, sc, r, n_ticks)
    sense, apply = ticker.sense, ticker.apply
    ref, y, oracle, u, sig = sc.ref, r.y, r.oracle, r.u, r.sig
    try:
        for k in range(n_ticks):
            if not sense(k):
                return k
            step(cs, k, y, ref[k], oracle, u, sig)
            if not apply(k):
                return k
    finally:
        ticker.close()
    return n_ticks
