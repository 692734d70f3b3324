"""[plant.mode]: the resonant stage in scenarios (parsing, the bench, the built-in)."""

from __future__ import annotations

import copy

import pytest

from piezodob.errors import ScenarioError
from piezodob.experiments.bench import bench_from
from piezodob.experiments.config import load_scenario, parse_scenario
from piezodob.plants.piezo import SecondMode


def _with_mode(mode: object) -> dict:
    data = copy.deepcopy(load_scenario("triangle").data)
    data["plant"] = {"mode": mode}
    return data


def test_the_builtin_resonant_scenario_builds_a_payload_sensed_mode() -> None:
    sc = load_scenario("triangle-resonant")
    b = bench_from(sc.section("bench"), sc.section("plant"))
    assert b.plant.second_mode == SecondMode(0.1, 500.0, 0.02, sensed="payload")
    # stiffness from the natural frequency of the payload on its spring
    assert b.plant.second_mode.stiffness == pytest.approx(0.1 * (2e3 * 3.141592653589793)
                                                          ** 2 / 4, rel=1e-12)


def test_defaults_and_the_actuator_option() -> None:
    sc = parse_scenario(_with_mode({"frequency_hz": 800.0, "zeta": 0.05}), "<t>")
    mode = bench_from({}, sc.section("plant")).plant.second_mode
    assert mode == SecondMode(0.1, 800.0, 0.05, sensed="payload")
    sc = parse_scenario(_with_mode({"frequency_hz": 800.0, "zeta": 0.05, "mass": 0.5,
                                    "sensed": "actuator"}), "<t>")
    assert bench_from({}, sc.section("plant")).plant.second_mode == SecondMode(
        0.5, 800.0, 0.05, sensed="actuator")
    assert bench_from({}, {}).plant.second_mode is None  # no table: no mode


@pytest.mark.parametrize("mode, match", [
    ({"zeta": 0.02}, r"missing key 'plant\.mode\.frequency_hz'"),
    ({"frequency_hz": 500.0, "zeta": 0.02, "q": 1}, r"unknown key 'plant\.mode\.q'"),
    ({"frequency_hz": -1.0, "zeta": 0.02}, r"key 'plant\.mode\.frequency_hz': expected a "
                                           r"number > 0"),
    ({"frequency_hz": 500.0, "zeta": 0.02, "sensed": "base"},
     r"key 'plant\.mode\.sensed': expected one of payload, actuator"),
    ({"frequency_hz": 2e6, "zeta": 0.02}, "not physical"),
    (3.0, r"key 'plant\.mode': expected a table"),
])
def test_bad_mode_tables_name_the_key(mode: object, match: str) -> None:
    with pytest.raises(ScenarioError, match=match):
        parse_scenario(_with_mode(mode), "<t>")


def test_set_overrides_a_mode_key() -> None:
    from piezodob.experiments.config import apply_overrides

    sc = apply_overrides(load_scenario("triangle-resonant"), ["plant.mode.frequency_hz=800",
                                                              "plant.mode.sensed=actuator"])
    mode = bench_from({}, sc.section("plant")).plant.second_mode
    assert mode == SecondMode(0.1, 800.0, 0.02, sensed="actuator")
    sc = apply_overrides(load_scenario("triangle"), ["plant.mode.frequency_hz=800",
                                                     "plant.mode.zeta=0.05"])
    assert bench_from({}, sc.section("plant")).plant.second_mode is not None
    with pytest.raises(ScenarioError, match=r"missing key 'plant\.mode\.zeta'"):
        apply_overrides(load_scenario("triangle"), ["plant.mode.frequency_hz=800"])
