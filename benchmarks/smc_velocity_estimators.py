"""Measurements behind the velocity-estimator default of ``PiezoSMC`` (gains are tuned by
``piezodob tune``); prints one JSON object.

For each controller mode and velocity estimator (and a few switching-gain /
boundary-layer pairs), a 10 s run of ``x_d = 150 + 120 sin 3t`` µm on the default
simulated bench with a 3 N force between 4 s and 7 s: RMS tracking error before,
during and after the force [µm] and the mean absolute voltage change per sample
[V] (chattering).  Run: ``python benchmarks/smc_velocity_estimators.py``.
"""

from __future__ import annotations

import json

import numpy as np

from piezodob.control.piezo_smc import PiezoSMC
from piezodob.control.velocity import FilteredDifference, LevantDifferentiator, ModelObserver
from piezodob.hysteresis import BoucWenHysteresis, decreasing_triangle, fit_pi
from piezodob.plants.forces import SwitchedForce
from piezodob.plants.piezo import PiezoActuator
from piezodob.sim import MultiSine, SimulationDivergedError, simulate


def _rms(res, a: float, b: float) -> float:
    sl = (res.t >= a) & (res.t < b)
    return float(np.sqrt(np.mean(res.error[sl] ** 2)) * 1e6)


def main() -> None:
    _, v = decreasing_triangle(-20.0, 120.0, 10, 2.0, 1e-3)
    model = fit_pi(v, BoucWenHysteresis().apply(v), 10).model
    plant = PiezoActuator()
    ref = MultiSine(150e-6, [120e-6], [3.0])
    force = SwitchedForce(3.0, 4.0, 7.0, rise_time=0.1)
    estimators = {
        "filtered-50Hz": FilteredDifference(50.0),
        "filtered-150Hz": FilteredDifference(150.0),
        "levant-L1": LevantDifferentiator(1.0),
        "model-600": ModelObserver(600.0),
        "model-300": ModelObserver(300.0),
    }
    out: dict[str, dict] = {"velocity": {}, "switching": {}}
    for mode in ("smc", "dob-smc", "mdob-smc"):
        for name, est in estimators.items():
            try:
                res = simulate(plant, PiezoSMC(model, mode=mode, velocity=est), ref, 10.0,
                               force=force)
                row = {"before_um": _rms(res, 1, 4), "during_um": _rms(res, 4.5, 7),
                       "after_um": _rms(res, 7.5, 10),
                       "chattering_v": float(np.mean(np.abs(np.diff(res.v))))}
            except SimulationDivergedError as exc:
                row = {"diverged": str(exc)}
            out["velocity"][f"{mode}/{name}"] = row
        for eta2, phi in ((0.5, 2e-5), (0.5, 2e-4), (3.0, 1e-3), (5.0, 5e-3)):
            if mode == "mdob-smc":
                continue
            res = simulate(plant, PiezoSMC(model, mode=mode, eta2=eta2, phi=phi), ref, 10.0,
                           force=force)
            out["switching"][f"{mode}/eta2={eta2}/phi={phi}"] = {
                "before_um": _rms(res, 1, 4), "during_um": _rms(res, 4.5, 7),
                "chattering_v": float(np.mean(np.abs(np.diff(res.v))))}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
