r"""The sampled-data loop: the one engine every scenario, test and benchmark uses.

Semantics (``Ts`` the period, ``n_sub`` the RK4 sub-steps, tick ``k = 0..N-1``):

``t_k = k * Ts``
    computed from the integer tick, never as a running float sum.
At ``t_k^-``
    the plant state ``s(t_k)`` is what the integration of the previous period
    left; the held input is still ``v_{k-1}`` (``v_{-1} = v0``, the voltage the
    actuator rested at before ``t = 0``).
Sampling at ``t_k``
    the sensor reads the true position, adds Gaussian noise ``n_k`` (drawn,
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
    ``v_k`` is held (zero-order hold); the mechanical plant (actuator mass,
    second mode) is integrated with ``n_sub`` classical RK4 steps of
    ``Ts / n_sub``; external forces are evaluated at the RK4 stage times.  The
    creep lags (linear, driven by the held hysteresis output) are solved
    exactly; the static position enters the RK4 stages at their exact times.

Recorded per tick: ``x, xdot`` at ``t_k`` (before the period's integration),
``y_k``, ``u_k``, ``v_k``, forces, and the controller's signals.  The run
stops with :class:`SimulationDivergedError` as soon as the state or the command is
not finite; the error carries the time, the state and the partial result.

General control-affine plants (:class:`~piezodob.plants.general.ControlAffinePlant`)
follow the same steps without hysteresis or creep: every coordinate is sampled
(noise, ADC) and commanded (DAC) separately, the flat state ``[X, ..., X^(n-1)]`` is
integrated with the same RK4 sub-steps, and the oracle is ``[state, d(t_k)]``.  The
disturbance ``d(t)`` (a Python callable) is evaluated once, before the run, at every
time the loop needs it -- the tick times ``t_k`` and the RK4 stage times
``t_k + j dt + {0, dt/2, dt}`` (``dt = Ts / n_sub``), in loop order -- and both
implementations below use those values; ``d(t_k)`` is recorded as
``external_force``.

Two implementations of these semantics exist: compiled ones and a Python one that
accepts any plant of :mod:`piezodob.plants` and any controller with the
:class:`~piezodob.control.base.Controller` interface.  The compiled ones need a
built-in controller (``kind`` in
:data:`~piezodob.control.compiled.COMPILED_KINDS`) and either the piezo actuator
with its built-in forces (:mod:`piezodob.sim.fast`) or a ``ControlAffinePlant``
whose ``fb_kernel`` is a built-in kernel, ``two_link_fb`` or ``xy_stage_fb``
(``plant.kind != AFFINE_KIND_PYTHON``, e.g. from ``two_link_manipulator()`` or
``xy_stage()``; :mod:`piezodob.sim.fast_affine`).  ``engine="auto"`` picks the
compiled one whenever it can, ``engine="compiled"`` raises
:class:`~piezodob.errors.ParameterError` when it cannot, and
``result.params["engine"]`` says which ran; the two agree to rounding (tested).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, is_dataclass
from typing import Any, Literal

import numpy as np

import piezodob
from piezodob._validation import check_finite, check_int, check_positive
from piezodob.control.base import KIND_PYTHON, Controller
from piezodob.control.compiled import COMPILED_KINDS
from piezodob.errors import ParameterError, PiezodobTypeError
from piezodob.plants.forces import Force, NoForce, force_eval
from piezodob.plants.general import AFFINE_KIND_PYTHON, ControlAffinePlant
from piezodob.plants.piezo import PZ_C2, PZ_HAS2, PZ_K, PZ_K2, PiezoActuator, piezo_rhs
from piezodob.sim.components import DAC, Sensor, quantize
from piezodob.sim.fast import piezo_loop
from piezodob.sim.fast_affine import affine_loop, disturbance_times
from piezodob.sim.faults import SensorFault, apply_fault, fault_schedule
from piezodob.sim.reference import Reference
from piezodob.sim.result import SimulationResult

__all__ = ["MAX_SUBSTEPS", "MAX_TICKS", "SimulationDivergedError", "simulate"]

#: largest number of ticks of one run (the records need ~100 bytes per tick)
MAX_TICKS = 50_000_000
#: largest number of RK4 sub-steps per period
MAX_SUBSTEPS = 10_000


class SimulationDivergedError(ValueError):
    """The state or the command became non-finite.

    Attributes
    ----------
    t : float
        Time of the tick at which it was detected [s].
    state : numpy.ndarray
        The plant state then.
    result : SimulationResult
        The partial result up to the last good tick (``status == "diverged"``).
    """

    def __init__(self, t: float, state: np.ndarray, result: SimulationResult) -> None:
        self.t = t
        self.state = state
        self.result = result
        super().__init__(
            f"simulation diverged at t = {t:.6g} s (tick {result.t.size}): non-finite "
            f"state or command; state = {np.array2string(state, precision=4)}"
        )


def _describe(obj: object) -> Any:
    if is_dataclass(obj) and not isinstance(obj, type):
        try:
            d = asdict(obj)
        except TypeError:
            d = {}
        return {"type": type(obj).__name__, **{k: _jsonable(v) for k, v in d.items()}}
    return {"type": type(obj).__name__}


def _jsonable(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist() if v.size <= 64 else f"array(shape={v.shape})"
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    return v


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
        Sampling period [s] (1 kHz).
    n_sub : int, default 10
        RK4 sub-steps per period.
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
        One sample of computation delay.
    faults : sequence of SensorFault, optional
        Measurement faults to inject (piezo only; :mod:`piezodob.sim.faults`).
    seed : int, default 0
        Seed of the noise generator (same seed, same result, bit for bit).
    v0 : float or array, default 0
        Input applied before ``t = 0``; the piezo starts at rest there.
    engine : {"auto", "compiled", "python"}
        Which implementation to use; ``"compiled"`` raises if it cannot.

    Returns
    -------
    SimulationResult

    Raises
    ------
    ParameterError
        Bad sampling settings (``Ts <= 0``, ``n_sub < 1``, NaN, ...), a compiled
        engine requested for components it does not know, mismatched sizes.
    SimulationDivergedError
        Non-finite state or command (carries the partial result).
    """
    Ts = check_positive("Ts", Ts)
    n_sub = check_int("n_sub", n_sub, minimum=1)
    duration = check_positive("duration", duration)
    seed = check_int("seed", seed, minimum=0)
    if engine not in ("auto", "compiled", "python"):
        raise ParameterError(f"engine must be 'auto', 'compiled' or 'python', got {engine!r}")
    if not isinstance(controller, Controller):
        raise PiezodobTypeError(
            f"controller must implement the Controller interface, got {type(controller).__name__}"
        )
    if n_sub > MAX_SUBSTEPS:
        raise ParameterError(f"n_sub must be <= {MAX_SUBSTEPS}, got {n_sub}")
    if not duration / Ts <= MAX_TICKS:
        raise ParameterError(
            f"duration / Ts = {duration / Ts:.3g} ticks is too many (at most {MAX_TICKS:.0e}; "
            f"duration={duration}, Ts={Ts})")
    n_ticks = round(duration / Ts)
    if n_ticks < 1:
        raise ParameterError(f"duration must be at least one period Ts={Ts}, got {duration}")
    t = np.arange(n_ticks) * Ts
    ref = np.ascontiguousarray(reference.evaluate(t), dtype=np.float64)
    if isinstance(plant, PiezoActuator):
        return _simulate_piezo(plant, controller, ref, t, Ts, n_sub, sensor, dac, force,
                               delay, seed, float(check_finite("v0", v0)), engine,
                               tuple(faults))
    if faults:
        raise ParameterError("sensor fault injection is implemented for the piezo actuator "
                             "only")
    if isinstance(plant, ControlAffinePlant):
        return _simulate_affine(plant, controller, ref, t, Ts, n_sub, sensor, dac, force,
                                delay, seed, v0, engine)
    raise PiezodobTypeError(
        f"plant must be a PiezoActuator or a ControlAffinePlant, got {type(plant).__name__}"
    )


def _finish(result: SimulationResult, done: int, state: np.ndarray) -> SimulationResult:
    """Return ``result`` if all ticks ran; else raise with the partial result kept."""
    if done == result.t.size:
        return result
    part = result.truncated(done)
    part.status = "diverged"
    err = SimulationDivergedError(float(result.t[done]), state.copy(), part)
    part.message = str(err)
    raise err


def _noise(seed: int, n: int, shape: tuple[int, ...], rms: float) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.standard_normal((n, *shape)) * rms if rms > 0 else np.zeros((n, *shape))


def _simulate_piezo(plant, controller, ref, t, Ts, n_sub, sensor, dac, force, delay, seed, v0,
                    engine, faults) -> SimulationResult:
    sensor = Sensor() if sensor is None else sensor
    dac = DAC() if dac is None else dac
    force = NoForce() if force is None else force
    if not isinstance(force, Force):
        raise PiezodobTypeError(f"force must be a Force for the piezo, got {type(force).__name__}")
    if ref.shape[1:] != (3, 1):
        raise ParameterError(f"the piezo needs a 1-coordinate, order-2 reference; got rows "
                             f"{ref.shape[1:]}")
    compiled_ok = controller.kind in COMPILED_KINDS and controller.kind != KIND_PYTHON
    if engine == "compiled" and not compiled_ok:
        raise ParameterError(f"engine='compiled' needs a built-in controller; "
                             f"{type(controller).__name__} has kind {controller.kind}")
    use_compiled = compiled_ok and engine != "python"
    N = t.size
    noise = _noise(seed, N, (), sensor.noise_rms)
    s, h = plant.rest_state(v0)
    pp, bwp, tq, ftab = (plant.params_array(), plant.bw_array(), plant.truth_packed(),
                         force.table())
    sp, dp = sensor.array(), dac.array(plant.v_min, plant.v_max)
    out = {n: np.zeros(N) for n in ("x", "xdot", "y", "u", "v", "actuator_force",
                                    "external_force")}
    sig = np.zeros((N, len(controller.signal_names)))
    cstate = controller.initial_state()
    hv = plant.truth_state(v0, h)
    fcode, fvalue = fault_schedule(faults, N, Ts)
    args = (N, Ts, n_sub, pp, bwp, tq, ftab, sp, dp, noise, fcode, fvalue, ref)
    tail = (delay, v0, s, hv, controller.uses_oracle, out["x"], out["xdot"], out["y"],
            out["u"], out["v"], out["actuator_force"], out["external_force"], sig)
    if use_compiled:
        done = piezo_loop(*args, controller.kind, controller.params(), cstate, *tail)
    else:
        done = _piezo_loop_py(*args, controller, cstate, *tail)
    result = SimulationResult(
        t=t, reference=ref[:, 0, 0].copy(), x=out["x"], xdot=out["xdot"], y=out["y"],
        u=out["u"], v=out["v"], actuator_force=out["actuator_force"],
        external_force=out["external_force"],
        signals={n: sig[:, i] for i, n in enumerate(controller.signal_names)},
        params={"plant": _describe(plant), "controller": _describe(controller),
                "sensor": _describe(sensor), "dac": _describe(dac), "force": _describe(force),
                "Ts": Ts, "n_sub": n_sub, "delay": delay, "v0": v0,
                "faults": [_describe(f) for f in faults],
                "engine": "compiled" if use_compiled else "python"},
        seed=seed, version=piezodob.__version__, injected_faults=fcode,
    )
    return _finish(result, done, s)


def _piezo_loop_py(N, Ts, n_sub, pp, bwp, tq, ftab, sp, dp, noise, fcode, fvalue, ref,
                   controller, cstate,
                   delay, v0, s, hv, oracle_on, o_x, o_xd, o_y, o_u, o_v, o_force, o_fext,
                   o_sig) -> int:
    """The Python path of the piezo loop (same steps as ``fast.piezo_loop``)."""
    from piezodob.plants.piezo import (
        creep_advance,
        creep_decay_table,
        static_positions,
        truth_advance,
    )

    y = np.zeros(2)  # [value, valid]
    stuck = 0.0
    u = np.empty(1)
    oracle = np.full(3, np.nan)
    v_prev = v_pending = v0
    dt = Ts / n_sub
    e = creep_decay_table(pp, dt, n_sub)
    xs = np.empty(2 * n_sub + 1)
    k1, k2, k3, k4 = (np.empty(4) for _ in range(4))
    for k in range(N):
        tk = k * Ts
        x1 = s[0]
        if not (math.isfinite(x1) and math.isfinite(s[1])):
            return k
        if fcode[k] == 3 and (k == 0 or fcode[k - 1] != 3):
            stuck = y[0]
        apply_fault(int(fcode[k]), fvalue[k], x1 + noise[k], y, stuck, sp)
        f_ext = force_eval(ftab, tk, x1, s[1])
        if pp[PZ_HAS2] > 0.0:
            f_ext += pp[PZ_K2] * (x1 - s[2]) + pp[PZ_C2] * (s[1] - s[3])
        if oracle_on:
            oracle[:] = (x1, s[1], f_ext)
        controller.step(cstate, k, y, ref[k], oracle, u, o_sig[k])
        if not math.isfinite(u[0]):
            return k
        v_cmd = quantize(u[0], dp)
        if delay:
            v_app, v_pending = v_pending, v_cmd
        else:
            v_app = v_cmd
        x_h = truth_advance(hv, v_prev, v_app, bwp, tq)
        o_x[k], o_xd[k], o_y[k], o_u[k], o_v[k] = x1, s[1], y[0], u[0], v_app
        # mechanics by RK4 at the static positions of the stage times; creep exact
        static_positions(x_h, s, pp, e, xs)
        o_force[k] = pp[PZ_K] * xs[0]
        o_fext[k] = f_ext
        mech = s[:4].copy()
        hh = 0.5 * dt
        h6 = dt / 6.0
        for j in range(n_sub):
            tj = tk + j * dt
            piezo_rhs(tj, mech, xs[2 * j], pp, ftab, k1)
            piezo_rhs(tj + hh, mech + hh * k1, xs[2 * j + 1], pp, ftab, k2)
            piezo_rhs(tj + hh, mech + hh * k2, xs[2 * j + 1], pp, ftab, k3)
            piezo_rhs(tj + dt, mech + dt * k3, xs[2 * j + 2], pp, ftab, k4)
            mech = mech + h6 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        s[:4] = mech
        creep_advance(x_h, s, e)
        v_prev = v_app
    return N


def _disturbance(plant: ControlAffinePlant, force: Callable[[float], np.ndarray] | None,
                 n_ticks: int, Ts: float, n_sub: int) -> np.ndarray:
    """``d`` at every time the loop needs (:func:`~piezodob.sim.fast_affine.disturbance_times`,
    called in loop order, with Python floats): shape ``(N, n_sub, 3, m)``; a scalar
    value is applied to every coordinate.  No disturbance: one zero row
    ``(1, n_sub, 3, m)``, which both loops use for every period."""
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
            a = np.array([plant._vector("d", v) for v in vals])
        out[lo : lo + len(vals)] = a if a.ndim == 2 else a[:, None]
    return out.reshape(*times.shape, m)


def _rk4_affine(plant: ControlAffinePlant, t: float, s: np.ndarray, h: float, u: np.ndarray,
                d: np.ndarray) -> np.ndarray:
    """One classical RK4 step; ``d`` the disturbance at ``t + (0, h/2, h)``."""
    k1 = plant.rhs(t, s, u, d[0])
    k2 = plant.rhs(t + 0.5 * h, s + 0.5 * h * k1, u, d[1])
    k3 = plant.rhs(t + 0.5 * h, s + 0.5 * h * k2, u, d[1])
    k4 = plant.rhs(t + h, s + h * k3, u, d[2])
    return s + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def _simulate_affine(plant, controller, ref, t, Ts, n_sub, sensor, dac, force, delay, seed,
                     v0, engine) -> SimulationResult:
    m, order = plant.n_coords, plant.order
    sensor = Sensor.ideal() if sensor is None else sensor
    dac = DAC.ideal() if dac is None else dac
    if ref.shape[1:] != (order + 1, m):
        raise ParameterError(f"reference rows must be (order + 1, n_coords) = "
                             f"{(order + 1, m)}, got {ref.shape[1:]}")
    if force is not None and not callable(force):
        raise PiezodobTypeError("force of a general plant must be a callable d(t) -> (m,) array")
    plant_kind = plant.kind
    ctrl_ok = controller.kind in COMPILED_KINDS and controller.kind != KIND_PYTHON
    if engine == "compiled" and plant_kind == AFFINE_KIND_PYTHON:
        raise ParameterError(
            "engine='compiled' needs a ControlAffinePlant with a built-in fb_kernel "
            "(two_link_fb or xy_stage_fb, e.g. from two_link_manipulator() or xy_stage()); "
            "this plant has kind AFFINE_KIND_PYTHON: use engine='python' or 'auto'")
    if engine == "compiled" and not ctrl_ok:
        raise ParameterError(f"engine='compiled' needs a built-in controller; "
                             f"{type(controller).__name__} has kind {controller.kind}")
    use_compiled = plant_kind != AFFINE_KIND_PYTHON and ctrl_ok and engine != "python"
    N = t.size
    # d(t) at the tick and RK4 stage times, once, shared by both paths
    dist = _disturbance(plant, force, N, Ts, n_sub)
    noise = _noise(seed, N, (m,), sensor.noise_rms)
    sp = sensor.array()
    dp = dac.array(-math.inf, math.inf)
    s = np.zeros(order * m)
    v_init = np.broadcast_to(np.asarray(v0, dtype=np.float64), (m,)).copy()
    shape = (N,) if m == 1 else (N, m)
    o = {n: np.zeros((N, m)) for n in ("x", "xdot", "y", "u", "v", "f")}
    sig = np.zeros((N, len(controller.signal_names)))
    cstate = controller.initial_state()
    if use_compiled:
        done = affine_loop(N, Ts, n_sub, plant_kind, plant.params, sp, dp, noise, dist, ref,
                           controller.kind, controller.params(), cstate, delay, v_init, s,
                           controller.uses_oracle, o["x"], o["xdot"], o["y"], o["u"],
                           o["v"], o["f"], sig)
    else:
        done, s = _affine_loop_py(plant, controller, cstate, N, Ts, n_sub, sp, dp, noise,
                                  dist, ref, delay, v_init, s, o, sig)
    result = SimulationResult(
        t=t, reference=ref[:, 0, :].reshape(shape).copy(),
        **{n: o[n].reshape(shape) for n in ("x", "xdot", "y", "u", "v")},
        actuator_force=np.full(shape, np.nan), external_force=o["f"].reshape(shape),
        signals={n: sig[:, i] for i, n in enumerate(controller.signal_names)},
        params={"plant": _describe(plant), "controller": _describe(controller),
                "sensor": _describe(sensor), "dac": _describe(dac), "Ts": Ts, "n_sub": n_sub,
                "delay": delay, "engine": "compiled" if use_compiled else "python"},
        seed=seed, version=piezodob.__version__,
    )
    return _finish(result, done, s)


def _affine_loop_py(plant, controller, cstate, N, Ts, n_sub, sp, dp, noise, dist, ref, delay,
                    v_init, s, o, sig) -> tuple[int, np.ndarray]:
    """The Python path of the affine loop (same steps as ``fast_affine.affine_loop``);
    returns the ticks completed and the final state."""
    m, order = plant.n_coords, plant.order
    zero = np.zeros(m)
    y = np.empty(m)
    u = np.zeros(m)
    oracle = np.full(order * m + m, np.nan)
    v_pending = v_init
    dt = Ts / n_sub
    for k in range(N):
        tk = k * Ts
        if not np.all(np.isfinite(s)):
            return k, s
        for i in range(m):
            y[i] = quantize(s[i] + noise[k, i], sp)
        d_row = dist[min(k, dist.shape[0] - 1)]
        d_k = d_row[0, 0]
        if controller.uses_oracle:
            oracle[: order * m] = s
            oracle[order * m :] = d_k
        controller.step(cstate, k, y, ref[k], oracle, u, sig[k])
        if not np.all(np.isfinite(u)):
            return k, s
        v_cmd = np.array([quantize(ui, dp) for ui in u])
        if delay:
            v_app, v_pending = v_pending, v_cmd
        else:
            v_app = v_cmd
        o["x"][k], o["xdot"][k], o["y"][k], o["u"][k], o["v"][k], o["f"][k] = (
            s[:m], s[m : 2 * m] if order > 1 else zero, y, u, v_app, d_k)
        for j in range(n_sub):
            s = _rk4_affine(plant, tk + j * dt, s, dt, v_app, d_row[j])
    return N, s
