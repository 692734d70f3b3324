"""Reduced-order designs (adrc1-ff, smc1 / dob-smc1 / mdob-smc1), the computation delay
every controller can be told, and the loop margins stated for the defaults.

The independent references: the exact first-order and second-order sampled plants
written here with scipy / numpy, python-control's ``margin`` on controllers assembled
here from their documented equations (not from the kernels), and the closed-form
discrete Lyapunov difference of ``docs/theory.md`` §7.6.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import cont2discrete

import control as ct
from piezodob.control import (
    ADRC1Feedforward,
    ADRCFeedforward,
    InverseFeedforward,
    PIDFeedforward,
    PiezoSMC,
    PiezoSMC1,
)
from piezodob.control.guard import Guard
from piezodob.control.margins import closed_loop_matrix, corner_margins, loop_margins
from piezodob.control.pid import _pid_polys
from piezodob.errors import ParameterError, PiezodobTypeError
from piezodob.hysteresis import BoucWenHysteresis, PrandtlIshlinskii, decreasing_triangle, fit_pi
from piezodob.plants import SwitchedForce
from piezodob.plants.piezo import PiezoActuator
from piezodob.sim import Constant, MultiSine, simulate

M, C, K, TS = 2.0, 3000.0, 70000.0, 1e-3
W = 3.0e-6
LINEAR = PrandtlIshlinskii([0.0], [W])  # x = 3 um/V, exactly invertible
NO_GUARD = Guard(enabled=False)
A1 = math.exp(-K * TS / C)  # the first-order model's sampled pole
B1 = 1.0 - A1


@pytest.fixture(scope="module")
def identified():
    _, v = decreasing_triangle(-20.0, 120.0, 4, 2.0, 1e-3)
    return fit_pi(v, BoucWenHysteresis().apply(v), 10).model


def _tick(ctrl, s: np.ndarray, k: int, y: float, r=(0.0, 0.0, 0.0)) -> tuple[float, dict]:
    u = np.empty(1)
    sig = np.empty(len(ctrl.signal_names))
    ctrl.step(s, k, np.array([y, 1.0]), np.array(r, dtype=float).reshape(3, 1),
              np.full(3, np.nan), u, sig)
    return float(u[0]), dict(zip(ctrl.signal_names, sig, strict=True))


def _first_order_run(ctrl, d: float, x0: float, ref: float, n: int, delay: int = 0):
    """The exact ZOH first-order plant c x' + k x = u - d (u = k H(v) = k W v), constant
    d, run against ``ctrl``; ``delay`` samples of computation delay.  Returns the
    samples and the signals."""
    s = ctrl.initial_state()
    x = x0
    pending = 0.0
    xs, sigs = [], []
    for k in range(n):
        volts, sig = _tick(ctrl, s, k, x, (ref, 0.0, 0.0))
        force = K * W * volts
        if delay:
            force, pending = pending, force
        xs.append(x)
        sigs.append(sig)
        x = A1 * x + B1 * (force - d) / K
    return np.array(xs), sigs


# ---- smc1 family: law, observer, signs, Lyapunov ----------------------------------------
def test_smc1_law_by_hand() -> None:
    """Pins the first-order law and observer update (PiezoSMC1 docstring, steps 2 and 4)."""
    eta1, L, gamma, eta2, phi = 6e5, 300.0, 2e7, 0.02, 1e-7
    q, ell = math.exp(-eta1 * TS / C), 1.0 - math.exp(-L * TS)
    for mode in ("dob-smc1", "mdob-smc1"):
        ctrl = PiezoSMC1(LINEAR, mode=mode, eta1=eta1, L=L, gamma=gamma, eta2=eta2, phi=phi,
                         guard=NO_GUARD)
        s = ctrl.initial_state()
        ys = [1e-6, 1.3e-6, 1.1e-6, 0.9e-6, 1.05e-6]
        refs = [(1.0e-6, 1e-4, 2e-3), (1.1e-6, 1e-4, 2e-3), (1.2e-6, 0.0, 0.0),
                (1.2e-6, 0.0, 0.0), (1.2e-6, -1e-4, 0.0)]
        dh, u_prev, y_prev, S_prev = 0.0, 0.0, None, 0.0
        for k, (y, r) in enumerate(zip(ys, refs, strict=True)):
            volts, sig = _tick(ctrl, s, k, y, r)
            if k > 0:  # k = 0: switched on, d_hat = 0
                d_meas = u_prev - K / B1 * (y - A1 * y_prev)
                dh = (1 - ell) * dh + ell * d_meas
                if mode == "mdob-smc1":
                    dh -= gamma * TS * S_prev
            S = y - r[0]
            x_next = r[0] + TS * (r[1] + 0.5 * TS * r[2])
            u = dh + K / B1 * (x_next + q * S - A1 * y)
            if mode == "dob-smc1":
                u -= eta2 * max(-1.0, min(1.0, S / phi))
            assert sig["d_hat"] == pytest.approx(dh, rel=1e-9, abs=1e-12)
            assert sig["S"] == pytest.approx(S, rel=1e-12)
            assert sig["u_force"] == pytest.approx(u, rel=1e-9)
            assert volts == pytest.approx(u / K / W, rel=1e-9)
            u_prev, y_prev, S_prev = u, y, S


@pytest.mark.parametrize("mode", ["dob-smc1", "mdob-smc1"])
@pytest.mark.parametrize("delay", [0, 1])
def test_smc1_constant_force_estimated_exactly_on_the_nominal_plant(mode: str,
                                                                    delay: int) -> None:
    # d subtracted (force convention): a constant +2 N gives d_hat -> +2 N, and the
    # position -> the set point; exact discrete equilibrium (rounding only)
    ctrl = PiezoSMC1(LINEAR, mode=mode, guard=NO_GUARD, delay=delay)
    xs, sigs = _first_order_run(ctrl, 2.0, 0.0, 50e-6, 400, delay)
    dh = np.array([g["d_hat"] for g in sigs])
    assert dh[-1] == pytest.approx(2.0, rel=1e-9)
    assert xs[-1] == pytest.approx(50e-6, rel=1e-9)


def test_smc1_without_observer_leaves_the_static_error_of_its_gain() -> None:
    # smc1 (d_hat = 0): S_{k+1} = q S_k - (b/k) d  ->  S = -(b/k) d / (1 - q)
    ctrl = PiezoSMC1(LINEAR, mode="smc1", eta2=0.0, guard=NO_GUARD)
    xs, _ = _first_order_run(ctrl, 2.0, 0.0, 50e-6, 400)
    q = math.exp(-ctrl.eta1 * TS / C)
    assert xs[-1] - 50e-6 == pytest.approx(-(B1 / K) * 2.0 / (1 - q), rel=1e-9)


def test_mdob_smc1_lyapunov_difference_is_the_closed_form() -> None:
    """Theorem 3 analogue, sampled (docs/theory.md §7.6): with w = (1 - ell) Ts k / (q b),
    V = w S^2 / 2 + d_tilde^2 / (2 gamma) obeys V_{k+1} - V_k = -(1/2)(w (1 - q^2) -
    gamma Ts^2) S^2 - (1/2)((1 - (1 - ell)^2)/gamma - w beta^2) d_tilde^2 exactly on the
    nominal first-order plant (beta = b / k): negative definite for the defaults."""
    ctrl = PiezoSMC1(LINEAR, mode="mdob-smc1", guard=NO_GUARD)
    q = math.exp(-ctrl.eta1 * TS / C)
    ell = 1.0 - math.exp(-ctrl.L * TS)
    g = ctrl.gamma
    beta = B1 / K
    w = (1 - ell) * TS * K / (q * B1)
    cs = 0.5 * (w * (1 - q * q) - g * TS * TS)
    cd = 0.5 * ((1 - (1 - ell) ** 2) / g - w * beta * beta)
    assert cs > 0 and cd > 0  # the defaults satisfy both conditions
    d, ref = 1.5, 20e-6
    xs, sigs = _first_order_run(ctrl, d, 0.0, ref, 60)
    S = xs[1:] - ref  # from k = 1 (k = 0 switches the observer on)
    dt = d - np.array([s["d_hat"] for s in sigs])[1:]
    V = 0.5 * w * S**2 + dt**2 / (2 * g)
    dV = np.diff(V)
    expected = -(cs * S[:-1] ** 2 + cd * dt[:-1] ** 2)
    np.testing.assert_allclose(dV, expected, rtol=1e-6, atol=1e-12 * V[0])
    assert np.all(dV[V[:-1] > 1e-20 * V[0]] < 0.0)


def test_one_sample_delay_recursion_of_the_predicted_law() -> None:
    """docs/theory.md §7.6: with the delay told, S_{k+2} = q S_{k+1} - beta ((1 + a - q)
    d_tilde_k + (d_{k+1} - d_k)) on the nominal plant (d_k the force over period k)."""
    ctrl = PiezoSMC1(LINEAR, mode="dob-smc1", eta2=0.0, guard=NO_GUARD, delay=1)
    q = math.exp(-ctrl.eta1 * TS / C)
    beta = B1 / K
    n, ref = 80, 30e-6
    dist = 0.5 + 0.02 * np.arange(n)  # a ramp: d_k over period k
    s = ctrl.initial_state()
    x, pending = 0.0, 0.0
    xs, dh = [], []
    for k in range(n):
        volts, sig = _tick(ctrl, s, k, x, (ref, 0.0, 0.0))
        xs.append(x)
        dh.append(sig["d_hat"])
        force, pending = pending, K * W * volts
        x = A1 * x + B1 * (force - dist[k]) / K
    S = np.array(xs) - ref
    dt = dist - np.array(dh)
    k = np.arange(3, n - 2)
    rhs = q * S[k + 1] - beta * ((1 + A1 - q) * dt[k] + (dist[k + 1] - dist[k]))
    np.testing.assert_allclose(S[k + 2], rhs, rtol=0, atol=1e-12 * np.max(np.abs(S)))


def test_dob_smc1_surface_bound_with_switching() -> None:
    # Theorem 2 analogue: eq S_{k+1} = q S_k - (b/k)(d_tilde_k + eta2 sat(S_k/phi)); with
    # the observer converged (d_tilde -> 0 geometrically) S -> 0
    ctrl = PiezoSMC1(LINEAR, mode="dob-smc1", guard=NO_GUARD)
    xs, sigs = _first_order_run(ctrl, -1.0, 10e-6, 0.0, 300)
    assert abs(xs[-1]) < 1e-15
    assert sigs[-1]["d_hat"] == pytest.approx(-1.0, rel=1e-9)


def test_smc1_family_rejects_a_positive_force_on_the_bench(identified) -> None:
    # sign convention on the real (second-order, Bouc-Wen) bench: +3 N raises d_hat by
    # about the rise of the lumped disturbance, and the error stays at the sensor level
    for mode in ("dob-smc1", "mdob-smc1"):
        res = simulate(PiezoActuator(), PiezoSMC1(identified, mode=mode), Constant([150e-6]),
                       2.0, force=SwitchedForce(3.0, 0.8, rise_time=0.05))
        d_true, dh = res.lumped_disturbance(), res.signals["d_hat"]
        before, after = (res.t > 0.6) & (res.t < 0.8), res.t > 1.5
        rise_true = np.mean(d_true[after]) - np.mean(d_true[before])
        rise_hat = np.mean(dh[after]) - np.mean(dh[before])
        assert 2.0 < rise_true < 3.5
        assert rise_hat == pytest.approx(rise_true, abs=0.05)
        assert np.sqrt(np.mean(res.error[after] ** 2)) < 10e-9


def test_mass_pole_condition_is_routh_of_the_third_order_loop() -> None:
    # continuous loop with the mass back in: m s^3 + c s^2 + (c L + eta) s + eta L + gamma
    # Routh: c (c L + eta) > m (eta L + gamma); for L <= c/m always true without gamma
    cases = (("mdob-smc1", 7.5e5, 375.0, 1e8, True), ("dob-smc1", 6e6, 3000.0, 1.0, True),
             ("dob-smc1", 2e7, 3000.0, 1.0, False), ("mdob-smc1", 7.5e5, 375.0, 1e11, False))
    for mode, eta1, L, g, stable in cases:
        ctrl = PiezoSMC1(LINEAR, mode=mode, eta1=eta1, L=L, gamma=g, eta2=0.0)
        gg = g if mode == "mdob-smc1" else 0.0
        roots = np.roots([M, C, C * L + eta1, eta1 * L + gg])
        assert bool(np.all(roots.real < 0)) == stable
        assert (ctrl.mass_pole_condition() > 0) == stable


# ---- adrc1-ff -----------------------------------------------------------------------------
def test_adrc1_observer_and_law_are_the_design() -> None:
    ctrl = ADRC1Feedforward(LINEAR, omega_c=350.0, omega_o=700.0)
    Phi, Gamma, L = ctrl.eso
    i = [0, 2]
    P2, G2, L2 = Phi[np.ix_(i, i)], Gamma[i], L[i]
    # the exact ZOH model of x' = -(k/c) x + (k/c) u + f (scipy, independent)
    Ad, Bd, *_ = cont2discrete((np.array([[-K / C, 1.0], [0.0, 0.0]]),
                                np.array([[K / C], [0.0]]), np.eye(2), np.zeros((2, 1))),
                               TS, method="zoh")
    np.testing.assert_allclose(P2, Ad, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(G2, Bd[:, 0], rtol=1e-12, atol=1e-15)
    qo = math.exp(-700.0 * TS)
    np.testing.assert_allclose(np.poly((np.eye(2) - np.outer(L2, [1, 0])) @ P2),
                               np.poly([qo, qo]), atol=1e-9)
    law = ctrl.law
    q = math.exp(-350.0 * TS)
    assert law["K_x"] == pytest.approx((A1 - q) / B1, rel=1e-12)
    assert law["K_f"] == pytest.approx(C / K, rel=1e-9)  # cancels f exactly
    assert law["F1"] == pytest.approx(TS / B1, rel=1e-12)
    assert law["F1"] == pytest.approx(C / K + TS / 2, rel=0.01)  # first-order inverse + hold
    assert law["K_v"] == 0.0


@pytest.mark.parametrize("delay", [0, 1])
def test_adrc1_rejects_a_constant_disturbance_with_the_design_poles(delay: int) -> None:
    ctrl = ADRC1Feedforward(LINEAR, guard=NO_GUARD, delay=delay)
    xs, sigs = _first_order_run(ctrl, 3.0, 0.0, 40e-6, 300, delay)
    # d = 3 N in c x' + k x = k u - d  <=>  f = -d / c
    assert sigs[-1]["f_hat"] == pytest.approx(-3.0 / C, rel=1e-9)
    assert sigs[-1]["d_hat"] == pytest.approx(3.0, rel=1e-9)
    assert xs[-1] == pytest.approx(40e-6, rel=1e-9)


def test_delay_predictor_restores_the_delay_free_poles() -> None:
    # adrc-ff's model is the true linear plant: with the bench's one-sample delay and the
    # controller told, the loop's poles are the design's (law double at exp(-wc Ts),
    # observer triple at exp(-wo Ts)) plus poles at 0 -- the predictor removes the delay
    ctrl = ADRCFeedforward(LINEAR, delay=1, guard=NO_GUARD)
    ev = np.linalg.eigvals(closed_loop_matrix(ctrl))
    mags = np.sort(np.abs(ev))[::-1]
    qc, qo = math.exp(-150.0 * TS), math.exp(-750.0 * TS)
    np.testing.assert_allclose(mags[:2], qc, atol=1e-6)
    np.testing.assert_allclose(mags[2:5], qo, atol=1e-3)
    assert np.all(mags[5:] < 1e-5)


def test_pid_for_bandwidth_places_the_double_pole_on_the_delayed_loop() -> None:
    pid = PIDFeedforward.for_bandwidth(LINEAR, delay=1)
    assert pid.delay == 1
    ev = np.linalg.eigvals(closed_loop_matrix(pid))
    q = math.exp(-150.0 * TS)
    near = ev[np.argsort(np.abs(ev - q))[:2]]
    np.testing.assert_allclose(near, q, atol=1e-4)  # a double root splits ~ sqrt(eps)
    assert np.max(np.abs(ev)) < q + 1e-4


def test_feedforward_previews_the_reference_by_the_delay() -> None:
    ff0, ff1 = InverseFeedforward(LINEAR), InverseFeedforward(LINEAR, delay=1)
    r = (10e-6, 2e-3, 0.5)
    v0, _ = _tick(ff0, ff0.initial_state(), 0, 0.0, r)
    v1, _ = _tick(ff1, ff1.initial_state(), 0, 0.0, r)
    assert v0 * W == pytest.approx(r[0], rel=1e-12)
    assert v1 * W == pytest.approx(r[0] + TS * (r[1] + 0.5 * TS * r[2]), rel=1e-12)


# ---- stated margins against an independent computation ------------------------------------
def _plant(delay: int):
    G = ct.c2d(ct.tf([K], [M, C, K]), TS, "zoh")  # x_cmd [m] -> x [m]
    return G * ct.tf([1], [1, 0], TS) if delay else G


def _eso_controller(ctrl) -> ct.StateSpace:
    """The ESO controllers y -> x_cmd from their documented equations (reference 0)."""
    Phi, Gamma, L = ctrl.eso
    law = ctrl.law
    Kz = np.array([law["K_x"], law["K_v"], law["K_f"]])
    IL = np.eye(3) - np.outer(L, [1.0, 0.0, 0.0])
    if ctrl.delay == 0:  # state [z_{k-1}, u_{k-1}]
        A = np.zeros((4, 4))
        A[:3, :3], A[:3, 3] = IL @ Phi, IL @ Gamma
        A[3, :] = -Kz @ A[:3, :]
        B = np.zeros((4, 1))
        B[:3, 0] = L
        B[3, 0] = -Kz @ L
        return ct.ss(A, B, A[3:4, :], B[3:4, :], TS)
    # state [z_{k-1}, u_{k-1}, u_{k-2}]; z_k = IL (Phi z + Gamma u_{k-2}) + L y,
    # prediction Phi z_k + Gamma u_{k-1}, u_k = -Kz (that)
    A = np.zeros((5, 5))
    B = np.zeros((5, 1))
    A[:3, :3], A[:3, 4], B[:3, 0] = IL @ Phi, IL @ Gamma, L
    pred_A = Phi @ A[:3, :]
    pred_A[:, 3] += Gamma
    A[3, :] = -Kz @ pred_A
    B[3, 0] = -Kz @ (Phi @ B[:3, 0])
    A[4, 3] = 1.0
    return ct.ss(A, B, A[3:4, :], B[3:4, :], TS)


def _smc1_controller(ctrl: PiezoSMC1) -> ct.StateSpace:
    """dob-smc1 / mdob-smc1, delay 0, y -> force u (inside the boundary layer, ref 0):
    state [d_hat, y_prev, u_prev, S_prev]."""
    kb = K / B1
    q = math.exp(-ctrl.eta1 * TS / C)
    ell = 1.0 - math.exp(-ctrl.L * TS)
    g = ctrl.gamma if ctrl.mode == "mdob-smc1" else 0.0
    eps = ctrl.eta2 / ctrl.phi if ctrl.mode == "dob-smc1" else 0.0
    # d_hat_new = (1-ell) d + ell u_prev + ell kb a y_prev - ell kb y - g Ts S_prev
    dA = np.array([1 - ell, ell * kb * A1, ell, -g * TS])
    dB = -ell * kb
    # u = d_hat_new + (kb (q - a) - eps) y
    uA, uB = dA, dB + kb * (q - A1) - eps
    A = np.vstack([dA, np.zeros(4), uA, np.zeros(4)])
    B = np.array([[dB], [1.0], [uB], [1.0]])
    return ct.ss(A, B, uA[None, :], [[uB]], TS)


@pytest.mark.filterwarnings("ignore::UserWarning")
@pytest.mark.parametrize(("name", "delay"), [
    ("pid-ff", 0), ("pid-ff", 1), ("adrc-ff", 0), ("adrc-ff", 1), ("adrc1-ff", 0),
    ("adrc1-ff", 1), ("dob-smc1", 0), ("mdob-smc1", 0)])  # the smc1 model here: delay 0
def test_stated_margins_match_python_control(name: str, delay: int) -> None:
    if name == "pid-ff":
        ctrl = PIDFeedforward.for_bandwidth(LINEAR, delay=delay)
        num, den = _pid_polys(ctrl.kp, ctrl.ki, ctrl.kd, ctrl.tau_d, TS)
        Lz = ct.tf(num[::-1], den[::-1], TS) * _plant(delay)
    elif name in ("adrc-ff", "adrc1-ff"):
        cls = ADRCFeedforward if name == "adrc-ff" else ADRC1Feedforward
        ctrl = cls(LINEAR, delay=delay)
        Lz = -_eso_controller(ctrl) * _plant(delay)
    else:
        ctrl = PiezoSMC1(LINEAR, mode=name)
        Lz = -_smc1_controller(ctrl) * _plant(0) * (1.0 / K)  # force -> x_cmd = u / k
    gm, pm, _, wgc = ct.margin(Lz)
    ours = loop_margins(ctrl)
    assert ours.stable
    assert ours.phase_margin_deg == pytest.approx(pm, abs=0.1)
    assert ours.crossover_rad_s == pytest.approx(wgc, rel=1e-3)
    assert ours.gain_margin == pytest.approx(gm, rel=1e-3)
    assert ours.delay_margin_samples == pytest.approx(math.radians(pm) / wgc / TS, rel=2e-3)


# the margins stated in the docstrings and docs/theory.md (PM deg, delay margin samples)
STATED = {
    ("pid-ff", 0): (62.7, 5.01), ("pid-ff", 1): (54.4, 5.37),
    ("adrc-ff", 0): (48.0, 5.66), ("adrc-ff", 1): (49.9, 5.69),
    ("smc", 0): (95.5, 6.74), ("smc", 1): (81.3, 5.74),
    ("dob-smc", 0): (87.1, 5.89), ("dob-smc", 1): (72.3, 4.89),
    ("mdob-smc", 0): (53.6, 16.41), ("mdob-smc", 1): (66.9, 14.08),
    ("adrc1-ff", 0): (34.8, 1.27), ("adrc1-ff", 1): (38.9, 2.61),
    ("smc1", 0): (59.1, 2.03), ("smc1", 1): (56.6, 2.85),
    ("dob-smc1", 0): (40.4, 1.32), ("dob-smc1", 1): (36.5, 1.76),
    ("mdob-smc1", 0): (36.6, 1.31), ("mdob-smc1", 1): (34.3, 1.80),
}


def _default(name: str, delay: int):
    if name == "pid-ff":
        return PIDFeedforward.for_bandwidth(LINEAR, delay=delay)
    if name == "adrc-ff":
        return ADRCFeedforward(LINEAR, delay=delay)
    if name == "adrc1-ff":
        return ADRC1Feedforward(LINEAR, delay=delay)
    if name.endswith("1"):
        return PiezoSMC1(LINEAR, mode=name, delay=delay)
    return PiezoSMC(LINEAR, mode=name, delay=delay)


@pytest.mark.parametrize(("name", "delay"), sorted(STATED))
def test_default_margins_are_the_stated_ones_and_robust(name: str, delay: int) -> None:
    ctrl = _default(name, delay)
    lm = loop_margins(ctrl)
    pm, dm = STATED[name, delay]
    assert lm.phase_margin_deg == pytest.approx(pm, abs=0.05)
    assert lm.delay_margin_samples == pytest.approx(dm, abs=0.005)
    # every default: PM >= 30 deg, delay margin >= 1.25 samples; stable on every +-20 %
    # corner of (m, c, k) with the delay it is told; the rule of the new (reduced-order)
    # defaults adds GM >= 1.5 and PM >= 15 deg on every corner
    assert lm.phase_margin_deg >= 30.0 and lm.delay_margin_samples >= 1.25
    new = name in ("adrc1-ff", "smc1", "dob-smc1", "mdob-smc1")
    corners = corner_margins(ctrl, 0.2)
    assert len(corners) == 8
    for _, corner in corners:
        assert corner.stable
        if new:
            assert corner.gain_margin >= 1.5 and corner.phase_margin_deg >= 15.0


def test_the_often_quoted_adrc1_tuning_fails_an_unannounced_delay() -> None:
    # the observation, from the margins: 400/800 has a delay margin below one
    # sample, so the bench's delay destabilises it unless the controller is told
    lm = loop_margins(ADRC1Feedforward(LINEAR, omega_c=400.0, omega_o=800.0), delay=1)
    assert not lm.stable
    told = loop_margins(ADRC1Feedforward(LINEAR, omega_c=400.0, omega_o=800.0, delay=1))
    assert told.stable


# ---- on the bench -------------------------------------------------------------------------
def test_reduced_order_designs_track_the_sine_with_and_without_delay(identified) -> None:
    ref = MultiSine(150e-6, [120e-6], [3.0])
    for make in (lambda d: ADRC1Feedforward(identified, delay=d),
                 lambda d: PiezoSMC1(identified, mode="mdob-smc1", delay=d)):
        for d in (0, 1):
            res = simulate(PiezoActuator(), make(d), ref, 2.0, delay=bool(d))
            rms = np.sqrt(np.mean(res.error[res.t > 0.5] ** 2))
            assert rms < (25e-9 if d else 10e-9)  # measured 5 / 18 nm (2 s run)


# ---- validation ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("cls", "kwargs", "exc", "match"),
    [
        (PiezoSMC1, {"mode": "smc"}, ParameterError, "mode must be one of"),
        (PiezoSMC1, {"eta1": -1.0}, ParameterError, "eta1"),
        (PiezoSMC1, {"L": 4000.0}, ParameterError, "L = 4000.0 is too large"),
        (PiezoSMC1, {"delay": 2}, ParameterError, "delay must be <= 1"),
        (PiezoSMC1, {"delay": 0.5}, PiezodobTypeError, "delay must be an integer"),
        (PiezoSMC1, {"guard": 3}, PiezodobTypeError, "guard must be a Guard"),
        (ADRC1Feedforward, {"omega_o": 4000.0}, ParameterError, "omega_o must be < pi / Ts"),
        (ADRC1Feedforward, {"omega_c": 0.0}, ParameterError, "omega_c"),
        (ADRC1Feedforward, {"delay": -1}, ParameterError, "delay must be >= 0"),
        (ADRCFeedforward, {"delay": 3}, ParameterError, "delay must be <= 1"),
        (PiezoSMC, {"delay": True}, PiezodobTypeError, "delay must be an integer"),
        (InverseFeedforward, {"delay": 2}, ParameterError, "delay must be <= 1"),
    ],
)
def test_bad_parameters(cls, kwargs: dict, exc: type, match: str) -> None:
    with pytest.raises(exc, match=match):
        cls(LINEAR, **kwargs)
    with pytest.raises(ParameterError, match="delay must be <= 1"):
        PIDFeedforward.for_bandwidth(LINEAR, delay=2)


def test_defaults_follow_the_delay() -> None:
    assert (ADRC1Feedforward(LINEAR).omega_c, ADRC1Feedforward(LINEAR).omega_o) == (400, 600)
    assert ADRC1Feedforward(LINEAR, delay=1).omega_c == 200.0
    assert PiezoSMC1(LINEAR).gamma == 1e8 and PiezoSMC1(LINEAR, delay=1).gamma == 5e7
    assert PiezoSMC1(LINEAR, mode="smc1").eta1 == 2e6
    assert PiezoSMC1(LINEAR, eta1=1e6).eta1 == 1e6  # given values are kept
