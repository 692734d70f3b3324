r"""``adrc-ff`` and ``adrc1-ff``: linear ADRC on the linearised actuator behind the exact
inverse of the identified PI model (kind :data:`KIND_ADRC_FF`, one C law).

``adrc-ff`` — :class:`ADRCFeedforward`
    Linear ADRC (Gao 2003) with a model-assisted extended state observer of the states
    ``[x, x', f]`` of ``x'' = -(c/m) x' - (k/m) x + (k/m) x_app + f``, discretized
    exactly for the held input and run as a current estimator with all three error
    poles at ``exp(-omega_o Ts)``; the control law cancels ``f_hat`` and gives the
    sampled error dynamics a double pole at ``exp(-omega_c Ts)`` (Gao's
    ``e'' + 2 omega_c e' + omega_c^2 e = 0``, designed on the sampled model).
``adrc1-ff`` — :class:`ADRC1Feedforward`
    First-order ADRC: the ESO of ``x' = -(k/c) x + (k/c) x_app + f`` (states ``[x, f]``,
    ``b0 = k/c``; the fast mass pole neglected, its force estimated in ``f``), exact ZOH,
    current estimator with both error poles at ``exp(-omega_o Ts)``; the law makes the
    sampled error decay with ``exp(-omega_c Ts)``.

Computation delay (``delay = 1``): the ESOs predict with the command applied over each
period and the laws act on the state predicted to ``t_{k+1}``.  Measurement faults: the
supervision of :mod:`piezodob.control.guard`; a bad sample is not used (the ESO runs on
its prediction, ``f_hat`` frozen), after the timeout the voltage ramps to ``v_safe``.
The linearised actuator and the compensator: :mod:`.design`.

The law of both is C, written once: ``pzd_law_adrc`` in
``src/piezodob/_c/include/pzd_law_adrc.h`` (behind ``pzd_guarded_voltage`` of
``pzd_compensator.h``), what the simulator runs and ``export-c`` ships.  The classes
here design the ESO and the law (:func:`eso_design`, :func:`eso1_design`), validate the
settings, pack the parameter and state vectors (:data:`ADRC_PARAMS`,
:data:`ADRC_STATE`) and call that C from their ``step``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar, cast

import numpy as np

from piezodob._c._control import step as _c_step
from piezodob._validation import check_positive
from piezodob.control.base import KernelStep, check_pi_model
from piezodob.control.compensator import (
    COMPENSATOR,
    compensator_block,
    compensator_state,
)
from piezodob.control.design import (
    _C,
    _K,
    _M,
    DEFAULT_BANDWIDTH,
    _check_bool,
    _check_delay,
    _check_limits,
    _check_ts,
    current_estimator_gain,
)
from piezodob.control.guard import GUARD_PARAMS, GUARD_STATE, Guard, guard_start
from piezodob.discrete import zoh
from piezodob.errors import ParameterError, PiezodobTypeError
from piezodob.layout import Layout

__all__ = ["ADRC1_DEFAULTS", "ADRC_PARAMS", "ADRC_PARAMS_HEAD", "ADRC_STATE",
           "ADRC_STATE_HEAD", "KIND_ADRC_FF", "ADRC1Feedforward", "ADRCFeedforward",
           "eso1_design", "eso_design"]

KIND_ADRC_FF = 5

# =========================================================================================
# Linear ADRC with inverse feedforward (second order: adrc-ff; first order: adrc1-ff)
# =========================================================================================
#: ADRC parameter head (the compensator's packed chains follow it): bandwidths, ``Ts``,
#: anti-windup (0/1), the computation delay (samples), the nominal model, the law's
#: coefficients ``x_cmd = x_d + F1 x_d' + F2 x_d'' + K_x (x_d - x_hat) + K_v (x_d' - v_hat)
#: - K_f f_hat``, the scale of ``d_hat = -d_scale f_hat``, the compensator and guard
#: blocks, and the ESO's ``Phi`` (3x3, row-major), ``Gamma`` (3) and ``L`` (3).  The
#: first-order ESO (``adrc1-ff``) is embedded in the same 3-state layout with its
#: velocity row and column zero, so both designs share one C law (one loop).
ADRC_PARAMS = Layout("adrc_ff_params", [
    "omega_c", "omega_o", "Ts", "anti_windup", "delay", "m", "c", "k", "F1", "F2", "K_x",
    "K_v", "K_f", "d_scale", ("cb", COMPENSATOR), ("guard", GUARD_PARAMS), ("Phi", 9),
    ("Gamma", 3), ("L", 3)])
#: ADRC state head (the compensator's play states follow it): the estimate, the command
#: applied over the last period, the command waiting out the computation delay, whether
#: the observer has started, and the guard's block.
ADRC_STATE = Layout("adrc_ff_state", ["x_hat", "v_hat", "f_hat", "u_prev", "u_pend",
                                      "started", ("guard", GUARD_STATE)])
#: Recorded signals (``adrc1-ff`` records all but the last, ``v_hat``).
ADRC_SIGNALS = Layout("adrc_ff_signals", ["error", "x_cmd", "x_applied", "x_hat", "f_hat",
                                          "d_hat", "fault", "v_hat"])
#: length of the ADRC parameter head (the packed chains follow)
ADRC_PARAMS_HEAD = ADRC_PARAMS.size
#: index of the first forward play state in the ADRC state vector
ADRC_STATE_HEAD = ADRC_STATE.size

def eso_design(m: float, c: float, k: float, omega_o: float,
               Ts: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Discrete extended state observer of ``x'' = -(c/m) x' - (k/m) x + (k/m) u + f``.

    Returns ``(Phi, Gamma, L)``: the exact zero-order-hold discretization of the
    extended model (states ``[x, x', f]``, ``u`` and ``f`` constant over a period) and
    the current-estimator gain placing all eigenvalues of the error matrix
    ``(I - L H) Phi`` (``H = [1, 0, 0]``) at ``exp(-omega_o Ts)``: Ackermann's formula
    ``L = alpha(Phi) [H Phi; H Phi^2; H Phi^3]^{-1} e_3``, evaluated in states scaled by
    ``diag(1, Ts, Ts^2)`` for conditioning.
    """
    A = np.array([[0.0, 1.0, 0.0], [-k / m, -c / m, 1.0], [0.0, 0.0, 0.0]])
    B = np.array([0.0, k / m, 0.0])
    Phi, Gamma = zoh(A, B, Ts)
    L = current_estimator_gain(Phi, np.array([1.0, 0.0, 0.0]), math.exp(-omega_o * Ts),
                                np.array([1.0, Ts, Ts * Ts]))
    return Phi, Gamma, L


def eso1_design(c: float, k: float, omega_o: float,
                Ts: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Discrete ESO of the first-order model ``x' = -(k/c) x + (k/c) u + f``.

    Returns ``(Phi, Gamma, L)`` embedded in the 3-state layout of :func:`eso_design`
    (states ``[x, -, f]``, the middle row and column zero): the exact ZOH model
    ``x_{k+1} = a x_k + (1 - a) u_k + (c/k)(1 - a) f_k``, ``a = exp(-k Ts / c)``, and the
    current-estimator gain placing both eigenvalues of ``(I - L H) Phi`` at
    ``exp(-omega_o Ts)`` (Ackermann, states scaled by ``diag(1, Ts)``).
    """
    P2, G2 = zoh(np.array([[-k / c, 1.0], [0.0, 0.0]]), np.array([k / c, 0.0]), Ts)
    L2 = current_estimator_gain(P2, np.array([1.0, 0.0]), math.exp(-omega_o * Ts),
                                 np.array([1.0, Ts]))
    Phi = np.zeros((3, 3))
    Phi[np.ix_([0, 2], [0, 2])] = P2
    return Phi, np.array([G2[0], 0.0, G2[1]]), np.array([L2[0], 0.0, L2[1]])


def _law_gains(Phi: np.ndarray, Gamma: np.ndarray, omega_c: float, Ts: float) -> np.ndarray:
    """``K = [K_x, K_v]`` with both eigenvalues of ``Phi_2 - Gamma_2 K`` at
    ``exp(-omega_c Ts)`` (Ackermann on the position/velocity part of the ESO model)."""
    P2, G2 = Phi[:2, :2], Gamma[:2]
    ctrb = np.column_stack([G2, P2 @ G2])
    q = math.exp(-omega_c * Ts)
    alpha = (P2 - q * np.eye(2)) @ (P2 - q * np.eye(2))
    return np.linalg.solve(ctrb.T, np.array([0.0, 1.0])) @ alpha


class _ESOController(KernelStep):
    """What :class:`ADRCFeedforward` and :class:`ADRC1Feedforward` share: the C law
    (``pzd_law_adrc.h``, which :meth:`step` calls), the state and the views of the
    design."""

    kind: ClassVar[int] = KIND_ADRC_FF
    uses_oracle: ClassVar[bool] = False
    _p: np.ndarray
    model: Any
    Ts: float
    guard: Guard

    @property
    def eso(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(Phi, Gamma, L)`` of the observer (3-state layout)."""
        p = self._p
        return (p[ADRC_PARAMS.slice("Phi")].reshape(3, 3).copy(),
                p[ADRC_PARAMS.slice("Gamma")].copy(), p[ADRC_PARAMS.slice("L")].copy())

    @property
    def law(self) -> dict[str, float]:
        """The law's coefficients ``F1, F2, K_x, K_v, K_f`` (class docstring)."""
        return {n: float(self._p[ADRC_PARAMS.index(n)])
                for n in ("F1", "F2", "K_x", "K_v", "K_f")}

    def params(self) -> np.ndarray:
        """Parameter vector of the C law (:data:`ADRC_PARAMS`, then the
        compensator's packed chains)."""
        return self._p.copy()

    def initial_state(self) -> np.ndarray:
        """:data:`ADRC_STATE` (zeros, ``started = 0``: the observer starts from the first
        sample; the amplifier at 0 V for the slew limit), then the forward plays (at the
        model's initial state) and scratch."""
        s = compensator_state(self.model, ADRC_STATE_HEAD)
        guard_start(s, ADRC_STATE.index("guard"))
        return s

    def _kernel_step(
        self, state: np.ndarray, k: int, y: np.ndarray, ref: np.ndarray,
        oracle: np.ndarray, u_out: np.ndarray, sig: np.ndarray,
    ) -> None:
        """The C step of :meth:`step` (:mod:`piezodob._c._control`; C-contiguous arrays:
        the simulator's own)."""
        _c_step(KIND_ADRC_FF, self._p, state, k, y, ref, oracle, u_out, sig)

    def _pack(self, Phi: np.ndarray, Gamma: np.ndarray, L: np.ndarray, law: dict[str, float],
              d_scale: float, m: float, c: float, k: float, omega_c: float,
              omega_o: float, v_min: float, v_max: float, anti_windup: bool,
              delay: int) -> None:
        if not isinstance(self.guard, Guard):
            raise PiezodobTypeError(f"guard must be a Guard, got {type(self.guard).__name__}")
        block, tail = compensator_block(self.model, v_min, v_max, ADRC_PARAMS_HEAD)
        head = ADRC_PARAMS.pack(
            omega_c=omega_c, omega_o=omega_o, Ts=self.Ts,
            anti_windup=1.0 if anti_windup else 0.0, delay=float(delay), m=m, c=c, k=k,
            d_scale=d_scale, cb=block, guard=self.guard.array(self.Ts, v_min, v_max),
            Phi=Phi, Gamma=Gamma,
            L=L, values=law)
        p = np.concatenate([head, tail])
        p.setflags(write=False)
        object.__setattr__(self, "_p", p)


def _check_bandwidths(obj: object, Ts: float) -> None:
    for name in ("omega_c", "omega_o"):
        val = check_positive(name, getattr(obj, name))
        if val * Ts >= math.pi:
            raise ParameterError(
                f"{name} must be < pi / Ts = {math.pi / Ts:.6g} rad/s (Nyquist), got {val!r}")
        object.__setattr__(obj, name, val)


@dataclass(frozen=True, eq=False)
class ADRCFeedforward(_ESOController):
    r"""Linear ADRC (extended state observer) on the linearised actuator, behind the
    exact inverse of the identified PI model.

    Model (``u = x_app`` [m], the commanded position really applied)::

        x'' = -(c/m) x' - (k/m) x + (k/m) u + f,     f = -d / m  (the lumped disturbance)

    Tick ``k``:

    1. guard (:mod:`piezodob.control.guard`): the sample is classified; a bad one is not
       used (the observer runs on its prediction, ``f_hat`` frozen; after the timeout the
       voltage ramps to ``v_safe``);
    2. ESO (current estimator): ``z_bar = Phi z_hat + Gamma u_a``, ``u_a`` the command
       applied over the last period (``u_{k-1}``; with ``delay = 1``, ``u_{k-2}``);
       ``z_hat = z_bar + L (y_k - x_bar)``, ``z_hat = [x_hat, v_hat, f_hat]``
       (at ``k = 0``: ``[y_0, 0, 0]`` and the earlier commands ``y_0``, the actuator at
       rest);
    3. with ``delay = 1`` the command acts from ``t_{k+1}``: the law uses the predicted
       ``Phi z_hat + Gamma u_{k-1}`` and the reference at ``t_{k+1}`` (second-order
       Taylor), which restores the delay-free design on the nominal model;
    4. law: ``x_cmd = x_d + (c/k) x_d' + (m/k) x_d'' + K_x (x_d - x_hat)
       + K_v (x_d' - v_hat) - (m/k) f_hat``: the inverse of the nominal model applied
       to the reference, error feedback, and cancellation of ``f_hat`` (exact in
       discrete time too, because ``f`` enters the ZOH model through ``(m/k) Gamma``);
    5. ``v_k = clamp(H^{-1}(x_cmd), v_min, v_max)``, ``x_app = H(v_k)``;
       **anti-windup:** the observer learns ``x_app`` (what was really applied);
       with ``anti_windup=False``, ``x_cmd`` (for comparisons).

    ``Phi, Gamma`` are the exact ZOH discretization of the extended model; ``L`` places
    the three eigenvalues of the estimation-error matrix ``(I - L H) Phi`` at
    ``exp(-omega_o Ts)``, the exact image of Gao's continuous triple pole ``-omega_o``;
    ``K`` places both eigenvalues of the sampled error dynamics ``Phi_2 - Gamma_2 K`` at
    ``exp(-omega_c Ts)``.  As ``Ts -> 0``, ``K`` tends to Gao's
    ``x_cmd = x_hat + (c/k) v_hat + (m/k) (x_d'' + 2 omega_c (x_d' - v_hat)
    + omega_c^2 (x_d - x_hat) - f_hat)``, i.e. ``K_x = m omega_c^2 / k - 1``,
    ``K_v = (2 m omega_c - c) / k``; at 1 kHz that continuous law would cancel the
    plant's fast pole (``c/m = 1500`` rad/s) badly and put the loop poles at about
    ``-88 +/- 70j`` rad/s, hence the discrete design.

    Parameters
    ----------
    model : PrandtlIshlinskii or ModifiedPI
        The identified hysteresis model ``x = H(v)``.
    omega_c : float, default 150
        Controller bandwidth [rad/s] (the sliding surface's lambda), ``omega_c Ts < pi``.
    omega_o : float, default 750
        Observer bandwidth [rad/s], ``omega_o Ts < pi``; default 5 ``omega_c``
        (``docs/theory.md`` §10.3).
    m, c, k : float
        Nominal actuator [kg, N s/m, N/m], > 0; default Table 1.
    Ts : float, default 1e-3
        Sampling period [s].
    v_min, v_max : float, default -20, 120
        Amplifier range [V].
    anti_windup : bool, default True
        Feed the observer the applied (clamped) command.
    delay : {0, 1}, default 0
        Samples of computation delay the controller runs with (the bench's
        ``simulate(..., delay=True)`` is 1).
    guard : Guard
        Measurement supervision (:mod:`piezodob.control.guard`); on by default.

    Notes
    -----
    Loop margins of the defaults on the nominal linear plant (broken at the plant
    input, :func:`piezodob.control.margins.loop_margins`; ``docs/theory.md`` §7.5):
    delay 0: PM 48.0 deg, delay margin 5.66 samples, GM 2.93; delay 1 (with the
    prediction): PM 49.9 deg, delay margin 5.69 samples, GM 3.49.

    Signals: ``error`` ``x_d - y`` [m], ``x_cmd`` [m], ``x_applied`` [m],
    ``x_hat`` [m], ``f_hat`` [m/s^2], ``d_hat = -m f_hat`` [N] (the estimate of the
    paper's lumped ``d``), ``fault`` (guard code), ``v_hat`` [m/s].
    """

    model: Any
    omega_c: float = DEFAULT_BANDWIDTH
    omega_o: float = 5.0 * DEFAULT_BANDWIDTH
    m: float = _M
    c: float = _C
    k: float = _K
    Ts: float = 1e-3
    v_min: float = -20.0
    v_max: float = 120.0
    anti_windup: bool = True
    delay: int = 0
    guard: Guard = field(default_factory=Guard)

    signal_names: ClassVar[tuple[str, ...]] = ADRC_SIGNALS.names()

    def __post_init__(self) -> None:
        for name in ("m", "c", "k"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name)))
        Ts = _check_ts(self.Ts)
        object.__setattr__(self, "Ts", Ts)
        _check_bandwidths(self, Ts)
        lo, hi = _check_limits(self.v_min, self.v_max)
        check_pi_model(self.model, lo, hi)
        object.__setattr__(self, "v_min", lo)
        object.__setattr__(self, "v_max", hi)
        object.__setattr__(self, "anti_windup", _check_bool("anti_windup", self.anti_windup))
        object.__setattr__(self, "delay", _check_delay(self.delay))
        Phi, Gamma, L = eso_design(self.m, self.c, self.k, self.omega_o, Ts)
        K = _law_gains(Phi, Gamma, self.omega_c, Ts)
        law = {"F1": self.c / self.k, "F2": self.m / self.k, "K_x": float(K[0]),
               "K_v": float(K[1]), "K_f": self.m / self.k}
        self._pack(Phi, Gamma, L, law, self.m, self.m, self.c, self.k, self.omega_c,
                   self.omega_o, lo, hi, self.anti_windup, self.delay)

    @property
    def gains(self) -> tuple[float, float]:
        """``(K_x, K_v)`` of the control law [m/m, s]."""
        return (float(self._p[ADRC_PARAMS.index("K_x")]),
                float(self._p[ADRC_PARAMS.index("K_v")]))

    def closed_loop_poles(self) -> np.ndarray:
        """Poles (z-plane) of the sampled loop on the nominal linear actuator, by the
        separation principle: the law's double ``exp(-omega_c Ts)`` (eigenvalues of
        ``Phi_2 - Gamma_2 K``) and the observer's triple ``exp(-omega_o Ts)``
        (eigenvalues of ``(I - L H) Phi``); decreasing magnitude."""
        Phi, Gamma, L = self.eso
        H = np.array([1.0, 0.0, 0.0])
        obs = np.linalg.eigvals((np.eye(3) - np.outer(L, H)) @ Phi)
        law = np.linalg.eigvals(Phi[:2, :2] - np.outer(Gamma[:2], np.array(self.gains)))
        poles = np.concatenate([law, obs])
        return poles[np.argsort(-np.abs(poles))]


#: Default bandwidths [rad/s] of :class:`ADRC1Feedforward` by computation delay:
#: ``(omega_c, omega_o)``.  The rule (``docs/theory.md`` §10.7), on the second-order
#: linear plant with the delay the controller is told: nominal phase margin >= 30 deg and
#: delay margin >= 1.25 samples; on every +-20 % corner of (m, c, k) gain margin >= 1.5
#: and phase margin >= 15 deg; within it, the smallest RMS error on ``sine``.
ADRC1_DEFAULTS = {0: (400.0, 600.0), 1: (200.0, 400.0)}


@dataclass(frozen=True, eq=False)
class ADRC1Feedforward(_ESOController):
    r"""First-order linear ADRC on the linearised actuator (``adrc1-ff``), behind the exact
    inverse of the identified PI model.

    The Table 1 actuator is over-damped (poles -23.8 and -1476 rad/s); neglecting the fast
    (mass) pole leaves the first-order model, with ``u = x_app`` [m] the applied position
    command and ``b0 = k / c``::

        x' = -(k/c) x + (k/c) u + f,        f = -(d + m x'') / c,

    so the mass force ``m x''`` is part of the total disturbance the observer estimates
    (``d_hat = -c f_hat`` is the lumped force of this model).  No velocity is estimated:
    nothing differentiates the quantised position.

    Exact ZOH model (``a = exp(-k Ts / c)``)::

        x_{k+1} = a x_k + (1 - a) u_k + (c/k)(1 - a) f_k .

    Tick ``k`` (as :class:`ADRCFeedforward`, with the 2-state observer ``[x_hat, f_hat]``):
    guard; ESO prediction with the command applied over the last period, current
    correction with ``y_k`` (both eigenvalues of ``(I - L H) Phi`` at ``exp(-omega_o Ts)``);
    with ``delay = 1`` the prediction to ``t_{k+1}`` and the reference there; then the
    law that makes the sampled error ``e = x - x_d`` of the nominal model decay with the
    pole ``q = exp(-omega_c Ts)``, ``e_{k+1} = q e_k``::

        x_cmd = [x_d,k+1 - a x_d,k]/(1 - a) + ((a - q)/(1 - a)) (x_d - x_hat) - (c/k) f_hat
              = x_d + F1 x_d' + F2 x_d'' + K_x (x_d - x_hat) - (c/k) f_hat,

    ``F1 = Ts/(1 - a)``, ``F2 = Ts^2/(2 (1 - a))`` (``x_d,k+1`` by second-order Taylor),
    ``K_x = (a - q)/(1 - a)``.  ``F1 -> c/k + Ts/2`` as ``Ts -> 0``: the first-order
    inverse of the nominal model on the reference plus the half-sample of the hold.  The
    reference feedforward is the *first-order* inverse: the mass term ``(m/k) x_d''`` of
    the full-model inverse is deliberately left out, because ``f_hat`` already estimates
    the whole mass force ``-m x''/c`` and cancels it; adding it would count it twice (and
    leave an error ``m x_d'' / eta`` at steady state).  Then the compensator
    ``v = clamp(H^{-1}(x_cmd))``, ``x_app = H(v)``, the observer fed ``x_app``
    (anti-windup).

    Parameters
    ----------
    model : PrandtlIshlinskii or ModifiedPI
        The identified hysteresis model ``x = H(v)``.
    omega_c : float, optional
        Closed-loop error pole [rad/s], ``omega_c Ts < pi``.  Default by ``delay``:
        400 (delay 0), 200 (delay 1) (:data:`ADRC1_DEFAULTS`).
    omega_o : float, optional
        Observer bandwidth [rad/s] (double pole), ``omega_o Ts < pi``; default 600
        (delay 0), 400 (delay 1).
    c, k : float
        Nominal damping and stiffness [N s/m, N/m], > 0; default Table 1.
    Ts : float, default 1e-3
        Sampling period [s].
    v_min, v_max : float, default -20, 120
        Amplifier range [V].
    anti_windup : bool, default True
        Feed the observer the applied (clamped) command.
    delay : {0, 1}, default 0
        Samples of computation delay the controller runs with.
    guard : Guard
        Measurement supervision (:mod:`piezodob.control.guard`); on by default.

    Notes
    -----
    Loop margins of the defaults on the nominal *second-order* linear plant (broken at
    the plant input, :func:`piezodob.control.margins.loop_margins`; ``docs/theory.md``
    §10.7): delay 0 (400/600): PM 34.8 deg, delay margin 1.27 samples, GM 3.86
    (worst +-20 % corner: GM 2.05, PM 19.6 deg); delay 1 (200/400, with the
    prediction): PM 38.9 deg, delay margin 2.61 samples, GM 2.84 (corner: 1.73,
    24.4 deg).  The often-quoted 400/800 tuning has a delay margin of 0.98 samples: an
    unannounced sample of delay destabilises it.

    Signals: ``error`` ``x_d - y`` [m], ``x_cmd`` [m], ``x_applied`` [m],
    ``x_hat`` [m], ``f_hat`` [m/s], ``d_hat = -c f_hat`` [N], ``fault`` (guard code).
    """

    model: Any
    omega_c: float | None = None
    omega_o: float | None = None
    c: float = _C
    k: float = _K
    Ts: float = 1e-3
    v_min: float = -20.0
    v_max: float = 120.0
    anti_windup: bool = True
    delay: int = 0
    guard: Guard = field(default_factory=Guard)

    signal_names: ClassVar[tuple[str, ...]] = ADRC_SIGNALS.names()[:-1]

    def __post_init__(self) -> None:
        for name in ("c", "k"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name)))
        Ts = _check_ts(self.Ts)
        object.__setattr__(self, "Ts", Ts)
        delay = _check_delay(self.delay)
        object.__setattr__(self, "delay", delay)
        wc, wo = ADRC1_DEFAULTS[delay]
        if self.omega_c is None:
            object.__setattr__(self, "omega_c", wc)
        if self.omega_o is None:
            object.__setattr__(self, "omega_o", wo)
        _check_bandwidths(self, Ts)
        lo, hi = _check_limits(self.v_min, self.v_max)
        check_pi_model(self.model, lo, hi)
        object.__setattr__(self, "v_min", lo)
        object.__setattr__(self, "v_max", hi)
        object.__setattr__(self, "anti_windup", _check_bool("anti_windup", self.anti_windup))
        omega_c, omega_o = cast(float, self.omega_c), cast(float, self.omega_o)  # set above
        Phi, Gamma, L = eso1_design(self.c, self.k, omega_o, Ts)
        a, b = Phi[0, 0], Gamma[0]
        q = math.exp(-omega_c * Ts)
        law = {"F1": Ts / b, "F2": Ts * Ts / (2.0 * b), "K_x": (a - q) / b, "K_v": 0.0,
               "K_f": Phi[0, 2] / b}
        self._pack(Phi, Gamma, L, law, self.c, 0.0, self.c, self.k, omega_c, omega_o, lo, hi,
                   self.anti_windup, delay)

    def closed_loop_poles(self) -> np.ndarray:
        """Poles (z-plane) of the sampled loop on the nominal *first-order* model: the law's
        ``q = exp(-omega_c Ts)`` and the observer's double ``exp(-omega_o Ts)``."""
        Phi, _, L = self.eso
        i = [0, 2]
        P2 = Phi[np.ix_(i, i)]
        obs = np.linalg.eigvals((np.eye(2) - np.outer(L[i], [1.0, 0.0])) @ P2)
        poles = np.concatenate([[math.exp(-cast(float, self.omega_c) * self.Ts)], obs])
        return poles[np.argsort(-np.abs(poles))]
