"""Delay compensation that helps (issue 26 item 4; ``docs/theory.md`` §7.5).

Theory first: on the nominal linear second-order plant, exact ZOH, no noise and no
disturbance, the full-order law told of its one sample of delay and compensating it
(the one-step ZOH predictor of ``pzd_law_smc.h``) runs the delay-free loop one sample
later, exactly (up to rounding); a law told but not compensating runs its delay-0 law,
bit for bit.  Then the measured target on the bench: told <= untold, with the same
gains (and with the told defaults), for every built-in controller on ``sine``,
``staircase`` and ``force-dob-on`` (quick settings, the bench's one-sample delay
applied, three noise seeds), but ``smc1``: without an observer its Smith predictor
restores the delay-free loop, whose disturbance response (derived in theory.md 7.5 and
checked here on the exact first-order plant) is the delay-free one times at most
``max |(z^2 - q z - (a - q)) / (z (z - a))|`` (1.46, the plant's open-loop pole in the
disturbance path), and the delay-free loop itself tracks worse on this bench than the
delayed one (the untold loop's ringing works as a dither on the hysteresis residual):
with the identified model as the true hysteresis told beats untold on ``sine`` and
``staircase``; on the bench told stays within that bound of the delay-free loop and
keeps its margins (better on the worst +-20 % corner).
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest
from scipy import signal

from piezodob.control import PiezoSMC, PiezoSMC1
from piezodob.control.guard import Guard
from piezodob.control.piezo_smc import COMPENSATED_MODES, nominal_zoh
from piezodob.control.velocity import OracleVelocity
from piezodob.errors import PiezodobTypeError
from piezodob.experiments.bench import bench_from, scaled_plant
from piezodob.experiments.config import load_scenario
from piezodob.experiments.gains import gain_specs
from piezodob.experiments.metrics import tracking_metrics
from piezodob.experiments.registry import build_controller
from piezodob.experiments.runner import force_of, model_for, reference_of
from piezodob.hysteresis import PrandtlIshlinskii
from piezodob.sim import simulate

M, C, K, TS = 2.0, 3000.0, 70000.0, 1e-3
W = 3.0e-6
LINEAR = PrandtlIshlinskii([0.0], [W])  # x = 3 um/V, exactly invertible
NO_GUARD = Guard(enabled=False)
CONTROLLERS = ("pid-ff", "smc", "dob-smc", "mdob-smc", "adrc-ff", "adrc1-ff", "smc1",
               "dob-smc1", "mdob-smc1")


def _run_nominal(ctrl, delay: int, ref: float, n: int) -> np.ndarray:
    """The exact ZOH second-order plant ``m x'' + c x' + k x = u`` (``u = k W v``; the
    Ad, Bd of scipy's ``expm`` through :func:`piezodob.discrete.zoh`) from rest against
    ``ctrl`` (oracle velocity), ``delay`` samples of computation delay; the samples."""
    ad, bd = nominal_zoh(M, C, K, TS)
    Ad, Bd = ad.reshape(2, 2), bd
    s = ctrl.initial_state()
    x = np.zeros(2)
    pending = 0.0
    out = []
    u = np.empty(1)
    sig = np.empty(len(ctrl.signal_names))
    for k in range(n):
        ctrl.step(s, k, np.array([x[0], 1.0]), np.array([[ref], [0.0], [0.0]]),
                  np.array([x[0], x[1], 0.0]), u, sig)
        force = K * W * float(u[0])
        if delay:
            force, pending = pending, force
        out.append(x[0])
        x = Ad @ x + Bd * force
    return np.array(out)


@pytest.mark.parametrize("mode", ["smc", "dob-smc", "mdob-smc"])
def test_the_predictor_runs_the_delay_free_loop_one_sample_later(mode: str) -> None:
    # nominal plant, no disturbance: the ZOH predictor is exact, so with the delay the
    # command computed at t_k is the delay-free one for the state at t_{k+1}; the
    # observer (d = 0 to its Euler error) and the switching term see the same inputs.
    # Reference: the delay-free loop written independently (delay 0, no delay).
    kw = dict(mode=mode, guard=NO_GUARD, velocity=OracleVelocity(), L=1e-9, gamma=1e-12)
    free = _run_nominal(PiezoSMC(LINEAR, **kw), 0, 50e-6, 300)
    told = _run_nominal(PiezoSMC(LINEAR, delay=1, compensate=True, **kw), 1, 50e-6, 301)
    # the told loop waits out period 0 at rest, then runs one sample late
    assert np.max(np.abs(free)) > 40e-6  # it moved
    np.testing.assert_allclose(told[1:], free, rtol=0, atol=1e-13)


@pytest.mark.parametrize("mode", ["smc", "dob-smc", "mdob-smc", "smc1", "dob-smc1",
                                  "mdob-smc1"])
def test_told_without_compensation_is_the_delay_0_law_bit_for_bit(mode: str) -> None:
    cls = PiezoSMC1 if mode.endswith("1") else PiezoSMC
    gains = {"eta1": 7.5e5, "L": 375.0, "gamma": 1e8} if cls is PiezoSMC1 else {}
    a = cls(LINEAR, mode=mode, guard=NO_GUARD, **gains)
    b = cls(LINEAR, mode=mode, guard=NO_GUARD, delay=1, compensate=False, **gains)
    assert np.array_equal(_run_nominal(a, 1, 50e-6, 200), _run_nominal(b, 1, 50e-6, 200))


@pytest.mark.parametrize(("mode", "observer_on"), [("smc1", 0.0), ("dob-smc1", 1.0)])
def test_the_smith_predictor_keeps_the_undelayed_static_error(mode: str,
                                                              observer_on: float) -> None:
    # without an observer (smc1, or dob-smc1 before its switch-on) the told law predicts
    # y_k + (xm_{k+1} - xm_k): on the exact first-order plant c x' + k x = u - d with a
    # constant d the loop settles at the delay-free S = -(b/k) d / (1 - q); the d-blind
    # a y_k + b u_pend / k would settle at (1 + a - q) times that (docs/theory.md 7.5)
    a = math.exp(-K * TS / C)
    b = 1.0 - a
    ctrl = PiezoSMC1(LINEAR, mode=mode, eta1=2e6, eta2=0.0, guard=NO_GUARD, delay=1,
                     observer_on=observer_on)
    assert ctrl.compensate
    q = math.exp(-ctrl.eta1 * TS / C)
    s = ctrl.initial_state()
    x, pending, d, ref = 0.0, 0.0, 2.0, 50e-6
    u = np.empty(1)
    sig = np.empty(len(ctrl.signal_names))
    for k in range(600):
        ctrl.step(s, k, np.array([x, 1.0]), np.array([[ref], [0.0], [0.0]]), np.zeros(3), u,
                  sig)
        force, pending = pending, K * W * float(u[0])
        x = a * x + b * (force - d) / K
    assert x - ref == pytest.approx(-(b / K) * d / (1.0 - q), rel=1e-9)


def _smith_peak(a: float, q: float) -> float:
    """``max_w |(z^2 - q z - (a - q)) / (z (z - a))|`` on ``z = exp(j w)``: the largest
    factor by which the told ``smc1`` (Smith predictor) amplifies a disturbance over the
    delay-free loop (theory.md 7.5), on a fine grid (it peaks near 30 Hz at 1 kHz)."""
    z = np.exp(1j * np.linspace(1e-5, np.pi, 100001))
    return float(np.max(np.abs((z * z - q * z - (a - q)) / (z * (z - a)))))


def test_smc1_disturbance_responses_are_the_derived_transfer_functions() -> None:
    # exact first-order plant x_{k+1} = a x_k + beta (U_k - d_k), beta = b / k, at rest
    # with x_d = 0: the error is the response to d alone.  Derived (theory.md 7.5):
    # delay-free  E/D = -beta / (z - q);  untold, delayed  -beta z / (z^2 - a z + a - q);
    # told (Smith predictor = a d-estimate filtered by the plant's own pole a)
    # -beta (z^2 - q z - (a - q)) / (z (z - q) (z - a)).  Reference: scipy's lfilter.
    a = math.exp(-K * TS / C)
    b = 1.0 - a
    beta = b / K
    rng = np.random.default_rng(0)
    n = 400
    d = np.where(np.arange(n) >= 10, 1.0, 0.0) + 0.5 * rng.standard_normal(n) * (
        np.arange(n) > 50)
    for delay, told in ((0, 0), (1, 0), (1, 1)):
        ctrl = PiezoSMC1(LINEAR, mode="smc1", eta1=2e6, eta2=0.0, guard=NO_GUARD,
                         delay=told)
        q = math.exp(-ctrl.eta1 * TS / C)
        s = ctrl.initial_state()
        x, pending = 0.0, 0.0
        u = np.empty(1)
        sig = np.empty(len(ctrl.signal_names))
        e = []
        for k in range(n):
            ctrl.step(s, k, np.array([x, 1.0]), np.zeros((3, 1)), np.zeros(3), u, sig)
            force = K * W * float(u[0])
            if delay:
                force, pending = pending, force
            e.append(x)
            x = a * x + b * (force - d[k]) / K
        num, den = {(0, 0): ([-beta], [1.0, -q]),
                    (1, 0): ([-beta, 0.0], [1.0, -a, a - q]),
                    (1, 1): (list(np.polymul([-beta], [1.0, -q, -(a - q)])),
                             list(np.polymul([1.0, 0.0], np.polymul([1.0, -q], [1.0, -a]))))
                    }[(delay, told)]
        num = [0.0] * (len(den) - len(num)) + list(num)  # same degree: powers of z^-1
        ref = signal.lfilter(num, den, d)
        assert np.max(np.abs(ref)) > 1e-6  # it responded
        np.testing.assert_allclose(e, ref, rtol=0, atol=1e-12 * np.max(np.abs(ref)))
    # the Smith predictor's price: up to 1.46x the delay-free response (near 30 Hz,
    # where the plant's pole a is in the disturbance path); 1 at DC
    assert 1.4 < _smith_peak(a, q) < 1.5


def test_compensate_defaults_and_validation() -> None:
    for mode in ("smc", "dob-smc", "mdob-smc"):
        assert PiezoSMC(LINEAR, mode=mode, delay=1).compensate is (mode in COMPENSATED_MODES)
    for mode in ("smc1", "dob-smc1", "mdob-smc1"):
        assert PiezoSMC1(LINEAR, mode=mode, delay=1).compensate is (
            mode in COMPENSATED_MODES)
    assert COMPENSATED_MODES == {"mdob-smc", "smc1", "dob-smc1", "mdob-smc1"}
    with pytest.raises(PiezodobTypeError, match="compensate must be True, False or None"):
        PiezoSMC(LINEAR, compensate=1)  # type: ignore[arg-type]


# ---- on the bench: told <= untold --------------------------------------------------------
SEEDS = (0, 1, 2)
#: relative tolerance of told <= untold, below the run-to-run spread of the noise: over
#: five seeds (``python benchmarks/bench_delay.py --seeds 0,1,2,3,4``) the untold RMS
#: error varies by 0.01-5 % (std / mean), the closest told / untold ratio (pid-ff on
#: force-dob-on, 0.9990-0.9995) by 0.05 %; a told law that is the delay-0 law passes
#: with ratio 1 exactly
TOL = 0.005


@pytest.fixture(scope="module", params=["sine", "staircase", "force-dob-on"])
def scenario_runs(request) -> tuple[str, dict[str, list[tuple[float, float]]]]:
    sc = load_scenario(request.param)
    data = sc.timed(True)
    bench0 = bench_from(data.get("bench", {}), data.get("plant"))
    model = model_for(data, None, bench0, sc.source, sc.folder)
    ref = reference_of(data)
    on = data.get("observer", {}).get("on", 0.0)
    # per controller and seed: untold, and the worse of told with its told defaults and
    # told with the untold gains (smc1: also the delay-free loop, third)
    runs: dict[str, list[tuple[float, ...]]] = {c: [] for c in CONTROLLERS}
    for seed in SEEDS:
        bench = dataclasses.replace(bench0, delay=True, seed=seed)
        for name in CONTROLLERS:
            # told with the same gains as untold, and with its told defaults (the
            # smc1 family's defaults depend on the delay; elsewhere the two coincide)
            rms = []
            untold_ctrl = build_controller(name, model, Ts=bench.Ts, observer_on=on)
            same = ({g: getattr(untold_ctrl, g) for g in ("eta1", "L", "gamma")
                     if g in {sp.name for sp in gain_specs(name)}}
                    if name.endswith("smc1") else None)
            for told, gains in ((0, None), (1, None)) + (((1, same),) if same else ()):
                ctrl = build_controller(name, model, Ts=bench.Ts, delay=told, observer_on=on,
                                        gains=gains)
                res = simulate(bench.plant, ctrl, ref, data["duration"], force=force_of(data),
                               **bench.kwargs())
                rms.append(tracking_metrics(res, data.get("windows", {}), ref.peak_to_peak,
                                            ref)["rms_error_um"])
            free: tuple[float, ...] = ()
            if name == "smc1":
                ctrl = build_controller(name, model, Ts=bench.Ts, observer_on=on)
                res = simulate(bench.plant, ctrl, ref, data["duration"], force=force_of(data),
                               **{**bench.kwargs(), "delay": False})
                free = (float(tracking_metrics(res, {}, ref.peak_to_peak, ref)
                              ["rms_error_um"]),)
            runs[name].append((float(rms[0]), float(max(rms[1:])), *free))
    return request.param, runs


@pytest.mark.parametrize("name", CONTROLLERS)
def test_told_is_no_worse_than_untold_on_the_delayed_bench(scenario_runs, name: str) -> None:
    scen, runs = scenario_runs
    for seed, (untold, told, *free) in zip(SEEDS, runs[name], strict=True):
        if name == "smc1":  # the exception (theory.md 7.5): the delay-free loop, restored
            # by the Smith predictor up to its disturbance amplification, is itself worse
            # than the delayed one here; told <= untold holds with the model as the truth
            # (the next test) and with compensate=False (bit for bit, the last test)
            peak = _smith_peak(math.exp(-K * TS / C), math.exp(-2e6 * TS / C))
            assert np.isfinite(told) and told <= peak * free[0], (scen, seed, free, told)
            continue
        assert np.isfinite(told) and told <= untold * (1.0 + TOL), (scen, name, seed, untold,
                                                                     told)


@pytest.mark.parametrize("scen", ["sine", "staircase"])
def test_smc1_told_beats_untold_when_the_truth_is_the_model(scen: str) -> None:
    # the bench with the controllers' identified PI model as its true hysteresis (creep
    # and the mass kept): no hysteresis residual for the untold loop's ringing to dither,
    # and the Smith predictor's told smc1 tracks better than untold with the same gains.
    # Tolerance: the seed-to-seed spread of the untold error, measured on two seeds
    sc = load_scenario(scen)
    data = sc.timed(True)
    bench0 = bench_from(data.get("bench", {}), data.get("plant"))
    model = model_for(data, None, bench0, sc.source, sc.folder)
    plant = dataclasses.replace(bench0.plant, pi_truth=model)
    ref = reference_of(data)
    runs = []
    for seed in (0, 1):
        bench = dataclasses.replace(bench0, delay=True, seed=seed)
        rms = []
        for told in (0, 1):
            ctrl = build_controller("smc1", model, Ts=bench.Ts, delay=told)
            res = simulate(plant, ctrl, ref, data["duration"], **bench.kwargs())
            rms.append(float(tracking_metrics(res, {}, ref.peak_to_peak, ref)
                             ["rms_error_um"]))
        runs.append(rms)
    spread = abs(runs[0][0] - runs[1][0]) / min(runs[0][0], runs[1][0])
    for untold, told in runs:
        assert told <= untold * (1.0 + spread), (scen, runs, spread)


def test_smc1_told_uncompensated_is_untold_and_the_predictor_buys_the_corners() -> None:
    # smc1 has no observer: no predictor can know d, the Smith predictor restores the
    # delay-free loop (worse on the nominal bench than the delayed one) but its margins
    # too; on the worst +-20 % corner of the sine it tracks better than untold
    sc = load_scenario("sine")
    data = sc.timed(True)
    bench0 = bench_from(data.get("bench", {}), data.get("plant"))
    model = model_for(data, None, bench0, sc.source, sc.folder)
    bench = dataclasses.replace(bench0, delay=True)
    ref = reference_of(data)

    def rms(extra: dict, told: int, scale: tuple[float, float, float]) -> float:
        plant = scaled_plant(bench.plant, m=scale[0], c=scale[1], k=scale[2])
        ctrl = build_controller("smc1", model, Ts=bench.Ts, delay=told, extra=extra)
        res = simulate(plant, ctrl, ref, data["duration"], **bench.kwargs())
        return float(tracking_metrics(res, {}, ref.peak_to_peak, ref)["rms_error_um"])

    one = (1.0, 1.0, 1.0)
    assert rms({"compensate": False}, 1, one) == rms({}, 0, one)
    corners = list(itertools.product((0.8, 1.2), repeat=3))
    worst_untold = max(rms({}, 0, f) for f in corners)
    worst_told = max(rms({}, 1, f) for f in corners)
    assert worst_told < worst_untold
