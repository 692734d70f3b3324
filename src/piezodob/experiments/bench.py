"""The simulated bench of a scenario: plant, sensor, DAC and loop settings."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from piezodob.plants.piezo import PiezoActuator
from piezodob.sim.components import DAC, Sensor

__all__ = ["Bench", "bench_from"]


@dataclass(frozen=True)
class Bench:
    """Everything ``simulate`` needs besides the controller, reference and force."""

    plant: PiezoActuator
    sensor: Sensor
    dac: DAC
    Ts: float
    n_sub: int
    delay: bool
    seed: int

    def kwargs(self) -> dict[str, Any]:
        """Keyword arguments for :func:`piezodob.sim.simulate`."""
        return {"sensor": self.sensor, "dac": self.dac, "Ts": self.Ts, "n_sub": self.n_sub,
                "delay": self.delay, "seed": self.seed}


def bench_from(section: dict[str, Any]) -> Bench:
    """The default P-615-class bench with the scenario's ``[bench]`` overrides."""
    return Bench(
        plant=PiezoActuator(),
        sensor=Sensor(noise_rms=section.get("noise_nm", 1.0) * 1e-9,
                      bits=section.get("adc_bits", 16)),
        dac=DAC(bits=section.get("dac_bits", 16)),
        Ts=section.get("Ts", 1e-3),
        n_sub=section.get("n_sub", 10),
        delay=section.get("delay", False),
        seed=section.get("seed", 0),
    )
