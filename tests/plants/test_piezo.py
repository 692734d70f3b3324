"""The piezo actuator plant: rest states, derivatives, the second mode, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from piezodob.errors import ParameterError, PiezodobTypeError
from piezodob.hysteresis import BoucWenHysteresis
from piezodob.plants import NoForce
from piezodob.plants.piezo import PiezoActuator, SecondMode, piezo_rhs


@pytest.mark.parametrize("plant", [PiezoActuator(), PiezoActuator(creep=None),
                                   PiezoActuator(second_mode=SecondMode())])
@pytest.mark.parametrize("v0", [0.0, 50.0, 120.0])
def test_rest_state_is_an_equilibrium(plant: PiezoActuator, v0: float) -> None:
    s, h = plant.rest_state(v0)
    x_h = float(BoucWenHysteresis(plant.hysteresis).position([v0], [h])[0])
    d = np.empty(4)
    piezo_rhs(0.0, s, plant.static_position(x_h, s), plant.params_array(), NoForce().table(), d)
    np.testing.assert_allclose(d, 0.0, atol=1e-12)
    if plant.creep is None:
        assert s[0] == x_h
    else:  # a stage resting forever has crept to static_gain * x_h
        assert s[0] == pytest.approx(plant.creep.static_gain * x_h, rel=1e-12)


def test_rest_at_zero_volts_is_zero() -> None:
    s, _ = PiezoActuator().rest_state(0.0)
    assert s[0] == 0.0


def test_second_mode_parameters() -> None:
    mode = SecondMode(mass=0.1, frequency_hz=300.0, damping_ratio=0.02)
    assert math.sqrt(mode.stiffness / mode.mass) == pytest.approx(2 * math.pi * 300.0)
    assert mode.damping / (2 * math.sqrt(mode.stiffness * mode.mass)) == pytest.approx(0.02)


def test_second_mode_reacts_on_the_actuator() -> None:
    plant = PiezoActuator(creep=None, second_mode=SecondMode())
    s = np.zeros(plant.n_state)
    s[2] = 1e-6  # payload displaced: the spring pulls the actuator mass forward
    d = np.empty_like(s)
    piezo_rhs(0.0, s, 0.0, plant.params_array(), NoForce().table(), d)
    k2 = plant.second_mode.stiffness
    assert d[1] == pytest.approx(k2 * 1e-6 / plant.m, rel=1e-12)
    assert d[3] == pytest.approx(-k2 * 1e-6 / plant.second_mode.mass, rel=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"m": -2.0}, ParameterError, "m must be > 0"),
        ({"hysteresis": 3}, PiezodobTypeError, "hysteresis must be a BoucWenParams"),
        ({"creep": "log"}, PiezodobTypeError, "creep must be"),
        ({"second_mode": 1.0}, PiezodobTypeError, "second_mode must be"),
    ],
)
def test_bad_parameters(kwargs: dict, error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        PiezoActuator(**kwargs)


def test_rest_voltage_must_be_in_range() -> None:
    with pytest.raises(ParameterError, match="v0 must be within"):
        PiezoActuator().rest_state(150.0)
    with pytest.raises(ParameterError, match="frequency_hz must be > 0"):
        SecondMode(frequency_hz=0.0)


def test_plant_creep_is_the_creep_model() -> None:
    # the plant array rearranges CreepParams per mode (two layouts of one model): the
    # plant's static position along a held hysteresis output must be LinearCreep's
    from piezodob.control import OpenLoop
    from piezodob.hysteresis import BoucWenHysteresis
    from piezodob.hysteresis.creep import LinearCreep
    from piezodob.sim import DAC, Constant, Sensor, simulate

    plant = PiezoActuator()
    v = np.concatenate([[0.0], np.linspace(0.0, 100.0, 50), np.full(450, 100.0)])
    res = simulate(plant, OpenLoop(v), Constant([0.0]), v.size * 1e-3, sensor=Sensor.ideal(),
                   dac=DAC.ideal())
    x_h = BoucWenHysteresis(plant.hysteresis).apply(v)
    expected = LinearCreep(plant.creep).apply(x_h, 1e-3)
    # both solve the same lags exactly (z + (1 - e)(u - z) against u + (z - u) e):
    # rounding only
    np.testing.assert_allclose(res.actuator_force / plant.k, expected, rtol=1e-12, atol=0)
