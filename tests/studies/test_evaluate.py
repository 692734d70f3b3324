"""The evaluation layer of tuning and Monte Carlo: declared gains, scenario gains,
true-plant variants, and batch runs that equal single runs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from piezodob.errors import ParameterError
from piezodob.experiments.bench import bench_from, scaled_plant
from piezodob.experiments.config import ScenarioError, apply_overrides, gains_for, parse_scenario
from piezodob.experiments.gains import check_gains, gain_specs
from piezodob.experiments.metrics import tracking_metrics
from piezodob.experiments.registry import CONTROLLERS, build_controller, default_gains
from piezodob.hysteresis import BoucWenHysteresis, fit_pi
from piezodob.hysteresis.signals import decreasing_triangle
from piezodob.plants.piezo import PiezoActuator
from piezodob.studies.evaluate import TrackingSetup, Variant, evaluate


@pytest.fixture(scope="module")
def model():
    """The identified 10-operator PI model of the default Bouc–Wen actuator."""
    _, v = decreasing_triangle(-20.0, 120.0, 4, 2.0, 1e-3)
    return fit_pi(v, BoucWenHysteresis().apply(v), 10).model


def _scenario(**extra: object):
    data = {"name": "t", "kind": "tracking", "duration": 1.5, "controllers": ["pid-ff"],
            "reference": {"offset_um": 150.0, "amplitudes_um": [120.0], "omegas": [3.0]},
            "force": {"magnitude_n": 3.0, "t_on": 0.8, "rise_time": 0.05},
            "windows": {"late": [0.7, 1.5]}}
    data.update(extra)
    return parse_scenario(data, "<test>")


def test_every_controller_declares_gains_with_defaults(model) -> None:
    for name in CONTROLLERS:
        specs = gain_specs(name)
        defaults = default_gains(name, model)
        assert set(defaults) == {s.name for s in specs}
        for s in specs:
            assert s.lo < s.hi
            if s.log:
                assert s.lo > 0
        # the defaults, given explicitly, build the same controller
        a = build_controller(name, model, gains=defaults).params()
        np.testing.assert_array_equal(a, build_controller(name, model).params())


def test_unknown_gain_names_the_key_and_the_allowed() -> None:
    with pytest.raises(ScenarioError, match=r"unknown gain 'omega' for adrc-ff; allowed: "
                       r"omega_c, omega_o"):
        check_gains("adrc-ff", {"omega": 1.0}, "here")
    with pytest.raises(ScenarioError, match="gain 'lam': expected a finite number"):
        check_gains("smc", {"lam": math.nan}, "here")
    with pytest.raises(ParameterError, match="unknown controller 'lqr'"):
        gain_specs("lqr")


def test_scenario_gain_tables_override_flat_keys() -> None:
    sc = _scenario(gains={"lam": 300.0, "mdob-smc": {"lam": 400.0, "gamma": 10.0},
                          "adrc-ff": {"omega_o": 900.0}})
    assert gains_for(sc.data, "smc") == {"lam": 300.0}
    assert gains_for(sc.data, "mdob-smc") == {"lam": 400.0, "gamma": 10.0}
    assert gains_for(sc.data, "adrc-ff") == {"omega_o": 900.0}
    assert gains_for(sc.data, "pid-ff") == {}
    sc2 = apply_overrides(sc, ["gains.adrc-ff.omega_c=250"])
    assert gains_for(sc2.data, "adrc-ff") == {"omega_o": 900.0, "omega_c": 250.0}
    with pytest.raises(ScenarioError, match=r"\[gains.adrc-ff\]: unknown gain 'lam'"):
        apply_overrides(sc, ["gains.adrc-ff.lam=3"])
    with pytest.raises(ScenarioError, match=r"table \[gains.lqr\]: unknown controller"):
        _scenario(gains={"lqr": {"k": 1.0}})


def test_plant_section_and_variants_scale_the_true_plant() -> None:
    b = bench_from({}, {"m": 3.0, "k": 60000.0, "hysteresis_scale": 1.1, "creep": False})
    ref = PiezoActuator()
    assert (b.plant.m, b.plant.c, b.plant.k, b.plant.creep) == (3.0, 3000.0, 60000.0, None)
    assert b.plant.hysteresis.d_p == pytest.approx(1.1 * ref.hysteresis.d_p, rel=1e-15)
    assert b.plant.hysteresis.A == pytest.approx(1.1 * ref.hysteresis.A, rel=1e-15)
    assert scaled_plant(ref) is ref
    p = scaled_plant(ref, m=1.2, creep=0.5)
    assert p.m == pytest.approx(2.4) and p.creep.c == tuple(0.5 * c for c in ref.creep.c)
    with pytest.raises(ParameterError, match="variant m"):
        Variant(m=0.0)
    with pytest.raises(ParameterError, match="variant noise"):
        Variant(noise=-1.0)
    with pytest.raises(ScenarioError, match=r"plant\.m"):
        _scenario(plant={"m": -1.0})


@pytest.mark.parametrize("name", ["pid-ff", "mdob-smc"])
def test_batch_runs_equal_single_runs(model, name: str) -> None:
    setup = TrackingSetup.from_scenario(_scenario(), model=model)
    variants = [Variant(), Variant(m=1.2, c=0.8, k=1.1, hysteresis=1.03, noise=2.0,
                                   delay=True), Variant(creep=0.0, noise=0.0)]
    gains = [None, {}, default_gains(name, model)]
    seeds = [0, 7, 3]
    ev = evaluate(setup, name, gains, variants, seeds, threads=2)
    assert ev.rms_error.shape == (3,) and not ev.diverged.any()
    for i in range(3):
        res = setup.run(name, gains[i], variants[i], seeds[i])
        m = tracking_metrics(res, setup.windows, 1.0)
        # the same trace; only the order of the error sum differs (in-kernel vs numpy)
        assert ev.rms_error[i] * 1e6 == pytest.approx(m["rms_error_um"], rel=1e-12)
        assert ev.max_error[i] * 1e6 == m["max_error_um"]
        assert ev.windows["late"][i] * 1e6 == pytest.approx(
            m["windows"]["late"]["rms_error_um"], rel=1e-12)
    # the variants really change the runs
    assert len(set(ev.rms_error.tolist())) == 3


def test_evaluate_checks_lengths(model) -> None:
    setup = TrackingSetup.from_scenario(_scenario(), model=model)
    with pytest.raises(ParameterError, match="seeds has 2 entries; there are 3 runs"):
        evaluate(setup, "ff", [{}, {}, {}], seeds=[0, 1])


def test_scenarios_express_references_and_forces() -> None:
    from piezodob.experiments.runner import force_of, reference_of
    from piezodob.plants.forces import SineForce
    from piezodob.sim.reference import MultiSine, StepSequence, TriangleScan

    tri = _scenario(reference={"kind": "triangle", "low_um": 30.0, "high_um": 270.0,
                               "period": 2.0, "smoothing": 0.2},
                    force={"kind": "sine", "amplitude_n": 1.0, "frequency_hz": 5.0})
    r = reference_of(tri.data)
    assert isinstance(r, TriangleScan) and r.peak_to_peak == pytest.approx(240e-6)
    f = force_of(tri.data)
    assert isinstance(f, SineForce) and (f.amplitude, f.frequency_hz) == (1.0, 5.0)
    st = _scenario(reference={"kind": "steps", "levels_um": [50.0, 200.0], "dwell": 0.5,
                              "rise_time": 0.1})
    assert isinstance(reference_of(st.data), StepSequence)
    ms = _scenario(reference={"offset_um": 100.0, "amplitudes_um": [10.0, 5.0],
                              "omegas": [3.0, 30.0], "phases": [0.0, 1.0]})
    m = reference_of(ms.data)
    assert isinstance(m, MultiSine) and m.phases.tolist() == [0.0, 1.0]
    for bad, match in [
        ({"kind": "triangle", "low_um": 3.0, "high_um": 2.0, "period": 1.0},
         r"reference\.low_um' must be < reference\.high_um"),
        ({"kind": "steps", "levels_um": [1.0]}, r"missing key 'reference\.dwell'"),
        ({"kind": "triangle", "low_um": 0.0, "high_um": 2.0, "period": 1.0, "omegas": [1.0]},
         r"'reference\.omegas' does not apply to reference kind 'triangle'"),
        ({"kind": "spiral"}, r"reference\.kind': expected one of multisine, triangle, steps"),
    ]:
        with pytest.raises(ScenarioError, match=match):
            _scenario(reference=bad)
    with pytest.raises(ScenarioError, match=r"missing key 'force\.frequency_hz'"):
        _scenario(force={"kind": "sine", "amplitude_n": 1.0})


@pytest.mark.parametrize("name", ["../../x", "/tmp/x", "a/b", ".hidden", "", "x" * 65,
                                  "a\\b", "ok name", "é"])
def test_scenario_names_cannot_escape_the_output_directory(name: str) -> None:
    with pytest.raises(ScenarioError, match="key 'name': expected"):
        _scenario(name=name)


def test_per_run_arguments_accept_arrays_and_reject_junk(model) -> None:
    from piezodob.errors import PiezodobTypeError

    setup = TrackingSetup.from_scenario(  # a window within the run (the loop checks it)
        _scenario(duration=0.6, windows={"late": [0.0, 0.6]}), model=model)
    ev = evaluate(setup, "ff", seeds=np.arange(3))
    assert ev.rms_error.shape == (3,)
    with pytest.raises(PiezodobTypeError, match=r"gains\[0\] must be a mapping"):
        evaluate(setup, "pid-ff", gains=["kp"])
    with pytest.raises(ScenarioError, match="gain 'lam': expected a finite number"):
        check_gains("smc", {"lam": 10**400}, "here")
    with pytest.raises(ParameterError, match="variant noise"):
        Variant(noise=10**400)


def test_gain_signs_are_checked_when_the_scenario_is_parsed() -> None:
    with pytest.raises(ScenarioError, match=r"\[gains.smc\]: gain 'lam' must be > 0"):
        _scenario(gains={"smc": {"lam": -5.0}})
    with pytest.raises(ScenarioError, match=r"gain 'eta2' must be >= 0"):
        _scenario(gains={"dob-smc": {"eta2": -1.0}})
    assert gains_for(_scenario(gains={"dob-smc": {"eta2": 0.0}}).data, "dob-smc") == {
        "eta2": 0.0}


def test_gains_the_constructor_rejects_are_refused_when_the_scenario_is_parsed() -> None:
    """Issue 11: a gain valid alone but not with the bench (``L * Ts < 1`` for the
    forward-Euler observer) is refused when the scenario is read, naming the controller
    and the period, not after the identification."""
    with pytest.raises(ScenarioError, match=r"<test>: controller 'mdob-smc' with its gains "
                       r"\(Ts = 0.001 s\): L = 2000.0 is too large for Ts = 0.001"):
        _scenario(controllers=["mdob-smc"], gains={"mdob-smc": {"L": 2000.0}})
    # the same gain is valid with a shorter period
    _scenario(controllers=["mdob-smc"], gains={"mdob-smc": {"L": 2000.0}},
              bench={"Ts": 2e-4})
    with pytest.raises(ScenarioError, match=r"controller 'mdob-smc1' with its gains"):
        _scenario(controllers=["mdob-smc1"], gains={"mdob-smc1": {"L": 4000.0}})


def test_a_scenario_with_feedforward_is_refused_by_the_studies() -> None:
    """tune, montecarlo and learn build their runs through TrackingSetup: a scenario's
    [feedforward] (which only simulate and reproduce apply) is refused there, not
    silently dropped."""
    import copy

    from piezodob.errors import ScenarioError
    from piezodob.experiments.config import load_scenario, parse_scenario
    from piezodob.studies.evaluate import TrackingSetup

    data = copy.deepcopy(load_scenario("staircase").data)
    data["feedforward"] = {"kind": "inverse-dynamics"}
    sc = parse_scenario(data, "<test>")
    with pytest.raises(ScenarioError, match=r"\[feedforward\] shapes the reference"):
        TrackingSetup.from_scenario(sc, quick=True)
