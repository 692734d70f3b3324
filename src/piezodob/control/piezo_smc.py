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

Anti-windup: the observer and the hysteresis memory see ``u_eff`` (the clamped
force), never the unreachable one.  The observer can be switched on at a tick
``k_on`` without a bump: ``z`` is set so that ``d_hat = 0`` there, before it the
law uses ``d_hat = 0``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar, Literal

import numba
import numpy as np

from piezodob._validation import check_finite, check_nonnegative, check_positive
from piezodob.control.base import PIEZO_ORACLE, Y_VALID, Y_VALUE
from piezodob.control.compensator import (
    COMPENSATOR,
    apply_voltage,
    compensator_block,
    inverse_voltage,
)
from piezodob.control.guard import (
    G_TIMEOUT_TICKS,
    GS_BAD,
    GS_LAST,
    GUARD_PARAMS,
    GUARD_STATE,
    Guard,
    guard_limit,
    guard_sample,
    guard_store,
)
from piezodob.control.velocity import (
    N_VEL_PARAMS,
    VEL_ORACLE,
    VEL_STATE,
    VS_STARTED,
    VS_V,
    FilteredDifference,
    LevantDifferentiator,
    ModelObserver,
    OracleVelocity,
    velocity_hold,
    velocity_step,
)
from piezodob.errors import ParameterError, PiezodobTypeError
from piezodob.hysteresis.base import PlayHysteresis
from piezodob.layout import Layout

__all__ = ["KIND_PIEZO_SMC", "SMC_PARAMS", "SMC_SIGNALS", "SMC_STATE", "PiezoSMC",
           "piezo_smc_step"]

KIND_PIEZO_SMC = 3
MODES = {"smc": 0, "dob-smc": 1, "mdob-smc": 2}
_SMC, _DOB, _MDOB = 0, 1, 2

#: Parameter vector head of :func:`piezo_smc_step` (the compensator's packed chains
#: follow it): the mode, the nominal model, the gains, ``Ts``, the observer's switch-on
#: tick, the velocity estimator's kind, anti-windup (0/1), the preview ``tau``, then the
#: velocity estimator's, the guard's and the compensator's blocks.
SMC_PARAMS = Layout("piezo_smc_params", [
    "mode", "m", "c", "k", "lam", "eta1", "eta2", "phi", "L", "gamma", "Ts", "k_on",
    "vel_kind", "anti_windup", "preview", ("velocity", N_VEL_PARAMS),
    ("guard", GUARD_PARAMS), ("cb", COMPENSATOR)])
#: State head (the compensator's play states follow it): the observer's ``z``, the
#: force fed to it last tick, the last ``d_hat``, whether the observer is on, then the
#: velocity estimator's and the guard's blocks.
SMC_STATE = Layout("piezo_smc_state", ["z", "u_eff", "d_hat", "active",
                                       ("velocity", VEL_STATE), ("guard", GUARD_STATE)])
#: Recorded signals.
SMC_SIGNALS = Layout("piezo_smc_signals", ["S", "d_hat", "u_force", "v_hat", "fault"])

(P_MODE, P_M, P_C, P_K, P_LAM, P_ETA1, P_ETA2, P_PHI, P_L, P_GAMMA, P_TS, P_K_ON, P_VEL_KIND,
 P_AW, P_PREVIEW, P_VEL, P_GUARD, P_CB, P_VMIN, P_VMAX) = SMC_PARAMS.indices(
    "mode", "m", "c", "k", "lam", "eta1", "eta2", "phi", "L", "gamma", "Ts", "k_on", "vel_kind",
    "anti_windup", "preview", "velocity", "guard", "cb", "cb.v_min", "cb.v_max"
)
(S_Z, S_UEFF, S_DHAT, S_ACTIVE, S_VEL, S_GUARD) = SMC_STATE.indices(
    "z", "u_eff", "d_hat", "active", "velocity", "guard"
)
S_ZF = SMC_STATE.size  # the compensator's forward plays, then its scratch
(SIG_S, SIG_DHAT, SIG_UF, SIG_VHAT, SIG_FAULT) = SMC_SIGNALS.indices(
    "S", "d_hat", "u_force", "v_hat", "fault"
)
_ORACLE_XDOT = PIEZO_ORACLE.index("xdot")


@numba.njit(cache=True, error_model="numpy", _nrt=False)
def piezo_smc_step(
    p: np.ndarray, s: np.ndarray, k: int, y: np.ndarray, ref: np.ndarray,
    oracle: np.ndarray, u_out: np.ndarray, sig: np.ndarray,
) -> None:
    """One tick of :class:`PiezoSMC` (the module docstring gives the steps)."""
    mode = int(p[P_MODE])
    m = p[P_M]
    c = p[P_C]
    kk = p[P_K]
    lam = p[P_LAM]
    L = p[P_L]
    Ts = p[P_TS]
    vel_kind = int(p[P_VEL_KIND])
    valid = y[Y_VALID] if y.shape[0] > Y_VALID else 1.0
    bad_before = s[S_GUARD + GS_BAD]
    code = guard_sample(p, P_GUARD, s, S_GUARD, y[Y_VALUE], valid, ref[1, 0], Ts)
    ok = code == 0
    u_prev = s[S_UEFF] - s[S_DHAT]
    if ok:
        yk = y[Y_VALUE]
        if bad_before >= p[P_GUARD + G_TIMEOUT_TICKS]:
            s[S_VEL + VS_STARTED] = 0.0  # after a timeout: re-acquire the velocity
        if vel_kind == VEL_ORACLE:
            v_hat = oracle[_ORACLE_XDOT]
        else:
            v_hat = velocity_step(vel_kind, p, P_VEL, s, S_VEL, yk, u_prev)
    else:  # a bad sample: predict it, hold the velocity (module docstring)
        yk = s[S_GUARD + GS_LAST] + s[S_VEL + VS_V] * Ts * s[S_GUARD + GS_BAD]
        v_hat = oracle[_ORACLE_XDOT] if vel_kind == VEL_ORACLE else velocity_hold(
            vel_kind, p, P_VEL, s, S_VEL, yk, u_prev)
    # reference previewed by tau (Taylor): compensates the hold's half-period delay
    tau = p[P_PREVIEW]
    xd = ref[0, 0] + tau * (ref[1, 0] + 0.5 * tau * ref[2, 0])
    vd = ref[1, 0] + tau * ref[2, 0]
    e = yk - xd
    ed = v_hat - vd
    S = ed + lam * e
    observe = mode != _SMC and k >= int(p[P_K_ON])
    pv = -L * m * v_hat
    dhat = 0.0
    if observe:
        if s[S_ACTIVE] == 0.0:  # bumpless switch-on: start from d_hat = 0
            s[S_Z] = -pv
            s[S_ACTIVE] = 1.0
        dhat = s[S_Z] + pv
    u = c * v_hat + kk * yk + m * (ref[2, 0] - lam * ed) + dhat - p[P_ETA1] * S
    eta2 = p[P_ETA2]
    if mode != _MDOB and eta2 > 0.0:
        phi = p[P_PHI]
        if phi > 0.0:
            sw = min(1.0, max(-1.0, S / phi))
        else:
            sw = 1.0 if S > 0.0 else (-1.0 if S < 0.0 else 0.0)
        u -= eta2 * sw
    # exact inverse from the forward memory; limit; the force really commanded
    v = inverse_voltage(u / kk, p, P_CB, s, S_ZF)
    v = guard_limit(p, P_GUARD, s, S_GUARD, v)
    v = min(p[P_VMAX], max(p[P_VMIN], v))
    guard_store(s, S_GUARD, v)
    u_eff = kk * apply_voltage(v, p, P_CB, s, S_ZF)
    u_obs = u_eff if p[P_AW] > 0.0 else u  # without anti-windup: the unreachable force
    if observe and ok:  # frozen on bad samples
        upd = L * (u_obs - c * v_hat - kk * yk - dhat)
        if mode == _MDOB:
            upd -= p[P_GAMMA] * S
        s[S_Z] += Ts * upd
    s[S_UEFF] = u_obs
    s[S_DHAT] = dhat
    u_out[0] = v
    sig[SIG_S] = S
    sig[SIG_DHAT] = dhat
    sig[SIG_UF] = u_eff
    sig[SIG_VHAT] = v_hat
    sig[SIG_FAULT] = code


@dataclass(frozen=True, eq=False)
class PiezoSMC:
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
        measurement: ``python benchmarks/tune_piezo_smc.py``, see ``docs/theory.md``).
        ``OracleVelocity`` (true velocity) is for error budgets only.
    guard : Guard
        Measurement supervision, fault handling, slew limit and the safe ramp
        (:mod:`piezodob.control.guard`); on by default.
    preview : float
        Reference preview ``tau`` [s], >= 0: the law tracks ``x_d(t_k + tau)``
        (second-order Taylor from the reference's derivatives).  ``Ts / 2`` offsets
        the zero-order hold's average delay; default 0 (the paper's law).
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

    kind: ClassVar[int] = KIND_PIEZO_SMC
    signal_names: ClassVar[tuple[str, ...]] = SMC_SIGNALS.names()
    uses_oracle: ClassVar[bool] = False

    def __post_init__(self) -> None:
        if not isinstance(self.model, PlayHysteresis):
            raise PiezodobTypeError(
                f"model must be a PI hysteresis model, got {type(self.model).__name__}"
            )
        if self.mode not in MODES:
            raise ParameterError(f"mode must be one of {tuple(MODES)}, got {self.mode!r}")
        for name in ("m", "c", "k", "lam", "eta1", "L", "gamma", "Ts"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name)))
        for name in ("eta2", "phi", "observer_on"):
            object.__setattr__(self, name, check_nonnegative(name, getattr(self, name)))
        for name in ("v_min", "v_max"):
            object.__setattr__(self, name, check_finite(name, getattr(self, name)))
        if self.v_min >= self.v_max:
            raise ParameterError(f"v_min must be < v_max, got {self.v_min} and {self.v_max}")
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
        if not isinstance(self.guard, Guard):
            raise PiezodobTypeError(f"guard must be a Guard, got {type(self.guard).__name__}")
        # the true velocity comes through the oracle input: declare it
        object.__setattr__(self, "uses_oracle", isinstance(self.velocity, OracleVelocity))
        object.__setattr__(self, "_p", self._build_params())

    def _build_params(self) -> np.ndarray:
        block, tail = compensator_block(self.model, self.v_min, self.v_max,
                                        SMC_PARAMS.size)
        vel_kind, vel_q = self.velocity.arrays(self.m, self.c, self.k, self.Ts)
        head = SMC_PARAMS.pack(
            mode=MODES[self.mode], m=self.m, c=self.c, k=self.k, lam=self.lam,
            eta1=self.eta1, eta2=self.eta2, phi=self.phi, L=self.L, gamma=self.gamma,
            Ts=self.Ts, k_on=round(self.observer_on / self.Ts), vel_kind=vel_kind,
            anti_windup=1.0 if self.anti_windup else 0.0, preview=self.preview,
            velocity=vel_q, guard=self.guard.array(self.Ts), cb=block)
        return np.concatenate([head, tail])

    def params(self) -> np.ndarray:
        """Parameter vector of :func:`piezo_smc_step` (:data:`SMC_PARAMS`, then the
        compensator's packed chains)."""
        return self._p.copy()

    def initial_state(self) -> np.ndarray:
        """:data:`SMC_STATE`, then the forward plays (n) and scratch (n); the forward
        plays start at the model's initial state."""
        n = self.model.n_operators
        s = np.zeros(S_ZF + 2 * n)
        s[S_ZF : S_ZF + n] = self.model.initial_state()
        # the amplifier starts at 0 V (the slew limit counts from there)
        s[SMC_STATE.index("guard.have_v")] = 1.0
        return s

    def step(
        self, state: np.ndarray, k: int, y: np.ndarray, ref: np.ndarray,
        oracle: np.ndarray, u_out: np.ndarray, sig: np.ndarray,
    ) -> None:
        """See :mod:`piezodob.control.base`."""
        piezo_smc_step(self._p, state, k, y, ref, oracle, u_out, sig)
