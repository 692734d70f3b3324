"""The sampled-data loop: exactness, semantics, determinism, both engines, bad input."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pytest
from scipy.signal import cont2discrete

from piezodob.control import KIND_PYTHON, InverseFeedforward, LinearFeedback, OpenLoop
from piezodob.errors import ParameterError
from piezodob.hysteresis import BoucWenHysteresis, decreasing_triangle, fit_pi
from piezodob.plants import ControlAffinePlant, SwitchedForce
from piezodob.plants.piezo import PiezoActuator
from piezodob.sim import DAC, Constant, MultiSine, Sensor, SimulationDivergedError, simulate

M, C, K = 2.0, 3000.0, 70000.0  # Table 1


def _msd_plant() -> ControlAffinePlant:
    """m x'' + c x' + k x = u as X'' = f + b u (no hysteresis)."""
    return ControlAffinePlant(
        1, 2,
        lambda t, Xs: np.array([-(C * Xs[1, 0] + K * Xs[0, 0]) / M]),
        lambda t, Xs: np.array([[1.0 / M]]),
    )


def _exact_zoh(u: np.ndarray, Ts: float) -> np.ndarray:
    A = np.array([[0.0, 1.0], [-K / M, -C / M]])
    B = np.array([[0.0], [1.0 / M]])
    Ad, Bd, *_ = cont2discrete((A, B, np.eye(2), np.zeros((2, 1))), Ts, method="zoh")
    x = np.zeros(2)
    out = np.empty(u.size)
    for k, uk in enumerate(u):
        out[k] = x[0]
        x = Ad @ x + Bd[:, 0] * uk
    return out


U_SEQ = np.random.default_rng(5).uniform(-20.0, 30.0, 300)  # forces [N], held per period


def _zoh_error(n_sub: int) -> float:
    res = simulate(_msd_plant(), OpenLoop(U_SEQ), Constant([0.0]), U_SEQ.size * 1e-3,
                   n_sub=n_sub)
    exact = _exact_zoh(U_SEQ, 1e-3)
    return float(np.max(np.abs(res.x - exact)) / np.max(np.abs(exact)))


def test_linear_plant_matches_exact_zoh_discretization() -> None:
    assert _zoh_error(10) < 1e-6


def test_rk4_is_fourth_order() -> None:
    # halving the sub-step divides the global error by 2^4 = 16
    e10, e20 = _zoh_error(10), _zoh_error(20)
    assert 16 / 1.3 < e10 / e20 < 16 * 1.3


def test_piezo_path_converges_at_fourth_order() -> None:
    # the piezo loop's RK4 path (hysteresis jumps at ticks, creep lags, contact-free
    # force) against a fine sub-step reference: the same 2^4 ratio
    plant = PiezoActuator()
    v = np.linspace(0.0, 100.0, 200)
    ctrl = OpenLoop(v)
    kw = {"sensor": Sensor.ideal(), "dac": DAC.ideal(), "integrator": "rk4",
          "force": SwitchedForce(1.0, 0.05, rise_time=0.02)}
    x = {n: simulate(plant, ctrl, Constant([0.0]), 0.2, n_sub=n, **kw).x for n in (5, 10, 160)}
    e5, e10 = (np.max(np.abs(x[n] - x[160])) for n in (5, 10))
    assert 16 / 1.3 < e5 / e10 < 16 * 1.3


@dataclass(frozen=True)
class _Recorder:
    """A Python controller that logs every call (and can emit NaN)."""

    calls: list
    nan_at: int = -1

    kind: ClassVar[int] = KIND_PYTHON
    signal_names: ClassVar[tuple[str, ...]] = ("k",)
    uses_oracle: ClassVar[bool] = False
    Ts: ClassVar[None] = None

    def params(self) -> np.ndarray:
        return np.zeros(0)

    def initial_state(self) -> np.ndarray:
        return np.zeros(0)

    def step(self, state, k, y, ref, oracle, u_out, sig) -> None:
        self.calls.append((k, float(y[0]), bool(np.all(np.isnan(oracle)))))
        u_out[0] = math.nan if k == self.nan_at else 10.0 + 0.37 * k
        sig[0] = k


def test_controller_called_once_per_tick_and_input_held() -> None:
    seen: list[tuple[float, float]] = []

    def f(t: float, Xs: np.ndarray) -> np.ndarray:
        return np.array([-(C * Xs[1, 0] + K * Xs[0, 0]) / M])

    plant = _msd_plant()
    original_rhs = plant.rhs

    class Probe(type(plant)):  # type: ignore[misc]
        def rhs(self, t, state, u, d=None):
            seen.append((t, float(np.asarray(u)[0])))
            return original_rhs(t, state, u, d)

    probe = Probe(1, 2, f, lambda t, Xs: np.array([[1.0 / M]]))
    calls: list = []
    res = simulate(probe, _Recorder(calls), Constant([0.0]), 0.05, n_sub=4)
    assert [c[0] for c in calls] == list(range(50))  # once per tick, from t = 0
    assert all(c[2] for c in calls)  # no oracle for a non-oracle controller
    np.testing.assert_array_equal(res.signals["k"], np.arange(50))
    ts = np.array([s[0] for s in seen])
    us = np.array([s[1] for s in seen])
    # within [t_k, t_{k+1}] every evaluation sees the command of tick k
    for k in range(50):
        inside = (ts > k * 1e-3 + 1e-12) & (ts < (k + 1) * 1e-3 - 1e-12)
        np.testing.assert_array_equal(us[inside], 10.0 + 0.37 * k)
    assert len(seen) == 50 * 4 * 4  # n_sub RK4 steps of 4 stages each


def test_quantization_and_saturation_are_exactly_as_configured() -> None:
    plant = PiezoActuator()
    cmd = np.array([-50.0, -20.0, 0.0, 1.2345678, 57.000001, 119.99, 120.0, 300.0] * 10)
    sensor = Sensor(noise_rms=3e-9, bits=12, lo=-10e-6, hi=340e-6)
    dac = DAC(bits=10)
    res = simulate(plant, OpenLoop(cmd), Constant([0.0]), cmd.size * 1e-3, sensor=sensor,
                   dac=dac)
    lsb_v = 140.0 / (2**10 - 1)
    codes = (res.v - (-20.0)) / lsb_v
    np.testing.assert_allclose(codes, np.round(codes), rtol=0, atol=1e-9)
    assert res.v.min() == -20.0 and res.v.max() == 120.0
    expected = -20.0 + np.round((np.clip(cmd, -20.0, 120.0) + 20.0) / lsb_v) * lsb_v
    np.testing.assert_allclose(res.v, np.minimum(expected, 120.0), rtol=0, atol=1e-12)
    lsb_x = 350e-6 / (2**12 - 1)
    assert sensor.lsb == pytest.approx(lsb_x, rel=1e-15)
    ycodes = (res.y + 10e-6) / lsb_x
    np.testing.assert_allclose(ycodes, np.round(ycodes), rtol=0, atol=1e-6)


def test_quantizer_arrays_follow_their_declared_layout() -> None:
    from piezodob.sim.components import QUANTIZER

    sensor = Sensor(noise_rms=0.0, bits=12, lo=-10e-6, hi=340e-6)
    got = QUANTIZER.unpack(sensor.array())
    assert got == {"lo": -10e-6, "hi": 340e-6, "lsb": (340e-6 - -10e-6) / (2**12 - 1)}
    assert QUANTIZER.unpack(DAC(bits=None).array(-20.0, 120.0)) == {
        "lo": -20.0, "hi": 120.0, "lsb": 0.0}


def test_delay_shifts_the_applied_input_by_one_sample() -> None:
    plant = PiezoActuator()
    cmd = np.linspace(0.0, 50.0, 30)
    kw = {"dac": DAC.ideal(), "sensor": Sensor.ideal()}
    res = simulate(plant, OpenLoop(cmd), Constant([0.0]), 0.03, delay=True, v0=5.0, **kw)
    assert res.v[0] == 5.0
    np.testing.assert_array_equal(res.v[1:], cmd[:-1])


def _closed_loop_case(**kw: object):
    _, v = decreasing_triangle(-20.0, 120.0, 4, 2.0, 1e-3)
    model = fit_pi(v, BoucWenHysteresis().apply(v), 10).model
    ctrl = InverseFeedforward(model, kp=0.5, ki=200.0)
    ref = MultiSine(150e-6, [120e-6], [3.0])
    return simulate(PiezoActuator(), ctrl, ref, 0.5,
                    force=SwitchedForce(2.0, 0.2, 0.4, rise_time=0.05), **kw)


def test_seeded_runs_are_bit_identical_and_seeds_differ() -> None:
    a, b, c = (_closed_loop_case(seed=s) for s in (3, 3, 4))
    for name in ("x", "y", "v", "u"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(a.y, c.y)


def test_compiled_and_python_paths_agree() -> None:
    fast = _closed_loop_case(engine="compiled")
    slow = _closed_loop_case(engine="python")
    assert fast.params["engine"] == "compiled" and slow.params["engine"] == "python"
    for name in ("x", "xdot", "y", "u", "v", "actuator_force", "external_force"):
        a, b = getattr(fast, name), getattr(slow, name)
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * np.max(np.abs(b)))


def test_positive_external_force_pushes_towards_negative_x() -> None:
    # constant voltage, force F from 0.05 s: the static displacement changes by -F/k
    plant = PiezoActuator(creep=None)
    kw = {"sensor": Sensor.ideal(), "dac": DAC.ideal()}
    res = simulate(plant, OpenLoop([0.0]), Constant([0.0]), 0.6,
                   force=SwitchedForce(7.0, 0.05), **kw)
    assert res.x[-1] - res.x[40] == pytest.approx(-7.0 / K, rel=1e-4)


def test_divergence_keeps_the_partial_result() -> None:
    calls: list = []
    with pytest.raises(SimulationDivergedError) as info:
        simulate(PiezoActuator(), _Recorder(calls, nan_at=37), Constant([0.0]), 0.1)
    err = info.value
    assert err.t == pytest.approx(0.037)
    assert err.result.status == "diverged" and err.result.t.size == 37
    assert "t = 0.037" in str(err)
    assert isinstance(err, ValueError)
    # every kept row is one its tick wrote (the record is not pre-filled)
    for name in ("x", "xdot", "y", "u", "v", "actuator_force", "external_force"):
        assert np.isfinite(getattr(err.result, name)).all(), name


def test_a_decimated_divergence_keeps_the_rows_of_its_ticks() -> None:
    with pytest.raises(SimulationDivergedError) as info:
        simulate(PiezoActuator(), _Recorder([], nan_at=37), Constant([0.0]), 0.1, decimate=4)
    res = info.value.result
    np.testing.assert_allclose(res.t, np.arange(0, 37, 4) * 1e-3, rtol=0, atol=1e-15)
    assert np.isfinite(res.x).all() and np.isfinite(res.v).all()


def test_unstable_plant_diverges_with_time_and_state() -> None:
    blow_up = ControlAffinePlant(1, 2, lambda t, Xs: np.array([1e6 * Xs[0, 0] ** 3]),
                                 lambda t, Xs: np.array([[1.0]]))
    with np.errstate(over="ignore", invalid="ignore"), \
            pytest.raises(SimulationDivergedError) as info:
        simulate(blow_up, LinearFeedback(kp=0.0, u0=1.0), Constant([0.0]), 5.0)
    assert 0.0 < info.value.t < 5.0
    assert not np.all(np.isfinite(info.value.state))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"Ts": 0.0}, "Ts must be > 0"),
        ({"Ts": math.nan}, "Ts must be finite"),
        ({"n_sub": 0}, "n_sub must be >= 1"),
        ({"duration": -1.0}, "duration must be > 0"),
        ({"engine": "gpu"}, "engine must be"),
    ],
)
def test_bad_loop_settings(kwargs: dict, match: str) -> None:
    args = {"duration": 0.01, **kwargs}
    duration = args.pop("duration")
    with pytest.raises(ParameterError, match=match):
        simulate(PiezoActuator(), OpenLoop([0.0]), Constant([0.0]), duration, **args)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"m": 0.0}, "m must be > 0"), ({"k": -1.0}, "k must be > 0"),
     ({"c": math.nan}, "c must be finite")],
)
def test_bad_plant_parameters(kwargs: dict, match: str) -> None:
    with pytest.raises(ParameterError, match=match):
        PiezoActuator(**kwargs)


def test_compiled_engine_refuses_python_controllers() -> None:
    with pytest.raises(ParameterError, match="built-in controller"):
        simulate(PiezoActuator(), _Recorder([]), Constant([0.0]), 0.01, engine="compiled")


def test_result_export_round_trip(tmp_path) -> None:
    res = _closed_loop_case()
    npz = np.load(res.to_npz(tmp_path / "r.npz"), allow_pickle=False)
    np.testing.assert_array_equal(npz["x"], res.x)
    np.testing.assert_array_equal(npz["error"], res.signals["error"])
    data = np.genfromtxt(res.to_csv(tmp_path / "r.csv"), delimiter=",", names=True,
                         skip_header=1)
    np.testing.assert_array_equal(data["y"], res.y)
    # no temporary files left behind
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.csv", "r.npz"]
    fig = res.plot()
    assert len(fig.axes) == 3


def test_lumped_disturbance_is_what_the_nominal_model_misses() -> None:
    # Open loop at a constant voltage with no creep: once settled the actuator force
    # k X_s equals k x, so with u = k X_s the lumped d of eq. 31 is the external force.
    plant = PiezoActuator(creep=None)
    kw = {"sensor": Sensor.ideal(), "dac": DAC.ideal()}
    res = simulate(plant, OpenLoop([40.0]), Constant([0.0]), 0.3,
                   force=SwitchedForce(3.0, 0.1), **kw)
    d = res.lumped_disturbance(res.actuator_force)
    np.testing.assert_array_equal(d, res.external_force)
    assert d[150] == 3.0 and d[50] == 0.0
    # a controller force 1 N above the actuator's shows up as +1 N of disturbance
    np.testing.assert_allclose(res.lumped_disturbance(res.actuator_force + 1.0) - d, 1.0)
    with pytest.raises(ValueError, match="u_force"):
        res.lumped_disturbance()
    with pytest.raises(ValueError, match="shape"):
        res.lumped_disturbance(np.zeros(3))


def test_pi_truth_replaces_bouc_wen() -> None:
    # held voltages, 0.6 s each: the slow pole (23.8 1/s) settles to e^-14, so the
    # position at the end of each hold is the PI truth's static output
    from piezodob.hysteresis import PrandtlIshlinskii

    truth = PrandtlIshlinskii([0.0, 5.0, 20.0], [2.5e-6, 0.6e-6, 0.3e-6], offset=1e-6)
    levels = np.array([0.0, 80.0, 30.0, 60.0, 10.0])
    v = np.repeat(levels, 600)
    plant = PiezoActuator(creep=None, pi_truth=truth)
    kw = {"sensor": Sensor.ideal(), "dac": DAC.ideal()}
    fast = simulate(plant, OpenLoop(v), Constant([0.0]), v.size * 1e-3, **kw)
    slow = simulate(plant, OpenLoop(v), Constant([0.0]), v.size * 1e-3, engine="python", **kw)
    np.testing.assert_array_equal(fast.x, slow.x)
    ends = np.arange(1, levels.size + 1) * 600 - 1
    expected = truth.apply(levels, state=truth.apply([0.0], return_state=True)[1])
    slow_pole = (3000.0 - np.sqrt(3000.0**2 - 4 * 2.0 * 70000.0)) / (2 * 2.0)  # 23.8 1/s
    step = np.max(np.abs(np.diff(expected)))
    np.testing.assert_allclose(fast.x[ends], expected, rtol=0,
                               atol=2 * step * np.exp(-slow_pole * 0.6))
