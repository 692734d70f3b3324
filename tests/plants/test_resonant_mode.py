"""The resonant stage: a payload mode sensed at the payload or the actuator, against the
transfer functions computed by hand (scipy), and the sensed point in the tick."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal

from piezodob.control.basic import OpenLoop
from piezodob.errors import ParameterError
from piezodob.hysteresis import PrandtlIshlinskii
from piezodob.plants.piezo import PZ_HAS2, PiezoActuator, SecondMode
from piezodob.sim import Constant, simulate
from piezodob.sim.components import DAC, Sensor

TS = 1e-3
W = 3e-6  # m/V of the linear truth


def _plant(sensed: str, f: float = 500.0, zeta: float = 0.02, m2: float = 0.1
           ) -> PiezoActuator:
    # a linear truth x_h = W v (one play operator of threshold 0 is the identity), no
    # creep: the plant from v to the sensed point is linear, k W N(s) / D(s)
    return PiezoActuator(creep=None, pi_truth=PrandtlIshlinskii(np.array([0.0]),
                                                                 np.array([W])),
                         second_mode=SecondMode(m2, f, zeta, sensed=sensed))


def _by_hand(p: PiezoActuator, sensed: str) -> tuple[np.ndarray, np.ndarray]:
    """Numerator and denominator in s of v -> sensed point (the SecondMode notes)."""
    sm = p.second_mode
    assert sm is not None
    m2, c2, k2 = sm.mass, sm.damping, sm.stiffness
    P2 = np.array([m2, c2, k2])
    D = np.polyadd(np.polymul([p.m, p.c, p.k], P2), np.polymul([m2, 0.0, 0.0], [c2, k2]))
    N = P2 if sensed == "actuator" else np.array([c2, k2])
    return p.k * W * N, D


def _state_space(p: PiezoActuator, sensed: str) -> tuple[np.ndarray, ...]:
    """The two masses written out: state (x1, x1', x2, x2'), input v."""
    sm = p.second_mode
    assert sm is not None
    m, c, k, m2, c2, k2 = p.m, p.c, p.k, sm.mass, sm.damping, sm.stiffness
    A = np.array([[0.0, 1.0, 0.0, 0.0],
                  [-(k + k2) / m, -(c + c2) / m, k2 / m, c2 / m],
                  [0.0, 0.0, 0.0, 1.0],
                  [k2 / m2, c2 / m2, -k2 / m2, -c2 / m2]])
    B = np.array([[0.0], [k * W / m], [0.0], [0.0]])
    C = np.array([[1.0, 0.0, 0.0, 0.0] if sensed == "actuator" else [0.0, 0.0, 1.0, 0.0]])
    return A, B, C, np.zeros((1, 1))


@pytest.mark.parametrize("sensed", ["payload", "actuator"])
def test_sensed_point_follows_the_zoh_discretisation(sensed: str) -> None:
    p = _plant(sensed)
    A, B, C, D = _state_space(p, sensed)
    # the transfer function by hand is this state space's
    num, den = _by_hand(p, sensed)
    for f in (1.0, 100.0, 500.0, 2000.0):
        s = 2j * math.pi * f
        g_ss = (C @ np.linalg.solve(s * np.eye(4) - A, B))[0, 0]
        assert np.polyval(num, s) / np.polyval(den, s) == pytest.approx(g_ss, rel=1e-9)
    Ad, Bd, Cd, Dd, _ = scipy.signal.cont2discrete((A, B, C, D), TS, method="zoh")
    v = np.random.default_rng(3).uniform(0.0, 100.0, 400)
    res = simulate(p, OpenLoop(v), Constant(np.zeros(1)), v.size * TS, Ts=TS,
                   sensor=Sensor.ideal(), dac=DAC.ideal())
    # x_k answers v_0..v_{k-1} (held): x_{k+1} = Ad x_k + Bd v_k from rest
    _, want, _ = scipy.signal.dlsim((Ad, Bd, Cd, Dd, TS), v)
    scale = float(np.max(np.abs(want)))
    # two exact discretisations in double precision: rounding of the matrix exponential
    # times the growth of the recursion (|Ad^k| <= ~1 here), far below 1e-10 relative
    np.testing.assert_allclose(res.x, want.ravel(), rtol=0, atol=1e-10 * scale)
    np.testing.assert_allclose(res.y, res.x, rtol=0, atol=0)  # ideal sensor: y = x
    assert p.params_array()[PZ_HAS2] == (2.0 if sensed == "payload" else 1.0)


def test_the_mode_shows_at_the_payload_sensor_not_at_the_actuator() -> None:
    """500 Hz, zeta 0.02 on the paper's actuator (m2 = 0.1 kg): the payload's response
    relative to the actuator's is 1 / (1 - (f/fn)^2 + 2 j zeta f/fn) (1 + ...), a peak
    of ~1/(2 zeta) = 25 at fn; with a continuous-time check of the magnitudes."""
    p = _plant("payload")
    n2, d = _by_hand(p, "payload")
    n1, _ = _by_hand(p, "actuator")
    fn = 500.0
    s = 2j * math.pi * np.array([10.0, fn])
    g2 = np.polyval(n2, s) / np.polyval(d, s)
    g1 = np.polyval(n1, s) / np.polyval(d, s)
    # at the mode, the payload moves ~1/(2 zeta) times as much as the actuator
    ratio = abs(g2[1] / g1[1])
    assert ratio == pytest.approx(math.sqrt(1 + (2 * 0.02) ** 2) / (2 * 0.02), rel=1e-9)
    # well below it, both follow the over-damped actuator: x2 = x1 within (f/fn)^2
    assert abs(g2[0] / g1[0] - 1) < 2 * (10.0 / fn) ** 2
    # and the sensed payload shows a resonance peak, between fn (the actuator held) and
    # fn sqrt(1 + m2/m) (the actuator free: the two masses against the spring)
    f = np.linspace(300.0, 700.0, 801)
    mag = np.abs(np.polyval(n2, 2j * np.pi * f) / np.polyval(d, 2j * np.pi * f))
    f_peak = f[int(np.argmax(mag))]
    assert fn <= f_peak <= fn * math.sqrt(1 + 0.1 / p.m) + 0.5


def test_default_sensed_point_is_the_actuator_and_bad_values_are_refused() -> None:
    assert SecondMode().sensed == "actuator"
    with pytest.raises(ParameterError, match="sensed must be 'actuator' or 'payload'"):
        SecondMode(sensed="platform")
