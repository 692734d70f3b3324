r"""SMC, DOB-SMC and modified DOB-SMC of the general plant (paper sec. 2, Theorems 1–3).

Every tolerance below is derived from the sampled-data loop; the common pieces are:

*ZOH residual of S.* With the exact model and ``d_hat_k``, the law makes
``S'(t_k^+) = -eta S_k + (d_k - d_hat_k)`` (``eta = eta1 + eta2/phi`` inside a boundary
layer). While ``u_k`` is held, ``S'(t) = g(t)`` with ``g = f + b u_k + d - X_d^(n) +
sum c_i e^(i+1)``, so ``S_{k+1} = (1 - eta Ts) S_k + Ts d_tilde_k + r_k`` with
``|r_k| <= Ts^2 G / 2``, ``G = sup |g'|`` on the interval (``g'`` at frozen ``u_k``).
Hence ultimately ``|S_k| <= (sup|d_tilde| + Ts G / 2) / eta`` and between samples
``|S(t)| <= |S_k| + Ts^2 G / 2``.

*From S to e.* ``e`` is ``S`` filtered by ``1 / (s^{n-1} + c_{n-2} s^{n-2} + ... + c_0)``;
with real negative roots its impulse response is positive, of L1 norm ``1 / c_0``, so
``sup|e| <= sup|S| / c_0`` after the transient.

*Observer.* ``d_hat = z + L X^(n-1)`` with the Euler update equals the measured form with
``X^(n)_k = (X^(n-1)_{k+1} - X^(n-1)_k) / Ts = mean of (f + b u_k + d)`` over the interval,
i.e. ``d + q_k`` with ``|q_k| <= Ts H / 2``, ``H = sup |d/dt (f + b u_k)|``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from piezodob.control.base import Controller
from piezodob.control.general import (
    GeneralSMC,
    auxiliary_observer_step,
    difference_estimate,
    dob_smc,
    measured_observer_step,
    modified_dob_smc,
    sliding_surface,
    smc,
    surface_gains_from_pole,
)
from piezodob.errors import ParameterError, PiezodobTypeError
from piezodob.plants.examples import two_link_manipulator, xy_stage
from piezodob.plants.general import ControlAffinePlant
from piezodob.sim import Constant, Sensor, simulate
from piezodob.sim.reference import Reference


class _Sines(Reference):
    """``x_d,j = offset_j + A_j sin(w_j t + ph_j)`` per coordinate, any order."""

    def __init__(self, amps, omegas, phases=None, offsets=None, order: int = 2) -> None:
        self.A = np.asarray(amps, dtype=float)
        self.w = np.asarray(omegas, dtype=float)
        self.ph = np.zeros_like(self.A) if phases is None else np.asarray(phases, float)
        self.off = np.zeros_like(self.A) if offsets is None else np.asarray(offsets, float)
        self.order = order
        self.n_coords = self.A.size

    def deriv(self, t: np.ndarray, i: int) -> np.ndarray:
        """``X_d^(i)`` at ``t``, shape (len(t), m)."""
        arg = np.outer(t, self.w) + self.ph + i * math.pi / 2
        return self.A * self.w**i * np.sin(arg) + (self.off if i == 0 else 0.0)

    def evaluate(self, t: np.ndarray) -> np.ndarray:
        return np.stack([self.deriv(t, i) for i in range(self.order + 1)], axis=1)


# --- plants of our own -----------------------------------------------------------------
def _mimo_f(t, Xs):
    x, v = Xs
    return np.array([-4.0 * x[0] - 0.5 * v[0] - x[0] ** 3, -9.0 * math.sin(x[1]) - 0.3 * v[1]])


def _mimo_b(t, Xs):
    x = Xs[0]
    return np.array([[1.2 + 0.2 * math.cos(x[1]), 0.3], [0.1 * math.sin(x[0]), 1.0]])


MIMO = ControlAffinePlant(2, 2, _mimo_f, _mimo_b)


def _mimo_d(t: float) -> np.ndarray:
    return np.array([0.5 * math.sin(3 * t), 0.8 * math.cos(2 * t) + 0.2])


def _mimo_gdot(x, v, u, t, ref: _Sines, c):
    """g' at tick k with u_k frozen (rows = ticks): J_f [x'; x''] + b' u + d' - x_d''' + c e''."""
    d = np.array([_mimo_d(tt) for tt in t])
    dd = np.stack([1.5 * np.cos(3 * t), -1.6 * np.sin(2 * t)], axis=1)
    a = np.array([_mimo_f(0, np.array([x[k], v[k]])) + _mimo_b(0, np.array([x[k], v[k]])) @ u[k]
                  for k in range(t.size)]) + d
    fdot = np.stack([(-4 - 3 * x[:, 0] ** 2) * v[:, 0] - 0.5 * a[:, 0],
                     -9 * np.cos(x[:, 1]) * v[:, 1] - 0.3 * a[:, 1]], axis=1)
    bdot_u = np.stack([-0.2 * np.sin(x[:, 1]) * v[:, 1] * u[:, 0],
                       0.1 * np.cos(x[:, 0]) * v[:, 0] * u[:, 0]], axis=1)
    return fdot + bdot_u + dd - ref.deriv(t, 3) + c * (a - ref.deriv(t, 2))


def _chain3_f(t, Xs):
    x, v, a = Xs[:, 0]
    return np.array([-a - v - 4.0 * math.sin(x)])


def _chain3_b(t, Xs):
    return np.array([[1.0 + 0.2 * math.cos(Xs[0, 0])]])


CHAIN3 = ControlAffinePlant(1, 3, _chain3_f, _chain3_b)


def _chain3_d(t: float) -> np.ndarray:
    return np.array([0.5 * math.sin(3 * t) + 0.3])


def _chain3_gdot(x, v, acc, u, t, ref: _Sines, c):
    """g' for n = 3: f' + b' u + d' - x_d'''' + c1 e''' + c0 e''."""
    b = 1.0 + 0.2 * np.cos(x)
    jerk = -acc - v - 4 * np.sin(x) + b * u + 0.5 * np.sin(3 * t) + 0.3
    fdot = -jerk - acc - 4 * np.cos(x) * v
    return (fdot - 0.2 * np.sin(x) * v * u + 1.5 * np.cos(3 * t) - ref.deriv(t, 4)[:, 0]
            + c[1] * (jerk - ref.deriv(t, 3)[:, 0]) + c[0] * (acc - ref.deriv(t, 2)[:, 0]))


OMEGA0_SQ = 10.0  # pendulum: x'' = -w0^2 sin x + (2 + 0.5 cos x) u + d


def _pend_f(t, Xs):
    return np.array([-OMEGA0_SQ * math.sin(Xs[0, 0])])


def _pend_b(t, Xs):
    return np.array([[2.0 + 0.5 * math.cos(Xs[0, 0])]])


PEND = ControlAffinePlant(1, 2, _pend_f, _pend_b)


def _pend_bounds(v, acc, u, d_abs, Ts, ddot_abs=0.0):
    """Rigorous bounds on one interval [t_k, t_k+1] of the pendulum with u_k held.

    ``h = f + b u_k``: ``|h'| = |(-w0^2 cos x - 0.5 sin x u_k) x'| <= (w0^2 + 0.5|u_k|) sup|x'|``.
    Crude: ``|x''| <= A0 = w0^2 + 2.5|u_k| + sup|d|``; refined three times by Taylor,
    ``sup|x'| <= |x'_k| + Ts A``, ``sup|x''| <= |x''_k| + Ts (H + sup|d'|)``.
    Returns ``H = sup|h'|`` and ``A = sup|x''|`` per tick (arrays).
    """
    kH = OMEGA0_SQ + 0.5 * np.abs(u)
    A = OMEGA0_SQ + 2.5 * np.abs(u) + d_abs
    for _ in range(3):
        H = kH * (np.abs(v) + Ts * A)
        A = np.abs(acc) + Ts * (H + ddot_abs)
    return kH * (np.abs(v) + Ts * A), A


def _signals(res, name: str, m: int) -> np.ndarray:
    return np.stack([res.signals[f"{name}[{i}]"] for i in range(m)], axis=1)


# --- Theorem 1 -------------------------------------------------------------------------
@pytest.mark.parametrize("case", ["mimo_order2", "siso_order3"])
def test_theorem1_oracle_smc_tracks_below_1e6_of_amplitude(case: str) -> None:
    r"""Theorem 1 with the true state and the true ``d(t_k)`` (oracle), no noise.

    Derivation (module docstring): ``d_tilde = 0`` at the ticks, so ultimately
    ``sup|S| <= Ts G (1 + eta Ts) / (2 eta)`` and ``sup|e| <= Ts G (1 + eta Ts) /
    (2 eta c_0)``; ``eta = eta1 + eta2/phi = 2500`` inside the boundary layer
    ``phi = 0.01`` (``eta Ts = 0.5``), ``Ts = 2e-4``. ``G`` is evaluated from the run at
    the ticks (with ``u_k`` frozen) and inflated by 1.25 for its variation inside an
    interval (the steady motion is at <= 3 rad/s, so ``g'`` changes by < 0.1 % per
    interval). The bound comes out ~1e-8 of the amplitude, well below 1e-6: the
    zero-order hold does not prevent the 1e-6 goal at this ``Ts``. Measured max |e| /
    amplitude: 1.0e-8, 3.8e-9 (m = 2, n = 2) and 2.1e-9 (n = 3), about half the bound
    (the bound's 1.25 and ``1 + eta Ts`` factors).
    """
    Ts, eta1, eta2, phi = 2e-4, 1500.0, 10.0, 0.01
    eta = eta1 + eta2 / phi
    if case == "mimo_order2":
        plant, force, c = MIMO, _mimo_d, 80.0
        ref = _Sines([0.5, 0.4], [math.pi, 2.0], [0.0, 0.5])
        c0, duration, t_ss = c, 1.5, 0.5
    else:
        plant, force = CHAIN3, _chain3_d
        c = surface_gains_from_pole(40.0, 3)  # S = (d/dt + 40)^2 e: real roots
        ref = _Sines([0.5], [math.pi], [-math.pi / 2], [0.5], order=3)  # 0.5 (1 - cos pi t)
        c0, duration, t_ss = c[0], 1.6, 1.0
    ctrl = smc(plant, c, eta1, eta2, phi=phi, oracle_disturbance=True, estimator="oracle",
               Ts=Ts)
    assert ctrl.uses_oracle
    res = simulate(plant, ctrl, ref, duration, Ts=Ts, n_sub=2, sensor=Sensor.ideal(),
                   force=force)
    m = plant.n_coords
    t = res.t
    x, v, u = (np.asarray(a).reshape(t.size, m) for a in (res.x, res.xdot, res.u))
    S = _signals(res, "S", m)
    np.testing.assert_array_equal(_signals(res, "d_hat", m),
                                  np.array([force(tt) for tt in t]))  # the oracle d
    ss = t >= t_ss
    if case == "mimo_order2":
        gdot = _mimo_gdot(x[ss], v[ss], u[ss], t[ss], ref, c)
    else:  # x'' from S = e'' + c1 e' + c0 e
        e0, e1 = x[:, 0] - ref.deriv(t, 0)[:, 0], v[:, 0] - ref.deriv(t, 1)[:, 0]
        acc = ref.deriv(t, 2)[:, 0] + S[:, 0] - c[1] * e1 - c[0] * e0
        gdot = _chain3_gdot(x[ss, 0], v[ss, 0], acc[ss], u[ss, 0], t[ss], ref, c)[:, None]
    G = 1.25 * np.max(np.abs(gdot), axis=0)
    S_bound = Ts * G * (1 + eta * Ts) / (2 * eta)
    e_bound = S_bound / c0
    err = np.max(np.abs(x[ss] - ref.deriv(t[ss], 0)), axis=0)
    amp = ref.A
    assert np.all(np.max(np.abs(S[ss]), axis=0) <= S_bound)
    assert np.all(err <= e_bound)
    assert np.all(e_bound < 1e-6 * amp)  # the derived bound itself meets the goal
    assert np.all(err < 1e-6 * amp)
    # and the transient really happened: the initial error was >= 1e-2 of the amplitude
    e_start = np.max(np.abs(S[:5]), axis=0)
    assert np.all(e_start > 1e4 * S_bound)


# --- Theorem 3 -------------------------------------------------------------------------
def test_theorem3_constant_disturbance_lyapunov_and_estimate() -> None:
    r"""Modified DOB-SMC, constant ``d``, regulation; true state (oracle), no noise.

    Continuous time: ``V = S^2/2 + d_tilde^2/(2 gamma)``, ``V' = -eta1 S^2 -
    (L/gamma) d_tilde^2``. Sampled (exact expansion, no approximation):
    ``S_{k+1} = S_k + Ts(-eta1 S_k + d_tilde_k) + r_k``,
    ``d_tilde_{k+1} = d_tilde_k + Ts(-L d_tilde_k - gamma S_k) + w_k`` with
    ``|r_k| <= Ts^2 G/2``, ``|w_k| = L Ts |q_k| <= L Ts^2 H/2``, so

    ``V_{k+1} - V_k = Q(S_k, d_tilde_k) + r ((1 - eta1 Ts) S + Ts d_tilde)
    + (w/gamma) ((1 - L Ts) d_tilde - gamma Ts S) + r^2/2 + w^2/(2 gamma)``,

    ``Q = -Ts (eta1 S^2 + (L/gamma) d_tilde^2) + Ts^2/2 (-eta1 S + d_tilde)^2
    + Ts^2/(2 gamma) (L d_tilde + gamma S)^2`` — negative definite for these gains
    (checked). The tolerance on ``V_{k+1} - V_k`` is the sum of the absolute values of
    the ``r``, ``w`` terms with ``H``, ``G`` bounded rigorously per interval
    (:func:`_pend_bounds`), plus 1e-24 for rounding (``V_0 = 131``). Measured: the
    largest ``V_{k+1} - V_k`` is 3.5e-5 of its tolerance; the 35 increases are all
    below 4e-29 (rounding near ``V = 1e-29``).
    """
    Ts, eta1, c, L, gamma, d0, xd = 1e-3, 100.0, 20.0, 50.0, 5.0, 3.0, 0.8
    Qm = np.array([[-Ts * eta1 + Ts**2 * (eta1**2 + gamma) / 2, Ts**2 * (L - eta1) / 2],
                   [Ts**2 * (L - eta1) / 2, -Ts * L / gamma + Ts**2 * (1 + L**2 / gamma) / 2]])
    assert np.all(np.linalg.eigvalsh(Qm) < 0)
    ctrl = modified_dob_smc(PEND, c, eta1, L, gamma, estimator="oracle", Ts=Ts)
    res = simulate(PEND, ctrl, Constant([xd]), 1.5, Ts=Ts, n_sub=4,
                   force=lambda t: np.array([d0]))
    S = res.signals["S[0]"]
    dt_ = d0 - res.signals["d_hat[0]"]
    V = S**2 / 2 + dt_**2 / (2 * gamma)
    acc = np.array([PEND.highest_derivative(0.0, [a, b], uu, d0)[0]
                    for a, b, uu in zip(res.x, res.xdot, res.u, strict=True)])
    H, A = _pend_bounds(res.xdot, acc, res.u, d0, Ts)
    G = H + c * A  # g' = h' + c x'' (constant reference and d)
    r, w = Ts**2 * G / 2, L * Ts**2 * H / 2
    tol = (r * np.abs((1 - eta1 * Ts) * S + Ts * dt_)
           + w / gamma * np.abs((1 - L * Ts) * dt_ - gamma * Ts * S)
           + r**2 / 2 + w**2 / (2 * gamma) + 1e-24)
    dV = np.diff(V)
    assert np.all(dV <= tol[:-1])
    assert V[0] == pytest.approx((c * xd) ** 2 / 2 + d0**2 / (2 * gamma))
    assert V[-1] < 1e-20 * V[0]
    assert abs(dt_[-1]) < 1e-9 * d0  # d_hat -> d
    assert abs(res.x[-1] - xd) < 1e-9 * xd


# --- Theorem 2 -------------------------------------------------------------------------
def test_theorem2_time_varying_disturbance_error_bound() -> None:
    r"""DOB-SMC (observer of eq. 9 + boundary-layer switching), ``d = 1 + 2 sin 5t``.

    ``|d'| <= d_bar = 10``. Sampled: ``d_tilde_{k+1} = (1 - L Ts) d_tilde_k + (d_{k+1} -
    d_k) - L Ts (mean(d) - d_k) - L Ts q_k``, so after the transient
    ``|d_tilde_k| <= d_bar / L + d_bar Ts / 2 + sup|q|``, ``sup|q| <= Ts sup H / 2``: the
    continuous bound ``d_bar / L = 0.1`` plus a discretization margin (here 0.010).
    For a sinusoid the continuous amplitude is ``d_bar / sqrt(L^2 + 25) = 0.0999``; the
    sampled observer measured 0.0935 (its forward difference carries the interval mean
    of ``d``, half a sample fresher), against the bound D = 0.110. With ``eta2 >= D``
    S stays in the layer: ultimately ``|S| <= (D + Ts G/2) / (eta1 + eta2/phi) <= phi``
    (measured 1.5e-3 against 2.4e-3, ``phi = 1e-2``), and ``|e| <= sup|S| / c``
    (measured 7.4e-5 against 1.2e-4).
    """
    Ts, eta1, c, L, phi = 1e-3, 50.0, 20.0, 100.0, 0.01
    d_bar = 10.0

    def d(t: float) -> np.ndarray:
        return np.array([1.0 + 2.0 * math.sin(5.0 * t)])

    eta2 = 1.5 * d_bar / L  # a-priori d_bar/L plus room for the margin (checked below)
    ctrl = dob_smc(PEND, c, eta1, eta2, L, phi=phi, estimator="oracle", Ts=Ts)
    ref = _Sines([0.5], [2.0])
    res = simulate(PEND, ctrl, ref, 1.5, Ts=Ts, n_sub=4, force=d)
    t = res.t
    ss = t >= 0.5  # (1 - L Ts)^500 = 1e-23
    dd = np.array([d(tt)[0] for tt in t])
    dt_ = dd - res.signals["d_hat[0]"]
    acc = np.array([PEND.highest_derivative(0.0, [a, b], uu, dv)[0]
                    for a, b, uu, dv in zip(res.x, res.xdot, res.u, dd, strict=True)])
    H, A = _pend_bounds(res.xdot, acc, res.u, 3.0, Ts, d_bar)
    D = d_bar / L + d_bar * Ts / 2 + Ts * np.max(H[ss]) / 2
    assert D <= eta2
    measured = np.max(np.abs(dt_[ss]))
    assert measured <= D
    assert measured >= 0.9 * d_bar / math.hypot(L, 5.0)  # and the bound is not vacuous
    # g' = h' + d' - x_d''' + c (x'' - x_d''), with x_d = 0.5 sin 2t
    G_ss = np.max(H[ss] + d_bar + 0.5 * 2.0**3 + c * (A[ss] + 0.5 * 2.0**2))
    S_bound = (D + Ts * G_ss / 2) / (eta1 + eta2 / phi)
    S = res.signals["S[0]"]
    assert np.max(np.abs(S[ss])) <= S_bound <= phi
    err = np.abs(res.x - ref.deriv(t, 0)[:, 0])
    assert np.max(err[ss]) <= S_bound / c


# --- the acceleration-free observer ----------------------------------------------------
def test_acceleration_free_equals_measured_form_in_discrete_time() -> None:
    r"""With ``X^(n)_k := (X^(n-1)_{k+1} - X^(n-1)_k) / Ts`` the measured form reproduces
    the closed-loop ``d_hat`` of the auxiliary form (algebraically identical:
    ``z_{k+1} + L X^(n-1)_{k+1} = d_hat_k + Ts (L (X^(n)_k - f - b u - d_hat_k) + gamma S)``);
    the only difference is rounding, ~1e-16 relative per step (1e-9 is the goal)."""
    Ts, L, gamma = 1e-3, 80.0, 2.0
    ctrl = modified_dob_smc(PEND, 15.0, 60.0, L, gamma, estimator="oracle", Ts=Ts)
    ref = _Sines([0.5], [3.0])
    res = simulate(PEND, ctrl, ref, 0.6, Ts=Ts, n_sub=4,
                   force=lambda t: np.array([1.0 + math.sin(7 * t)]))
    S = res.signals["S[0]"]
    dh = res.signals["d_hat[0]"]
    rec = np.empty_like(dh)
    rec[0] = dh[0]
    for k in range(dh.size - 1):
        f, b = PEND.fb(k * Ts, [res.x[k], res.xdot[k]])
        acc = (res.xdot[k + 1] - res.xdot[k]) / Ts
        rec[k + 1] = measured_observer_step(rec[k], acc, f[0], b[0, 0] * res.u[k], S[k], L,
                                            gamma, Ts)
    np.testing.assert_allclose(rec, dh, rtol=0, atol=1e-9 * np.max(np.abs(dh)))


def test_acceleration_free_equals_measured_form_in_continuous_time() -> None:
    r"""Order 3, continuous time: integrating ``z' = -L (f + b u + z + p) + gamma S`` with
    ``p = L X''`` gives ``z + p`` equal to ``d_hat`` of ``d_hat' = L (X''' - f - b u - d_hat)
    + gamma S`` (``X'''`` from the plant). Both ride on the same ODE solve (rtol 1e-12),
    so they agree to the solver tolerance, far below 1e-9."""
    L, gamma = 30.0, 1.5
    c = surface_gains_from_pole(5.0, 3)

    def d(t):
        return 0.4 * math.sin(2 * t) + 0.1

    def u(t):
        return 0.5 * math.cos(1.3 * t)

    def xd(t):
        return np.array([[0.2 * math.sin(t)], [0.2 * math.cos(t)], [-0.2 * math.sin(t)]])

    def rhs(t, s):
        Xs = s[:3].reshape(3, 1)
        f, b = CHAIN3.fb(t, s[:3])
        jerk = f[0] + b[0, 0] * u(t) + d(t)
        S = sliding_surface(Xs, np.vstack([xd(t), [[0.0]]]), c)[0][0]
        dz = -L * (f[0] + b[0, 0] * u(t) + s[3] + L * s[2]) + gamma * S
        ddh = L * (jerk - f[0] - b[0, 0] * u(t) - s[4]) + gamma * S
        return [s[1], s[2], jerk, dz, ddh]

    s0 = [0.1, -0.2, 0.3, -L * 0.3, 0.0]  # d_hat(0) = z + p = 0 for both
    sol = solve_ivp(rhs, (0.0, 3.0), s0, rtol=1e-12, atol=1e-12, dense_output=True)
    tt = np.linspace(0, 3, 301)
    y = sol.sol(tt)
    aux = y[3] + L * y[2]
    assert np.max(np.abs(aux - y[4])) < 1e-9 * np.max(np.abs(y[4]))
    assert np.max(np.abs(y[4])) > 0.1  # a non-trivial estimate (open loop: d + S-bias)


# --- discrete update order ---------------------------------------------------------------
def _lin_model() -> ControlAffinePlant:
    return ControlAffinePlant(1, 2, lambda t, Xs: np.array([-2.0 * Xs[0, 0] + 0.5 * Xs[1, 0]]),
                              lambda t, Xs: np.array([[1.5]]))


def _drive(ctrl, ys, refs):
    st = ctrl.initial_state()
    u = np.empty(1)
    sig = np.empty(len(ctrl.signal_names))
    out = []
    for k, (y, r) in enumerate(zip(ys, refs, strict=True)):
        ctrl.step(st, k, np.array([y]), r, np.full(3, np.nan), u, sig)
        out.append((u[0], sig[0], sig[1]))
    return np.array(out)


def test_discrete_update_order_is_pinned() -> None:
    """Tick k: X_k from y_k, y_{k-1}; d_hat_k = z_k + L X'_k with z_k from u_{k-1};
    u_k with d_hat_k; then z_{k+1} with u_k. Hand-rolled recursion, rounding-exact."""
    Ts, L, gamma, c, eta1 = 0.1, 2.0, 0.5, 3.0, 1.0
    ctrl = modified_dob_smc(_lin_model(), c, eta1, L, gamma, Ts=Ts)
    ys = [0.0, 0.1, 0.3, 0.2, 0.5, 0.45]
    refs = [np.array([[1.0], [0.2 * k], [0.1]]) for k in range(6)]
    got = _drive(ctrl, ys, refs)
    z, prev = 0.0, None
    for k, y in enumerate(ys):
        v = 0.0 if prev is None else (y - prev) / Ts
        r = refs[k][:, 0]
        S = (v - r[1]) + c * (y - r[0])
        f = -2.0 * y + 0.5 * v
        p = L * v
        if k == 0:
            z = -p  # bumpless switch-on
        d_hat = z + p
        u = (-f - d_hat + r[2] - c * (v - r[1]) - eta1 * S) / 1.5
        np.testing.assert_allclose(got[k], [u, S, d_hat], rtol=1e-14, atol=1e-15)
        z = z + Ts * (-L * (f + 1.5 * u + z + p) + gamma * S)
        prev = y
    # causality: changing the reference at tick 3 changes u_3 and S_3 but not d_hat_3
    refs2 = [r.copy() for r in refs]
    refs2[3][0, 0] += 1.0
    got2 = _drive(ctrl, ys, refs2)
    np.testing.assert_array_equal(got2[:3], got[:3])
    assert got2[3, 2] == got[3, 2] and got2[3, 0] != got[3, 0]
    assert got2[4, 2] != got[4, 2]  # u_3 enters z_4
    # changing y_3 changes d_hat_3 (p_3 = L X'_3 uses y_3) but nothing before
    ys2 = list(ys)
    ys2[3] += 0.01
    got3 = _drive(ctrl, ys2, refs)
    np.testing.assert_array_equal(got3[:3], got[:3])
    assert got3[3, 2] == pytest.approx(got[3, 2] + L * 0.01 / Ts, rel=1e-12)


def test_observer_switch_on_is_bumpless() -> None:
    """Before ``observer_on`` d_hat = 0 and the run is bit-identical to the plain SMC, also at
    the switch-on tick (d_hat = 0 there by construction); afterwards d_hat -> d."""
    Ts, t_on = 1e-3, 0.3
    kw = {"Ts": Ts, "n_sub": 2, "force": lambda t: np.array([2.0])}
    ref = _Sines([0.3], [2.0])
    on = simulate(PEND, modified_dob_smc(PEND, 20.0, 80.0, 100.0, observer_on=t_on, Ts=Ts),
                  ref, 0.8, **kw)
    off = simulate(PEND, smc(PEND, 20.0, 80.0, Ts=Ts), ref, 0.8, **kw)
    k_on = 300
    np.testing.assert_array_equal(on.u[: k_on + 1], off.u[: k_on + 1])
    np.testing.assert_array_equal(on.signals["d_hat[0]"][: k_on + 1], 0.0)
    assert on.signals["d_hat[0]"][k_on + 1] != 0.0
    assert abs(on.signals["d_hat[0]"][-1] - 2.0) < 1e-3


def test_difference_estimator_lag() -> None:
    """Each stage (backward difference + backward-Euler low-pass) lags by Ts/2 + tau; for
    ``X = t^(i+1)`` the estimate of ``X^(i)`` is exactly ``X^(i)(t - i (Ts/2 + tau))`` once
    the filter transient ``(1 - alpha)^k`` has died out (here 0.75^400 = 1e-50)."""
    Ts, tau = 1e-3, 3e-3
    alpha = Ts / (tau + Ts)
    lag = Ts / 2 + tau
    t = np.arange(500) * Ts
    for order, X, dX in ((2, t**2, 2 * t), (3, t**3, 6 * t)):
        prev = None
        est = []
        for yk in X:
            prev = difference_estimate(prev, [yk], Ts, alpha, order)
            est.append(prev[order - 1, 0])
        lagged = np.interp(t - (order - 1) * lag, t, dX)  # dX is linear: interp is exact
        np.testing.assert_allclose(np.array(est)[400:], lagged[400:], rtol=1e-9)
    # the controller uses the same estimator: its S matches S of the estimate
    ctrl = GeneralSMC(CHAIN3, [4.0, 4.0], 1.0, tau=tau, Ts=Ts)
    st = ctrl.initial_state()
    u, sig = np.empty(1), np.empty(2)
    prev = None
    for k, yk in enumerate(t[:50] ** 3):
        prev = difference_estimate(prev, [yk], Ts, alpha, 3)
        ctrl.step(st, k, np.array([yk]), np.zeros((4, 1)), np.full(4, np.nan), u, sig)
        assert sig[0] == pytest.approx(prev[2, 0] + 4 * prev[1, 0] + 4 * prev[0, 0], rel=1e-14)


# --- the two example plants --------------------------------------------------------------
@pytest.mark.parametrize("estimator", ["difference", "oracle"])
@pytest.mark.parametrize("plant_name", ["two_link", "xy_stage"])
def test_examples_track_with_modified_dob_and_worse_without(plant_name: str,
                                                            estimator: str) -> None:
    r"""Step disturbance ``d_s`` (acceleration units) from ``t_s = 1 s``, ideal sensor, 1 kHz.

    *Without the observer* (the same law, ``d_hat = 0``) a constant ``d`` leaves
    ``S_ss = d / eta1`` and ``e_ss = d / (eta1 c)`` per coordinate (``b^{-1}`` decouples
    the coordinates); asserted to 5 % plus the ``d = 0`` residual.

    *With the modified observer* ``d_tilde -> 0``: the step's effect on ``e`` dies out at the
    slowest closed-loop rate ``min(c, eta1, L) = c``; 0.5 s after the step it is below
    ``20 exp(-0.5 c) e_ss`` (20 covers the transient's peak and polynomial factor), plus
    rounding. We compare with the same controller run without any disturbance, and
    ``d_hat(with) - d_hat(without) -> d_s`` (1 %).

    *Ratio.* What remains with the observer is the ``d = 0`` residual: ZOH (~``Ts G /
    (2 eta1 c)``) and, for the difference estimator, the velocity lag ``Ts/2``, which
    biases ``S`` by ``(Ts/2) X''`` and gives ``e ~ Ts |X_d''| / (2 c)`` (two-link arm:
    5e-5 and 9e-5 rad). Measured steady ratios max|e| without / with observer:
    two-link 67 and 16 (difference), 1600 and 450 (oracle); XY stage 560 and 130
    (difference), 450 and 130 (oracle). Asserted >= 10.
    """
    if plant_name == "two_link":
        plant = two_link_manipulator()
        ref = _Sines([0.5, 0.4], [2.0, 3.0])  # rad
        d_step = np.array([3.0, -2.0])  # rad/s^2 (a joint-torque step M d)
        c, eta1, L = 20.0, 50.0, 100.0
    else:
        plant = xy_stage()
        ref = _Sines([50e-6, 40e-6], [2 * math.pi * 2, 2 * math.pi * 3])  # m
        d_step = np.array([1.0, -0.5])  # m/s^2 (2 N and -1 N on 2 kg)
        c, eta1, L = 150.0, 550.0, 100.0
    t_s, T = 1.0, 2.0

    def force(t: float) -> np.ndarray:
        return d_step if t >= t_s else np.zeros(2)

    kw = {"Ts": 1e-3, "n_sub": 4}
    dob = modified_dob_smc(plant, c, eta1, L, estimator=estimator)
    with_dob = simulate(plant, dob, ref, T, force=force, **kw)
    clean = simulate(plant, dob, ref, T, **kw)
    without = simulate(plant, smc(plant, c, eta1, estimator=estimator), ref, T, force=force,
                       **kw)
    e_dob = np.abs(with_dob.x - with_dob.reference)
    e_no = np.abs(without.x - without.reference)
    ss = with_dob.t >= t_s + 0.5
    pre = (with_dob.t >= 0.5) & (with_dob.t < t_s)
    e_ss_theory = np.abs(d_step) / (eta1 * c)
    residual = np.max(e_no[pre], axis=0)
    assert np.all(np.abs(np.max(e_no[ss], axis=0) - e_ss_theory)
                  <= 0.05 * e_ss_theory + residual)
    effect = np.max(np.abs(with_dob.x - clean.x)[ss], axis=0)
    assert np.all(effect <= 20 * math.exp(-0.5 * c) * e_ss_theory + 1e-12 * ref.A)
    dh = _signals(with_dob, "d_hat", 2) - _signals(clean, "d_hat", 2)
    np.testing.assert_allclose(dh[-1], d_step, rtol=1e-2)
    ratio = np.max(e_no[ss], axis=0) / np.max(e_dob[ss], axis=0)
    assert np.all(ratio >= 10.0), ratio


# --- protocol and bad input ------------------------------------------------------------
def test_protocol_and_signal_names() -> None:
    ctrl = modified_dob_smc(MIMO, [3.0, 4.0], 10.0, 20.0)
    assert isinstance(ctrl, Controller)
    assert ctrl.signal_names == ("S[0]", "S[1]", "d_hat[0]", "d_hat[1]")
    assert not ctrl.uses_oracle
    assert ctrl.initial_state().shape == (2 + 2 + 2 * 2,)
    np.testing.assert_array_equal(ctrl.c, [[3.0, 4.0]])
    np.testing.assert_allclose(surface_gains_from_pole(2.0, 4), [8.0, 12.0, 6.0])
    z = auxiliary_observer_step(np.array([1.0]), np.array([2.0]), np.array([0.5]),
                                np.array([0.25]), np.array([4.0]), 10.0, 0.5, 0.01)
    np.testing.assert_allclose(z, 1.0 + 0.01 * (-10.0 * 3.75 + 2.0))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"eta1": 0.0}, r"eta1\[0\] must be > 0"),
        ({"eta1": [1.0, 2.0, 3.0]}, "eta1 must be a scalar or have length 2"),
        ({"eta2": -1.0}, r"eta2\[0\] must be >= 0"),
        ({"phi": [0.1, 0.0]}, r"phi\[1\] must be > 0"),
        ({"L": -5.0}, r"L\[0\] must be > 0"),
        ({"L": [10.0, 20.0, 30.0]}, "L must be a scalar or have length 2"),
        ({"gamma": 0.0}, r"gamma\[0\] must be > 0"),
        ({"c": -1.0}, r"c\[0, 0\].*> 0 for a Hurwitz"),
        ({"c": [1.0, 2.0, 3.0]}, r"c must be a scalar, shape \(1,\)"),
        ({"c": None}, "c .* is required"),
        ({"L": 1000.0}, r"forward-Euler pole 1 - L Ts must lie in \(0, 1\)"),
        ({"L": [10.0, 1500.0]}, r"L\[1\] \* Ts"),
        ({"eta1": 2500.0}, r"1 - eta1\*Ts .* must lie in \(-1, 1\)"),
        ({"eta2": 5.0, "phi": 0.001}, r"eta1 \+ eta2/phi"),
        ({"disturbance": "kalman"}, "disturbance must be one of"),
        ({"estimator": "levant"}, "estimator must be one of"),
        ({"tau": -1e-3}, "tau must be >= 0"),
        ({"Ts": 0.0}, "Ts must be > 0"),
        ({"observer_on": -1.0}, "observer_on must be >= 0"),
    ],
)
def test_bad_parameters(kwargs: dict, match: str) -> None:
    args = {"c": 10.0, "eta1": 100.0, "disturbance": "modified", "L": 50.0, "Ts": 1e-3,
            **kwargs}
    with pytest.raises(ParameterError, match=match) as info:
        GeneralSMC(MIMO, **args)
    assert isinstance(info.value, ValueError)


def test_bad_surfaces_and_model() -> None:
    order5 = ControlAffinePlant(1, 5, lambda t, Xs: np.zeros(1), lambda t, Xs: np.eye(1))
    with pytest.raises(ParameterError, match="non-Hurwitz"):  # roots: 5th roots of unity
        GeneralSMC(order5, [1.0, 1.0, 1.0, 1.0], 10.0)
    GeneralSMC(order5, surface_gains_from_pole(3.0, 5), 10.0)  # Hurwitz: accepted
    order1 = ControlAffinePlant(1, 1, lambda t, Xs: np.zeros(1), lambda t, Xs: np.eye(1))
    with pytest.raises(ParameterError, match="c must be None or empty for order 1"):
        GeneralSMC(order1, 2.0, 10.0)
    with pytest.raises(ParameterError, match=r"c must be a scalar, shape \(2,\)"):
        GeneralSMC(CHAIN3, [[1.0, 2.0, 3.0]], 10.0)
    with pytest.raises(PiezodobTypeError, match="model must be a ControlAffinePlant"):
        GeneralSMC("plant", 1.0, 10.0)  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="lam must be finite and > 0"):
        surface_gains_from_pole(0.0, 3)


def test_order_one_plant_modified_dob() -> None:
    """n = 1 (S = e, p = L X): x' = -x^3 + (1 + 0.5 cos x) u + d, constant d, set point.
    The sampled equilibrium is exact (at rest the ZOH terms q and r vanish), so d_hat -> d
    and x -> x_d to rounding; rates eta1 = 50 and L = 100 give e^-50 after 1 s."""
    plant = ControlAffinePlant(1, 1, lambda t, Xs: np.array([-Xs[0, 0] ** 3]),
                               lambda t, Xs: np.array([[1.0 + 0.5 * math.cos(Xs[0, 0])]]))
    ctrl = modified_dob_smc(plant, None, 50.0, 100.0, 2.0)
    assert ctrl.initial_state().shape == (1 + 2 + 1,)
    res = simulate(plant, ctrl, Constant([0.7], order=1), 1.0, n_sub=2,
                   force=lambda t: np.array([1.5]))
    assert abs(res.signals["d_hat[0]"][-1] - 1.5) < 1e-9
    assert abs(res.x[-1] - 0.7) < 1e-9
