"""``piezodob hw learn`` against ``sim-controller`` (issue 25's target).  Prints one JSON
object.

The workflow a user runs on a stage, against the simulated E-727 (default bench, 20 kHz
servo) over loopback with the built-in client: ``hw identify`` (3 x 20 s triangles),
``hw feedforward`` of the 1 Hz sine 150 +- 120 um (the model's inverse, the baseline
the issue quotes), then ``hw learn`` of the same sine with the servo off (the
compensated command through the hysteresis inverse; P-type law on the first-order fit
of iteration 0: the model file has no ``dynamics`` section) and with the servo on (the
controller's own servo is iteration 0).  Targets: servo off <= 0.05 um RMS within 10
iterations; servo on >= 20x below the servo alone.

``--speed`` (default 5) runs the simulated controller that much faster than real time.
The pause between iterations (the record read, the next table uploaded: about 0.3 s of
wall-clock time) is ``speed`` times longer in the stage's time, and the open loop's
creep drifts and relaxes in it: faster than about 10x the servo-off figure is
pessimistic compared with a real controller (speed 1).

Run: ``python benchmarks/bench_hw_learn.py [--speed S] [--iterations N] [--quick]``
(``--quick``: 3 iterations, identification of one triangle, for a smoke run).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Literal

from piezodob.experiments.bench import bench_from
from piezodob.hw.axis import Axis
from piezodob.hw.client import connect
from piezodob.hw.learn import learn
from piezodob.hw.server import SimController
from piezodob.hw.stage import SimulatedStage
from piezodob.hw.workflows import feedforward, identify, identify_dynamics

REFERENCE = "sine:offset=150um,amplitude=120um,frequency=1"
SERVOS: tuple[Literal["off", "on"], ...] = ("off", "on")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--speed", type=float, default=5.0)
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    iterations = 3 if a.quick else a.iterations
    srv = SimController(SimulatedStage(bench_from({})), port=0, speed=a.speed).start()
    out: dict[str, object] = {"reference": REFERENCE, "speed": a.speed,
                              "iterations": iterations}
    try:
        link = connect(*srv.address, client="builtin")
        axis = Axis(link)
        with tempfile.TemporaryDirectory() as tmp:
            d = Path(tmp)
            t0 = time.perf_counter()
            identify(axis, d / "id", cycles=1 if a.quick else 3, period=20.0)
            model = d / "id" / "model.json"
            ff = feedforward(axis, model, REFERENCE, d / "ff", cycles=3)
            out["hw_feedforward_rms_um"] = ff.report["inverse"]["rms_error_um"]
            out["linear_drive_rms_um"] = ff.report["linear"]["rms_error_um"]
            for servo in SERVOS:
                t1 = time.perf_counter()
                res = learn(axis, REFERENCE, d / f"learn-{servo}", servo=servo,
                            iterations=iterations, model_path=model,
                            progress=lambda m: print(m, file=sys.stderr))
                rep = res.report
                out[f"servo_{servo}"] = {
                    "rms_per_iteration_um": [round(it["rms_error_um"], 5)
                                             for it in res.iterations],
                    "max_per_iteration_um": [round(it["max_error_um"], 5)
                                             for it in res.iterations],
                    "baseline_rms_um": rep["baseline_rms_error_um"],
                    "best_rms_um": rep["rms_error_um"], "best_iteration": rep["best_iteration"],
                    "best_max_um": rep["max_error_um"],
                    "improvement": rep["rms_improvement"], "stopped": rep["stopped"],
                    "law": rep["filter"]["law"], "q_cutoff_hz": rep["filter"]["q_cutoff_hz"],
                    "lead_samples": rep["filter"].get("lead_samples"),
                    "convergence": rep["convergence"],
                    "clipped_points": rep["clipped_points_total"],
                    "wall_s": round(time.perf_counter() - t1, 1)}
            # the loops' dynamics identified on the stage (hw identify --dynamics), then
            # learned over with the model-inverse law
            for servo in SERVOS:
                t1 = time.perf_counter()
                dyn = identify_dynamics(axis, d / f"dyn-{servo}", model, servo=servo)
                ident = {"order": dyn.report["order"], "delay": dyn.report["delay"],
                         "dc_gain": dyn.report["dc_gain"],
                         "validation_error_pct": dyn.report["validation_error_pct"],
                         "model_written": dyn.report["model_written"]}
                entry: dict[str, object] = {"identified": ident}
                if dyn.report["model_written"]:
                    res = learn(axis, REFERENCE, d / f"learn-dyn-{servo}", servo=servo,
                                iterations=iterations,
                                model_path=d / f"dyn-{servo}" / "model.json",
                                progress=lambda m: print(m, file=sys.stderr))
                    rep = res.report
                    entry.update({
                        "rms_per_iteration_um": [round(it["rms_error_um"], 5)
                                                 for it in res.iterations],
                        "best_rms_um": rep["rms_error_um"],
                        "improvement": rep["rms_improvement"], "stopped": rep["stopped"],
                        "law": rep["filter"]["law"],
                        "q_cutoff_hz": rep["filter"]["q_cutoff_hz"]})
                entry["wall_s"] = round(time.perf_counter() - t1, 1)
                out[f"servo_{servo}_identified_dynamics"] = entry
            out["wall_s"] = round(time.perf_counter() - t0, 1)
        link.close()
    finally:
        srv.stop()
    off, on = out["servo_off"], out["servo_on"]
    assert isinstance(off, dict) and isinstance(on, dict)
    out["target_servo_off_met"] = off["best_rms_um"] <= 0.05
    out["target_servo_on_met"] = on["improvement"] >= 20.0
    out["overruns"] = srv.overruns
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
