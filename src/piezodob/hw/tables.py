"""The voltage tables the hardware workflows play, and the reference language of
``piezodob hw feedforward --reference``.

A reference is ``KIND:key=value,...``, positions with a unit (``um`` by default;
``nm``, ``mm``, ``m``), frequencies in Hz, times in s::

    sine:offset=150um,amplitude=120um,frequency=0.5
    multisine:offset=150um,amplitudes=60um/40um,frequencies=0.5/1.5
    triangle:low=30um,high=270um,period=4
    steps:levels=50um/150um/250um,dwell=1,rise=0.05

(``rise``: optional minimum-jerk transitions between the levels [s].)

Every kind is periodic: the table holds ``cycles`` periods (for ``steps``, one period
is the whole sequence of levels).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from piezodob.errors import UsageError
from piezodob.hysteresis.base import PlayHysteresis
from piezodob.sim.reference import MultiSine, Reference, StepSequence, TriangleScan

__all__ = ["ReferenceSpec", "feedforward_tables", "parse_reference", "ramp", "table_rate"]

_LENGTH = {"m": 1.0, "mm": 1e-3, "um": 1e-6, "µm": 1e-6, "nm": 1e-9}
_KEYS = {"sine": {"offset", "amplitude", "frequency"},
         "multisine": {"offset", "amplitudes", "frequencies"},
         "triangle": {"low", "high", "period"},
         "steps": {"levels", "dwell", "rise"}}
_OPTIONAL = {"steps": {"rise"}}


@dataclass(frozen=True)
class ReferenceSpec:
    """A parsed reference: the :class:`~piezodob.sim.reference.Reference` and its
    period [s]."""

    text: str
    reference: Reference
    period: float


def _length(spec: str, key: str, text: str) -> float:
    t = text.strip()
    for unit in sorted(_LENGTH, key=len, reverse=True):
        if t.endswith(unit):
            num, scale = t[: -len(unit)], _LENGTH[unit]
            break
    else:
        num, scale = t, 1e-6
    try:
        x = float(num) * scale
    except ValueError:
        raise UsageError(f"--reference {spec!r}: {key}={text!r} is not a length (a number "
                         "with um, nm, mm or m)") from None
    if not math.isfinite(x) or abs(x) > 1.0:
        raise UsageError(f"--reference {spec!r}: {key}={text!r} is not a stage position")
    return x


def _positive(spec: str, key: str, text: str, unit: str) -> float:
    t = text.strip().removesuffix(unit)
    try:
        x = float(t)
    except ValueError:
        raise UsageError(f"--reference {spec!r}: {key}={text!r} is not a number") from None
    if not (math.isfinite(x) and 0 < x <= 1e6):
        raise UsageError(f"--reference {spec!r}: {key} must be > 0, got {text!r}")
    return x


def parse_reference(spec: str) -> ReferenceSpec:
    """The reference of ``spec`` (module docstring).

    Raises
    ------
    UsageError
        Naming the kind or key that is wrong and what is allowed.
    """
    kind, sep, rest = spec.partition(":")
    kind = kind.strip().lower()
    if kind not in _KEYS or not sep:
        raise UsageError(f"--reference {spec!r}: expected KIND:key=value,... with KIND one "
                         f"of {', '.join(_KEYS)}")
    kv: dict[str, str] = {}
    for part in rest.split(","):
        key, eq, val = part.partition("=")
        key = key.strip().lower()
        if not eq or key not in _KEYS[kind]:
            raise UsageError(f"--reference {spec!r}: {part.strip()!r}: {kind} takes "
                             f"{', '.join(sorted(_KEYS[kind]))}")
        kv[key] = val
    missing = _KEYS[kind] - _OPTIONAL.get(kind, set()) - kv.keys()
    if missing:
        raise UsageError(f"--reference {spec!r}: {kind} needs {', '.join(sorted(missing))}")
    ref: Reference
    if kind == "sine":
        f = _positive(spec, "frequency", kv["frequency"], "Hz")
        ref = MultiSine(_length(spec, "offset", kv["offset"]),
                        np.array([_length(spec, "amplitude", kv["amplitude"])]),
                        np.array([2 * math.pi * f]))
        period = 1.0 / f
    elif kind == "multisine":
        amps = [_length(spec, "amplitudes", a) for a in kv["amplitudes"].split("/")]
        freqs = [_positive(spec, "frequencies", f, "Hz") for f in kv["frequencies"].split("/")]
        if len(amps) != len(freqs):
            raise UsageError(f"--reference {spec!r}: {len(amps)} amplitudes but "
                             f"{len(freqs)} frequencies")
        base = min(freqs)
        ratios = [f / base for f in freqs]
        if any(abs(r - round(r)) > 1e-9 for r in ratios):
            raise UsageError(f"--reference {spec!r}: the frequencies must be multiples of "
                             "the lowest (a periodic table)")
        ref = MultiSine(_length(spec, "offset", kv["offset"]), np.array(amps),
                        2 * math.pi * np.array(freqs))
        period = 1.0 / base
    elif kind == "triangle":
        lo, hi = _length(spec, "low", kv["low"]), _length(spec, "high", kv["high"])
        if not lo < hi:
            raise UsageError(f"--reference {spec!r}: low must be below high")
        period = _positive(spec, "period", kv["period"], "s")
        ref = TriangleScan(lo, hi, period)
    else:
        levels = [_length(spec, "levels", x) for x in kv["levels"].split("/")]
        dwell = _positive(spec, "dwell", kv["dwell"], "s")
        rise = _positive(spec, "rise", kv["rise"], "s") if "rise" in kv else 0.0
        if rise >= dwell:
            raise UsageError(f"--reference {spec!r}: rise must be shorter than dwell")
        ref = StepSequence(np.array(levels), dwell, rise_time=rise)
        period = dwell * len(levels)
    return ReferenceSpec(spec, ref, period)


def table_rate(duration: float, servo_time: float, max_points: int,
               point_time: float = 1e-3) -> int:
    """Servo cycles per table point: about ``point_time`` [s] per point, more if the
    table of ``duration`` [s] would not fit in ``max_points``."""
    rate = max(1, round(point_time / servo_time))
    need = math.ceil(duration / (servo_time * max_points))
    return max(rate, need)


def ramp(v_from: float, v_to: float, n: int) -> np.ndarray:
    """``n`` points from ``v_from`` (excluded) to ``v_to`` (included)."""
    return np.linspace(v_from, v_to, n + 1)[1:]


def feedforward_tables(model: PlayHysteresis, spec: ReferenceSpec, dt: float, cycles: int,
                       v_range: tuple[float, float], lag: float = 0.0
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(x_d, v_inverse, v_linear)`` at points ``k dt`` over ``cycles`` periods.

    ``v_inverse`` is the model's exact inverse of the desired position ``lag`` seconds
    ahead (the identified lag of the stage: the voltage leads by it), from the model's
    relaxed state; ``v_linear`` the straight line through the model's response at the
    ends of ``v_range`` (the range it was identified over, a rising sweep from
    relaxed), the compensation-free drive a user without a model would play.
    """
    n = max(2, round(cycles * spec.period / dt))
    t = np.arange(n) * dt
    xd = spec.reference.evaluate(t)[:, 0, 0]
    x_lead = spec.reference.evaluate(t + lag)[:, 0, 0]
    v_inv = np.asarray(model.inverse().apply(x_lead), dtype=np.float64)
    v_lo, v_hi = v_range
    y = np.asarray(model.apply(np.linspace(v_lo, v_hi, 201)), dtype=np.float64)
    g = (y[-1] - y[0]) / (v_hi - v_lo)
    return xd, v_inv, v_lo + (x_lead - y[0]) / g
