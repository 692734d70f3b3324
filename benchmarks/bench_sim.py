"""Benchmark of the sampled-data simulator against python-control; prints one JSON object.

Case (the paper's Fig. 13 set-up): ``PiezoActuator()`` (Bouc–Wen truth + 7 creep
lags, 11 continuous states), 1 kHz, ``n_sub = 10`` RK4 sub-steps per period, default
``Sensor()`` (1 nm RMS noise, 16-bit ADC) and ``DAC()`` (16 bits over -20…120 V),
reference ``MultiSine(150e-6, [120e-6], [3.0])`` (150 + 120 sin 3t µm), force
``SwitchedForce(2.0, 25.0, 50.0, rise_time=0.1)``, controller
``InverseFeedforward(model, kp=0.5, ki=200.0)`` with ``model = fit_pi(v, x, 10).model``
identified on ``decreasing_triangle(-20, 120, 10, 2.0, 1e-3)`` and
``BoucWenHysteresis().apply(v)``.

Keys
----
control_steps_per_s
    Controller updates (ticks) per wall-clock second of ``piezodob.sim.simulate`` on
    75 s of simulated time (75 000 ticks; 10 s with ``--quick``), median of repeats.
    End to end: reference evaluation, noise draw, the compiled loop and building the
    ``SimulationResult`` are all inside the timing.  Target: >= 5e5.
real_time_factor
    Simulated seconds per wall-clock second (``control_steps_per_s * Ts``).
n_ticks, median_seconds, repeats
    Ticks of the timed run, its median wall time [s] and the number of repeats.
engine
    The engine ``simulate`` picked (``"compiled"`` expected).
compile_seconds
    Wall time of the first short call (10 ticks) of ``simulate`` in this (fresh)
    process, nothing subtracted, reported separately from the timings above.  The
    kernels use numba's on-disk cache (``cache=True``), so when a valid cache exists
    this is the *cache-load* time, not a compilation.  Kernels already run while
    building the case (Bouc–Wen, PI fit) are not included.
compile_cache_hit
    Whether that first call loaded ``piezo_loop`` from the numba cache (from the
    dispatcher's ``stats``; ``null`` if numba does not expose them).
compile_seconds_cold
    The same first call in a child process whose ``NUMBA_CACHE_DIR`` is an empty
    temporary directory: a real JIT compilation, independent of the cache state
    (the project's own cache is neither read nor written).
python_control_steps_per_s
    Ticks per second of the same loop written as a python-control user would
    (``python_control_version`` below), on 2 s of simulated time (1 s with
    ``--quick``), median of repeats.
python_control_ratio
    ``control_steps_per_s / python_control_steps_per_s``.  Target: >= 100.
python_control_n_ticks, python_control_median_seconds
    Ticks and median wall time [s] of the python-control run.
control_package_version
    Version of python-control used.
max_abs_difference_um
    Max ``|x_ours - x_python_control|`` [µm] over the python-control horizon, with
    the noise off in both: ours with ``Sensor.ideal()`` (no noise, no ADC), the
    python-control version reading the true position; both with the same ``DAC()``.
max_abs_difference_v
    Same for the applied (held) voltage [V].
compare_window_s
    The compared window ``[0, T)`` [s].  The force switches on at 25 s, so it is
    zero there (its evaluation still runs in both).
affine_control_steps_per_s
    Ticks per second of ``simulate`` on the XY stage (``xy_stage()``, compiled engine,
    ``LinearFeedback(kp=2e5, ki=2e7, n_coords=2)``, constant reference, no disturbance,
    ideal sensor and DAC), 10 s of simulated time, end to end, median of repeats.
controllers
    Per built-in piezo controller (``ff``, ``pid-ff``, ``smc``, ``dob-smc``,
    ``mdob-smc``, ``adrc-ff``, as the scenarios build them):
    ``closed_loop_steps_per_s`` of the same closed loop (20 s, 2 s with --quick),
    and ``step_us``, the controller's own step cost in microseconds, measured by a
    compiled loop calling it 2e5 times on a synthetic measurement (target < 5 us).
targets
    ``{"control_steps_per_s": 5e5, "python_control_ratio": 100}``.

python-control version
----------------------
A discrete-time ``control.nlsys(updfcn, outfcn, dt=Ts, ...)`` whose state is
``[plant state (11), Bouc–Wen h, previous voltage, controller state]`` and whose input
is the reference and its two derivatives.  ``updfcn(t, x, u)`` does, in Python, what
one tick of the loop does: read the position (no noise, no quantization), call the
controller's ``step`` (the same numba kernel), clip and quantize with the DAC, advance
the Bouc–Wen state across the voltage jump (``bw_advance``/``bw_position``), then
integrate the whole continuous state (mechanics *and* the 7 creep lags, as ODEs) over
the period with 10 classical RK4 steps, numpy arithmetic between the stages.  The
right-hand side :func:`plant_rhs` is model code compiled with numba (it calls
piezodob's ``force_eval``), as a python-control user reusing the project's model
code would have it; it is compiled (no disk cache) in a warm-up run before timing.
It is written here rather than taken from ``piezodob.plants.piezo.piezo_rhs`` because
that kernel now covers the mechanics only: the loop solves the creep lags exactly,
and ``piezo_rhs`` leaves their derivatives unwritten.  ``outfcn`` returns position and
velocity.  It is run by ``control.input_output_response(sys, T, U, X0)``.  ``updfcn``
works on a copy of the state: ``input_output_response`` keeps a reference to every
state it is given.

The comparison is conservative: a compiled right-hand side makes the python-control
side much faster than one written in numpy (a call from Python costs well under a
microsecond, a numpy version of the same right-hand side several), so the ratio
measures the per-tick Python loop and the kernel dispatch, not interpreted
arithmetic.  The timing is end to end, as for ``simulate`` (building the ``nlsys``,
evaluating the reference, ``input_output_response``).

Semantics and the difference
----------------------------
For a discrete-time system python-control evaluates, at each ``t_k``, the output
``y_k = outfcn(t_k, x_k, u_k)`` *before* the update ``x_{k+1} = updfcn(t_k, x_k,
u_k)``.  That is exactly what ``simulate`` records (the state at ``t_k^-``, before the
period's integration), so the trajectories line up tick for tick with no shift.  The
one semantic difference left is the creep: ``simulate`` solves the linear lags
exactly and feeds the RK4 stages the static position at the stage times, while the
python-control version integrates the lags with RK4 together with the mechanics.
With ``tau_min = 10 ms`` and sub-steps of 0.1 ms the RK4 truncation error of the lags
is of order ``(dt/tau)^5`` relative, so ``max_abs_difference_um`` is at the femtometre
level; the DAC codes (``max_abs_difference_v``) come out identical.

Run: ``python benchmarks/bench_sim.py [--quick]``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time

import numba
import numpy as np

import control
from _timing import median_time
from piezodob.control.basic import InverseFeedforward, LinearFeedback
from piezodob.control.compiled import controller_step
from piezodob.experiments.registry import CONTROLLERS, build_controller
from piezodob.hysteresis import fit_pi
from piezodob.hysteresis.boucwen import BoucWenHysteresis, bw_advance, bw_position
from piezodob.hysteresis.creep import CREEP_HEADER
from piezodob.hysteresis.signals import decreasing_triangle
from piezodob.plants.forces import SwitchedForce, force_eval
from piezodob.plants.general import xy_stage
from piezodob.plants.piezo import PiezoActuator
from piezodob.sim import DAC, Constant, MultiSine, Sensor, simulate
from piezodob.sim.components import quantize
from piezodob.sim.fast import piezo_loop

TS = 1e-3
N_SUB = 10


def _build_case() -> dict:
    _, v = decreasing_triangle(-20, 120, 10, 2.0, 1e-3)
    x = BoucWenHysteresis().apply(v)
    model = fit_pi(v, x, 10).model
    return {
        "plant": PiezoActuator(),
        "controller": InverseFeedforward(model, kp=0.5, ki=200.0, Ts=TS),
        "reference": MultiSine(150e-6, [120e-6], [3.0]),
        "force": SwitchedForce(2.0, 25.0, 50.0, rise_time=0.1),
        "model": model,
    }


def _run(case: dict, duration: float, **kw) -> object:
    return simulate(case["plant"], case["controller"], case["reference"], duration,
                    Ts=TS, n_sub=N_SUB, force=case["force"], **kw)


def _first_call_seconds(case: dict) -> float:
    t0 = time.perf_counter()
    _run(case, 10 * TS)
    return time.perf_counter() - t0


def _cold_compile_seconds() -> float:
    """First-call time in a child process with an empty numba cache directory."""
    with tempfile.TemporaryDirectory(prefix="bench_sim_numba_") as cache_dir:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache_dir}
        out = subprocess.run([sys.executable, __file__, "--first-call-probe"], env=env,
                             capture_output=True, text=True, check=True)
    return float(out.stdout.strip())


# --- the python-control version ---------------------------------------------------------
@numba.njit(error_model="numpy")  # no cache=True: nothing is written next to this file
def plant_rhs(t, s, x_h, m, c, k, inv_tau, cw, w, ftab, out):
    """Full right-hand side of the piezo (second mode absent): mechanics and creep lags.

    ``s = [x1, x1', x2, x2', z_0..z_{n-1}]``; ``x_h`` the Bouc–Wen position of the
    held voltage; ``X_s = x_h + sum c_k (z_k - w_k x_h)``, ``z_k' = (x_h - z_k)/tau_k``;
    ``m x1'' + c x1' + k x1 = k X_s - f_ext`` with piezodob's force kernel.
    """
    x_s = x_h
    for i in range(inv_tau.shape[0]):
        z = s[4 + i]
        x_s += cw[i] * (z - w[i] * x_h)
        out[4 + i] = (x_h - z) * inv_tau[i]
    f = k * x_s - force_eval(ftab, t, s[0], s[1]) - c * s[1] - k * s[0]
    out[0] = s[1]
    out[1] = f / m
    out[2] = 0.0
    out[3] = 0.0


def python_control_version(case: dict) -> tuple[control.NonlinearIOSystem, np.ndarray]:
    """The loop as a discrete-time ``control.nlsys`` and its initial state."""
    plant, ctrl = case["plant"], case["controller"]
    if plant.second_mode is not None or plant.creep is None:
        raise ValueError("this benchmark's python-control plant has creep and no second mode")
    m, c, k = plant.m, plant.c, plant.k
    n = plant.creep.n_modes
    cp = plant.creep.as_array()
    inv_tau = 1.0 / cp[CREEP_HEADER:CREEP_HEADER + n]
    cw = cp[CREEP_HEADER + n:CREEP_HEADER + 2 * n].copy()
    w = cp[CREEP_HEADER + 2 * n:CREEP_HEADER + 3 * n].copy()
    bwp, ftab = plant.bw_array(), case["force"].table()
    dac_p = DAC().array(plant.v_min, plant.v_max)
    s0, h0 = plant.rest_state(0.0)
    c0 = ctrl.initial_state()
    ns, nc = s0.size, c0.size
    dt = TS / N_SUB
    # scratch arrays of the controller interface
    y = np.empty(1)
    ref = np.zeros((3, 1))
    oracle = np.full(3, np.nan)
    u_out = np.empty(1)
    sig = np.empty(len(ctrl.signal_names))

    def rhs(t: float, s: np.ndarray, x_h: float) -> np.ndarray:
        d = np.empty_like(s)
        plant_rhs(t, s, x_h, m, c, k, inv_tau, cw, w, ftab, d)
        return d

    def updfcn(t, x, u, params):
        xn = np.array(x, dtype=np.float64)  # copy: the caller keeps x
        s = xn[:ns]
        cstate = xn[ns + 2:]
        v_prev = xn[ns + 1]
        y[0] = s[0]  # ideal sensor
        ref[:, 0] = u
        ctrl.step(cstate, round(t / TS), y, ref, oracle, u_out, sig)  # cstate in place
        v = quantize(u_out[0], dac_p)
        h = bw_advance(xn[ns], v_prev, v, bwp)
        x_h = bw_position(v, h, bwp)
        for j in range(N_SUB):
            tj = t + j * dt
            k1 = rhs(tj, s, x_h)
            k2 = rhs(tj + 0.5 * dt, s + 0.5 * dt * k1, x_h)
            k3 = rhs(tj + 0.5 * dt, s + 0.5 * dt * k2, x_h)
            k4 = rhs(tj + dt, s + dt * k3, x_h)
            s[:] = s + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        xn[ns] = h
        xn[ns + 1] = v
        return xn

    def outfcn(t, x, u, params):
        return x[:2]

    states = (["x1", "x1dot", "x2", "x2dot"] + [f"z{i}" for i in range(ns - 4)]
              + ["h", "v_prev"] + [f"c{i}" for i in range(nc)])
    sys_pc = control.nlsys(updfcn, outfcn, dt=TS, states=states,
                           inputs=["xd", "xd_dot", "xd_ddot"], outputs=["x", "xdot"],
                           name="piezo_loop")
    x0 = np.concatenate([s0, [h0, 0.0], c0])
    return sys_pc, x0


def _run_python_control(case: dict, n_ticks: int) -> control.TimeResponseData:
    sys_pc, x0 = python_control_version(case)
    T = np.arange(n_ticks) * TS
    U = case["reference"].evaluate(T)[:, :, 0].T  # (3, N): x_d, x_d', x_d''
    return control.input_output_response(sys_pc, T, U, x0)


@numba.njit(cache=True)
def _step_loop(kind: int, p: np.ndarray, s: np.ndarray, n: int, ref: np.ndarray,
               y_amp: float, u: np.ndarray, sig: np.ndarray) -> float:
    """``n`` controller ticks on a synthetic measurement; the controller's own cost."""
    y = np.empty(1)
    oracle = np.full(3, np.nan)
    acc = 0.0
    for k in range(n):
        y[0] = ref[0, 0] + y_amp * math.sin(1e-3 * k)
        controller_step(kind, p, s, k, y, ref, oracle, u, sig)
        acc += u[0]
    return acc


def _controller_costs(case: dict, duration: float, repeats: int) -> dict[str, dict]:
    """Per built-in piezo controller: closed-loop control steps/s and the step cost [us]."""
    out = {}
    ref = np.array([[150e-6], [0.0], [0.0]])
    n_steps = 200_000
    for name in CONTROLLERS:
        ctrl = build_controller(name, case["model"], Ts=TS)
        run = lambda ctrl=ctrl: simulate(case["plant"], ctrl, case["reference"], duration,  # noqa: E731
                                         force=case["force"], Ts=TS, n_sub=N_SUB)
        run()
        t_loop = median_time(run, repeats)
        args = (ctrl.kind, ctrl.params(), ctrl.initial_state(), n_steps, ref, 1e-6,
                np.empty(1), np.empty(len(ctrl.signal_names)))
        _step_loop(*args)
        t_step = median_time(lambda args=args: _step_loop(*args), repeats)
        out[name] = {"closed_loop_steps_per_s": round(duration / TS) / t_loop,
                     "step_us": 1e6 * t_step / n_steps}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller sizes, fewer repeats")
    parser.add_argument("--first-call-probe", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()

    case = _build_case()
    if args.first_call_probe:  # child process of _cold_compile_seconds
        print(_first_call_seconds(case))
        return
    duration = 10.0 if args.quick else 75.0
    repeats = 3 if args.quick else 7
    pc_duration = 1.0 if args.quick else 2.0
    pc_repeats = 1 if args.quick else 3

    # first call in this fresh process (cache load or compilation), reported separately
    compile_s = _first_call_seconds(case)
    stats = getattr(piezo_loop, "stats", None)
    cache_hit = None if stats is None else sum(stats.cache_hits.values()) > 0
    compile_cold_s = _cold_compile_seconds()

    n_ticks = round(duration / TS)
    engine = _run(case, duration).params["engine"]
    t_ours = median_time(lambda: _run(case, duration), repeats)

    pc_ticks = round(pc_duration / TS)
    _run_python_control(case, 10)  # warm-up: JIT of plant_rhs, first-call paths
    t_pc = median_time(lambda: _run_python_control(case, pc_ticks), pc_repeats)
    pc = _run_python_control(case, pc_ticks)
    ours = _run(case, pc_duration, sensor=Sensor.ideal())
    ns = case["plant"].n_state
    dx = np.max(np.abs(ours.x - pc.outputs[0]))
    # the state at t_{k+1} holds v_k
    dv = np.max(np.abs(ours.v[:-1] - pc.states[ns + 1, 1:]))

    xy_ctrl = LinearFeedback(kp=2e5, ki=2e7, Ts=TS, n_coords=2)
    xy_run = lambda: simulate(xy_stage(), xy_ctrl, Constant([100e-6, 150e-6]), 10.0,  # noqa: E731
                              Ts=TS, n_sub=N_SUB, engine="compiled")
    xy_run()  # first call: cache load or compilation
    affine_rate = round(10.0 / TS) / median_time(xy_run, repeats)

    rate = n_ticks / t_ours
    pc_rate = pc_ticks / t_pc
    print(
        json.dumps(
            {
                "control_steps_per_s": rate,
                "real_time_factor": rate * TS,
                "n_ticks": n_ticks,
                "median_seconds": t_ours,
                "repeats": repeats,
                "engine": engine,
                "compile_seconds": compile_s,
                "compile_cache_hit": cache_hit,
                "compile_seconds_cold": compile_cold_s,
                "python_control_steps_per_s": pc_rate,
                "python_control_ratio": rate / pc_rate,
                "python_control_n_ticks": pc_ticks,
                "python_control_median_seconds": t_pc,
                "control_package_version": control.__version__,
                "max_abs_difference_um": float(dx) * 1e6,
                "max_abs_difference_v": float(dv),
                "compare_window_s": pc_duration,
                "affine_control_steps_per_s": affine_rate,
                "controllers": _controller_costs(case, 2.0 if args.quick else 20.0, repeats),
                "targets": {"control_steps_per_s": 5e5, "python_control_ratio": 100,
                            "controller_step_us": 5.0},
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
