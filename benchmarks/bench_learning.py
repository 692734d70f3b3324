"""Benchmark of ``piezodob learn`` against issue 25's learning targets (prints JSON;
nothing is asserted).

Usage::

    python benchmarks/bench_learning.py [--quick] [--controller NAME] [--only a,b]

Cases (each: the RMS error per iteration [µm], the best, the factor over the run without
learning, wall and CPU time of the learning, identification of the loop included):

``triangle_1hz``
    the built-in ``triangle`` (1 Hz, 30-270 µm, default bench), ILC with the default
    settings; target <= 0.006 µm RMS within 10 iterations.
``resonant_10hz``
    ``triangle-resonant`` (10 Hz, 100-200 µm, [plant.mode] 500 Hz, zeta 0.02 sensed at the
    platform), ILC: default settings (the loop identified on this bench: no delay
    envelope), and the design that also requires one sample of unmodelled delay
    (``robust_delay=1``, the default with a model from elsewhere); target >= 50x lower
    RMS than the same controller without learning.
``raster_20hz``
    a 20 Hz raster's fast axis on the same stage: a triangle of period 50 ms (40 lines/s),
    125-175 µm (a 100 µm line saturates the amplifier at -20 V at this rate), turnarounds
    of 5 ms and of 10 ms; the same two designs; same target.
``robustness``
    the default ILC on ``triangle`` for ``controller`` with the loop model identified on
    the nominal bench and the true plant's m, c, k at ±20 %, and a sample of computation
    delay the model does not have (the bench's ``delay = true``, the controller told, as
    it would be on a target with that delay): ``monotone`` = every iteration's RMS at
    most ``GUARD_TOLERANCE`` (5 %) above the one before (non-increasing within the
    noise).  ``unannounced_delay``: a delay the *controller* is not told of (its loop
    changes, not only the model's error), for ``controller``, ``dob-smc`` and ``pid-ff``,
    each with its own identified model of the nominal loop.
``wrong_model``
    the identified model's gain multiplied by 2 and by 0.5, on ``triangle`` and
    ``triangle-resonant``, default gain and gain 0.9: ``never_above_first`` = no
    iteration's RMS above iteration 0's, and where the guard stopped.
``rc``
    repetitive control on ``triangle`` and ``triangle-resonant``, 10 periods after the first.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import sys
import time
from typing import Any

from piezodob.experiments.config import Scenario, apply_overrides, load_scenario
from piezodob.studies.evaluate import TrackingSetup, Variant
from piezodob.studies.learning import GUARD_TOLERANCE, identify_loop, learn

TRIANGLE_TARGET_UM = 0.006
FACTOR_TARGET = 50.0
RESONANT = "triangle-resonant"


def _summary(r: Any, target_um: float | None = None) -> dict[str, Any]:
    rms = r.rms_per_iteration_um
    out: dict[str, Any] = {
        "rms_per_iteration_um": rms,
        "max_per_iteration_um": [it["max_error_um"] for it in r.iterations],
        "lines_rms_per_iteration_um": [it.get("lines", {}).get("rms_error_um")
                                       for it in r.iterations],
        "baseline_rms_um": r.baseline_rms_um, "best_iteration": r.best,
        "best_rms_um": rms[r.best],
        "factor": r.improvement, "stopped": r.stopped,
        # non-increasing within the noise: no growth by more than the guard's tolerance,
        # except within twice it of the floor reached (the trial-to-trial scatter there)
        "monotone": all(b <= a * (1.0 + GUARD_TOLERANCE)
                        or b <= min(rms) * (1.0 + 2 * GUARD_TOLERANCE)
                        for a, b in itertools.pairwise(rms)),
        "never_above_first": max(rms[1:], default=0.0) <= rms[0],
        "wall_s": r.wall_s, "cpu_s": r.cpu_s,
    }
    if r.filter is not None and r.check is not None:
        out["design"] = {"law": r.filter.law, "gain": r.filter.gain,
                         "q_cutoff_hz": r.filter.q_cutoff_hz, **r.check.summary()}
    if target_um is not None:
        hit = [i for i, x in enumerate(rms) if x <= target_um]
        out["target_um"] = target_um
        out["first_iteration_at_target"] = hit[0] if hit else None
    return out


def _scenario(name: str, sets: list[str] | None = None) -> Scenario:
    sc = load_scenario(name)
    return apply_overrides(sc, sets) if sets else sc


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; print one JSON object."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="the scenarios' shortened runs")
    p.add_argument("--controller", default="mdob-smc1")
    p.add_argument("--only", default="", help="comma-separated cases (default all)")
    args = p.parse_args(argv)
    only = set(filter(None, args.only.split(",")))
    c, quick = args.controller, args.quick
    out: dict[str, Any] = {"controller": c, "quick": quick}
    t_all = time.perf_counter()

    def want(case: str) -> bool:
        return not only or case in only

    def note(msg: str) -> None:
        print(f"bench_learning: {msg}", file=sys.stderr, flush=True)

    if want("triangle_1hz"):
        note("triangle_1hz")
        out["triangle_1hz"] = {name: _summary(learn("triangle", name, quick=quick),
                                              TRIANGLE_TARGET_UM)
                               for name in dict.fromkeys([c, "adrc1-ff", "dob-smc"])}
    designs: dict[str, dict[str, Any]] = {"default": {}, "robust_delay=1": {"robust_delay": 1}}
    if want("resonant_10hz"):
        note("resonant_10hz")
        sc = _scenario(RESONANT)
        setup = TrackingSetup.from_scenario(sc, quick=quick)
        out["resonant_10hz"] = {k: _summary(learn(sc, c, quick=quick, setup=setup, **kw))
                                for k, kw in designs.items()}
        out["resonant_10hz"]["target_factor"] = FACTOR_TARGET
    if want("raster_20hz"):
        note("raster_20hz")
        res: dict[str, Any] = {"target_factor": FACTOR_TARGET}
        for tr in (0.005, 0.01):
            sc = _scenario(RESONANT, ["reference.period=0.05", f"reference.smoothing={tr}",
                                      "reference.low_um=125", "reference.high_um=175"])
            setup = TrackingSetup.from_scenario(sc, quick=quick)
            res[f"turnaround_{tr * 1e3:g}ms"] = {
                k: _summary(learn(sc, c, quick=quick, setup=setup, **kw))
                for k, kw in designs.items()}
        out["raster_20hz"] = res
    if want("robustness"):
        note("robustness")
        sc = _scenario("triangle")
        setup = TrackingSetup.from_scenario(sc, quick=quick)
        model = identify_loop(setup, c)  # the nominal bench's loop: every variant's model
        told = _scenario("triangle", ["bench.delay=true"])
        setup_d = TrackingSetup.from_scenario(told, quick=quick)
        cases: dict[str, tuple[Scenario, TrackingSetup, Variant]] = {
            "nominal": (sc, setup, Variant()),
            **{f"{k}{s:+.0%}": (sc, setup, Variant(**{k: 1.0 + s}))  # type: ignore[arg-type]
               for k in ("m", "c", "k") for s in (-0.2, 0.2)},
            "delay": (told, setup_d, Variant()),
            "m+20%,c-20%,k-20%,delay": (told, setup_d, Variant(m=1.2, c=0.8, k=0.8)),
            "m-20%,c+20%,k+20%,delay": (told, setup_d, Variant(m=0.8, c=1.2, k=1.2))}
        rob = {name: _summary(learn(s_, c, quick=quick, setup=st, model=model, variant=v))
               for name, (s_, st, v) in cases.items()}
        unannounced = {name: _summary(learn(sc, name, quick=quick, setup=setup,
                                            variant=Variant(delay=True)))
                       for name in dict.fromkeys([c, "dob-smc", "pid-ff"])}
        out["robustness"] = {"all_monotone": all(v["monotone"] for v in rob.values()),
                             "variants": rob, "unannounced_delay": unannounced}
    if want("wrong_model"):
        note("wrong_model")
        wm: dict[str, Any] = {}
        for name in ("triangle", RESONANT):
            sc = _scenario(name)
            setup = TrackingSetup.from_scenario(sc, quick=quick)
            model = identify_loop(setup, c)
            for scale in (2.0, 0.5):
                wrong = dataclasses.replace(model, num=tuple(b * scale for b in model.num))
                for gain in (0.5, 0.9):
                    r = learn(sc, c, quick=quick, setup=setup, model=wrong, gain=gain)
                    wm[f"{name}: model gain x{scale:g}, learning gain {gain:g}"] = _summary(r)
        out["wrong_model"] = wm
    if want("rc"):
        note("rc")
        out["rc"] = {name: _summary(learn(_scenario(name), c, method="rc", quick=quick))
                     for name in ("triangle", RESONANT)}
    out["total_wall_s"] = time.perf_counter() - t_all
    print(json.dumps(out, indent=2, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
