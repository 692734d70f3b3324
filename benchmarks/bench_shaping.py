"""Per-tick overhead of the reference-shaping wrappers (issue 25): a built-in controller
alone, inside :class:`~piezodob.control.shaping.Shaped` (a periodic table of 1000 rows)
and inside :class:`~piezodob.control.shaping.Repetitive` (period 1000, the default
3-tap Q).  Prints one JSON object.

Two measures, in ns per tick, the median of ``REPEATS`` rounds (the three runs
interleaved in each round; an overhead is the median of the paired differences with the
bare run of the same round, so that the machine's load cancels):

``step``
    the controller's step alone, in the engine's C (:func:`piezodob._c._control.step_loop`,
    ``N_STEP`` ticks on a synthetic measurement);
``loop``
    a whole compiled simulation tick (sensor, controller, DAC, exact plant, in-kernel
    metrics; :func:`piezodob.sim.simulate`, ``N_LOOP`` ticks, nothing recorded).

Run: ``python benchmarks/bench_shaping.py
[--quick]``.
"""

from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import median_time
from piezodob._c._control import step_loop
from piezodob.control import FeedforwardTable, Repetitive, Shaped
from piezodob.experiments.registry import build_controller, probe_model
from piezodob.plants import PiezoActuator
from piezodob.sim import MultiSine, simulate

QUICK = "--quick" in sys.argv
REPEATS = 3 if QUICK else 9
N_STEP = 50_000 if QUICK else 400_000
N_LOOP = 20_000 if QUICK else 200_000
PERIOD = 1000
REF = MultiSine(120e-6, np.array([100e-6]), np.array([2 * np.pi / (PERIOD * 1e-3)]),
                np.array([-np.pi / 2]))


def _step_run(ctrl):
    p = np.ascontiguousarray(ctrl.params())
    ref = np.array([100e-6, 0.0, 0.0])
    u, sig = np.empty(1), np.empty(len(ctrl.signal_names))

    def run() -> None:
        step_loop(ctrl.kind, p, ctrl.initial_state(), N_STEP, ref, 1e-6, u, sig)

    return run


def _loop_run(ctrl):
    plant = PiezoActuator()
    simulate(plant, ctrl, REF, 0.01, record=())  # the bench cached

    def run() -> None:
        r = simulate(plant, ctrl, REF, N_LOOP * 1e-3, record=())
        assert r.params["engine"] == "compiled"

    return run


def _paired(runs: dict[str, object], n: int) -> dict[str, dict[str, float]]:
    """ns per tick of each run (median over REPEATS rounds, the runs interleaved in
    each round), and each wrapper's overhead: the median of its paired differences with
    the bare run of the same round (the machine's load shared by the pair)."""
    times: dict[str, list[float]] = {k: [] for k in runs}
    for _ in range(REPEATS):
        for k, fn in runs.items():
            times[k].append(median_time(fn, 1) / n * 1e9)  # type: ignore[arg-type]
    out = {k: {"ns": round(statistics.median(v), 1)} for k, v in times.items()}
    for k in runs:
        if k != "bare":
            d = [a - b for a, b in zip(times[k], times["bare"], strict=True)]
            out[k]["overhead_ns"] = round(statistics.median(d), 1)
    return out


def main() -> None:
    rng = np.random.default_rng(0)
    table = FeedforwardTable(rng.normal(size=(PERIOD, 3)) * [1e-8, 1e-5, 1e-2], 1e-3, True)
    out: dict[str, object] = {"ticks_step": N_STEP, "ticks_loop": N_LOOP,
                              "repeats": REPEATS, "controllers": {}}
    for name in ("pid-ff", "mdob-smc1", "adrc-ff"):
        inner = build_controller(name, probe_model())
        ctrls = {"bare": inner, "shaped": Shaped(inner, table),
                 "repetitive": Repetitive(inner, PERIOD)}
        out["controllers"][name] = {  # type: ignore[index]
            "step": _paired({k: _step_run(c) for k, c in ctrls.items()}, N_STEP),
            "loop": _paired({k: _loop_run(c) for k, c in ctrls.items()}, N_LOOP)}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
