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

import numba
import numpy as np

from piezodob._validation import check_finite, check_nonnegative, check_positive
from piezodob.errors import ParameterError

__all__ = ["FAULT_NAMES", "Guard", "guard_sample"]

OK, NAN, DROPOUT, STUCK, SPIKE, RANGE = 0, 1, 2, 3, 4, 5
FAULT_NAMES = ("none", "nan", "dropout", "stuck", "spike", "range")
# parameter layout (N_GUARD_PARAMS floats)
(G_ON, G_LO, G_HI, G_SPIKE, G_STUCK_TICKS, G_STUCK_TRAVEL, G_TIMEOUT_TICKS, G_V_SAFE,
 G_RAMP, G_SLEW) = range(10)
N_GUARD_PARAMS = 10
# state layout (N_GUARD_STATE floats)
(GS_LAST, GS_HAVE, GS_SEEN, GS_REPEAT, GS_TRAVEL, GS_BAD, GS_VPREV, GS_HAVE_V,
 GS_LAST2) = range(9)
N_GUARD_STATE = 9
_REACQUIRE = 5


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
    ramp_rate : float
        Ramp rate to the safe voltage [V/s], > 0; default 100.
    max_slew : float
        Slew-rate limit of the command [V/s], from 0 V at start; 0 (default) for none.
    """

    enabled: bool = True
    y_min: float = -50e-6
    y_max: float = 400e-6
    spike_threshold: float = 10e-6
    stuck_time: float = 0.02
    stuck_travel: float = 0.5e-6
    timeout: float = 0.1
    v_safe: float = 0.0
    ramp_rate: float = 100.0
    max_slew: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise ParameterError(f"enabled must be True or False, got {self.enabled!r}")
        lo, hi = check_finite("y_min", self.y_min), check_finite("y_max", self.y_max)
        if lo >= hi:
            raise ParameterError(f"y_min must be < y_max, got {lo} and {hi}")
        for name in ("spike_threshold", "stuck_time", "timeout", "ramp_rate"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name)))
        for name in ("stuck_travel", "max_slew"):
            object.__setattr__(self, name, check_nonnegative(name, getattr(self, name)))
        object.__setattr__(self, "v_safe", check_finite("v_safe", self.v_safe))

    def array(self, Ts: float) -> np.ndarray:
        """Parameter vector (``G_*`` layout) for a controller sampled at ``Ts``."""
        q = np.zeros(N_GUARD_PARAMS)
        q[G_ON] = 1.0 if self.enabled else 0.0
        q[G_LO], q[G_HI] = self.y_min, self.y_max
        q[G_SPIKE] = self.spike_threshold
        q[G_STUCK_TICKS] = max(1, round(self.stuck_time / Ts))
        q[G_STUCK_TRAVEL] = self.stuck_travel
        q[G_TIMEOUT_TICKS] = max(1, round(self.timeout / Ts))
        q[G_V_SAFE] = self.v_safe
        q[G_RAMP] = self.ramp_rate * Ts
        q[G_SLEW] = self.max_slew * Ts
        return q


@numba.njit(cache=True, error_model="numpy")
def guard_sample(q: np.ndarray, g: np.ndarray, y: float, valid: float,
                 ref_speed: float, Ts: float) -> int:
    """Classify sample ``y`` (module docstring) and update the guard state ``g``."""
    if q[G_ON] == 0.0:
        return OK
    bad = g[GS_BAD]
    pred = g[GS_LAST] + (g[GS_LAST] - g[GS_LAST2]) * (bad + 1.0)
    if valid == 0.0:
        code = DROPOUT
    elif not math.isfinite(y):
        code = NAN
    elif y <= q[G_LO] or y >= q[G_HI]:
        code = RANGE
    elif (g[GS_HAVE] > 0.0 and bad < _REACQUIRE
          and abs(y - pred) > q[G_SPIKE] + abs(g[GS_LAST] - g[GS_LAST2])):
        code = SPIKE
    else:
        if g[GS_HAVE] > 0.0 and y == g[GS_SEEN]:
            g[GS_REPEAT] += 1.0
            g[GS_TRAVEL] += abs(ref_speed) * Ts
        else:
            g[GS_REPEAT] = 0.0
            g[GS_TRAVEL] = 0.0
        g[GS_SEEN] = y
        if g[GS_REPEAT] >= q[G_STUCK_TICKS] and g[GS_TRAVEL] >= q[G_STUCK_TRAVEL]:
            code = STUCK
        else:
            code = OK
    if code == OK:
        # the previous valid sample, re-spaced to one tick before this one
        g[GS_LAST2] = y - (y - g[GS_LAST]) / (bad + 1.0) if g[GS_HAVE] > 0.0 else y
        g[GS_LAST] = y
        g[GS_HAVE] = 1.0
        g[GS_BAD] = 0.0
    else:
        g[GS_BAD] = bad + 1.0
    return code
