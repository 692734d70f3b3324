"""The control-affine family of the sampled-data loop (general plants, eq. 3).

Semantics in :mod:`piezodob.sim.loop`.  A tick is two C functions around the
controller (``include/pzd_affine.h``, :mod:`piezodob._c._affine`): ``tick_sense``
(divergence check, sampling of every coordinate, the oracle) and ``tick_apply`` (DAC
and delay, recording, ``n_sub`` RK4 steps of a built-in plant kernel).  The C loop
(:func:`affine_loop`, specialised per controller kind) and
:func:`run_controller_python` (a Python controller on a built-in plant) call the same
two; a plant whose ``f``, ``b`` are Python code runs in :func:`run_python`, a Python
loop around ``tick_sense`` and ``tick_command`` (``tick_apply`` without the plant) and
the plant's RK4 in Python.

The arrays a built-in plant's run needs travel in three bundles, as in the piezo
family (:mod:`piezodob.sim.piezo`): :class:`AffineBench` (what does not change during
the run; its scalar settings declared by :data:`LOOP_PARAMS`), :class:`AffineSchedule`
(per-tick inputs) and :class:`AffineRun` (everything the run updates).

The disturbance ``d(t)`` is a Python callable: :func:`disturbance` evaluates it before
the run at every time the loop needs (:func:`disturbance_times`) and every path uses
those values.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from piezodob._c import _affine as _c_affine
from piezodob.errors import ParameterError
from piezodob.layout import Layout
from piezodob.plants.general import (
    AFFINE_KIND_PYTHON,
    AFFINE_KIND_TWO_LINK,
    AFFINE_KIND_XY_STAGE,
    ControlAffinePlant,
)

__all__ = ["AFFINE_KIND_PYTHON", "LOOP_PARAMS", "AffineBench", "AffineRun", "AffineSchedule",
           "affine_loop", "affine_run", "disturbance", "disturbance_times",
           "run_controller_python", "run_python"]

#: Scalar settings of a built-in plant's run: the period, the RK4 sub-steps, the
#: computation delay and the oracle (1 or 0), and the plant's kernel
#: (``AFFINE_KIND_TWO_LINK`` or ``AFFINE_KIND_XY_STAGE``).
LOOP_PARAMS = Layout("affine_loop_params", ["Ts", "n_sub", "delay", "oracle_on",
                                            "plant_kind"])
_PLANT = LOOP_PARAMS.index("plant_kind")


class AffineBench(NamedTuple):
    """What does not change during a run (all float64 arrays).

    Attributes
    ----------
    lp : (LOOP_PARAMS.size,)
        Loop settings.
    pp : array
        The plant's parameters (``plant.params``).
    sensor_p, dac_p : (3,)
        :data:`~piezodob.sim.components.QUANTIZER` blocks of the ADC and of the DAC.
    """

    lp: np.ndarray
    pp: np.ndarray
    sensor_p: np.ndarray
    dac_p: np.ndarray


class AffineSchedule(NamedTuple):
    """Per-tick inputs.

    Attributes
    ----------
    noise : (N, m)
        Sensor noise.
    dist : (N or 1, n_sub, 3, m)
        The disturbance at the stage times (:func:`disturbance`).
    ref : (N, 3, m)
        Reference and its derivatives.
    """

    noise: np.ndarray
    dist: np.ndarray
    ref: np.ndarray


class AffineRun(NamedTuple):
    """Everything a run updates (:func:`affine_run` makes one).

    Attributes
    ----------
    s : (2 m,)
        State ``[X, X']``; ends as the state at the last completed tick's end.
    y, u : (m,)
        The sample and the controller's command.
    oracle : (3 m,)
        ``[state, d(t_k)]`` for controllers that declare ``uses_oracle`` (NaN otherwise).
    v_app, v_pending : (m,)
        The applied input and the one waiting out the computation delay.
    rec_x, rec_xdot, rec_y, rec_u, rec_v, rec_f : (N, m)
        Records per tick: ``X``, ``X'``, ``y``, ``u``, the applied input and the
        disturbance ``d(t_k)``.
    rec_sig : (N, n_signals)
        The controller's signals.
    f_scratch, b_scratch : (m,), (m, m)
        Scratch for the plant's ``f`` and ``b``.
    stages, stage_state : (4, 2 m), (2 m,)
        Scratch for the RK4 stages and the stage state.
    """

    s: np.ndarray
    y: np.ndarray
    u: np.ndarray
    oracle: np.ndarray
    v_app: np.ndarray
    v_pending: np.ndarray
    rec_x: np.ndarray
    rec_xdot: np.ndarray
    rec_y: np.ndarray
    rec_u: np.ndarray
    rec_v: np.ndarray
    rec_f: np.ndarray
    rec_sig: np.ndarray
    f_scratch: np.ndarray
    b_scratch: np.ndarray
    stages: np.ndarray
    stage_state: np.ndarray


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


def disturbance(plant: ControlAffinePlant, force: Callable[[float], np.ndarray] | None,
                n_ticks: int, Ts: float, n_sub: int) -> np.ndarray:
    """``d`` at every time the loop needs (:func:`disturbance_times`, called in loop
    order, with Python floats): shape ``(N, n_sub, 3, m)``; a scalar value is applied to
    every coordinate.  No disturbance: one zero row ``(1, n_sub, 3, m)``, which every
    path uses for every period."""
    m = plant.n_coords
    if force is None:
        return np.zeros((1, n_sub, 3, m))
    times = disturbance_times(n_ticks, Ts, n_sub)
    flat = times.ravel().tolist()
    out = np.empty((len(flat), m))
    chunk = 1 << 16
    for lo in range(0, len(flat), chunk):
        vals = [force(tt) for tt in flat[lo : lo + chunk]]
        try:
            a = np.asarray(vals, dtype=np.float64)
        except (TypeError, ValueError):
            a = None
        if a is None or a.shape[1:] not in ((), (m,)):  # mixed or bad shapes: check each
            a = np.array([plant.vector("d", v) for v in vals])
        out[lo : lo + len(vals)] = a if a.ndim == 2 else a[:, None]
    return out.reshape(*times.shape, m)


def affine_run(s: np.ndarray, v_init: np.ndarray, n_ticks: int,
               n_signals: int) -> AffineRun:
    """A new :class:`AffineRun`.

    Parameters
    ----------
    s : numpy.ndarray
        Initial state ``[X, X']`` (``(2 m,)``), updated in place by the run.
    v_init : numpy.ndarray
        Input ``(m,)`` applied before ``t = 0``.
    n_ticks, n_signals : int
        Rows of the records, columns of the signal record.

    Returns
    -------
    AffineRun
    """
    m = v_init.shape[0]
    n = 2 * m
    def rec() -> np.ndarray:
        return np.zeros((n_ticks, m))

    return AffineRun(s, np.empty(m), np.zeros(m), np.full(n + m, np.nan), np.empty(m),
                     v_init.copy(), rec(), rec(), rec(), rec(), rec(), rec(),
                     np.zeros((n_ticks, n_signals)), np.empty(m), np.empty((m, m)),
                     np.empty((4, n)), np.empty(n))


def _check_kind(plant_kind: int) -> None:
    if plant_kind not in (AFFINE_KIND_TWO_LINK, AFFINE_KIND_XY_STAGE):
        raise ParameterError(f"affine loop: unknown plant kind code {plant_kind}")


def affine_loop(kind: int, n_ticks: int, b: AffineBench, sc: AffineSchedule, r: AffineRun,
                cp: np.ndarray, cs: np.ndarray) -> int:
    """Run ``n_ticks`` ticks of a built-in plant with the built-in controller ``kind``.

    The loop is the C engine's (:mod:`piezodob._c._affine`, ``pzd_affine_loop``; it
    checks every array and the controller's vectors first and runs with the GIL
    released): the same C tick functions as :func:`run_controller_python` around the
    C step of the controller, so both paths give the same results bit for bit.

    Parameters
    ----------
    kind : int
        The controller's compiled kind.
    n_ticks : int
        Ticks to run.
    b, sc, r : AffineBench, AffineSchedule, AffineRun
        The run's bundles (``r`` is updated).
    cp, cs : numpy.ndarray
        The controller's parameters and state (``cs`` is updated).

    Returns
    -------
    int
        The ticks completed (fewer if the state or the command became non-finite).

    Raises
    ------
    ParameterError
        For an unknown plant kind in ``b.lp``.
    """
    _check_kind(int(b.lp[_PLANT]))
    return _c_affine.loop(kind, n_ticks, b, sc, r, cp, cs)


def run_controller_python(n_ticks: int, b: AffineBench, sc: AffineSchedule, r: AffineRun,
                          step: Callable[..., None], cs: np.ndarray) -> int:
    """:func:`affine_loop` for a controller with a Python ``step`` (the C tick
    functions of :mod:`piezodob._c._affine` around it, as ``Ticks(b, sc, r)``: the
    arrays checked once, then ``sense(k)`` and ``apply(k)``, ``tick_sense`` and
    ``tick_apply``, each tick).

    Parameters
    ----------
    n_ticks : int
        Ticks to run.
    b, sc, r : AffineBench, AffineSchedule, AffineRun
        The run's bundles (``r`` is updated).
    step : callable
        The controller's step, called once per tick (what
        :func:`piezodob.sim.controllers.run_arrays` gives).
    cs : numpy.ndarray
        The controller's state (updated).

    Returns
    -------
    int
        The ticks completed.
    """
    _check_kind(int(b.lp[_PLANT]))
    ref = sc.ref
    y, u, oracle, o_sig = r.y, r.u, r.oracle, r.rec_sig
    ticks = _c_affine.Ticks(b, sc, r)  # the arrays checked once, held for the run
    sense, apply = ticks.sense, ticks.apply
    for k in range(n_ticks):
        if not sense(k):
            return k
        step(cs, k, y, ref[k], oracle, u, o_sig[k])
        if not apply(k):
            return k
    return n_ticks


def _rk4(plant: ControlAffinePlant, t: float, s: np.ndarray, h: float, u: np.ndarray,
         d: np.ndarray) -> np.ndarray:
    """One classical RK4 step of a Python plant; ``d`` the disturbance at
    ``t + (0, h/2, h)``."""
    k1 = plant.rhs(t, s, u, d[0])
    k2 = plant.rhs(t + 0.5 * h, s + 0.5 * h * k1, u, d[1])
    k3 = plant.rhs(t + 0.5 * h, s + 0.5 * h * k2, u, d[1])
    k4 = plant.rhs(t + h, s + h * k3, u, d[2])
    return s + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def run_python(plant: ControlAffinePlant, controller: object, step: Callable[..., None],
               cstate: np.ndarray,
               n_ticks: int, Ts: float, n_sub: int, sp: np.ndarray, dp: np.ndarray,
               noise: np.ndarray, dist: np.ndarray, ref: np.ndarray, delay: bool,
               v_init: np.ndarray, s: np.ndarray, o: dict[str, np.ndarray],
               sig: np.ndarray) -> tuple[int, np.ndarray]:
    """The loop for a plant of any order whose ``f``, ``b`` are Python code; returns the
    ticks completed and the final state (``step``: the controller's, as
    :func:`piezodob.sim.controllers.run_arrays` gives it).

    Each tick calls the C tick functions of the built-in plants' loop around the
    Python parts: ``tick_sense`` (divergence check, sampling, oracle), the controller's
    ``step``, ``tick_command`` (divergence check of the command, DAC and delay,
    records: ``tick_apply`` without the plant), then ``n_sub`` RK4 steps of
    ``plant.rhs`` in Python (:func:`_rk4`)."""
    m, order = plant.n_coords, plant.order
    n = order * m
    lp = LOOP_PARAMS.pack(Ts=Ts, n_sub=n_sub, delay=1.0 if delay else 0.0,
                          oracle_on=1.0 if controller.uses_oracle else 0.0,  # type: ignore[attr-defined]
                          plant_kind=AFFINE_KIND_PYTHON)
    state = np.array(s, dtype=np.float64)  # the state the C tick functions read
    r = AffineRun(state, np.empty(m), np.zeros(m), np.full(n + m, np.nan), np.empty(m),
                  np.array(v_init, dtype=np.float64), o["x"], o["xdot"], o["y"], o["u"],
                  o["v"], o["f"], sig, np.empty(m), np.empty((m, m)), np.empty((4, n)),
                  np.empty(n))
    ticks = _c_affine.Ticks(AffineBench(lp, np.zeros(0), sp, dp),
                            AffineSchedule(noise, dist, ref), r, plant=False)
    sense, command = ticks.sense, ticks.command
    y, u, oracle, v_app = r.y, r.u, r.oracle, r.v_app
    dt = Ts / n_sub
    for k in range(n_ticks):
        tk = k * Ts
        if not sense(k):
            return k, state
        step(cstate, k, y, ref[k], oracle, u, sig[k])
        if not command(k):
            return k, state
        d_row = dist[min(k, dist.shape[0] - 1)]
        x = state
        for j in range(n_sub):
            x = _rk4(plant, tk + j * dt, x, dt, v_app, d_row[j])
        state[:] = x
    return n_ticks, state
