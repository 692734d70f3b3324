"""Measurements behind the defaults of the reduced-order designs and the delay handling;
prints one JSON object.

For every built-in piezo controller at its defaults (``ff``, ``pid-ff``, ``smc``,
``dob-smc``, ``mdob-smc``, ``adrc-ff``, ``adrc1-ff``, ``smc1``, ``dob-smc1``,
``mdob-smc1``): the RMS tracking error [µm] over the whole of the scenarios ``sine``,
``multisine`` and ``force-dob-on`` on their bench and identified model, without delay
and with one sample of computation delay (the controller built with ``delay=1``, the
run with ``simulate(..., delay=True)``), and the worst RMS error on ``sine`` over the
eight +-20 % corners of the true ``m, c, k`` (with and without delay); and the loop
margins (:func:`piezodob.control.margins.loop_margins`) of each default.  These are the
tables of ``docs/theory.md`` §7.5 and §10.8.

Run: ``python benchmarks/reduced_order.py [--quick]`` (``--quick``: ``sine`` only, no
corners; about 20 s).  The full run takes a few minutes.
"""

from __future__ import annotations

import argparse
import itertools
import json
from collections.abc import Callable
from typing import Any

from piezodob.control import (
    ADRC1Feedforward,
    ADRCFeedforward,
    InverseFeedforward,
    PIDFeedforward,
    PiezoSMC,
    PiezoSMC1,
)
from piezodob.control.margins import loop_margins
from piezodob.experiments.bench import bench_from
from piezodob.experiments.config import load_scenario
from piezodob.experiments.metrics import tracking_metrics
from piezodob.experiments.runner import force_of, model_for, reference_of
from piezodob.hysteresis.pi import PrandtlIshlinskii
from piezodob.plants.piezo import PiezoActuator
from piezodob.sim import SimulationDivergedError, simulate

BUILD: dict[str, Callable[[Any, int], Any]] = {
    "ff": lambda m, d: InverseFeedforward(m, delay=d),
    "pid-ff": lambda m, d: PIDFeedforward.for_bandwidth(m, delay=d),
    "smc": lambda m, d: PiezoSMC(m, mode="smc", delay=d),
    "dob-smc": lambda m, d: PiezoSMC(m, mode="dob-smc", delay=d),
    "mdob-smc": lambda m, d: PiezoSMC(m, mode="mdob-smc", delay=d),
    "adrc-ff": lambda m, d: ADRCFeedforward(m, delay=d),
    "adrc1-ff": lambda m, d: ADRC1Feedforward(m, delay=d),
    "smc1": lambda m, d: PiezoSMC1(m, mode="smc1", delay=d),
    "dob-smc1": lambda m, d: PiezoSMC1(m, mode="dob-smc1", delay=d),
    "mdob-smc1": lambda m, d: PiezoSMC1(m, mode="mdob-smc1", delay=d),
}


def _rms(name: str, scenario: str, delay: int, cache: dict, plant: PiezoActuator | None = None
         ) -> float:
    if scenario not in cache:
        sc = load_scenario(scenario)
        data = sc.timed(False)
        bench = bench_from(data.get("bench", {}))
        cache[scenario] = (data, bench, model_for(data, cache.get("model"), bench, sc.source))
        cache.setdefault("model", cache[scenario][2])
    data, bench, model = cache[scenario]
    ref = reference_of(data)
    kw = bench.kwargs()
    kw["delay"] = bool(delay)
    try:
        res = simulate(plant or bench.plant, BUILD[name](model, delay), ref, data["duration"],
                       force=force_of(data), **kw)
    except SimulationDivergedError:
        return float("inf")
    return float(tracking_metrics(res, data.get("windows", {}), ref.peak_to_peak)
                 ["rms_error_um"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="sine only, no corners")
    quick = ap.parse_args().quick
    scenarios = ("sine",) if quick else ("sine", "multisine", "force-dob-on")
    linear = PrandtlIshlinskii([0.0], [3.0e-6])
    cache: dict = {}
    out: dict[str, Any] = {}
    for name in BUILD:
        row: dict[str, Any] = {}
        for d in (0, 1):
            lm = loop_margins(BUILD[name](linear, d)) if name != "ff" else None
            if lm is not None:
                row[f"margins_delay{d}"] = {
                    "phase_margin_deg": round(lm.phase_margin_deg, 2),
                    "delay_margin_samples": round(lm.delay_margin_samples, 3),
                    "gain_margin": round(lm.gain_margin, 3),
                    "crossover_rad_s": round(lm.crossover_rad_s, 1)}
            for s in scenarios:
                row[f"{s}_delay{d}_rms_um"] = round(_rms(name, s, d, cache), 5)
            if not quick:
                row[f"sine_delay{d}_worst_corner_rms_um"] = round(max(
                    _rms(name, "sine", d, cache, PiezoActuator(m=2.0 * fm, c=3000.0 * fc,
                                                               k=70000.0 * fk))
                    for fm, fc, fk in itertools.product((0.8, 1.2), repeat=3)), 5)
        out[name] = row
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
