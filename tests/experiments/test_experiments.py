"""Scenario parsing, model files, metrics: the experiments layer without the CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from piezodob.experiments.config import (
    ScenarioError,
    apply_overrides,
    builtin_names,
    load_scenario,
)
from piezodob.experiments.metrics import loop_width_pct
from piezodob.experiments.modelio import ModelFileError, load_model, save_model
from piezodob.hysteresis import ModifiedPI, PrandtlIshlinskii


def test_builtins_parse_and_quick_scales_times() -> None:
    assert builtin_names() == ["faults-dropout", "faults-nan", "faults-saturation",
                               "faults-spike", "faults-stuck", "force-dob-late",
                               "force-dob-on", "identification", "multisine", "sine",
                               "staircase", "triangle", "triangle-resonant"]
    sc = load_scenario("force-dob-late")
    full, quick = sc.timed(False), sc.timed(True)
    assert full["force"]["t_on"] == 23.0 and full["observer"]["on"] == 47.0
    assert quick["force"]["t_on"] == pytest.approx(2.3)
    assert quick["duration"] == pytest.approx(7.0)
    # every quick window is still >= 1 s long after its 0.5 s skip
    for name in ("force-dob-late", "force-dob-on"):
        for a, b in load_scenario(name).timed(True)["windows"].values():
            assert b - (a + 0.5) >= 1.0
    ident = load_scenario("identification").timed(True)
    assert ident["input"]["cycles"] == 4


def test_overrides_are_validated() -> None:
    sc = apply_overrides(load_scenario("sine"), ["duration=5", "reference.offset_um=100"])
    assert sc.data["duration"] == 5 and sc.data["reference"]["offset_um"] == 100
    with pytest.raises(ScenarioError, match="expected key=value"):
        apply_overrides(sc, ["duration"])
    with pytest.raises(ScenarioError, match=r"unknown key 'reference\.phase'"):
        apply_overrides(sc, ["reference.phase=1"])
    with pytest.raises(ScenarioError, match=r"key 'force\.t_off' must be > force\.t_on"):
        apply_overrides(load_scenario("force-dob-on"), ["force.t_off=10"])
    with pytest.raises(ScenarioError, match="key 'duration': expected a number > 0"):
        apply_overrides(sc, ["duration=nan"])


def test_unknown_scenario_message() -> None:
    with pytest.raises(ScenarioError, match="unknown scenario 'fig99'; built-in: "):
        load_scenario("fig99")
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario("missing.toml")


@pytest.mark.parametrize("model", [
    PrandtlIshlinskii([0.0, 2.0, 7.0], [1.5, 0.5, 0.25], offset=0.3),
    ModifiedPI([0.0, 2.0], [1.0, 0.4], [-3.0, 0.0, 5.0], [0.2, 1.0, -0.3], offset=-1.0),
])
def test_model_file_round_trip(tmp_path: Path, model) -> None:
    path = save_model(model, tmp_path / "m.json", extra={"note": "test"})
    back = load_model(path)
    assert type(back) is type(model)
    v = np.sin(np.linspace(0, 20, 300)) * 9
    np.testing.assert_array_equal(back.apply(v), model.apply(v))


@pytest.mark.parametrize(
    ("content", "match"),
    [
        ("", "empty model file"),
        ("{", "line 1: invalid JSON"),
        ("[1, 2]", "expected a JSON object"),
        ('{"schema": "piezodob.model/99"}', "key 'schema'"),
        ('{"schema": "piezodob.model/1", "type": "classical", "thresholds": [0, 1], '
         '"weights": [1, "a"]}', "key 'weights'"),
        ('{"schema": "piezodob.model/1", "type": "classical", "thresholds": [0, 1], '
         '"weights": [0, 1]}', r"weights\[0\]"),
        ('{"schema": "piezodob.model/1", "type": "preisach", "thresholds": [0], '
         '"weights": [1]}', "key 'type'"),
        ('{"schema": "piezodob.model/1", "type": "classical", "thresholds": [0], '
         '"weights": [1], "pickle": 1}', "unknown key 'pickle'"),
    ],
)
def test_bad_model_files(tmp_path: Path, content: str, match: str) -> None:
    p = tmp_path / "m.json"
    p.write_text(content)
    with pytest.raises(ModelFileError, match=match):
        load_model(p)


def test_loop_width_of_a_known_loop() -> None:
    # one play of threshold r and weight w1 plus the linear term w0, triangle lo..hi:
    # the branches differ by 2 w1 r; the play turns r before each end, so the output
    # range is (w0 + w1)(hi - lo) - 2 w1 r
    r, w0, w1, lo, hi, n = 3.0, 1.0, 0.5, 0.0, 20.0, 200
    up = np.linspace(lo, hi, n + 1)
    cycle = np.concatenate([up[:-1], up[::-1][:-1]])
    u = np.concatenate([cycle, cycle, up[:1]])
    y = PrandtlIshlinskii([0.0, r], [w0, w1]).apply(u)
    expected = 100.0 * 2 * w1 * r / ((w0 + w1) * (hi - lo) - 2 * w1 * r)
    assert loop_width_pct(u, y, n) == pytest.approx(expected, rel=1e-12)
    assert not math.isnan(expected)


def test_metrics_json_is_plain_json() -> None:
    from piezodob.experiments.runner import dumps

    text = dumps({"a": float("nan"), "b": [np.float64(1.5), float("inf")]})
    assert json.loads(text) == {"a": None, "b": [1.5, None]}


def test_identification_ignores_the_computation_delay() -> None:
    """Open-loop identification plays a voltage table: ``[bench] delay = true`` (which
    applies to closed loops) identifies the same model and loop widths."""
    from piezodob.experiments.bench import bench_from
    from piezodob.experiments.identification import run_identification

    data = load_scenario("identification").timed(True)
    a = run_identification(data, bench_from({"delay": False}))
    b = run_identification(data, bench_from({"delay": True}))
    np.testing.assert_array_equal(a.model.weights, b.model.weights)
    assert a.metrics == b.metrics


def test_messages_name_the_users_key(tmp_path: Path) -> None:
    """Issue 11, item 9 and 11: each message names the key the user gave."""
    from piezodob.experiments.bench import bench_from
    from piezodob.experiments.identification import run_identification

    data = load_scenario("identification").timed(True)
    for key, value, match in [
        ("input", {"v_min": -1e6}, r"key 'input\.v_min' = -1e\+06 V is outside the "
         r"amplifier range \[-20, 120\] V"),
        ("validation", {"rate": 1e-300}, r"validation\.rate 1e-300 V/s\) needs about more "
         "than 1024 PiB"),
    ]:
        with pytest.raises(ValueError, match=match):
            run_identification({**data, key: {**data.get(key, {}), **value}}, bench_from({}))
    with pytest.raises(ScenarioError, match=r"too few for model\.operators = 10"):
        run_identification({**data, "input": {**data.get("input", {}), "period": 4.0,
                                              "cycles": 1}}, bench_from({"Ts": 1.0}))
    sc = apply_overrides(load_scenario("faults-nan"), ["fault.kind=nan"])
    assert sc.data["fault"]["kind"] == "nan"  # the word, not the float
    bom = tmp_path / "bom.toml"
    bom.write_bytes(b'\xef\xbb\xbfname = "bom"\nkind = "identification"\n')
    assert load_scenario(str(bom)).name == "bom"
