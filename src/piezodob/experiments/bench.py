"""The simulated bench of a scenario: plant, sensor, DAC and loop settings."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from piezodob._validation import check_int
from piezodob.errors import ParameterError, PiezodobTypeError
from piezodob.plants.piezo import PiezoActuator
from piezodob.sim.components import DAC, Sensor
from piezodob.sim.loop import MAX_SUBSTEPS, check_delay, check_period

__all__ = ["Bench", "bench_from", "scaled_plant"]


@dataclass(frozen=True)
class Bench:
    """Everything ``simulate`` needs besides the controller, reference and force.

    Attributes
    ----------
    plant : PiezoActuator
        The simulated truth.
    sensor : Sensor
        Noise and ADC.
    dac : DAC
        DAC and amplifier.
    Ts : float
        Sampling period [s].
    n_sub : int
        RK4 sub-steps per period (position-dependent forces only).
    delay : bool
        One sample of computation delay.
    seed : int
        Seed of the sensor noise.

    Raises
    ------
    ParameterError
        ``Ts`` outside :data:`piezodob.sim.loop.TS_RANGE`, ``n_sub`` outside ``[1,
        MAX_SUBSTEPS]``, a ``delay`` other than 0/1, a negative ``seed`` (checked when
        the bench is built, before any controller is designed for it).
    PiezodobTypeError
        A component of the wrong type."""

    plant: PiezoActuator
    sensor: Sensor
    dac: DAC
    Ts: float
    n_sub: int
    delay: bool
    seed: int

    def __post_init__(self) -> None:
        for name, value, kind in (("plant", self.plant, PiezoActuator),
                                  ("sensor", self.sensor, Sensor), ("dac", self.dac, DAC)):
            if not isinstance(value, kind):
                raise PiezodobTypeError(f"bench.{name} must be a {kind.__name__}, got "
                                        f"{type(value).__name__}")
        set_ = object.__setattr__
        set_(self, "Ts", check_period("bench.Ts", self.Ts))
        set_(self, "n_sub", check_int("bench.n_sub", self.n_sub, 1, MAX_SUBSTEPS))
        set_(self, "delay", check_delay("bench.delay", self.delay))
        set_(self, "seed", check_int("bench.seed", self.seed, 0))

    def kwargs(self) -> dict[str, Any]:
        """Keyword arguments for :func:`piezodob.sim.simulate`."""
        return {"sensor": self.sensor, "dac": self.dac, "Ts": self.Ts, "n_sub": self.n_sub,
                "delay": self.delay, "seed": self.seed}


def scaled_plant(plant: PiezoActuator, *, m: float = 1.0, c: float = 1.0, k: float = 1.0,
                 hysteresis: float = 1.0, creep: float = 1.0) -> PiezoActuator:
    """``plant`` with its mass, damping and stiffness scaled, the true Bouc–Wen gains
    ``d_p`` and ``A`` scaled by ``hysteresis`` (the travel scales by about as much) and
    the creep weights ``c_k`` by ``creep``; ``plant`` itself when every scale is 1.

    Raises
    ------
    ParameterError
        If a scaled value is not admissible (e.g. creep weights that leave no
        instantaneous gain), with the plant's own message.
    """
    if (m, c, k, hysteresis, creep) == (1.0, 1.0, 1.0, 1.0, 1.0):
        return plant
    hyst = plant.hysteresis
    if hysteresis != 1.0 and plant.pi_truth is not None:
        raise ParameterError("a hysteresis scale needs the Bouc-Wen truth; this plant's "
                             "truth is a PI model (pi_truth)")
    if hysteresis != 1.0:
        hyst = dataclasses.replace(hyst, d_p=hyst.d_p * hysteresis, A=hyst.A * hysteresis)
    cr = plant.creep
    if cr is not None and creep != 1.0:
        cr = dataclasses.replace(cr, c=tuple(ci * creep for ci in cr.c))
    return dataclasses.replace(plant, m=plant.m * m, c=plant.c * c, k=plant.k * k,
                               hysteresis=hyst, creep=cr)


#: The bench's default sampling period [s] (1 kHz, the paper's).
DEFAULT_TS = 1e-3


def bench_from(section: dict[str, Any], plant: dict[str, Any] | None = None) -> Bench:
    """The default P-615-class bench with the scenario's ``[bench]`` overrides and its
    ``[plant]`` (true ``m, c, k`` [kg, N s/m, N/m], ``hysteresis_scale``,
    ``creep_scale``, ``creep = false`` for none, ``[plant.mode]`` a resonant stage).

    Parameters
    ----------
    section : dict
        The scenario's ``[bench]`` table (``noise_nm``, ``adc_bits``, ``dac_bits``,
        ``Ts``, ``n_sub``, ``delay``, ``seed``; the missing ones keep the defaults).
    plant : dict, optional
        The scenario's ``[plant]`` table.
    """
    pl = plant or {}
    base = dataclasses.replace(PiezoActuator(), **{k: pl[k] for k in ("m", "c", "k") if k in pl})
    if pl.get("creep", True) is False:
        base = dataclasses.replace(base, creep=None)
    if "mode" in pl:  # the resonant stage: a payload mode, [plant.mode]
        from piezodob.experiments.config import mode_from

        base = dataclasses.replace(base, second_mode=mode_from(pl["mode"]))
    true_plant = scaled_plant(base, hysteresis=pl.get("hysteresis_scale", 1.0),
                              creep=pl.get("creep_scale", 1.0))
    return Bench(
        plant=true_plant,
        sensor=Sensor(noise_rms=section.get("noise_nm", 1.0) * 1e-9,
                      bits=section.get("adc_bits", 16)),
        dac=DAC(bits=section.get("dac_bits", 16)),
        Ts=section.get("Ts", DEFAULT_TS),
        n_sub=section.get("n_sub", 10),
        delay=section.get("delay", False),
        seed=section.get("seed", 0),
    )
