r"""Baseline controllers for the piezo actuator: PID and linear ADRC, both behind the
exact inverse of the identified PI model.

Both act on the *linearised* actuator.  With the command position ``x_cmd`` [m]
turned into a voltage by the exact inverse of the identified model,
``v = H^{-1}(x_cmd)``, the actuator ``m x'' + c x' + k x = k X_s - f_ext`` becomes

.. math:: m\ddot x + c\dot x + k x = k\,x_\mathrm{app} - d,
          \qquad G(s) = \frac{X(s)}{X_\mathrm{app}(s)} = \frac{k}{m s^2 + c s + k},

where ``x_app = H(v_applied)`` is the position the applied (clamped) voltage stands for
(equal to ``x_cmd`` unless the amplifier saturates) and ``d = k x_app - k X_s + f_ext``
is the paper's lumped disturbance (hysteresis-model residual, creep, external force;
:meth:`piezodob.sim.result.SimulationResult.lumped_disturbance`).  Table 1
(``m = 2, c = 3000, k = 70 000``) gives an over-damped plant, poles at -23.8 and
-1476 rad/s (damping ratio 4.0).

``pid-ff`` — :class:`PIDFeedforward` (kind :data:`KIND_PID_FF`)
    ``x_cmd = x_d + kp e + ki I + D``, ``e = x_d - y``; ``I_k = I_{k-1} + Ts e_k``;
    ``D`` is ``kd s / (tau_d s + 1)`` applied to ``e``, discretized by **backward
    Euler** (``D_k = (tau_d D_{k-1} + kd (e_k - e_{k-1})) / (tau_d + Ts)``, pole
    ``tau_d / (tau_d + Ts)`` in ``[0, 1)`` for every ``tau_d >= 0``: never ringing, and
    ``tau_d = 0`` is the plain backward difference).  Anti-windup by conditional
    integration.  :meth:`PIDFeedforward.for_bandwidth` places the closed-loop poles.
``adrc-ff`` — :class:`ADRCFeedforward` (kind :data:`KIND_ADRC_FF`)
    Linear ADRC (Gao 2003) with a model-assisted extended state observer of the states
    ``[x, x', f]`` of ``x'' = -(c/m) x' - (k/m) x + (k/m) x_app + f``, discretized
    exactly for the held input and run as a current estimator with all three error
    poles at ``exp(-omega_o Ts)``; the control law cancels ``f_hat`` and gives the
    sampled error dynamics a double pole at ``exp(-omega_c Ts)`` (Gao's
    ``e'' + 2 omega_c e' + omega_c^2 e = 0``, designed on the sampled model).

Common to both (the hysteresis compensator, as in :mod:`piezodob.control.piezo_smc`):
the controller keeps the *forward* model's play states; each tick it maps them to the
inverse model's (Kuhnen's state map), evaluates ``v_raw = H^{-1}(x_cmd)``, clamps it to
the amplifier range ``[v_min, v_max]`` and advances the forward model with the clamped
voltage, which gives ``x_app = H(v)``.  So the hysteresis memory only ever sees voltages
the amplifier can produce, and the integrator / observer can be told what was really
applied.  ``u_out[0]`` is the clamped voltage.

Measurement faults: a NaN sample or a dropout (``y[Y_VALID] == 0``) is not used: the PID
holds its last error and freezes its integrator and derivative; the ESO runs on its
prediction.  (The sliding-mode controllers have the full supervision of
:mod:`piezodob.control.guard`.)

Derivations and tuning rules: ``docs/theory.md`` (section "Baselines").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numba
import numpy as np

from piezodob._validation import check_finite, check_nonnegative, check_positive
from piezodob.control.base import Y_VALID, Y_VALUE
from piezodob.control.compensator import COMPENSATOR, compensate, compensator_block
from piezodob.discrete import zoh
from piezodob.errors import ParameterError, PiezodobTypeError
from piezodob.hysteresis.base import PlayHysteresis
from piezodob.layout import Layout

__all__ = [
    "ADRC_PARAMS_HEAD",
    "ADRC_STATE_HEAD",
    "DEFAULT_BANDWIDTH",
    "KIND_ADRC_FF",
    "KIND_PID_FF",
    "PID_PARAMS_HEAD",
    "PID_STATE_HEAD",
    "ADRCFeedforward",
    "PIDFeedforward",
    "adrc_ff_step",
    "compensate",
    "eso_design",
    "pid_ff_step",
]

KIND_PID_FF = 4
KIND_ADRC_FF = 5

#: Table 1 of the paper: nominal mass [kg], damping [N s/m], stiffness [N/m]
_M, _C, _K = 2.0, 3000.0, 70000.0
#: The sliding-mode design's surface pole lambda [rad/s]: the common bandwidth
DEFAULT_BANDWIDTH = 150.0

def _check_model(model: object) -> PlayHysteresis:
    if not isinstance(model, PlayHysteresis) or not hasattr(model, "weights"):
        raise PiezodobTypeError(
            "model must be an identified PI hysteresis model (PrandtlIshlinskii or "
            f"ModifiedPI), got {type(model).__name__}"
        )
    return model


def _check_limits(v_min: object, v_max: object) -> tuple[float, float]:
    lo = check_finite("v_min", v_min)
    hi = check_finite("v_max", v_max)
    if lo >= hi:
        raise ParameterError(f"v_min must be < v_max, got v_min = {lo!r}, v_max = {hi!r}")
    return lo, hi


def _check_bool(name: str, value: object) -> bool:
    if not isinstance(value, bool | np.bool_):
        raise PiezodobTypeError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def _check_ts(Ts: object) -> float:
    return check_positive("Ts", Ts)


def _zoh_plant(m: float, c: float, k: float, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """``G(z)`` of ``k / (m s^2 + c s + k)`` behind a zero-order hold: ``(num, den)``,
    coefficients in *increasing* powers of ``z``."""
    A = np.array([[0.0, 1.0], [-k / m, -c / m]])
    Ad, Bd = zoh(A, np.array([0.0, k / m]), Ts)
    # SISO transfer function of (Ad, Bd, C = [1, 0]): den = det(zI - Ad) and
    # num = det(zI - Ad + Bd C) - det(zI - Ad) (the identity scipy.signal.ss2tf uses)
    C = np.array([1.0, 0.0])
    den = np.poly(Ad)
    num = np.trim_zeros(np.poly(Ad - np.outer(Bd, C)) - den, "f")
    return num[::-1].astype(np.float64), np.asarray(den, dtype=np.float64)[::-1]


# =========================================================================================
# PID with inverse feedforward
# =========================================================================================
#: PID parameter head (the compensator's packed chains follow it).
PID_PARAMS = Layout("pid_ff_params", ["kp", "ki", "kd", "tau_d", "Ts", "anti_windup",
                                      ("cb", COMPENSATOR)])
#: PID state head (the compensator's play states follow it).
PID_STATE = Layout("pid_ff_state", ["integral", "derivative", "e_prev", "started"])
PID_SIGNALS = Layout("pid_ff_signals", ["error", "x_cmd", "x_applied", "integral",
                                        "derivative"])
(PID_KP, PID_KI, PID_KD, PID_TAU, PID_TS, PID_AW, _PID_CB) = PID_PARAMS.indices(
    "kp", "ki", "kd", "tau_d", "Ts", "anti_windup", "cb"
)
#: length of the PID parameter head (the packed chains follow)
PID_PARAMS_HEAD = PID_PARAMS.size
(PID_S_I, PID_S_D, PID_S_EPREV, PID_S_STARTED) = PID_STATE.indices(
    "integral", "derivative", "e_prev", "started"
)
#: index of the first forward play state in the PID state vector
PID_STATE_HEAD = PID_STATE.size
_PS_E, _PS_XCMD, _PS_XAPP, _PS_I, _PS_D = (PID_SIGNALS.index(n) for n in PID_SIGNALS.names())


@numba.njit(cache=True, _nrt=False)
def pid_ff_step(
    p: np.ndarray, s: np.ndarray, k: int, y: np.ndarray, ref: np.ndarray,
    oracle: np.ndarray, u_out: np.ndarray, sig: np.ndarray,
) -> None:
    """One tick of :class:`PIDFeedforward` (see its docstring for the law)."""
    kp = p[PID_KP]
    ki = p[PID_KI]
    kd = p[PID_KD]
    tau = p[PID_TAU]
    Ts = p[PID_TS]
    xd = ref[0, 0]
    bad = not math.isfinite(y[Y_VALUE]) or (y.shape[0] > Y_VALID and y[Y_VALID] == 0.0)
    if bad and s[PID_S_STARTED] != 0.0:
        # a NaN sample or a dropout: hold the last error, freeze I and D (no NaN out)
        x_cmd = xd + kp * s[PID_S_EPREV] + ki * s[PID_S_I] + s[PID_S_D]
        v, x_app, _ = compensate(x_cmd, p, _PID_CB, s, PID_STATE_HEAD)
        u_out[0] = v
        sig[_PS_E] = s[PID_S_EPREV]
        sig[_PS_XCMD] = x_cmd
        sig[_PS_XAPP] = x_app
        sig[_PS_I] = s[PID_S_I]
        sig[_PS_D] = s[PID_S_D]
        return
    e = xd - y[Y_VALUE] if not bad else 0.0
    if s[PID_S_STARTED] == 0.0:  # no derivative kick on the first sample
        s[PID_S_EPREV] = e
        s[PID_S_STARTED] = 1.0
    d = (tau * s[PID_S_D] + kd * (e - s[PID_S_EPREV])) / (tau + Ts)
    integral = s[PID_S_I] + Ts * e
    x_cmd = xd + kp * e + ki * integral + d
    v, x_app, sat = compensate(x_cmd, p, _PID_CB, s, PID_STATE_HEAD)
    if p[PID_AW] > 0.0 and sat * e > 0.0:
        # conditional integration: the clamped side would be pushed further; freeze
        integral = s[PID_S_I]
    s[PID_S_I] = integral
    s[PID_S_D] = d
    s[PID_S_EPREV] = e
    u_out[0] = v
    sig[_PS_E] = e
    sig[_PS_XCMD] = x_cmd
    sig[_PS_XAPP] = x_app
    sig[_PS_I] = integral
    sig[_PS_D] = d


def _pid_polys(kp: float, ki: float, kd: float, tau: float,
               Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """``C(z) = num / den`` of the implemented PID, increasing powers of ``z``.

    ``den = (z - 1)((tau + Ts) z - tau)``; with ``kd = 0`` the filter factor is
    dropped (its mode is then never excited: ``D`` stays 0), ``den = z - 1``.
    """
    P = np.polynomial.polynomial
    if kd == 0.0:
        return P.polyadd(kp * np.array([-1.0, 1.0]), ki * Ts * np.array([0.0, 1.0])), \
            np.array([-1.0, 1.0])
    filt = np.array([-tau, tau + Ts])
    den = P.polymul([-1.0, 1.0], filt)
    num = P.polyadd(P.polyadd(kp * den, ki * Ts * P.polymul([0.0, 1.0], filt)),
                    kd * P.polymul([-1.0, 1.0], [-1.0, 1.0]))
    return num, den


def _pid_char(nG: np.ndarray, dG: np.ndarray, kp: float, ki: float, kd: float, tau: float,
              Ts: float) -> np.ndarray:
    """Closed-loop characteristic polynomial ``dG den_C + nG num_C`` (increasing powers)."""
    P = np.polynomial.polynomial
    num, den = _pid_polys(kp, ki, kd, tau, Ts)
    return P.polyadd(P.polymul(dG, den), P.polymul(nG, num))


def _pid_place(m: float, c: float, k: float, Ts: float, omega_c: float, kd: float,
               tau_d: float) -> tuple[float, float, np.ndarray]:
    """``kp, ki`` giving the discrete loop a double pole at ``exp(-omega_c Ts)``, and the
    closed-loop poles (z-plane) of the result."""
    P = np.polynomial.polynomial
    nG, dG = _zoh_plant(m, c, k, Ts)
    # the characteristic polynomial is affine in (kp, ki): p0 + kp pp + ki pi
    p0 = _pid_char(nG, dG, 0.0, 0.0, kd, tau_d, Ts)
    pp = P.polysub(_pid_char(nG, dG, 1.0, 0.0, kd, tau_d, Ts), p0)
    pi = P.polysub(_pid_char(nG, dG, 0.0, 1.0, kd, tau_d, Ts), p0)
    q = math.exp(-omega_c * Ts)
    A = np.array([[P.polyval(q, pp), P.polyval(q, pi)],
                  [P.polyval(q, P.polyder(pp)), P.polyval(q, P.polyder(pi))]])
    b = -np.array([P.polyval(q, p0), P.polyval(q, P.polyder(p0))])
    kp, ki = np.linalg.solve(A, b)
    poles = P.polyroots(_pid_char(nG, dG, float(kp), float(ki), kd, tau_d, Ts))
    return float(kp), float(ki), poles


@dataclass(frozen=True, eq=False)
class PIDFeedforward:
    r"""PID feedback on the linearised actuator, plus inverse-hysteresis feedforward.

    Tick ``k`` (``e_k = x_d,k - y_k``)::

        D_k   = (tau_d D_{k-1} + kd (e_k - e_{k-1})) / (tau_d + Ts)   (backward Euler of
                kd s / (tau_d s + 1); e_{-1} = e_0, so no derivative kick at k = 0)
        I_k   = I_{k-1} + Ts e_k
        x_cmd = x_d,k + kp e_k + ki I_k + D_k
        v_k   = clamp(H^{-1}(x_cmd), v_min, v_max),   x_app = H(v_k)

    i.e. ``C(z) = kp + ki Ts z / (z - 1) + kd (z - 1) / ((tau_d + Ts) z - tau_d)``
    acting on ``e`` (with ``kd = 0`` ``D`` stays 0 and ``tau_d`` plays no role).
    **Anti-windup (conditional integration):** when the inverse asks for a voltage
    beyond a limit and the error would drive the integral further that way
    (``v_raw > v_max`` and ``e > 0``, or ``v_raw < v_min`` and ``e < 0``), ``I_k`` keeps
    ``I_{k-1}`` (the tick's output is computed with the tentative ``I_k``).  With
    ``anti_windup=False`` the integral always runs (for comparisons).

    Parameters
    ----------
    model : PrandtlIshlinskii or ModifiedPI
        The identified hysteresis model ``x = H(v)`` (its exact inverse compensates).
    kp : float
        Proportional gain [m/m], >= 0.
    ki : float
        Integral gain [1/s], >= 0.
    kd : float, default 0
        Derivative gain [s], >= 0.
    tau_d : float, default 1e-3
        Derivative-filter time constant [s], >= 0 (0: plain backward difference).
    Ts : float, default 1e-3
        Sampling period [s], > 0.
    v_min, v_max : float, default -20, 120
        Amplifier range [V], ``v_min < v_max``.
    anti_windup : bool, default True
        Conditional integration on/off.

    See Also
    --------
    for_bandwidth : gains from a target closed-loop bandwidth (pole placement).

    Notes
    -----
    ``params()`` layout: ``[kp, ki, kd, tau_d, Ts, anti_windup (0/1), v_min, v_max,
    n_ops, shift, i_fwd, i_inv, i_w]`` (:data:`PID_PARAMS_HEAD` = 13 values), then the
    packed forward chain, the packed inverse chain and the forward play weights
    (``i_fwd``, ``i_inv``, ``i_w`` are their start indices; ``shift`` the offset of the
    Kuhnen state map).  ``initial_state()`` layout: ``[I, D, e_prev, started,
    forward play states (n_ops), scratch (n_ops)]``.

    Signals: ``error`` ``e`` [m], ``x_cmd`` [m], ``x_applied`` ``H(v)`` [m],
    ``integral`` ``I`` [m s], ``derivative`` ``D`` [m].
    """

    model: Any
    kp: float
    ki: float
    kd: float = 0.0
    tau_d: float = 1e-3
    Ts: float = 1e-3
    v_min: float = -20.0
    v_max: float = 120.0
    anti_windup: bool = True

    kind: ClassVar[int] = KIND_PID_FF
    signal_names: ClassVar[tuple[str, ...]] = PID_SIGNALS.names()
    uses_oracle: ClassVar[bool] = False

    def __post_init__(self) -> None:
        _check_model(self.model)
        for name in ("kp", "ki", "kd", "tau_d"):
            object.__setattr__(self, name, check_nonnegative(name, getattr(self, name)))
        object.__setattr__(self, "Ts", _check_ts(self.Ts))
        lo, hi = _check_limits(self.v_min, self.v_max)
        object.__setattr__(self, "v_min", lo)
        object.__setattr__(self, "v_max", hi)
        object.__setattr__(self, "anti_windup", _check_bool("anti_windup", self.anti_windup))
        block, tail = compensator_block(self.model, lo, hi, PID_PARAMS_HEAD)
        head = PID_PARAMS.pack(kp=self.kp, ki=self.ki, kd=self.kd, tau_d=self.tau_d,
                               Ts=self.Ts, anti_windup=1.0 if self.anti_windup else 0.0,
                               cb=block)
        p = np.concatenate([head, tail])
        p.setflags(write=False)
        object.__setattr__(self, "_p", p)

    @classmethod
    def for_bandwidth(
        cls, model: Any, omega_c: float = DEFAULT_BANDWIDTH, Ts: float = 1e-3, *,
        m: float = _M, c: float = _C, k: float = _K, kd: float = 0.0,
        tau_d: float | None = None, **kwargs: Any,
    ) -> PIDFeedforward:
        r"""PID gains that give the sampled loop a double closed-loop pole at ``-omega_c``.

        Rule (discrete pole placement on the linearised actuator): with ``G(z)`` the
        zero-order-hold discretization of ``k / (m s^2 + c s + k)`` at ``Ts`` and
        ``C(z)`` the controller as implemented (class docstring), ``kp`` and ``ki``
        are the unique solution of ``P(q) = P'(q) = 0``, ``q = exp(-omega_c Ts)``, for the
        characteristic polynomial ``P(z) = den_G (z - 1)((tau_d + Ts) z - tau_d)
        + num_G * numerator of C``, which is linear in ``(kp, ki)`` for given ``kd``,
        ``tau_d``.  The remaining closed-loop poles must be faster than ``omega_c``
        (``|z| <= q``) and the gains non-negative, otherwise a :class:`ParameterError`
        says so.  ``omega_c`` is the bandwidth in the same sense as the sliding
        surface's ``lambda`` (error-dynamics pole) and ADRC's ``omega_c``; its default,
        150 rad/s, is the paper's ``lambda``.

        ``kd`` defaults to 0: the Table-1 actuator is over-damped (damping ratio 4),
        and placing the third pole at ``-omega_c`` as well would need ``kd < 0``
        (continuous-time: ``kd = (3 m omega_c - c) / k``).  With ``kd = 0`` the third
        pole is the plant's fast pole moved by the feedback (-967 rad/s for the
        defaults: ``kp = 8.546``, ``ki = 665.2``).  Table 1, ``Ts = 1 ms``, ``kd = 0``:
        the rule is feasible for ``omega_c`` in about [12, 385] rad/s (below, ``kp < 0``:
        the open-loop actuator is already faster; above, the third pole becomes the
        slowest).

        Parameters
        ----------
        model : PrandtlIshlinskii or ModifiedPI
            The identified hysteresis model.
        omega_c : float, default 150
            Target bandwidth [rad/s], ``0 < omega_c Ts < pi``.
        Ts : float, default 1e-3
            Sampling period [s].
        m, c, k : float
            Nominal actuator [kg, N s/m, N/m]; default Table 1.
        kd : float, default 0
            Derivative gain [s] to keep; ``kp, ki`` are placed around it.
        tau_d : float, optional
            Derivative-filter time constant [s]; default ``Ts``.
        **kwargs
            Further constructor arguments (``v_min``, ``v_max``, ``anti_windup``).

        Returns
        -------
        PIDFeedforward
        """
        Ts = _check_ts(Ts)
        omega_c = check_positive("omega_c", omega_c)
        if omega_c * Ts >= math.pi:
            raise ParameterError(
                f"omega_c must be < pi / Ts = {math.pi / Ts:.6g} rad/s (Nyquist), got {omega_c!r}"
            )
        for name, val in (("m", m), ("c", c), ("k", k)):
            check_positive(name, val)
        kd = check_nonnegative("kd", kd)
        tau_d = Ts if tau_d is None else check_nonnegative("tau_d", tau_d)
        kp, ki, poles = _pid_place(float(m), float(c), float(k), Ts, omega_c, kd, tau_d)
        q = math.exp(-omega_c * Ts)
        others = np.delete(poles, np.argsort(np.abs(poles - q))[:2])
        slowest = float(np.max(np.abs(others))) if others.size else 0.0
        if kp < 0.0 or ki < 0.0 or slowest > q * (1.0 + 1e-9):
            why = (f"the gains would be negative (kp = {kp:.4g}, ki = {ki:.4g})"
                   if kp < 0.0 or ki < 0.0 else
                   f"the remaining closed-loop pole at |z| = {slowest:.4g} would be slower "
                   f"than the target (|z| = {q:.4g})")
            raise ParameterError(
                f"omega_c = {omega_c!r} rad/s cannot be placed with this PID at Ts = {Ts!r}: "
                f"{why}; for Table 1 and Ts = 1 ms, use omega_c in about [12, 385] rad/s"
            )
        return cls(model, kp=kp, ki=ki, kd=kd, tau_d=tau_d, Ts=Ts, **kwargs)

    def closed_loop_poles(self, m: float = _M, c: float = _C, k: float = _K) -> np.ndarray:
        """Closed-loop poles (z-plane) of this PID on the ZOH-discretized linear actuator
        ``k / (m s^2 + c s + k)`` (no saturation), sorted by decreasing magnitude."""
        nG, dG = _zoh_plant(m, c, k, self.Ts)
        poles = np.polynomial.polynomial.polyroots(
            _pid_char(nG, dG, self.kp, self.ki, self.kd, self.tau_d, self.Ts))
        return poles[np.argsort(-np.abs(poles))]

    def params(self) -> np.ndarray:
        """Parameter vector of :func:`pid_ff_step` (layout in the class Notes)."""
        return self._p.copy()

    def initial_state(self) -> np.ndarray:
        """``[I = 0, D = 0, e_prev = 0, started = 0, forward plays, scratch]``; the forward
        plays start at the model's initial state."""
        n = self.model.n_operators
        s = np.zeros(PID_STATE_HEAD + 2 * n)
        s[PID_STATE_HEAD : PID_STATE_HEAD + n] = self.model.initial_state()
        return s

    def step(
        self, state: np.ndarray, k: int, y: np.ndarray, ref: np.ndarray,
        oracle: np.ndarray, u_out: np.ndarray, sig: np.ndarray,
    ) -> None:
        """See :mod:`piezodob.control.base`."""
        pid_ff_step(self._p, state, k, y, ref, oracle, u_out, sig)


# =========================================================================================
# Linear ADRC with inverse feedforward
# =========================================================================================
#: ADRC parameter head (the compensator's packed chains follow it): bandwidths, ``Ts``,
#: anti-windup (0/1), the nominal model, the law's gains, the compensator block, and the
#: ESO's ``Phi`` (3x3, row-major), ``Gamma`` (3) and ``L`` (3).
ADRC_PARAMS = Layout("adrc_ff_params", [
    "omega_c", "omega_o", "Ts", "anti_windup", "m", "c", "k", "K_x", "K_v",
    ("cb", COMPENSATOR), ("Phi", 9), ("Gamma", 3), ("L", 3)])
#: ADRC state head (the compensator's play states follow it).
ADRC_STATE = Layout("adrc_ff_state", ["x_hat", "v_hat", "f_hat", "u_prev", "started"])
ADRC_SIGNALS = Layout("adrc_ff_signals", ["error", "x_cmd", "x_applied", "x_hat", "v_hat",
                                          "f_hat", "d_hat"])
(ADRC_AW, ADRC_M, ADRC_C, ADRC_K, ADRC_KX, ADRC_KV, _ADRC_CB, ADRC_PHI, ADRC_GAMMA,
 ADRC_L) = ADRC_PARAMS.indices(
    "anti_windup", "m", "c", "k", "K_x", "K_v", "cb", "Phi", "Gamma", "L"
)
#: length of the ADRC parameter head (the packed chains follow)
ADRC_PARAMS_HEAD = ADRC_PARAMS.size
(ADRC_S_X, ADRC_S_V, ADRC_S_F, ADRC_S_U, ADRC_S_STARTED) = ADRC_STATE.indices(
    "x_hat", "v_hat", "f_hat", "u_prev", "started"
)
#: index of the first forward play state in the ADRC state vector
ADRC_STATE_HEAD = ADRC_STATE.size
_AS_E, _AS_XCMD, _AS_XAPP, _AS_XH, _AS_VH, _AS_FH, _AS_DH = (
    ADRC_SIGNALS.index(n) for n in ADRC_SIGNALS.names())


@numba.njit(cache=True, _nrt=False)
def adrc_ff_step(
    p: np.ndarray, s: np.ndarray, k: int, y: np.ndarray, ref: np.ndarray,
    oracle: np.ndarray, u_out: np.ndarray, sig: np.ndarray,
) -> None:
    """One tick of :class:`ADRCFeedforward` (see its docstring for the steps)."""
    m = p[ADRC_M]
    c = p[ADRC_C]
    kk = p[ADRC_K]
    yk = y[Y_VALUE]
    bad = not math.isfinite(yk) or (y.shape[0] > Y_VALID and y[Y_VALID] == 0.0)
    if bad and s[ADRC_S_STARTED] == 0.0:
        yk = 0.0  # no valid first sample: start from rest at 0
    if s[ADRC_S_STARTED] == 0.0:
        # at rest at the first sample: x = y, x' = 0, f = 0, previous command y
        s[ADRC_S_X] = yk
        s[ADRC_S_V] = 0.0
        s[ADRC_S_F] = 0.0
        s[ADRC_S_U] = yk
        s[ADRC_S_STARTED] = 1.0
    else:
        u = s[ADRC_S_U]
        zx = s[ADRC_S_X]
        zv = s[ADRC_S_V]
        zf = s[ADRC_S_F]
        ph = ADRC_PHI
        g = ADRC_GAMMA
        # prediction with the command really applied over the last period
        bx = p[ph] * zx + p[ph + 1] * zv + p[ph + 2] * zf + p[g] * u
        bv = p[ph + 3] * zx + p[ph + 4] * zv + p[ph + 5] * zf + p[g + 1] * u
        bf = p[ph + 6] * zx + p[ph + 7] * zv + p[ph + 8] * zf + p[g + 2] * u
        # correction with the current sample (none for a NaN sample or a dropout:
        # the observer then runs on its prediction)
        r = 0.0 if bad else yk - bx
        s[ADRC_S_X] = bx + p[ADRC_L] * r
        s[ADRC_S_V] = bv + p[ADRC_L + 1] * r
        s[ADRC_S_F] = bf + p[ADRC_L + 2] * r
    xh = s[ADRC_S_X]
    vh = s[ADRC_S_V]
    fh = s[ADRC_S_F]
    x_ff = ref[0, 0] + (c / kk) * ref[1, 0] + (m / kk) * ref[2, 0]
    x_cmd = (x_ff + p[ADRC_KX] * (ref[0, 0] - xh) + p[ADRC_KV] * (ref[1, 0] - vh)
             - (m / kk) * fh)
    v, x_app, _ = compensate(x_cmd, p, _ADRC_CB, s, ADRC_STATE_HEAD)
    s[ADRC_S_U] = x_app if p[ADRC_AW] > 0.0 else x_cmd
    u_out[0] = v
    sig[_AS_E] = ref[0, 0] - (xh if bad else yk)
    sig[_AS_XCMD] = x_cmd
    sig[_AS_XAPP] = x_app
    sig[_AS_XH] = xh
    sig[_AS_VH] = vh
    sig[_AS_FH] = fh
    sig[_AS_DH] = -m * fh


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
    S = np.diag([1.0, Ts, Ts * Ts])
    Si = np.diag([1.0, 1.0 / Ts, 1.0 / (Ts * Ts)])
    Ps = S @ Phi @ Si
    H = np.array([1.0, 0.0, 0.0])
    obsv = np.vstack([H @ np.linalg.matrix_power(Ps, j) for j in (1, 2, 3)])
    q = math.exp(-omega_o * Ts)
    alpha = np.linalg.matrix_power(Ps - q * np.eye(3), 3)
    Ls = alpha @ np.linalg.solve(obsv, np.array([0.0, 0.0, 1.0]))
    return Phi, Gamma, Si @ Ls


def _law_gains(Phi: np.ndarray, Gamma: np.ndarray, omega_c: float, Ts: float) -> np.ndarray:
    """``K = [K_x, K_v]`` with both eigenvalues of ``Phi_2 - Gamma_2 K`` at
    ``exp(-omega_c Ts)`` (Ackermann on the position/velocity part of the ESO model)."""
    P2, G2 = Phi[:2, :2], Gamma[:2]
    ctrb = np.column_stack([G2, P2 @ G2])
    q = math.exp(-omega_c * Ts)
    alpha = (P2 - q * np.eye(2)) @ (P2 - q * np.eye(2))
    return np.linalg.solve(ctrb.T, np.array([0.0, 1.0])) @ alpha


@dataclass(frozen=True, eq=False)
class ADRCFeedforward:
    r"""Linear ADRC (extended state observer) on the linearised actuator, behind the
    exact inverse of the identified PI model.

    Model (``u = x_app`` [m], the commanded position really applied)::

        x'' = -(c/m) x' - (k/m) x + (k/m) u + f,     f = -d / m  (the lumped disturbance)

    Tick ``k``:

    1. ESO (current estimator): ``z_bar = Phi z_hat + Gamma u_{k-1}``;
       ``z_hat = z_bar + L (y_k - x_bar)``, ``z_hat = [x_hat, v_hat, f_hat]``
       (at ``k = 0``: ``[y_0, 0, 0]`` and ``u_{-1} = y_0``, the actuator at rest);
    2. law: ``x_cmd = x_d + (c/k) x_d' + (m/k) x_d'' + K_x (x_d - x_hat)
       + K_v (x_d' - v_hat) - (m/k) f_hat``: the inverse of the nominal model applied
       to the reference, error feedback, and cancellation of ``f_hat`` (exact in
       discrete time too, because ``f`` enters the ZOH model through ``(m/k) Gamma``);
    3. ``v_k = clamp(H^{-1}(x_cmd), v_min, v_max)``, ``x_app = H(v_k)``;
       **anti-windup:** ``u_k = x_app`` (the observer learns what was really applied);
       with ``anti_windup=False``, ``u_k = x_cmd`` (for comparisons).

    ``Phi, Gamma`` are the exact ZOH discretization of the extended model; ``L`` places
    the three eigenvalues of the estimation-error matrix ``(I - L H) Phi`` at
    ``exp(-omega_o Ts)``, the exact image of Gao's continuous triple pole ``-omega_o``;
    ``K`` places both eigenvalues of the sampled error dynamics ``Phi_2 - Gamma_2 K`` at
    ``exp(-omega_c Ts)``.  As ``Ts -> 0``, ``K`` tends to Gao's
    ``x_cmd = x_hat + (c/k) v_hat + (m/k) (x_d'' + 2 omega_c (x_d' - v_hat)
    + omega_c^2 (x_d - x_hat) - f_hat)``, i.e. ``K_x = m omega_c^2 / k - 1``,
    ``K_v = (2 m omega_c - c) / k``; at 1 kHz that continuous law would cancel the
    plant's fast pole (``c/m = 1500`` rad/s) badly and put the loop poles at about
    ``-88 +/- 70j`` rad/s, hence the discrete design.  Forward Euler is not offered
    for the observer either: the model part alone has ``(c/m) Ts = 1.5`` at 1 kHz.

    Parameters
    ----------
    model : PrandtlIshlinskii or ModifiedPI
        The identified hysteresis model ``x = H(v)``.
    omega_c : float, default 150
        Controller bandwidth [rad/s] (the sliding surface's lambda), ``omega_c Ts < pi``.
    omega_o : float, default 750
        Observer bandwidth [rad/s], ``omega_o Ts < pi``; default 5 ``omega_c`` (Gao: 3–5x,
        so that the observer is faster than the loop it serves).  At 1 kHz,
        ``omega_o Ts = 0.75`` (pole 0.47) is still far below Nyquist; on the simulated
        bench 750 rad/s rejects a force step with a 40 % smaller peak than 600 rad/s
        at the same tracking error and with less quantization wander, while beyond
        about 1000 rad/s the voltage noise rises again (``docs/theory.md``).
    m, c, k : float
        Nominal actuator [kg, N s/m, N/m], > 0; default Table 1.
    Ts : float, default 1e-3
        Sampling period [s].
    v_min, v_max : float, default -20, 120
        Amplifier range [V].
    anti_windup : bool, default True
        Feed the observer the applied (clamped) command.

    Notes
    -----
    ``params()`` layout: ``[omega_c, omega_o, Ts, anti_windup (0/1), m, c, k, K_x, K_v,
    v_min, v_max, n_ops, shift, i_fwd, i_inv, i_w, Phi (9, row-major), Gamma (3),
    L (3)]`` (:data:`ADRC_PARAMS_HEAD` = 31 values), then the packed forward chain, the
    packed inverse chain and the forward weights.  ``initial_state()`` layout:
    ``[x_hat, v_hat, f_hat, u_prev, started, forward play states (n_ops),
    scratch (n_ops)]``.

    Signals: ``error`` ``x_d - y`` [m], ``x_cmd`` [m], ``x_applied`` [m],
    ``x_hat`` [m], ``v_hat`` [m/s], ``f_hat`` [m/s^2], ``d_hat = -m f_hat`` [N] (the
    estimate of the paper's lumped disturbance ``d``, comparable with the SMC's).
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

    kind: ClassVar[int] = KIND_ADRC_FF
    signal_names: ClassVar[tuple[str, ...]] = ADRC_SIGNALS.names()
    uses_oracle: ClassVar[bool] = False

    def __post_init__(self) -> None:
        _check_model(self.model)
        for name in ("omega_c", "omega_o", "m", "c", "k"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name)))
        Ts = _check_ts(self.Ts)
        object.__setattr__(self, "Ts", Ts)
        for name in ("omega_c", "omega_o"):
            if getattr(self, name) * Ts >= math.pi:
                raise ParameterError(
                    f"{name} must be < pi / Ts = {math.pi / Ts:.6g} rad/s (Nyquist), "
                    f"got {getattr(self, name)!r}"
                )
        lo, hi = _check_limits(self.v_min, self.v_max)
        object.__setattr__(self, "v_min", lo)
        object.__setattr__(self, "v_max", hi)
        object.__setattr__(self, "anti_windup", _check_bool("anti_windup", self.anti_windup))
        Phi, Gamma, L = eso_design(self.m, self.c, self.k, self.omega_o, Ts)
        K = _law_gains(Phi, Gamma, self.omega_c, Ts)
        block, tail = compensator_block(self.model, lo, hi, ADRC_PARAMS_HEAD)
        head = ADRC_PARAMS.pack(
            omega_c=self.omega_c, omega_o=self.omega_o, Ts=Ts,
            anti_windup=1.0 if self.anti_windup else 0.0, m=self.m, c=self.c, k=self.k,
            K_x=K[0], K_v=K[1], cb=block, Phi=Phi, Gamma=Gamma, L=L)
        p = np.concatenate([head, tail])
        p.setflags(write=False)
        object.__setattr__(self, "_p", p)

    @property
    def gains(self) -> tuple[float, float]:
        """``(K_x, K_v)`` of the control law [m/m, s]."""
        return float(self._p[ADRC_KX]), float(self._p[ADRC_KV])

    @property
    def eso(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(Phi, Gamma, L)`` of the observer (see :func:`eso_design`)."""
        p = self._p
        return (p[ADRC_PARAMS.slice("Phi")].reshape(3, 3).copy(),
                p[ADRC_PARAMS.slice("Gamma")].copy(), p[ADRC_PARAMS.slice("L")].copy())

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

    def params(self) -> np.ndarray:
        """Parameter vector of :func:`adrc_ff_step` (layout in the class Notes)."""
        return self._p.copy()

    def initial_state(self) -> np.ndarray:
        """``[0, 0, 0, 0, started = 0, forward plays, scratch]``: the observer starts from
        the first sample; the forward plays at the model's initial state."""
        n = self.model.n_operators
        s = np.zeros(ADRC_STATE_HEAD + 2 * n)
        s[ADRC_STATE_HEAD : ADRC_STATE_HEAD + n] = self.model.initial_state()
        return s

    def step(
        self, state: np.ndarray, k: int, y: np.ndarray, ref: np.ndarray,
        oracle: np.ndarray, u_out: np.ndarray, sig: np.ndarray,
    ) -> None:
        """See :mod:`piezodob.control.base`."""
        adrc_ff_step(self._p, state, k, y, ref, oracle, u_out, sig)
