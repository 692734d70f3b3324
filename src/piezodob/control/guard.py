"""Measurement supervision for the piezo controllers: classify each sample, count
faults, and say what to use instead of a bad one.

Each tick the sample ``y = [value, valid]`` is classified (first match):

=====  ==========  ==================================================================
code   fault       test
=====  ==========  ==================================================================
0      none        the sample is used
2      dropout     ``valid == 0`` (no new sample)
1      nan         the value is not finite
5      range       the value is at or beyond the sensor's range (the ADC's rails)
4      spike       ``|y - y_pred| > spike_threshold + |last step|``, ``y_pred`` the last
                   two valid samples extrapolated at constant velocity (the slack of
                   one step admits fast legitimate motion; not tested after 5 or more
                   bad ticks in a row: the sample is then taken to re-acquire)
3      stuck       the same value for at least ``stuck_time`` while the reference
                   moved by at least ``stuck_travel``
=====  ==========  ==================================================================

On a bad sample the controller (see :mod:`piezodob.control.piezo_smc`) uses
``y_pred`` instead, holds its velocity estimate, and freezes its observer; after
``timeout`` of consecutive bad samples it ramps the voltage to ``v_safe`` and holds it
until valid samples return.  The per-tick code is exposed as the controller's
``"fault"`` signal, so the counts are ``numpy.bincount`` of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from piezodob._jit import part
from piezodob._validation import check_finite, check_nonnegative, check_positive
from piezodob.errors import ParameterError
from piezodob.layout import Layout

__all__ = [
    "FAULT_NAMES",
    "GUARD_PARAMS",
    "GUARD_STATE",
    "Guard",
    "guard_limit",
    "guard_sample",
    "guard_start",
    "guard_store",
]

OK, NAN, DROPOUT, STUCK, SPIKE, RANGE = 0, 1, 2, 3, 4, 5
FAULT_NAMES = ("none", "nan", "dropout", "stuck", "spike", "range")

#: Guard parameters (:meth:`Guard.array`); the stuck and timeout durations in ticks,
#: the ramp and slew limits in volts per tick.
GUARD_PARAMS = Layout("guard_params", ["on", "y_min", "y_max", "spike", "stuck_ticks",
                                       "stuck_travel", "timeout_ticks", "v_safe", "ramp",
                                       "slew"])
#: Guard state: last valid sample, whether there is one, the last value seen, its
#: repeat count and the reference travel meanwhile, consecutive bad samples, the last
#: voltage and whether there is one, the valid sample before the last (re-spaced).
GUARD_STATE = Layout("guard_state", ["last", "have", "seen", "repeat", "travel", "bad",
                                     "v_prev", "have_v", "last2"])
(G_ON, G_LO, G_HI, G_SPIKE, G_STUCK_TICKS, G_STUCK_TRAVEL, G_TIMEOUT_TICKS, G_V_SAFE, G_RAMP,
 G_SLEW) = GUARD_PARAMS.indices(
    "on", "y_min", "y_max", "spike", "stuck_ticks", "stuck_travel", "timeout_ticks", "v_safe",
    "ramp", "slew"
)
(GS_LAST, GS_HAVE, GS_SEEN, GS_REPEAT, GS_TRAVEL, GS_BAD, GS_VPREV, GS_HAVE_V,
 GS_LAST2) = GUARD_STATE.indices(
    "last", "have", "seen", "repeat", "travel", "bad", "v_prev", "have_v", "last2"
)
_REACQUIRE = 5
#: ramp rate to the safe voltage without a slew limit [V/s]
_DEFAULT_RAMP = 100.0


@dataclass(frozen=True)
class Guard:
    """Settings of the measurement supervision (module docstring).

    Parameters
    ----------
    enabled : bool
        Supervise the samples (default True); False passes them through untouched.
    y_min, y_max : float
        Sensor range [m]; samples at or beyond it are faults (default: the default
        ADC range, -50…400 µm).
    spike_threshold : float
        Largest plausible deviation from the constant-velocity prediction [m];
        default 10 µm: the prediction error is the change of velocity per tick times
        ``Ts``, and a 3 N force step, the largest of the paper's experiments, moves
        the over-damped stage by up to ~2 µm per tick (``F / c``).
    stuck_time : float
        Duration [s] of an unchanged value that makes a stuck sensor; default 0.02.
    stuck_travel : float
        Reference travel [m] during that time needed to call it stuck (at rest the
        quantized sample legitimately repeats); default 0.5 µm.
    timeout : float
        Consecutive bad samples [s] after which the voltage ramps to ``v_safe``;
        default 0.1.
    v_safe : float
        Safe voltage [V]; default 0.
    ramp_rate : float, optional
        Ramp rate to the safe voltage [V/s], > 0 and, with a slew limit, at most
        ``max_slew``; default 100 V/s, or ``max_slew`` if that is smaller.
    max_slew : float
        Slew-rate limit of the command [V/s], from 0 V at start; 0 (default) for none.
        It holds on every path to the DAC: the law's command, the ramp to safety and
        the amplifier clamp.
    """

    enabled: bool = True
    y_min: float = -50e-6
    y_max: float = 400e-6
    spike_threshold: float = 10e-6
    stuck_time: float = 0.02
    stuck_travel: float = 0.5e-6
    timeout: float = 0.1
    v_safe: float = 0.0
    ramp_rate: float | None = None
    max_slew: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise ParameterError(f"enabled must be True or False, got {self.enabled!r}")
        lo, hi = check_finite("y_min", self.y_min), check_finite("y_max", self.y_max)
        if lo >= hi:
            raise ParameterError(f"y_min must be < y_max, got {lo} and {hi}")
        for name in ("spike_threshold", "stuck_time", "timeout"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name)))
        for name in ("stuck_travel", "max_slew"):
            object.__setattr__(self, name, check_nonnegative(name, getattr(self, name)))
        if self.ramp_rate is not None:
            ramp = check_positive("ramp_rate", self.ramp_rate)
            if self.max_slew > 0 and ramp > self.max_slew:
                raise ParameterError(
                    f"ramp_rate must be <= max_slew = {self.max_slew!r} V/s (the ramp to "
                    f"safety obeys the slew limit too), got {ramp!r}")
            object.__setattr__(self, "ramp_rate", ramp)

    @property
    def effective_ramp_rate(self) -> float:
        """The ramp rate used [V/s]: ``ramp_rate``, or by default 100 V/s capped at
        ``max_slew``."""
        if self.ramp_rate is not None:
            return float(self.ramp_rate)
        return min(_DEFAULT_RAMP, self.max_slew) if self.max_slew > 0 else _DEFAULT_RAMP
        object.__setattr__(self, "v_safe", check_finite("v_safe", self.v_safe))

    def array(self, Ts: float) -> np.ndarray:
        """Parameter vector (``G_*`` layout) for a controller sampled at ``Ts``."""
        return GUARD_PARAMS.pack(
            on=1.0 if self.enabled else 0.0, y_min=self.y_min, y_max=self.y_max,
            spike=self.spike_threshold, stuck_ticks=max(1, round(self.stuck_time / Ts)),
            stuck_travel=self.stuck_travel, timeout_ticks=max(1, round(self.timeout / Ts)),
            v_safe=self.v_safe, ramp=self.effective_ramp_rate * Ts, slew=self.max_slew * Ts)


@part(error_model="numpy", _nrt=False)
def guard_sample(q: np.ndarray, qo: int, g: np.ndarray, go: int, y: float, valid: float,
                 ref_speed: float, Ts: float) -> int:
    """Classify sample ``y`` (module docstring) and update the guard state.

    ``q[qo:]`` holds the parameters (:data:`GUARD_PARAMS`) and ``g[go:]`` the state
    (:data:`GUARD_STATE`), both inside a controller's vectors (offsets, no slices).
    """
    if q[qo + G_ON] == 0.0:
        return OK
    bad = g[go + GS_BAD]
    last = g[go + GS_LAST]
    last2 = g[go + GS_LAST2]
    have = g[go + GS_HAVE] > 0.0
    pred = last + (last - last2) * (bad + 1.0)
    if valid == 0.0:
        code = DROPOUT
    elif not math.isfinite(y):
        code = NAN
    elif y <= q[qo + G_LO] or y >= q[qo + G_HI]:
        code = RANGE
    elif (have and bad < _REACQUIRE
          and abs(y - pred) > q[qo + G_SPIKE] + abs(last - last2)):
        code = SPIKE
    else:
        if have and y == g[go + GS_SEEN]:
            g[go + GS_REPEAT] += 1.0
            g[go + GS_TRAVEL] += abs(ref_speed) * Ts
        else:
            g[go + GS_REPEAT] = 0.0
            g[go + GS_TRAVEL] = 0.0
        g[go + GS_SEEN] = y
        if (g[go + GS_REPEAT] >= q[qo + G_STUCK_TICKS]
                and g[go + GS_TRAVEL] >= q[qo + G_STUCK_TRAVEL]):
            code = STUCK
        else:
            code = OK
    if code == OK:
        # the previous valid sample, re-spaced to one tick before this one
        g[go + GS_LAST2] = y - (y - last) / (bad + 1.0) if have else y
        g[go + GS_LAST] = y
        g[go + GS_HAVE] = 1.0
        g[go + GS_BAD] = 0.0
    else:
        g[go + GS_BAD] = bad + 1.0
    return code


@part(error_model="numpy", _nrt=False)
def guard_limit(q: np.ndarray, qo: int, g: np.ndarray, go: int, v: float) -> float:
    """The guard's limits on a voltage command ``v``: the slew-rate limit from the
    previous command, and, after ``timeout`` consecutive bad samples, the ramp towards
    ``v_safe`` in place of the law's command (the caller then clamps to the amplifier
    range and stores the result with :func:`guard_store`)."""
    if g[go + GS_HAVE_V] > 0.0:
        v_prev = g[go + GS_VPREV]
        if q[qo + G_SLEW] > 0.0:  # slew-rate limit
            v = min(v_prev + q[qo + G_SLEW], max(v_prev - q[qo + G_SLEW], v))
        if g[go + GS_BAD] >= q[qo + G_TIMEOUT_TICKS]:  # blind too long: ramp to safety
            # (Guard keeps ramp <= slew, so the ramp obeys the slew limit as well)
            v = v_prev + min(q[qo + G_RAMP], max(-q[qo + G_RAMP], q[qo + G_V_SAFE] - v_prev))
    return v


@part(error_model="numpy", _nrt=False)
def guard_store(g: np.ndarray, go: int, v: float) -> None:
    """Remember the command ``v`` really sent (for the next tick's limits)."""
    g[go + GS_VPREV] = v
    g[go + GS_HAVE_V] = 1.0


def guard_start(g: np.ndarray, go: int) -> None:
    """The guard's state before the first tick, in place at ``g[go:]``: the amplifier at
    0 V, so that the slew limit counts from there."""
    g[go + GS_HAVE_V] = 1.0
