"""Issue 25's staircase target, idea by idea: what each candidate fix of the residual
after a step gives on the default staircase and on a second one (prints JSON; nothing
is asserted).

Usage::

    python benchmarks/bench_staircase_ideas.py [--controller NAME ...] [--only PART ...]

The target (``bench_inverse_ff.py``): RMS <= 0.020 um over the run after 0.5 s, and
every step within +-10 nm (true position, held 10 ms) by 5 ms after its 20 ms
transition, i.e. 25 ms from its start, with ``--feedforward inverse-dynamics``.  Two
workloads, so that nothing is a fit to one staircase: ``default`` (the ``staircase``
scenario: 20 um steps, 30 -> 270 -> 30 um, 0.5 s dwell) and ``second`` (5-30 um steps
up and down between 100 and 180 um, 0.3 s dwell, the same 20 ms transitions; larger
steps from the bottom of the range saturate the amplifier in a 20 ms transition on
the default bench's 43 ms stage).  Per row and workload: RMS [nm], the slowest and
the median settling into +-10 nm [ms] and the settling of every step, whether the
target holds, CPU and wall time.

Parts (``--only``):

``models``
    The compensator's hysteresis model identified on other excitations (each on the
    bench in open loop, as ``piezodob identify`` does): the decreasing triangle (the
    default), random quasi-static reversals down to 0.5 V (200 of them), the decreasing
    triangle followed by the loop's own staircase voltage replayed quasi-statically
    (the minor loops a stepping stage makes); each classical with 10 and 20 operators
    and asymmetric (modified PI) with 10.
``oracle``
    The truth's hysteresis equal to the identified PI model (the compensator exact):
    what the same feedforward gives without the model-class error; and also without
    creep (which the transition's excursion of ``x_h`` drives too).
``bandwidth``
    The observer bandwidth raised: ``mdob-smc1``'s ``L`` (default 375 1/s) to 1000,
    2000 and 2900 (near ``pi / Ts``), ``adrc1-ff``'s ``omega_o`` (default 600 rad/s)
    to 1000, 1500 and 2500; the feedforward re-identified for each loop.
``scheduled``
    An experiment, not a library option: the observer bandwidth switched by the known
    reference -- the high value while the reference moves and for ``hold`` (5, 10, 20)
    ms after, the default in the dwell (a Python wrapper that passes the shared state to
    the two compiled laws; the observers keep their estimates in the state, so the
    switch is bumpless); the feedforward identified on the high-bandwidth loop.
``excursion``
    Per step of the feedforward run (the first controller): the net voltage step, how
    far the voltage overshoots its final value inside the transition (the stage's
    ``x_h = x + (c/k) x' + (m/k) x''``: with ``c/k`` = 43 ms a 20 um step in 20 ms needs
    ``x_h`` up to 80 um past ``x``, so every transition holds a reversal of the
    voltage), and the change across the transition (from just before it to 20 ms after
    its end) of the static model error ``H_truth(v) - H_model(v)`` on the run's own
    voltage (the truth's Bouc-Wen map without creep): the disturbance the loop must
    reject.  Medians and largest magnitudes.
``rise``
    The same workloads with slower transitions (20, 40, 60, 100 ms; the target then
    5 ms after each): whether the overshoot, rather than the small move after a
    reversal, sets the model error.
``metric``
    The default feedforward run's settling measured on the sampled, quantized
    position (what a controller's on-target rule reads) beside the true one.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from piezodob.control.base import KIND_PYTHON
from piezodob.control.shaping import Shaped
from piezodob.experiments.bench import Bench, bench_from
from piezodob.experiments.config import apply_overrides, gains_for, load_scenario
from piezodob.experiments.feedforward import FeedforwardSpec, feedforward_table
from piezodob.experiments.identification import _open_loop
from piezodob.experiments.metrics import tracking_metrics
from piezodob.experiments.registry import build_controller
from piezodob.experiments.runner import jsonable, model_for, reference_of, told_delay
from piezodob.experiments.scan_metrics import reference_metrics
from piezodob.hysteresis import (
    BoucWenHysteresis,
    decreasing_triangle,
    fit_pi,
    random_quasistatic,
)
from piezodob.hysteresis.base import PlayHysteresis
from piezodob.sim import simulate

_spec = importlib.util.spec_from_file_location(
    "bench_inverse_ff", Path(__file__).with_name("bench_inverse_ff.py"))
assert _spec is not None and _spec.loader is not None
_bif = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_bif)

TARGET_RMS_UM = _bif.TARGET_RMS_UM
TARGET_SETTLE_S = _bif.TARGET_SETTLE_S
#: the second staircase (module docstring)
SECOND = ["reference.levels_um=[100,105,115,145,135,165,160,130,120,150,180,170,140,110,100]",
          "reference.dwell=0.3", "duration=4.5"]
WORKLOADS = {"default": [], "second": SECOND}
PARTS = ("models", "oracle", "bandwidth", "scheduled", "excursion", "rise", "metric")
SPEC = FeedforwardSpec("inverse-dynamics")


class ScheduledL:
    """Two built-in controllers of one kind and one state layout (``hi`` and ``lo``),
    ``hi`` while the reference moves and ``hold`` ticks after, ``lo`` otherwise; its
    own state is the shared one plus the ticks since the reference last moved."""

    kind = KIND_PYTHON
    uses_oracle = False

    def __init__(self, lo: Any, hi: Any, hold: int) -> None:
        self.lo, self.hi, self.hold = lo, hi, hold
        self.signal_names = lo.signal_names
        self.Ts = lo.Ts

    def params(self) -> np.ndarray:
        """No compiled parameters (a Python controller)."""
        return np.zeros(0)

    def initial_state(self) -> np.ndarray:
        """The shared state, then the ticks since the reference moved (``inf``)."""
        return np.r_[self.lo.initial_state(), math.inf]

    def step(self, state: np.ndarray, k: int, y: np.ndarray, ref: np.ndarray,
             oracle: np.ndarray, u_out: np.ndarray, sig: np.ndarray) -> None:
        """One tick of ``hi`` or ``lo`` on the shared state."""
        moving = abs(ref[1, 0]) > 1e-12 or abs(ref[2, 0]) > 1e-9
        state[-1] = 0.0 if moving else state[-1] + 1.0
        law = self.hi if state[-1] <= self.hold else self.lo
        law.step(state[:-1], k, y, ref, oracle, u_out, sig)


def _setup(sets: list[str]) -> tuple[dict[str, Any], Bench, PlayHysteresis]:
    sc = apply_overrides(load_scenario("staircase"), sets)
    data = sc.timed(False)
    bench = bench_from(data.get("bench", {}), data.get("plant"))
    return data, bench, model_for(data, None, bench, sc.source, sc.folder)


def _summary(m: dict[str, Any], settle_s: float = TARGET_SETTLE_S) -> dict[str, Any]:
    out: dict[str, Any] = _bif._settling(m)
    each = [s["settling_time_abs_s"] * 1e3 for s in m.get("steps", {}).get("steps", [])]
    out["settling_each_ms"] = [round(x, 1) for x in each]
    out["meets_target"] = bool(m["rms_error_um"] <= TARGET_RMS_UM and each
                               and max(each) <= settle_s * 1e3)
    return out


def _ff_run(data: dict[str, Any], bench: Bench, model: PlayHysteresis, name: str,
            gains: dict[str, float] | None = None) -> tuple[Any, dict[str, Any]]:
    g = {**gains_for(data, name), **(gains or {})}
    table, _ = feedforward_table(SPEC, bench, model, name, reference_of(data),
                                 data["duration"], gains=g)
    return _bif._run({**data, "gains": {**data.get("gains", {}), name: g}}, bench, model,
                     name, table)


def _timed(fn: Callable[[], dict[str, Any]]) -> dict[str, Any]:
    w0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    out["wall_s"], out["cpu_s"] = time.perf_counter() - w0, time.process_time() - c0
    return out


def _both(fn: Callable[[dict[str, Any], Bench, PlayHysteresis], dict[str, Any]],
          setups: dict[str, Any]) -> dict[str, Any]:
    return {w: _timed(lambda s=s: fn(*s)) for w, s in setups.items()}


def _models(setups: dict[str, Any], names: list[str]) -> dict[str, Any]:
    data, bench, model0 = setups["default"]
    bl = replace(bench, delay=False)  # open loop: a voltage table
    lo, hi = bench.plant.v_min, bench.plant.v_max
    _, tri = decreasing_triangle(lo, hi, 10, 20.0, bench.Ts)
    _, rq = random_quasistatic(lo, hi, 200, 20.0, bench.Ts, np.random.default_rng(3),
                               min_amplitude=0.5)
    res, _ = _ff_run(data, bench, model0, names[0])
    v_loop = np.repeat(np.asarray(res.v, float).reshape(-1)[500:], 10)  # 10x slower
    excitations = {"decreasing triangle": tri, "random reversals >= 0.5 V": rq,
                   "triangle + the loop's staircase voltage, 10x slower":
                       np.r_[tri, v_loop]}
    out: dict[str, Any] = {}
    for label, v in excitations.items():
        va, ya = _open_loop(bl, v)
        for kind, n_ops in (("classical", 10), ("classical", 20), ("asymmetric", 10)):
            w0, c0 = time.perf_counter(), time.process_time()
            fit = fit_pi(va, ya, n_ops, model=kind)  # type: ignore[arg-type]
            row: dict[str, Any] = {"fit_rms_pct": fit.report.rms_error_pct,
                                   "fit_wall_s": time.perf_counter() - w0,
                                   "fit_cpu_s": time.process_time() - c0}
            for name in names:
                row[name] = _both(lambda d, b, _m, f=fit.model, n=name: _summary(
                    _ff_run(d, b, f, n)[1]), setups)
            out[f"{label}: {kind} {n_ops}"] = row
    return out


def _oracle(setups: dict[str, Any], names: list[str]) -> dict[str, Any]:
    def one(d: dict[str, Any], b: Bench, m: PlayHysteresis, n: str,
            creep: bool) -> dict[str, Any]:
        plant = replace(b.plant, pi_truth=m, **({} if creep else {"creep": None}))
        return _summary(_ff_run(d, replace(b, plant=plant), m, n)[1])
    return {f"{n}{'' if creep else ', no creep'}": _both(
        lambda d, b, m, n=n, creep=creep: one(d, b, m, n, creep), setups)
        for n in names for creep in (True, False)}


#: the observer-bandwidth gain of each controller the bandwidth parts vary: its name,
#: its default, the raised values
BANDWIDTH = {"mdob-smc1": ("L", 375.0, (1000.0, 2000.0, 2900.0)),
             "adrc1-ff": ("omega_o", 600.0, (1000.0, 1500.0, 2500.0))}


def _bandwidth(setups: dict[str, Any]) -> dict[str, Any]:
    return {f"{n} {key}={val:g}": _both(lambda d, b, m, n=n, key=key, val=val: _summary(
        _ff_run(d, b, m, n, {key: val})[1]), setups)
        for n, (key, _, values) in BANDWIDTH.items() for val in values}


def _scheduled_run(d: dict[str, Any], b: Bench, m: PlayHysteresis, name: str,
                   value: float, hold_ms: float) -> dict[str, Any]:
    ref, key = reference_of(d), BANDWIDTH[name][0]
    g, delay = gains_for(d, name), int(told_delay(d))
    high = {**g, key: value}
    table, _ = feedforward_table(SPEC, b, m, name, ref, d["duration"], gains=high)
    lo = Shaped(build_controller(name, m, Ts=b.Ts, delay=delay, gains=g), table)
    hi = Shaped(build_controller(name, m, Ts=b.Ts, delay=delay, gains=high), table)
    ctrl = ScheduledL(lo, hi, round(hold_ms * 1e-3 / b.Ts))
    res = simulate(b.plant, ctrl, ref, d["duration"], **b.kwargs())
    return _summary(tracking_metrics(res, {}, ref.peak_to_peak, ref))


def _scheduled(setups: dict[str, Any]) -> dict[str, Any]:
    return {f"{n} {key}={val:g} for {h:g} ms after each move, {low:g} in the dwell": _both(
        lambda d, b, m, n=n, val=val, h=h: _scheduled_run(d, b, m, n, val, h), setups)
        for n, (key, low, values) in BANDWIDTH.items() for val in values[1:]
        for h in (5.0, 10.0, 20.0)}


def _excursion_one(d: dict[str, Any], b: Bench, m: PlayHysteresis,
                   name: str) -> dict[str, Any]:
    res, _ = _ff_run(d, b, m, name)
    v = np.asarray(res.v, float).reshape(-1)
    err = (BoucWenHysteresis(b.plant.hysteresis).apply(v) - np.asarray(m.apply(v))) * 1e9
    ref = d["reference"]
    levels, n_dwell = np.asarray(ref["levels_um"], float), round(ref["dwell"] / b.Ts)
    n_rise, n_after = round(ref["rise_time"] / b.Ts), round((ref["rise_time"] + 0.02) / b.Ts)
    net, over, change = [], [], []
    for i in range(1, levels.size):
        i0 = i * n_dwell
        if i0 + n_after >= v.size:
            break
        s = math.copysign(1.0, levels[i] - levels[i - 1])
        seg, v_end = v[i0:i0 + n_rise + 1], v[i0 + n_after]
        net.append(v_end - v[i0 - 1])
        over.append(float(np.max(s * (seg - v_end))))
        change.append(err[i0 + n_after] - err[i0 - 1])
    k, c = b.plant.k, b.plant.c
    peak_speed = 1.875 * float(np.max(np.abs(np.diff(levels)))) / ref["rise_time"]  # um/s
    return {"net_step_v_median": float(np.median(np.abs(net))),
            "overshoot_v_median": float(np.median(over)), "overshoot_v_max": max(over),
            "model_error_change_nm_median": float(np.median(np.abs(change))),
            "model_error_change_nm_max": float(np.max(np.abs(change))),
            "lead_um_largest_step": c / k * peak_speed}


def _excursion(setups: dict[str, Any], names: list[str]) -> dict[str, Any]:
    return _both(lambda d, b, m: _excursion_one(d, b, m, names[0]), setups)


def _rise(setups: dict[str, Any], names: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for rise in (0.02, 0.04, 0.06, 0.1):
        sets = {w: _setup([*WORKLOADS[w], f"reference.rise_time={rise}"]) for w in setups}
        for n in names:
            out[f"{n}, rise_time {rise * 1e3:g} ms"] = _both(
                lambda d, b, m, n=n, rise=rise: {
                    **_summary(_ff_run(d, b, m, n)[1], rise + 0.005),
                    **_excursion_one(d, b, m, n)}, sets)
    return out


def _metric(setups: dict[str, Any], names: list[str]) -> dict[str, Any]:
    def one(d: dict[str, Any], b: Bench, m: PlayHysteresis, n: str) -> dict[str, Any]:
        res, met = _ff_run(d, b, m, n)
        ref = reference_of(d)
        sampled = reference_metrics(res.t, res.y, res.reference, ref, start=0.5)
        each = [s["settling_time_abs_s"] * 1e3 for s in sampled["steps"]["steps"]]
        return {"true": _summary(met)["settling_each_ms"],
                "sampled": [round(x, 1) for x in each]}
    return {n: _both(lambda d, b, m, n=n: one(d, b, m, n), setups) for n in names}


def main(argv: list[str] | None = None) -> int:
    """Run the parts asked for; print one JSON object."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--controller", action="append",
                   help="models, oracle, metric: default adrc1-ff and mdob-smc1")
    p.add_argument("--only", action="append", choices=PARTS, help="default: every part")
    args = p.parse_args(argv)
    names = args.controller or ["adrc1-ff", "mdob-smc1"]
    parts = args.only or list(PARTS)
    w0, c0 = time.perf_counter(), time.process_time()
    setups = {w: _setup(s) for w, s in WORKLOADS.items()}
    out: dict[str, Any] = {"target": {"rms_error_um": TARGET_RMS_UM,
                                      "settling_abs_ms": TARGET_SETTLE_S * 1e3},
                           "workloads": WORKLOADS, "controllers": names}
    out["baseline"] = {n: _both(lambda d, b, m, n=n: _summary(_ff_run(d, b, m, n)[1]),
                                setups) for n in names}
    runs: dict[str, Callable[[], dict[str, Any]]] = {
        "models": lambda: _models(setups, names), "oracle": lambda: _oracle(setups, names),
        "bandwidth": lambda: _bandwidth(setups), "scheduled": lambda: _scheduled(setups),
        "excursion": lambda: _excursion(setups, names), "rise": lambda: _rise(setups, names),
        "metric": lambda: _metric(setups, names)}
    for part in parts:
        out[part] = runs[part]()
    out["wall_s"], out["cpu_s"] = time.perf_counter() - w0, time.process_time() - c0
    print(json.dumps(jsonable(out), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
