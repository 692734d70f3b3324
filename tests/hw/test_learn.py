"""``hw learn`` against ``sim-controller`` over loopback with the built-in client:
convergence with the servo on and off, every table sent within the limits, the
divergence guard, the stage restored after faults and Ctrl-C, the command line."""

from __future__ import annotations

import contextlib
import json
import math
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from piezodob import cli
from piezodob.control.basic import OpenLoop
from piezodob.control.dynamics import DynamicsModel
from piezodob.control.ilc import convergence, design_filter, guard_stop
from piezodob.errors import DeviceConnectionError, GCSError, UsageError
from piezodob.experiments.bench import bench_from
from piezodob.experiments.csvdata import VXRecord
from piezodob.experiments.fitrecord import fit_record
from piezodob.experiments.modelio import save_model
from piezodob.hw import gcs
from piezodob.hw.axis import Axis
from piezodob.hw.client import SocketLink, connect
from piezodob.hw.learn import first_order_fit, learn
from piezodob.hw.server import ServerFault, SimController
from piezodob.hw.stage import travel
from piezodob.hw.tables import ramp
from piezodob.hw.workflows import RAMP_S, SETTLE_S
from piezodob.hysteresis import decreasing_triangle
from piezodob.sim import Constant, simulate

from .conftest import DAC_LSB, make_server

BENCH = bench_from({})
#: a short periodic reference (0.2 s period), well inside the travel and the sensor's
#: range; 1 ms table points: 200 a period
SINE = "sine:offset=150um,amplitude=100um,frequency=5"
#: with the servo off, 2 Hz (the open loop's corner is at 3.8 Hz)
SINE_OFF = "sine:offset=150um,amplitude=100um,frequency=2"


class Sent:
    """Every wave table and open-loop value the server is sent (``WAV ... PNT``
    segments joined, ``X`` starting a new table)."""

    def __init__(self, srv: SimController) -> None:
        self.tables: list[list[float]] = []
        self.sva: list[float] = []
        execute = srv.interp.execute

        def logged(line: str) -> Any:
            parts = line.split()
            if parts and parts[0] == "WAV" and len(parts) > 6 and parts[3] == "PNT":
                if parts[2] == "X":
                    self.tables.append([])
                self.tables[-1].extend(float(x) for x in parts[6:])
            elif parts and parts[0] == "SVA":
                self.sva.append(float(parts[2]))
            return execute(line)

        srv.interp.execute = logged  # type: ignore[method-assign]


@pytest.fixture(scope="module")
def model_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A hysteresis model of the default bench, identified offline as ``hw identify``
    identifies it on the stage (test_workflows.py shows the two agree): the ramp, the
    settling dwell and one decreasing triangle cycle, at 2 ms, no lag (the learning
    learns the lag; a quick fit, 0.3 % of range)."""
    dt = 2e-3
    _, tri = decreasing_triangle(-20.0, 120.0, 1, 10.0, dt)
    lead = np.concatenate([ramp(0.0, float(tri[0]), round(RAMP_S / dt)),
                           np.full(round(SETTLE_S / dt), tri[0])])
    v = np.concatenate([lead, tri])
    res = simulate(BENCH.plant, OpenLoop(v), Constant(np.zeros(1)), v.size * dt, Ts=dt,
                   v0=0.0, sensor=BENCH.sensor, dac=BENCH.dac, seed=7)
    rec = VXRecord(tri, res.y[lead.size:], np.arange(tri.size) * dt, "m", ",", {})
    fit = fit_record(rec, initial_state="estimate", lag=0)
    path = tmp_path_factory.mktemp("learn-model") / "model.json"
    save_model(fit.fit.model, path, meta=fit.meta)
    return path


@pytest.fixture
def srv() -> Iterator[SimController]:
    s = make_server(speed=50.0)
    yield s
    s.stop()


def _contraction_bound(rep: dict[str, Any], f0: float = 5.0) -> float:
    """The robust contraction at the reference's fundamental of the P-type law the run
    designed, on its first-order fit (module docstring of piezodob.hw.learn): the
    fundamental's error shrinks at least by this per iteration for every loop within
    +-20 % gain and one sample of delay of the fit."""
    f = rep["filter"]
    fit = DynamicsModel((f["fit_dc_gain"] * (1.0 + f["fit_den"][1]) if len(f["fit_den"]) > 1
                         else f["fit_dc_gain"],), tuple(f["fit_den"]), 1,
                        rep["sample_time_s"])
    filt = design_filter(fit, law="p", gain=rep["gain"], kp=f["kp"], lead=f["lead_samples"],
                         q_cutoff_hz=f["q_cutoff_hz"], q_order=f["q_order"])
    return float(convergence(filt, fit, f_hz=np.array([f0])).rho_robust[0])


def test_first_order_fit_recovers_a_first_order_loop() -> None:
    # theory: a period of the exact response of G = K (1 - a) z^-1 / (1 - a z^-1) to a
    # periodic input (the steady state, by the circular response) gives K and a back
    a, K, n, Ts = 0.9, 1.3, 200, 1e-3
    g = DynamicsModel((K * (1 - a),), (1.0, -a), 1, Ts)
    t = np.arange(n) * Ts
    c = 2e-4 + 1e-4 * np.sin(2 * math.pi * 5.0 * t) + 2e-5 * np.sin(2 * math.pi * 15 * t)
    y = np.fft.irfft(np.fft.rfft(c) * g.frequency_response(np.fft.rfftfreq(n, Ts)), n)
    fit = first_order_fit(c, y, Ts)
    assert fit.dc_gain == pytest.approx(K, rel=1e-9)
    assert fit.den[1] == pytest.approx(-a, abs=1e-6)  # the bisection's resolution
    assert fit.delay == 1


def test_the_guard_rule() -> None:
    assert guard_stop([1.0, 0.5, 0.6], 0.05, what="iteration") is None  # one growth
    assert "two iterations" in (guard_stop([1.0, 0.5, 0.6, 0.7], 0.05, what="iteration")
                                or "")
    assert guard_stop([1.0, 0.5, 0.52, 0.54], 0.05) is None  # within the noise's 5 %
    assert "first iteration's" in (guard_stop([1.0, 1.2], 0.05, what="iteration") or "")
    # growth within the non-repeating scatter of the iterations is not counted
    assert guard_stop([1.0, 0.04, 0.043, 0.05], 0.05, [0.1, 0.01, 0.01, 0.01]) is None
    assert guard_stop([1.0, 0.04, 0.06, 0.08], 0.05, [0.1, 0.01, 0.01, 0.01])


def test_servo_on_learning_converges_and_leaves_the_servo_as_it_was(
        srv: SimController, tmp_path: Path) -> None:
    link = connect(*srv.address, client="builtin")
    sent = Sent(srv)
    out = learn(Axis(link), SINE, tmp_path / "on", servo="on", iterations=4)
    rep = out.report
    its = [it["rms_error_um"] for it in out.iterations]
    assert rep["filter"]["law"] == "p" and rep["convergence"]["monotone"]
    # theory: the fundamental's error contracts by rho per iteration (on the loop as
    # fitted, within +-20 % and a sample of delay); the rest is the floor of what does
    # not repeat from one period to the next (noise, 1 nm + 6.9 nm ADC steps), 3 sigma
    rho = _contraction_bound(rep)
    floor = 3.0 * max(it["nonrepeatable_rms_um"] for it in out.iterations) + 0.01
    for j in range(1, len(its)):
        assert its[j] <= rho ** j * its[0] + floor, (j, its, rho, floor)
    assert its[0] / rep["rms_error_um"] >= 20.0  # the target for the servo on
    # each table sent was a target table within the travel
    lo, hi = (x * 1e6 for x in travel(BENCH))
    assert len(sent.tables) == len(its)
    assert all(lo <= min(tb) and max(tb) <= hi for tb in sent.tables)
    # restored: the servo off again (as it was), the voltage back at the start's
    st = srv.stage
    assert not st.servo and st.wg.mode == 0 and abs(st.voltage) <= DAC_LSB
    # outputs: the learned table of one period, the report
    files = {p.name for p in (tmp_path / "on").iterdir()}
    assert {"learned.csv", "record.csv", "report.json", "report.md"} <= files
    learned = np.loadtxt(tmp_path / "on" / "learned.csv", delimiter=",", skiprows=1)
    assert learned.shape == (200, 6)
    np.testing.assert_allclose(learned[:, 4], out.table, rtol=1e-6)
    link.close()


def test_servo_off_learning_converges(srv: SimController, model_file: Path,
                                      tmp_path: Path) -> None:
    link = connect(*srv.address, client="builtin")
    sent = Sent(srv)
    out = learn(Axis(link), SINE_OFF, tmp_path / "off", servo="off", iterations=4,
                model_path=model_file)
    rep = out.report
    its = out.iterations
    assert rep["filter"]["law"] == "p" and rep["settle"] == 2 and rep["cycles"] == 4
    # theory, as with the servo on, for the part of the error that repeats around its
    # mean; the mean itself follows the hysteresis's mean (it moves with the table)
    # and the creep's drift, not the contraction
    rho = _contraction_bound(rep, 1.0 / 0.5)
    floor = 3.0 * max(it["nonrepeatable_rms_um"] for it in its) + 0.01
    for j in range(1, len(its)):
        ac = math.sqrt(max(its[j]["rms_error_um"] ** 2 - its[j]["mean_error_um"] ** 2, 0))
        assert ac <= rho ** j * its[0]["rms_error_um"] + floor, (j, its, rho, floor)
    assert its[0]["rms_error_um"] / rep["rms_error_um"] >= 20.0
    assert all(-20.0 <= min(tb) and max(tb) <= 120.0 for tb in sent.tables)
    assert not srv.stage.servo and abs(srv.stage.voltage) <= DAC_LSB
    link.close()


def test_the_model_files_dynamics_give_the_model_inverse_law(
        srv: SimController, model_file: Path, tmp_path: Path) -> None:
    import shutil

    import scipy.signal

    from piezodob.control.shaping import load_table
    from piezodob.experiments.modelio import add_dynamics

    # the compensated open loop's linear part: the mechanics k / (m s^2 + c s + k)
    # sampled as the recorder samples the generator's linearly interpolated points (a
    # triangle hold, scipy's "foh")
    p = BENCH.plant
    num, den, _ = scipy.signal.cont2discrete(([p.k], [p.m, p.c, p.k]), 1e-3, "foh")
    g = DynamicsModel.from_transfer(np.ravel(num), np.ravel(den), 1e-3)
    path = tmp_path / "model.json"
    shutil.copy(model_file, path)
    add_dynamics(path, "open-loop", g)
    link = connect(*srv.address, client="builtin")
    out = learn(Axis(link), SINE_OFF, tmp_path / "inv", servo="off", iterations=3,
                model_path=path)
    rep, its = out.report, out.iterations
    assert rep["filter"]["law"] == "inverse" and rep["convergence"]["robust"]
    filt = design_filter(g, law="inverse", gain=rep["gain"],
                         q_cutoff_hz=rep["filter"]["q_cutoff_hz"])
    rho = float(convergence(filt, g, f_hz=np.array([2.0])).rho_robust[0])
    floor = 3.0 * max(it["nonrepeatable_rms_um"] for it in its) + 0.01
    for j in range(1, len(its)):
        ac = math.sqrt(max(its[j]["rms_error_um"] ** 2 - its[j]["mean_error_um"] ** 2, 0))
        assert ac <= rho ** j * its[0]["rms_error_um"] + floor, (j, its, rho, floor)
    # the learned table, in control.shaping's format: one period, periodic, bit for bit
    table = load_table(tmp_path / "inv" / "table.json")
    assert table.periodic and table.Ts == 1e-3 and table.meta["servo"] == "off"
    np.testing.assert_array_equal(table.delta[:, 0], out.delta)
    link.close()


def test_tables_beyond_the_limits_are_clipped(srv: SimController, model_file: Path,
                                              tmp_path: Path) -> None:
    link = connect(*srv.address, client="builtin")
    sent = Sent(srv)
    ax = Axis(link)
    # servo on, a reference beyond the travel (-67.7 ... 443.3 um)
    out = learn(ax, "sine:offset=200um,amplitude=300um,frequency=5", tmp_path / "a",
                servo="on", iterations=1, guard=False, q_cutoff_hz=20.0)
    lo, hi = (x * 1e6 for x in travel(BENCH))
    assert out.iterations[0]["clipped_points"] > 0
    assert out.report["clipped_points_total"] > 0
    assert all(lo <= min(tb) and max(tb) <= hi for tb in sent.tables)
    assert max(max(tb) for tb in sent.tables) == pytest.approx(hi, abs=1e-5)
    n = len(sent.tables)
    # servo off, a reference whose inverse reaches beyond 120 V
    out = learn(ax, "sine:offset=300um,amplitude=140um,frequency=5", tmp_path / "b",
                servo="off", iterations=1, model_path=model_file, guard=False,
                q_cutoff_hz=20.0)
    assert out.iterations[0]["clipped_points"] > 0
    assert all(-20.0 <= min(tb) and max(tb) <= 120.0 for tb in sent.tables[n:])
    assert max(max(tb) for tb in sent.tables[n:]) == pytest.approx(120.0, abs=1e-5)
    assert all(-20.0 <= v <= 120.0 for v in sent.sva)
    link.close()


def test_the_guard_stops_a_diverging_law_and_keeps_the_best_table(
        srv: SimController, tmp_path: Path) -> None:
    # the closed loop's model with 0.3 x its gain: L = 1/G_model = 3.3/G, g L G = 2.7,
    # |1 - g L G| = 1.7 at low frequencies: the error grows 1.7x per iteration
    a = math.exp(-2 * math.pi * 60.0 * 1e-3)  # the servo's bandwidth, about 60 Hz
    wrong = DynamicsModel((0.3 * (1 - a),), (1.0, -a), 1, 1e-3)
    link = connect(*srv.address, client="builtin")
    out = learn(Axis(link), SINE, tmp_path / "g", servo="on", iterations=6, dynamics=wrong)
    rep = out.report
    assert rep["convergence"]["monotone"]  # on the wrong model it looks fine
    assert rep["stopped"].startswith("guard")
    assert len(out.iterations) <= 3
    assert out.best == 0 and np.all(out.delta == 0.0)  # iteration 0's table is kept
    its = [it["rms_error_um"] for it in out.iterations]
    assert max(its[1:]) <= 2.0 * its[0]  # stopped at the first growth beyond iteration 0
    assert not srv.stage.servo and abs(srv.stage.voltage) <= DAC_LSB
    link.close()


@pytest.mark.parametrize(("fault", "error"), [
    # 10 Hz, servo on: tables of 500 ramp points and 3 periods of 100, 4 WAV segments
    # each: the 5th is iteration 1's first, the 2nd DRR? iteration 1's record
    (ServerFault("WAV", nth=5, action="error", code=gcs.E_WAV_LENGTH_EXCEEDS_LIMIT),
     GCSError),
    (ServerFault("DRR?", nth=2, action="drop"), DeviceConnectionError),
])
def test_a_fault_mid_learning_leaves_the_stage_restored(tmp_path: Path, fault: ServerFault,
                                                        error: type[Exception]) -> None:
    lost = fault.action == "drop"
    s = make_server(speed=50.0, faults=[fault], watchdog=lost)
    try:
        link = SocketLink(*s.address, timeout=1.0)
        with (pytest.warns(UserWarning, match="could not restore") if lost
              else contextlib.nullcontext()), pytest.raises(error):
            learn(Axis(link), "sine:offset=150um,amplitude=100um,frequency=10",
                  tmp_path / "f", servo="on", iterations=3)
        assert not (tmp_path / "f").exists()
        st = s.stage
        if not lost:  # restored by the client: the servo off again, the voltage back
            assert st.wg.mode == 0 and not st.servo and abs(st.voltage) <= DAC_LSB
            assert link.query("ERR?") == "0\n"
        link.close()
        for _ in range(100):  # the watchdog (link lost), or the ramp done
            if st.wg.mode == 0 and not st.servo and abs(st.voltage) <= DAC_LSB:
                break
            time.sleep(0.02)
        assert st.wg.mode == 0 and not st.servo and abs(st.voltage) <= DAC_LSB
    finally:
        s.stop()


def test_ctrl_c_keeps_the_best_table_and_restores(srv: SimController,
                                                  tmp_path: Path) -> None:
    link = connect(*srv.address, client="builtin")

    def progress(msg: str) -> None:
        if msg.startswith("learn: iteration 2/"):
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        learn(Axis(link), SINE, tmp_path / "c", servo="on", iterations=5, progress=progress)
    rep = json.loads((tmp_path / "c" / "report.json").read_text())
    # interrupted as iteration 2 had been measured: three iterations, all reported
    assert rep["stopped"].startswith("interrupted") and len(rep["iterations"]) == 3
    assert not srv.stage.servo and abs(srv.stage.voltage) <= DAC_LSB
    link.close()


def test_command_line(srv: SimController, tmp_path: Path, capsys: pytest.CaptureFixture[str]
                      ) -> None:
    host, port = srv.address
    base = ["hw", "learn", "--host", host, "--port", str(port), "--client", "builtin"]
    rc = cli.main([*base, "--reference", SINE, "--servo", "on", "--iterations", "1",
                   "--out", str(tmp_path / "cl"), "--json"])
    assert rc == 0
    rep = json.loads(capsys.readouterr().out)
    assert [it["iteration"] for it in rep["iterations"]] == [0, 1]
    assert all({"rms_error_um", "max_error_um"} <= it.keys() for it in rep["iterations"])
    for bad, what in [(["--reference", "sine:offset=1"], "needs amplitude, frequency"),
                      (["--reference", SINE], "needs --model"),
                      (["--reference", SINE, "--servo", "on", "--iterations", "0"],
                       "--iterations"),
                      (["--reference", SINE, "--servo", "on", "--gain", "2.5"], "--gain"),
                      (["--reference", SINE, "--servo", "on", "--settle", "3", "--cycles",
                        "3"], "--settle"),
                      (["--reference", "sine:offset=150um,amplitude=100um,frequency=3",
                        "--servo", "on"], "whole number")]:
        rc = cli.main([*base, *bad, "--out", str(tmp_path / "bad")])
        err = capsys.readouterr().err
        assert rc == 2 and what in err and "Traceback" not in err, (bad, err)
    assert not (tmp_path / "bad").exists()


def test_settings_are_refused_before_anything_moves() -> None:
    from .conftest import FakeController

    fake = FakeController()
    try:
        link = SocketLink(*fake.address, timeout=1.0)
        with pytest.raises(UsageError, match="--servo"):
            learn(Axis(link), SINE, "unused", servo="maybe")  # type: ignore[arg-type]
        with pytest.raises(UsageError, match="needs the hysteresis model"):
            learn(Axis(link), SINE, "unused", servo="off")
        link.close()
        assert fake.lines == []  # not one command
    finally:
        fake.close()
