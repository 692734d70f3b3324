"""Gain tuning: the optimiser core on problems with known answers, the cost, the search
space, bad input, and ``tune`` / ``piezodob tune`` on a short real scenario."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from piezodob.cli import main
from piezodob.errors import ParameterError
from piezodob.experiments.config import ScenarioError, load_scenario
from piezodob.experiments.gains import GainSpec, gain_specs
from piezodob.studies.evaluate import Evaluation, TrackingSetup, Variant
from piezodob.studies.tuning import (
    DIVERGED_COST,
    PENALTY_SCALE,
    CostModel,
    ParamSpace,
    default_variants,
    gains_toml,
    load_variants,
    optimise,
    population_size,
    read_gains_file,
    resolve_params,
    shipped_gains,
    tune,
    variants_from_spread,
)


# ---- the optimiser core on a first-order loop with a closed-form optimum ----------------
def _lqr_cost(K: float, a: float, b: float, r: float) -> float:
    """sum_k x_k^2 + r u_k^2 of x+ = a x + b u, u = -K x, x_0 = 1 (inf if unstable)."""
    p = a - b * K
    return (1.0 + r * K * K) / (1.0 - p * p) if abs(p) < 1.0 else math.inf


def _dare_gain(a: float, b: float, r: float) -> float:
    """The scalar discrete Riccati equation's optimal gain (closed form)."""
    # P = 1 + a^2 P - (a b P)^2 / (r + b^2 P)  <=>  b^2 P^2 + (r - a^2 r - b^2) P - r = 0
    A, B, C = b * b, r - a * a * r - b * b, -r
    P = (-B + math.sqrt(B * B - 4 * A * C)) / (2 * A)
    return a * b * P / (r + b * b * P)


def test_optimiser_finds_the_lqr_gain_of_a_first_order_loop() -> None:
    a, b, r = 0.98, 0.05, 0.1  # a slow sampled first-order plant
    K_star = _dare_gain(a, b, r)
    space = ParamSpace((GainSpec("K", 0.1, 100.0, True, "", "feedback gain"),))

    def cost(U: np.ndarray) -> np.ndarray:
        return np.array([min(_lqr_cost(space.to_gains(u)["K"], a, b, r), 1e9) for u in U])

    opt = optimise(cost, 1, 400, seed=3)
    K = space.to_gains(opt.u)["K"]
    # the cost is flat near its minimum (quadratic): 1e-6 relative in J is ~1e-3 in K
    assert K == pytest.approx(K_star, rel=2e-3)
    assert opt.cost == pytest.approx(_lqr_cost(K_star, a, b, r), rel=1e-6)
    assert opt.evaluations <= 400
    assert list(opt.history) == sorted(opt.history, reverse=True)  # best so far


def test_optimiser_respects_bounds_and_is_deterministic() -> None:
    seen: list[np.ndarray] = []

    def cost(U: np.ndarray) -> np.ndarray:  # minimum outside the cube, at (-1, 2)
        seen.append(U.copy())
        return (U[:, 0] + 1.0) ** 2 + (U[:, 1] - 2.0) ** 2

    a = optimise(cost, 2, 1000, seed=7)
    pts = np.concatenate(seen)
    assert pts.min() >= 0.0 and pts.max() <= 1.0
    assert a.u == pytest.approx([0.0, 1.0], abs=5e-3)  # the corner nearest (-1, 2)
    seen.clear()
    b = optimise(cost, 2, 1000, seed=7)
    assert np.array_equal(a.u, b.u) and a.history == b.history
    assert a.evaluations == b.evaluations == 1000


def test_optimiser_budget_below_one_population() -> None:
    with pytest.raises(ParameterError, match="smaller than one population of 30"):
        optimise(lambda U: U[:, 0], 3, 29)


def test_param_space_log_and_linear_maps() -> None:
    space = ParamSpace((GainSpec("g", 1.0, 100.0, True, "", ""),
                        GainSpec("h", -1.0, 3.0, False, "", "")))
    assert space.to_gains(np.array([0.5, 0.25])) == pytest.approx({"g": 10.0, "h": 0.0})
    assert space.to_unit({"g": 10.0, "h": 0.0}) == pytest.approx([0.5, 0.25])
    g = space.to_gains(np.array([1.7, -0.2]))  # outside the cube: clipped to the bounds
    assert g == {"g": 100.0, "h": -1.0}


# ---- cost ---------------------------------------------------------------------------------
def _ev(rms: list[float], rate: list[float], sat: list[int], div: list[bool],
        windows: dict[str, list[float]] | None = None) -> Evaluation:
    arr = np.array
    return Evaluation(arr(rms), arr(rms), arr(rate), arr(sat), arr(div),
                      {k: arr(v) for k, v in (windows or {}).items()}, None)  # type: ignore


def test_cost_penalties_and_divergence() -> None:
    cm = CostModel(rate_max=100.0, n_ticks=1000)
    J = cm(_ev([1e-8, 1e-8, 1e-8, 1e-8, math.nan], [100.0, 200.0, 50.0, 50.0, 50.0],
               [0, 0, 100, 0, 0], [False, False, False, True, False]))
    assert J[0] == pytest.approx(1e-8)  # within the rate budget: the error alone
    assert J[1] == pytest.approx(1e-8 + PENALTY_SCALE * 1.0)  # twice the budget
    assert J[2] == pytest.approx(1e-8 + PENALTY_SCALE * 10.0 * 0.1)  # 10 % saturated
    assert J[3] == DIVERGED_COST and J[4] == DIVERGED_COST


def test_cost_pools_windows_by_length() -> None:
    cm = CostModel(rate_max=1.0, n_ticks=10, weights=(1.0, 3.0))
    J = cm(_ev([9e-9], [0.0], [0], [False], {"a": [2e-9], "b": [4e-9]}))
    assert J[0] == pytest.approx(1e-9 * math.sqrt((1 * 4 + 3 * 16) / 4))


# ---- search space and bad input -----------------------------------------------------------
def test_resolve_params_defaults_and_errors() -> None:
    assert resolve_params("adrc-ff").names == tuple(s.name for s in gain_specs("adrc-ff"))
    sp = resolve_params("dob-smc", ["lam", "L"], {"lam": "50:800"})
    assert sp.names == ("lam", "L") and (sp.specs[0].lo, sp.specs[0].hi) == (50.0, 800.0)
    with pytest.raises(ParameterError, match=r"unknown parameter 'lamda' of dob-smc; "
                       r"allowed: lam, eta1"):
        resolve_params("dob-smc", ["lamda"])
    with pytest.raises(ParameterError, match="empty"):
        resolve_params("dob-smc", ["lam"], {"lam": "5:5"})
    with pytest.raises(ParameterError, match="inverted"):
        resolve_params("dob-smc", ["lam"], {"lam": "800:50"})
    with pytest.raises(ParameterError, match="log scale"):
        resolve_params("dob-smc", ["lam"], {"lam": "0:50"})
    with pytest.raises(ParameterError, match="no tunable gains"):
        resolve_params("ff")
    with pytest.raises(ParameterError, match="unknown controller"):
        resolve_params("pdi")


@pytest.mark.parametrize(("argv", "message"), [
    (["--controller", "dob-smc", "--params", "lam,foo"], "allowed: lam, eta1"),
    (["--controller", "dob-smc", "--params", "lam", "--bounds", "lam=9:3"], "inverted"),
    (["--controller", "dob-smc", "--params", "lam", "--bounds", "lam=3:3"], "empty"),
    (["--controller", "dob-smc", "--budget", "10"], "smaller than one population"),
    (["--controller", "nope"], "unknown controller 'nope'"),
    (["--controller", "adrc-ff", "--robust", "/no/such.toml"], "cannot read"),
])
def test_cli_tune_bad_input_exits_2(argv: list[str], message: str,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["tune", "sine", *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_variants_file(tmp_path: pytest.TempPathFactory) -> None:
    p = tmp_path / "v.toml"  # type: ignore[operator]
    p.write_text("[[variant]]\nm = 1.2\ndelay = true\n[[variant]]\nnoise = 2\n")
    assert load_variants(p) == (Variant(m=1.2, delay=True), Variant(noise=2.0))
    p.write_text("[[variant]]\nm = -1\n")
    with pytest.raises(ScenarioError, match=r"variant\[0\]\.m.*number in \[0.001, 1000\]"):
        load_variants(p)
    p.write_text("[[variant]]\nmass = 1\n")
    with pytest.raises(ScenarioError, match="unknown"):
        load_variants(p)


@pytest.mark.parametrize(("text", "match"), [
    ("[[variant]]\nm = 1e300\n", r"'variant\[0\]\.m': expected a number in \[0.001, 1000\]"),
    ("[[variant]]\nnoise = 1e9\n", r"'variant\[0\]\.noise': expected a number in \[0, 1000\]"),
    ("[[variant]]\n" * 257, r"key 'variant': 257 \[\[variant\]\] tables; at most 256"),
    ("", "the spread sets no parameter"),  # neither form: an empty spread
    ("m = { dist = 'uniform', lo = 1.0, hi = 1e12 }", "outside its allowed range"),
])
def test_absurd_or_empty_robust_sets_are_refused(tmp_path, text, match) -> None:
    """Before: run with overflow warnings (a huge m) or on 16 copies of the nominal
    bench (an empty file)."""
    p = tmp_path / "v.toml"
    p.write_text(text)
    with pytest.raises(ScenarioError, match=match) as err:
        load_variants(p)
    assert str(p) in str(err.value) and "\n" not in str(err.value)


def test_variant_multipliers_are_bounded() -> None:
    with pytest.raises(ParameterError, match=r"variant m = 1e\+300: .* \[0.001, 1000\]"):
        Variant(m=1e300)
    with pytest.raises(ParameterError, match="at most 256"):
        tune(None, "smc1", robust=[Variant()] * 257)  # type: ignore[arg-type]


@pytest.mark.parametrize("seed", ["4294967296", str(10**40)])
def test_tune_refuses_a_seed_beyond_numpys_range(tmp_path, capsys, seed) -> None:
    """Before: an internal error from numpy ('Seed must be between 0 and 2**32 - 1')."""
    from piezodob.cli import main

    assert main(["tune", "sine", "--controller", "smc1", "--quick", "--budget", "30",
                 "--seed", seed, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("piezodob: error: --seed must be in [0, 2**32 - 1]"), err
    assert len(err) < 200
    with pytest.raises(ParameterError, match=r"seed must be an integer in \[0, 2\*\*32 - 1\]"):
        tune(None, "smc1", seed=int(seed))  # type: ignore[arg-type]
    assert len(default_variants("delay-mck")) == 10
    with pytest.raises(ParameterError, match="built-in: default, delay-mck"):
        default_variants("wild")


def test_variants_from_a_spread_like_object() -> None:
    from types import SimpleNamespace

    class FakeSpread:
        def samples(self, seed: int, indices: range) -> list[SimpleNamespace]:
            return [SimpleNamespace(variant=Variant(m=1.0 + 0.01 * i + seed), seed=None)
                    for i in indices]

    vs = variants_from_spread(FakeSpread(), 4, seed=1)
    assert [v.m for v in vs] == pytest.approx([2.0, 2.01, 2.02, 2.03])
    with pytest.raises(ParameterError, match="n must be"):
        variants_from_spread(FakeSpread(), 0)


def test_gains_toml_round_trip(tmp_path: pytest.TempPathFactory) -> None:
    tables = {"dob-smc": {"lam": 1 / 3, "L": 123.456789012345678}, "adrc-ff": {"omega_c": 400.0}}
    p = tmp_path / "g.toml"  # type: ignore[operator]
    p.write_text(gains_toml(tables, ["made by: a test"]))
    assert read_gains_file(p) == tables  # exact floats
    p.write_text("[gains.dob-smc]\nlamda = 3\n")
    with pytest.raises(ScenarioError, match="unknown gain"):
        read_gains_file(p)
    # a gains file's table is checked by the scenario's check (one function, one message)
    p.write_text("[gains.lqr]\nk = 1.0\n")
    with pytest.raises(ScenarioError, match=r"table \[gains.lqr\]: unknown controller 'lqr'"):
        read_gains_file(p)
    p.write_text("[gains]\nsmc = 3.0\n")
    with pytest.raises(ScenarioError, match=r"key 'gains.smc': expected a table of gains"):
        read_gains_file(p)


def test_shipped_gains_cover_the_controllers_with_gains() -> None:
    from piezodob.experiments.registry import CONTROLLERS

    tables = shipped_gains()
    for c in tables:
        for name, value in tables[c].items():
            spec = next(s for s in gain_specs(c) if s.name == name)
            assert spec.lo <= value <= spec.hi
    missing = {c for c in CONTROLLERS if gain_specs(c)} - set(tables)
    assert not missing, f"no shipped gains for {missing}: rerun benchmarks/tune_shipped.py"


# ---- tune on a short real scenario --------------------------------------------------------
@pytest.fixture(scope="module")
def sine_quick() -> TrackingSetup:
    return TrackingSetup.from_scenario(load_scenario("sine"), quick=True)


def test_tune_improves_on_the_defaults_within_bounds(sine_quick: TrackingSetup) -> None:
    bounds = {"omega_c": (100.0, 600.0)}
    res = tune(sine_quick, "adrc-ff", budget=population_size(2) * 3, seed=1, bounds=bounds)
    # the defaults (150, 750) are in the initial population: never worse
    assert res.cost <= res.default_cost
    assert res.cost < 0.5 * res.default_cost  # the defaults are far from optimal here
    assert 100.0 <= res.gains["omega_c"] <= 600.0
    lo, hi = next((s.lo, s.hi) for s in gain_specs("adrc-ff") if s.name == "omega_o")
    assert lo <= res.gains["omega_o"] <= hi
    assert len(res.history) == 3 and res.evaluations == 3 * population_size(2)
    assert res.metrics["nominal"]["rms_error_um"] == pytest.approx(res.cost * 1e6)
    for name, d in res.sensitivity.items():  # the sweep passes through the optimum
        i = d["values"].index(res.gains[name])
        assert d["costs"][i] == pytest.approx(res.cost, rel=1e-12)
    # same seed, same result (bit for bit), whatever the threads
    again = tune(sine_quick, "adrc-ff", budget=population_size(2) * 3, seed=1, bounds=bounds,
                 threads=1, sensitivity=False)
    assert again.gains == res.gains and again.history == res.history


def test_shipped_gains_do_not_diverge_with_delay_and_mck(sine_quick: TrackingSetup) -> None:
    from piezodob.studies.evaluate import evaluate

    variants = default_variants("delay-mck")
    for c, g in shipped_gains().items():
        ev = evaluate(sine_quick, c, [g] * len(variants), list(variants))
        assert not ev.diverged.any(), c
        assert np.all(np.isfinite(ev.rms_error)), c
        if not g:  # an empty table ships the defaults
            continue
        # where the defaults stay within 1 um on this set (the sine's amplitude is tens
        # of um), so do the shipped gains; where they do not (the reduced-order laws
        # chatter at several um with an unannounced delay; their shipped gains are
        # chosen on the nominal bench, docs/user-guide "Shipped tuned gains"), the
        # shipped gains' P95 over the set grows by at most tune_shipped's bound, 1.5x
        d = evaluate(sine_quick, c, [{}] * len(variants), list(variants)).rms_error
        if d.max() < 1e-6:
            assert ev.rms_error.max() < 1e-6, c
        else:
            assert np.percentile(ev.rms_error, 95) <= 1.5 * np.percentile(d, 95), c


def test_cli_tune_then_simulate_with_the_file(tmp_path: pytest.TempPathFactory,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "t"  # type: ignore[operator]
    assert main(["tune", "sine", "--quick", "--controller", "adrc-ff", "--budget", "20",
                 "--out", str(out), "--json"]) == 0
    tuned = json.loads(capsys.readouterr().out)
    for f in ("adrc-ff.toml", "tune.json", "table.md", "convergence.png", "sensitivity.png",
              "report.html"):
        assert (out / f).is_file()
    assert (out / "adrc-ff.toml").read_text().startswith("# made by: piezodob tune sine")
    assert main(["simulate", "sine", "--quick", "--controller", "adrc-ff", "--gains",
                 str(out / "adrc-ff.toml"), "--json"]) == 0
    sim = json.loads(capsys.readouterr().out)
    rms = sim["scenarios"]["sine"]["controllers"]["adrc-ff"]["rms_error_um"]
    # the batch's in-kernel metrics and the traced run are the same ticks
    assert rms == pytest.approx(tuned["metrics"]["nominal"]["rms_error_um"], rel=1e-9)
    # a file without the controller asked for: one-line error, exit 2
    assert main(["simulate", "sine", "--quick", "--controller", "pid-ff", "--gains",
                 str(out / "adrc-ff.toml")]) == 2
    assert "no [gains.pid-ff] table" in capsys.readouterr().err


def test_ratio_limit_penalises_a_p95_above_the_nominal_multiple(monkeypatch) -> None:
    """The robust objective with ``ratio_limit``: P95 + RATIO_WEIGHT * max(0, P95 - r J_0),
    J_0 the first (nominal) variant's cost; the plain P95 otherwise."""
    import piezodob.studies.tuning as tuning_mod
    from piezodob.studies.evaluate import Variant

    J = np.array([[1.0, 1.5, 3.0], [1.0, 1.5, 1.9]])

    class _Model:
        diverged_cost = 100.0

        def __call__(self, ev: object) -> np.ndarray:
            return J

    monkeypatch.setattr(tuning_mod, "evaluate", lambda *a, **k: None)
    args = (None, "x", [{}, {}], [Variant()] * 3, _Model(), None)
    plain = tuning_mod._costs(*args)[0]
    np.testing.assert_allclose(plain, np.percentile(J, 95, axis=1), rtol=1e-15)
    limited = tuning_mod._costs(*args, 2.0)[0]
    p95 = np.percentile(J, 95, axis=1)
    np.testing.assert_allclose(limited, [p95[0] + tuning_mod.RATIO_WEIGHT * (p95[0] - 2.0), p95[1]],
                               rtol=1e-15)
    with pytest.raises(ParameterError, match="ratio_limit must be a number >= 1"):
        tune(TrackingSetup.__new__(TrackingSetup), "adrc-ff", ratio_limit=0.5)
