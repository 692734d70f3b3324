"""Tuning for a workload (issue 26): the weighted cost against its definition, the
cost's parts, the cliff check on a gain set built to sit on a delay cliff, the told
delay, the identified model's disk cache, the progress lines, and the command line's
errors."""

from __future__ import annotations

import io
import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from piezodob.cli import _Progress, main
from piezodob.control.margins import closed_loop_matrix
from piezodob.errors import ParameterError
from piezodob.experiments import cache as cache_mod
from piezodob.experiments.bench import bench_from
from piezodob.experiments.config import ScenarioError, apply_overrides, load_scenario
from piezodob.studies.evaluate import TrackingSetup, Variant, evaluate
from piezodob.studies.tuning import (
    BOUND_MARGIN,
    DEFAULT_WORKLOAD,
    PENALTY_SCALE,
    CostModel,
    Workload,
    WorkloadEntry,
    check_variants,
    cliff_check,
    load_variants,
    parse_workload,
    penalty_warnings,
    resolve_params,
    workload_cost,
    workload_from_names,
)


@pytest.fixture(scope="module", autouse=True)
def _private_cache(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """The module's own model cache (never the user's)."""
    with pytest.MonkeyPatch.context() as mp:
        d = tmp_path_factory.mktemp("cache")
        mp.setenv(cache_mod.CACHE_ENV, str(d))
        yield d


@pytest.fixture(scope="module")
def setups() -> tuple[TrackingSetup, TrackingSetup]:
    sine = TrackingSetup.from_scenario(load_scenario("sine"), quick=True)
    force = TrackingSetup.from_scenario(load_scenario("force-dob-on"), quick=True,
                                        model=sine.model)
    return sine, force


# ---- the weighted cost ------------------------------------------------------------------
def test_workload_cost_is_the_weighted_mean_of_the_scenario_costs(setups) -> None:
    sine, force = setups
    wl = Workload("w", (sine, force), (1.0, 3.0))
    cands = [{}, {"L": 200.0}, {"L": 600.0, "eta1": 2e6}]
    models = [CostModel.for_setup(s) for s in wl.setups]
    got = workload_cost(wl, "mdob-smc1", cands, [Variant()], models)
    # the definition, computed directly: one evaluate per scenario and candidate
    direct = [sum(w * float(CostModel.for_setup(s)(evaluate(s, "mdob-smc1", g))[0])
                  for s, w in ((sine, 0.25), (force, 0.75))) for g in cands]
    np.testing.assert_allclose(got, direct, rtol=1e-12)


def test_robust_workload_cost_takes_each_scenarios_p95_first(setups) -> None:
    sine, force = setups
    wl = Workload("w", (sine, force), (2.0, 2.0))
    vl = [Variant(), Variant(m=1.2), Variant(k=0.8)]
    models = [CostModel.for_setup(s) for s in wl.setups]
    got = workload_cost(wl, "pid-ff", [{}], vl, models)[0]
    p95 = [float(np.percentile(CostModel.for_setup(s)(evaluate(s, "pid-ff", {}, vl)), 95))
           for s in (sine, force)]
    assert got == pytest.approx(0.5 * p95[0] + 0.5 * p95[1], rel=1e-12)


def test_cost_parts_add_up_and_no_rate_penalty_by_default(setups) -> None:
    sine, _ = setups
    ev = evaluate(sine, "mdob-smc1", [{}, {"L": 900.0}])
    cm = CostModel.for_setup(sine)
    assert cm.rate_max is None
    e, rate, sat = cm.parts(ev)
    assert np.all(rate == 0.0)
    np.testing.assert_array_equal(cm(ev), e + sat)
    budget = 0.5 * float(ev.rms_voltage_rate[0])  # half the loop's rate: over by 2x
    e2, rate2, _ = CostModel.for_setup(sine, rate_max=budget).parts(ev)
    assert rate2[0] == pytest.approx(PENALTY_SCALE * (ev.rms_voltage_rate[0] / budget - 1) ** 2)
    np.testing.assert_array_equal(e, e2)
    with pytest.raises(ParameterError, match="rate_max must be a number > 0"):
        CostModel(rate_max=-1.0, n_ticks=10)


def test_a_run_error_entry_scores_the_whole_run_transients_included(setups) -> None:
    _, force = setups
    ev = evaluate(force, "dob-smc1")
    windows = CostModel.for_setup(force)
    run = CostModel.for_setup(force, whole_run=True)
    assert run.error(ev)[0] == ev.rms_error[0]  # the whole run after its first 0.5 s
    w = np.array(windows.weights)  # the windows pooled by length
    pooled = math.sqrt(sum(wi * float(ev.windows[k][0]) ** 2
                           for wi, k in zip(w, force.windows, strict=True)) / w.sum())
    assert windows.error(ev)[0] == pytest.approx(pooled, rel=1e-12)
    wl = Workload("w", (force,), (1.0,), errors=("run",))
    assert workload_cost(wl, "dob-smc1", [{}], [Variant()], wl.cost_models())[0] == \
        pytest.approx(float(ev.rms_error[0]), rel=1e-12)


def test_penalty_warnings_name_a_dominating_penalty_and_a_penalty_only_gain() -> None:
    def m(track: float, pen: float) -> dict:
        return {"nominal": {"tracking_um": track, "penalty_um": pen}}

    sc = {"s": {"metrics": m(0.05, 0.2), "default_metrics": m(0.04, 9.0),
                "cost": 0.25e-6, "default_cost": 9.04e-6}}
    w = penalty_warnings(sc)
    assert len(w) == 2 and "dominates" in w[0] and "penalty only" in w[1]
    ok = {"s": {"metrics": m(0.03, 0.0), "default_metrics": m(0.04, 0.0),
                "cost": 0.03e-6, "default_cost": 0.04e-6}}
    assert penalty_warnings(ok) == []


# ---- the cliff check --------------------------------------------------------------------
#: mdob-smc1 gains a nominal-only tuning found on sine: fine nominally, unstable once the
#: bench adds a sample the controller is not told about
CLIFF_GAINS = {"eta1": 927800.0, "L": 328.7, "gamma": 3.272e8}


def test_cliff_check_flags_a_gain_set_on_a_delay_cliff(setups) -> None:
    sine, _ = setups
    ctrl = sine.controller("mdob-smc1", CLIFF_GAINS)
    p = sine.bench.plant
    rho = [max(abs(np.linalg.eigvals(closed_loop_matrix(ctrl, d, m=p.m, c=p.c, k=p.k))))
           for d in (0, 1)]
    assert rho[0] < 1.0 <= rho[1]  # theory: on a cliff (stable, unstable with the delay)
    space = resolve_params("mdob-smc1")
    chk = cliff_check(sine, "mdob-smc1", CLIFF_GAINS, space)
    row = chk["scenarios"]["sine"]
    assert row["margins"]["stable"] and row["margins"]["delay_margin_samples"] < 1.0
    assert row["margins"]["spectral_radius_unannounced_delay"] == pytest.approx(rho[1])
    assert row["p95_um"] > 2 * row["nominal_um"]
    assert any("cliff" in w for w in chk["warnings"])
    assert any("delay margin" in w for w in chk["warnings"])
    # the corners with all of m, c, k scaled alike are the nominal loop (no force here)
    assert row["corners_um"][0] == pytest.approx(row["nominal_um"], rel=1e-9)


def test_check_variants_are_the_delay_and_the_corners() -> None:
    vs = check_variants()
    assert len(vs) == 17 and vs[0] == Variant(delay=True, told_delay=False)
    assert {(v.m, v.c, v.k) for v in vs[1:9]} == {(a, b, c) for a in (0.8, 1.2)
                                                  for b in (0.8, 1.2) for c in (0.8, 1.2)}
    assert all(v.delay is None for v in vs[1:9])
    assert all(v.delay and v.told_delay is False for v in vs[9:])


def test_cliff_check_flags_a_gain_near_its_bound(setups) -> None:
    sine, _ = setups
    space = resolve_params("mdob-smc1", ["L"])
    lo, hi = space.specs[0].lo, space.specs[0].hi
    near = lo * (hi / lo) ** (BOUND_MARGIN / 2)  # log-scaled: 1 % of the range from lo
    flagged = cliff_check(sine, "mdob-smc1", {"L": near}, space)["warnings"]
    assert any("within 2 % of its search bound" in w for w in flagged)
    mid = cliff_check(sine, "mdob-smc1", {"L": math.sqrt(lo * hi)}, space)
    assert not any("search bound" in w for w in mid["warnings"])


# ---- the told delay ---------------------------------------------------------------------
def test_a_told_delay_apart_from_the_applied_one_is_the_unannounced_variant(setups) -> None:
    sine, _ = setups
    sc = apply_overrides(load_scenario("sine"), ["bench.delay=true", "bench.told_delay=false"])
    delayed = TrackingSetup.from_scenario(sc, quick=True, model=sine.model)
    assert delayed.delay() and not delayed.told_delay()
    a = evaluate(delayed, "dob-smc1")
    b = evaluate(sine, "dob-smc1", variants=Variant(delay=True))
    assert a.rms_error[0] == b.rms_error[0]  # the same loop, bit for bit
    told = TrackingSetup.from_scenario(apply_overrides(load_scenario("sine"),
                                                       ["bench.delay=true"]),
                                       quick=True, model=sine.model)
    assert told.told_delay()  # default: told what the bench applies
    c = evaluate(sine, "dob-smc1", variants=Variant(delay=True, told_delay=True))
    assert evaluate(told, "dob-smc1").rms_error[0] == c.rms_error[0]


def test_variants_files_take_the_told_delay(tmp_path: Path) -> None:
    p = tmp_path / "v.toml"
    p.write_text("[[variant]]\ndelay = true\ntold_delay = false\n")
    assert load_variants(p) == (Variant(delay=True, told_delay=False),)
    p.write_text("[[variant]]\ntold_delay = 1\n")
    with pytest.raises(ScenarioError, match=r"variant\[0\].told_delay': expected a boolean"):
        load_variants(p)


# ---- the model cache --------------------------------------------------------------------
def test_cache_returns_the_identical_model_and_skips_identification(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import piezodob.experiments.identification as ident

    first = TrackingSetup.from_scenario(load_scenario("sine"), quick=True)
    calls: list[int] = []
    real = ident.run_identification

    def counted(*a: Any, **k: Any) -> Any:
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(ident, "run_identification", counted)
    second = TrackingSetup.from_scenario(load_scenario("staircase"), quick=True)
    assert calls == []  # the same bench: read from the cache
    assert type(second.model) is type(first.model)
    np.testing.assert_array_equal(second.model.thresholds, first.model.thresholds)
    np.testing.assert_array_equal(second.model.weights, first.model.weights)
    assert second.model.offset == first.model.offset
    other = apply_overrides(load_scenario("sine"), ["plant.k=80000"])
    TrackingSetup.from_scenario(other, quick=True)
    assert calls == [1]  # another truth: identified again


def test_cache_key_changes_with_every_input() -> None:
    bench = bench_from({}, {})
    settings: dict[str, Any] = {"input": {}, "validation": {}, "model": {"operators": 10}}
    key = cache_mod.model_key(bench, settings)
    assert cache_mod.model_key(bench_from({}, {}), dict(settings)) == key
    changed = [
        cache_mod.model_key(bench_from({"seed": 1}, {}), settings),          # noise seed
        cache_mod.model_key(bench_from({"noise_nm": 2.0}, {}), settings),    # bench
        cache_mod.model_key(bench_from({}, {"m": 2.2}), settings),           # truth
        cache_mod.model_key(bench_from({}, {"hysteresis_scale": 1.01}), settings),
        cache_mod.model_key(bench, {**settings, "input": {"cycles": 3}}),    # excitation
        cache_mod.model_key(bench, {**settings, "validation": {"seed": 2}}),  # its seed
        cache_mod.model_key(bench, {**settings, "model": {"operators": 11}}),
    ]
    assert len({key, *changed}) == len(changed) + 1
    assert cache_mod.fingerprint(1) != cache_mod.fingerprint(1.0) != cache_mod.fingerprint(True)


def test_cache_ignores_a_corrupt_entry_and_can_be_switched_off(tmp_path: Path) -> None:
    model = TrackingSetup.from_scenario(load_scenario("sine"), quick=True).model
    bench = bench_from({}, {})
    settings: dict[str, Any] = {"model": {}}
    n: list[int] = []

    def compute() -> Any:
        n.append(1)
        return model

    root = tmp_path / "c"
    m1, hit1 = cache_mod.cached_model(bench, settings, compute, directory=root)
    m2, hit2 = cache_mod.cached_model(bench, settings, compute, directory=root)
    assert (hit1, hit2, len(n)) == (False, True, 1)
    np.testing.assert_array_equal(m2.weights, m1.weights)
    (entry,) = (root / "models").iterdir()
    entry.write_text('{"schema": "piezodob.model/1", "thresh')  # a torn write
    m3, hit3 = cache_mod.cached_model(bench, settings, compute, directory=root)
    assert not hit3 and len(n) == 2 and m3 is model
    assert cache_mod.cached_model(bench, settings, compute, directory=root)[1]  # rewritten
    assert cache_mod.cached_model(bench, settings, compute, directory=None)[1] is False
    assert cache_mod.cache_dir({cache_mod.CACHE_ENV: ""}) is None
    assert cache_mod.cache_dir({"XDG_CACHE_HOME": "/x/y"}) == Path("/x/y/piezodob")
    default = cache_mod.cache_dir({"HOME": "/h"})
    assert default is not None and default.name == "piezodob"


# ---- workloads and the command line ------------------------------------------------------
def test_workload_files_are_validated_at_the_edge() -> None:
    spec = parse_workload({"name": "mine", "scenario": [
        {"name": "sine", "weight": 2, "set": ["duration=5"]},
        {"name": "force-dob-on", "quick": True, "error": "run"}]}, "w.toml")
    assert spec.entries == (WorkloadEntry("sine", 2.0, ("duration=5",)),
                            WorkloadEntry("force-dob-on", 1.0, (), True, "run"))
    cases: list[tuple[dict[str, Any], str]] = [
        ({"scenario": [{"name": "sine", "weight": 0}]}, r"w.toml: key 'scenario\[0\].weight'"),
        ({"scenario": [{"name": "sine", "wieght": 1}]}, r"'scenario\[0\].wieght': unknown"),
        ({"scenario": [{"weight": 1}]}, r"'scenario\[0\].name': missing"),
        ({"scenario": [{"name": "sine", "set": "duration=5"}]}, r"scenario\[0\].set"),
        ({"scenario": [{"name": "sine", "error": "max"}]}, r"scenario\[0\].error.*'run'"),
        ({"scenarios": []}, "unknown key 'scenarios'"),
        ({"name": "x"}, "at least one"),
    ]
    for data, match in cases:
        with pytest.raises(ScenarioError, match=match):
            parse_workload(data, "w.toml")
    with pytest.raises(ScenarioError, match="comma-separated"):
        workload_from_names("sine,,staircase")
    assert {e.scenario for e in DEFAULT_WORKLOAD.entries} == {"sine", "staircase",
                                                              "force-dob-on"}


@pytest.mark.parametrize(("argv", "message"), [
    (["sine", "--on", "sine,staircase"], "give one of a scenario, --on or --workload"),
    (["--on", "sine,nope"], "unknown scenario 'nope'"),
    (["--on", "identification"], "tuning needs tracking scenarios"),
    (["--workload", "/no/such/w.toml"], "/no/such/w.toml"),
    (["sine", "--rate-budget", "-5"], "--rate-budget must be a number > 0"),
])
def test_cli_tune_workload_errors_exit_2(argv: list[str], message: str,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["tune", *argv, "--controller", "pid-ff"]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_cli_tune_workload_file_error_names_the_file_and_key(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    w = tmp_path / "w.toml"
    w.write_text('[[scenario]]\nname = "sine"\nweight = -1\n')
    assert main(["tune", "--workload", str(w), "--controller", "pid-ff"]) == 2
    err = capsys.readouterr().err
    assert f"{w}: key 'scenario[0].weight'" in err


def test_cli_tune_on_a_workload_writes_the_parts_and_the_check(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    w = tmp_path / "w.toml"
    w.write_text('[[scenario]]\nname = "sine"\nquick = true\n'
                 '[[scenario]]\nname = "force-dob-on"\nquick = true\nweight = 3\n')
    out = tmp_path / "out"
    assert main(["tune", "--workload", str(w), "--controller", "pid-ff", "--params", "kp",
                 "--budget", "10", "--out", str(out), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert set(d["scenarios"]) == {"sine", "force-dob-on"}
    assert [d["scenarios"][k]["weight"] for k in ("sine", "force-dob-on")] == [0.25, 0.75]
    assert d["cost_um"] == pytest.approx(sum(v["weight"] * v["cost_um"]
                                             for v in d["scenarios"].values()), rel=1e-12)
    for k in ("sine", "force-dob-on"):
        nominal = d["scenarios"][k]["metrics"]["nominal"]
        assert nominal["tracking_um"] + nominal["penalty_um"] == pytest.approx(
            nominal["cost_um"], rel=1e-12)
        row = d["check"]["scenarios"][k]
        assert {"unannounced_delay_um", "p95_um", "margins"} <= set(row)
    assert d["settings"]["rate_max_v_s"] is None
    table = (out / "table.md").read_text()
    assert "tracking error, sine [µm]" in table and "penalty, force-dob-on [µm]" in table
    assert "check: P95, delay and ±20 % m, c, k, sine [µm]" in table


# ---- progress lines ----------------------------------------------------------------------
def test_progress_writes_lines_every_interval_when_stderr_is_not_a_terminal(
        monkeypatch: pytest.MonkeyPatch) -> None:
    buf = io.StringIO()
    monkeypatch.setattr("sys.stderr", buf)
    p = _Progress(True, interval=3600.0)
    p("first")  # within the first interval: a short command writes nothing
    p.done()
    assert buf.getvalue() == ""
    p.last -= 3600.0  # an interval later
    p("second")
    p("third")  # within the next interval: not written
    assert buf.getvalue().count("\n") == 1 and "second" in buf.getvalue()
    assert "\r" not in buf.getvalue()
    q = _Progress(True, interval=0.0)
    q("a")
    q("b")
    assert buf.getvalue().count("\n") == 3
    _Progress(False, interval=0.0)("quiet")
    assert "quiet" not in buf.getvalue()
