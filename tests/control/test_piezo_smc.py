"""The paper's piezo controllers (smc, dob-smc, mdob-smc): laws, signs, stability."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from piezodob.control.guard import Guard
from piezodob.control.piezo_smc import SMC_STATE, PiezoSMC
from piezodob.control.velocity import FilteredDifference, LevantDifferentiator, ModelObserver
from piezodob.errors import ParameterError
from piezodob.hysteresis import (
    BoucWenHysteresis,
    PrandtlIshlinskii,
    decreasing_triangle,
    fit_pi,
)
from piezodob.plants import SwitchedForce
from piezodob.plants.piezo import PiezoActuator
from piezodob.sim import Constant, MultiSine, Sensor, simulate

M, C, K, TS = 2.0, 3000.0, 70000.0, 1e-3
LINEAR = PrandtlIshlinskii([0.0], [3.0e-6])  # x = 3 um/V, exactly invertible
S_Z = SMC_STATE.index("z")  # the observer state z in the state vector


@pytest.fixture(scope="module")
def identified():
    _, v = decreasing_triangle(-20.0, 120.0, 6, 2.0, 1e-3)
    return fit_pi(v, BoucWenHysteresis().apply(v), 10).model


def _tick(ctrl: PiezoSMC, s: np.ndarray, k: int, y: float, r=(0.0, 0.0, 0.0)):
    u = np.empty(1)
    sig = np.empty(len(ctrl.signal_names))
    ctrl.step(s, k, np.array([y]), np.array(r, dtype=float).reshape(3, 1),
              np.full(3, np.nan), u, sig)
    return u[0], dict(zip(ctrl.signal_names, sig, strict=True))


def test_law_and_observer_update_order() -> None:
    """Pins the discrete update (module docstring of piezo_smc): d_hat_k = z_k + p_k is
    used in u_k, then z_{k+1} = z_k + Ts (L (u_eff_k - c v_k - k y_k - d_hat_k) - gamma S_k)."""
    lam, eta1, L, gamma = 150.0, 1100.0, 20.0, 7.0
    ctrl = PiezoSMC(LINEAR, mode="mdob-smc", L=L, gamma=gamma,
                    velocity=FilteredDifference(50.0), guard=Guard(enabled=False))
    a = np.exp(-2 * np.pi * 50.0 * TS)
    s = ctrl.initial_state()
    ys = [1e-6, 1.3e-6, 1.1e-6, 0.9e-6]
    refs = [(0.5e-6, 1e-4, 2e-3), (0.6e-6, 1e-4, 2e-3), (0.7e-6, 0.0, 0.0), (0.7e-6, 0, 0)]
    v_prev, y_prev, z = 0.0, None, None
    for k, (y, r) in enumerate(zip(ys, refs, strict=True)):
        z_k = s[S_Z]
        volts, sig = _tick(ctrl, s, k, y, r)
        v = 0.0 if y_prev is None else a * v_prev + (1 - a) * (y - y_prev) / TS
        S = (v - r[1]) + lam * (y - r[0])
        p = -L * M * v
        z = -p if k == 0 else z_k  # switched on at k = 0: d_hat_0 = 0
        dhat = z + p
        u = C * v + K * y + M * (r[2] - lam * (v - r[1])) + dhat - eta1 * S
        assert sig["v_hat"] == pytest.approx(v, rel=1e-12, abs=1e-18)
        assert sig["S"] == pytest.approx(S, rel=1e-12, abs=1e-18)
        assert sig["d_hat"] == pytest.approx(dhat, rel=1e-9, abs=1e-15)
        assert volts == pytest.approx(u / K / 3.0e-6, rel=1e-9)
        assert sig["u_force"] == pytest.approx(u, rel=1e-9)  # not clamped
        z_next = z + TS * (L * (u - C * v - K * y - dhat) - gamma * S)
        assert s[S_Z] == pytest.approx(z_next, rel=1e-9, abs=1e-15)
        v_prev, y_prev = v, y


def test_acceleration_free_equals_measured_acceleration_form() -> None:
    """d_hat = z + p reproduces the observer d_hat' = L (u - m a - c v - k x - d_hat) - gamma S
    when the acceleration is the one consistent with the Euler step, a_k = (v_k+1 - v_k)/Ts."""
    ctrl = PiezoSMC(LINEAR, mode="mdob-smc", gamma=5.0, velocity=FilteredDifference(50.0),
                    guard=Guard(enabled=False))
    s = ctrl.initial_state()
    rng = np.random.default_rng(0)
    ys = 1e-6 * np.cumsum(rng.normal(size=40))
    out = [_tick(ctrl, s, k, y) for k, y in enumerate(ys)]
    v = np.array([o[1]["v_hat"] for o in out])
    S = np.array([o[1]["S"] for o in out])
    u = np.array([o[1]["u_force"] for o in out])
    dh = np.array([o[1]["d_hat"] for o in out])
    a = np.diff(v) / TS
    ref = dh[:-1] + TS * (20.0 * (u[:-1] - M * a - C * v[:-1] - K * ys[:-1] - dh[:-1])
                          - 5.0 * S[:-1])
    np.testing.assert_allclose(dh[1:], ref, rtol=0, atol=1e-9 * np.max(np.abs(dh)))


def _linear_closed_loop_matrix(ctrl: PiezoSMC) -> np.ndarray:
    """Jacobian of one tick of (exactly discretized plant + the controller kernel)."""
    A = np.array([[0.0, 1.0], [-K / M, -C / M]])
    big = np.zeros((3, 3))
    big[:2, :2] = A
    big[1, 2] = 1.0 / M
    e = expm(big * TS)
    Ad, Bd = e[:2, :2], e[:2, 2]
    s0 = ctrl.initial_state()
    _tick(ctrl, s0, 0, 0.0)  # initialise (estimator primed, observer on)
    n_c = s0.size

    def step(xvec: np.ndarray) -> np.ndarray:
        x = xvec[:2]
        s = xvec[2:].copy()
        _, sig = _tick(ctrl, s, 5, x[0])
        force = sig["u_force"]
        return np.concatenate([Ad @ x + Bd * force, s])

    x0 = np.concatenate([[0.0, 0.0], s0])
    f0 = step(x0)
    J = np.zeros((2 + n_c, 2 + n_c))
    # the guard's tick counters (post-fault recovery, non-finite commands) and its flags
    # (a valid sample seen; a stuck run latched) are discrete: a 1e-9 of them is no state
    # the loop can reach (their columns stay 0)
    from piezodob.control.piezo_smc import SMC_STATE

    discrete = {2 + SMC_STATE.index(f"guard.{f}") for f in ("recover", "cmd_bad", "have",
                                                               "stuck")}
    for i in range(2 + n_c):
        if i in discrete:
            continue
        dx = np.zeros(2 + n_c)
        dx[i] = 1e-9
        J[:, i] = (step(x0 + dx) - f0) / 1e-9
    # drop the constant flags / memory entries that do not evolve
    return J


@pytest.mark.parametrize("mode", ["smc", "dob-smc", "mdob-smc"])
def test_table1_defaults_are_stable_at_1khz(mode: str) -> None:
    # Linearised loop with position-only measurement: every eigenvalue of the one-tick
    # map inside the unit circle (unit eigenvalues belong to inert entries: flags and
    # the hysteresis memory of this linear model).
    J = _linear_closed_loop_matrix(PiezoSMC(LINEAR, mode=mode, eta2=0.0))
    lam = np.linalg.eigvals(J)
    moving = lam[np.abs(lam - 1.0) > 1e-6]
    assert np.max(np.abs(moving)) < 1.0


def test_positive_external_force_is_estimated_positive_and_rejected(identified) -> None:
    ctrl = PiezoSMC(identified, mode="mdob-smc")
    res = simulate(PiezoActuator(), ctrl, Constant([150e-6]), 3.0,
                   force=SwitchedForce(3.0, 1.0, rise_time=0.05))
    d_true = res.lumped_disturbance()
    dh = res.signals["d_hat"]
    before, after = (res.t > 0.8) & (res.t < 1.0), res.t > 2.5
    # d is subtracted in m x'' + c x' + k x = u - d: a +3 N force raises the true lumped d
    # (by 3 N less the PI model's mismatch at the new operating point) and d_hat with it
    rise_true = np.mean(d_true[after]) - np.mean(d_true[before])
    rise_hat = np.mean(dh[after]) - np.mean(dh[before])
    assert 2.0 < rise_true < 3.5
    assert rise_hat == pytest.approx(rise_true, abs=0.05)
    # Theorem 3: d_hat converges to the lumped d (slowly varying: creep only)
    d_tilde = np.max(np.abs(dh[after] - d_true[after]))
    assert d_tilde < 0.05
    # rejected: on the surface e = S / lambda and m S' = -eta1 S - d_tilde, so the static
    # error is at most d_tilde / (eta1 lambda), plus the sensor (3 quantization steps)
    bound = d_tilde / (1100.0 * 150.0) + 3 * Sensor().lsb
    assert np.sqrt(np.mean(res.error[after] ** 2)) < bound


def test_observer_switch_on_is_bumpless(identified) -> None:
    ctrl = PiezoSMC(identified, mode="mdob-smc", observer_on=1.5)
    res = simulate(PiezoActuator(), ctrl, Constant([150e-6]), 2.0,
                   force=SwitchedForce(3.0, 0.5, rise_time=0.05))
    k_on = 1500
    dh, uf = res.signals["d_hat"], res.signals["u_force"]
    assert np.all(dh[:k_on] == 0.0) and dh[k_on] == 0.0
    jump = abs(uf[k_on] - uf[k_on - 1])
    typical = np.max(np.abs(np.diff(uf[k_on - 200 : k_on])))
    assert jump <= 2 * typical + 1e-3
    assert np.mean(dh[-100:]) == pytest.approx(3.0, abs=0.5)


def test_saturation_does_not_wind_up_the_observer(identified) -> None:
    # A 25 N force needs more than the amplifier can give: the voltage clamps at 120 V
    # for a second (the actuator is pushed to ~25 um, still inside the sensor's range).
    # With anti-windup the observer integrates the force really commanded; without
    # it, the unreachable one, and its estimate runs away.
    force = SwitchedForce(25.0, 0.5, 1.5, rise_time=0.01)
    runs = {}
    for aw in (True, False):
        ctrl = PiezoSMC(identified, mode="mdob-smc", anti_windup=aw)
        runs[aw] = simulate(PiezoActuator(), ctrl, Constant([300e-6]), 3.0, force=force)
    res = runs[True]
    during = (res.t > 0.7) & (res.t < 1.5)
    assert np.all(res.v[during] == 120.0)
    d_max = np.max(np.abs(res.lumped_disturbance()))
    assert np.max(np.abs(res.signals["d_hat"])) <= d_max  # never beyond the true range
    assert np.max(np.abs(runs[False].signals["d_hat"])) > 3 * d_max  # the windup it avoids

    def settle(r) -> float:
        late = np.abs(r.error) >= 1e-6
        return r.t[np.flatnonzero(late)[-1]] - 1.5 if late[-1] == 0 else np.inf

    assert settle(runs[True]) < 0.4
    assert settle(runs[False]) > 2 * settle(runs[True])


def test_observer_beats_plain_smc_under_force(identified) -> None:
    ref = MultiSine(150e-6, [120e-6], [3.0])
    force = SwitchedForce(3.0, 1.0, rise_time=0.1)
    err = {}
    for mode in ("smc", "mdob-smc"):
        res = simulate(PiezoActuator(), PiezoSMC(identified, mode=mode), ref, 3.0, force=force)
        err[mode] = np.sqrt(np.mean(res.error[res.t > 1.5] ** 2))
    assert err["mdob-smc"] < err["smc"] / 5


@pytest.mark.parametrize("vel", [FilteredDifference(150.0), LevantDifferentiator(2.0),
                                 ModelObserver(800.0)])
def test_every_velocity_estimator_runs_compiled_and_python_alike(identified, vel) -> None:
    ctrl = PiezoSMC(identified, mode="dob-smc", velocity=vel)
    ref = MultiSine(150e-6, [120e-6], [3.0])
    a = simulate(PiezoActuator(), ctrl, ref, 0.3, engine="compiled")
    b = simulate(PiezoActuator(), ctrl, ref, 0.3, engine="python")
    np.testing.assert_allclose(a.v, b.v, rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"L": 1500.0}, "too large for Ts"),
        ({"L": -1.0}, "L must be > 0"),
        ({"eta1": 0.0}, "eta1 must be > 0"),
        ({"lam": -150.0}, "lam must be > 0"),
        ({"eta2": -1.0}, "eta2 must be >= 0"),
        ({"mode": "pid"}, "mode must be one of"),
        ({"v_min": 130.0}, "v_min must be < v_max"),
    ],
)
def test_bad_parameters(kwargs: dict, match: str) -> None:
    with pytest.raises(ParameterError, match=match):
        PiezoSMC(LINEAR, **kwargs)


def test_non_invertible_model_is_refused() -> None:
    with pytest.raises(ParameterError, match=r"weights\[0\]"):
        PiezoSMC(PrandtlIshlinskii([0.0, 1.0], [0.0, 1.0]))
