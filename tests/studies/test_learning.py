"""piezodob.studies.learning: the ILC loop on a linear loop with a closed-form inverse,
the divergence guard, the convergence check's refusal, the trials on the simulated bench
(trial 0 is `simulate`'s run, the learned table is data and replays)."""

from __future__ import annotations

import itertools
import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest

from piezodob.control.dynamics import DynamicsModel
from piezodob.control.ilc import LearningFilter
from piezodob.errors import ParameterError
from piezodob.experiments.config import load_scenario
from piezodob.experiments.runner import dumps
from piezodob.studies.evaluate import TrackingSetup, Variant
from piezodob.studies.learning import (
    LEARN_FROM,
    LEARN_RAMP,
    ConvergenceWarning,
    LearningSettings,
    Trial,
    guard_stop,
    iterate_ilc,
    learn,
    learning_window,
)

Ts = 1e-3


def _linear_loop(a: float = 0.6, d: int = 2) -> DynamicsModel:
    """``G(z) = z^-d (1 - a) / (1 - a z^-1)``: unit DC gain, minimum phase."""
    return DynamicsModel(num=(1.0 - a,), den=(1.0, -a), delay=d, Ts=Ts)


def _bump(n: int) -> np.ndarray:
    """A smooth 10 um bump at the trial's middle (no content near Nyquist, zero at the
    ends)."""
    t = np.arange(n) * Ts
    return 10e-6 * np.exp(-0.5 * ((t - n * Ts / 2) / 0.05) ** 2)


@pytest.mark.parametrize(("gain", "N"), [(0.5, 1), (0.5, 6), (0.8, 4), (1.0, 2)])
def test_ilc_on_a_linear_loop_converges_to_the_exact_inverse(gain: float, N: int) -> None:
    """On y = G (r + delta) with the inverse law (Q's cutoff at Nyquist), each trial
    contracts the input's distance to the exact inverse u* = G^-1 r by |1 - g L G| at
    every frequency: L G = |G|^2 / (|G|^2 + (reg G(0))^2), so within
    [1 - g, 1 - g + g eps], eps = (reg G(0) / min|G|)^2 (min |G| at Nyquist)."""
    a, d, n = 0.6, 2, 2000
    G = _linear_loop(a, d)
    r = _bump(n)
    u_star = np.zeros(n)  # y_k = a y_{k-1} + (1 - a) u_{k-d}  =>  u_k from r_{k+d}
    u_star[: n - d] = (r[d:] - a * r[d - 1:-1]) / (1 - a)
    filt = LearningFilter(Ts, "inverse", gain, 0.5 / Ts, model=G)

    def trial(j: int, delta: np.ndarray) -> Trial:
        e = r - G.response(r + delta)
        return Trial(e, float(np.sqrt(np.mean(e**2))))

    run = iterate_ilc(trial, filt, n, N, guard=False)
    assert len(run.trials) == N + 1 and run.stopped == "completed"
    dist0 = np.linalg.norm((r - u_star)[: n - d])
    dist = np.linalg.norm((r + run.deltas[-1] - u_star)[: n - d])
    eps = (filt.regularization / ((1 - a) / (1 + a))) ** 2
    lo, hi = (1 - gain) ** N, (1 - gain + gain * eps) ** N
    # the zero-padded trial adds a truncation at the ends, negligible for the bump
    assert lo * (1 - 1e-6) - 1e-12 <= dist / dist0 <= hi * (1 + 1e-6) + 1e-12
    assert run.best == N  # strictly decreasing errors


def test_guard_stops_on_two_increases_or_above_the_first_trial() -> None:
    assert guard_stop([1.0]) is None
    assert guard_stop([1.0, 0.5, 0.52, 0.54]) is None  # within the 5 % tolerance
    assert guard_stop([1.0, 0.5, 0.6, 0.5, 0.6]) is None  # not twice in a row
    why = guard_stop([1.0, 0.5, 0.6, 0.7])
    assert why is not None and "two trials in a row" in why
    why = guard_stop([1.0, 1.01])
    assert why is not None and "exceeds the first" in why


def test_guard_stops_a_diverging_learning_and_keeps_the_best() -> None:
    """A model of the wrong sign: e_{j+1} = (1 + g) e_j in Q's band, so trial 1 is
    already worse than trial 0: the guard stops there and keeps trial 0 (no correction);
    without the guard every trial runs and the error grows as (1 + g)^j."""
    G = _linear_loop(0.5, 1)
    wrong = DynamicsModel(num=tuple(-b for b in G.num), den=G.den, delay=1, Ts=Ts)
    n, g = 1000, 0.5
    r = _bump(n)
    filt = LearningFilter(Ts, "inverse", g, 0.5 / Ts, model=wrong)

    def trial(j: int, delta: np.ndarray) -> Trial:
        e = r - G.response(r + delta)
        return Trial(e, float(np.linalg.norm(e)))

    run = iterate_ilc(trial, filt, n, 10)
    assert len(run.trials) == 2 and run.best == 0 and "exceeds the first" in run.stopped
    assert not np.any(run.deltas[run.best])
    free = iterate_ilc(trial, filt, n, 4, guard=False)
    grow = [t.watched / free.trials[0].watched for t in free.trials]
    np.testing.assert_allclose(grow, (1 + g) ** np.arange(5), rtol=1e-3)


def test_learning_window() -> None:
    t = np.array([0.0, LEARN_FROM, LEARN_FROM + LEARN_RAMP / 2, LEARN_FROM + LEARN_RAMP, 5.0])
    np.testing.assert_allclose(learning_window(t), [0.0, 0.0, 0.5, 1.0, 1.0], atol=1e-15)


@pytest.mark.parametrize(("kwargs", "word"), [
    ({"method": "x"}, "method"), ({"law": "q"}, "law"), ({"iterations": 0}, "iterations"),
    ({"gain": 2.0}, "gain"), ({"on_nonmonotone": "ignore"}, "on_nonmonotone"),
    ({"guard_tolerance": -1.0}, "guard_tolerance"), ({"q_cutoff_hz": 0.0}, "q_cutoff_hz")])
def test_settings_are_validated(kwargs: dict[str, object], word: str) -> None:
    with pytest.raises(ParameterError, match=word):
        LearningSettings(**kwargs)  # type: ignore[arg-type]


# ---- on the simulated bench ---------------------------------------------------------------
@pytest.fixture(scope="module")
def setup() -> TrackingSetup:
    return TrackingSetup.from_scenario(load_scenario("triangle"), quick=True)


#: a rough model of a fast tracking loop (unit DC gain, a 0.3 pole): the learning
#: needs no more than this to converge (the robust condition allows 20 % and a sample)
ROUGH = DynamicsModel(num=(0.7,), den=(1.0, -0.3), delay=0, Ts=Ts)


def test_learn_on_the_triangle(setup: TrackingSetup) -> None:
    from piezodob.control.shaping import FeedforwardTable, Shaped
    from piezodob.experiments.runner import _run_controller

    res = learn(load_scenario("triangle"), "dob-smc", model=ROUGH, setup=setup, quick=True,
                iterations=4)
    assert res.check is not None and res.check.robust
    assert [it["iteration"] for it in res.iterations] == list(range(5))
    assert [it["seed"] for it in res.iterations] == [setup.bench.seed + j for j in range(5)]
    # trial 0 is exactly `piezodob simulate`'s run and metrics
    _, m0 = _run_controller(setup.data, setup.bench, setup.model, "dob-smc")
    first = {k: v for k, v in res.iterations[0].items() if k in m0}
    assert dumps(first) == dumps(m0)
    # the inverse law with g = 0.5 halves the repeating error per trial until the noise:
    # at least a factor 4 over 4 trials (1/16 in theory), monotone within the noise
    rms = res.rms_per_iteration_um
    assert rms[res.best] < rms[0] / 4
    assert all(b <= a * 1.05 for a, b in itertools.pairwise(rms))
    assert res.stopped == "completed" and res.best == int(np.argmin(
        [it["measured_rms_error_um"] for it in res.iterations]))
    # the kept table replays its trial bit for bit (data, not code)
    assert isinstance(res.table, FeedforwardTable) and not res.table.periodic
    b = setup.bench
    again = setup.run("dob-smc")  # the plain run equals trial 0
    np.testing.assert_array_equal(again.x, res.baseline.x)
    from piezodob.sim.loop import simulate

    replay = simulate(b.plant, Shaped(setup.controller("dob-smc"), res.table), setup.reference,
                      setup.duration, sensor=b.sensor, dac=b.dac, Ts=b.Ts, n_sub=b.n_sub,
                      delay=b.delay, seed=b.seed + res.best, force=setup.force)
    np.testing.assert_array_equal(replay.x, res.final.x)
    json.dumps(res.to_dict(), allow_nan=True)


def test_learn_refuses_or_warns_when_the_check_fails(setup: TrackingSetup) -> None:
    """A gain of 1.9 with Q wide open: |1 - g L G| reaches 0.9 + 1.9 x 20 % > 1 under the
    robustness envelope, so the check fails."""
    kw = dict(model=ROUGH, setup=setup, quick=True, gain=1.9, q_cutoff_hz=500.0)
    with pytest.raises(ParameterError, match="does not converge monotonically"):
        learn("triangle", "dob-smc", iterations=1, **kw)  # type: ignore[arg-type]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = learn("triangle", "dob-smc", iterations=1, on_nonmonotone="warn",
                    **kw)  # type: ignore[arg-type]
    assert any(issubclass(w.category, ConvergenceWarning) for w in caught)
    assert res.check is not None and not res.check.robust
    assert res.convergence_summary()["refused_or_warned"] is True  # type: ignore[index]


def test_learn_p_type_and_robustness(setup: TrackingSetup) -> None:
    """The PD law converges too; with the true plant 20 % stiffer and heavier and an
    unannounced sample of delay (the model stays the nominal one) the inverse law still
    decreases the error (the robust condition covers exactly this)."""
    p = learn("triangle", "dob-smc", model=ROUGH, setup=setup, quick=True, iterations=3,
              law="pd", kd=0.5)
    assert p.filter is not None and p.filter.law == "pd"
    assert p.rms_per_iteration_um[-1] < p.rms_per_iteration_um[0] / 2
    v = learn("triangle", "dob-smc", model=ROUGH, setup=setup, quick=True, iterations=3,
              variant=Variant(m=1.2, k=1.2, c=0.8, delay=True))
    rms = v.rms_per_iteration_um
    assert all(b <= a * 1.05 for a, b in itertools.pairwise(rms))
    assert rms[-1] < rms[0] / 2 and v.variant.delay is True


def test_learn_refuses_bad_input(setup: TrackingSetup) -> None:
    with pytest.raises(ParameterError, match="tracking scenario"):
        learn("identification", "dob-smc", model=ROUGH)
    with pytest.raises(ParameterError, match="unknown controller"):
        learn("triangle", "nope", model=ROUGH, setup=setup)
    slow = DynamicsModel(num=(0.7,), den=(1.0, -0.3), delay=0, Ts=2e-3)
    with pytest.raises(ParameterError, match="Ts"):
        learn("triangle", "dob-smc", model=slow, setup=setup)
    with pytest.raises(ParameterError, match="whole number of ticks"):
        learn("sine", "dob-smc", model=ROUGH, method="rc", quick=True)
    assert math.isfinite(ROUGH.dc_gain)


def test_repetitive_control_per_period(setup: TrackingSetup) -> None:
    """RC over one run of 9 periods: one entry per period, the learned table is the last
    period's correction (periodic, N rows), and the last period's error is below half
    the same controller's without RC over the same period."""
    res = learn("triangle", "dob-smc", model=ROUGH, setup=setup, quick=True, method="rc",
                iterations=8)
    N = round(setup.reference.period / Ts)  # type: ignore[union-attr]
    assert [it["iteration"] for it in res.iterations] == list(range(9))
    assert res.table.periodic and res.table.delta.shape == (N, 3)
    assert res.final.t.size == 9 * N and res.check is not None and res.check.robust
    assert res.convergence_summary()["law"] == "rc"  # type: ignore[index]
    e0 = (res.baseline.x - res.baseline.reference)[-N:]
    assert res.iterations[-1]["rms_error_um"] < 0.5 * float(np.sqrt(np.mean(e0**2))) * 1e6
    shaped = res.final.signals["r_shaped"][-N:] - res.final.reference[-N:]
    np.testing.assert_array_equal(res.table.delta[:, 0], shaped)


def test_band_limited_bound() -> None:
    """Above the highest frequency of the identified bound the design sees at least 100 %
    relative error (the model was not validated there); inside, the model's own bound."""
    from piezodob.studies.learning import OUT_OF_BAND_BOUND, BandLimited

    m = DynamicsModel(num=(0.7,), den=(1.0, -0.3), delay=0, Ts=Ts, bound_freq_hz=(1.0, 100.0),
                      bound_rel=(0.05, 0.1))
    b = BandLimited(m)
    f = np.array([1.0, 50.0, 100.0, 101.0, 400.0])
    w = b.uncertainty(f)
    np.testing.assert_array_equal(w[:3], m.uncertainty(f[:3]))
    assert np.all(w[3:] >= OUT_OF_BAND_BOUND)
    np.testing.assert_array_equal(b.frequency_response(f), m.frequency_response(f))
    np.testing.assert_array_equal(BandLimited(ROUGH).uncertainty(f), ROUGH.uncertainty(f))


@pytest.mark.parametrize(("q", "gain"), [((1.0,), 0.3), ((0.25, 0.5, 0.25), 0.5)])
def test_rc_convergence_closed_form(q: tuple[float, ...], gain: float) -> None:
    """G = z^-2 and lead 2: z^lead G = 1, so |Q (1 - g z^lead G)| = |Q| (1 - g) with the
    FIR's |Q(f)| = |sum_j q_j e^{-j w j}| (0.5 + 0.5 cos w for the 3-tap filter), and
    with the bound W: |Q| (1 - g + g W), W the robustness envelope (no identified bound)."""
    from piezodob.control.ilc import Robustness
    from piezodob.control.shaping import Repetitive
    from piezodob.experiments.registry import build_controller, probe_model
    from piezodob.studies.learning import rc_convergence

    G = DynamicsModel(num=(1.0,), den=(1.0,), delay=2, Ts=Ts)
    rc = Repetitive(build_controller("pid-ff", probe_model()), 100, gain, 2, q)
    rob = Robustness(0.2, 1)
    check = rc_convergence(rc, G, rob)
    w = 2 * np.pi * check.f_hz * Ts
    Q = np.abs(sum(c * np.exp(-1j * w * j) for j, c in zip(range(-(len(q) // 2),
                                                                   len(q) // 2 + 1), q,
                                                             strict=True)))
    np.testing.assert_allclose(check.rho, Q * (1 - gain), rtol=1e-12, atol=1e-15)
    W = rob.envelope(check.f_hz, Ts)
    np.testing.assert_allclose(check.rho_robust, Q * (1 - gain + gain * W), rtol=1e-12,
                               atol=1e-15)


def test_learned_table_exported_to_c_replays_bit_for_bit(setup: TrackingSetup,
                                                         tmp_path: Path) -> None:
    """The table learn() keeps, baked into the exported C (export-c --feedforward's
    sources) and run as the simulator's controller, gives the engine's kept trial bit
    for bit (voltages and positions)."""
    from piezodob.control.shaping import Shaped, load_table, save_table
    from piezodob.export import c_sources
    from piezodob.export.sil import CController, c_compiler, compile_shared
    from piezodob.sim.loop import simulate

    if c_compiler() is None:
        pytest.skip("no C compiler on PATH")
    res = learn("triangle", "dob-smc", model=ROUGH, setup=setup, quick=True, iterations=1)
    save_table(res.table, tmp_path / "table.json")
    ctrl = Shaped(setup.controller("dob-smc"), load_table(tmp_path / "table.json"))
    d = tmp_path / "c"
    d.mkdir()
    for name, text in c_sources(ctrl, "dob-smc").items():
        (d / name).parent.mkdir(parents=True, exist_ok=True)
        (d / name).write_text(text)
    c = CController(compile_shared(d, d / "lib.so"), ctrl.params().size,
                    ctrl.initial_state().size, ctrl.signal_names, ctrl.Ts)
    b = setup.bench
    run = simulate(b.plant, c, setup.reference, setup.duration, sensor=b.sensor, dac=b.dac,
                   Ts=b.Ts, n_sub=b.n_sub, delay=b.delay, seed=b.seed + res.best,
                   force=setup.force)
    assert run.v.tobytes() == res.final.v.tobytes()
    assert run.x.tobytes() == res.final.x.tobytes()


def test_the_delay_envelope_follows_where_the_model_comes_from() -> None:
    """No unmodelled delay is required of a model identified on the very bench the
    trials run on (its delay is in it); one sample of a model from elsewhere; an explicit
    setting wins."""
    from piezodob.studies.learning import ROBUST_DELAY, LearningSettings

    auto = LearningSettings()
    assert auto.resolved(model_identified_here=True).robustness().delay == 0
    assert auto.resolved(model_identified_here=False).robustness().delay == ROBUST_DELAY == 1
    fixed = LearningSettings(robust_delay=2)
    assert fixed.resolved(model_identified_here=True).robustness().delay == 2
