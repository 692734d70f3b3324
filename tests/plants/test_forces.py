"""External forces: closed-form values, C¹ ramps, unilateral contact, sums, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from piezodob.errors import ParameterError, PiezodobTypeError
from piezodob.plants.forces import (
    FORCE_CONTACT,
    FORCE_SINE,
    FORCE_SWITCHED,
    FORCE_TABLE_WIDTH,
    ContactForce,
    ForceSum,
    NoForce,
    SineForce,
    SwitchedForce,
    force_eval,
)

ULP_RTOL = 4 * np.finfo(float).eps  # kernel vs. the same formula in NumPy: rounding only

# the paper's Fig. 13 force: on between 25 s and 50 s (here with 0.5 s ramps)
F, T_ON, T_OFF, T_R = 3.0, 25.0, 50.0, 0.5


def _switched_ref(t: float) -> float:
    """Closed form of the raised-cosine switched force."""
    if t < T_ON:
        return 0.0
    if t < T_ON + T_R:
        return F * 0.5 * (1.0 - math.cos(math.pi * (t - T_ON) / T_R))
    if t < T_OFF:
        return F
    if t < T_OFF + T_R:
        return F * 0.5 * (1.0 + math.cos(math.pi * (t - T_OFF) / T_R))
    return 0.0


def test_switched_values_match_closed_form() -> None:
    force = SwitchedForce(F, T_ON, T_OFF, T_R)
    times = [0.0, 24.999, 25.0, 25.1, 25.25, 25.4, 25.5, 30.0, 49.99, 50.0, 50.125,
             50.25, 50.49, 50.5, 60.0]
    for t in times:
        np.testing.assert_allclose(force(t, 0.0, 0.0), _switched_ref(t), rtol=ULP_RTOL,
                                   atol=1e-15 * F, err_msg=f"t={t}")
    # the half-way points of the ramps are exactly F/2
    np.testing.assert_allclose(force(T_ON + T_R / 2, 0.0, 0.0), F / 2, rtol=ULP_RTOL)
    np.testing.assert_allclose(force(T_OFF + T_R / 2, 0.0, 0.0), F / 2, rtol=ULP_RTOL)


def test_switched_step_and_never_off() -> None:
    step = SwitchedForce(-2.0, 23.0)  # the paper's Fig. 12 force: on at 23 s, stays on
    assert step(22.999999, 0.0, 0.0) == 0.0
    assert step(23.0, 0.0, 0.0) == -2.0
    assert step(1e6, 0.0, 0.0) == -2.0
    window = SwitchedForce(1.5, 1.0, 2.0)
    assert [window(t, 0.0, 0.0) for t in (0.5, 1.0, 1.999, 2.0, 3.0)] == [0, 1.5, 1.5, 0, 0]


def test_switched_ramp_is_c1() -> None:
    # rho'' is bounded by pi^2/(2 Tr^2): at a junction (zero slope on both sides) the
    # one-sided difference quotients are <= F pi^2 h / (4 Tr^2), the jumps <= that * h
    force = SwitchedForce(F, T_ON, T_OFF, T_R)
    bound = F * math.pi**2 / (4.0 * T_R**2)
    for t0 in (T_ON, T_ON + T_R, T_OFF, T_OFF + T_R):
        f0 = force(t0, 0.0, 0.0)
        for h in (1e-3, 1e-4, 1e-5):
            right = (force(t0 + h, 0.0, 0.0) - f0) / h
            left = (f0 - force(t0 - h, 0.0, 0.0)) / h
            assert abs(right) <= bound * h * 1.001 + 1e-9, (t0, h, right)
            assert abs(left) <= bound * h * 1.001 + 1e-9, (t0, h, left)
    # inside the ramps the slope is the analytic F pi/(2Tr) sin(pi tau/Tr), central
    # difference error <= F pi^3 h^2 / (12 Tr^3); rounding of t (~ eps t) and of f
    # (~ eps F) add <= (F + |f'|max t) eps / h
    h = 1e-4
    eps = np.finfo(float).eps
    for tau in (0.1, 0.25, 0.4):
        for t0, sign in ((T_ON + tau, 1.0), (T_OFF + tau, -1.0)):
            tp, tm = t0 + h, t0 - h
            slope = (force(tp, 0.0, 0.0) - force(tm, 0.0, 0.0)) / (tp - tm)
            exact = sign * F * math.pi / (2 * T_R) * math.sin(math.pi * tau / T_R)
            slope_max = F * math.pi / (2 * T_R)
            tol = F * math.pi**3 * h**2 / (12 * T_R**3) + (F + slope_max * t0) * eps / h
            assert abs(slope - exact) <= tol, (t0, slope, exact)


def test_switched_longest_ramp_touches_magnitude_once() -> None:
    force = SwitchedForce(1.0, 0.0, 1.0, rise_time=1.0)  # rise ends where fall starts
    np.testing.assert_allclose(force(1.0, 0.0, 0.0), 1.0, rtol=ULP_RTOL)
    np.testing.assert_allclose(force(1.5, 0.0, 0.0), 0.5, rtol=ULP_RTOL)
    assert force(2.0, 0.0, 0.0) == 0.0


def test_sine_values_and_window() -> None:
    A, fr, ph, off = 0.7, 3.0, 0.4, -0.2
    force = SineForce(A, fr, phase=ph, offset=off, t_on=1.0, t_off=2.0)
    for t in (1.0, 1.1, 1.37, 1.999):
        expected = off + A * math.sin(2 * math.pi * fr * t + ph)  # phase referred to t = 0
        np.testing.assert_allclose(force(t, 0.0, 0.0), expected, rtol=ULP_RTOL, atol=1e-16)
    for t in (0.0, 0.999, 2.0, 5.0):
        assert force(t, 0.0, 0.0) == 0.0
    always = SineForce(1.0, 0.0, phase=math.pi / 2)  # zero frequency: constant sin(phase)
    np.testing.assert_allclose(always(123.0, 0.0, 0.0), 1.0, rtol=ULP_RTOL)


def test_contact_only_pushes() -> None:
    ke, ce, xw = 2.0e5, 50.0, 100e-6
    force = ContactForce(xw, ke, ce)
    # outside the environment: nothing, whatever the velocity
    for x, v in ((0.0, 0.0), (xw, 1.0), (xw - 1e-9, 10.0), (-1.0, -5.0)):
        assert force(0.0, x, v) == 0.0
    # inside: Kelvin-Voigt spring-damper
    x, v = xw + 2e-6, 1e-3
    np.testing.assert_allclose(force(0.0, x, v), ke * (x - xw) + ce * v, rtol=ULP_RTOL)
    # retracting fast: the spring-damper would pull, the wall does not
    assert ke * (x - xw) + ce * (-1.0) < 0.0
    assert force(0.0, x, -1.0) == 0.0
    rng = np.random.default_rng(1)
    xs = xw + rng.normal(scale=5e-6, size=500)
    vs = rng.normal(scale=0.05, size=500)
    values = np.array([force(0.0, xi, vi) for xi, vi in zip(xs, vs, strict=True)])
    assert (values >= 0.0).all()
    assert (values[xs <= xw] == 0.0).all()
    assert (values > 0.0).any()


def test_sums_flatten_and_add() -> None:
    a = SwitchedForce(F, T_ON, T_OFF, T_R)
    b = SineForce(0.3, 2.0)
    c = ContactForce(0.0, 1e4, 10.0)
    total = a + b + c
    assert isinstance(total, ForceSum)
    assert total.terms == (a, b, c)
    assert total == ForceSum((a, ForceSum((b, c))))
    table = total.table()
    assert table.shape == (3, FORCE_TABLE_WIDTH)
    assert table.dtype == np.float64 and table.flags.c_contiguous
    assert list(table[:, 0]) == [FORCE_SWITCHED, FORCE_SINE, FORCE_CONTACT]
    for t, x, v in ((25.2, 1e-5, -0.01), (30.0, -1e-5, 0.0), (50.3, 3e-6, 0.02)):
        # rows are added in order from 0.0, exactly as Python adds left to right
        assert total(t, x, v) == a(t, x, v) + b(t, x, v) + c(t, x, v)
    assert sum([a, b, c]) == total
    assert (NoForce() + a)(25.2, 0.0, 0.0) == a(25.2, 0.0, 0.0)
    with pytest.raises(TypeError):
        _ = a + 1.0


def test_zero_forces() -> None:
    assert NoForce().table().shape == (0, FORCE_TABLE_WIDTH)
    assert NoForce()(1.0, 2.0, 3.0) == 0.0
    assert ForceSum(()).table().shape == (0, FORCE_TABLE_WIDTH)
    assert force_eval(np.zeros((0, FORCE_TABLE_WIDTH)), 1.0, 2.0, 3.0) == 0.0
    assert force_eval(np.zeros((2, FORCE_TABLE_WIDTH)), 1.0, 2.0, 3.0) == 0.0  # kind 0 rows


def test_call_is_bit_identical_to_kernel() -> None:
    total = (SwitchedForce(F, T_ON, T_OFF, T_R) + SineForce(0.3, 7.0, phase=1.0)
             + ContactForce(0.0, 1e4, 10.0))
    table = total.table()
    rng = np.random.default_rng(2)
    for t, x, v in zip(rng.uniform(20, 55, 200), rng.normal(scale=1e-4, size=200),
                       rng.normal(scale=1e-2, size=200), strict=True):
        assert total(t, x, v) == force_eval(table, float(t), float(x), float(v))


def test_unknown_kind_is_nan_and_table_is_a_copy() -> None:
    bad = np.zeros((1, FORCE_TABLE_WIDTH))
    bad[0, 0] = 9
    assert math.isnan(force_eval(bad, 0.0, 0.0, 0.0))
    force = SwitchedForce(1.0, 0.0)
    force.table()[0, 1] = 100.0
    assert force(1.0, 0.0, 0.0) == 1.0


@pytest.mark.parametrize(
    ("make", "name"),
    [
        (lambda: SwitchedForce(1.0, 5.0, 5.0), "t_off"),
        (lambda: SwitchedForce(1.0, 5.0, 4.0), "t_off"),
        (lambda: SwitchedForce(1.0, 5.0, math.nan), "t_off"),
        (lambda: SwitchedForce(1.0, 0.0, 1.0, rise_time=-0.1), "rise_time"),
        (lambda: SwitchedForce(1.0, 0.0, 1.0, rise_time=1.5), "rise_time"),
        (lambda: SwitchedForce(math.inf, 0.0), "magnitude"),
        (lambda: SwitchedForce(1.0, -math.inf), "t_on"),
        (lambda: SineForce(1.0, -1.0), "frequency_hz"),
        (lambda: SineForce(math.nan, 1.0), "amplitude"),
        (lambda: SineForce(1.0, 1.0, phase=math.inf), "phase"),
        (lambda: SineForce(1.0, 1.0, t_on=3.0, t_off=1.0), "t_off"),
        (lambda: ContactForce(0.0, 0.0), "stiffness"),
        (lambda: ContactForce(0.0, 1.0, damping=-1.0), "damping"),
        (lambda: ContactForce(math.nan, 1.0), "wall_position"),
    ],
)
def test_validation_names_the_parameter(make, name: str) -> None:
    with pytest.raises(ParameterError, match=name):
        make()


def test_type_errors() -> None:
    with pytest.raises(PiezodobTypeError, match=r"terms\[1\]"):
        ForceSum((NoForce(), 3.0))  # type: ignore[arg-type]
    with pytest.raises(PiezodobTypeError, match="magnitude"):
        SwitchedForce("big", 0.0)  # type: ignore[arg-type]
