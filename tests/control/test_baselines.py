"""Baselines pid-ff and adrc-ff: their laws tick by tick, the tuning rules against
python-control, the observer's poles, and the closed loop on the simulated bench."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import cont2discrete

import control as ct
from piezodob._c import _control
from piezodob.control import InverseFeedforward
from piezodob.control.adrc import ADRC_STATE_HEAD, KIND_ADRC_FF, ADRCFeedforward
from piezodob.control.guard import Guard
from piezodob.control.pid import KIND_PID_FF, PID_STATE_HEAD, PIDFeedforward
from piezodob.errors import ParameterError, PiezodobTypeError
from piezodob.hysteresis import (
    BoucWenHysteresis,
    ModifiedPI,
    PrandtlIshlinskii,
    decreasing_triangle,
    fit_pi,
)
from piezodob.plants import SwitchedForce
from piezodob.plants.piezo import PiezoActuator
from piezodob.sim import Constant, MultiSine, Reference, Sensor, simulate

M, C, K = 2.0, 3000.0, 70000.0  # Table 1
TS = 1e-3
W_LIN = 3e-6  # linear "hysteresis" x = W_LIN v: H^-1 is exact and trivial
WIDE = {"v_min": -1e9, "v_max": 1e9}
#: the law tests feed synthetic samples (jumps, ramps beyond the sensor range): without
#: the measurement supervision, which has its own tests (test_guard.py)
RAW = {"guard": Guard(enabled=False)}


@pytest.fixture(scope="module")
def model():
    """The identified 10-operator PI model of the default Bouc–Wen actuator."""
    _, v = decreasing_triangle(-20.0, 120.0, 4, 2.0, 1e-3)
    return fit_pi(v, BoucWenHysteresis().apply(v), 10).model


def _linear() -> PrandtlIshlinskii:
    return PrandtlIshlinskii([0.0], [W_LIN])


def _run(ctrl, y: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Drive ``ctrl`` with measurements ``y`` and reference rows ``ref`` (N, 3)."""
    s = ctrl.initial_state()
    u = np.empty(1)
    sig = np.empty(len(ctrl.signal_names))
    us, sigs = [], []
    for k in range(y.size):
        ctrl.step(s, k, y[k : k + 1], ref[k].reshape(3, 1), np.full(3, np.nan), u, sig)
        us.append(u[0])
        sigs.append(sig.copy())
    return np.array(us), np.array(sigs), s


def _plant_zoh(Ts: float = TS) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH of m x'' + c x' + k x = k u (scipy, independent of the code under test)."""
    A = np.array([[0.0, 1.0], [-K / M, -C / M]])
    B = np.array([[0.0], [K / M]])
    Ad, Bd, *_ = cont2discrete((A, B, np.eye(2), np.zeros((2, 1))), Ts, method="zoh")
    return Ad, Bd[:, 0]


# ---- PID: the law, one tick at a time ---------------------------------------------------
def test_pid_law_by_hand() -> None:
    kp, ki, kd, tau = 2.0, 50.0, 4e-3, 2e-3
    ctrl = PIDFeedforward(_linear(), kp, ki, kd, tau, **WIDE, **RAW)
    rng = np.random.default_rng(1)
    r = 100e-6 + 20e-6 * rng.standard_normal(12)
    y = 100e-6 + 20e-6 * rng.standard_normal(12)
    u, sig, _ = _run(ctrl, y, np.column_stack([r, np.zeros((12, 2))]))
    e = r - y
    # hand recursion of the documented law
    D, I_, e_prev = 0.0, 0.0, e[0]
    for j in range(12):
        D = (tau * D + kd * (e[j] - e_prev)) / (tau + TS)
        I_ += TS * e[j]
        e_prev = e[j]
        x_cmd = r[j] + kp * e[j] + ki * I_ + D
        assert sig[j, 1] == pytest.approx(x_cmd, rel=1e-13, abs=1e-20)
        assert sig[j, 3] == pytest.approx(I_, rel=1e-13)
        assert sig[j, 4] == pytest.approx(D, rel=1e-12, abs=1e-22)
        assert u[j] == pytest.approx(x_cmd / W_LIN, rel=1e-12)
    np.testing.assert_allclose(sig[:, 0], e, rtol=0, atol=0)
    np.testing.assert_allclose(sig[:, 2], sig[:, 1], rtol=1e-12)  # unsaturated: x_app = x_cmd


def test_derivative_filter_ramp_closed_form() -> None:
    # e_k = a k Ts (y = -ramp, r = 0): backward Euler gives D_k = kd a (1 - beta^k),
    # beta = tau / (tau + Ts); tau = 0 is the plain difference (D_k = kd a for k >= 1)
    a = 2e-3  # [m/s]
    k = np.arange(40)
    for tau in (0.0, 0.5e-3, 5e-3):
        ctrl = PIDFeedforward(_linear(), 0.0, 0.0, kd=3e-3, tau_d=tau, **WIDE, **RAW)
        _, sig, _ = _run(ctrl, -a * k * TS, np.zeros((k.size, 3)))
        beta = tau / (tau + TS)
        np.testing.assert_allclose(sig[:, 4], 3e-3 * a * (1.0 - beta**k), rtol=1e-12, atol=1e-22)


def test_pid_equals_its_transfer_function() -> None:
    # C(z) = kp + ki Ts z/(z-1) + kd (z-1)/((tau+Ts) z - tau): python-control's response
    kp, ki, kd, tau = 1.5, 80.0, 2e-3, 1.5e-3
    e = np.sin(np.arange(200) * 0.07) * 1e-5
    e[0] = 0.0  # the law starts with e_{-1} = e_0; the transfer function with zeros
    ctrl = PIDFeedforward(_linear(), kp, ki, kd, tau, **WIDE, **RAW)
    _, sig, _ = _run(ctrl, -e, np.zeros((e.size, 3)))
    z = ct.tf([1.0, 0.0], [1.0], TS)
    Cz = kp + ki * TS * z / (z - 1) + kd * (z - 1) / ((tau + TS) * z - tau)
    ref = ct.forced_response(Cz, U=e).outputs
    np.testing.assert_allclose(sig[:, 1], ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())


@pytest.mark.parametrize("which", ["identified", "modified"])
def test_pid_without_gains_is_the_inverse_feedforward(model, which: str) -> None:
    if which == "modified":  # Kuhnen's asymmetric model: dead zones after the plays
        model = ModifiedPI([0.0, 5.0, 12.0], [1e-6, 0.5e-6, 0.2e-6], [0.0, 2e-4], [1.0, -0.3])
    r = 150e-6 + 120e-6 * np.sin(np.linspace(0.0, 12.0, 600))
    ref = np.column_stack([r, np.zeros((r.size, 2))])
    # (y = 0 throughout while the command moves the stage: a stuck sensor to the guard)
    u, sig, _ = _run(PIDFeedforward(model, 0.0, 0.0, **WIDE, **RAW), np.zeros(r.size), ref)
    u_ff, _, _ = _run(InverseFeedforward(model), np.zeros(r.size), ref)
    np.testing.assert_allclose(u, u_ff, rtol=0, atol=1e-9)
    np.testing.assert_allclose(sig[:, 2], r, rtol=0, atol=1e-15)  # H(H^-1(x)) = x


def test_clamping_keeps_the_hysteresis_memory_on_applied_voltages(model) -> None:
    # a command far beyond the range: the voltage is clamped, x_applied = H(v_max), and
    # the forward memory equals the model run along the voltages really applied
    r = np.concatenate([np.linspace(0.0, 900e-6, 50), np.linspace(900e-6, 100e-6, 50)])
    ref = np.column_stack([r, np.zeros((r.size, 2))])
    ctrl = PIDFeedforward(model, 0.0, 0.0, **RAW)  # y = 0 throughout: no stuck sensor
    u, sig, s = _run(ctrl, np.zeros(r.size), ref)
    assert u.max() == 120.0 and np.any(sig[:, 1] > sig[:, 2] + 1e-6)
    x_model, z = model.apply(u, return_state=True)
    np.testing.assert_allclose(sig[:, 2], x_model, rtol=0, atol=1e-15)
    n = model.n_operators
    np.testing.assert_allclose(s[PID_STATE_HEAD : PID_STATE_HEAD + n], z, rtol=0, atol=1e-15)
    # back within range, the command is met exactly again
    assert sig[-1, 2] == pytest.approx(100e-6, abs=1e-12)


def test_conditional_integration_one_tick() -> None:
    # linear model; v_max = 10 V <=> x_max = 30 um
    base = {"v_min": -10.0, "v_max": 10.0}
    y = np.array([0.0, 0.0, 0.0, 0.0])
    r = np.array([5e-6, 5e-6, 100e-6, 100e-6])  # the last two ticks saturate upwards
    ref = np.column_stack([r, np.zeros((4, 2))])
    for aw in (True, False):
        ctrl = PIDFeedforward(_linear(), kp=0.1, ki=10.0, anti_windup=aw, **base, **RAW)
        u, sig, _ = _run(ctrl, y, ref)
        np.testing.assert_allclose(u, [r[0] * 1.1 / W_LIN + 10.0 * TS * 5e-6 / W_LIN,
                                       u[1], 10.0, 10.0])
        assert sig[2, 2] == pytest.approx(10.0 * W_LIN, rel=1e-12)  # x_applied = H(v_max)
        expected = 2 * TS * 5e-6 if aw else 2 * TS * 5e-6 + 2 * TS * 100e-6
        assert sig[3, 3] == pytest.approx(expected, rel=1e-12)
    # saturated high but the error negative: the integral runs (it unwinds)
    ctrl = PIDFeedforward(_linear(), kp=0.0, ki=100.0, **base, **RAW)
    y2 = np.array([0.0, 0.0, 70e-6])
    r2 = np.full(3, 60e-6)  # beyond the 30 um the range allows
    _, sig2, _ = _run(ctrl, y2, np.column_stack([r2, np.zeros((3, 2))]))
    assert sig2[1, 3] == 0.0  # frozen while e > 0
    assert sig2[2, 1] > 10.0 * W_LIN  # still asks beyond the limit, with e < 0
    assert sig2[2, 3] == pytest.approx(-10e-6 * TS, rel=1e-12)


# ---- PID: the tuning rule against python-control ----------------------------------------
def _pid_loop(ctrl: PIDFeedforward):
    Gd = ct.c2d(ct.tf([K], [M, C, K]), ctrl.Ts, "zoh")
    z = ct.tf([1.0, 0.0], [1.0], ctrl.Ts)
    Cd = ctrl.kp + ctrl.ki * ctrl.Ts * z / (z - 1)
    if ctrl.kd > 0:
        Cd = Cd + ctrl.kd * (z - 1) / ((ctrl.tau_d + ctrl.Ts) * z - ctrl.tau_d)
    return Gd, Cd


@pytest.mark.parametrize(("omega_c", "kd"), [(150.0, 0.0), (60.0, 0.0), (300.0, 0.0),
                                             (150.0, 1e-3)])
def test_for_bandwidth_places_a_double_pole(omega_c: float, kd: float) -> None:
    ctrl = PIDFeedforward.for_bandwidth(_linear(), omega_c, TS, kd=kd)
    Gd, Cd = _pid_loop(ctrl)
    poles = ct.poles(ct.feedback(Gd * Cd, 1))
    q = math.exp(-omega_c * TS)
    near = poles[np.argsort(np.abs(poles - q))[:2]]
    # a double root is found only to about sqrt(eps) times the conditioning
    np.testing.assert_allclose(near, q, rtol=0, atol=1e-5)
    # exactly: the characteristic polynomial and its derivative vanish at q
    den = np.asarray(ct.feedback(Gd * Cd, 1).den[0][0], dtype=float)
    scale = np.abs(den).sum()
    assert abs(np.polyval(den, q)) < 1e-12 * scale
    assert abs(np.polyval(np.polyder(den), q)) < 1e-10 * scale
    others = poles[np.argsort(np.abs(poles - q))[2:]]
    assert np.all(np.abs(others) < q)  # all other poles faster than omega_c
    # the class's own pole report agrees with python-control
    np.testing.assert_allclose(np.sort(np.abs(ctrl.closed_loop_poles())),
                               np.sort(np.abs(poles)), atol=1e-6)


def test_for_bandwidth_default_is_the_sliding_surface_pole_and_pi() -> None:
    ctrl = PIDFeedforward.for_bandwidth(_linear())
    assert ctrl.kd == 0.0 and ctrl.Ts == TS
    s_poles = np.log(ctrl.closed_loop_poles().astype(complex)) / TS
    np.testing.assert_allclose(np.sort(s_poles.real)[-2:], -150.0, atol=0.01)
    # loop-shape figures of the same design, for the docs: crossover and margins
    Gd, Cd = _pid_loop(ctrl)
    gm, pm, _, wc = ct.margin(Gd * Cd)
    assert 200.0 < wc < 240.0  # crossover 218 rad/s (the PI zero lifts it above 150)
    assert pm > 55.0 and gm > 5.0  # 62.7 deg, gain margin 10
    # the continuous-time rule it approximates: m s^3 + (c) s^2 + k(1+kp) s + k ki
    # with roots (s + 150)^2 (s + p3): the discrete gains lie within 25 % of it
    p3 = C / M - 2 * 150.0
    kp_c = M * (150.0**2 + 2 * 150.0 * p3) / K - 1.0
    ki_c = M * 150.0**2 * p3 / K
    assert ctrl.kp == pytest.approx(kp_c, rel=0.25) and ctrl.ki == pytest.approx(ki_c, rel=0.25)


def test_for_bandwidth_rejects_infeasible_targets() -> None:
    with pytest.raises(ParameterError, match=r"omega_c = 5\.0.*negative"):
        PIDFeedforward.for_bandwidth(_linear(), 5.0)
    with pytest.raises(ParameterError, match=r"omega_c = 450\.0.*slower"):
        PIDFeedforward.for_bandwidth(_linear(), 450.0)
    with pytest.raises(ParameterError, match="Nyquist"):
        PIDFeedforward.for_bandwidth(_linear(), 4000.0)


# ---- ADRC: observer and law design -----------------------------------------------------
def test_eso_is_the_exact_zoh_model() -> None:
    ctrl = ADRCFeedforward(_linear())
    Phi, Gamma, _ = ctrl.eso
    A = np.array([[0.0, 1.0, 0.0], [-K / M, -C / M, 1.0], [0.0, 0.0, 0.0]])
    B = np.array([[0.0], [K / M], [0.0]])
    Ad, Bd, *_ = cont2discrete((A, B, np.eye(3), np.zeros((3, 1))), TS, method="zoh")
    np.testing.assert_allclose(Phi, Ad, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(Gamma, Bd[:, 0], rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("omega_o", [450.0, 600.0, 750.0, 2000.0])
def test_eso_error_poles_are_the_design(omega_o: float) -> None:
    ctrl = ADRCFeedforward(_linear(), omega_o=omega_o)
    Phi, _, L = ctrl.eso
    Merr = (np.eye(3) - np.outer(L, [1.0, 0.0, 0.0])) @ Phi
    q = math.exp(-omega_o * TS)
    # characteristic polynomial (z - q)^3, coefficient by coefficient
    np.testing.assert_allclose(np.poly(Merr), np.poly([q, q, q]), rtol=0, atol=1e-9)
    # a triple eigenvalue is only determined to about eps^(1/3)
    np.testing.assert_allclose(np.linalg.eigvals(Merr), q, rtol=0, atol=1e-4)


def test_eso_converges_to_a_constant_disturbance() -> None:
    # exact discrete plant x'' = -(c/m) x' - (k/m) x + (k/m) u + f0 (f0 constant), driven
    # by the controller's own voltages; the estimation error follows M^k eps_0 exactly
    f0 = 3.0  # [m/s^2], i.e. d = -m f0 = -6 N
    ctrl = ADRCFeedforward(_linear(), **WIDE)
    Phi, _, L = ctrl.eso
    Ad, Bd = _plant_zoh()
    bf = Bd * M / K  # f enters like (m/k) u
    Merr = (np.eye(3) - np.outer(L, [1.0, 0.0, 0.0])) @ Phi
    s = ctrl.initial_state()
    x = np.zeros(2)
    u = np.empty(1)
    sig = np.empty(len(ctrl.signal_names))
    ref = np.array([[50e-6], [0.0], [0.0]])
    errs = []
    n = 200
    for k in range(n):
        ctrl.step(s, k, x[:1].copy(), ref, np.full(3, np.nan), u, sig)
        est = dict(zip(ctrl.signal_names, sig, strict=True))
        errs.append(np.array([x[0], x[1], f0]) - [est["x_hat"], est["v_hat"], est["f_hat"]])
        x = Ad @ x + Bd * (W_LIN * u[0]) + bf * f0
    errs = np.array(errs)
    pred = np.array([np.linalg.matrix_power(Merr, k) @ errs[0] for k in range(n)])
    scale = np.abs(pred).max(axis=0)
    np.testing.assert_allclose(errs, pred, rtol=0, atol=1e-9 * scale.max())
    assert errs[0, 2] == f0  # f_hat starts at 0
    assert np.all(np.abs(errs[60:, 2]) < 1e-9 * f0)  # 0.55^60 * 60^2 ~ 1e-12
    # and the law removes it: the position settles at the set point (double pole at
    # 150 rad/s: (1 + 30) e^-30 ~ 3e-12 of the 50 um step after 0.2 s)
    assert x[0] == pytest.approx(50e-6, rel=1e-9)


def _adrc_closed_loop(ctrl: ADRCFeedforward) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Linear closed loop ``X+ = A X + B d_x + B_r r``, state ``[x, x', z_hat_{k-1} (3),
    u_{k-1}]``; ``d_x`` the input disturbance [m] (``k x_app - F = k (x_app + d_x)``),
    ``r`` a constant set point (derivatives 0)."""
    Phi, Gamma, L = ctrl.eso
    Ad, Bd = _plant_zoh(ctrl.Ts)
    Kx, Kv = ctrl.gains
    Kf = np.array([Kx, Kv, M / K])
    H = np.array([1.0, 0.0, 0.0])
    IL = np.eye(3) - np.outer(L, H)
    # z_k = IL Phi z_{k-1} + IL Gamma u_{k-1} + L x_k ;  u_k = -Kf z_k
    Zz = np.zeros((3, 6))
    Zz[:, 2:5] = IL @ Phi
    Zz[:, 5] = IL @ Gamma
    Zz[:, 0] += L
    Uz = -Kf @ Zz
    A = np.zeros((6, 6))
    A[0:2, 0:2] = Ad
    A[0:2, :] += np.outer(Bd, Uz)
    A[2:5, :] = Zz
    A[5, :] = Uz
    B = np.zeros(6)
    B[0:2] = Bd
    Br = np.zeros(6)
    Br[0:2] = (1.0 + Kx) * Bd  # u_k = -Kf z_k + (1 + K_x) r
    Br[5] = 1.0 + Kx
    return A, B, Br


def test_adrc_closed_loop_poles_separate() -> None:
    ctrl = ADRCFeedforward(_linear())
    A, _, _ = _adrc_closed_loop(ctrl)
    ev = np.linalg.eigvals(A)
    qc, qo = math.exp(-ctrl.omega_c * TS), math.exp(-ctrl.omega_o * TS)
    assert (ctrl.omega_c, ctrl.omega_o) == (150.0, 750.0)  # the defaults
    # law: double at exp(-omega_c Ts); observer: triple at exp(-omega_o Ts); one at 0
    np.testing.assert_allclose(np.sort(np.abs(ev))[::-1][:2], qc, atol=1e-6)
    np.testing.assert_allclose(np.sort(np.abs(ev))[::-1][2:5], qo, atol=1e-4)
    assert np.sort(np.abs(ev))[0] < 1e-6
    np.testing.assert_allclose(np.sort(np.abs(ctrl.closed_loop_poles())),
                               np.sort(np.abs(ev))[1:], atol=1e-4)


def _adrc_loop_at_plant_input(ctrl: ADRCFeedforward):
    """Loop transfer broken at the plant input: ``-C(z) G(z)``, ``C`` from ``y`` to ``u``."""
    Phi, Gamma, L = ctrl.eso
    Kx, Kv = ctrl.gains
    Kf = np.array([Kx, Kv, M / K])
    IL = np.eye(3) - np.outer(L, [1.0, 0.0, 0.0])
    # controller state [z_{k-1}, u_{k-1}]: z_k = IL Phi z + IL Gamma u + L y, u_k = -Kf z_k
    A = np.zeros((4, 4))
    A[:3, :3], A[:3, 3] = IL @ Phi, IL @ Gamma
    A[3, :] = -Kf @ A[:3, :]
    B = np.zeros((4, 1))
    B[:3, 0] = L
    B[3, 0] = -Kf @ L
    Cz = ct.ss(A, B, A[3:4, :], B[3:4, :], TS)
    Gd = ct.c2d(ct.tf([K], [M, C, K]), TS, "zoh")
    return -Cz * Gd


@pytest.mark.filterwarnings("ignore:stability_margins:UserWarning")
def test_adrc_default_observer_leaves_classical_margins() -> None:
    # why omega_o = 5 omega_c: the law softens the actuator to omega_c, so the loop leans
    # on the observer; at 3x the separation-principle design is stable but fragile
    gm, pm, *_ = ct.margin(_adrc_loop_at_plant_input(ADRCFeedforward(_linear())))
    assert gm > 2.0 and pm > 45.0  # 2.9 (9.3 dB) and 48 deg
    gm3, *_ = ct.margin(_adrc_loop_at_plant_input(ADRCFeedforward(_linear(), omega_o=450.0)))
    assert gm3 < 1.5  # 1.2 (1.7 dB)


def test_adrc_law_tends_to_gaos_continuous_law() -> None:
    # as Ts -> 0: K_x -> m wc^2 / k - 1, K_v -> (2 m wc - c) / k  (error O(Ts))
    kx_c, kv_c = M * 150.0**2 / K - 1.0, (2 * M * 150.0 - C) / K
    ctrl = ADRCFeedforward(_linear(), Ts=1e-6)
    assert ctrl.gains[0] == pytest.approx(kx_c, rel=2e-3)
    assert ctrl.gains[1] == pytest.approx(kv_c, rel=2e-3)


def test_adrc_law_by_hand() -> None:
    # random samples (10 um scale) would be spikes to the guard: the law alone here
    ctrl = ADRCFeedforward(_linear(), guard=Guard(enabled=False), **WIDE)
    Phi, Gamma, L = ctrl.eso
    Kx, Kv = ctrl.gains
    rng = np.random.default_rng(3)
    n = 6
    y = 1e-5 * rng.standard_normal(n)
    R = np.column_stack([1e-5 * rng.standard_normal(n), 1e-3 * rng.standard_normal(n),
                         rng.standard_normal(n)])
    u, sig, _ = _run(ctrl, y, R)
    z = np.array([y[0], 0.0, 0.0])
    u_prev = y[0]
    for j in range(n):
        if j:
            zb = Phi @ z + Gamma * u_prev
            z = zb + L * (y[j] - zb[0])
        x_cmd = (R[j, 0] + C / K * R[j, 1] + M / K * R[j, 2] + Kx * (R[j, 0] - z[0])
                 + Kv * (R[j, 1] - z[1]) - M / K * z[2])
        est = dict(zip(ctrl.signal_names, sig[j], strict=True))
        np.testing.assert_allclose([est["x_hat"], est["v_hat"], est["f_hat"]], z, rtol=1e-10,
                                   atol=1e-18)
        assert est["x_cmd"] == pytest.approx(x_cmd, rel=1e-10)
        assert u[j] == pytest.approx(x_cmd / W_LIN, rel=1e-10)
        assert est["d_hat"] == pytest.approx(-M * z[2], rel=1e-12, abs=1e-18)
        u_prev = est["x_applied"]


# ---- closed loop on the simulated bench -------------------------------------------------
SINE = MultiSine(150e-6, [120e-6], [3.0])


def _rms(res, t0: float = 0.1) -> float:
    sl = res.t >= t0
    return float(np.sqrt(np.mean((res.reference[sl] - res.x[sl]) ** 2)))


def _sensitivity(ctrl, w: float) -> float:
    """|S(e^{j w Ts})|: input-disturbance-to-position of the loop over the plant's."""
    zz = np.exp(1j * w * TS)
    Ad, Bd = _plant_zoh()
    G = (np.array([1.0, 0.0]) @ np.linalg.solve(zz * np.eye(2) - Ad, Bd))
    if isinstance(ctrl, PIDFeedforward):
        Gd, Cd = _pid_loop(ctrl)
        return float(abs(1.0 / (1.0 + Gd(zz) * Cd(zz))))
    A, B, _ = _adrc_closed_loop(ctrl)
    Gcl = np.linalg.solve(zz * np.eye(6) - A, B)[0]
    return float(abs(Gcl / G))


@pytest.fixture(scope="module")
def tracking(model):
    ctrls = {"ff": InverseFeedforward(model), "pid": PIDFeedforward.for_bandwidth(model),
             "adrc": ADRCFeedforward(model)}
    return ctrls, {n: simulate(PiezoActuator(), c, SINE, 2.2, engine="python")
                   for n, c in ctrls.items()}


def test_tracking_beats_feedforward_alone(tracking) -> None:
    ctrls, res = tracking
    rms_ff = _rms(res["ff"])
    assert rms_ff > 5e-6  # the inverse alone leaves creep and model error (13 um)
    for name in ("pid", "adrc"):
        # the feedforward's residual is periodic at 3 rad/s with harmonics; its
        # feedback attenuation is at least |S| at the 5th harmonic (S grows with w)
        bound = _sensitivity(ctrls[name], 15.0) * rms_ff
        assert _rms(res[name]) < bound, name
        assert _rms(res[name]) < 0.05 * rms_ff, name
    assert _rms(res["pid"]) < 0.2e-6 and _rms(res["adrc"]) < 0.5e-6  # 0.058 / 0.155 um


def test_disturbance_step_matches_the_linear_prediction(model) -> None:
    F, t_on = 2.0, 0.2
    force = SwitchedForce(F, t_on, 0.45)
    n_on = round(t_on / TS)
    for ctrl in (PIDFeedforward.for_bandwidth(model), ADRCFeedforward(model)):
        res = simulate(PiezoActuator(), ctrl, Constant([200e-6]), 0.45, force=force,
                       engine="python")
        e = res.reference - res.x
        dev = e[n_on : n_on + 150] - e[n_on - 1]
        # linear discrete prediction of the error after a step d_x = -F/k at the input
        # (exact for the sampled linear plant: the force steps at a tick)
        if isinstance(ctrl, PIDFeedforward):
            Gd, Cd = _pid_loop(ctrl)
            pred = ct.forced_response(Gd / (1 + Gd * Cd), U=np.full(150, F / K)).outputs
        else:
            A, B, _ = _adrc_closed_loop(ctrl)
            X = np.zeros(6)
            pred = []
            for _ in range(150):
                pred.append(-X[0])
                X = A @ X + B * (-F / K)
            pred = np.array(pred)
        peak, peak_pred = dev.max(), pred.max()
        # the bench adds hysteresis-model and creep error on the 29 um excursion
        assert peak == pytest.approx(peak_pred, rel=0.1, abs=0.2e-6), type(ctrl).__name__
        assert peak < 0.3 * F / K  # far below the 28.6 um the feedforward alone keeps
        late = np.abs(e[n_on + 100 : n_on + 200]).max()
        assert late < 0.1e-6  # rejected: integral action / f_hat
    # the feedforward alone (same voltages with and without the force) keeps the full
    # static deflection F/k (the slow pole 23.8 rad/s has decayed to 0.3 % at 0.25 s)
    ff = [simulate(PiezoActuator(), InverseFeedforward(model), Constant([200e-6]), 0.45,
                   force=f) for f in (force, None)]
    assert ff[1].x[-1] - ff[0].x[-1] == pytest.approx(F / K, rel=0.01)


def test_adrc_d_hat_estimates_the_lumped_disturbance(model) -> None:
    ctrl = ADRCFeedforward(model)
    res = simulate(PiezoActuator(), ctrl, Constant([200e-6]), 0.4,
                   force=SwitchedForce(2.0, 0.2), engine="python")
    d = res.lumped_disturbance(K * res.signals["x_applied"])
    diff = res.signals["d_hat"][300:] - d[300:]
    # noise floor: measurement noise (1 nm RMS, plus the 5.3 nm ADC step / sqrt 12) through
    # the observer's y -> d_hat = -m f_hat impulse response (error matrix, gain L)
    Phi, _, L = ctrl.eso
    Merr = (np.eye(3) - np.outer(L, [1.0, 0.0, 0.0])) @ Phi
    h = [(np.linalg.matrix_power(Merr, j) @ L)[2] for j in range(300)]
    sen = Sensor()  # the loop's default
    sigma_y = math.hypot(sen.noise_rms, sen.lsb / math.sqrt(12.0))
    sigma_d = M * np.linalg.norm(h) * sigma_y  # about 1.2 mN
    assert diff.std() < 1.5 * sigma_d
    assert abs(diff.mean()) < 1e-3 * 2.0  # unbiased to 0.1 % of the 2 N force


def _linear_overshoot(params: dict, cls) -> float:
    """Relative overshoot of the linear sampled loop's set-point step response."""
    if cls is PIDFeedforward:
        Gd, Cd = _pid_loop(PIDFeedforward.for_bandwidth(_linear()))
        y = ct.step_response(Gd * (1 + Cd) / (1 + Gd * Cd), T=np.arange(0.0, 0.3, TS)).outputs
    else:
        A, _, Br = _adrc_closed_loop(ADRCFeedforward(_linear()))
        X, y = np.zeros(6), []
        for _ in range(300):
            X = A @ X + Br
            y.append(X[0])
    return float(np.max(y) - 1.0)


class _Steps(Reference):
    """200 um, an unreachable 500 um on [0.1, 0.6) s, then 200 um again."""

    def evaluate(self, t: np.ndarray) -> np.ndarray:
        out = np.zeros((np.size(t), 3, 1))
        out[:, 0, 0] = np.where((t >= 0.1) & (t < 0.6), 500e-6, 200e-6)
        return out


@pytest.mark.parametrize("cls", [PIDFeedforward, ADRCFeedforward])
def test_anti_windup_recovers_from_a_long_saturation(model, cls) -> None:
    def make(aw: bool):
        if cls is PIDFeedforward:
            return PIDFeedforward.for_bandwidth(model, anti_windup=aw)
        return ADRCFeedforward(model, anti_windup=aw)

    on, off = (simulate(PiezoActuator(), make(aw), _Steps(), 1.0, engine="python")
               for aw in (True, False))
    sat = (on.t >= 0.15) & (on.t < 0.6)
    assert np.all(on.v[sat] == 120.0) and np.all(off.v[sat] == 120.0)
    step = on.x[599] - 200e-6  # about 190 um down from the saturated position
    after = on.t >= 0.6
    e_on = np.abs(on.reference - on.x)
    # no overshoot beyond the unsaturated linear loop's own step response
    assert 200e-6 - on.x[after].min() < max(_linear_overshoot(on.params, cls), 0.02) * step
    # back within 1 um in 0.1 s (double pole at 150 rad/s: (1 + w t) e^{-w t} = 1/190 at
    # w t = 7.5, i.e. 50 ms)
    assert e_on[(on.t >= 0.7)].max() < 1e-6
    # without anti-windup the wound-up integral / observer holds the voltage at the limit
    assert np.all(off.v[(off.t >= 0.6) & (off.t < 0.75)] == 120.0)
    assert np.abs(off.reference - off.x)[(off.t >= 0.7) & (off.t < 0.75)].min() > 100e-6


# ---- interface and bad parameters -------------------------------------------------------
def test_interface(model) -> None:
    pid = PIDFeedforward.for_bandwidth(model)
    adrc = ADRCFeedforward(model)
    assert pid.kind == KIND_PID_FF == 4 and adrc.kind == KIND_ADRC_FF == 5
    assert {"error", "x_cmd"} <= set(pid.signal_names)
    assert {"error", "x_cmd", "f_hat"} <= set(adrc.signal_names)
    n = model.n_operators
    assert pid.initial_state().size == PID_STATE_HEAD + 2 * n
    assert adrc.initial_state().size == ADRC_STATE_HEAD + 2 * n
    p = pid.params()
    p[0] = -1.0  # a copy: the controller's own parameters are untouched
    assert pid.params()[0] == pid.kp
    assert not pid.uses_oracle and not adrc.uses_oracle


def test_kernels_run_compiled_with_params_as_the_python_step(model) -> None:
    # the compiled loops call the C step through _control.step(kind, params(), ...):
    # the same numbers as step()
    rng = np.random.default_rng(7)
    y = 150e-6 + 1e-6 * rng.standard_normal(300)
    ref = np.column_stack([150e-6 + 120e-6 * np.sin(3.0 * TS * np.arange(300)),
                           360e-6 * np.cos(3.0 * TS * np.arange(300)), np.zeros(300)])
    for ctrl in (PIDFeedforward.for_bandwidth(model), ADRCFeedforward(model)):
        u_py, sig_py, s_py = _run(ctrl, y, ref)
        p, s = ctrl.params(), ctrl.initial_state()
        u, sig = np.empty(1), np.empty(len(ctrl.signal_names))
        nan = np.full(3, np.nan)
        for k in range(y.size):
            _control.step(ctrl.kind, p, s, k, y[k : k + 1],
                            np.ascontiguousarray(ref[k].reshape(3, 1)), nan, u, sig)
            assert u[0] == u_py[k]
        np.testing.assert_array_equal(sig, sig_py[-1])
        np.testing.assert_array_equal(s, s_py)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"kp": -1.0}, "kp must be >= 0"), ({"ki": math.nan}, "ki must be finite"),
     ({"kd": -1e-3}, "kd must be >= 0"), ({"tau_d": -1.0}, "tau_d must be >= 0"),
     ({"Ts": 0.0}, "Ts must be > 0"), ({"v_min": 5.0, "v_max": 5.0}, "v_min must be < v_max")],
)
def test_bad_pid_parameters(kwargs: dict, match: str) -> None:
    args = {"kp": 1.0, "ki": 1.0, **kwargs}
    with pytest.raises(ParameterError, match=match):
        PIDFeedforward(_linear(), **args)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"omega_c": 0.0}, "omega_c must be > 0"), ({"omega_o": -600.0}, "omega_o must be > 0"),
     ({"omega_o": 4000.0}, r"omega_o must be < pi / Ts"), ({"m": 0.0}, "m must be > 0"),
     ({"Ts": -1e-3}, "Ts must be > 0"), ({"v_max": -30.0}, "v_min must be < v_max")],
)
def test_bad_adrc_parameters(kwargs: dict, match: str) -> None:
    with pytest.raises(ParameterError, match=match):
        ADRCFeedforward(_linear(), **kwargs)


def test_bad_models_and_flags() -> None:
    with pytest.raises(PiezodobTypeError, match="PI hysteresis model"):
        PIDFeedforward("model", 1.0, 1.0)
    with pytest.raises(PiezodobTypeError, match="PI hysteresis model"):
        ADRCFeedforward(None)
    with pytest.raises(ParameterError, match=r"weights\[0\]"):
        ADRCFeedforward(PrandtlIshlinskii([0.0, 1.0], [0.0, 1.0]))
    with pytest.raises(PiezodobTypeError, match="anti_windup must be True or False"):
        PIDFeedforward(_linear(), 1.0, 1.0, anti_windup=1)
