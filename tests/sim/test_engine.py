"""Engine v2: one tick for both engines, the exact discretisation in the loop,
recording selection and decimation, the in-kernel metrics, and batch runs."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from piezodob.control import InverseFeedforward, OpenLoop
from piezodob.control.base import KIND_PYTHON
from piezodob.control.velocity import LevantDifferentiator, ModelObserver
from piezodob.errors import ParameterError, PiezodobTypeError
from piezodob.experiments.registry import CONTROLLERS, build_controller
from piezodob.hysteresis import BoucWenHysteresis, decreasing_triangle, fit_pi
from piezodob.plants import SwitchedForce
from piezodob.plants.forces import ContactForce
from piezodob.plants.piezo import PiezoActuator, SecondMode
from piezodob.plants.piezo_exact import hold_error_bound
from piezodob.sim import (
    DAC,
    Constant,
    MultiSine,
    Sensor,
    SensorFault,
    simulate,
    simulate_batch,
)
from piezodob.sim.piezo import CHANNELS, WINDOW_METRICS

SINE = MultiSine(150e-6, [120e-6], [3.0])
CHANNEL_NAMES = ("x", "xdot", "y", "u", "v", "actuator_force", "external_force")


@pytest.fixture(scope="module")
def model():
    """The identified 10-operator PI model of the default Bouc–Wen actuator."""
    _, v = decreasing_triangle(-20.0, 120.0, 4, 2.0, 1e-3)
    return fit_pi(v, BoucWenHysteresis().apply(v), 10).model


@dataclasses.dataclass(frozen=True, eq=False)
class _AsPython:
    """A built-in controller seen as a custom one (no compiled kernel): its ``step``
    runs from Python between the compiled tick functions."""

    inner: object
    kind = KIND_PYTHON

    @property
    def signal_names(self):
        return self.inner.signal_names

    @property
    def uses_oracle(self) -> bool:
        return self.inner.uses_oracle

    @property
    def Ts(self) -> float:  # noqa: N802 - the protocol's name
        return self.inner.Ts

    def params(self) -> np.ndarray:
        return self.inner.params()

    def initial_state(self) -> np.ndarray:
        return self.inner.initial_state()

    def step(self, *args) -> None:
        self.inner.step(*args)


def _same(a, b) -> None:
    for n in CHANNEL_NAMES:
        np.testing.assert_array_equal(getattr(a, n), getattr(b, n), err_msg=n)
    assert a.signals.keys() == b.signals.keys()
    for n in a.signals:
        np.testing.assert_array_equal(a.signals[n], b.signals[n], err_msg=n)
    np.testing.assert_array_equal(a.window_metrics, b.window_metrics)


@pytest.mark.parametrize("name", CONTROLLERS)
def test_compiled_and_python_engines_identical_for_every_builtin(model, name: str) -> None:
    # through the real dispatch (the per-kind compiled loop) and through the Python
    # driver around the same tick functions; a force, a fault and the delay included
    ctrl = build_controller(name, model, observer_on=0.3)
    kw = {"force": SwitchedForce(2.0, 0.4, 0.9, rise_time=0.05), "delay": name == "smc",
          "faults": (SensorFault("nan", 0.6, 0.65), SensorFault("spike", 0.7, 0.8, 20e-6, 7))}
    fast = simulate(PiezoActuator(), ctrl, SINE, 1.2, engine="compiled", **kw)
    slow = simulate(PiezoActuator(), ctrl, SINE, 1.2, engine="python", **kw)
    assert fast.params["engine"] == "compiled" and slow.params["engine"] == "python"
    _same(fast, slow)
    # a custom controller wrapping the same kernel takes the Python path under "auto"
    wrapped = simulate(PiezoActuator(), _AsPython(ctrl), SINE, 1.2, **kw)
    assert wrapped.params["engine"] == "python"
    _same(fast, wrapped)


def _reduced_order(name: str, model, delay: int):
    from piezodob.control import ADRC1Feedforward, PiezoSMC1

    if name == "adrc1-ff":
        return ADRC1Feedforward(model, delay=delay)
    return PiezoSMC1(model, mode=name, observer_on=0.3, delay=delay)


@pytest.mark.parametrize("name", ["adrc1-ff", "smc1", "dob-smc1", "mdob-smc1"])
@pytest.mark.parametrize("delay", [0, 1])
def test_engines_identical_for_the_reduced_order_designs(model, name: str, delay: int) -> None:
    # the first-order designs share the kernels of adrc-ff and the SMC (no new loop);
    # compiled == Python, with a force, faults and the delay (told and on the bench)
    ctrl = _reduced_order(name, model, delay)
    kw = {"force": SwitchedForce(2.0, 0.4, 0.9, rise_time=0.05), "delay": bool(delay),
          "faults": (SensorFault("nan", 0.6, 0.65), SensorFault("spike", 0.7, 0.8, 20e-6, 7))}
    fast = simulate(PiezoActuator(), ctrl, SINE, 1.2, engine="compiled", **kw)
    slow = simulate(PiezoActuator(), ctrl, SINE, 1.2, engine="python", **kw)
    assert fast.params["engine"] == "compiled" and slow.params["engine"] == "python"
    _same(fast, slow)
    assert np.all(np.isfinite(fast.v))
    assert {1, 4} <= set(np.unique(fast.signals["fault"]).astype(int))  # the guard saw them


@pytest.mark.parametrize("name", ["ff", "pid-ff", "smc", "dob-smc", "mdob-smc", "adrc-ff"])
def test_engines_identical_for_every_builtin_told_the_delay(model, name: str) -> None:
    from piezodob.control import (
        ADRCFeedforward,
        InverseFeedforward,
        PIDFeedforward,
        PiezoSMC,
    )

    ctrl = {"ff": lambda: InverseFeedforward(model, delay=1),
            "pid-ff": lambda: PIDFeedforward.for_bandwidth(model, delay=1),
            "adrc-ff": lambda: ADRCFeedforward(model, delay=1)}.get(
        name, lambda: PiezoSMC(model, mode=name, delay=1))()
    kw = {"force": SwitchedForce(2.0, 0.4, 0.9, rise_time=0.05), "delay": True}
    fast = simulate(PiezoActuator(), ctrl, SINE, 0.8, engine="compiled", **kw)
    slow = simulate(PiezoActuator(), ctrl, SINE, 0.8, engine="python", **kw)
    _same(fast, slow)


@pytest.mark.parametrize("velocity", [LevantDifferentiator(20.0), ModelObserver(600.0)])
def test_engines_identical_with_other_estimators_and_a_second_mode(model, velocity) -> None:
    ctrl = build_controller("mdob-smc", model, extra={"velocity": velocity})
    plant = PiezoActuator(second_mode=SecondMode())
    a = simulate(plant, ctrl, SINE, 0.8, engine="compiled")
    b = simulate(plant, ctrl, SINE, 0.8, engine="python")
    _same(a, b)


def test_exact_period_matches_fine_rk4_within_the_hold_bound() -> None:
    # open loop (the same voltages in both), a switched force: the exact
    # discretisation against 200 RK4 sub-steps (RK4's own error is ~(h lambda)^5,
    # h lambda = 7e-3 for the fast pole: negligible); what remains is the quadratic
    # hold of the force, bounded by hold_error_bound over the run
    plant = PiezoActuator()
    v = np.concatenate([np.linspace(0.0, 100.0, 300), np.full(300, 100.0)])
    force = SwitchedForce(2.0, 0.1, 0.4, rise_time=0.1)
    kw = {"sensor": Sensor.ideal(), "dac": DAC.ideal(), "force": force}
    exact = simulate(plant, OpenLoop(v), Constant([0.0]), 0.6, **kw)
    rk4 = simulate(plant, OpenLoop(v), Constant([0.0]), 0.6, n_sub=200, integrator="rk4",
                   **kw)
    assert exact.params["integrator"] == "exact" and rk4.params["integrator"] == "rk4"
    # f''' of the raised cosine: magnitude * (pi / rise)^3 / 2
    f3 = 2.0 * (math.pi / 0.1) ** 3 / 2.0
    bound = hold_error_bound(plant.params_array(), 1e-3, f3, duration=0.6)
    err = np.max(np.abs(exact.x - rk4.x))
    assert err <= bound + 1e-15
    assert err < 1e-12  # femtometres to picometres: the bound is not vacuous
    np.testing.assert_allclose(exact.actuator_force, rk4.actuator_force, rtol=0, atol=1e-9)


def test_contact_force_takes_rk4_and_exact_refuses_it() -> None:
    plant = PiezoActuator()
    wall = ContactForce(50e-6, 1e5, 10.0)
    res = simulate(plant, OpenLoop(np.full(100, 60.0)), Constant([0.0]), 0.1, force=wall)
    assert res.params["integrator"] == "rk4"
    with pytest.raises(ParameterError, match="depends on time only"):
        simulate(plant, OpenLoop(np.full(10, 1.0)), Constant([0.0]), 0.01, force=wall,
                 integrator="exact")


def test_record_selection_and_decimation(model) -> None:
    ctrl = InverseFeedforward(model, kp=0.5, ki=200.0)
    full = simulate(PiezoActuator(), ctrl, SINE, 1.0)
    part = simulate(PiezoActuator(), ctrl, SINE, 1.0, record=["x", "v", "x_cmd"], decimate=7)
    np.testing.assert_array_equal(part.t, full.t[::7])
    np.testing.assert_array_equal(part.x, full.x[::7])
    np.testing.assert_array_equal(part.v, full.v[::7])
    np.testing.assert_array_equal(part.signals["x_cmd"], full.signals["x_cmd"][::7])
    assert part.y.size == 0 and "error" not in part.signals
    assert part.params["recorded"] == ["x", "v", "x_cmd"]
    # metrics are accumulated on every tick whatever is recorded
    np.testing.assert_array_equal(part.window_metrics, full.window_metrics)
    with pytest.raises(ParameterError, match="unknown channel 'z'"):
        simulate(PiezoActuator(), ctrl, SINE, 0.1, record=["z"])
    with pytest.raises(PiezodobTypeError, match="sequence of channel names"):
        simulate(PiezoActuator(), ctrl, SINE, 0.1, record="x")
    with pytest.raises(ParameterError, match="decimate"):
        simulate(PiezoActuator(), ctrl, SINE, 0.1, decimate=0)


def test_window_metrics_match_the_traces(model) -> None:
    ctrl = build_controller("mdob-smc", model)
    res = simulate(PiezoActuator(), ctrl, SINE, 2.0, metric_windows=[(0.5, math.inf),
                                                                       (1.0, 1.5)])
    assert res.window_metrics.shape == (2, WINDOW_METRICS.size)
    for w, (k0, k1) in enumerate([(500, 2000), (1000, 1500)]):
        e = res.x[k0:k1] - res.reference[k0:k1]
        dv = np.diff(np.concatenate([[0.0], res.v]))[k0:k1] / 1e-3
        row = dict(zip(WINDOW_METRICS.names(), res.window_metrics[w], strict=True))
        assert row["count"] == k1 - k0
        # sequential sums in the kernel against numpy's pairwise ones: rounding only
        np.testing.assert_allclose(row["sum_e2"], np.sum(e * e), rtol=1e-12)
        assert row["max_abs_e"] == np.max(np.abs(e))
        np.testing.assert_allclose(row["sum_dv2"], np.sum(dv * dv), rtol=1e-12)
        assert row["n_sat"] == np.count_nonzero((res.u[k0:k1] < -20) | (res.u[k0:k1] > 120))


def test_channel_layout_is_the_result_layout() -> None:
    assert CHANNELS.names() == CHANNEL_NAMES


def _variants(model, n: int):
    rng = np.random.default_rng(3)
    plants = [dataclasses.replace(PiezoActuator(), m=2.0 * rng.uniform(0.8, 1.2),
                                  c=3000.0 * rng.uniform(0.8, 1.2),
                                  k=70000.0 * rng.uniform(0.8, 1.2)) for _ in range(n)]
    ctrls = [build_controller("mdob-smc", model, gains={"L": float(rng.uniform(10, 100))})
             for _ in range(n)]
    sensors = [Sensor(noise_rms=1e-9 * rng.uniform(0.5, 2.0)) for _ in range(n)]
    return plants, ctrls, sensors


def test_batch_run_i_is_simulate_of_variant_i(model) -> None:
    plants, ctrls, sensors = _variants(model, 5)
    delays = [False, True, False, True, False]
    force = SwitchedForce(2.0, 0.5, 1.0, rise_time=0.1)
    win = [(0.2, math.inf), (0.5, 1.0)]
    br = simulate_batch(plants, ctrls, SINE, 1.5, seeds=[4, 5, 6, 7, 8], sensors=sensors,
                        delays=delays, force=force, metric_windows=win, threads=2)
    assert br.rms_error.shape == (5, 2) and not br.diverged.any()
    for i in range(5):
        res = simulate(plants[i], ctrls[i], SINE, 1.5, seed=4 + i, sensor=sensors[i],
                       delay=delays[i], force=force, metric_windows=win)
        np.testing.assert_array_equal(br.raw[i], res.window_metrics)
        e = res.x[200:] - res.reference[200:]
        np.testing.assert_allclose(br.rms_error[i, 0], np.sqrt(np.mean(e * e)), rtol=1e-12)
    one = simulate_batch(plants, ctrls, SINE, 1.5, seeds=[4, 5, 6, 7, 8], sensors=sensors,
                         delays=delays, force=force, metric_windows=win, threads=1)
    np.testing.assert_array_equal(one.raw, br.raw)


def test_batch_reports_divergence_per_run() -> None:
    # one RK4 step per period is unstable for a 1e-9 kg mass (|h lambda| >> 2.8): that
    # run diverges, the others complete
    plants = [PiezoActuator(), PiezoActuator(m=1e-9), PiezoActuator()]
    ctrls = [OpenLoop(np.full(50, 10.0 * (i + 1))) for i in range(3)]
    br = simulate_batch(plants, ctrls, Constant([0.0]), 0.05, integrator="rk4", n_sub=1)
    assert br.diverged.tolist() == [False, True, False]
    assert 0 < br.completed[1] < 50 and br.ticks[1, 0] == br.completed[1]
    assert br.completed[0] == br.completed[2] == 50


def test_batch_bad_input(model) -> None:
    ctrl = build_controller("ff", model)
    with pytest.raises(ParameterError, match="at least one controller"):
        simulate_batch(PiezoActuator(), [], SINE, 0.1)
    with pytest.raises(ParameterError, match="one kind"):
        simulate_batch(PiezoActuator(), [ctrl, build_controller("smc", model)], SINE, 0.1)
    with pytest.raises(PiezodobTypeError, match="no compiled kernel"):
        simulate_batch(PiezoActuator(), [_AsPython(ctrl)], SINE, 0.1)
    with pytest.raises(ParameterError, match="seeds has 3 entries; there are 1 runs"):
        simulate_batch(PiezoActuator(), [ctrl], SINE, 0.1, seeds=[1, 2, 3])
    with pytest.raises(ParameterError, match="same plant parameter layout"):
        simulate_batch([PiezoActuator(), PiezoActuator(creep=None)], [ctrl, ctrl], SINE, 0.1)


@pytest.mark.parametrize("name", CONTROLLERS)
def test_parameter_and_state_vectors_follow_their_layouts(model, name: str) -> None:
    from piezodob.control.adrc import ADRC_PARAMS, ADRC_STATE
    from piezodob.control.basic import IFF_PARAMS, IFF_STATE
    from piezodob.control.pid import PID_PARAMS, PID_STATE
    from piezodob.control.piezo_smc import SMC_PARAMS, SMC_STATE

    ctrl = build_controller(name, model)
    heads = {"ff": (IFF_PARAMS, IFF_STATE), "pid-ff": (PID_PARAMS, PID_STATE),
             "adrc-ff": (ADRC_PARAMS, ADRC_STATE), "adrc1-ff": (ADRC_PARAMS, ADRC_STATE)}
    p_lay, s_lay = heads.get(name, (SMC_PARAMS, SMC_STATE))
    n = model.n_operators
    # the head, then the variable tail (packed chains / play states) the head points to
    assert ctrl.params().size > p_lay.size
    tail_states = n if name == "ff" else 2 * n
    assert ctrl.initial_state().size == s_lay.size + tail_states
