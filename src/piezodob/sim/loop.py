r"""The sampled-data loop: the one engine every scenario, test and benchmark uses.

Semantics (``Ts`` the period, tick ``k = 0..N-1``):

``t_k = k * Ts``
    computed from the integer tick, never as a running float sum.
At ``t_k^-``
    the plant state ``s(t_k)`` is what the integration of the previous period
    left; the held input is still ``v_{k-1}`` (``v_{-1} = v0``, the voltage the
    actuator rested at before ``t = 0``).
Sampling at ``t_k``
    the sensor reads the true position (the piezo's actuator ``x1``, or with a
    payload-sensed second mode the platform's ``x2``, :class:`~piezodob.plants.piezo.
    SecondMode`: the recorded ``x`` and the metrics' error follow the sensed point),
    adds Gaussian noise ``n_k`` (drawn,
    for every tick at once before the run, from ``numpy.random.default_rng(seed)``),
    then the ADC clips to its range and rounds to its grid: ``y_k``.  For the piezo
    the controller receives ``y = [y_k, valid]`` with a data-valid flag; injected
    measurement faults (:mod:`piezodob.sim.faults`) change what is delivered.
Controller at ``t_k``
    called exactly once per tick with ``y_k`` and the reference at ``t_k``
    (and the true state only if it declares ``uses_oracle``); it returns the
    command ``u_k``.  **The first controller update is at ``t = 0``.**
DAC and amplifier
    ``u_k`` is clipped to the amplifier limits and rounded to the DAC grid:
    ``v_cmd,k``.  Without delay ``v_k = v_cmd,k``; with ``delay=True`` (one
    sample of computation delay) ``v_k = v_cmd,k-1`` (``v_cmd,-1 = v0``).
At ``t_k^+``
    the held input jumps from ``v_{k-1}`` to ``v_k``; the true hysteresis
    (Bouc–Wen) is advanced exactly along that jump.  The recorded
    ``actuator_force`` is the force right after the jump.
``(t_k, t_{k+1})``
    ``v_k`` is held (zero-order hold).  Piezo: the held voltage makes the mechanics
    (actuator mass, second mode) and the creep lags linear with known input, so they
    are advanced **exactly** (:mod:`piezodob.plants.piezo_exact`; an external force
    that depends on time only is held as the quadratic through its values at ``t_k``,
    ``t_k + Ts/2`` and ``t_{k+1}``, which agrees with the true force's response to
    femtometres).  A force that depends on the state (a contact) needs the ODE:
    ``n_sub`` classical RK4 steps of ``Ts / n_sub``, the force evaluated at the stage
    times, the creep lags still solved exactly.  ``integrator="auto"`` (default)
    picks the exact one whenever it applies; ``"rk4"`` forces the sub-steps;
    ``result.params["integrator"]`` says which ran.

Recorded per tick: ``x, xdot`` at ``t_k`` (before the period's integration),
``y_k``, ``u_k``, ``v_k``, forces, and the controller's signals, each as float64:
``8 (7 + n_signals)`` bytes per tick (96 B for the SMC, 112 B for ADRC), plus the
reference (8 B).  ``record=(names...)`` keeps only the named channels (the others are
empty arrays) and ``decimate=D`` keeps every ``D``-th tick (``t`` is then ``t_0, t_D,
...``), so a long run costs ``8 n_kept / D`` bytes per tick.  In-kernel metrics of
the tracking error (sums over windows, :data:`~piezodob.sim.piezo.WINDOW_METRICS`) are
accumulated whatever is recorded: ``result.window_metrics``.  The run
stops with :class:`SimulationDivergedError` as soon as the state or the command is
not finite; the error carries the time, the state and the partial result.

General control-affine plants (:class:`~piezodob.plants.general.ControlAffinePlant`)
follow the same steps without hysteresis or creep: every coordinate is sampled
(noise, ADC) and commanded (DAC) separately, the flat state ``[X, ..., X^(n-1)]`` is
integrated with ``n_sub`` RK4 sub-steps, and the oracle is ``[state, d(t_k)]``.  The
disturbance ``d(t)`` (a Python callable) is evaluated once, before the run, at every
time the loop needs it -- the tick times ``t_k`` and the RK4 stage times
``t_k + j dt + {0, dt/2, dt}`` (``dt = Ts / n_sub``), in loop order -- and both
implementations below use those values; ``d(t_k)`` is recorded as
``external_force``.

Each tick is written once, per plant family (:mod:`piezodob.sim.piezo`,
:mod:`piezodob.sim.affine`), as compiled tick functions.  A built-in controller
(``kind`` in :data:`~piezodob.control.compiled.COMPILED_KINDS`) runs in a compiled
loop (one per controller kind) around them; any other controller with the
:class:`~piezodob.control.base.Controller` interface runs in a Python loop that calls
the same compiled tick functions around its ``step``.  General plants whose ``f``,
``b`` are Python code (``plant.kind == AFFINE_KIND_PYTHON``) run in Python entirely.
``engine="auto"`` picks the compiled loop whenever it can, ``engine="compiled"`` raises
:class:`~piezodob.errors.ParameterError` when it cannot, ``engine="python"`` runs the
controller's ``step`` from Python, and ``result.params["engine"]`` says which ran; the
results are identical (tested for every built-in controller).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import fields, is_dataclass
from typing import Any, Literal, cast

import numpy as np

import piezodob
from piezodob._resources import check_memory
from piezodob._validation import check_finite, check_int, check_positive, describe
from piezodob.control.base import (
    KIND_REPETITIVE,
    KIND_SHAPED,
    PIEZO_ORACLE,
    Controller,
    check_controller,
)
from piezodob.errors import DataError, ParameterError, PiezodobTypeError, SimulationDivergedError
from piezodob.plants.forces import (
    ContactForce,
    Force,
    ForceSum,
    NoForce,
    SineForce,
    SwitchedForce,
)
from piezodob.plants.general import ControlAffinePlant
from piezodob.plants.piezo import PiezoActuator
from piezodob.sim import affine as _affine
from piezodob.sim import piezo as _piezo
from piezodob.sim.components import DAC, Sensor
from piezodob.sim.controllers import plan_controller, run_arrays
from piezodob.sim.faults import SensorFault, fault_schedule
from piezodob.sim.reference import Reference
from piezodob.sim.result import SimulationResult

__all__ = ["MAX_SUBSTEPS", "MAX_TICKS", "PIEZO_REFERENCE_LIMITS", "TS_RANGE",
           "SimulationDivergedError", "check_delay", "check_period", "simulate"]

#: largest number of ticks of one run (the records need ~100 bytes per tick)
MAX_TICKS = 50_000_000
#: largest number of RK4 sub-steps per period
MAX_SUBSTEPS = 10_000
#: the sampling periods a loop may run at [s]: 1 us (1 MHz, beyond any piezo
#: controller's servo rate; below it the controllers' discrete designs lose their
#: precision and fail) to 1 s
TS_RANGE = (1e-6, 1.0)
#: largest ``|x_d|`` [m], ``|x_d'|`` [m/s], ``|x_d''|`` [m/s^2] of a piezo run's
#: reference: 1 m of travel, and what 1 m at 1e6 rad/s gives (the scenarios' limits);
#: far beyond any piezo stage, they keep absurd values from overflowing inside the run
PIEZO_REFERENCE_LIMITS = (1.0, 1e6, 1e12)
#: bytes a tick needs besides its recorded channels: time, reference (3 rows), noise,
#: fault schedule (code and value), with a factor 2 for temporaries
_BYTES_PER_TICK = 2 * 8.0 * (1 + 3 + 1 + 2)

Integrator = Literal["auto", "exact", "rk4"]
# the piezo bench's defaults (immutable)
_SENSOR = Sensor()
_DAC = DAC()
_NO_FORCE = NoForce()


_MEMO = "_piezodob_description"
# the reductions themselves: a few microseconds less a call than ndarray.max / .min
_MAX, _MIN = np.maximum.reduce, np.minimum.reduce


def _describe(obj: object, depth: int = 0) -> Any:
    """A JSON-able description of a parameter object (its type and dataclass fields,
    nested dataclasses likewise; large arrays summarised).  Frozen dataclasses are
    immutable, so their description is kept on the instance after the first call."""
    if is_dataclass(obj) and not isinstance(obj, type):
        memo = getattr(obj, "__dict__", {}).get(_MEMO)
        if memo is not None:
            return memo
        d: dict[str, Any] = {"type": type(obj).__name__}
        if depth < 4:
            for f in fields(obj):
                d[f.name] = _jsonable(getattr(obj, f.name), depth + 1)
        params = getattr(type(obj), "__dataclass_params__", None)
        if params is not None and params.frozen and hasattr(obj, "__dict__"):
            object.__setattr__(obj, _MEMO, d)
        return d
    return {"type": type(obj).__name__}


def _jsonable(v: Any, depth: int = 0) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist() if v.size <= 64 else f"array(shape={v.shape})"
    if is_dataclass(v) and not isinstance(v, type):
        return _describe(v, depth)
    if isinstance(v, dict):
        return {k: _jsonable(x, depth) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x, depth) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    if isinstance(v, str | int | float | bool) or v is None:
        return v
    return {"type": type(v).__name__}


def simulate(
    plant: PiezoActuator | ControlAffinePlant,
    controller: Controller,
    reference: Reference,
    duration: float,
    *,
    Ts: float = 1e-3,
    n_sub: int = 10,
    sensor: Sensor | None = None,
    dac: DAC | None = None,
    force: Force | Callable[[float], np.ndarray] | None = None,
    delay: bool = False,
    seed: int = 0,
    v0: float | np.ndarray = 0.0,
    engine: Literal["auto", "compiled", "python"] = "auto",
    faults: tuple[SensorFault, ...] | list[SensorFault] = (),
    integrator: Integrator = "auto",
    record: Sequence[str] | None = None,
    decimate: int = 1,
    metric_windows: Sequence[tuple[float, float]] | None = None,
) -> SimulationResult:
    """Run the sampled-data loop (semantics in the module docstring).

    Parameters
    ----------
    plant : PiezoActuator or ControlAffinePlant
        The continuous-time plant.
    controller : Controller
        The discrete-time controller.
    reference : Reference
        Reference and its derivatives, evaluated at the tick times.
    duration : float
        Simulated time [s]; ``N = round(duration / Ts)`` ticks.
    Ts : float, default 1e-3
        Sampling period [s] (1 kHz), within :data:`TS_RANGE`.
    n_sub : int, default 10
        RK4 sub-steps per period (general plants; the piezo when it needs RK4).
    sensor : Sensor, optional
        Default ``Sensor()`` (1 nm RMS, 16-bit ADC) for the piezo,
        ``Sensor.ideal()`` for general plants.
    dac : DAC, optional
        Default ``DAC()`` (16 bits over the amplifier range) for the piezo,
        ``DAC.ideal()`` for general plants.
    force : Force or callable, optional
        Piezo: the external force (:mod:`piezodob.plants.forces`). General
        plant: ``d(t) -> (m,)`` array (or scalar), the disturbance of eq. 3, called
        before the run at every tick and RK4 stage time (module docstring).
    delay : bool, default False
        One sample of computation delay (``True``/``False`` or ``1``/``0``).
    seed : int, default 0
        Seed of the noise generator (same seed, same result, bit for bit).
    v0 : float or array, default 0
        Input applied before ``t = 0``; the piezo starts at rest there.
    engine : {"auto", "compiled", "python"}
        Which loop runs the controller; ``"compiled"`` raises if it cannot.
    faults : sequence of SensorFault, optional
        Measurement faults to inject (piezo only; :mod:`piezodob.sim.faults`).
    integrator : {"auto", "exact", "rk4"}
        Piezo: how the plant is advanced over a period (module docstring);
        ``"exact"`` raises for a force that depends on the state.
    record : sequence of str, optional
        Channels to keep (``x``, ``xdot``, ``y``, ``u``, ``v``, ``actuator_force``,
        ``external_force`` and the controller's signal names); default all.  Piezo
        only.
    decimate : int, default 1
        Keep every ``decimate``-th tick of the recorded channels (piezo only).
    metric_windows : sequence of (t0, t1), optional
        Windows ``[t0, t1)`` [s] of the in-kernel metrics (piezo only), within the run
        (``t1`` may be ``inf``: to the end); default the whole run.

    Returns
    -------
    SimulationResult

    Raises
    ------
    ParameterError
        Bad sampling settings (``Ts`` outside :data:`TS_RANGE`, ``n_sub < 1``, NaN,
        a ``delay`` other than 0 or 1, metric windows outside the run, ...), a compiled
        engine requested for components it does not know, mismatched sizes, unknown
        channel names.
    DataError
        A reference beyond :data:`PIEZO_REFERENCE_LIMITS` (piezo), or a controller whose
        declared kind, state, parameters or signals are not its kernel's
        (:mod:`piezodob.sim.controllers`).
    ControllerError
        A controller that is not piezodob's own raised in its ``step`` or
        ``initial_state`` (the original exception is ``__cause__``).
    SimulationDivergedError
        Non-finite state or command (carries the partial result).
    """
    Ts = check_period("Ts", Ts)
    n_sub = check_int("n_sub", n_sub, minimum=1)
    duration = check_positive("duration", duration)
    seed = check_int("seed", seed, minimum=0)
    decimate = check_int("decimate", decimate, minimum=1)
    delay = check_delay("delay", delay)
    if engine not in ("auto", "compiled", "python"):
        raise ParameterError(f"engine must be 'auto', 'compiled' or 'python', got {engine!r}")
    if integrator not in ("auto", "exact", "rk4"):
        raise ParameterError(
            f"integrator must be 'auto', 'exact' or 'rk4', got {integrator!r}")
    check_controller(controller, Ts, with_state=False)  # initial_state(): once, below
    plan = plan_controller(controller)
    if n_sub > MAX_SUBSTEPS:
        raise ParameterError(f"n_sub must be <= {MAX_SUBSTEPS}, got {n_sub}")
    if not duration / Ts <= MAX_TICKS:
        raise ParameterError(
            f"duration / Ts = {duration / Ts:.3g} ticks is too many (at most {MAX_TICKS:.0e}; "
            f"duration={duration}, Ts={Ts})")
    n_ticks = round(duration / Ts)
    if n_ticks < 1:
        raise ParameterError(f"duration must be at least one period Ts={Ts}, got {duration}")
    n_rec = len(record) if record is not None else (
        len(_piezo.CHANNELS.names()) + len(controller.signal_names))
    check_memory(run_bytes(n_ticks, n_rec, decimate),
                 f"simulate: {n_ticks} ticks with {n_rec} recorded channels",
                 "shorten the run, raise Ts, record fewer channels or decimate")
    t = np.arange(n_ticks) * Ts
    piezo = isinstance(plant, PiezoActuator)
    ref = reference_array(reference, t, limits=PIEZO_REFERENCE_LIMITS if piezo else None)
    if piezo:
        return _simulate_piezo(plant, controller, plan, ref, t, Ts, n_sub, sensor, dac,
                               force, delay, seed, float(check_finite("v0", v0)), engine,
                               tuple(faults), integrator, record, decimate, metric_windows)
    if faults:
        raise ParameterError("sensor fault injection is implemented for the piezo actuator "
                             "only")
    if record is not None or decimate != 1 or metric_windows is not None:
        raise ParameterError("record, decimate and metric_windows are implemented for the "
                             "piezo actuator only")
    if isinstance(plant, ControlAffinePlant):
        return _simulate_affine(plant, controller, plan, ref, t, Ts, n_sub, sensor, dac,
                                force, delay, seed, v0, engine)
    raise PiezodobTypeError(
        f"plant must be a PiezoActuator or a ControlAffinePlant, got {type(plant).__name__}"
    )


def run_bytes(n_ticks: int, n_recorded: int, decimate: int = 1) -> float:
    """Estimated memory of one :func:`simulate` run [bytes]: ``n_ticks`` ticks with
    ``n_recorded`` channels kept at every ``decimate``-th tick."""
    return n_ticks * (_BYTES_PER_TICK + 8.0 * n_recorded / decimate)


def _finish(result: SimulationResult, done: int, n_ticks: int,
            state: np.ndarray) -> SimulationResult:
    """Return ``result`` if all ticks ran; else raise with the partial result kept."""
    if done == n_ticks:
        return result
    dec = int(result.params.get("decimate", 1))
    part = result.truncated(-(-done // dec))
    part.status = "diverged"
    err = SimulationDivergedError(done * float(result.params["Ts"]), state.copy(), part)
    part.message = str(err)
    raise err


# the PCG64 state right after seeding, per seed (seeding costs ~10 us, as much as the rest
# of a short run's noise), and one generator per thread that is set to it
_SEEDED: dict[int, Any] = {}
_MAX_SEEDED = 4096
_LOCAL = threading.local()


def noise_of(seed: int, n: int, shape: tuple[int, ...], rms: float) -> np.ndarray:
    """The sensor noise of a run: ``default_rng(seed).standard_normal((n, *shape)) * rms``
    (zeros for ``rms == 0``), the same numbers: a generator of this thread set to the
    state ``default_rng(seed)`` starts from (kept per seed)."""
    if not rms > 0:
        return np.zeros((n, *shape))
    key = int(seed)
    state: Any = _SEEDED.get(key)
    if state is None:
        state = np.random.PCG64(key).state
        if len(_SEEDED) < _MAX_SEEDED:
            _SEEDED[key] = state
    rng = getattr(_LOCAL, "rng", None)
    if rng is None:
        rng = _LOCAL.rng = np.random.Generator(np.random.PCG64(0))
    rng.bit_generator.state = state
    out = rng.standard_normal((n, *shape))
    out *= rms  # in place: the same products, one array fewer
    return out


def check_period(name: str, value: object) -> float:
    """``value`` as a sampling period [s] within :data:`TS_RANGE`.

    Raises
    ------
    ParameterError
        Outside the range (or not a finite number), naming what is allowed.
    """
    Ts = check_positive(name, value)
    lo, hi = TS_RANGE
    if not lo <= Ts <= hi:
        raise ParameterError(f"{name} = {Ts:g} s is outside the sampling periods a loop "
                             f"runs at: [{lo:g}, {hi:g}] s (1 MHz to 1 Hz)")
    return Ts


def check_delay(name: str, value: object) -> bool:
    """A computation delay: ``False``/``True`` or ``0``/``1`` (one sample, the only
    delay the loop has).

    Raises
    ------
    ParameterError
        For any other value.
    """
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer) and value in (0, 1):
        return bool(value)
    raise ParameterError(f"{name} must be False/True or 0/1 (one sample of computation "
                         f"delay, or none), got {describe(value)}")


def reference_array(reference: Reference, t: np.ndarray,
                    rows: tuple[int, int] | None = None,
                    limits: tuple[float, ...] | None = None) -> np.ndarray:
    """``reference.evaluate(t)`` as a C-contiguous float64 ``(N, order + 1, n_coords)``
    array, checked: ``N = len(t)`` rows, ``rows`` (if given) the expected trailing
    shape, every value finite and, with ``limits``, row ``i`` (the value, then the
    derivatives) within ``|ref[:, i]| <= limits[i]`` (:data:`PIEZO_REFERENCE_LIMITS`
    for a piezo run).

    Raises
    ------
    PiezodobTypeError
        If ``reference`` has no ``evaluate`` or it returns something that is not an
        array of numbers.
    DataError
        For a wrong shape, a non-finite value or one beyond ``limits`` (naming the
        first bad tick).
    """
    if not callable(getattr(reference, "evaluate", None)):
        raise PiezodobTypeError(f"reference must be a Reference (with evaluate(t)), got "
                                f"{type(reference).__name__}")
    raw = reference.evaluate(t)
    try:
        ref = np.ascontiguousarray(raw, dtype=np.float64)
    except (TypeError, ValueError):
        raise PiezodobTypeError(f"{type(reference).__name__}.evaluate returned "
                                f"{type(raw).__name__}, not an array of numbers") from None
    name = type(reference).__name__
    if ref.ndim != 3 or ref.shape[0] != t.size:
        raise DataError(f"{name}.evaluate(t) must return shape (len(t), order + 1, "
                        f"n_coords) = ({t.size}, ...), got {ref.shape}")
    if rows is not None and ref.shape[1:] != rows:
        raise DataError(f"{name}.evaluate(t) rows must be (order + 1, n_coords) = {rows}, "
                        f"got {ref.shape[1:]}")
    if ref.size == 0:
        return ref
    # one pass each, no temporary: NaN propagates through max/min, inf shows as such
    peak = max(float(_MAX(ref, axis=None)), -float(_MIN(ref, axis=None)))
    if not math.isfinite(peak):
        k = int(np.argwhere(~np.isfinite(ref))[0, 0])
        raise DataError(f"{name}.evaluate(t) is not finite at tick {k} (t = {t[k]:g} s): "
                        f"{ref[k].ravel().tolist()}")
    if limits is not None and peak > min(limits):
        _check_limits(name, ref, t, limits)
    return ref


def _check_limits(name: str, ref: np.ndarray, t: np.ndarray,
                  limits: tuple[float, ...]) -> None:
    """Refuse a reference array whose row ``i`` exceeds ``limits[i]`` (naming the row,
    the first tick beyond it and the limit)."""
    rows = (("value", "m"), ("first derivative", "m/s"), ("second derivative", "m/s^2"))
    for i in range(min(len(limits), len(rows), ref.shape[1])):
        if np.abs(ref[:, i]).max() > limits[i]:
            k = int(np.argmax(np.abs(ref[:, i]).max(axis=1) > limits[i]))
            what, unit = rows[i]
            raise DataError(
                f"{name}: the reference's {what} is {float(np.abs(ref[k, i]).max()):.6g} "
                f"{unit} at tick {k} (t = {t[k]:g} s); a piezo run allows at most "
                f"{limits[i]:g} {unit} (far beyond any stage: check the units, metres and "
                "seconds)")


def tick_windows(windows: Sequence[tuple[float, float]] | None, n_ticks: int,
                 Ts: float) -> np.ndarray:
    """Metric windows ``[t0, t1)`` [s] as ticks ``[k0, k1)`` (int64, ``(W, 2)``); the
    whole run when ``None``.  A tick belongs to a window when ``t0 <= t_k < t1``.

    Raises
    ------
    ParameterError
        A window that is not ``(t0, t1)`` with ``t1 > t0``, or that lies beyond the run
        ``[0, n_ticks Ts]``: ``t0 < 0``, ``t0`` at or after the run's last tick, a
        finite ``t1`` more than one period after its end (``t1 = inf`` is the end).
    """
    if windows is None:
        return np.array([[0, n_ticks]], dtype=np.int64)
    if isinstance(windows, str) or not isinstance(windows, Sequence | np.ndarray):
        raise PiezodobTypeError(f"metric_windows must be a sequence of (t0, t1), got "
                                f"{describe(windows)}")
    out = np.empty((len(windows), 2), dtype=np.int64)
    end = n_ticks * Ts
    for i, w in enumerate(windows):
        if isinstance(w, str) or not isinstance(w, Sequence | np.ndarray) or len(w) != 2:
            raise ParameterError(f"metric_windows[{i}] must be (t0, t1), got {describe(w)}")
        t0 = check_finite(f"metric_windows[{i}] t0", w[0])
        t1 = float(w[1])
        if not t1 > t0:
            raise ParameterError(f"metric_windows[{i}] must have t1 > t0, got {describe(w)}")
        if t0 < 0.0 or t0 > end - Ts * (1 - 1e-9) or (
                math.isfinite(t1) and t1 > end + Ts):
            raise ParameterError(
                f"metric_windows[{i}] = {describe(w)} lies beyond the run: windows must be "
                f"within [0, {end:g}] s (t0 before the last tick at {end - Ts:g} s; t1 = "
                "inf for the end)")
        out[i, 0] = min(n_ticks, max(0, math.ceil(t0 / Ts - 1e-9)))
        out[i, 1] = n_ticks if math.isinf(t1) else min(n_ticks, max(0, math.ceil(
            t1 / Ts - 1e-9)))
    return out


_FORCE_TYPES = (NoForce, SwitchedForce, SineForce, ContactForce)
_MAX_BENCHES = 32  # benches kept per plant


def _bench_key(plant: PiezoActuator, sensor: Sensor, dac: DAC, force: Force,
               *settings: object) -> tuple | None:
    """The key of a bench in its plant's cache, or None when it cannot be kept: only the
    package's own immutable types (a user's subclass could change its table)."""
    if not (type(plant) is PiezoActuator and type(sensor) is Sensor and type(dac) is DAC):
        return None
    terms = force.terms if type(force) is ForceSum else (force,)
    if not all(type(f) in _FORCE_TYPES for f in terms):
        return None
    return (sensor, dac, force, *settings)


def piezo_bench(plant: PiezoActuator, sensor: Sensor, dac: DAC, force: Force, Ts: float,
                n_sub: int, delay: bool, oracle: bool, integrator: Integrator,
                decimate: int) -> tuple[_piezo.PiezoBench, bool]:
    """The :class:`~piezodob.sim.piezo.PiezoBench` of a run and whether it is exact.

    The loop only reads a bench, so the last few benches of a plant are kept on it
    (a bench of the package's immutable components; ~25 us of a short run), as its
    period matrices already are."""
    key = _bench_key(plant, sensor, dac, force, float(Ts), int(n_sub), bool(delay),
                     bool(oracle), integrator, int(decimate))
    cache = plant._derived.setdefault("benches", {}) if key is not None else None  # type: ignore[attr-defined]
    if cache is not None:
        hit = cache.get(key)
        if hit is not None:
            return hit
    out = _make_bench(plant, sensor, dac, force, Ts, n_sub, delay, oracle, integrator,
                      decimate)
    if cache is not None:
        if len(cache) >= _MAX_BENCHES:
            cache.clear()
        cache[key] = out
    return out


def _make_bench(plant: PiezoActuator, sensor: Sensor, dac: DAC, force: Force, Ts: float,
                n_sub: int, delay: bool, oracle: bool, integrator: Integrator,
                decimate: int) -> tuple[_piezo.PiezoBench, bool]:
    ftab = force.checked_table()
    time_only = _piezo.force_is_time_only(ftab)
    if integrator == "exact" and not time_only:
        raise ParameterError("integrator='exact' needs a force that depends on time only; "
                             "this one has a contact term: use 'auto' or 'rk4'")
    exact = integrator == "exact" or (integrator == "auto" and time_only)
    pp = plant.params_array()
    if exact:
        M, e = plant.period_matrices(Ts)
        ce = np.zeros((plant.n_creep, 0))
    else:
        M, e = np.zeros((0, 0)), np.zeros(0)
        ce = plant.creep_decay_table(Ts, n_sub)
    lp = _piezo.LOOP_PARAMS.pack(Ts=Ts, n_sub=n_sub, delay=1.0 if delay else 0.0,
                                 oracle_on=1.0 if oracle else 0.0,
                                 exact=1.0 if exact else 0.0, decimate=decimate)
    b = _piezo.PiezoBench(lp, pp, plant.bw_array(), plant.truth_packed(), ftab,
                          sensor.array(), _piezo_dac(dac, plant), M, e, ce)
    return b, exact


def _piezo_dac(dac: DAC, plant: PiezoActuator) -> np.ndarray:
    """The DAC array of a piezo run: its limits within the amplifier's (the plant's
    hysteresis is modelled over that range only); an unset or infinite limit is the
    amplifier's.

    Raises
    ------
    ParameterError
        For a finite DAC limit outside the amplifier range.
    """
    lo = plant.v_min if dac.lo is None or math.isinf(dac.lo) else dac.lo
    hi = plant.v_max if dac.hi is None or math.isinf(dac.hi) else dac.hi
    if lo < plant.v_min or hi > plant.v_max:
        raise ParameterError(
            f"the DAC range [{lo:g}, {hi:g}] V exceeds the amplifier range "
            f"[{plant.v_min:g}, {plant.v_max:g}] V that the plant is modelled over (its "
            "hysteresis v_min, v_max); narrow the DAC or widen the plant's range")
    return dac.grid(lo, hi)


def _channels(controller: Controller, record: Sequence[str] | None) -> tuple[tuple[str, ...],
                                                                             np.ndarray]:
    names = _piezo.CHANNELS.names() + tuple(controller.signal_names)
    if record is None:
        return names, np.arange(len(names), dtype=np.int64)
    if isinstance(record, str):
        raise PiezodobTypeError(f"record must be a sequence of channel names, got {record!r}")
    chan = np.full(len(names), -1, dtype=np.int64)
    kept: list[str] = []
    for r in record:
        if r not in names:
            raise ParameterError(f"record: unknown channel {r!r}; channels: {', '.join(names)}")
        if r not in kept:
            kept.append(r)
    for j, n in enumerate(names):
        if n in kept:
            chan[j] = len([m for m in names[:j] if m in kept])
    return tuple(n for n in names if n in kept), chan


def _simulate_piezo(plant, controller, plan, ref, t, Ts, n_sub, sensor, dac, force, delay,
                    seed, v0, engine, faults, integrator, record, decimate,
                    windows) -> SimulationResult:
    sensor = _SENSOR if sensor is None else sensor
    dac = _DAC if dac is None else dac
    force = _NO_FORCE if force is None else force
    if not isinstance(force, Force):
        raise PiezodobTypeError(f"force must be a Force for the piezo, got {type(force).__name__}")
    if ref.shape[1:] != (3, 1):
        raise ParameterError(f"the piezo needs a 1-coordinate, order-2 reference; got rows "
                             f"{ref.shape[1:]}")
    compiled_ok = plan.compiled
    if engine == "compiled" and not compiled_ok:
        raise ParameterError(f"engine='compiled' needs a built-in controller; "
                             f"{type(controller).__name__} has kind {controller.kind}")
    use_compiled = compiled_ok and engine != "python"
    N = t.size
    b, exact = piezo_bench(plant, sensor, dac, force, Ts, n_sub, delay,
                           controller.uses_oracle, integrator, decimate)
    fcode, fvalue = fault_schedule(faults, N, Ts)
    sc = _piezo.PiezoSchedule(noise_of(seed, N, (), sensor.noise_rms), fcode, fvalue, ref)
    kept, chan = _channels(controller, record)
    n_rows = -(-N // decimate)
    s, h = plant.rest_state(v0)
    win = tick_windows(windows, N, Ts)
    n_sig = len(controller.signal_names)
    r = _piezo.PiezoRun(
        s, plant.truth_state(v0, h), _piezo.LOOP_STATE.pack(v_prev=v0, v_pending=v0),
        _piezo.initial_sample(v0), np.full(PIEZO_ORACLE.size, np.nan), np.empty(1),
        np.zeros(n_sig),
        # every kept channel of every recorded row is written by the tick that records
        # it (pzd_tick_apply), and a run cut short keeps only the rows of its ticks
        np.empty(2 * n_sub + 1), np.empty((n_rows, len(kept))), chan, win,
        np.zeros((win.shape[0], _piezo.WINDOW_METRICS.size)))
    # the last check (initial_state() is called here): nothing is refused after it
    cstate, cparams, step = run_arrays(controller, plan, use_compiled, Ts)
    if use_compiled:
        done = _piezo.piezo_loop(controller.kind, N, b, sc, r, cparams, cstate)
    else:
        done = _piezo.run_python(N, b, sc, r, step, cstate)
    cols = dict(zip(kept, r.rec.T, strict=True))  # column views
    empty = np.empty(0)
    base = {n: cols.pop(n, empty) for n in _piezo.CHANNELS.names()}
    result = SimulationResult(
        t=t[::decimate], reference=ref[::decimate, 0, 0].copy(), **cast(dict[str, Any], base),
        signals=cols,
        params={"plant": _describe(plant), "controller": _describe(controller),
                "sensor": _describe(sensor), "dac": _describe(dac), "force": _describe(force),
                "Ts": Ts, "n_sub": n_sub, "delay": delay, "v0": v0,
                "faults": [_describe(f) for f in faults],
                "engine": "compiled" if use_compiled else "python",
                "integrator": "exact" if exact else "rk4", "decimate": decimate,
                "recorded": list(kept)},
        seed=seed, version=piezodob.__version__, injected_faults=fcode[::decimate],
        window_metrics=r.met,
    )
    return _finish(result, done, N, s)


def _simulate_affine(plant, controller, plan, ref, t, Ts, n_sub, sensor, dac, force, delay,
                     seed, v0, engine) -> SimulationResult:
    if controller.kind in (KIND_SHAPED, KIND_REPETITIVE):
        raise ParameterError(f"{type(controller).__name__} shapes the reference of the piezo "
                             "loop's controllers (one coordinate); a control-affine plant's "
                             "loop does not run it")
    m, order = plant.n_coords, plant.order
    sensor = Sensor.ideal() if sensor is None else sensor
    dac = DAC.ideal() if dac is None else dac
    if ref.shape[1:] != (order + 1, m):
        raise ParameterError(f"reference rows must be (order + 1, n_coords) = "
                             f"{(order + 1, m)}, got {ref.shape[1:]}")
    if force is not None and not callable(force):
        raise PiezodobTypeError("force of a general plant must be a callable d(t) -> (m,) array")
    plant_kind = plant.kind
    ctrl_ok = plan.compiled
    builtin_plant = plant_kind != _affine.AFFINE_KIND_PYTHON
    if engine == "compiled" and not builtin_plant:
        raise ParameterError(
            "engine='compiled' needs a ControlAffinePlant with a built-in fb_kernel "
            "(two_link_fb or xy_stage_fb, e.g. from two_link_manipulator() or xy_stage()); "
            "this plant has kind AFFINE_KIND_PYTHON: use engine='python' or 'auto'")
    if engine == "compiled" and not ctrl_ok:
        raise ParameterError(f"engine='compiled' needs a built-in controller; "
                             f"{type(controller).__name__} has kind {controller.kind}")
    use_compiled = builtin_plant and ctrl_ok and engine != "python"
    N = t.size
    # d(t) at the tick and RK4 stage times, once, shared by every path
    dist = _affine.disturbance(plant, force, N, Ts, n_sub)
    noise = noise_of(seed, N, (m,), sensor.noise_rms)
    sp = sensor.array()
    dp = dac.array(-math.inf, math.inf)
    s = np.zeros(order * m)
    v_init = np.broadcast_to(np.asarray(v0, dtype=np.float64), (m,)).copy()
    shape = (N,) if m == 1 else (N, m)
    n_sig = len(controller.signal_names)
    # the last check (initial_state() is called here): nothing is refused after it
    cstate, cparams, step = run_arrays(controller, plan, use_compiled, Ts)
    if builtin_plant:
        lp = _affine.LOOP_PARAMS.pack(Ts=Ts, n_sub=n_sub, delay=1.0 if delay else 0.0,
                                      oracle_on=1.0 if controller.uses_oracle else 0.0,
                                      plant_kind=plant_kind)
        b = _affine.AffineBench(lp, plant.params, sp, dp)
        sc = _affine.AffineSchedule(noise, dist, ref)
        r = _affine.affine_run(s, v_init, N, n_sig)
        o = {"x": r.rec_x, "xdot": r.rec_xdot, "y": r.rec_y, "u": r.rec_u, "v": r.rec_v,
             "f": r.rec_f}
        sig = r.rec_sig
        if use_compiled:
            done = _affine.affine_loop(controller.kind, N, b, sc, r, cparams, cstate)
        else:
            done = _affine.run_controller_python(N, b, sc, r, step, cstate)
    else:
        o = {n: np.zeros((N, m)) for n in ("x", "xdot", "y", "u", "v", "f")}
        sig = np.zeros((N, n_sig))
        done, s = _affine.run_python(plant, controller, step, cstate, N, Ts, n_sub, sp, dp,
                                     noise, dist, ref, delay, v_init, s, o, sig)
    result = SimulationResult(
        t=t, reference=ref[:, 0, :].reshape(shape).copy(),
        **cast(dict[str, Any], {n: o[n].reshape(shape) for n in ("x", "xdot", "y", "u", "v")}),
        actuator_force=np.full(shape, np.nan), external_force=o["f"].reshape(shape),
        signals={n: sig[:, i] for i, n in enumerate(controller.signal_names)},
        params={"plant": _describe(plant), "controller": _describe(controller),
                "sensor": _describe(sensor), "dac": _describe(dac), "Ts": Ts, "n_sub": n_sub,
                "delay": delay, "engine": "compiled" if use_compiled else "python"},
        seed=seed, version=piezodob.__version__,
    )
    return _finish(result, done, N, s)
