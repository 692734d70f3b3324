r"""``pid-ff``: PID feedback on the linearised actuator behind the exact inverse of the
identified PI model (:class:`PIDFeedforward`, kind :data:`KIND_PID_FF`).

``x_cmd = x_d + kp e + ki I + D``, ``e = x_d - y``; ``I_k = I_{k-1} + Ts e_k``; ``D`` is
``kd s / (tau_d s + 1)`` applied to ``e``, discretized by **backward Euler**
(``D_k = (tau_d D_{k-1} + kd (e_k - e_{k-1})) / (tau_d + Ts)``, pole
``tau_d / (tau_d + Ts)`` in ``[0, 1)`` for every ``tau_d >= 0``: never ringing, and
``tau_d = 0`` is the plain backward difference).  Anti-windup by conditional
integration.  :meth:`PIDFeedforward.for_bandwidth` places the closed-loop poles (on the
delayed loop for ``delay = 1``, when the feedforward takes the reference at
``t_{k+1}``).  The linearised actuator and the compensator: :mod:`.design`.

Measurement faults: the supervision of :mod:`piezodob.control.guard` (as every feedback
controller); a bad sample holds the last error and freezes the integrator and
derivative, after the timeout the voltage ramps to ``v_safe``.

The law is C, written once: ``pzd_law_pid`` in ``src/piezodob/_c/include/pzd_law_pid.h``
(behind ``pzd_guarded_voltage`` of ``pzd_compensator.h``), what the simulator runs and
``export-c`` ships.  :class:`PIDFeedforward` validates the gains, places them
(:meth:`PIDFeedforward.for_bandwidth`), packs the parameter and state vectors
(:data:`PID_PARAMS`, :data:`PID_STATE`) and calls that C from its ``step``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from piezodob._c._control import step as _c_step
from piezodob._validation import check_nonnegative, check_positive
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
    zoh_transfer,
)
from piezodob.control.guard import (
    GUARD_PARAMS,
    GUARD_STATE,
    Guard,
    guard_start,
)
from piezodob.errors import ParameterError, PiezodobTypeError
from piezodob.layout import Layout

__all__ = ["KIND_PID_FF", "PID_PARAMS", "PID_PARAMS_HEAD", "PID_SIGNALS", "PID_STATE",
           "PID_STATE_HEAD", "PIDFeedforward"]

KIND_PID_FF = 4

# =========================================================================================
# PID with inverse feedforward
# =========================================================================================
#: PID parameter head (the compensator's packed chains follow it).
PID_PARAMS = Layout("pid_ff_params", ["kp", "ki", "kd", "tau_d", "Ts", "anti_windup",
                                      "delay", ("cb", COMPENSATOR), ("guard", GUARD_PARAMS)])
#: PID state head (the compensator's play states follow it).
PID_STATE = Layout("pid_ff_state", ["integral", "derivative", "e_prev", "started",
                                    ("guard", GUARD_STATE)])
PID_SIGNALS = Layout("pid_ff_signals", ["error", "x_cmd", "x_applied", "integral",
                                        "derivative", "fault"])
#: length of the PID parameter head (the packed chains follow)
PID_PARAMS_HEAD = PID_PARAMS.size
#: index of the first forward play state in the PID state vector
PID_STATE_HEAD = PID_STATE.size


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
              Ts: float, delay: int = 0) -> np.ndarray:
    """Closed-loop characteristic polynomial ``z^delay dG den_C + nG num_C`` (increasing
    powers; ``delay`` samples of computation delay multiply the loop by ``z^-delay``)."""
    P = np.polynomial.polynomial
    num, den = _pid_polys(kp, ki, kd, tau, Ts)
    dz = np.zeros(delay + 1)
    dz[delay] = 1.0
    return P.polyadd(P.polymul(P.polymul(dz, dG), den), P.polymul(nG, num))


def _pid_place(m: float, c: float, k: float, Ts: float, omega_c: float, kd: float,
               tau_d: float, delay: int = 0) -> tuple[float, float, np.ndarray]:
    """``kp, ki`` giving the discrete loop a double pole at ``exp(-omega_c Ts)``, and the
    closed-loop poles (z-plane) of the result."""
    P = np.polynomial.polynomial
    nG, dG = zoh_transfer(m, c, k, Ts)
    # the characteristic polynomial is affine in (kp, ki): p0 + kp pp + ki pi
    p0 = _pid_char(nG, dG, 0.0, 0.0, kd, tau_d, Ts, delay)
    pp = P.polysub(_pid_char(nG, dG, 1.0, 0.0, kd, tau_d, Ts, delay), p0)
    pi = P.polysub(_pid_char(nG, dG, 0.0, 1.0, kd, tau_d, Ts, delay), p0)
    q = math.exp(-omega_c * Ts)
    A = np.array([[P.polyval(q, pp), P.polyval(q, pi)],
                  [P.polyval(q, P.polyder(pp)), P.polyval(q, P.polyder(pi))]])
    b = -np.array([P.polyval(q, p0), P.polyval(q, P.polyder(p0))])
    kp, ki = np.linalg.solve(A, b)
    poles = P.polyroots(_pid_char(nG, dG, float(kp), float(ki), kd, tau_d, Ts, delay))
    return float(kp), float(ki), poles


@dataclass(frozen=True, eq=False)
class PIDFeedforward(KernelStep):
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
    delay : {0, 1}, default 0
        Samples of computation delay the controller runs with; with 1 the feedforward
        takes the reference at ``t_{k+1}`` (second-order Taylor), when the command acts.
    guard : Guard
        Measurement supervision (:mod:`piezodob.control.guard`, as the sliding-mode and
        ADRC controllers): a sample classified bad (NaN, dropout, out of range, spike,
        stuck) holds the last error and freezes ``I`` and ``D``; after the timeout the
        voltage ramps to the safe value; the slew limit applies to every command.  On
        by default.

    See Also
    --------
    for_bandwidth : gains from a target closed-loop bandwidth (pole placement).

    Notes
    -----
    The law is C: ``pzd_law_pid`` in ``pzd_law_pid.h``; :meth:`step` calls it.
    ``params()`` layout: :data:`PID_PARAMS` (gains, the compensator block, the guard
    block), then the packed forward chain, the packed inverse chain and the forward play
    weights.  ``initial_state()`` layout: :data:`PID_STATE` (``I, D, e_prev, started``,
    the guard state), then the forward play states (n_ops) and scratch (n_ops).

    Signals: ``error`` ``e`` [m], ``x_cmd`` [m], ``x_applied`` ``H(v)`` [m],
    ``integral`` ``I`` [m s], ``derivative`` ``D`` [m], ``fault`` (guard code).

    Loop margins of :meth:`for_bandwidth`'s default (150 rad/s) on the nominal linear
    plant (:func:`piezodob.control.margins.loop_margins`; ``docs/theory.md`` §7.5):
    delay 0: PM 62.7 deg, delay margin 5.01 samples, GM 12.0; placed for delay 1
    (``kp = 6.824``, ``ki = 486.5``): PM 54.4 deg, delay margin 5.37 samples, GM 4.79.
    Told of its delay with the delay-0 gains (what the registry's ``pid-ff`` does: the
    lower placed gains track worse on the delayed bench than the delay-0 ones untold),
    the loop is the delay-0 design's with the delay, PM 50.2 deg; the feedforward's
    preview makes it track better than untold (``docs/theory.md`` §7.5).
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
    delay: int = 0
    guard: Guard = field(default_factory=Guard)

    kind: ClassVar[int] = KIND_PID_FF
    signal_names: ClassVar[tuple[str, ...]] = PID_SIGNALS.names()
    uses_oracle: ClassVar[bool] = False

    if TYPE_CHECKING:  # derived in __post_init__ (for the type checker only)
        _p: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd", "tau_d"):
            object.__setattr__(self, name, check_nonnegative(name, getattr(self, name)))
        object.__setattr__(self, "Ts", _check_ts(self.Ts))
        lo, hi = _check_limits(self.v_min, self.v_max)
        check_pi_model(self.model, lo, hi)
        object.__setattr__(self, "v_min", lo)
        object.__setattr__(self, "v_max", hi)
        object.__setattr__(self, "anti_windup", _check_bool("anti_windup", self.anti_windup))
        object.__setattr__(self, "delay", _check_delay(self.delay))
        block, tail = compensator_block(self.model, lo, hi, PID_PARAMS_HEAD)
        if not isinstance(self.guard, Guard):
            raise PiezodobTypeError(f"guard must be a Guard, got {type(self.guard).__name__}")
        head = PID_PARAMS.pack(kp=self.kp, ki=self.ki, kd=self.kd, tau_d=self.tau_d,
                               Ts=self.Ts, anti_windup=1.0 if self.anti_windup else 0.0,
                               delay=float(self.delay), cb=block,
                               guard=self.guard.array(self.Ts, lo, hi))
        p = np.concatenate([head, tail])
        p.setflags(write=False)
        object.__setattr__(self, "_p", p)

    @classmethod
    def for_bandwidth(
        cls, model: Any, omega_c: float = DEFAULT_BANDWIDTH, Ts: float = 1e-3, *,
        m: float = _M, c: float = _C, k: float = _K, kd: float = 0.0,
        tau_d: float | None = None, delay: int = 0, **kwargs: Any,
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
        delay : {0, 1}, default 0
            Samples of computation delay: the poles are placed on the loop with the
            delay (characteristic polynomial ``z^delay dG dC + nG nC``), and the
            controller is built with it.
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
        delay = _check_delay(delay)
        kp, ki, poles = _pid_place(float(m), float(c), float(k), Ts, omega_c, kd, tau_d,
                                   delay)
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
        return cls(model, kp=kp, ki=ki, kd=kd, tau_d=tau_d, Ts=Ts, delay=delay, **kwargs)

    def closed_loop_poles(self, m: float = _M, c: float = _C, k: float = _K) -> np.ndarray:
        """Closed-loop poles (z-plane) of this PID on the ZOH-discretized linear actuator
        ``k / (m s^2 + c s + k)`` (no saturation), sorted by decreasing magnitude."""
        nG, dG = zoh_transfer(m, c, k, self.Ts)
        poles = np.polynomial.polynomial.polyroots(
            _pid_char(nG, dG, self.kp, self.ki, self.kd, self.tau_d, self.Ts, self.delay))
        return poles[np.argsort(-np.abs(poles))]

    def params(self) -> np.ndarray:
        """Parameter vector of the C law (layout in the class Notes)."""
        return self._p.copy()

    def initial_state(self) -> np.ndarray:
        """``[I = 0, D = 0, e_prev = 0, started = 0, guard state, forward plays,
        scratch]``; the forward plays start at the model's initial state, the guard with
        the amplifier at 0 V (for the slew limit)."""
        s = compensator_state(self.model, PID_STATE_HEAD)
        guard_start(s, PID_STATE.index("guard"))
        return s

    def _kernel_step(
        self, state: np.ndarray, k: int, y: np.ndarray, ref: np.ndarray,
        oracle: np.ndarray, u_out: np.ndarray, sig: np.ndarray,
    ) -> None:
        """The C step of :meth:`step` (:mod:`piezodob._c._control`; C-contiguous arrays:
        the simulator's own)."""
        _c_step(KIND_PID_FF, self._p, state, k, y, ref, oracle, u_out, sig)
