"""The hardware workflows against ``sim-controller`` over loopback: identification and
feedforward match the offline simulation of the same tables; safety; faults (a cut
connection, a timeout, an error in the middle of an upload); the command line; the
PIPython path when PIPython is importable."""

from __future__ import annotations

import contextlib
import json
import time
from pathlib import Path

import numpy as np
import pytest

from piezodob import cli
from piezodob.control.basic import OpenLoop
from piezodob.errors import DeviceConnectionError, DeviceTimeoutError, GCSError, UnsafeStateError
from piezodob.experiments.bench import bench_from
from piezodob.experiments.csvdata import VXRecord, read_record
from piezodob.experiments.fitrecord import fit_record
from piezodob.experiments.modelio import save_model
from piezodob.hw import gcs
from piezodob.hw.axis import Axis
from piezodob.hw.client import SocketLink, connect, pipython_available
from piezodob.hw.server import ServerFault, SimController
from piezodob.hw.stage import wave_output
from piezodob.hw.tables import feedforward_tables, parse_reference, ramp
from piezodob.hw.workflows import RAMP_S, SETTLE_S, feedforward, identify
from piezodob.hysteresis import decreasing_triangle, random_quasistatic
from piezodob.sim import Constant, simulate

from .conftest import DAC_LSB, make_server

BENCH = bench_from({})
SERVO = 50e-6
RATE = 20  # 1 ms table points at 20 kHz
SINE = "sine:offset=150um,amplitude=100um,frequency=1"


def _offline(v: np.ndarray, Ts: float, v0: float) -> np.ndarray:
    """The bench's sensor reading for the voltage sequence ``v`` (one value per tick),
    sample ``k`` taken at ``t_k`` before ``v_k`` is applied, as the recorder does."""
    res = simulate(BENCH.plant, OpenLoop(v), Constant(np.zeros(1)), v.size * Ts, Ts=Ts,
                   v0=v0, sensor=BENCH.sensor, dac=BENCH.dac, seed=7)
    return res.y


@pytest.fixture(scope="module")
def offline_fit(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    """The offline identification of the same experiment at 1 kHz (from rest at the
    safe 0 V: the ramp to the first point, the settling dwell, the triangle), saved as
    a model."""
    _, tri = decreasing_triangle(-20.0, 120.0, 3, 20.0, 1e-3)
    lead = np.concatenate([ramp(0.0, float(tri[0]), round(RAMP_S / 1e-3)),
                           np.full(round(SETTLE_S / 1e-3), tri[0])])
    y = _offline(np.concatenate([lead, tri]), 1e-3, 0.0)[lead.size:]
    v = tri
    rec = VXRecord(v, y, np.arange(v.size) * 1e-3, "m", ",", {})
    res = fit_record(rec, initial_state="estimate", lag="auto")
    path = tmp_path_factory.mktemp("offline") / "model.json"
    save_model(res.fit.model, path, meta=res.meta)
    return path, res


def _validation() -> VXRecord:
    _, v = random_quasistatic(-20.0, 120.0, 8, 10.0, 1e-3, np.random.default_rng(3))
    y = _offline(v, 1e-3, float(v[0]))
    return VXRecord(v, y, np.arange(v.size) * 1e-3, "m", ",", {})


def test_identify_matches_the_offline_identification(tmp_path: Path, offline_fit) -> None:
    srv = make_server(speed=200.0)
    try:
        link = connect(*srv.address, client="builtin")
        out = identify(Axis(link), tmp_path / "id", cycles=3, period=20.0)
        link.close()
    finally:
        srv.stop()
    assert not out.poor
    files = {p.name for p in (tmp_path / "id").iterdir()}
    assert {"model.json", "record.csv", "report.json", "report.md", "manifest.json"} <= files
    # the raw record is one piezodob identify reads, in metres
    rec = read_record(tmp_path / "id" / "record.csv")
    assert rec.x_unit == "um" and np.allclose(rec.x, out.x, rtol=1e-9, atol=1e-15)
    # the model predicts a validation record of the truth as well as the offline one
    from piezodob.experiments.modelio import load_model

    _, off = offline_fit
    val = _validation()

    def rms(model) -> float:  # from the relaxed state, both alike
        e = np.asarray(model.apply(val.v)) - val.x
        return float(np.sqrt(np.mean(e * e)))

    hw_rms = rms(load_model(tmp_path / "id" / "model.json"))
    off_rms = rms(off.fit.model)
    assert hw_rms <= 1.25 * off_rms, (hw_rms, off_rms)
    assert out.report["rms_error_pct"] <= 1.25 * off.fit.report.rms_error_pct


def test_feedforward_matches_the_offline_simulation_of_its_table(tmp_path: Path,
                                                                  offline_fit) -> None:
    model_path, off = offline_fit
    srv = make_server(speed=100.0)
    try:
        link = connect(*srv.address, client="builtin")
        v_start = Axis(link).voltage()
        ff = feedforward(Axis(link), model_path, SINE, tmp_path / "ff", cycles=2)
        link.close()
    finally:
        srv.stop()
    rep = ff.report
    assert rep["rms_improvement"] > 2.0  # the compensation works on the truth
    # the same table (ramp, points, the generator's interpolation) offline at 20 kHz
    spec = parse_reference(SINE)
    dt = RATE * SERVO
    xd, v_inv, _ = feedforward_tables(off.fit.model, spec, dt, 2, tuple(off.meta[
        "input_range"]), off.meta["lag"]["seconds"])
    n_ramp = round(RAMP_S / dt)
    full = np.concatenate([ramp(v_start, float(v_inv[0]), n_ramp), v_inv])
    cycles = np.arange(full.size * RATE)
    vals = wave_output(full, cycles, RATE, 1)
    vals[cycles >= (full.size - 1) * RATE] = full[-1]
    y = _offline(vals, SERVO, v_start)[::RATE][n_ramp:]
    k0 = round(spec.period / dt)
    e = (y - xd)[k0:]
    off_rms = float(np.sqrt(np.mean(e * e)) * 1e6)
    # the runs differ only in the sensor noise's draw (1 nm RMS, 6.4 nm ADC steps)
    assert rep["inverse"]["rms_error_um"] == pytest.approx(off_rms, rel=0.02, abs=0.005)
    np.testing.assert_allclose(ff.v_inverse, v_inv, atol=DAC_LSB)  # DAC steps
    report = json.loads((tmp_path / "ff" / "report.json").read_text())
    assert report["inverse"] == rep["inverse"]


def test_closed_loop_and_running_axes_are_refused_unless_told(tmp_path: Path) -> None:
    srv = make_server(speed=200.0)
    try:
        link = connect(*srv.address, client="builtin")
        link.command("SVO 1 1")
        link.command("MOV 1 120")
        with pytest.raises(UnsafeStateError, match="closed loop"):
            identify(Axis(link), tmp_path / "a", cycles=1, period=2.0)
        assert not (tmp_path / "a").exists()
        identify(Axis(link), tmp_path / "b", cycles=2, period=4.0, allow_closed_loop=True,
                 accept_poor_fit=True)
        assert link.query("SVO? 1") == "1=1\n"  # restored, with its target
        assert gcs.parse_items(link.query("MOV? 1"))["1"] == ["120.0"]
        link.command("SVO 1 0")
        link.command("WAV 1 X LIN 1000 10 0 1000 0 0")
        link.command("WSL 1 1")
        link.command("WGC 1 0")
        link.command("WGO 1 1")
        with pytest.raises(UnsafeStateError, match="wave generator is running"):
            feedforward(Axis(link), tmp_path / "b" / "model.json", SINE, tmp_path / "c")
        link.close()
    finally:
        srv.stop()


def test_no_table_beyond_the_voltage_limits_is_sent(tmp_path: Path, offline_fit) -> None:
    model_path, _ = offline_fit
    srv = make_server(speed=200.0)
    try:
        link = connect(*srv.address, client="builtin")
        with pytest.raises(UnsafeStateError, match="outside the controller's limits"):
            feedforward(Axis(link), model_path, "sine:offset=300um,amplitude=200um,"
                        "frequency=1", tmp_path / "ff")
        assert srv.stage.waves == {} and not (tmp_path / "ff").exists()
        ax = Axis(link)
        ax.voltage_limits()
        with pytest.raises(UnsafeStateError, match="point 1 is 121"):
            ax.upload_wave(np.array([0.0, 121.0]))
        with pytest.raises(UnsafeStateError, match="point 0 is -21"):
            ax.set_open_loop(-21.0)
        assert srv.stage.waves == {}
        link.close()
    finally:
        srv.stop()


@pytest.mark.parametrize(("fault", "error"), [
    (ServerFault("WGO?", nth=3, action="drop"), DeviceConnectionError),
    (ServerFault("DRL?", nth=1, action="stall"), DeviceTimeoutError),
    (ServerFault("WAV", nth=3, action="error", code=gcs.E_WAV_LENGTH_EXCEEDS_LIMIT),
     GCSError),
])
def test_faults_leave_the_stage_safe_and_no_output(tmp_path: Path, offline_fit,
                                                   fault: ServerFault,
                                                   error: type[Exception]) -> None:
    model_path, _ = offline_fit
    lost = fault.action == "drop"
    # with the link alive the client restores the stage (the watchdog is off to show
    # it); with the link cut only the controller's watchdog can
    srv = make_server(speed=5.0, faults=[fault], watchdog=lost)
    sva: list[float] = []  # every open-loop value the server is sent
    execute = srv.interp.execute

    def logged(line: str):  # type: ignore[no-untyped-def]
        if line.startswith("SVA "):
            sva.append(float(line.split()[2]))
        return execute(line)

    srv.interp.execute = logged  # type: ignore[method-assign]
    try:
        link = SocketLink(*srv.address, timeout=0.5)
        with (pytest.warns(UserWarning, match="could not restore") if lost
              else contextlib.nullcontext()), pytest.raises(error):
            feedforward(Axis(link), model_path, SINE, tmp_path / "ff")
        assert not (tmp_path / "ff").exists()
        st = srv.stage
        if not lost:  # restored by the client, before it reports
            assert st.wg.mode == 0 and not st.servo and abs(st.sva) <= DAC_LSB
            assert link.query("ERR?") == "0\n"  # and the link is in step
            if len(sva) > 2:  # the restore ramped, 1 V at a time
                assert np.max(np.abs(np.diff(sva[1:]))) <= 1.0 + 1e-6
        link.close()
        for _ in range(100):  # the watchdog's ramp to the safe voltage (200 V/s)
            if st.wg.mode == 0 and abs(st.voltage) <= DAC_LSB:
                break
            time.sleep(0.02)
        assert st.wg.mode == 0 and not st.servo
        assert abs(st.voltage) <= DAC_LSB  # the safe 0 V
    finally:
        srv.stop()


def test_a_link_that_lost_step_drains_the_late_reply() -> None:
    import socket
    import threading

    listener = socket.create_server(("127.0.0.1", 0))
    answers: list[bytes] = []

    def controller() -> None:
        conn, _ = listener.accept()
        conn.recv(100)  # "POS? 1": answered too late
        time.sleep(0.15)
        conn.sendall(b"1=5.0\n")
        answers.append(conn.recv(100))  # the ERR? after the drain
        conn.sendall(b"0\n")
        time.sleep(0.1)
        conn.close()

    th = threading.Thread(target=controller)
    th.start()
    link = SocketLink(*listener.getsockname()[:2], timeout=0.1)
    with pytest.raises(DeviceTimeoutError):
        link.query("POS? 1")  # answered after 0.3 s: drained, its ERR? gets "0"
    th.join()
    link.close()
    listener.close()
    assert answers and answers[0].startswith(b"ERR?")


def test_command_line_workflow(tmp_path: Path, offline_fit, capsys) -> None:
    model_path, _ = offline_fit
    srv = make_server(speed=200.0)
    try:
        host, port = srv.address
        rc = cli.main(["hw", "identify", "--host", host, "--port", str(port), "--cycles", "2",
                       "--out", str(tmp_path / "id"), "--client", "builtin", "--json"])
        assert rc == 0
        rep = json.loads(capsys.readouterr().out)
        assert rep["samples"] > 40000 and not rep["poor_fit"]
        rc = cli.main(["hw", "feedforward", "--host", host, "--port", str(port), "--model",
                       str(model_path), "--reference", SINE, "--out", str(tmp_path / "ff"),
                       "--client", "builtin"])
        assert rc == 0 and "inverse feedforward: RMS" in capsys.readouterr().out
        rc = cli.main(["hw", "monitor", "--host", host, "--port", str(port), "--duration",
                       "0.3", "--plot", str(tmp_path / "m.png"), "--client", "builtin"])
        assert rc == 0 and (tmp_path / "m.png").stat().st_size > 1000
        assert len(capsys.readouterr().out.splitlines()) >= 4
        rc = cli.main(["hw", "feedforward", "--host", host, "--port", str(port), "--model",
                       str(model_path), "--reference", "sine:offset=1", "--client", "builtin"])
        assert rc == 2 and "needs amplitude, frequency" in capsys.readouterr().err
    finally:
        srv.stop()
    rc = cli.main(["hw", "monitor", "--host", host, "--port", str(port), "--client",
                   "builtin", "--timeout", "1"])
    assert rc == 2 and "cannot connect" in capsys.readouterr().err
    rc = cli.main(["sim-controller", "--host", "0.0.0.0", "--port", "0"])
    assert rc == 2 and "--allow-remote" in capsys.readouterr().err


def test_a_second_client_gets_a_clear_error() -> None:
    srv = make_server()
    try:
        first = connect(*srv.address, client="builtin")
        with pytest.raises(DeviceConnectionError, match="another client"):
            connect(*srv.address, client="builtin")
        assert first.query("ERR?") == "0\n"
        first.close()
    finally:
        srv.stop()


@pytest.mark.skipif(not pipython_available(), reason=(
    "PIPython is not installed (the optional [pi] extra; PI's licence grants its use "
    "with PI hardware, so CI does not install it); with it this test runs the workflow "
    "through it"))
def test_the_workflow_through_pipython(tmp_path: Path, offline_fit) -> None:
    model_path, _ = offline_fit
    srv: SimController = make_server(speed=200.0)
    try:
        link = connect(*srv.address, client="pipython")
        ff = feedforward(Axis(link), model_path, SINE, tmp_path / "ff", cycles=2)
        assert ff.report["rms_improvement"] > 2.0
        link.close()
    finally:
        srv.stop()


def test_a_lost_connection_exits_2_and_writes_nothing(tmp_path: Path, offline_fit,
                                                      capsys) -> None:
    model_path, _ = offline_fit
    srv = make_server(speed=5.0, faults=[ServerFault("WGO?", nth=2, action="drop")])
    try:
        host, port = srv.address
        rc = cli.main(["hw", "feedforward", "--host", host, "--port", str(port), "--model",
                       str(model_path), "--reference", SINE, "--out", str(tmp_path / "ff"),
                       "--client", "builtin", "--timeout", "1"])
    finally:
        srv.stop()
    err = capsys.readouterr().err
    assert rc == 2 and "connection" in err and "Traceback" not in err
    assert err.strip().splitlines()[-1].startswith("piezodob: error:")
    assert not (tmp_path / "ff").exists()


def test_sim_controller_command_serves_and_stops_on_ctrl_c() -> None:
    import signal
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-m", "piezodob", "sim-controller", "--port", "0",
                             "--scenario", "force-dob-on", "--speed", "10"],
                            stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stderr.readline() if proc.stderr is not None else ""
        assert "listening on 127.0.0.1:" in line and "scenario force-dob-on" in line
        port = int(line.split("127.0.0.1:")[1].split()[0])
        link = connect("127.0.0.1", port, client="builtin")
        assert "E-727" in Axis(link).identity()
        link.close()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()


def test_the_scenario_force_acts_on_the_stage() -> None:
    from piezodob.experiments.config import load_scenario
    from piezodob.experiments.runner import force_of
    from piezodob.hw.stage import SimulatedStage

    sc = load_scenario("force-dob-on")
    force = force_of(sc.data)
    bench = bench_from(sc.section("bench"), sc.section("plant"))
    free, pushed = SimulatedStage(bench), SimulatedStage(bench, force)
    for st in (free, pushed):
        st.set_open_loop(50.0)
        st.advance_to(force.t_on + 2 * force.rise_time + 1.0)
    # a positive force pushes towards negative x by about F / k (the static deflection)
    dx = (free.position_um - pushed.position_um) * 1e-6
    assert dx == pytest.approx(force.magnitude / bench.plant.k, rel=0.02)
