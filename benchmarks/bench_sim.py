"""Benchmark of the sampled-data simulator (the C engine) against python-control; prints one
JSON object.

Case (the paper's Fig. 13, scenario ``force-dob-on`` as ``piezodob reproduce`` runs it):
``PiezoActuator()`` (Bouc–Wen truth + 7 creep lags, 11 continuous states), 1 kHz,
``n_sub = 10``, default ``Sensor()`` (1 nm RMS noise, 16-bit ADC) and ``DAC()`` (16 bits
over -20…120 V) -- the scenario's ``[bench]`` via ``bench_from``, which is exactly that
bench --, reference ``MultiSine(150e-6, [120e-6], [3.0])`` (150 + 120 sin 3t µm), force
``SwitchedForce(3.0, 25.0, 50.0, rise_time=0.1)`` (3 N from 25 s to 50 s; both read
from the scenario file with ``reference_of``/``force_of`` of
``piezodob.experiments.runner``), 75 s, controller
``build_controller("mdob-smc", model, Ts=1e-3)`` with ``model = fit_pi(v, x, 10).model``
identified on ``decreasing_triangle(-20, 120, 10, 2.0, 1e-3)`` and
``BoucWenHysteresis().apply(v)``.  The force depends on time only, so ``simulate``'s
default ``integrator="auto"`` advances the mechanics and the creep exactly over each
period (``params["integrator"] == "exact"``).

Keys
----
control_steps_per_s
    Controller updates (ticks) per wall-clock second of ``piezodob.sim.simulate`` on
    the full Fig. 13 loop: 75 s of simulated time (75 000 ticks; 10 s with
    ``--quick``), median of repeats.  End to end: the reference evaluation, the noise
    draw, building the bench (the period matrices are cached on the plant after the
    first call), the compiled loop and building the ``SimulationResult`` (full record)
    are all inside the timing.  Target: >= 4e6 (aim 7e6).
control_steps_per_s_rk4
    The same loop with ``integrator="rk4"`` (``n_sub`` RK4 sub-steps per period, what a
    contact force needs).
real_time_factor
    Simulated seconds per wall-clock second (``control_steps_per_s * Ts``).
n_ticks, median_seconds, repeats
    Ticks of the timed run, its median wall time [s] and the number of repeats.
engine, integrator
    ``params["engine"]`` (``"compiled"`` expected) and ``params["integrator"]``
    (``"exact"`` expected) of that run.
compile_seconds
    Wall time of the first short call (10 ticks) of ``simulate`` with the Fig. 13 case
    in this process, nothing subtracted, reported separately from the timings above.
    The engine is C built at install: nothing compiles at run time, so this is the
    first call's own setup (the exact period matrices of the plant, the first
    allocations), not a compilation.
compile_seconds_cold
    A first-run probe in a fresh child process, timed in the child after its imports:
    (1) ``run_identification`` of the built-in ``identification`` scenario (quick
    timing, as ``piezodob reproduce --quick`` runs it, on its bench from ``bench_from``:
    three open-loop runs with ``OpenLoop``, the PI fit, the validation report, the loop
    widths), then (2) each built-in controller (``CONTROLLERS``) built around the
    identified model and run for 10 ticks of the Fig. 13 loop: everything a first
    ``piezodob reproduce`` needs before its simulations.  (With the numba engine this
    was the cold compilation, 26–32 s.)  Target: <= 5 s.
compile_cold_identification_seconds, compile_cold_controllers_seconds
    The two parts (1) and (2) of ``compile_seconds_cold``.
compile_cold_process_seconds
    Wall time of that whole child process, seen from the parent: interpreter start,
    imports (numpy, scipy, matplotlib's pieces piezodob imports, piezodob; not
    python-control) and the probe.
reproduce_quick_seconds_cold
    Wall time of ``piezodob.report.reproduce.reproduce(tmpdir, quick=True)`` (every
    scenario, metrics, traces, figures, report; default workers) in a fresh child
    process, timed in the child around the call (its imports excluded).
reproduce_quick_seconds_warm
    The same call again in a second fresh child process (the operating system's file
    cache warm; nothing else is cached between processes).
simulate_fixed_cost_s
    The fixed cost of one ``simulate()`` call: median wall time of a 1-tick run of the
    Fig. 13 case (mdob-smc, default bench, the Fig. 13 force), after warm-up, over many
    repeats (201; 51 with ``--quick``).  Target: <= 1e-4 s.
batch_steps_per_s_1, batch_steps_per_s_2
    Throughput of ``piezodob.sim.simulate_batch`` (ticks per wall-clock second summed
    over the runs: ``K * N / wall``) with ``threads=1`` and ``threads=2``: ``K = 256``
    runs (32 with ``--quick``) of 10 s (``N = 10 000`` ticks) of mdob-smc (one
    controller, shared) on plant variants ``PiezoActuator(m, c, k)`` with ``m``, ``c``,
    ``k`` each ``U(0.8, 1.2)`` times the default (``default_rng(20240)``), noise seeds
    ``0..K-1``, the Fig. 13 reference and force (zero over 0–10 s), default sensor and
    DAC, metrics only.  End to end (noise draws, bench stacking, the threads); the
    plants are built once and each call is warmed up once before timing (so their
    period matrices are cached).  Median of repeats, the two thread counts timed
    alternately in one process so that machine noise hits both alike.
batch_thread_speedup
    ``batch_steps_per_s_2 / batch_steps_per_s_1``.  Target: >= 1.7 (on 2 idle cores).
batch_runs, batch_n_ticks, batch_repeats
    ``K``, ``N`` and the repeats of the batch timing.
thread_speedup_pure_compute
    The same ratio for pure compiled arithmetic without the GIL (a scalar ``sin`` loop
    in four chunks on 1 and 2 threads): what the machine's two cores allow.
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
    the noise off in both: ours with ``Sensor.ideal()`` (no noise, no ADC) and
    ``integrator="rk4"`` (the python-control version integrates with RK4 too, so the
    comparison is like for like), the python-control version reading the true
    position; both with the same ``DAC()`` and controller (mdob-smc).
max_abs_difference_um_exact
    The same against our default (exact) integrator: the difference is then the RK4
    truncation error of the python-control version (plus the exact path's quadratic
    hold of the force, zero here).  With ``n_sub = 10`` that error is ~1e-5 µm (~10 pm)
    in open-loop terms, the fast mechanical pole (~1500 /s, ``h lambda ~ 0.15``) being
    the limit; it falls as ``h^4`` (the exact run agrees with ``n_sub = 100`` RK4 to
    ~1e-9 µm, codes identical).  In the closed loop that error occasionally moves a
    command across a DAC rounding boundary (a few ticks after ~1.2 s here); one LSB
    (2.1 mV) then shows as a few 1e-4 µm: see ``max_abs_difference_v_exact``.
max_abs_difference_v
    Max difference of the applied (held) voltage [V], ours with ``"rk4"`` (0 expected:
    the same DAC codes).
max_abs_difference_v_exact
    The same with our exact integrator (0 or a DAC LSB, 2.1 mV; see above).
compare_window_s
    The compared window ``[0, T)`` [s].  The force switches on at 25 s, so it is
    zero there (its evaluation still runs in both).
affine_control_steps_per_s
    Ticks per second of ``simulate`` on the XY stage (``xy_stage()``, compiled engine
    of ``piezodob.sim.affine``, ``LinearFeedback(kp=2e5, ki=2e7, n_coords=2)``, constant
    reference, no disturbance, ideal sensor and DAC), 10 s of simulated time, end to
    end, median of repeats.
record_bytes_per_tick
    Bytes per tick of a full record for mdob-smc: ``8 * (CHANNELS.size + n_signals)``
    (``piezodob.sim.piezo.CHANNELS``, ``len(ctrl.signal_names)``); ``t`` and the
    reference (8 B each) are not counted.  Checked against the arrays of a real run.
record_decimated_bytes_per_tick
    The same with ``record=["x", "v"], decimate=10``: ``8 * 2 / 10``; checked likewise.
controllers
    Per built-in piezo controller (``CONTROLLERS``: ``ff``, ``pid-ff``, ``smc``,
    ``dob-smc``, ``mdob-smc``, ``adrc-ff``, built by ``build_controller(name, model)``
    as the scenarios build them): ``closed_loop_steps_per_s`` of the same Fig. 13
    closed loop (20 s, 2 s with --quick; end to end through ``simulate``, median of
    repeats; target >= 3e6 each), and ``step_us``, the controller's own step cost in
    microseconds, measured by ``piezodob._c._control.step_loop``, the C step called 2e5
    times in C on a synthetic measurement ``y = [value, valid = 1]`` (target < 5 us).
targets
    The targets above.

python-control version
----------------------
A discrete-time ``control.nlsys(updfcn, outfcn, dt=Ts, ...)`` whose state is
``[plant state (11), Bouc–Wen h, previous voltage, controller state]`` and whose input
is the reference and its two derivatives.  ``updfcn(t, x, u)`` does, in Python, what
one tick of the loop does: read the position (no noise, no quantization; ``y = [x,
1]``), call the controller's ``step`` (the same C kernel), clip and quantize with
the DAC, advance the Bouc–Wen state across the voltage jump
(``bw_advance``/``bw_position``), then integrate the whole continuous state (mechanics
*and* the 7 creep lags, as ODEs) over the period with 10 classical RK4 steps, numpy
arithmetic between the stages.  The right-hand side :func:`plant_rhs` is plain Python
(it calls piezodob's ``force_eval``, the C kernel), as a python-control user reusing
the project's model code would write it.  It is written here rather than taken from
``piezodob.plants.piezo.piezo_rhs`` because that kernel covers the mechanics only: the
loop solves the creep lags exactly, and ``piezo_rhs`` leaves their derivatives
unwritten.  ``outfcn`` returns position and velocity.  It is run by
``control.input_output_response(sys, T, U, X0)``.  ``updfcn`` works on a copy of the
state: ``input_output_response`` keeps a reference to every state it is given.

(Until the engine was C, the right-hand side was compiled with numba, which made the
python-control side somewhat faster; the ratio measures the per-tick Python loop, the
kernel dispatch and the interpreted right-hand side a python-control user has.)
The timing is end to end, as for ``simulate`` (building the ``nlsys``,
evaluating the reference, ``input_output_response``).

Semantics and the difference
----------------------------
For a discrete-time system python-control evaluates, at each ``t_k``, the output
``y_k = outfcn(t_k, x_k, u_k)`` *before* the update ``x_{k+1} = updfcn(t_k, x_k,
u_k)``.  That is exactly what ``simulate`` records (the state at ``t_k^-``, before the
period's integration), so the trajectories line up tick for tick with no shift.  With
``integrator="rk4"`` the one semantic difference left is the creep: ``simulate`` solves
the linear lags exactly and feeds the RK4 stages the static position at the stage
times, while the python-control version integrates the lags with RK4 together with the
mechanics.  With ``tau_min = 10 ms`` and sub-steps of 0.1 ms the RK4 truncation error
of the lags is of order ``(dt/tau)^5`` relative, so ``max_abs_difference_um`` is at the
femtometre level; the DAC codes (``max_abs_difference_v``) come out identical.  Against
the exact integrator the difference is the RK4 error of the mechanics as well
(``max_abs_difference_um_exact``: ~1e-5 µm, or a few 1e-4 µm once a DAC code flips;
see that key).

Run: ``python benchmarks/bench_sim.py [--quick]``.  Internal modes (child processes):
``--compile-probe`` and ``--reproduce-probe DIR``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING, Any

import numpy as np

from _timing import median_time
from piezodob._c import _control, _core, _piezo, _truth
from piezodob.control.basic import LinearFeedback
from piezodob.experiments.bench import bench_from
from piezodob.experiments.config import load_scenario
from piezodob.experiments.registry import CONTROLLERS, build_controller
from piezodob.experiments.runner import force_of, reference_of
from piezodob.hysteresis import fit_pi
from piezodob.hysteresis.boucwen import BoucWenHysteresis
from piezodob.hysteresis.creep import CREEP_HEADER
from piezodob.hysteresis.signals import decreasing_triangle
from piezodob.plants.examples import xy_stage
from piezodob.plants.piezo import PiezoActuator
from piezodob.sim import DAC, Constant, Sensor, simulate, simulate_batch
from piezodob.sim.piezo import CHANNELS

if TYPE_CHECKING:
    import control

SCENARIO = "force-dob-on"
CONTROLLER = "mdob-smc"
BATCH_SEED = 20240  # plant variants of the batch timing
BATCH_DURATION = 10.0
TARGETS = {
    "control_steps_per_s": 4e6,
    "control_steps_per_s_aim": 7e6,
    "controllers_closed_loop_steps_per_s": 3e6,
    "controller_step_us": 5.0,
    "compile_seconds_cold": 5.0,
    "simulate_fixed_cost_s": 1e-4,
    "batch_thread_speedup": 1.7,
    "python_control_ratio": 100,
}


def _identified_model() -> Any:
    _, v = decreasing_triangle(-20, 120, 10, 2.0, 1e-3)
    x = BoucWenHysteresis().apply(v)
    return fit_pi(v, x, 10).model


def _build_case() -> dict:
    """The Fig. 13 loop as the ``force-dob-on`` scenario runs it (model as before)."""
    data = load_scenario(SCENARIO).timed(False)
    bench = bench_from(data.get("bench", {}))
    if (bench.plant, bench.sensor, bench.dac) != (PiezoActuator(), Sensor(), DAC()):
        raise RuntimeError(f"the {SCENARIO} bench is no longer the default one: {bench}")
    model = _identified_model()
    return {
        "plant": bench.plant,
        "bench": bench,
        "controller": build_controller(CONTROLLER, model, Ts=bench.Ts,
                                       observer_on=data.get("observer", {}).get("on", 0.0),
                                       gains=data.get("gains")),
        "reference": reference_of(data),
        "force": force_of(data),
        "duration": float(data["duration"]),
        "model": model,
        "Ts": bench.Ts,
        "n_sub": bench.n_sub,
    }


def _run(case: dict, duration: float, ctrl: object = None, **kw) -> Any:
    """One run of the case end to end through ``simulate`` (the scenario's bench)."""
    bench_kw = case["bench"].kwargs() | kw
    return simulate(case["plant"], case["controller"] if ctrl is None else ctrl,
                    case["reference"], duration, force=case["force"], **bench_kw)


def _first_call_seconds(case: dict) -> float:
    t0 = time.perf_counter()
    _run(case, 10 * case["Ts"])
    return time.perf_counter() - t0


# --- cold-cache child processes ---------------------------------------------------------
def _child(args: list[str]) -> tuple[dict, float]:
    """Run this file with ``args`` in a fresh child process; its last stdout line (JSON)
    and the child's wall time seen from here."""
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, __file__, *args], capture_output=True,
                         text=True, check=False)
    wall = time.perf_counter() - t0
    if out.returncode != 0:
        raise RuntimeError(f"child {args} failed ({out.returncode}):\n{out.stderr[-4000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1]), wall


def _compile_probe() -> dict:
    """Child: the identification of ``reproduce --quick`` and 10 ticks of every built-in
    controller on the Fig. 13 loop; times of the two parts [s]."""
    from piezodob.experiments.identification import run_identification

    t0 = time.perf_counter()
    ident = load_scenario("identification").timed(True)
    outcome = run_identification(ident, bench_from(ident.get("bench", {})))
    t1 = time.perf_counter()
    data = load_scenario(SCENARIO).timed(False)
    bench = bench_from(data.get("bench", {}))
    for name in CONTROLLERS:
        ctrl = build_controller(name, outcome.model, Ts=bench.Ts)
        simulate(bench.plant, ctrl, reference_of(data), 10 * bench.Ts, force=force_of(data),
                 **bench.kwargs())
    t2 = time.perf_counter()
    return {"identification": t1 - t0, "controllers": t2 - t1, "total": t2 - t0}


def _reproduce_probe(out_dir: str) -> dict:
    """Child: ``reproduce(out_dir, quick=True)`` [s] (imports excluded)."""
    from piezodob.report.reproduce import reproduce

    t0 = time.perf_counter()
    reproduce(out_dir, quick=True)
    return {"total": time.perf_counter() - t0}


def _cold_runs() -> dict[str, float]:
    """The first-run probe and ``reproduce --quick`` in fresh processes."""
    out: dict[str, float] = {}
    probe, wall = _child(["--compile-probe"])
    out["compile_seconds_cold"] = probe["total"]
    out["compile_cold_identification_seconds"] = probe["identification"]
    out["compile_cold_controllers_seconds"] = probe["controllers"]
    out["compile_cold_process_seconds"] = wall
    with tempfile.TemporaryDirectory(prefix="bench_sim_reproduce_") as rep_dir:
        cold, _ = _child(["--reproduce-probe", os.path.join(rep_dir, "cold")])
        warm, _ = _child(["--reproduce-probe", os.path.join(rep_dir, "warm")])
    out["reproduce_quick_seconds_cold"] = cold["total"]
    out["reproduce_quick_seconds_warm"] = warm["total"]
    return out


# --- the python-control version ---------------------------------------------------------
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
    f = k * x_s - _piezo.force_eval(ftab, t, s[0], s[1]) - c * s[1] - k * s[0]
    out[0] = s[1]
    out[1] = f / m
    out[2] = 0.0
    out[3] = 0.0


def python_control_version(case: dict) -> tuple[control.NonlinearIOSystem, np.ndarray]:
    """The loop as a discrete-time ``control.nlsys`` and its initial state."""
    import control

    plant, ctrl, dac = case["plant"], case["controller"], case["bench"].dac
    if plant.second_mode is not None or plant.creep is None or plant.pi_truth is not None:
        raise ValueError("this benchmark's python-control plant has a Bouc–Wen truth, creep "
                         "and no second mode")
    ts, n_sub = case["Ts"], case["n_sub"]
    m, c, k = plant.m, plant.c, plant.k
    n = plant.creep.n_modes
    cp = plant.creep.as_array()
    inv_tau = 1.0 / cp[CREEP_HEADER:CREEP_HEADER + n]
    cw = cp[CREEP_HEADER + n:CREEP_HEADER + 2 * n].copy()
    w = cp[CREEP_HEADER + 2 * n:CREEP_HEADER + 3 * n].copy()
    bwp, ftab = plant.bw_array(), case["force"].table()
    dac_p = dac.array(plant.v_min, plant.v_max)
    s0, h0 = plant.rest_state(0.0)
    c0 = ctrl.initial_state()
    ns, nc = s0.size, c0.size
    dt = ts / n_sub
    # scratch arrays of the controller interface: y = [value, valid]
    y = np.array([0.0, 1.0])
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
        y[0] = s[0]  # ideal sensor, always valid
        ref[:, 0] = u
        ctrl.step(cstate, round(t / ts), y, ref, oracle, u_out, sig)  # cstate in place
        v = _piezo.quantize(u_out[0], dac_p)
        h = _truth.bw_advance(xn[ns], v_prev, v, bwp)
        x_h = _truth.bw_position(v, h, bwp)
        for j in range(n_sub):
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
    sys_pc = control.nlsys(updfcn, outfcn, dt=ts, states=states,
                           inputs=["xd", "xd_dot", "xd_ddot"], outputs=["x", "xdot"],
                           name="piezo_loop")
    x0 = np.concatenate([s0, [h0, 0.0], c0])
    return sys_pc, x0


def _run_python_control(case: dict, n_ticks: int) -> control.TimeResponseData:
    import control

    sys_pc, x0 = python_control_version(case)
    T = np.arange(n_ticks) * case["Ts"]
    U = case["reference"].evaluate(T)[:, :, 0].T  # (3, N): x_d, x_d', x_d''
    return control.input_output_response(sys_pc, T, U, x0)


def _python_control_comparison(case: dict, duration: float, repeats: int) -> dict:
    import control

    ts = case["Ts"]
    n_ticks = round(duration / ts)
    _run_python_control(case, 10)  # warm-up: JIT of plant_rhs, first-call paths
    t_pc = median_time(lambda: _run_python_control(case, n_ticks), repeats)
    pc = _run_python_control(case, n_ticks)
    ours = _run(case, duration, sensor=Sensor.ideal(), integrator="rk4")
    ours_exact = _run(case, duration, sensor=Sensor.ideal())
    if ours.params["integrator"] != "rk4" or ours_exact.params["integrator"] != "exact":
        raise RuntimeError("unexpected integrators: "
                           f"{ours.params['integrator']}, {ours_exact.params['integrator']}")
    ns = case["plant"].n_state
    dx = np.max(np.abs(ours.x - pc.outputs[0]))
    dx_exact = np.max(np.abs(ours_exact.x - pc.outputs[0]))
    # the state at t_{k+1} holds v_k
    dv = np.max(np.abs(ours.v[:-1] - pc.states[ns + 1, 1:]))
    dv_exact = np.max(np.abs(ours_exact.v[:-1] - pc.states[ns + 1, 1:]))
    return {"python_control_steps_per_s": n_ticks / t_pc,
            "python_control_n_ticks": n_ticks,
            "python_control_median_seconds": t_pc,
            "control_package_version": control.__version__,
            "max_abs_difference_um": float(dx) * 1e6,
            "max_abs_difference_um_exact": float(dx_exact) * 1e6,
            "max_abs_difference_v": float(dv),
            "max_abs_difference_v_exact": float(dv_exact),
            "compare_window_s": duration}


# --- controllers ------------------------------------------------------------------------
def _controller_costs(case: dict, duration: float, repeats: int) -> dict[str, dict]:
    """Per built-in piezo controller: closed-loop control steps/s and the step cost [us]."""
    out = {}
    ref = np.array([[150e-6], [0.0], [0.0]])
    n_steps = 200_000
    n_ticks = round(duration / case["Ts"])
    for name in CONTROLLERS:
        ctrl = build_controller(name, case["model"], Ts=case["Ts"])
        run = lambda ctrl=ctrl: _run(case, duration, ctrl)  # noqa: E731
        run()
        t_loop = median_time(run, repeats)
        args = (ctrl.kind, np.asarray(ctrl.params(), dtype=np.float64),
                np.array(ctrl.initial_state(), dtype=np.float64), n_steps, ref.ravel(), 1e-6,
                np.empty(1), np.empty(len(ctrl.signal_names)))
        t_step = median_time(lambda args=args: _control.step_loop(*args), repeats)
        out[name] = {"closed_loop_steps_per_s": n_ticks / t_loop,
                     "step_us": 1e6 * t_step / n_steps}
    return out


# --- batch ------------------------------------------------------------------------------
def _batch(case: dict, K: int, repeats: int) -> dict:
    """``simulate_batch`` throughput with 1 and 2 threads, timed alternately."""
    rng = np.random.default_rng(BATCH_SEED)
    base = case["plant"]
    f = rng.uniform(0.8, 1.2, size=(K, 3))
    plants = [dataclasses.replace(base, m=base.m * a, c=base.c * b, k=base.k * c)
              for a, b, c in f]
    ctrls = [case["controller"]] * K
    bench = case["bench"]
    n_ticks = round(BATCH_DURATION / bench.Ts)

    def run(threads: int) -> Any:
        return simulate_batch(plants, ctrls, case["reference"], BATCH_DURATION,
                              seeds=list(range(K)), Ts=bench.Ts, n_sub=bench.n_sub,
                              sensors=bench.sensor, dac=bench.dac, force=case["force"],
                              threads=threads)

    for threads in (1, 2):  # warm-up: compiled loop, period matrices of the plants
        res = run(threads)
    if bool(res.diverged.any()):
        raise RuntimeError("a batch run diverged")
    times: dict[int, list[float]] = {1: [], 2: []}
    for _ in range(repeats):
        for threads in (1, 2):
            t0 = time.perf_counter()
            run(threads)
            times[threads].append(time.perf_counter() - t0)
    r1 = K * n_ticks / statistics.median(times[1])
    r2 = K * n_ticks / statistics.median(times[2])
    return {"batch_steps_per_s_1": r1, "batch_steps_per_s_2": r2,
            "batch_thread_speedup": r2 / r1, "batch_runs": K, "batch_n_ticks": n_ticks,
            "batch_repeats": repeats, "thread_speedup_pure_compute": _pure_speedup(repeats)}


def _pure_speedup(repeats: int) -> float:
    """What two threads gain on this machine for pure compiled arithmetic without the
    GIL: four chunks of a scalar loop on 1 and on 2 threads (median of repeats)."""
    n = 5_000_000

    def chunks(threads: int) -> float:
        t0 = time.perf_counter()
        with ThreadPoolExecutor(threads) as pool:
            list(pool.map(lambda i: _core.spin(n, 0.1 * i), range(4)))
        return time.perf_counter() - t0

    t1 = statistics.median(chunks(1) for _ in range(repeats))
    t2 = statistics.median(chunks(2) for _ in range(repeats))
    return t1 / t2


# --- record sizes -----------------------------------------------------------------------
def _recorded_bytes(res: Any) -> int:
    arrays = [getattr(res, n) for n in CHANNELS.names()] + list(res.signals.values())
    return sum(a.nbytes for a in arrays)


def _record_sizes(case: dict) -> dict:
    """Bytes per tick of the record, from the layout, checked against real runs."""
    ctrl = case["controller"]
    full = 8 * (CHANNELS.size + len(ctrl.signal_names))
    kept, dec = ["x", "v"], 10
    decimated = 8 * len(kept) / dec
    n = 1000
    duration = n * case["Ts"]
    got_full = _recorded_bytes(_run(case, duration)) / n
    got_dec = _recorded_bytes(_run(case, duration, record=kept, decimate=dec)) / n
    if got_full != full or got_dec != decimated:
        raise RuntimeError(f"record sizes: layout says {full} / {decimated} B per tick, the "
                           f"runs have {got_full} / {got_dec}")
    return {"record_bytes_per_tick": full, "record_decimated_bytes_per_tick": decimated}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller sizes, fewer repeats")
    parser.add_argument("--fixed-cost-only", action="store_true",
                        help="only the fixed cost of a 1-tick simulate() (wall and CPU)")
    parser.add_argument("--compile-probe", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--reproduce-probe", metavar="DIR", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.compile_probe:  # child processes of _cold_runs (the name kept for
        # compare_revisions, which runs it on older numba revisions too)
        print(json.dumps(_compile_probe()))
        return
    if args.reproduce_probe:
        print(json.dumps(_reproduce_probe(args.reproduce_probe)))
        return

    case = _build_case()
    ts = case["Ts"]
    if args.fixed_cost_only:
        _run(case, ts)  # the kernels loaded
        load = os.getloadavg()[0]
        cpu0 = time.process_time()
        wall = median_time(lambda: _run(case, ts), 401)
        cpu = (time.process_time() - cpu0) / 401
        print(json.dumps({"simulate_fixed_cost_s": wall, "mean_cpu_per_call_s": cpu,
                          "load1_before": load}))
        return
    duration = 10.0 if args.quick else case["duration"]
    repeats = 3 if args.quick else 7
    pc_duration = 1.0 if args.quick else 2.0
    pc_repeats = 1 if args.quick else 3

    # first call in this process (cache load or compilation), reported separately
    compile_s = _first_call_seconds(case)
    cold = _cold_runs()

    n_ticks = round(duration / ts)
    res = _run(case, duration)
    t_ours = median_time(lambda: _run(case, duration), repeats)
    rate = n_ticks / t_ours
    _run(case, ts, integrator="rk4")
    rate_rk4 = n_ticks / median_time(lambda: _run(case, duration, integrator="rk4"), repeats)

    _run(case, ts)
    fixed = median_time(lambda: _run(case, ts), 51 if args.quick else 201)

    batch = _batch(case, 32 if args.quick else 256, repeats)
    pc = _python_control_comparison(case, pc_duration, pc_repeats)

    xy_ctrl = LinearFeedback(kp=2e5, ki=2e7, Ts=ts, n_coords=2)
    xy_run = lambda: simulate(xy_stage(), xy_ctrl, Constant([100e-6, 150e-6]), 10.0,  # noqa: E731
                              Ts=ts, n_sub=case["n_sub"], engine="compiled")
    xy_run()  # first call: the plant's setup
    affine_rate = round(10.0 / ts) / median_time(xy_run, repeats)

    print(
        json.dumps(
            {
                "control_steps_per_s": rate,
                "control_steps_per_s_rk4": rate_rk4,
                "real_time_factor": rate * ts,
                "n_ticks": n_ticks,
                "median_seconds": t_ours,
                "repeats": repeats,
                "engine": res.params["engine"],
                "integrator": res.params["integrator"],
                "compile_seconds": compile_s,
                **cold,
                "simulate_fixed_cost_s": fixed,
                **batch,
                "python_control_steps_per_s": pc["python_control_steps_per_s"],
                "python_control_ratio": rate / pc["python_control_steps_per_s"],
                **{k: v for k, v in pc.items() if k != "python_control_steps_per_s"},
                "affine_control_steps_per_s": affine_rate,
                **_record_sizes(case),
                "controllers": _controller_costs(case, 2.0 if args.quick else 20.0, repeats),
                "targets": TARGETS,
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
