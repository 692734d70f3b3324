"""General control-affine plant: state layout, validation, and the two examples
against independent references (Jacobian-built mass matrix, Cartesian energy,
exact linear solution)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from piezodob.errors import DataError, ParameterError, PiezodobTypeError
from piezodob.plants.examples import (
    TL_N_PARAMS,
    XY_N_PARAMS,
    TwoLinkParams,
    XYStageParams,
    two_link_energy,
    two_link_fb,
    two_link_manipulator,
    two_link_mass_matrix,
    xy_stage,
    xy_stage_fb,
)
from piezodob.plants.general import ControlAffinePlant

# --- the general form ------------------------------------------------------------------
B3 = np.array([[2.0, 0.5], [-1.0, 3.0]])


def _f3(t: float, Xs: np.ndarray) -> np.ndarray:
    # an arbitrary time-varying nonlinear drift for an order-3, m=2 plant
    X, Xd, Xdd = Xs
    return np.array([-X[0] * Xd[1] + math.sin(t), Xdd[0] - 2.0 * X[1]])


def _b3(t: float, Xs: np.ndarray) -> np.ndarray:
    return B3 * (1.0 + Xs[0, 0] ** 2)


def test_state_layout_order_3() -> None:
    plant = ControlAffinePlant(2, 3, _f3, _b3)
    assert plant.state_size == 6
    state = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])  # [X, X', X'']
    Xs = plant.unpack(state)
    np.testing.assert_array_equal(Xs, [[0.1, 0.2], [0.3, 0.4], [0.5, 0.6]])
    u, d, t = np.array([1.0, -2.0]), np.array([0.05, 0.07]), 0.3
    expected_xn = _f3(t, Xs) + _b3(t, Xs) @ u + d
    dstate = plant.rhs(t, state, u, d)
    np.testing.assert_array_equal(dstate[:4], state[2:])
    np.testing.assert_allclose(dstate[4:], expected_xn, rtol=1e-15)
    np.testing.assert_array_equal(plant.highest_derivative(t, state, u, d), dstate[4:])
    f, b = plant.fb(t, state)
    np.testing.assert_array_equal(f, _f3(t, Xs))
    np.testing.assert_array_equal(b, _b3(t, Xs))
    # scalar u and d apply to every coordinate; d defaults to zero
    np.testing.assert_array_equal(plant.rhs(t, state, 1.0), plant.rhs(t, state, [1.0, 1.0], 0.0))


def test_triple_integrator_exact_solution() -> None:
    # X''' = u (f = 0, b = I): X(t) = u t^3 / 6 from rest, exactly a cubic
    plant = ControlAffinePlant(1, 3, lambda t, Xs: np.zeros(1), lambda t, Xs: np.eye(1))
    u = 2.5
    sol = solve_ivp(lambda t, y: plant.rhs(t, y, u), (0.0, 2.0), np.zeros(3),
                    method="DOP853", rtol=1e-12, atol=1e-14, t_eval=[0.5, 1.0, 2.0])
    tt = sol.t
    np.testing.assert_allclose(sol.y[0], u * tt**3 / 6, rtol=1e-10)
    np.testing.assert_allclose(sol.y[1], u * tt**2 / 2, rtol=1e-10)
    np.testing.assert_allclose(sol.y[2], u * tt, rtol=1e-10)


def test_first_order_plant() -> None:
    plant = ControlAffinePlant(2, 1, lambda t, Xs: -Xs[0], lambda t, Xs: np.eye(2))
    np.testing.assert_array_equal(plant.rhs(0.0, [1.0, 2.0], [0.5, 0.5]), [-0.5, -1.5])


def test_plant_validation() -> None:
    good_f = lambda t, Xs: np.zeros(2)  # noqa: E731
    good_b = lambda t, Xs: np.eye(2)  # noqa: E731
    with pytest.raises(ParameterError, match="n_coords"):
        ControlAffinePlant(0, 2, good_f, good_b)
    with pytest.raises(ParameterError, match="order"):
        ControlAffinePlant(2, 0, good_f, good_b)
    with pytest.raises(PiezodobTypeError, match="n_coords"):
        ControlAffinePlant(2.0, 2, good_f, good_b)  # type: ignore[arg-type]
    with pytest.raises(PiezodobTypeError, match="f must be callable"):
        ControlAffinePlant(2, 2, 1.0, good_b)  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="order == 2"):
        ControlAffinePlant(2, 3, good_f, good_b, fb_kernel=xy_stage_fb,
                           params=XYStageParams().as_array())
    with pytest.raises(ParameterError, match="params"):
        ControlAffinePlant(2, 2, good_f, good_b, fb_kernel=xy_stage_fb)
    with pytest.raises(ParameterError, match=r"params\[1\]"):
        ControlAffinePlant(2, 2, good_f, good_b, params=[1.0, math.nan])

    bad_f = ControlAffinePlant(2, 2, lambda t, Xs: np.zeros(3), good_b)
    with pytest.raises(ParameterError, match=r"f\(t, Xs\) must return .*\(2,\).*\(3,\)"):
        bad_f.rhs(0.0, np.zeros(4), np.zeros(2))
    bad_b = ControlAffinePlant(2, 2, good_f, lambda t, Xs: np.eye(2)[0])
    with pytest.raises(ParameterError, match=r"b\(t, Xs\) must return .*\(2, 2\)"):
        bad_b.highest_derivative(0.0, np.zeros(4), np.zeros(2))
    plant = ControlAffinePlant(2, 2, good_f, good_b)
    with pytest.raises(DataError, match="state"):
        plant.rhs(0.0, np.zeros(3), np.zeros(2))
    with pytest.raises(DataError, match="u must"):
        plant.rhs(0.0, np.zeros(4), np.zeros(3))
    with pytest.raises(DataError, match="d must"):
        plant.rhs(0.0, np.zeros(4), np.zeros(2), np.zeros((2, 2)))


# --- two-link manipulator --------------------------------------------------------------
TL = TwoLinkParams(m1=1.3, m2=0.8, l1=0.9, l2=0.6, g=9.81)


def _cartesian(q: np.ndarray, p: TwoLinkParams) -> tuple[np.ndarray, np.ndarray]:
    """Point-mass positions and Jacobians d(pos)/dq, built from the geometry only."""
    q1, q12 = q[0], q[0] + q[1]
    pos1 = p.l1 * np.array([math.cos(q1), math.sin(q1)])
    pos2 = pos1 + p.l2 * np.array([math.cos(q12), math.sin(q12)])
    J1 = np.array([[-p.l1 * math.sin(q1), 0.0], [p.l1 * math.cos(q1), 0.0]])
    J2 = J1 + np.array([[-p.l2 * math.sin(q12), -p.l2 * math.sin(q12)],
                        [p.l2 * math.cos(q12), p.l2 * math.cos(q12)]])
    return np.stack([pos1, pos2]), np.stack([J1, J2])


def _energy_ref(q: np.ndarray, qd: np.ndarray, p: TwoLinkParams) -> float:
    pos, J = _cartesian(q, p)
    masses = (p.m1, p.m2)
    kinetic = sum(0.5 * mi * float(np.sum((Ji @ qd) ** 2))
                  for mi, Ji in zip(masses, J, strict=True))
    potential = sum(mi * p.g * pi[1] for mi, pi in zip(masses, pos, strict=True))
    return kinetic + potential


def test_two_link_mass_matrix_spd_and_consistent() -> None:
    p = TL.as_array()
    assert p.shape == (TL_N_PARAMS,)
    rng = np.random.default_rng(3)
    for q in rng.uniform(-math.pi, math.pi, size=(20, 2)):
        M = np.empty((2, 2))
        two_link_mass_matrix(q, p, M)
        _, J = _cartesian(q, TL)
        M_ref = TL.m1 * J[0].T @ J[0] + TL.m2 * J[1].T @ J[1]
        np.testing.assert_allclose(M, M_ref, rtol=1e-13, atol=1e-15)
        assert M[0, 1] == M[1, 0]
        assert np.linalg.eigvalsh(M).min() > 0.0
        det = TL.m2 * TL.l1**2 * TL.l2**2 * (TL.m1 + TL.m2 * math.sin(q[1]) ** 2)
        np.testing.assert_allclose(np.linalg.det(M), det, rtol=1e-12)
        # b = M^-1 and, at rest, f = -M^-1 G with G the gradient of the potential
        f_out, b_out = np.empty(2), np.empty((2, 2))
        two_link_fb(q, np.zeros(2), p, f_out, b_out)
        np.testing.assert_allclose(M @ b_out, np.eye(2), atol=1e-12)
        G_ref = TL.g * (TL.m1 * J[0][1] + TL.m2 * J[1][1])
        np.testing.assert_allclose(M @ f_out, -G_ref, rtol=1e-12, atol=1e-12)


def test_two_link_python_callables_use_the_kernel() -> None:
    plant = two_link_manipulator(1.3, 0.8, 0.9, 0.6, 9.81, friction=(0.1, 0.2))
    assert plant.fb_kernel is two_link_fb
    assert plant.params is not None and not plant.params.flags.writeable
    state = np.array([0.3, -0.7, 1.1, -0.4])
    f, b = plant.fb(0.0, state)
    f_k, b_k = np.empty(2), np.empty((2, 2))
    two_link_fb(state[:2], state[2:], plant.params, f_k, b_k)
    np.testing.assert_array_equal(f, f_k)
    np.testing.assert_array_equal(b, b_k)
    # computed-torque: tau = M (a - f) gives q'' = a
    M = np.linalg.inv(b)
    a = np.array([0.4, -2.0])
    np.testing.assert_allclose(plant.highest_derivative(0.0, state, M @ (a - f)), a,
                               rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="read-only"):
        plant.params[0] = 5.0


def test_two_link_conserves_energy() -> None:
    plant = two_link_manipulator(TL.m1, TL.m2, TL.l1, TL.l2, TL.g)
    y0 = np.array([0.3, -0.5, 0.5, 1.0])
    sol = solve_ivp(lambda t, y: plant.rhs(t, y, np.zeros(2)), (0.0, 5.0), y0,
                    method="DOP853", rtol=1e-10, atol=1e-12, dense_output=False)
    assert sol.success
    E = np.array([_energy_ref(y[:2], y[2:], TL) for y in sol.y.T])
    E0 = E[0]
    assert abs(E0) > 1.0
    assert np.max(np.abs(E - E0)) / abs(E0) < 1e-7
    # the module's energy agrees with the Cartesian one
    p = TL.as_array()
    for y in sol.y.T[:: max(1, sol.y.shape[1] // 10)]:
        np.testing.assert_allclose(two_link_energy(y[:2], y[2:], p),
                                   _energy_ref(y[:2], y[2:], TL), rtol=1e-12)


def test_two_link_friction_dissipates_exactly() -> None:
    # dE/dt = -q'^T F_v q': integrate the dissipated power alongside the state
    fv = (0.3, 0.15)
    plant = two_link_manipulator(TL.m1, TL.m2, TL.l1, TL.l2, TL.g, friction=fv)

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        power = fv[0] * y[2] ** 2 + fv[1] * y[3] ** 2
        return np.append(plant.rhs(t, y[:4], np.zeros(2)), power)

    sol = solve_ivp(rhs, (0.0, 3.0), [0.3, -0.5, 0.5, 1.0, 0.0], method="DOP853",
                    rtol=1e-10, atol=1e-12)
    E = np.array([_energy_ref(y[:2], y[2:4], TL) for y in sol.y.T])
    np.testing.assert_allclose(E + sol.y[4], E[0], rtol=1e-7)
    assert sol.y[4, -1] > 0.1  # the check is not vacuous


# --- XY stage --------------------------------------------------------------------------
def test_xy_stage_matches_exact_linear_solution() -> None:
    m, c, k, kappa = (2.0, 1.5), (3000.0, 2000.0), (70000.0, 50000.0), 0.05
    plant = xy_stage(m, c, k, kappa)
    assert plant.params is not None and plant.params.shape == (XY_N_PARAMS,)
    u = np.array([1.0, -0.4])  # N
    M, C, K = np.diag(m), np.diag(c), np.diag(k)
    Gamma = np.array([[1.0, kappa], [kappa, 1.0]])
    Minv = np.linalg.inv(M)
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [-Minv @ K, -Minv @ C]])
    Bu = np.concatenate([np.zeros(2), Minv @ Gamma @ u])
    # augmented exponential: [z; 1]' = [[A, Bu], [0, 0]] [z; 1]
    Aug = np.zeros((5, 5))
    Aug[:4, :4] = A
    Aug[:4, 4] = Bu
    z0 = np.array([2e-6, -1e-6, 0.0, 1e-4])
    times = np.array([1e-3, 5e-3, 2e-2, 0.1])
    exact = np.array([(expm(Aug * t) @ np.append(z0, 1.0))[:4] for t in times])
    sol = solve_ivp(lambda t, y: plant.rhs(t, y, u), (0.0, times[-1]), z0, method="DOP853",
                    rtol=1e-10, atol=1e-16, t_eval=times)
    assert sol.success
    x_scale = float(np.max(np.abs(exact[:, :2])))
    v_scale = float(np.max(np.abs(exact[:, 2:])))
    np.testing.assert_allclose(sol.y[:2].T, exact[:, :2], rtol=0, atol=1e-8 * x_scale)
    np.testing.assert_allclose(sol.y[2:].T, exact[:, 2:], rtol=0, atol=1e-8 * v_scale)
    # and the exact solution settles on the static deflection K^-1 Gamma u (slowest
    # pole about -k/c = -23 1/s, so e^(-23 * 1.5) ~ 1e-15 of the transient remains)
    settled = (expm(Aug * 1.5) @ np.append(z0, 1.0))[:2]
    np.testing.assert_allclose(settled, np.linalg.solve(K, Gamma @ u), rtol=1e-9)


def test_xy_stage_kernel_values() -> None:
    plant = xy_stage(coupling=-0.2)
    X, Xd = np.array([1e-6, 2e-6]), np.array([1e-3, -3e-3])
    f, b = plant.fb(0.0, np.concatenate([X, Xd]))
    np.testing.assert_allclose(f, -(3000.0 * Xd + 70000.0 * X) / 2.0, rtol=1e-15)
    np.testing.assert_allclose(b, np.array([[1.0, -0.2], [-0.2, 1.0]]) / 2.0, rtol=1e-15)
    f_k, b_k = np.empty(2), np.empty((2, 2))
    xy_stage_fb(X, Xd, plant.params, f_k, b_k)
    np.testing.assert_array_equal(f, f_k)
    np.testing.assert_array_equal(b, b_k)


@pytest.mark.parametrize(
    ("make", "name"),
    [
        (lambda: xy_stage(coupling=1.0), "coupling"),
        (lambda: xy_stage(coupling=math.nan), "coupling"),
        (lambda: xy_stage(m=(0.0, 1.0)), r"m\[0\]"),
        (lambda: xy_stage(c=(1.0, -1.0)), r"c\[1\]"),
        (lambda: xy_stage(k=(1.0,)), "k must be a pair"),
        (lambda: two_link_manipulator(l2=-1.0), "l2"),
        (lambda: two_link_manipulator(m1=0.0), "m1"),
        (lambda: two_link_manipulator(g=-9.81), "g must"),
        (lambda: two_link_manipulator(friction=(0.0, -0.1)), r"friction\[1\]"),
    ],
)
def test_example_validation_names_the_parameter(make, name: str) -> None:
    with pytest.raises(ParameterError, match=name):
        make()
