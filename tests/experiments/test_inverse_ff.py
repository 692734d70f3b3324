"""Inverse-dynamics feedforward in the loop: the exact model's inverse tracks to rounding,
the identification recovers a linear loop, scenarios and the command line run it, a
table file replays it."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import scipy.signal

from piezodob.cli import main
from piezodob.control.dynamics import DynamicsModel
from piezodob.control.inversion import inverse_table
from piezodob.control.shaping import Shaped, load_table
from piezodob.errors import ParameterError, ScenarioError
from piezodob.experiments.bench import Bench, bench_from
from piezodob.experiments.config import apply_overrides, load_scenario
from piezodob.experiments.feedforward import FeedforwardSpec, identify_loop
from piezodob.experiments.registry import build_controller, probe_model
from piezodob.experiments.runner import TrackingOutcome, run_scenario
from piezodob.sim import simulate
from piezodob.sim.reference import StepSequence

#: 10 um steps from rest at 0: the open loop's inverse stays within the amplifier's range
STEPS = StepSequence(np.array([0.0, 10, 20, 30, 40, 30, 20]) * 1e-6, dwell=0.1,
                     rise_time=0.02)
DURATION = 0.7


@pytest.fixture(scope="module")
def linear_bench() -> tuple[Bench, object]:
    """A bench whose compensated open loop is exactly linear: the truth's hysteresis is
    the compensator's own PI model, no creep, an ideal sensor and DAC (52 bits)."""
    bench = bench_from({"noise_nm": 0.0, "adc_bits": 52, "dac_bits": 52}, {"creep": False})
    hyst = probe_model()
    plant = dataclasses.replace(bench.plant, pi_truth=hyst)
    return dataclasses.replace(bench, plant=plant), hyst


def _zoh_model(bench: Bench) -> DynamicsModel:
    """The open loop x_cmd -> x: the ZOH discretisation of k / (m s^2 + c s + k)."""
    p = bench.plant
    num, den, _ = scipy.signal.cont2discrete(([p.k], [p.m, p.c, p.k]), bench.Ts,
                                             method="zoh")
    return DynamicsModel.from_transfer(np.ravel(num), den, bench.Ts)


def test_the_exact_model_inverted_in_the_loop_tracks_to_rounding(linear_bench) -> None:
    """Table rows at the ticks, the shaped command held (ZOH), the sample at t_k: with
    the exact discretisation inverted, y_k = r_k to rounding (the baseline lags by um)."""
    bench, hyst = linear_bench
    g = _zoh_model(bench)
    assert g.delay == 1  # x_cmd at t_k moves the position from t_k on: seen at t_{k+1}
    ctrl = build_controller("ff", hyst, Ts=bench.Ts)
    base = simulate(bench.plant, ctrl, STEPS, DURATION, **bench.kwargs())
    table = inverse_table(g, STEPS, DURATION, bench.Ts)
    res = simulate(bench.plant, Shaped(ctrl, table), STEPS, DURATION, **bench.kwargs())
    assert np.max(np.abs(base.error)) > 1e-6
    # rounding: 52-bit DAC steps of 140 V / 2^52 (3e-14 V, ~1e-19 m), float64 sums
    assert np.max(np.abs(res.error)) < 1e-15
    np.testing.assert_array_equal(res.reference, base.reference)  # scored on the target


def test_identification_recovers_the_linear_open_loop(linear_bench) -> None:
    bench, hyst = linear_bench
    ident = identify_loop(bench, hyst, "ff", reference=STEPS, duration=DURATION)
    want = _zoh_model(bench)
    f = ident.f_hz
    rel = np.abs(ident.model.frequency_response(f) / want.frequency_response(f) - 1.0)
    # the loop is in the model class: the fit is exact to the averaged response's
    # rounding (the multisines' periodic steady state after the dropped periods)
    assert np.max(rel) < 1e-6
    assert ident.model.dc_gain == pytest.approx(1.0, rel=1e-12)  # imposed, and true here
    assert ident.validation_rel < 1e-6


def test_scenario_feedforward_improves_the_staircase_and_says_so() -> None:
    """The quick staircase, adrc1-ff: the feedforward leaves the set points (G(1) = 1),
    so it can only act in the transitions, where it must not make the error larger than
    without it; the metrics carry what ran."""
    sc = load_scenario("staircase")
    ff = apply_overrides(sc, ["feedforward.kind=inverse-dynamics"])
    assert ff.feedforward == FeedforwardSpec("inverse-dynamics")
    runs = [run_scenario(s, quick=True, controllers=["adrc1-ff"]) for s in (sc, ff)]
    assert all(isinstance(r, TrackingOutcome) for r in runs)
    base, with_ff = (r.metrics["adrc1-ff"] for r in runs if isinstance(r, TrackingOutcome))
    assert with_ff["rms_error_um"] < base["rms_error_um"]
    info = with_ff["feedforward"]
    assert info["kind"] == "inverse-dynamics" and info["method"] == "exact"
    assert info["identification"]["source"] == "simulated bench"
    model = DynamicsModel.from_dict(info["identification"]["model"], "metrics")
    assert model.dc_gain == pytest.approx(1.0, rel=1e-12)
    assert "feedforward" not in base


def test_cli_feedforward_inverse_dynamics_then_the_table_replays(tmp_path: Path,
                                                                capsys) -> None:
    """--feedforward inverse-dynamics --out writes each controller's table; replayed with
    --feedforward FILE it gives the same run, bit for bit."""
    args = ["simulate", "staircase", "--quick", "--controller", "mdob-smc1", "--json"]
    out = tmp_path / "out"
    assert main([*args, "--feedforward", "inverse-dynamics", "--out", str(out)]) == 0
    first = json.loads(capsys.readouterr().out)["scenarios"]["staircase"]
    assert first["feedforward"]["kind"] == "inverse-dynamics"
    m1 = first["controllers"]["mdob-smc1"]
    path = out / "feedforward-mdob-smc1.json"
    table = load_table(path)
    assert table.meta["kind"] == "inverse-dynamics" and table.meta["controller"] == "mdob-smc1"
    # the table is the identified model's inverse over the run
    model = DynamicsModel.from_dict(m1["feedforward"]["identification"]["model"], "json")
    sc = load_scenario("staircase")
    data = sc.timed(True)
    from piezodob.experiments.runner import reference_of

    again = inverse_table(model, reference_of(data), data["duration"], model.Ts)
    np.testing.assert_array_equal(again.delta, table.delta)
    assert main([*args, "--feedforward", str(path)]) == 0
    second = json.loads(capsys.readouterr().out)["scenarios"]["staircase"]
    m2 = second["controllers"]["mdob-smc1"]
    assert m2["feedforward"]["kind"] == "table"
    assert m2["rms_error_um"] == m1["rms_error_um"]  # bit for bit: the same table
    assert m2["max_error_um"] == m1["max_error_um"]
    # the table line of the text output
    assert main([*args[:-1], "--feedforward", str(path)]) == 0
    assert f"feedforward: table {path.resolve()}" in capsys.readouterr().out


def test_bad_feedforward_is_refused(tmp_path: Path, capsys) -> None:
    assert main(["simulate", "staircase", "--quick", "--feedforward",
                 str(tmp_path / "missing.json")]) == 2
    assert "no such table file" in capsys.readouterr().err
    assert main(["simulate", "identification", "--feedforward", "inverse-dynamics"]) == 2
    assert "identification scenario" in capsys.readouterr().err
    sc = load_scenario("staircase")
    with pytest.raises(ScenarioError, match=r"feedforward\.kind"):
        apply_overrides(sc, ["feedforward.kind=magic"])
    with pytest.raises(ScenarioError, match=r"missing key 'feedforward\.file'"):
        apply_overrides(sc, ["feedforward.kind=table"])
    with pytest.raises(ScenarioError, match="does not apply to feedforward kind"):
        apply_overrides(sc, ["feedforward.kind=inverse-dynamics", "feedforward.file=x"])
    with pytest.raises(ScenarioError, match="method must be one of"):
        apply_overrides(sc, ["feedforward.kind=inverse-dynamics",
                             "feedforward.method=fast"])
    with pytest.raises(ScenarioError, match="tracking scenarios only"):
        apply_overrides(load_scenario("identification"),
                        ["feedforward.kind=inverse-dynamics"])


def test_a_model_files_dynamics_are_inverted_instead_of_identifying(tmp_path: Path) -> None:
    """[model].file with a ``dynamics`` section: the loop's stored model is inverted
    (G(1) = 1 imposed, the stored DC gain reported), no identification on the bench."""
    from piezodob.experiments.modelio import save_model

    g = DynamicsModel(num=(0.2, 0.1), den=(1.0, -0.65), delay=1, Ts=1e-3)  # DC 6/7
    save_model(probe_model(), tmp_path / "model.json", dynamics={"adrc1-ff": g})
    sc = apply_overrides(load_scenario("staircase"), [
        f"model.file={tmp_path / 'model.json'}", "feedforward.kind=inverse-dynamics"])
    out = run_scenario(sc, quick=True, controllers=["adrc1-ff"])
    assert isinstance(out, TrackingOutcome)
    ident = out.metrics["adrc1-ff"]["feedforward"]["identification"]
    assert ident["source"] == "model file"
    assert DynamicsModel.from_dict(ident["model"], "metrics") == g
    assert ident["dc_gain_identified"] == pytest.approx(0.3 / 0.35, rel=1e-12)


def test_identification_period_covers_the_references_lowest_frequency() -> None:
    """The multisine's lines start at the reference's lowest significant frequency (1 %
    of its acceleration's energy), within [0.4, 4] s of period: a 1 Hz scan gets a line
    at 1 Hz; the staircase's transitions, 2.5 Hz lines."""
    from piezodob.experiments.feedforward import _excitation
    from piezodob.experiments.runner import reference_of
    from piezodob.sim.reference import TriangleScan

    scan = TriangleScan(30e-6, 270e-6, period=1.0, smoothing=0.1)
    _, P = _excitation(scan, 5.0, 1e-3, 150.0, seed=1)
    assert P == 1000
    data = load_scenario("staircase").timed(False)
    _, P = _excitation(reference_of(data), data["duration"], 1e-3, 150.0, seed=1)
    assert P == 400


# ---- the fit behind identify_loop: exact in its class, G(1) = 1 a constraint, the
# lines weighted by the run's reference (docs/theory.md §15, "Which lines matter") ----

def _lines(Ts: float, df: float, f_max: float) -> np.ndarray:
    return np.arange(1, int(f_max / df) + 1) * df


def test_the_weighted_fit_is_exact_in_its_class_and_keeps_g1_equal_1() -> None:
    """H = z^-1 B / A with B(1) = A(1): the weighted residual vanishes at the true
    coefficients whatever the (positive) weights, so the least squares recover them; the
    constraint B(1) = A(1) holds to rounding."""
    from piezodob.experiments.feedforward import _fit_sk

    Ts = 1e-3
    a = np.poly([0.8, 0.5 + 0.3j, 0.5 - 0.3j]).real
    b = np.array([0.6, -0.25, 0.0])
    b[2] = np.sum(a) - b[0] - b[1]  # G(1) = 1
    f = _lines(Ts, 2.5, 150.0)
    q = np.exp(-2j * np.pi * f * Ts)
    H = q * np.polyval(b[::-1], q) / np.polyval(a[::-1], q)
    weights = np.random.default_rng(3).uniform(0.01, 1.0, f.size)
    bf, af = _fit_sk(f, H, Ts, 3, 2, 1, weight=weights)
    np.testing.assert_allclose(af, a, atol=1e-9)
    np.testing.assert_allclose(bf, b, atol=1e-9)
    assert abs(np.sum(bf) - np.sum(af)) < 1e-14


def test_g1_is_a_constraint_of_the_fit_even_where_the_data_break_it() -> None:
    """A response with a 1 % gain error at low frequency (outside the class G(1) = 1):
    the fit still has G(1) = 1 to rounding (b_m is eliminated, not rescaled after)."""
    from piezodob.experiments.feedforward import _fit_sk

    Ts = 1e-3
    a = np.array([1.0, -1.2, 0.36])  # a double pole at 0.6
    b = np.array([np.sum(a)])
    f = _lines(Ts, 2.5, 150.0)
    q = np.exp(-2j * np.pi * f * Ts)
    G = q * b[0] / np.polyval(a[::-1], q)
    H = G * (1.0 + 0.01 / (1.0 + (f / 20.0) ** 2))  # the gain 1 % high at low frequency
    bf, af = _fit_sk(f, H, Ts, 2, 1, 1)
    assert abs(np.sum(bf) - np.sum(af)) < 1e-14
    assert np.all(np.abs(np.roots(af)) < 1.0)


def test_line_weights_are_the_reference_amplitude_per_line() -> None:
    """Two sines on bins of the run's DFT (5 Hz, 2 um; 20 Hz, 0.5 um): |R| = N a / 2 in
    their bins, nothing elsewhere, so the weights are 1 and 0.25 at their lines and the
    floor at every other."""
    from piezodob.experiments.feedforward import _WEIGHT_FLOOR, _line_weights
    from piezodob.sim.reference import MultiSine

    Ts, duration = 1e-3, 1.999  # 2000 samples: bins every 0.5 Hz
    ref = MultiSine(50e-6, np.array([2e-6, 0.5e-6]), 2 * np.pi * np.array([5.0, 20.0]),
                    np.array([0.3, 1.1]))
    f = _lines(Ts, 2.5, 150.0)
    w = _line_weights(ref, duration, Ts, f)
    want = np.full(f.size, _WEIGHT_FLOOR)
    want[np.isclose(f, 5.0)] = 1.0
    want[np.isclose(f, 20.0)] = 0.25
    np.testing.assert_allclose(w, want, rtol=1e-9, atol=1e-9)


def test_reference_weighting_recovers_the_linear_open_loop_too(linear_bench) -> None:
    """The loop in the model class: the weighted, constrained fit is exact as the
    uniform one is (the weights move no minimiser of a zero residual), G(1) = 1 without
    a rescaling, the order the true one (the fewest parameters within 5 %)."""
    bench, hyst = linear_bench
    ident = identify_loop(bench, hyst, "ff", reference=STEPS, duration=DURATION,
                          weighting="reference")
    want = _zoh_model(bench)
    f = ident.f_hz
    rel = np.abs(ident.model.frequency_response(f) / want.frequency_response(f) - 1.0)
    assert np.max(rel) < 1e-6
    assert ident.model.dc_gain == pytest.approx(1.0, rel=1e-12)
    assert ident.validation_weighted < 1e-6
    assert ident.weights is not None and np.max(ident.weights) == 1.0


def test_an_unknown_weighting_is_refused_naming_it() -> None:
    with pytest.raises(ParameterError, match=r"weighting.*'flat'"):
        FeedforwardSpec("inverse-dynamics", weighting="flat")
    sc = load_scenario("staircase")
    with pytest.raises(ScenarioError, match="weighting"):
        apply_overrides(sc, ["feedforward.kind=inverse-dynamics",
                             "feedforward.weighting=flat"])
    ok = apply_overrides(sc, ["feedforward.kind=inverse-dynamics",
                              "feedforward.weighting=reference"])
    assert ok.feedforward is not None and ok.feedforward.weighting == "reference"
