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
                   moved by at least ``stuck_travel``, or the same value for four
                   samples while the model of the applied voltages moved the stage by
                   at least ``plausible_travel`` net since the run of equal samples
                   began (the implausibility test: a stuck sensor is caught before the
                   feedback drives the stage to a rail; the net displacement, so that a
                   command chattering at rest never adds up; a dropout or NaN sample
                   restarts it)
6      command     the controller's own command is not finite (a NaN or infinite gain,
                   an overflow): the last voltage is held (ramped to ``v_safe`` after
                   ``timeout``), never clamped to a rail
7      reference   the reference or one of its derivatives is not finite: the last
                   voltage is held and the law's state is not updated
=====  ==========  ==================================================================

On a bad sample the controller (see :mod:`piezodob.control.piezo_smc`) uses
``y_pred`` instead, holds its velocity estimate, and freezes its observer; after
``timeout`` of consecutive bad samples it ramps the voltage to ``v_safe`` and holds it
until valid samples return.  After any fault the command's slew is limited to
``recovery_slew`` until the law's command has stayed within one tick's step of the
voltage sent for ``recovery_settle`` (bumpless recovery; nominal runs, without faults, are
not limited).  The per-tick
code is exposed as the controller's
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
    "guard_code",
    "guard_hold",
    "guard_limit",
    "guard_model",
    "guard_sample",
    "guard_start",
    "guard_store",
    "ref_finite",
]

OK, NAN, DROPOUT, STUCK, SPIKE, RANGE, COMMAND, REFERENCE = 0, 1, 2, 3, 4, 5, 6, 7
FAULT_NAMES = ("none", "nan", "dropout", "stuck", "spike", "range", "command", "reference")
# the codes under the names the C engine's generated header gives them (PZD_GUARD_FAULT_*)
(GUARD_FAULT_NONE, GUARD_FAULT_NAN, GUARD_FAULT_DROPOUT, GUARD_FAULT_STUCK, GUARD_FAULT_SPIKE,
 GUARD_FAULT_RANGE, GUARD_FAULT_COMMAND, GUARD_FAULT_REFERENCE) = range(8)

#: Guard parameters (:meth:`Guard.array`); the stuck and timeout durations in ticks,
#: the ramp and slew limits in volts per tick, the implausible model travel [m], the
#: calm ticks that end a recovery.
GUARD_PARAMS = Layout("guard_params", ["on", "y_min", "y_max", "spike", "stuck_ticks",
                                       "stuck_travel", "timeout_ticks", "v_safe", "ramp",
                                       "slew", "plausible", "recovery_slew",
                                       "recovery_ticks"])
#: Guard state: last valid sample, whether there is one, the last value seen, its
#: repeat count and the reference travel meanwhile, consecutive bad samples, the last
#: voltage and whether there is one, the valid sample before the last (re-spaced), the
#: model's position of the last voltage and that position when the current run of equal
#: samples began (or at the last dropout or NaN sample), the calm
#: ticks still needed before the post-fault slew limit ends (0: not acting), consecutive
#: non-finite commands.
GUARD_STATE = Layout("guard_state", ["last", "have", "seen", "repeat", "travel", "bad",
                                     "v_prev", "have_v", "last2", "x_model", "model_start",
                                     "recover", "cmd_bad"])
(G_ON, G_LO, G_HI, G_SPIKE, G_STUCK_TICKS, G_STUCK_TRAVEL, G_TIMEOUT_TICKS, G_V_SAFE, G_RAMP,
 G_SLEW, G_PLAUSIBLE, G_RECOVERY_SLEW, G_RECOVERY_TICKS) = GUARD_PARAMS.indices(
    "on", "y_min", "y_max", "spike", "stuck_ticks", "stuck_travel", "timeout_ticks", "v_safe",
    "ramp", "slew", "plausible", "recovery_slew", "recovery_ticks"
)
(GS_LAST, GS_HAVE, GS_SEEN, GS_REPEAT, GS_TRAVEL, GS_BAD, GS_VPREV, GS_HAVE_V,
 GS_LAST2, GS_XMODEL, GS_MSTART, GS_RECOVER, GS_CMD_BAD) = GUARD_STATE.indices(
    "last", "have", "seen", "repeat", "travel", "bad", "v_prev", "have_v", "last2",
    "x_model", "model_start", "recover", "cmd_bad"
)
_REACQUIRE = 5
#: the same, for the C engine (PZD_GUARD_REACQUIRE, PZD_GUARD_PLAUSIBLE_REPEATS)
GUARD_REACQUIRE = _REACQUIRE
GUARD_PLAUSIBLE_REPEATS = 3
#: repeats of one value after which the model's travel meanwhile is judged
_PLAUSIBLE_REPEATS = 3.0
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
        ``max_slew``, and, with a recovery slew limit, at most ``recovery_slew`` (the
        ramp follows a fault); default 100 V/s, or ``max_slew`` or ``recovery_slew`` if
        one is smaller.
    max_slew : float
        Slew-rate limit of the command [V/s], from 0 V at start; 0 (default) for none.
        It holds on every path to the DAC: the law's command, the ramp to safety and
        the amplifier clamp.
    plausible_travel : float
        Net displacement [m] of the model's position of the applied voltages (``H(v)``)
        since a run of equal samples began (at least four of them) that makes the sensor
        stuck at once; the net one, not the path, so that a law chattering on a quiet
        quantized sensor at rest never adds up to it; default 20 µm (2900
        LSB of a 16-bit ADC over the default range).  A disturbance force ``F`` the
        controller rejects moves ``H(v)`` by ``F / k`` while the stage holds still
        (43 µm for the 3 N step of the force scenarios on Table 1's ``k``, but spread
        over the observer's settling, a few µm per tick at most: 3 equal samples
        happen at a turnaround), while a feedback running away on a stuck sample moves
        it by 5-15 µm per tick towards a rail 100 µm or more away; 0 turns the test
        off.
    recovery_slew : float
        Slew-rate limit after any fault [V/s], until the law's command has stayed within
        one tick's step of the voltage sent for ``recovery_settle``; default 1000 V/s
        (1 V per tick at 1 kHz): ten times the ramp to safety (at least an explicit
        ``ramp_rate``; a smaller one caps the default ramp), so the whole 140 V
        range is crossed in 0.14 s, far slower than the stage's mechanical time
        constants, while a recovery of 60 V takes 60 ms.  0 turns it off.  With
        ``max_slew`` the smaller one acts.
    recovery_settle : float
        Time [s] the law's command must stay within the recovery step before the limit
        ends; default 0.05 (the law's own transient after a fault is over by then, so
        no jump follows the release).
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
    plausible_travel: float = 20e-6
    recovery_slew: float = 1000.0
    recovery_settle: float = 0.05

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise ParameterError(f"enabled must be True or False, got {self.enabled!r}")
        lo, hi = check_finite("y_min", self.y_min), check_finite("y_max", self.y_max)
        object.__setattr__(self, "v_safe", check_finite("v_safe", self.v_safe))
        if lo >= hi:
            raise ParameterError(f"y_min must be < y_max, got {lo} and {hi}")
        for name in ("spike_threshold", "stuck_time", "timeout"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name)))
        for name in ("stuck_travel", "max_slew", "plausible_travel", "recovery_slew",
                     "recovery_settle"):
            object.__setattr__(self, name, check_nonnegative(name, getattr(self, name)))
        if self.ramp_rate is not None:
            ramp = check_positive("ramp_rate", self.ramp_rate)
            if self.max_slew > 0 and ramp > self.max_slew:
                raise ParameterError(
                    f"ramp_rate must be <= max_slew = {self.max_slew!r} V/s (the ramp to "
                    f"safety obeys the slew limit too), got {ramp!r}")
            if 0.0 < self.recovery_slew < ramp:
                raise ParameterError(
                    f"recovery_slew must be 0 (off) or >= ramp_rate = {ramp!r} V/s (the "
                    f"ramp to safety follows a fault, so it obeys the recovery slew limit "
                    f"too), got {self.recovery_slew!r}")
            object.__setattr__(self, "ramp_rate", ramp)

    @property
    def effective_ramp_rate(self) -> float:
        """The ramp rate used [V/s]: ``ramp_rate``, or by default 100 V/s capped at
        ``max_slew`` and ``recovery_slew`` (those that are on)."""
        if self.ramp_rate is not None:
            return float(self.ramp_rate)
        return min([_DEFAULT_RAMP] + [r for r in (self.max_slew, self.recovery_slew)
                                      if r > 0])

    def array(self, Ts: float, v_min: float | None = None,
              v_max: float | None = None) -> np.ndarray:
        """Parameter vector (``G_*`` layout) for a controller sampled at ``Ts``.

        Parameters
        ----------
        Ts : float
            Sampling period [s].
        v_min, v_max : float, optional
            The amplifier range [V] of the controller the guard is part of: ``v_safe``
            must lie within it (the ramp to safety must end at a voltage the amplifier
            can hold).

        Raises
        ------
        ParameterError
            ``v_safe`` outside ``[v_min, v_max]``.
        """
        if ((v_min is not None and self.v_safe < v_min)
                or (v_max is not None and self.v_safe > v_max)):
            raise ParameterError(
                f"guard v_safe must lie within the amplifier range [{v_min!r}, {v_max!r}] V, "
                f"got {self.v_safe!r}")
        return GUARD_PARAMS.pack(
            on=1.0 if self.enabled else 0.0, y_min=self.y_min, y_max=self.y_max,
            spike=self.spike_threshold, stuck_ticks=max(1, round(self.stuck_time / Ts)),
            stuck_travel=self.stuck_travel, timeout_ticks=max(1, round(self.timeout / Ts)),
            v_safe=self.v_safe, ramp=self.effective_ramp_rate * Ts, slew=self.max_slew * Ts,
            plausible=self.plausible_travel, recovery_slew=self.recovery_slew * Ts,
            recovery_ticks=max(1, round(self.recovery_settle / Ts)))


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
    if valid == 0.0 or not math.isfinite(y):
        code = DROPOUT if valid == 0.0 else NAN
        g[go + GS_MSTART] = g[go + GS_XMODEL]  # the model's motion counts from here on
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
            g[go + GS_MSTART] = g[go + GS_XMODEL]
        g[go + GS_SEEN] = y
        if (g[go + GS_REPEAT] >= q[qo + G_STUCK_TICKS]
                and g[go + GS_TRAVEL] >= q[qo + G_STUCK_TRAVEL]):
            code = STUCK
        elif (q[qo + G_PLAUSIBLE] > 0.0 and g[go + GS_REPEAT] >= _PLAUSIBLE_REPEATS
              and abs(g[go + GS_XMODEL] - g[go + GS_MSTART]) >= q[qo + G_PLAUSIBLE]):
            code = STUCK  # the model moved the stage, the sensor did not: implausible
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
        g[go + GS_RECOVER] = q[qo + G_RECOVERY_TICKS]
    return code


@part(error_model="numpy", _nrt=False)
def guard_limit(q: np.ndarray, qo: int, g: np.ndarray, go: int, v: float) -> float:
    """The guard's limits on a voltage command ``v``: a non-finite ``v`` held at the
    previous command (a ``command`` fault, counted in the state), the slew-rate limit
    from the previous command (after a fault the smaller of it and ``recovery_slew``,
    until the command is within that step again), and, after ``timeout`` consecutive
    bad samples or non-finite commands, the ramp towards ``v_safe`` in place of the
    law's command (the caller then clamps to the amplifier range and stores the result
    with :func:`guard_store`)."""
    if math.isfinite(v):
        g[go + GS_CMD_BAD] = 0.0
    else:
        g[go + GS_CMD_BAD] += 1.0
        g[go + GS_RECOVER] = q[qo + G_RECOVERY_TICKS]
    if g[go + GS_HAVE_V] > 0.0:
        v_prev = g[go + GS_VPREV]
        if not math.isfinite(v):
            v = v_prev
        slew = q[qo + G_SLEW]
        rs = q[qo + G_RECOVERY_SLEW]
        if g[go + GS_RECOVER] > 0.0 and rs > 0.0:
            if not slew > 0.0 or rs < slew:
                slew = rs
            if (g[go + GS_BAD] == 0.0 and g[go + GS_CMD_BAD] == 0.0
                    and abs(v - v_prev) <= rs):  # a calm tick: the recovery ends after enough
                g[go + GS_RECOVER] -= 1.0
            else:
                g[go + GS_RECOVER] = q[qo + G_RECOVERY_TICKS]
        if slew > 0.0:  # slew-rate limit
            v = min(v_prev + slew, max(v_prev - slew, v))
        if (g[go + GS_BAD] >= q[qo + G_TIMEOUT_TICKS]
                or g[go + GS_CMD_BAD] >= q[qo + G_TIMEOUT_TICKS]):  # blind: ramp to safety
            # (Guard keeps ramp <= slew, so the ramp obeys the slew limit as well)
            v = v_prev + min(q[qo + G_RAMP], max(-q[qo + G_RAMP], q[qo + G_V_SAFE] - v_prev))
    return v


@part(error_model="numpy", _nrt=False)
def guard_store(g: np.ndarray, go: int, v: float) -> None:
    """Remember the command ``v`` really sent (for the next tick's limits); a
    non-finite one (only with the guard's state never given a voltage) is not kept."""
    if math.isfinite(v):
        g[go + GS_VPREV] = v
        g[go + GS_HAVE_V] = 1.0


@part(error_model="numpy", _nrt=False)
def guard_model(g: np.ndarray, go: int, x_model: float) -> None:
    """Remember the model's position ``H(v)`` of the voltage sent (the implausibility
    test compares it with its value when the current run of equal samples began)."""
    if math.isfinite(x_model):
        g[go + GS_XMODEL] = x_model


@part(error_model="numpy", _nrt=False)
def guard_code(g: np.ndarray, go: int, code: int) -> int:
    """The tick's fault code: ``code`` of the sample, or ``command`` if the law's
    command was not finite."""
    return COMMAND if g[go + GS_CMD_BAD] > 0.0 else code


@part(error_model="numpy", _nrt=False)
def guard_hold(q: np.ndarray, qo: int, g: np.ndarray, go: int) -> float:
    """The voltage of a tick whose reference is not finite (a ``reference`` fault):
    the previous command (0 V before any), the post-fault limit armed; the law's state
    is left alone by the caller."""
    g[go + GS_RECOVER] = q[qo + G_RECOVERY_TICKS]
    return g[go + GS_VPREV] if g[go + GS_HAVE_V] > 0.0 else q[qo + G_V_SAFE]


@part(error_model="numpy", _nrt=False)
def ref_finite(ref: np.ndarray) -> bool:
    """Whether the tick's reference and its first two derivatives (``ref[0:3, 0]``) are
    all finite; else a ``reference`` fault (the one rule of every kernel, and of the
    exported C's ``pzd_ref_finite``)."""
    return (math.isfinite(ref[0, 0]) and math.isfinite(ref[1, 0])
            and math.isfinite(ref[2, 0]))


def guard_start(g: np.ndarray, go: int) -> None:
    """The guard's state before the first tick, in place at ``g[go:]``: the amplifier at
    0 V, so that the slew limit counts from there."""
    g[go + GS_HAVE_V] = 1.0
