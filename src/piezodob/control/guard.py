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
                   restarts it); once called stuck, the run of equal samples stays
                   stuck until the value changes
6      command     the controller's own command is not finite (a NaN or infinite gain,
                   an overflow): the last voltage is held (ramped to ``v_safe`` after
                   ``timeout``), never clamped to a rail
7      reference   the reference or one of its derivatives is not finite: the last
                   voltage is held and the law's state is not updated
=====  ==========  ==================================================================

On a bad sample the controller does not use it and freezes its observer (its disturbance
estimate is held): the full-order sliding-mode laws (:mod:`piezodob.control.piezo_smc`)
act on the state the nominal model reaches from the last one under the net force applied
(its exact ZOH step), the first-order ones on the model's one-step prediction, ADRC on its
observer's prediction, PID on its last error (the integral and derivative frozen); after
``timeout`` of consecutive bad samples it ramps the voltage to ``v_safe`` and holds it
until valid samples return.  After any fault the command's slew is limited to
``recovery_slew`` until the law's command has stayed within one tick's step of the
voltage sent for ``recovery_settle`` (bumpless recovery; nominal runs, without faults, are
not limited).  The per-tick
code is exposed as the controller's
``"fault"`` signal, so the counts are ``numpy.bincount`` of it.

The supervision is C, written once: ``src/piezodob/_c/include/pzd_guard.h``
(``pzd_guard_sample`` classifies a sample, ``pzd_guard_limit`` / ``pzd_guard_store`` /
``pzd_guard_model`` limit and remember the command, ``pzd_guard_code`` and
``pzd_guard_hold`` give the tick's code and the voltage of a ``reference`` fault,
``pzd_ref_finite`` the one rule of fault 7), inlined into every controller that has a
guard.  This module declares the settings (:class:`Guard`, packed by
:meth:`Guard.array` into :data:`GUARD_PARAMS`), the state layout :data:`GUARD_STATE`,
the fault codes and names, and :func:`guard_start`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from piezodob._validation import check_finite, check_nonnegative, check_positive
from piezodob.errors import ParameterError
from piezodob.layout import Layout

__all__ = [
    "FAULT_NAMES",
    "GUARD_PARAMS",
    "GUARD_STATE",
    "Guard",
    "guard_start",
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
                                     "recover", "cmd_bad", "stuck"])
#: the guard state slot ``guard_start`` sets
_GS_HAVE_V = GUARD_STATE.index("have_v")
#: bad ticks in a row after which a sample is no longer tested for a spike (taken to
#: re-acquire), and the repeats of one value after which the model's travel meanwhile is
#: judged: the C guard's PZD_GUARD_REACQUIRE and PZD_GUARD_PLAUSIBLE_REPEATS
GUARD_REACQUIRE = 5
GUARD_PLAUSIBLE_REPEATS = 3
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
        """Parameter vector (:data:`GUARD_PARAMS`) for a controller sampled at ``Ts``.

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


def guard_start(g: np.ndarray, go: int) -> None:
    """The guard's state before the first tick, in place at ``g[go:]``: the amplifier at
    0 V, so that the slew limit counts from there."""
    g[go + _GS_HAVE_V] = 1.0
