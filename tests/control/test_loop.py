"""The linearised loop as python-control systems (control/loop.py, issue 27 item 1).

References: python-control's own margins, the PID law written out by hand (its class
docstring), the algebra of S, T and the delay, the ZOH plant's dependence on m/k and
c/k only.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from piezodob.control import PIDFeedforward
from piezodob.control.loop import PATHS, LoopPoint
from piezodob.control.margins import corner_margins, loop_margins
from piezodob.errors import ParameterError
from piezodob.experiments.registry import build_controller
from piezodob.hysteresis import PrandtlIshlinskii

ct = pytest.importorskip("control")

LINEAR = PrandtlIshlinskii(np.array([0.0]), np.array([3e-6]))
TS = 1e-3
# points on the unit circle away from z = 1 (the integrators' pole)
Z = np.exp(1j * np.array([0.5, 5.0, 50.0, 300.0, 1500.0, 3000.0]) * TS)


def _at(sys_: object, z: np.ndarray = Z) -> np.ndarray:
    return np.array([complex(sys_(zi)) for zi in z])  # type: ignore[operator]


@pytest.fixture(scope="module")
def pid() -> LoopPoint:
    return LoopPoint(build_controller("pid-ff", LINEAR, Ts=TS))


@pytest.mark.parametrize(("name", "delay"), [("pid-ff", 0), ("pid-ff", 1),
                                             ("mdob-smc1", 0), ("smc", 1)])
def test_python_control_margins_agree_with_loop_margins(name: str, delay: int) -> None:
    """python-control's stability_margins on a frequency grid of L (its 'frd' method:
    crossings bracketed on the grid, then refined on the system) against
    loop_margins (bracketed on its grid, refined by bisection): both solve |L| = 1 and
    Im L = 0 on the exact response, so they agree far below the grids' spacing
    (2000 points per 4.5 decades: 0.5 % in frequency); 1e-6 relative."""
    p = LoopPoint(build_controller(name, LINEAR, Ts=TS), delay=delay)
    ours = loop_margins(p.controller, delay)
    w = np.geomspace(0.1, math.pi / TS * (1 - 1e-9), 2000)
    gm, pm, _, _, wgc, _ = ct.stability_margins(ct.frd(p.loop(), w))
    assert pm == pytest.approx(ours.phase_margin_deg, rel=1e-6)
    assert wgc == pytest.approx(ours.crossover_rad_s, rel=1e-6)
    assert gm == pytest.approx(ours.gain_margin, rel=1e-6)
    assert p.margins() == ours


def test_s_plus_t_is_one_and_s_inverts_one_plus_l(pid: LoopPoint) -> None:
    for point in (pid, pid.with_delay(1)):
        S, T, L = _at(point.sensitivity()), _at(point.complementary_sensitivity()), \
            _at(point.loop())
        np.testing.assert_allclose(S + T, 1.0, rtol=0, atol=1e-9)
        np.testing.assert_allclose(S * (1.0 + L), 1.0, rtol=1e-9)


def test_pid_controller_is_the_hand_derived_discrete_pid() -> None:
    """y -> v of the PID (e = -y, reference 0; the linear inverse v = x_cmd / w):
    C(z) = -(kp + ki Ts z / (z - 1) + kd (z - 1) / ((tau_d + Ts) z - tau_d)) / w."""
    kp, ki, kd, tau = 8.5, 665.0, 2e-3, 1.5e-3
    p = LoopPoint(PIDFeedforward(LINEAR, kp=kp, ki=ki, kd=kd, tau_d=tau, Ts=TS))
    hand = -(kp + ki * TS * Z / (Z - 1) + kd * (Z - 1) / ((tau + TS) * Z - tau)) / p.gain
    np.testing.assert_allclose(_at(p.to_tf("controller")), hand, rtol=1e-6)
    np.testing.assert_allclose(_at(p.controller_system()), hand, rtol=1e-6)
    # the state e_prev adds a pole at 0 that a zero at 0 cancels
    poles = np.sort(np.real(ct.poles(p.to_tf("controller").minreal(1e-6))))
    np.testing.assert_allclose(poles, [tau / (tau + TS), 1.0], atol=1e-6)


def test_the_delayed_loop_is_the_nominal_times_z_to_the_minus_one(pid: LoopPoint) -> None:
    assert pid.d == 0 and pid.with_delay(1).d == 1
    np.testing.assert_allclose(_at(pid.with_delay(1).loop()), _at(pid.loop()) / Z,
                               rtol=1e-12)
    # and the controller is not re-told: the unannounced delay
    assert pid.with_delay(1).controller.delay == 0


def test_the_corners_are_eight_distinct_plants(pid: LoopPoint) -> None:
    corners = pid.corners(0.2)
    triples = {(p.m, p.c, p.k) for p in corners}
    assert len(triples) == 8
    for triple in triples:
        for r in np.array(triple) / (2.0, 3000.0, 70000.0):
            assert min(abs(r - 0.8), abs(r - 1.2)) < 1e-12
    responses = [_at(p.plant()) for p in corners]
    nominal = _at(pid.plant())
    # G depends on m/k and c/k only: the two uniform scalings are the nominal plant,
    # the other six differ from it and from each other
    same = [i for i, r in enumerate(responses) if np.allclose(r, nominal, rtol=1e-9)]
    assert same == [0, 7]
    distinct = [responses[i] for i in range(1, 7)] + [nominal]
    for i, a in enumerate(distinct):
        for b in distinct[i + 1:]:
            assert not np.allclose(a, b, rtol=1e-3)
    # the order and margins of corner_margins
    for p, (pmck, lm) in zip(corners, corner_margins(pid.controller, 0.2, n_freq=4000),
                             strict=True):
        assert (p.m, p.c, p.k) == pytest.approx(pmck)
        assert p.margins().phase_margin_deg == pytest.approx(lm.phase_margin_deg, rel=1e-9)


@pytest.mark.parametrize("name", ["pid-ff", "mdob-smc1"])
def test_step_response_settles_at_the_dc_gain(name: str) -> None:
    """The stable loop's step tends to T(1): after n samples the transient is below
    rho^n of its start (rho the closed loop's spectral radius)."""
    p = LoopPoint(build_controller(name, LINEAR, Ts=TS))
    rho = p.margins().spectral_radius
    n = math.ceil(math.log(1e-10) / math.log(rho))
    t, y = p.step_response(n)
    assert t[1] == pytest.approx(TS) and t.size == n
    dc = complex(p.complementary_sensitivity()(1.0)).real
    assert y[-1] == pytest.approx(dc, abs=1e-6)
    assert dc == pytest.approx(1.0, abs=1e-9)  # integral action: T(1) = 1


def test_disturbance_to_error_is_minus_g_s(pid: LoopPoint) -> None:
    for input_ in ("force", "voltage"):
        E = _at(pid.disturbance_to_error(input_))
        np.testing.assert_allclose(E, -_at(pid.plant(input_)) * _at(pid.sensitivity()),
                                   rtol=1e-9)
    # a force of F is a voltage of F / (k w); the PID's integral rejects a constant one
    np.testing.assert_allclose(_at(pid.plant("force")) * pid.k * pid.gain,
                               _at(pid.plant()), rtol=1e-12)
    assert abs(complex(pid.disturbance_to_error()(1.0))) < 1e-12


@pytest.mark.parametrize("delay", [0, 1])
def test_the_figures_numpy_responses_are_python_controls(pid: LoopPoint, delay: int) -> None:
    """responses() (what the figures draw, without python-control) equals the
    python-control systems' frequency responses to rounding."""
    p = pid.with_delay(delay)
    w = np.geomspace(1.0, 0.99 * math.pi / p.Ts, 50)
    L, S, E = p.responses(w)
    for got, system in ((L, p.loop()), (S, p.sensitivity()),
                        (E, p.disturbance_to_error("force"))):
        ref = np.asarray(system(np.exp(1j * w * p.Ts))).ravel()
        np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12 * np.abs(ref).max())


def test_closed_loop_poles_are_the_margins_spectral_radius(pid: LoopPoint) -> None:
    for point in (pid, pid.with_delay(1), pid.with_plant(2.4, 2400.0, 84000.0)):
        rho = float(np.max(np.abs(np.linalg.eigvals(point.sensitivity().A))))
        assert rho == pytest.approx(point.margins().spectral_radius, rel=1e-9)


def test_every_path_by_name(pid: LoopPoint) -> None:
    for path in PATHS:
        ss = pid.to_statesp(path)
        assert ss.dt == TS and ss.ninputs == ss.noutputs == 1
        assert isinstance(pid.to_tf(path), ct.TransferFunction)
    with pytest.raises(ParameterError, match="path must be one of"):
        pid.to_statesp("open-loop")
    with pytest.raises(ParameterError, match="input must be"):
        pid.plant("current")


def test_feedforward_alone_has_no_loop() -> None:
    p = LoopPoint(build_controller("ff", LINEAR, Ts=TS))
    np.testing.assert_allclose(_at(p.loop()), 0.0, atol=0)
    np.testing.assert_allclose(_at(p.sensitivity()), 1.0)


def test_bad_operating_points_are_refused(pid: LoopPoint) -> None:
    with pytest.raises(ParameterError, match="m"):
        LoopPoint(pid.controller, m=0.0)
    with pytest.raises(ParameterError, match="delay"):
        LoopPoint(pid.controller, delay=2)
    with pytest.raises(ParameterError, match="spread"):
        pid.corners(1.5)


def test_importing_the_module_or_the_cli_does_not_import_python_control() -> None:
    code = ("import sys, piezodob.control.loop, piezodob.report.analysis, piezodob.cli; "
            "print('control' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False"
