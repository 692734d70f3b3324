"""Told vs untold on the delayed bench: every built-in controller, built for the delay it
is told (``delay=1``, its delay-1 defaults) or not (``delay=0``), run on the bench with
one sample of computation delay applied (``[bench] delay = true``).

    python benchmarks/bench_delay.py [--scenarios sine,staircase,force-dob-on]
                                     [--seeds 0,1,2] [--controllers pid-ff,...] [--full]
                                     [--scale 1.2,0.8,1.2 | --corners] [--delay-free]
                                     [--compensate true|false] [--same-gains] [--shipped]
                                     [--truth-model] [--no-creep] [--after T]
                                     [--told-gains eta1=3e6,...] [--bench-set adc_bits=32,...]

Prints one JSON object: per scenario, controller and noise seed the RMS tracking error
[um] untold and told (``--delay-free``: also untold on the bench without the delay;
``--compensate true|false``: the told sliding-mode controllers' ``compensate`` instead
of their default; ``--same-gains``: the told first-order SMCs with the untold gains;
``--shipped``: the shipped tuned gains; ``--truth-model``: the true hysteresis is the
controllers' identified PI model, no residual; ``--no-creep``: no creep; ``--after T``:
the RMS error over ``t > T`` s instead of the whole-run metric; ``--told-gains``: these
gains for the told controllers; ``--bench-set``: these ``[bench]`` settings, e.g.
``noise_nm=0,adc_bits=32,dac_bits=32`` for ideal converters), their ratio
told / untold (worst over the seeds), and the CPU and wall time of the run (the quick
settings unless ``--full``).
``--scale`` multiplies the plant's ``m, c, k`` (the controllers keep the nominal model);
``--corners`` runs the eight +-20 % corners (the first seed) and prints, per scenario and
controller, the worst told and untold RMS over them.  ``docs/theory.md`` §7.5 quotes it.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import time
from typing import Any

import numpy as np

from piezodob.experiments.bench import bench_from, scaled_plant
from piezodob.experiments.config import load_scenario
from piezodob.experiments.gains import gain_specs
from piezodob.experiments.metrics import tracking_metrics
from piezodob.experiments.registry import build_controller
from piezodob.experiments.runner import force_of, model_for, reference_of
from piezodob.sim import simulate
from piezodob.studies.tuning import shipped_gains

CONTROLLERS = ("pid-ff", "smc", "dob-smc", "mdob-smc", "adrc-ff", "adrc1-ff", "smc1",
               "dob-smc1", "mdob-smc1")
SCENARIOS = ("sine", "staircase", "force-dob-on")


def told_untold(scenario: str, controllers: tuple[str, ...], seed: int, quick: bool = True,
                scale: dict[str, float] | None = None, compensate: bool | None = None,
                delay_free: bool = False, same_gains: bool = False, shipped: bool = False,
                truth_model: bool = False, creep: bool = True, after: float | None = None,
                told_gains: dict[str, float] | None = None,
                bench_set: dict[str, float] | None = None
                ) -> dict[str, tuple[float, ...]]:
    """RMS error [um] ``(untold, told)`` per controller on ``scenario`` with the bench's
    delay applied and noise seed ``seed`` (and, with ``delay_free``, the untold one on
    the bench without the delay third; ``same_gains``: the told first-order SMCs with the
    untold defaults' ``eta1, L, gamma``, not their delay-1 defaults; ``shipped``: every
    controller, told and untold, with the shipped tuned gains); ``scale``
    multiplies the plant's ``m, c, k`` (the truth; the controllers keep the nominal
    model); ``compensate`` is given to the told sliding-mode controllers (None: their
    default); ``truth_model``: the true hysteresis is the identified PI model
    (``PiezoActuator.pi_truth``); ``creep``: False for none; ``after``: the RMS error
    over ``t > after`` s, not the whole-run metric; ``told_gains``: gains for the told
    controllers (over the others); ``bench_set``: ``[bench]`` settings over the
    scenario's."""
    sc = load_scenario(scenario)
    data = sc.timed(quick)
    bench = bench_from({**data.get("bench", {}), **(bench_set or {})}, data.get("plant"))
    model = model_for(data, None, bench, sc.source, sc.folder)
    bench = dataclasses.replace(bench, delay=True, seed=seed)
    plant = scaled_plant(bench.plant, **scale) if scale else bench.plant
    if truth_model:
        plant = dataclasses.replace(plant, pi_truth=model)
    if not creep:
        plant = dataclasses.replace(plant, creep=None)
    ref = reference_of(data)
    on = data.get("observer", {}).get("on", 0.0)
    tuned = shipped_gains() if shipped else {}
    out: dict[str, tuple[float, ...]] = {}
    for name in controllers:
        rms = []
        smc = name.endswith(("smc", "smc1"))
        for told, bd in ((0, True), (1, True)) + (((0, False),) if delay_free else ()):
            extra = {"compensate": compensate} if told and smc and compensate is not None \
                else None
            gains = tuned.get(name) if shipped else None
            if told and same_gains and not shipped and name.endswith("smc1"):
                untold = build_controller(name, model, Ts=bench.Ts, observer_on=on)
                gains = {g.name: float(getattr(untold, g.name)) for g in gain_specs(name)
                         if g.name in ("eta1", "L", "gamma")}
            if told and told_gains:
                gains = {**(gains or {}), **told_gains}
            ctrl = build_controller(name, model, Ts=bench.Ts, delay=told, observer_on=on,
                                    extra=extra, gains=gains)
            kw = {**bench.kwargs(), "delay": bd}
            res = simulate(plant, ctrl, ref, data["duration"], force=force_of(data), **kw)
            if after is not None:
                e = (res.x - res.reference)[res.t > after]
                rms.append(float(np.sqrt(np.mean(e ** 2))) * 1e6)
                continue
            metrics = tracking_metrics(res, data.get("windows", {}), ref.peak_to_peak, ref)
            rms.append(float(metrics["rms_error_um"]))  # type: ignore[arg-type]
        out[name] = tuple(rms)
    return out


def _pairs(text: str) -> dict[str, float]:
    """``"a=1,b=2"`` as ``{"a": 1.0, "b": 2.0}``."""
    return {k: float(v) for k, v in (g.split("=") for g in text.split(",") if g)}


def main() -> None:
    """Parse the arguments, run, print the JSON object."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--controllers", default=",".join(CONTROLLERS))
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--full", action="store_true", help="full durations, not quick")
    ap.add_argument("--scale", default="", help="plant m,c,k factors, e.g. 1.2,0.8,1.2")
    ap.add_argument("--corners", action="store_true", help="the eight +-20 %% corners")
    ap.add_argument("--compensate", choices=("default", "true", "false"), default="default",
                    help="the told sliding-mode controllers' compensate")
    ap.add_argument("--same-gains", action="store_true",
                    help="the told first-order SMCs with the untold defaults' gains")
    ap.add_argument("--shipped", action="store_true",
                    help="the shipped tuned gains (experiments/tuned.toml) told and untold")
    ap.add_argument("--truth-model", action="store_true",
                    help="the true hysteresis is the identified PI model (no residual)")
    ap.add_argument("--no-creep", action="store_true", help="a bench without creep")
    ap.add_argument("--after", type=float, default=None,
                    help="the RMS error over t > AFTER s, not the whole-run metric")
    ap.add_argument("--told-gains", default="",
                    help="gains for the told controllers, e.g. eta1=3e6")
    ap.add_argument("--bench-set", default="",
                    help="[bench] settings, e.g. noise_nm=0,adc_bits=32,dac_bits=32")
    ap.add_argument("--delay-free", action="store_true",
                    help="also the untold controllers on the bench without the delay")
    a = ap.parse_args()
    comp = {"default": None, "true": True, "false": False}[a.compensate]
    told_gains = _pairs(a.told_gains)
    bench_set: dict[str, float] = {k: (int(v) if k.endswith("bits") else v)
                                   for k, v in _pairs(a.bench_set).items()}
    ctrls = tuple(a.controllers.split(","))
    seeds = [int(s) for s in a.seeds.split(",")]
    scale = None
    if a.scale:
        scale = dict(zip(("m", "c", "k"), (float(f) for f in a.scale.split(",")),
                         strict=True))
    w0, c0 = time.perf_counter(), time.process_time()
    if a.corners:
        corners: dict[str, Any] = {}
        for scen in a.scenarios.split(","):
            worst: dict[str, dict[str, float]] = {
                c: {"untold": 0.0, "told": 0.0, "ratio": 0.0} for c in ctrls}
            for f in itertools.product((0.8, 1.2), repeat=3):
                runs = told_untold(scen, ctrls, seeds[0], not a.full,
                                   dict(zip(("m", "c", "k"), f, strict=True)), comp)
                for c, (u, t) in runs.items():
                    w = worst[c]
                    w["untold"], w["told"] = max(w["untold"], u), max(w["told"], t)
                    w["ratio"] = max(w["ratio"], t / u)
            corners[scen] = worst
        print(json.dumps({"corners": corners, "seed": seeds[0], "quick": not a.full,
                          "wall_s": round(time.perf_counter() - w0, 2),
                          "cpu_s": round(time.process_time() - c0, 2)}))
        return
    result: dict[str, Any] = {"seeds": seeds, "quick": not a.full, "scale": scale,
                              "compensate": a.compensate, "shipped": a.shipped,
                              "truth_model": a.truth_model, "creep": not a.no_creep,
                              "after": a.after, "told_gains": told_gains,
                              "bench_set": bench_set,
                              "scenarios": {}}
    for scen in a.scenarios.split(","):
        per: dict[str, Any] = {c: {"untold": [], "told": []} for c in ctrls}
        for seed in seeds:
            for c, r in told_untold(scen, ctrls, seed, not a.full, scale, comp,
                                    a.delay_free, a.same_gains, a.shipped,
                                    a.truth_model, not a.no_creep, a.after,
                                    told_gains, bench_set).items():
                per[c]["untold"].append(r[0])
                per[c]["told"].append(r[1])
                if a.delay_free:
                    per[c].setdefault("delay_free", []).append(r[2])
        for c in ctrls:
            per[c]["worst_ratio"] = max(t / u for u, t in zip(per[c]["untold"],
                                                              per[c]["told"], strict=True))
        result["scenarios"][scen] = per
    result["wall_s"] = round(time.perf_counter() - w0, 2)
    result["cpu_s"] = round(time.process_time() - c0, 2)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
