"""The simulated controller's stage without sockets: the chunked, real-time run is the
simulator's loop (same kernels, same noise stream), and the wave generator, recorder
and servo behave as documented."""

from __future__ import annotations

import numpy as np
import pytest

from piezodob.control.basic import OpenLoop
from piezodob.errors import GCSError, ParameterError
from piezodob.experiments.bench import bench_from
from piezodob.hw import gcs
from piezodob.hw.stage import (
    MAX_CHUNK,
    ON_TARGET_SETTLE_S,
    ON_TARGET_WINDOW_UM,
    SimulatedStage,
    servo_gains,
    wave_output,
)
from piezodob.plants.forces import SwitchedForce
from piezodob.sim import Constant, simulate

BENCH = bench_from({})
TS = 50e-6


def test_the_chunked_stage_is_the_simulators_loop() -> None:
    force = SwitchedForce(2.0, t_on=0.01, t_off=0.05, rise_time=0.005)
    st = SimulatedStage(BENCH, force, seed=3)  # one tick at the safe 0 V
    st.advance(1234)
    st.set_record_rate(1)
    st.configure_record(1, "1", 2)
    st.configure_record(2, "1", 7)
    plan = [(30.0, 5 * MAX_CHUNK + 17), (-5.0, 2 * MAX_CHUNK), (80.0, 999)]
    v = [np.zeros(1 + 1234)]
    for i, (volts, n) in enumerate(plan):
        st.set_trigger(1 if i == 0 else 0)  # the first SVA starts the record
        st.set_open_loop(volts)
        st.advance(n)
        v.append(np.full(n, volts))
    seq = np.concatenate(v)
    res = simulate(BENCH.plant, OpenLoop(seq), Constant(np.zeros(1)), seq.size * TS, Ts=TS,
                   v0=0.0, sensor=BENCH.sensor, dac=BENCH.dac, force=force, seed=3)
    k0 = 1 + 1234  # the record starts with the first SVA
    rec = st.read_record([1, 2], 1, st.recorded)
    assert rec.shape[0] == seq.size - k0
    # the force is re-based per chunk (a switching time minus the chunk's start):
    # rounding of the times only
    np.testing.assert_allclose(rec[:, 0], res.y[k0:] * 1e6, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(rec[:, 1], res.v[k0:])


def test_wave_output_hold_and_linear() -> None:
    pts = np.array([0.0, 10.0, 20.0])
    cyc = np.arange(12)
    np.testing.assert_array_equal(wave_output(pts, cyc, 2, 0),
                                  [0, 0, 10, 10, 20, 20, 0, 0, 10, 10, 20, 20])
    np.testing.assert_allclose(wave_output(pts, cyc, 2, 1),
                               [0, 5, 10, 15, 20, 10, 0, 5, 10, 15, 20, 10])


def test_finite_cycles_hold_the_last_point_and_stop() -> None:
    st = SimulatedStage(BENCH)
    st.define_wave(1, False, np.array([0.0, 40.0, 80.0]))
    st.select_wave(1)
    st.set_cycles(2)
    st.set_table_rate(10, 1)
    st.start_wave(1)
    st.advance(59)
    assert st.wg.mode == 1
    st.advance(100)
    assert st.wg.mode == 0  # after 2 x 3 points x 10 cycles
    assert st.sva == pytest.approx(80.0, abs=0.01)  # the output stays where it ended
    st.advance(100)
    assert st.voltage == pytest.approx(80.0, abs=0.01)


def test_servo_gains_and_bumpless_switch() -> None:
    kp, ki = servo_gains(BENCH)
    p = BENCH.plant
    slow = (p.c - np.sqrt(p.c**2 - 4 * p.m * p.k)) / (2 * p.m)
    assert ki / kp == pytest.approx(slow, rel=1e-12)  # the zero cancels the slow pole
    st = SimulatedStage(BENCH)
    st.set_open_loop(40.0)
    st.advance(40000)
    x0, v0 = st.position_um, st.voltage
    st.set_servo(True)
    assert st.target_um == x0
    st.advance(1)
    # no jump: the integrator holds v0, and kp acts on one sample's noise and ADC
    # rounding (1 nm RMS, 6.4 nm steps): at most kp (6 sigma + 2 steps)
    lsb = BENCH.sensor.lsb
    assert abs(st.voltage - v0) <= kp * (6e-9 + 2 * lsb)
    st.move(x0 + 50.0)
    st.advance(20000)
    assert st.on_target and st.position_um == pytest.approx(x0 + 50.0, abs=0.05)


def test_on_target_is_the_window_held_for_the_settle_time() -> None:
    """``ONT``: servo on, no wave, and every reading of the last ``settle`` cycles
    within the window; checked cycle by cycle against the rule applied to the readings,
    through a step whose creep tail passes through the window and leaves it again."""
    st = SimulatedStage(BENCH)
    st.set_servo(True)
    st.define_wave(1, False, np.linspace(100.0, 110.0, 100))
    st.select_wave(1)
    st.set_cycles(0)
    st.start_wave(1)
    st.advance(5000)
    assert not st.on_target  # a wave runs
    st.start_wave(0)
    st.move(100.0)
    settle = round(ON_TARGET_SETTLE_S / st.servo_time)
    inside, ont = [], []
    for _ in range(20000):
        st.advance(1)
        inside.append(abs(st.position_um - 100.0) <= ON_TARGET_WINDOW_UM)
        ont.append(st.on_target)
    run = 0
    expected = []
    for ok in inside:
        run = run + 1 if ok else 0
        expected.append(run >= settle)
    assert ont == expected
    left = [k for k in range(1, len(expected)) if expected[k - 1] and not expected[k]]
    assert left, "the case is not exercised: on target and then off it again"
    assert expected[-1]  # settled in the end


def test_refusals_carry_gcs_codes() -> None:
    st = SimulatedStage(BENCH)
    with pytest.raises(GCSError) as e:
        st.move(10.0)
    assert e.value.code == gcs.E_MOVE_WITHOUT_SERVO
    with pytest.raises(GCSError) as e:
        st.set_open_loop(121.0)
    assert e.value.code == gcs.E_VOLTAGE_OUT_OF_LIMITS
    with pytest.raises(ParameterError, match="safe_voltage"):
        SimulatedStage(BENCH, safe_voltage=500.0)
    with pytest.raises(ParameterError, match="servo_time"):
        SimulatedStage(BENCH, servo_time=1.0)


def test_go_safe_ramps_to_the_safe_voltage() -> None:
    from piezodob.hw.stage import SAFE_SLEW

    st = SimulatedStage(BENCH)
    st.set_open_loop(100.0)
    st.advance(1000)
    st.go_safe()
    st.advance(round(0.1 / TS))
    assert st.voltage == pytest.approx(100.0 - SAFE_SLEW * 0.1, abs=0.01)  # no jump
    assert st.moving  # "#5": the ramp is motion
    st.advance(round(0.5 / TS))
    assert st.voltage == pytest.approx(0.0, abs=0.01) and st.sva == 0.0
    assert not st.moving
    st.set_open_loop(50.0)
    st.go_safe()
    st.set_open_loop(20.0)  # an SVA ends the ramp where it asks
    st.advance(round(1.0 / TS))
    assert st.voltage == pytest.approx(20.0, abs=0.01)
