"""Measurement faults injected into the sampled loop (piezo actuator).

The sensor delivers, at each tick, ``y = [value, valid]``: the (noisy, quantized)
position and a data-valid flag (1 when a new sample arrived, 0 on a dropout), as a
DAQ board reports it.  A :class:`SensorFault` changes what is delivered during
``[t_start, t_end)``:

=========  ====  ==============================================================
kind       code  what the controller receives
=========  ====  ==============================================================
nan        1     ``value = NaN`` (flag 1: a corrupted sample)
dropout    2     no new sample: the previous value again, flag 0
stuck      3     the value of the last sample before the fault, flag 1 (a stuck
                 sensor looks valid)
spike      4     ``magnitude`` added to the position before the ADC, on every
                 ``every``-th tick of the window (clipped by the ADC's range)
=========  ====  ==============================================================

The per-tick codes are computed once before the run (:func:`fault_schedule`),
recorded in ``SimulationResult.injected_faults``, and applied identically by both
engines.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from piezodob._c import _piezo as _cpiezo
from piezodob._validation import check_finite, check_in_range, check_int
from piezodob.control.guard import FAULT_NAMES
from piezodob.errors import ParameterError

__all__ = ["FAULT_CODES", "MAX_FAULT_TIME", "MAX_SPIKE", "SensorFault", "apply_fault",
           "fault_schedule"]

#: Injected fault codes: the same codes the controllers' guard reports for the faults it
#: detects (:data:`piezodob.control.guard.FAULT_NAMES`), declared there once.
FAULT_CODES = {name: FAULT_NAMES.index(name) for name in ("none", "nan", "dropout", "stuck",
                                                           "spike")}
#: latest start of a fault [s] (a year, the scenarios' limit of times)
MAX_FAULT_TIME = 3.2e7
#: largest spike [m] (1 m: far beyond any piezo stage's travel)
MAX_SPIKE = 1.0


@dataclass(frozen=True)
class SensorFault:
    """One measurement fault over ``[t_start, t_end)`` [s] (see the module table).

    Parameters
    ----------
    kind : {"nan", "dropout", "stuck", "spike"}
    t_start, t_end : float
        Window [s], ``0 <= t_start < t_end``, ``t_start`` within a year
        (:data:`MAX_FAULT_TIME`; ``t_end`` may be ``inf``).
    magnitude : float
        Spike size [m] (spike only), ``|magnitude| <=`` :data:`MAX_SPIKE` (1 m).
    every : int
        Spike period in ticks (spike only), in ``[1, 2**62]``.
    """

    kind: str
    t_start: float
    t_end: float
    magnitude: float = 0.0
    every: int = 1

    def __post_init__(self) -> None:
        if self.kind not in FAULT_CODES or self.kind == "none":
            raise ParameterError(f"fault kind must be one of nan, dropout, stuck, spike; "
                                 f"got {self.kind!r}")
        a = check_in_range("t_start", self.t_start, 0.0, MAX_FAULT_TIME)
        b = math.inf if self.t_end == math.inf else check_finite("t_end", self.t_end)
        if not b > a:
            raise ParameterError(f"t_end must be > t_start, got {a} and {b}")
        object.__setattr__(self, "t_start", a)
        object.__setattr__(self, "t_end", b)
        object.__setattr__(self, "magnitude", check_in_range(
            "magnitude", self.magnitude, -MAX_SPIKE, MAX_SPIKE))
        object.__setattr__(self, "every", check_int("every", self.every, minimum=1,
                                                    maximum=2**62))


def fault_schedule(faults: tuple[SensorFault, ...] | list[SensorFault], n: int,
                   Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-tick fault codes (``int64``) and values (spike magnitude) for ``n`` ticks.

    Later faults override earlier ones where windows overlap.

    Raises
    ------
    ParameterError
        For a fault that is not a :class:`SensorFault`, or that starts after the run's
        last tick (it would never happen).
    """
    code = np.zeros(n, dtype=np.int64)
    value = np.zeros(n)
    for i, f in enumerate(faults):
        if not isinstance(f, SensorFault):
            raise ParameterError(f"faults must be SensorFault objects, got {type(f).__name__}")
        k0 = math.ceil(f.t_start / Ts - 1e-9)
        if k0 >= n:
            raise ParameterError(
                f"faults[{i}] ({f.kind} from t = {f.t_start:g} s) starts after the run's "
                f"last tick at {(n - 1) * Ts:g} s: it would never happen")
        k1 = n if math.isinf(f.t_end) else min(n, math.ceil(f.t_end / Ts - 1e-9))
        ks = np.arange(k0, k1)
        if f.kind == "spike":
            ks = ks[(ks - k0) % f.every == 0]
        code[ks] = FAULT_CODES[f.kind]
        value[ks] = f.magnitude
    return code, value


def apply_fault(code: int, value: float, x_noisy: float, y: np.ndarray, stuck_value: float,
                sensor_p: np.ndarray) -> None:
    """Write the delivered ``y = [value, valid]`` for fault ``code`` (in place).

    ``y`` holds the previous delivery on entry; ``x_noisy`` is the true position plus
    noise; ``stuck_value`` is the last sample delivered before a stuck episode.  Runs
    the C ``pzd_apply_fault`` (``pzd_sample.h``) of the simulation loop: the ADC
    (:func:`~piezodob.sim.components.quantize` of ``sensor_p``, the spike added first),
    then the fault's delivery (module table; code 0 delivers the sample).
    """
    _cpiezo.apply_fault(code, value, x_noisy, y, stuck_value, sensor_p)
