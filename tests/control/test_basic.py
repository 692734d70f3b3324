"""The simple controllers: their laws, one tick at a time."""

from __future__ import annotations

import numpy as np
import pytest

from piezodob.control import InverseFeedforward, LinearFeedback, OpenLoop
from piezodob.errors import ParameterError, PiezodobTypeError
from piezodob.hysteresis import ModifiedPI, PrandtlIshlinskii


def _run(ctrl, y: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    s = ctrl.initial_state()
    u = np.empty(1)
    sig = np.empty(len(ctrl.signal_names))
    us, sigs = [], []
    for k in range(y.size):
        ref = np.array([[r[k]], [0.0], [0.0]])
        ctrl.step(s, k, y[k : k + 1], ref, np.full(3, np.nan), u, sig)
        us.append(u[0])
        sigs.append(sig.copy())
    return np.array(us), np.array(sigs)


def test_open_loop_holds_the_last_command() -> None:
    u, _ = _run(OpenLoop([1.0, 2.0, 3.0]), np.zeros(5), np.zeros(5))
    np.testing.assert_array_equal(u, [1, 2, 3, 3, 3])


def test_linear_feedback_law() -> None:
    y = np.array([0.0, 0.5, 1.5, 2.0])
    r = np.array([1.0, 1.0, 2.0, 2.0])
    ctrl = LinearFeedback(kp=2.0, ki=10.0, Ts=0.1, u0=0.5, g_ff=3.0)
    u, sig = _run(ctrl, y, r)
    e = r - y
    np.testing.assert_allclose(u, 0.5 + 3.0 * r + 2.0 * e + 10.0 * 0.1 * np.cumsum(e))
    np.testing.assert_allclose(sig[:, 0], e)


@pytest.mark.parametrize("model", [
    PrandtlIshlinskii([0.0, 5.0, 12.0], [3e-6, 0.5e-6, 0.2e-6], offset=1e-6),
    ModifiedPI([0.0, 5.0, 12.0], [3e-6, 0.5e-6, 0.2e-6], [0.0, 2e-4], [1.0, -0.3]),
])
def test_inverse_feedforward_is_the_exact_inverse(model) -> None:
    r = 150e-6 + 100e-6 * np.sin(np.linspace(0.0, 12.0, 400))
    u, _ = _run(InverseFeedforward(model), np.zeros(r.size), r)
    expected = model.inverse().apply(r, state=model.inverse_state())
    np.testing.assert_allclose(u, expected, rtol=0, atol=1e-12)
    # and the forward model maps the voltages back onto the reference
    np.testing.assert_allclose(model.apply(u), r, rtol=0, atol=1e-15)


def test_inverse_feedforward_feedback_acts_on_position() -> None:
    model = PrandtlIshlinskii([0.0], [2e-6])  # linear: H^-1(x) = x / 2e-6
    y = np.array([0.0, 1e-6])
    r = np.array([1e-6, 1e-6])
    u, sig = _run(InverseFeedforward(model, kp=0.5, ki=100.0), y, r)
    e = r - y
    x_cmd = r + 0.5 * e + 100.0 * 1e-3 * np.cumsum(e)
    np.testing.assert_allclose(sig[:, 1], x_cmd, rtol=1e-12)
    np.testing.assert_allclose(u, x_cmd / 2e-6, rtol=1e-12)


def test_bad_controller_parameters() -> None:
    with pytest.raises(ParameterError, match="kp must be >= 0"):
        LinearFeedback(kp=-1.0)
    with pytest.raises(ParameterError, match="Ts must be > 0"):
        LinearFeedback(kp=1.0, Ts=0.0)
    with pytest.raises(ParameterError, match=r"weights\[0\]"):
        InverseFeedforward(PrandtlIshlinskii([0.0, 1.0], [0.0, 1.0]))
    with pytest.raises(PiezodobTypeError, match="PI hysteresis model"):
        InverseFeedforward("model")
    with pytest.raises(ParameterError, match=r"commands\[1\]"):
        OpenLoop([0.0, np.nan])


def test_a_checked_controller_is_checked_again_for_another_period() -> None:
    """check_controller notes that an immutable built-in passed it for one Ts; another
    Ts is checked again (and refused), and a copy made by dataclasses.replace is new."""
    import dataclasses

    from piezodob.control.base import check_controller
    from piezodob.errors import TimebaseError
    from piezodob.plants import PiezoActuator
    from piezodob.sim import Constant, simulate

    c = LinearFeedback(kp=0.0, ki=0.0, Ts=1e-3)
    check_controller(c, 1e-3, with_state=False)
    check_controller(c, 1e-3, with_state=False)  # the noted pass
    with pytest.raises(TimebaseError, match=r"designed for Ts = 0\.001 s but the loop "
                                            r"runs at Ts = 0\.002 s"):
        check_controller(c, 2e-3, with_state=False)
    with pytest.raises(TimebaseError):
        simulate(PiezoActuator(), c, Constant([0.0]), 0.01, Ts=2e-3)
    res = simulate(PiezoActuator(), c, Constant([0.0]), 0.01)
    assert res.status == "ok"
    other = dataclasses.replace(c, Ts=2e-3)  # a new object: checked on its own
    check_controller(other, 2e-3, with_state=False)
    with pytest.raises(TimebaseError):
        check_controller(other, 1e-3, with_state=False)
