r"""The paper's controllers for the piezo actuator (eqs. 30–36, corrected).

Nominal model after inverse-hysteresis compensation (eq. 31), force convention::

    m x'' + c x' + k x = u - d,        v = H^{-1}(u / k)            (eq. 30)

with ``e = x - x_d``, ``S = e' + lambda e`` (eq. 32).  Differentiating,
``m S' = u - d - c x' - k x - m x_d'' + m lambda e'``, so the law

.. math:: u = c\hat{x}' + k y + m(x_d'' - \lambda \hat{e}') + \hat d
              - \eta_1 S - \eta_2\,\mathrm{sat}(S/\phi)

gives ``m S' = -eta1 S - eta2 sat(S/phi) - (d - d_hat)``: ``eta1`` [N s/m] sets the
sliding-surface decay rate ``eta1 / m`` (550 1/s with Table 1: 0.55 per sample at 1 kHz),
``lambda`` [1/s] the error decay on the surface, ``eta2`` [N] the switching gain.
(The paper's eq. 33 prints ``- c x' - k x`` and ``m (x_d'' - lambda x')``; the signs
above are the ones that cancel the plant.)

Disturbance observer, in this force convention (``d = u - m x'' - c x' - k x``)::

    d_hat' = L (d - d_hat) - gamma S          (gamma = 0: eq. 9 / Theorem 2)

With ``V = m S^2 / 2 + d_tilde^2 / (2 gamma)`` and constant ``d``,
``V' = -eta1 S^2 - (L / gamma) d_tilde^2``: the ``-gamma S`` term (the paper's "+ S",
whose sign flips because its ``d`` is subtracted) cancels the cross term, so no
switching term is needed (Theorem 3, ``mdob-smc``).  Acceleration-free form
(eqs. 34–36): ``d_hat = z + p`` with ``p = -L m x'``, so ``p' = -L m x''`` and

    z' = L (u - c x' - k x - z - p) - gamma S

needs no acceleration (eq. 35 prints ``+ p``; it is ``- p`` with eq. 36's ``p``).
Because ``d`` is subtracted, a positive external force gives ``d_hat > 0``.

Discrete implementation at tick ``k`` (what the tests pin):

1. the velocity estimate ``v_k`` from ``y_k`` (and, for the model observer, the net
   force ``u_eff,k-1 - d_hat_k-1`` of the previous period);
2. ``S_k``, ``d_hat_k = z_k + p_k`` with ``p_k = -L m v_k``;
3. ``u_k`` from the law; ``x_cmd = u_k / k``; ``v = H^{-1}(x_cmd)``, clamped to the
   amplifier range; the forward model gives the force really commanded,
   ``u_eff,k = k H(v_clamped)`` (equal to ``u_k`` unless clamped);
4. ``z_{k+1} = z_k + Ts (L (u_eff,k - c v_k - k y_k - d_hat_k) - gamma S_k)``
   (forward Euler; stable and non-oscillating for ``0 < L Ts < 1``).

Measurement faults (:mod:`piezodob.control.guard`): a bad sample (NaN, dropout,
out of range, spike, stuck) is replaced by its prediction, the velocity estimate is
held and the observer frozen; after a timeout the voltage ramps to a safe value.
The command is never NaN.

Computation delay (``delay = 1``, the command computed at ``t_k`` acts from
``t_{k+1}``), when compensated (``compensate``; ``docs/theory.md`` §7.5): the law acts
on the state at ``t_{k+1}``, predicted by the nominal model's exact ZOH step from
``(y_k, v_k)`` under the net force applied meanwhile, ``u_pend - d_hat`` (a one-step
Smith predictor), with the reference there (previewed by ``Ts``); the observer
integrates the force applied over each period (the one computed a tick earlier, kept
in ``u_pend``).  Previewing the reference without predicting the state (the earlier
behaviour) asked the loop for a lead of one sample it had not lost: 3x worse.
Uncompensated, a told law runs its delay-0 law (measured better for ``smc`` and
``dob-smc``: :data:`COMPENSATED_MODES`).

First-order modes (``smc1``, ``dob-smc1``, ``mdob-smc1``; :class:`PiezoSMC1`, modes
3–5 of the same C law): ``S = e`` on ``c x' + k x = u - d``, a velocity-free observer
discretised exactly, and the ZOH-exact law; steps in :class:`PiezoSMC1`.

Anti-windup: the observer and the hysteresis memory see ``u_eff`` (the clamped
force), never the unreachable one.  The observer can be switched on at a tick
``k_on`` without a bump: ``z`` is set so that ``d_hat = 0`` there, before it the
law uses ``d_hat = 0``.

The law is C, written once: ``src/piezodob/_c/include/pzd_law_smc.h`` (``pzd_law_smc``
for modes 0–2, ``pzd_law_smc1`` for modes 3–5, behind the guard of ``pzd_guard.h``, the
velocity estimators of ``pzd_velocity.h`` and ``pzd_guarded_voltage`` of
``pzd_compensator.h``), what the simulator runs and ``export-c`` ships.  The classes
here validate the gains, pack the parameter and state vectors (:data:`SMC_PARAMS`,
:data:`SMC_STATE`) and call that C from their ``step``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, ClassVar, Literal, cast

import numpy as np

from piezodob._c._control import step as _c_step
from piezodob._validation import check_finite, check_int, check_nonnegative, check_positive
from piezodob.control.base import KernelStep, check_pi_model
from piezodob.control.compensator import (
    COMPENSATOR,
    compensator_block,
    compensator_state,
)
from piezodob.control.guard import GUARD_PARAMS, GUARD_STATE, Guard, guard_start
from piezodob.control.velocity import (
    N_VEL_PARAMS,
    VEL_STATE,
    FilteredDifference,
    LevantDifferentiator,
    ModelObserver,
    OracleVelocity,
)
from piezodob.discrete import zoh
from piezodob.errors import ParameterError, PiezodobTypeError
from piezodob.hysteresis.base import PlayHysteresis
from piezodob.layout import Layout

__all__ = ["COMPENSATED_MODES", "KIND_PIEZO_SMC", "SMC1_DEFAULTS", "SMC_PARAMS", "SMC_SIGNALS",
           "SMC_STATE", "PiezoSMC", "PiezoSMC1", "nominal_zoh"]

KIND_PIEZO_SMC = 3
MODES = {"smc": 0, "dob-smc": 1, "mdob-smc": 2}
#: the first-order modes (:class:`PiezoSMC1`), run by the same C law
MODES1 = {"smc1": 3, "dob-smc1": 4, "mdob-smc1": 5}
# the modes under the names the C engine's generated header gives them (PZD_SMC_MODE_*)
(SMC_MODE_SMC, SMC_MODE_DOB, SMC_MODE_MDOB, SMC_MODE_SMC1, SMC_MODE_DOB1,
 SMC_MODE_MDOB1) = range(6)

#: Parameter vector head of the C law (the compensator's packed chains
#: follow it): the mode, the nominal model, the gains, ``Ts``, the observer's switch-on
#: tick, the velocity estimator's kind, anti-windup (0/1), the preview ``tau``, the
#: computation delay (samples), the first-order modes' sampled poles (model
#: ``a = exp(-k Ts/c)``, surface ``q = exp(-eta1 Ts/c)``, observer step
#: ``ell = 1 - exp(-L Ts)``), then the velocity estimator's, the guard's and the
#: compensator's blocks.
SMC_PARAMS = Layout("piezo_smc_params", [
    "mode", "m", "c", "k", "lam", "eta1", "eta2", "phi", "L", "gamma", "Ts", "k_on",
    "vel_kind", "anti_windup", "preview", "delay", "a1", "q1", "ell", ("pred_ad", 4),
    ("pred_bd", 2), ("velocity", N_VEL_PARAMS), ("guard", GUARD_PARAMS), ("cb", COMPENSATOR)])
#: State head (the compensator's play states follow it): the observer's ``z``, the
#: force applied over the last period, the last ``d_hat``, whether the observer is on,
#: the force waiting out the computation delay, the last position used and whether it
#: was a valid sample, the last ``S`` (first-order modes), then the velocity
#: estimator's and the guard's blocks.
SMC_STATE = Layout("piezo_smc_state", ["z", "u_eff", "d_hat", "active", "u_pend", "y_prev",
                                       "prev_ok", "S_prev", "x_model", "v_prev",
                                       ("velocity", VEL_STATE), ("guard", GUARD_STATE)])
#: Recorded signals.
SMC_SIGNALS = Layout("piezo_smc_signals", ["S", "d_hat", "u_force", "v_hat", "fault"])

#: index of the first forward play state in the state vector (the compensator's
#: forward plays, then its scratch)
S_ZF = SMC_STATE.size


#: switch-on tick meaning "never" (exact in float64 and in int64)
NEVER_TICK = 2**53


def switch_on_tick(t_on: float, Ts: float) -> int:
    """The first tick of the observer, ``round(t_on / Ts)``; :data:`NEVER_TICK` for a
    time beyond any run (``inf`` or huge: no int64 overflow in the kernel)."""
    ticks = t_on / Ts
    return NEVER_TICK if not ticks < NEVER_TICK else round(ticks)


def nominal_zoh(m: float, c: float, k: float, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """``Ad`` (2x2, row-major) and ``Bd`` (2) of the exact ZOH discretization of the
    nominal model ``m x'' + c x' + k x = u`` (state ``[x, x']``, input the net force):
    the one-step predictor of the told delay (``docs/theory.md`` §7.5)."""
    A = np.array([[0.0, 1.0], [-k / m, -c / m]])
    B = np.array([0.0, 1.0 / m])
    Ad, Bd = zoh(A, B, Ts)
    return Ad.ravel(), Bd.ravel()


#: the modes whose told delay is compensated by default (``compensate=None``): the ones
#: the one-step predictor helps, measured (``python benchmarks/bench_delay.py``;
#: ``docs/theory.md`` §7.5); the others run their delay-0 law when told
COMPENSATED_MODES = frozenset({"mdob-smc", "smc1", "dob-smc1", "mdob-smc1"})


def _check_model_mode_delay(ctrl: PiezoSMC | PiezoSMC1, modes: dict[str, int]) -> int:
    """The checks both sliding-mode classes share first: the mode (one of ``modes``),
    the delay and ``compensate`` (``None`` resolved by :data:`COMPENSATED_MODES`;
    stored).  Returns the delay."""
    if ctrl.mode not in modes:
        raise ParameterError(f"mode must be one of {tuple(modes)}, got {ctrl.mode!r}")
    delay = check_int("delay", ctrl.delay, 0, 1)
    object.__setattr__(ctrl, "delay", delay)
    if ctrl.compensate is None:
        object.__setattr__(ctrl, "compensate", ctrl.mode in COMPENSATED_MODES)
    elif not isinstance(ctrl.compensate, bool):
        raise PiezodobTypeError(f"compensate must be True, False or None, got "
                                f"{ctrl.compensate!r}")
    return delay


def _law_delay(ctrl: PiezoSMC | PiezoSMC1) -> float:
    """The delay the C law compensates: ``delay`` if ``compensate``, else 0 (the
    delay-0 law)."""
    return float(ctrl.delay) if ctrl.compensate else 0.0


def _check_gains_and_limits(ctrl: PiezoSMC | PiezoSMC1, positive: tuple[str, ...]) -> None:
    """The gains named in ``positive`` > 0; ``eta2``, ``phi``, ``observer_on`` >= 0; the
    amplifier range; the guard (stored as floats)."""
    for name in positive:
        object.__setattr__(ctrl, name, check_positive(name, getattr(ctrl, name)))
    for name in ("eta2", "phi", "observer_on"):
        object.__setattr__(ctrl, name, check_nonnegative(name, getattr(ctrl, name)))
    for name in ("v_min", "v_max"):
        object.__setattr__(ctrl, name, check_finite(name, getattr(ctrl, name)))
    if ctrl.v_min >= ctrl.v_max:
        raise ParameterError(f"v_min must be < v_max, got {ctrl.v_min} and {ctrl.v_max}")
    check_pi_model(ctrl.model, ctrl.v_min, ctrl.v_max)
    if not isinstance(ctrl.guard, Guard):
        raise PiezodobTypeError(f"guard must be a Guard, got {type(ctrl.guard).__name__}")


@dataclass(frozen=True, eq=False)
class PiezoSMC(KernelStep):
    """Sliding-mode control of the piezo actuator, with or without the observer.

    Parameters
    ----------
    model : PlayHysteresis
        The identified hysteresis model ``x = H(v)`` (classical or modified PI);
        its exact inverse compensates the actuator (eq. 30).
    mode : {"smc", "dob-smc", "mdob-smc"}
        ``smc``: no observer (the paper's Sec. 4.2 controller); ``dob-smc``: the
        observer of eq. 9 with the switching term (Theorem 2); ``mdob-smc``: the
        observer with sliding-surface feedback, no switching term (Theorem 3).
    m, c, k : float
        Nominal model [kg, N s/m, N/m]; default Table 1 (2, 3000, 70 000).
    lam : float
        Sliding-surface slope lambda [1/s]; default 150 (Table 1).
    eta1 : float
        Proportional reaching gain [N s/m]; default 1100 (Table 1).
    eta2 : float
        Switching gain [N] (ignored by ``mdob-smc``); default 3 (about the size of
        the external forces of the paper's experiments).
    phi : float
        Boundary layer [m/s] of ``sat(S/phi)``; 0 for a pure ``sgn``; default 1e-3,
        so that inside the layer the switching term adds ``eta2/phi = 3000`` N s/m
        to ``eta1`` (a thinner layer chatters on the sensor noise).
    L : float
        Observer gain [1/s]; default 20 (Table 1); requires ``0 < L Ts < 1``.
    gamma : float
        Gain of the sliding-surface feedback in the modified observer [N/m];
        default 1 (as printed; in SI it is small: it raises the observer's
        effective bandwidth from ``L`` to ``L + gamma / eta1``).
    Ts : float
        Sampling period [s]; default 1e-3.
    observer_on : float
        Time [s] at which the observer is switched on (bumplessly); default 0.
    v_min, v_max : float
        Amplifier range [V] the command is clamped to; default -20, 120.
    anti_windup : bool
        Feed the observer the force really commanded after clamping (default
        True); False feeds it the unclamped law output (for comparison only).
    velocity : FilteredDifference, LevantDifferentiator, ModelObserver or OracleVelocity
        Velocity estimator; default ``FilteredDifference(50)`` (chosen by
        measurement: ``python benchmarks/smc_velocity_estimators.py``, see ``docs/theory.md``).
        ``OracleVelocity`` (true velocity) is for error budgets only.
    guard : Guard
        Measurement supervision, fault handling, slew limit and the safe ramp
        (:mod:`piezodob.control.guard`); on by default.
    preview : float
        Reference preview ``tau`` [s], >= 0: the law tracks ``x_d(t_k + tau)``
        (second-order Taylor from the reference's derivatives).  ``Ts / 2`` offsets
        the zero-order hold's average delay; default 0 (the paper's law).
    delay : {0, 1}, default 0
        Samples of computation delay the controller runs with (the bench's
        ``simulate(..., delay=True)`` is 1).
    compensate : bool or None, default None
        With ``delay = 1``: compensate it (the law on the state at ``t_{k+1}`` predicted
        by the nominal model's exact ZOH step under ``u_pend - d_hat``, the reference
        previewed by ``Ts`` more, the observer and the model-based velocity estimator fed
        the force really applied over each period), or run the delay-0 law.  ``None``:
        the measured choice, :data:`COMPENSATED_MODES` (``mdob-smc`` only: for ``smc``
        and ``dob-smc`` every predictor tried tracked worse on the delayed bench than
        the delay-0 law, whose loop absorbs the sample; ``docs/theory.md`` §7.5).

    Notes
    -----
    Loop margins of the Table 1 defaults on the nominal linear plant
    (:func:`piezodob.control.margins.loop_margins`; ``docs/theory.md`` §7.5), phase
    margin [deg] / delay margin [samples] / gain margin, told of the delay (``smc``,
    ``dob-smc``: the delay-0 law with the delay; ``mdob-smc``: compensated):

    ==========  ===================  ===================
    mode        delay 0              delay 1
    ==========  ===================  ===================
    smc         95.5 / 6.74 / 8.99   81.3 / 5.74 / 3.05
    dob-smc     87.1 / 5.89 / 8.80   72.3 / 4.89 / 2.97
    mdob-smc    53.6 / 16.4 / 2.09   66.9 / 14.1 / 6.46
    ==========  ===================  ===================
    """

    model: PlayHysteresis
    mode: Literal["smc", "dob-smc", "mdob-smc"] = "mdob-smc"
    m: float = 2.0
    c: float = 3000.0
    k: float = 70000.0
    lam: float = 150.0
    eta1: float = 1100.0
    eta2: float = 3.0
    phi: float = 1e-3
    L: float = 20.0
    gamma: float = 1.0
    Ts: float = 1e-3
    observer_on: float = 0.0
    v_min: float = -20.0
    v_max: float = 120.0
    anti_windup: bool = True
    velocity: FilteredDifference | LevantDifferentiator | ModelObserver | OracleVelocity = (
        field(default_factory=lambda: FilteredDifference(50.0)))
    preview: float = 0.0
    guard: Guard = field(default_factory=Guard)
    delay: int = 0
    compensate: bool | None = None

    kind: ClassVar[int] = KIND_PIEZO_SMC
    signal_names: ClassVar[tuple[str, ...]] = SMC_SIGNALS.names()
    uses_oracle: ClassVar[bool] = False

    if TYPE_CHECKING:  # derived in __post_init__ (for the type checker only)
        _p: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        _check_model_mode_delay(self, MODES)
        _check_gains_and_limits(self, ("m", "c", "k", "lam", "eta1", "L", "gamma", "Ts"))
        if not self.L * self.Ts < 1.0:
            raise ParameterError(
                f"L = {self.L} is too large for Ts = {self.Ts}: the forward-Euler observer "
                f"needs 0 < L*Ts < 1 (its pole 1 - L*Ts in (0, 1)), i.e. L < {1 / self.Ts:g}"
            )
        if not isinstance(self.velocity, FilteredDifference | LevantDifferentiator
                          | ModelObserver | OracleVelocity):
            raise PiezodobTypeError(
                "velocity must be a FilteredDifference, LevantDifferentiator, ModelObserver "
                f"or OracleVelocity, got {type(self.velocity).__name__}"
            )
        object.__setattr__(self, "preview", check_nonnegative("preview", self.preview))
        # the true velocity comes through the oracle input: declare it
        object.__setattr__(self, "uses_oracle", isinstance(self.velocity, OracleVelocity))
        object.__setattr__(self, "_p", self._build_params())

    def _build_params(self) -> np.ndarray:
        block, tail = compensator_block(self.model, self.v_min, self.v_max,
                                        SMC_PARAMS.size)
        vel_kind, vel_q = self.velocity.arrays(self.m, self.c, self.k, self.Ts)
        pred_ad, pred_bd = nominal_zoh(self.m, self.c, self.k, self.Ts)
        head = SMC_PARAMS.pack(
            mode=MODES[self.mode], m=self.m, c=self.c, k=self.k, lam=self.lam,
            eta1=self.eta1, eta2=self.eta2, phi=self.phi, L=self.L, gamma=self.gamma,
            Ts=self.Ts, k_on=switch_on_tick(self.observer_on, self.Ts), vel_kind=vel_kind,
            anti_windup=1.0 if self.anti_windup else 0.0, preview=self.preview,
            delay=_law_delay(self), pred_ad=pred_ad, pred_bd=pred_bd, velocity=vel_q,
            guard=self.guard.array(self.Ts, self.v_min, self.v_max),
            cb=block)
        return np.concatenate([head, tail])

    def params(self) -> np.ndarray:
        """Parameter vector of the C law (:data:`SMC_PARAMS`, then the
        compensator's packed chains)."""
        return self._p.copy()

    def initial_state(self) -> np.ndarray:
        """:data:`SMC_STATE`, then the forward plays (n) and scratch (n); the forward
        plays start at the model's initial state."""
        s = compensator_state(self.model, S_ZF)
        guard_start(s, SMC_STATE.index("guard"))
        return s

    def _kernel_step(
        self, state: np.ndarray, k: int, y: np.ndarray, ref: np.ndarray,
        oracle: np.ndarray, u_out: np.ndarray, sig: np.ndarray,
    ) -> None:
        """The C step of :meth:`step` (:mod:`piezodob._c._control`; C-contiguous arrays:
        the simulator's own)."""
        _c_step(KIND_PIEZO_SMC, self._p, state, k, y, ref, oracle, u_out, sig)


#: Default gains of :class:`PiezoSMC1` by mode and computation delay: ``eta1`` [N/m],
#: ``L`` [1/s], ``gamma`` [N/(m s)].  The rule (``docs/theory.md`` §7.6), on the
#: second-order linear plant with the delay the controller is told: nominal phase margin
#: >= 30 deg and delay margin >= 1.25 samples; on every +-20 % corner of (m, c, k) gain
#: margin >= 1.5 and phase margin >= 15 deg; within it, the smallest RMS error on ``sine``.
SMC1_DEFAULTS = {
    ("smc1", 0): {"eta1": 2.0e6, "L": 375.0, "gamma": 1.0},
    ("smc1", 1): {"eta1": 2.0e6, "L": 375.0, "gamma": 1.0},
    ("dob-smc1", 0): {"eta1": 7.5e5, "L": 375.0, "gamma": 1.0},
    ("dob-smc1", 1): {"eta1": 6.0e5, "L": 300.0, "gamma": 1.0},
    ("mdob-smc1", 0): {"eta1": 7.5e5, "L": 375.0, "gamma": 1.0e8},
    ("mdob-smc1", 1): {"eta1": 6.0e5, "L": 300.0, "gamma": 5.0e7},
}


@dataclass(frozen=True, eq=False)
class PiezoSMC1(KernelStep):
    r"""First-order sliding-mode control of the piezo actuator (``smc1``, ``dob-smc1``,
    ``mdob-smc1``): the paper's method for relative degree one.

    The Table 1 actuator is over-damped (poles -23.8 and -1476 rad/s).  Neglecting the
    fast (mass) pole, the compensated actuator is, in the force convention of
    :class:`PiezoSMC` (``v = H^{-1}(u / k)``)::

        c x' + k x = u - d,         d = d_31 + m x''  (the mass force is part of d)

    With ``S = e = x - x_d``, ``c S' = u - d - k x - c x_d'``, and the law
    ``u = k x + c x_d' + d_hat - eta1 S - eta2 sat(S / phi)`` gives
    ``c S' = -eta1 S - eta2 sat(S/phi) - d_tilde``: the surface decays at ``eta1 / c``.
    No velocity is needed (the law and the observers are velocity-free).

    Sampled implementation, tick ``k`` (exact ZOH of the first-order model,
    ``a = exp(-k Ts / c)``: ``x_{k+1} = a x_k + (1 - a)(u_k - d) / k``):

    1. guard (:mod:`piezodob.control.guard`); a bad sample is replaced by the model's
       prediction ``a x_{k-1} + (1 - a)(u_{k-1} - d_hat) / k`` and the observer frozen;
       after the timeout the voltage ramps to ``v_safe``;
    2. observer (``dob-smc1``, ``mdob-smc1``; current form, valid ``y_{k-1}, y_k``):
       ``d_meas = u_a - (k / (1 - a)) (y_k - a y_{k-1})`` is the constant force that
       explains the last period exactly (``u_a`` the force applied over it);
       ``d_hat_k = (1 - ell) d_hat_{k-1} + ell d_meas - gamma Ts S_{k-1}``,
       ``ell = 1 - exp(-L Ts)`` (the exact image of ``d_hat' = L (d - d_hat)``), the
       last term only in ``mdob-smc1`` (Theorem 3: ``d_hat' = L (d - d_hat) - gamma S``);
    3. with ``delay = 1`` (compensated) the position at ``t_{k+1}`` is predicted with
       the force applied meanwhile, ``a y_k + (1 - a)(u_pend - d_hat_k) / k``, and the
       reference taken there; without an observer (``smc1``, or before
       ``observer_on``) the classic Smith predictor instead, ``y_k`` plus the increment
       of the nominal model run in parallel on the applied force (state ``x_model``),
       whose prediction error vanishes at rest (the d-blind prediction multiplied the
       static error by ``1 + a - q``: ``docs/theory.md`` §7.5);
    4. law (the ZOH-exact image of the continuous law: on the nominal model with
       ``d_hat = d`` and ``eta2 = 0``, ``S_{k+1} = q S_k``, ``q = exp(-eta1 Ts / c)``)::

           u_k = d_hat_k + (k / (1 - a)) (x_d,k+1 + q S_k - a x_k) - eta2 sat(S_k / phi)

       (``x_d,k+1`` by second-order Taylor); ``eta2`` only in ``smc1``/``dob-smc1``;
    5. ``v = clamp(H^{-1}(u / k))``; the observer is fed the force of the clamped
       voltage (anti-windup).

    The derivation, the Lyapunov arguments, the effect of the neglected mass pole and
    the delay are in ``docs/theory.md`` §7.6.  It shares the C law of :class:`PiezoSMC`
    (``pzd_law_smc1`` of ``pzd_law_smc.h``, kind :data:`KIND_PIEZO_SMC`, modes 3–5) and
    its layouts, so it adds no loop; it is its own class because its gains have other
    units (``eta1`` [N/m], ``phi`` [m]), there is no ``lambda`` and no velocity
    estimator.

    Parameters
    ----------
    model : PlayHysteresis
        The identified hysteresis model ``x = H(v)`` (classical or modified PI).
    mode : {"smc1", "dob-smc1", "mdob-smc1"}
        No observer; the observer with the switching term (Theorem 2 analogue); the
        modified observer, no switching term (Theorem 3 analogue).
    c, k : float
        Nominal damping and stiffness [N s/m, N/m]; default Table 1.
    m : float
        Nominal mass [kg] (default Table 1); not used by the law, only by
        :meth:`mass_pole_condition`.
    eta1 : float, optional
        Reaching gain [N/m], > 0: the surface pole ``eta1 / c``.  Default
        (:data:`SMC1_DEFAULTS`, by mode and delay): with an observer 7.5e5 (250 rad/s)
        for delay 0 and 6e5 (200 rad/s) for delay 1; 2e6 (667 rad/s) for ``smc1``.
    eta2 : float
        Switching gain [N], >= 0 (``smc1``, ``dob-smc1``); default 0.01.
    phi : float
        Boundary layer [m] of ``sat(S / phi)``, >= 0 (0: ``sgn``); default 5e-8, so that
        inside the layer the switching adds ``eta2 / phi = 2e5`` N/m to ``eta1``.
    L : float, optional
        Observer bandwidth [1/s], ``0 < L Ts < pi``; default 375 (delay 0), 300
        (delay 1).
    gamma : float, optional
        Surface feedback of the modified observer [N/(m s)], > 0; default 1e8 (delay 0)
        and 5e7 (delay 1) for ``mdob-smc1`` (it adds ``gamma`` to the low-frequency
        disturbance rejection ``eta1 L``), 1 otherwise (unused).
    Ts : float, default 1e-3
        Sampling period [s].
    observer_on : float, default 0
        Time [s] at which the observer is switched on (bumplessly).
    v_min, v_max : float, default -20, 120
        Amplifier range [V].
    anti_windup : bool, default True
        Feed the observer the force of the clamped voltage.
    guard : Guard
        Measurement supervision; on by default.
    delay : {0, 1}, default 0
        Samples of computation delay the controller runs with.
    compensate : bool or None, default None
        With ``delay = 1``: compensate it (step 3) or run the delay-0 law.  ``None``:
        :data:`COMPENSATED_MODES`, all three modes (``smc1``'s told law tracks
        1.0-1.5x worse on the nominal delayed bench than its delay-0 law, but keeps PM
        56.6 deg and 2.85 samples of delay margin where the delay-0 law has 30.0 deg,
        1.03 samples and a gain margin of 1.01 on the worst +-20 % corner: the
        delay-free loop it restores tracks worse there than the delayed one, whose
        ringing dithers the hysteresis residual; ``docs/theory.md`` §7.5, "``smc1``:
        told against untold").

    Notes
    -----
    Loop margins of the defaults on the nominal second-order linear plant with the
    delay the controller is told (:func:`piezodob.control.margins.loop_margins`;
    ``docs/theory.md`` §7.6), phase margin / delay margin [samples]:

    ==========  ==============  ==============
    mode        delay 0         delay 1
    ==========  ==============  ==============
    smc1        59.1 / 2.03     56.6 / 2.85
    dob-smc1    40.4 / 1.32     36.5 / 1.76
    mdob-smc1   36.6 / 1.31     34.3 / 1.80
    ==========  ==============  ==============

    Signals (the layout of :class:`PiezoSMC`): ``S`` [m], ``d_hat`` [N], ``u_force`` [N],
    ``v_hat`` (the first-order model's velocity ``(u_a - d_hat - k y) / c`` [m/s]),
    ``fault``.
    """

    model: PlayHysteresis
    mode: Literal["smc1", "dob-smc1", "mdob-smc1"] = "mdob-smc1"
    c: float = 3000.0
    k: float = 70000.0
    m: float = 2.0
    eta1: float | None = None
    eta2: float = 0.01
    phi: float = 5e-8
    L: float | None = None
    gamma: float | None = None
    Ts: float = 1e-3
    observer_on: float = 0.0
    v_min: float = -20.0
    v_max: float = 120.0
    anti_windup: bool = True
    guard: Guard = field(default_factory=Guard)
    delay: int = 0
    compensate: bool | None = None

    kind: ClassVar[int] = KIND_PIEZO_SMC
    signal_names: ClassVar[tuple[str, ...]] = SMC_SIGNALS.names()
    uses_oracle: ClassVar[bool] = False

    if TYPE_CHECKING:  # derived in __post_init__ (for the type checker only)
        _p: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        delay = _check_model_mode_delay(self, MODES1)
        for name, val in SMC1_DEFAULTS[self.mode, delay].items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, val)
        _check_gains_and_limits(self, ("c", "k", "m", "eta1", "L", "gamma", "Ts"))
        eta1, L, gamma = self._filled()
        if not L * self.Ts < math.pi:
            raise ParameterError(
                f"L = {L} is too large for Ts = {self.Ts}: the sampled observer needs "
                f"L*Ts < pi (Nyquist), i.e. L < {math.pi / self.Ts:g}")
        if not isinstance(self.anti_windup, bool):
            raise PiezodobTypeError(f"anti_windup must be True or False, got "
                                    f"{self.anti_windup!r}")
        block, tail = compensator_block(self.model, self.v_min, self.v_max, SMC_PARAMS.size)
        Ts = self.Ts
        head = SMC_PARAMS.pack(
            mode=MODES1[self.mode], m=self.m, c=self.c, k=self.k, eta1=eta1,
            eta2=self.eta2, phi=self.phi, L=L, gamma=gamma, Ts=Ts,
            k_on=switch_on_tick(self.observer_on, Ts),
            anti_windup=1.0 if self.anti_windup else 0.0, delay=_law_delay(self),
            a1=math.exp(-self.k * Ts / self.c), q1=math.exp(-eta1 * Ts / self.c),
            ell=-math.expm1(-L * Ts), guard=self.guard.array(Ts, self.v_min, self.v_max),
            cb=block)
        object.__setattr__(self, "_p", np.concatenate([head, tail]))

    def _filled(self) -> tuple[float, float, float]:
        """``eta1, L, gamma``: given, or filled in by ``__post_init__`` (never None)."""
        return cast(float, self.eta1), cast(float, self.L), cast(float, self.gamma)

    def mass_pole_condition(self) -> float:
        """The continuous-time stability margin with the mass back in (``docs/theory.md``
        §7.6): the Routh quantity ``c (c L + eta) - m (eta L + gamma)``, with
        ``eta = eta1 + eta2 / phi`` (the gain inside the boundary layer; ``eta1`` for
        ``mdob-smc1``, whose ``gamma`` counts); the observer-free ``smc1`` is always
        stable (returns ``inf``).  The continuous loop on ``m x'' + c x' + k x = u - d``
        is stable iff it is positive (sampling and delay: :mod:`..margins`)."""
        if self.mode == "smc1":
            return math.inf
        mdob = self.mode == "mdob-smc1"
        eta1, L, gamma = self._filled()
        eta = eta1 + (self.eta2 / self.phi if not mdob and self.phi > 0.0 else 0.0)
        g = gamma if mdob else 0.0
        return self.c * (self.c * L + eta) - self.m * (eta * L + g)

    def params(self) -> np.ndarray:
        """Parameter vector of the C law (:data:`SMC_PARAMS`, then the
        compensator's packed chains)."""
        return self._p.copy()

    def initial_state(self) -> np.ndarray:
        """:data:`SMC_STATE`, then the forward plays (at the model's initial state) and
        scratch."""
        s = compensator_state(self.model, S_ZF)
        guard_start(s, SMC_STATE.index("guard"))
        return s

    def _kernel_step(
        self, state: np.ndarray, k: int, y: np.ndarray, ref: np.ndarray,
        oracle: np.ndarray, u_out: np.ndarray, sig: np.ndarray,
    ) -> None:
        """The C step of :meth:`step` (:mod:`piezodob._c._control`; C-contiguous arrays:
        the simulator's own)."""
        _c_step(KIND_PIEZO_SMC, self._p, state, k, y, ref, oracle, u_out, sig)
