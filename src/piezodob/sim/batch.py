"""Batch runs: K closed loops of the piezo bench in one call, metrics only.

:func:`simulate_batch` runs ``K`` loops that differ in the controller (gains: any
built-in controller of one kind and one parameter layout), the true plant (``m``, ``c``,
``k``, hysteresis, creep, second mode, all of one structure), the sensor (noise, ADC),
the computation delay and the noise seed, over one reference, force and fault
schedule.  Every run is the same tick functions as :func:`~piezodob.sim.simulate`
(:mod:`piezodob.sim.piezo`), so run ``i`` of a batch gives exactly the metrics of
``simulate(plants[i], controllers[i], ..., seed=seeds[i])`` (tested).  No traces are
stored: each run accumulates the in-kernel window metrics
(:data:`~piezodob.sim.piezo.WINDOW_METRICS`), so the memory is ``O(K)`` besides the
sensor noise of the runs in flight (``8 N`` bytes a run, drawn at the run's start
from ``numpy.random.default_rng(seed)`` exactly as ``simulate`` draws it).  The runs
are spread over threads (``threads``, default one per core): the compiled loops and
numpy's noise draw release the GIL.

Metrics per run and window (:class:`BatchResult`): RMS and maximum tracking error of
the true position, RMS voltage rate ``(v_k - v_{k-1}) / Ts`` (chattering), the number
of ticks whose command the amplifier clipped, and whether the run diverged.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from piezodob._resources import check_memory
from piezodob._validation import check_int, check_positive
from piezodob.control.base import PIEZO_ORACLE, Controller, check_controller
from piezodob.errors import DataError, ParameterError, PiezodobTypeError, TimebaseError
from piezodob.plants.forces import Force, NoForce
from piezodob.plants.piezo import PiezoActuator
from piezodob.sim import piezo as _piezo
from piezodob.sim.components import DAC, Sensor
from piezodob.sim.controllers import plan_controller, run_arrays
from piezodob.sim.faults import SensorFault, fault_schedule
from piezodob.sim.loop import (
    MAX_TICKS,
    PIEZO_REFERENCE_LIMITS,
    Integrator,
    check_delay,
    check_period,
    noise_of,
    piezo_bench,
    reference_array,
    tick_windows,
)
from piezodob.sim.reference import Reference

__all__ = ["BatchResult", "simulate_batch", "window_summary"]

_E2 = _piezo.WINDOW_METRICS.index("sum_e2")
_MAX = _piezo.WINDOW_METRICS.index("max_abs_e")
_N = _piezo.WINDOW_METRICS.index("count")
_DV2 = _piezo.WINDOW_METRICS.index("sum_dv2")
_SAT = _piezo.WINDOW_METRICS.index("n_sat")


@dataclass(frozen=True)
class BatchResult:
    """Metrics of a batch run; arrays of shape ``(K, W)`` (runs, windows) unless noted.

    Attributes
    ----------
    rms_error : ndarray
        RMS of ``x - x_d`` over the window [m] (NaN for an empty window).
    max_error : ndarray
        Maximum ``|x - x_d|`` [m].
    rms_voltage_rate : ndarray
        RMS of ``(v_k - v_{k-1}) / Ts`` [V/s].
    saturated_ticks : ndarray of int
        Ticks whose command was outside the amplifier range.
    ticks : ndarray of int
        Ticks that fell in the window (fewer than its length for a diverged run).
    diverged : ndarray of bool, shape (K,)
        The state or the command became non-finite (metrics up to that tick).
    completed : ndarray of int, shape (K,)
        Ticks completed.
    raw : ndarray, shape (K, W, WINDOW_METRICS.size)
        The in-kernel sums.
    """

    rms_error: np.ndarray
    max_error: np.ndarray
    rms_voltage_rate: np.ndarray
    saturated_ticks: np.ndarray
    ticks: np.ndarray
    diverged: np.ndarray
    completed: np.ndarray
    raw: np.ndarray


def window_summary(met: np.ndarray) -> dict[str, np.ndarray]:
    """RMS / max error, RMS voltage rate, saturated and counted ticks from window sums
    (:data:`~piezodob.sim.piezo.WINDOW_METRICS` along the last axis)."""
    n = met[..., _N]
    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.where(n > 0, np.sqrt(met[..., _E2] / n), np.nan)
        dv = np.where(n > 0, np.sqrt(met[..., _DV2] / n), np.nan)
    return {"rms_error": rms, "max_error": np.where(n > 0, met[..., _MAX], np.nan),
            "rms_voltage_rate": dv, "saturated_ticks": met[..., _SAT].astype(np.int64),
            "ticks": n.astype(np.int64)}


_WHAT = {"lp": "loop settings", "pp": "plant parameter", "bwp": "Bouc–Wen parameter",
         "tq": "PI truth", "sensor_p": "sensor", "dac_p": "DAC", "M": "exact period matrix",
         "e": "creep decay", "ce": "creep decay table"}


def _per_run(name: str, value: object, K: int) -> list:
    if isinstance(value, Sequence) and not isinstance(value, str):
        if len(value) != K:
            raise ParameterError(f"{name} has {len(value)} entries; there are {K} runs")
        return list(value)
    return [value] * K


def _stack(name: str, arrays: list[np.ndarray]) -> np.ndarray:
    shapes = {a.shape for a in arrays}
    if len(shapes) != 1:
        raise ParameterError(
            f"every run of a batch needs the same {name} layout; got shapes "
            f"{sorted(shapes)} (same plant structure: creep modes, second mode, truth "
            "model; same controller kind and model size)")
    return np.ascontiguousarray(np.stack(arrays))


_LINE = 64  # bytes of a cache line


def _apart(a: np.ndarray) -> np.ndarray:
    """``a`` (one row per run) copied so that no two rows share a cache line.

    The runs' states are written on every tick by different threads: rows packed next
    to each other would share cache lines, and the threads would slow each other down
    (false sharing).  Each row starts a whole number of cache lines after the previous
    one, with at least one line between them; the result is a strided view.
    """
    K = a.shape[0]
    row = a[0].nbytes
    stride = (row // _LINE + 2) * _LINE
    buf = np.zeros(K * stride + _LINE, dtype=np.uint8)
    start = (-buf.ctypes.data) % _LINE
    out = np.ndarray(a.shape, dtype=a.dtype, buffer=buf, offset=start,
                     strides=(stride, *a.strides[1:]))
    out[...] = a
    return out


def simulate_batch(
    plants: PiezoActuator | Sequence[PiezoActuator],
    controllers: Sequence[Controller],
    reference: Reference,
    duration: float,
    *,
    seeds: Sequence[int] | int = 0,
    Ts: float = 1e-3,
    n_sub: int = 10,
    sensors: Sensor | Sequence[Sensor] | None = None,
    dac: DAC | None = None,
    force: Force | None = None,
    delays: bool | Sequence[bool] = False,
    faults: Sequence[SensorFault] = (),
    v0: float = 0.0,
    integrator: Integrator = "auto",
    metric_windows: Sequence[tuple[float, float]] | None = None,
    threads: int | None = None,
) -> BatchResult:
    """Run ``K = len(controllers)`` closed loops in parallel; metrics only.

    Parameters
    ----------
    plants : PiezoActuator or sequence of them
        One per run (or one for all); every plant of one structure.
    controllers : sequence of Controller
        Built-in controllers of one kind with parameter and state vectors of one size.
    reference, duration, Ts, n_sub, dac, force, faults, v0, integrator
        As in :func:`~piezodob.sim.simulate`, shared by the runs.
    seeds : int or sequence of int
        Noise seed per run (an int: the same for all).
    sensors : Sensor or sequence of Sensor, optional
        Per run or shared; default ``Sensor()``.
    delays : bool or sequence of bool
        One-sample computation delay (``True``/``False`` or ``1``/``0``), per run or
        shared.
    metric_windows : sequence of (t0, t1), optional
        Windows of the metrics [s]; default the whole run.
    threads : int, optional
        Threads to run on (default ``os.cpu_count()``).

    Returns
    -------
    BatchResult

    Raises
    ------
    ParameterError
        Empty batch, mismatched lengths or layouts, a controller without a compiled
        kernel, bad sampling settings.
    """
    ctrls = list(controllers)
    K = len(ctrls)
    if K == 0:
        raise ParameterError("simulate_batch needs at least one controller")
    Ts = check_period("Ts", Ts)
    plans = []
    for i, c in enumerate(ctrls):
        try:
            check_controller(c, Ts, with_state=False)
            plan = plan_controller(c)
        except (TimebaseError, DataError, PiezodobTypeError) as exc:
            raise type(exc)(f"controllers[{i}]: {exc}") from None
        if not plan.compiled:
            raise PiezodobTypeError(
                f"controllers[{i}] ({type(c).__name__}) has no compiled kernel; batch runs "
                "need built-in controllers")
        plans.append(plan)
    kind = ctrls[0].kind
    if any(c.kind != kind for c in ctrls):
        raise ParameterError("every controller of a batch must be of one kind, got kinds "
                             f"{sorted({c.kind for c in ctrls})}")
    n_sub = check_int("n_sub", n_sub, minimum=1)
    duration = check_positive("duration", duration)
    if not duration / Ts <= MAX_TICKS:
        raise ParameterError(f"duration / Ts = {duration / Ts:.3g} ticks is too many "
                             f"(at most {MAX_TICKS:.0e})")
    N = round(duration / Ts)
    if N < 1:
        raise ParameterError(f"duration must be at least one period Ts={Ts}, got {duration}")
    n_threads = (os.cpu_count() or 1) if threads is None else check_int(
        "threads", threads, minimum=1, maximum=1024)
    plist = _per_run("plants", plants if isinstance(plants, PiezoActuator) else list(plants), K)
    for i, p in enumerate(plist):
        if not isinstance(p, PiezoActuator):
            raise PiezodobTypeError(f"plants[{i}] must be a PiezoActuator, got "
                                    f"{type(p).__name__}")
    seed_list = [check_int(f"seeds[{i}]", s, minimum=0)
                 for i, s in enumerate(_per_run("seeds", seeds, K))]
    sensor_list = [Sensor() if s is None else s for s in _per_run("sensors", sensors, K)]
    delay_list = [check_delay(f"delays[{i}]", d)
                  for i, d in enumerate(_per_run("delays", delays, K))]
    dac = DAC() if dac is None else dac
    force = NoForce() if force is None else force
    uses_oracle = bool(ctrls[0].uses_oracle)
    first = piezo_bench(plist[0], sensor_list[0], dac, force, Ts, n_sub, delay_list[0],
                        uses_oracle, integrator, 0)[0]
    # before any large allocation: shared the time, reference and fault schedule; per
    # thread in flight the run's noise; per run its bench (listed, stacked, sliced), its
    # state rows apart (_apart: two cache lines of padding each) and its window sums
    n_win = 1 if metric_windows is None else len(metric_windows)
    per_run = (3.0 * sum(a.nbytes for a in first[:4] + first[5:]) + 16 * 3 * _LINE
               + 16.0 * n_win * _piezo.WINDOW_METRICS.size)
    check_memory(K * per_run + N * 8.0 * (1 + 3 + 2 + 2 * min(n_threads, K)),
                 f"simulate_batch: {K} runs of {N} ticks on {n_threads} threads",
                 "fewer runs per batch, a shorter run or a larger Ts")
    t = np.arange(N) * Ts
    ref = reference_array(reference, t, (3, 1), PIEZO_REFERENCE_LIMITS)
    benches = [first] + [piezo_bench(p, sn, dac, force, Ts, n_sub, d, uses_oracle,
                                     integrator, 0)[0]
                         for p, sn, d in zip(plist[1:], sensor_list[1:], delay_list[1:],
                                             strict=True)]
    B = _piezo.PiezoBench(*(benches[0].ftab if name == "ftab" else
                            _stack(_WHAT.get(name, name), [getattr(b, name) for b in benches])
                            for name in _piezo.PiezoBench._fields))
    fcode, fvalue = fault_schedule(tuple(faults), N, Ts)
    win = tick_windows(metric_windows, N, Ts)
    rest = [p.rest_state(v0) for p in plist]
    n_sig = len(ctrls[0].signal_names)
    R = _piezo.PiezoRun(
        _apart(_stack("plant state", [s for s, _ in rest])),
        _apart(_stack("hysteresis memory", [p.truth_state(v0, h) for p, (_, h) in
                                            zip(plist, rest, strict=True)])),
        _apart(np.tile(_piezo.LOOP_STATE.pack(v_prev=v0, v_pending=v0), (K, 1))),
        _apart(np.tile(_piezo.initial_sample(v0), (K, 1))),
        _apart(np.full((K, PIEZO_ORACLE.size), np.nan)),
        _apart(np.zeros((K, 1))),
        _apart(np.zeros((K, n_sig))), _apart(np.zeros((K, 2 * n_sub + 1))), np.zeros((0, 0)),
        np.full(len(_piezo.CHANNELS.names()) + n_sig, -1, dtype=np.int64), win,
        _apart(np.zeros((K, win.shape[0], _piezo.WINDOW_METRICS.size))))
    arrays = []
    for i, (c, plan) in enumerate(zip(ctrls, plans, strict=True)):
        try:
            arrays.append(run_arrays(c, plan, True, Ts))
        except DataError as exc:
            raise DataError(f"controllers[{i}]: {exc}") from None
    CP = _stack("controller parameters", [a[1] for a in arrays])
    CS = _apart(_stack("controller state", [a[0] for a in arrays]))
    loop = _piezo.piezo_loop  # the C loop: it releases the GIL

    def run(i: int) -> int:
        b = _piezo.PiezoBench(*(B.ftab if name == "ftab" else getattr(B, name)[i]
                                for name in _piezo.PiezoBench._fields))
        # the run's noise is drawn on its thread (numpy releases the GIL for it)
        sc = _piezo.PiezoSchedule(noise_of(seed_list[i], N, (), sensor_list[i].noise_rms),
                                  fcode, fvalue, ref)
        r = _piezo.PiezoRun(*(getattr(R, name) if name in ("rec", "chan", "win")
                              else getattr(R, name)[i] for name in _piezo.PiezoRun._fields))
        return loop(kind, N, b, sc, r, CP[i], CS[i])

    if n_threads == 1 or K == 1:
        done = np.array([run(i) for i in range(K)], dtype=np.int64)
    else:
        with ThreadPoolExecutor(max_workers=n_threads) as pool:
            done = np.array(list(pool.map(run, range(K))), dtype=np.int64)
    summary = window_summary(R.met)
    return BatchResult(summary["rms_error"], summary["max_error"],
                       summary["rms_voltage_rate"], summary["saturated_ticks"],
                       summary["ticks"], done < N, done, R.met)

