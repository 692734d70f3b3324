"""The piezo family of the sampled-data loop: each tick written once.

One tick (semantics in :mod:`piezodob.sim.loop`) is two C functions around the
controller:

``pzd_tick_sense``
    divergence check, sampling (noise, faults, ADC) and the external force at ``t_k``;
the controller
    a built-in kernel (compiled loops) or any Python ``Controller.step``;
``pzd_tick_apply``
    DAC, amplifier and delay, the true hysteresis's jump, one period of the mechanics
    and creep, then recording and the in-kernel metrics.

The compiled loop (:func:`piezo_loop`) and the Python driver (:func:`run_python`, for
controllers without a kernel) call the same two tick functions, written once in C
(``src/piezodob/_c/include/pzd_piezo_tick.h``, module :mod:`piezodob._c._piezo`), so
they cannot drift apart.  Between ticks the mechanics and the creep are advanced exactly
(:mod:`piezodob.plants.piezo_exact`: the held voltage makes them linear with known
input; the external force is held as the quadratic through its values at ``t_k``,
``t_k + Ts/2`` and ``t_{k+1}``) when the force depends on time only, and by ``n_sub``
RK4 steps otherwise (a contact force, which depends on the position), or when asked
(``integrator="rk4"``).

The arrays a tick needs travel in three bundles (namedtuples of arrays, which the C
module takes apart once per call and checks): :class:`PiezoBench` (what does not change
during a run), :class:`PiezoSchedule` (per-tick inputs: noise, faults, reference) and
:class:`PiezoRun` (everything the run updates).  Their scalar blocks are declared
with :class:`~piezodob.layout.Layout`: :data:`LOOP_PARAMS`, :data:`LOOP_STATE`,
:data:`CHANNELS` (the recorded plant channels; the controller's signals follow them)
and :data:`WINDOW_METRICS`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from piezodob._c import _piezo as _cpiezo
from piezodob.control.base import PIEZO_SAMPLE
from piezodob.layout import Layout
from piezodob.plants.forces import FORCE_CONTACT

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
    "run_python",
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
#: ``x - x_d`` of the true position at the sensed point, voltage rate
#: ``(v_k - v_{k-1}) / Ts``, ticks whose command the amplifier clipped).
WINDOW_METRICS = Layout("window_metrics", ["sum_e2", "max_abs_e", "count", "sum_dv2",
                                           "n_sat"])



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
