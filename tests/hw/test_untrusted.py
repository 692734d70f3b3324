"""Nothing a device says is trusted: garbage, zero, NaN in its replies, a reply
dripped a byte at a time (fake controllers on loopback sockets); the simulated
controller bounds every count and refuses non-finite tables however they arrive; the
command line refuses bad timeouts."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from piezodob import cli
from piezodob.errors import DeviceConnectionError, DeviceError, DeviceTimeoutError
from piezodob.experiments.bench import bench_from
from piezodob.hw import client as client_module
from piezodob.hw import gcs
from piezodob.hw.axis import Axis
from piezodob.hw.client import (
    MAX_EXTENSION_S,
    MAX_REPLY,
    MIN_REPLY_RATE,
    SocketLink,
    pipython_available,
    reply_deadline,
)
from piezodob.hw.stage import MAX_WAVE_CYCLES, MAX_WAVE_POINTS, SimulatedStage

from .conftest import FakeController, Raw

Fake = Callable[..., FakeController]
SPA = "SPA? 1 0x0E000200"


def _array(rows: list[str], header: str = "# DIM = 2\n# SAMPLE_TIME = 0.001\n") -> str:
    return gcs.join_lines((header + "# END_HEADER").splitlines() + rows)


GOOD_DRR = _array(["1.0 2.0", "3.0 4.0"])


@pytest.mark.parametrize(("query", "reply", "call"), [
    (SPA, "1 0x0E000200=abc\n", "servo_time"),
    (SPA, "1 0x0E000200=0\n", "servo_time"),  # was a ZeroDivisionError further on
    (SPA, "1 0x0E000200=nan\n", "servo_time"),
    (SPA, "1 0x0E000200=-5e-05\n", "servo_time"),
    (SPA, "1 0x0E000200=1e999\n", "servo_time"),
    (SPA, "2 0x0E000200=5e-05\n", "servo_time"),
    (SPA, "garbage\n", "servo_time"),
    ("WMS? 1", "1=0\n", "max_wave_points"),
    ("WMS? 1", "1=abc\n", "max_wave_points"),
    ("WMS? 1", "2=262144\n", "max_wave_points"),  # was a KeyError
    ("WMS? 1", "1=\n", "max_wave_points"),  # was an IndexError
    ("WMS? 1", "1=-1\n", "max_wave_points"),
    ("WMS? 1", "1=1e400\n", "max_wave_points"),
    ("DRL? 1", "1=abc\n", "recorded"),
    ("DRL? 1", "2=5\n", "recorded"),
    ("DRL? 1", "1=-1\n", "recorded"),
    ("DRL? 1", "1=nan\n", "recorded"),
    ("VMA? 1", "1=nan\n", "voltage_limits"),
    ("VMA? 1", "1=inf\n", "voltage_limits"),
    ("DRR? 1 2 1 2", _array(["1.0 2.0", "3.0 4.0"], "# DIM = x\n"), "read_record"),
    ("DRR? 1 2 1 2", _array(["1.0 2.0", "3.0"]), "read_record"),
    ("DRR? 1 2 1 2", _array(["1.0 2.0", "nan 4.0"]), "read_record"),
    ("DRR? 1 2 1 2", _array(["1.0 2.0", "3.0 4.0"], "# DIM = 2\n# SAMPLE_TIME = x\n"),
     "read_record"),
    ("DRR? 1 2 1 2", _array(["1.0 2.0"]), "read_record"),  # fewer points than asked
    ("DRR? 1 2 1 2", _array([], "# DIM = 0\n# SAMPLE_TIME = 0.001\n"), "read_record"),
    ("DRR? 1 2 1 2", "1.0 2.0\n", "read_record"),  # no header
])
def test_a_bad_reply_is_a_device_error(fake_factory: Fake, query: str, reply: str,
                                       call: str) -> None:
    fake = fake_factory({query: reply})
    link = SocketLink(*fake.address, timeout=0.5)
    axis = Axis(link)
    try:
        with pytest.raises(DeviceError):
            if call == "read_record":
                axis.read_record(2)
            else:
                getattr(axis, call)()
    finally:
        link.close()


def test_the_good_replies_of_the_fake_are_read(fake_factory: Fake) -> None:
    fake = fake_factory({"DRR? 1 2 1 2": GOOD_DRR, "DRL? 1": "1=2\n"})
    link = SocketLink(*fake.address, timeout=0.5)
    axis = Axis(link)
    assert axis.servo_time() == 5e-5 and axis.max_wave_points() == 262144
    assert axis.voltage_limits() == (-20.0, 120.0) and axis.recorded() == 2
    dt, pos, vol = axis.read_record(2)
    assert dt == 1e-3 and pos.tolist() == [1.0, 3.0] and vol.tolist() == [2.0, 4.0]
    link.close()


def test_a_dripped_reply_has_a_deadline_for_the_whole(fake_factory: Fake) -> None:
    # a reply that would take 20 s, a byte every 10 ms: each byte would reset a
    # per-read timeout; the deadline for the whole reply ends it
    fake = fake_factory({"POS? 1": "1=" + "0" * 2000 + "\n"}, drip=0.01, max_s=4.0)
    link = SocketLink(*fake.address, timeout=0.3)
    with pytest.raises(DeviceTimeoutError, match="no complete answer"):
        link.query("POS? 1")
    # the rest keeps dripping: the drain before the next command gives the link up
    with pytest.raises(DeviceConnectionError, match="kept sending"):
        link.query("*IDN?")
    link.close()


#: a reply that never ends: continuation lines (each ends with " \n"), 64 KiB a chunk
_ENDLESS = b"0 \n" * 21845


def test_a_scan_for_the_reply_end_resumes_where_it_stopped() -> None:
    """The client scans each byte once: from where the last scan stopped, still seeing
    the byte before (a space that came in the read before the LF)."""
    assert gcs.reply_end(b"\n") == 0 and gcs.reply_end(b"1 \n2 \n") == -1
    assert gcs.reply_end(bytearray(b"1 \n2 \n3\n4\n"), 6) == 7
    assert gcs.reply_end(b"1 \n", 2) == -1  # the space before the offset continues it
    assert gcs.reply_end(b"1x\n", 2) == 2


def test_the_deadline_extension_is_capped() -> None:
    """The extension grew with every byte: 64 MiB at 100 kB/s kept the link ~670 s."""
    assert reply_deadline(10.0, 0.5, 1000) == pytest.approx(10.5 + 1000 / MIN_REPLY_RATE)
    assert reply_deadline(10.0, 0.5, 1 << 40) == 10.5 + MAX_EXTENSION_S == 40.5
    assert MAX_REPLY == 8 << 20


def test_an_endless_fast_reply_is_cut_at_the_size_bound(fake_factory: Fake) -> None:
    """Continuation lines as fast as loopback takes them (the scan from byte 0 on each
    read was quadratic, up to 64 MiB): refused at MAX_REPLY, within the stated bound."""
    fake = fake_factory(stream=("POS? 1", _ENDLESS, 0.0), max_s=8.0)
    link = SocketLink(*fake.address, timeout=0.5)
    t0 = time.monotonic()
    with pytest.raises(DeviceError, match=f"exceeds {MAX_REPLY} bytes without its end"):
        link.query("POS? 1")
    assert time.monotonic() - t0 < 0.5 + MAX_EXTENSION_S
    link.close()


@pytest.mark.parametrize(("client", "pause"), [("builtin", 0.01), ("pipython", 0.01),
                                               ("pipython", 0.0)])
def test_an_endless_reply_above_the_least_rate_meets_the_deadline(
        fake_factory: Fake, monkeypatch: pytest.MonkeyPatch, client: str,
        pause: float) -> None:
    """At 4x MIN_REPLY_RATE the extension outgrew the time spent (it never expired
    before MAX_REPLY); capped (here at 0.4 s), it expires after timeout + cap.  Through
    PIPython the deadline was checked only on a read that got nothing: a stream without
    a pause (``pause`` 0) was never cut by it."""
    if client == "pipython" and not pipython_available():
        pytest.skip("PIPython is not installed (the optional [pi] extra)")
    monkeypatch.setattr(client_module, "MAX_EXTENSION_S", 0.4)
    chunk = b"0 \n" * 1333  # 4 kB, every 10 ms: 400 kB/s
    fake = fake_factory(stream=("POS? 1", chunk, pause), max_s=6.0)
    if client == "builtin":
        link: Any = SocketLink(*fake.address, timeout=0.3)
    else:
        from piezodob.hw.pipython_link import PIPythonLink

        link = PIPythonLink(*fake.address, timeout=0.3)
    # paced, the deadline cuts it; unpaced, loopback may deliver MAX_REPLY before the
    # deadline, and the size bound cuts it first: either is the refusal
    match = "no complete answer" if pause else r"no complete answer|more than \d+ bytes"
    with pytest.raises(DeviceError, match=match):
        link.query("POS? 1")
    if pause:  # cut once the deadline passed: at most what came by then (and a drain)
        assert fake.streamed < 400_000 * (0.3 + 0.4 + 1.0)
    link.close()


def test_hw_identify_with_a_dripping_controller_exits_2(fake_factory: Fake, tmp_path,
                                                        capsys) -> None:
    fake = fake_factory({"*IDN?": "E-727 " + "x" * 1000 + "\n"}, drip=0.01, max_s=3.0)
    host, port = fake.address
    rc = cli.main(["hw", "identify", "--host", host, "--port", str(port), "--client",
                   "builtin", "--timeout", "0.3", "--out", str(tmp_path / "id")])
    err = capsys.readouterr().err
    assert rc == 2 and "no complete answer to '*IDN?'" in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "id").exists()


@pytest.mark.skipif(not pipython_available(), reason="PIPython is not installed (the "
                    "optional [pi] extra; PI's licence grants its use with PI hardware, "
                    "so CI does not install it)")
def test_a_dripped_reply_through_pipython_has_the_deadline_too(fake_factory: Fake) -> None:
    from piezodob.hw.pipython_link import PIPythonLink

    slow = "1=" + "0" * 2000 + "\n"
    fake = fake_factory({"POS? 1": slow}, drip=0.01, max_s=4.0)
    link = PIPythonLink(*fake.address, timeout=0.3)
    with pytest.raises(DeviceTimeoutError, match="no complete answer"):
        link.query("POS? 1")
    link.close()


@pytest.mark.skipif(not pipython_available(), reason="PIPython is not installed (the "
                    "optional [pi] extra; PI's licence grants its use with PI hardware, "
                    "so CI does not install it)")
def test_a_failed_pipython_connection_leaves_nothing_for_the_next(fake_factory: Fake
                                                                  ) -> None:
    from piezodob.hw.pipython_link import PIPythonLink

    # PIPython's first query (CSV?) dripped: the connection fails on the deadline ...
    bad = fake_factory({"CSV?": "2" + "0" * 1000 + "\n"}, drip=0.01, max_s=4.0)
    with pytest.raises(DeviceTimeoutError):
        PIPythonLink(*bad.address, timeout=0.3)
    # ... and leaves no callback behind that would act on the next connection
    good = fake_factory()
    link = PIPythonLink(*good.address, timeout=0.3)
    assert link.query("*IDN?") == "fake E-727\n"
    link.close()


def test_a_bad_device_reply_on_the_command_line_is_exit_2(fake_factory: Fake, tmp_path,
                                                         capsys) -> None:
    fake = fake_factory({SPA: "1 0x0E000200=0\n"})
    host, port = fake.address
    rc = cli.main(["hw", "identify", "--host", host, "--port", str(port), "--client",
                   "builtin", "--timeout", "0.5", "--out", str(tmp_path / "id")])
    err = capsys.readouterr().err
    assert rc == 2 and "servo update time of 0 s" in err, err
    assert err.startswith("piezodob: error:") and "Traceback" not in err


@pytest.mark.parametrize("timeout", ["-1", "0", "nan", "inf", "1e9"])
def test_a_bad_timeout_is_refused(timeout: str, capsys) -> None:
    rc = cli.main(["hw", "monitor", "--host", "127.0.0.1", "--port", "1", "--client",
                   "builtin", "--timeout", timeout])
    err = capsys.readouterr().err
    assert rc == 2 and "timeout must be a number of seconds in (0, 3600]" in err


def test_a_bad_port_is_refused(capsys) -> None:
    rc = cli.main(["hw", "monitor", "--host", "127.0.0.1", "--port", "70000", "--client",
                   "builtin"])
    assert rc == 2 and "port must be an integer in [1, 65535]" in capsys.readouterr().err


# ---- the simulated controller bounds what a client sends ------------------------------
def test_a_cycle_count_beyond_the_bound_is_refused(raw: Raw, server) -> None:
    tick = server.stage.tick
    for n in (2**64 + 1, MAX_WAVE_CYCLES + 1, -1):
        assert raw.silent(f"WGC 1 {n}") and raw.err() == gcs.E_PARAM_OUT_OF_RANGE
    raw.send(f"WGC 1 {MAX_WAVE_CYCLES}\n")
    raw.send("WAV 1 X LIN 100 10 0 100 0 0\n")
    raw.send("WSL 1 1\n")
    raw.send("WGO 1 1\n")
    assert raw.err() == 0 and raw.ask("WGC? 1") == f"1={MAX_WAVE_CYCLES}\n"
    assert raw.ask(chr(9)) == "1\n"  # #9: the generator runs
    raw.send("WGO 1 0\n")
    assert raw.err() == 0 and server.stage.tick > tick  # the clock still runs


def test_the_largest_cycle_count_of_the_longest_table_runs() -> None:
    # cycles x points x rate is about 2**65: beyond 64 bits
    st = SimulatedStage(bench_from({}))
    st.define_wave(1, False, np.full(MAX_WAVE_POINTS, 1.0))
    st.select_wave(1)
    st.set_cycles(MAX_WAVE_CYCLES)
    st.set_table_rate(65535, 0)
    st.start_wave(1)
    st.advance(100)
    assert st.wg.mode == 1 and abs(st.voltage - 1.0) < 0.01


@pytest.mark.parametrize("lines", [
    ["WAV 1 X PNT 1 2 1e308 1e308", "WAV 1 + PNT 1 2 1e308 1e308"],  # a sum: inf
    ["WAV 1 X LIN 10 1e308 1e308 10 0 0"],  # a segment: offset + amplitude
    ["WAV 1 X SIN_P 10 -1e308 -1e308 10 0 5"],
])
def test_no_non_finite_point_reaches_a_table(raw: Raw, server, lines: list[str]) -> None:
    for line in lines[:-1]:
        raw.send(line + "\n")
        assert raw.err() == 0
    before = server.stage.waves.get(1, np.zeros(0)).copy()
    assert raw.silent(lines[-1]) and raw.err() == gcs.E_WAV_PARAMETER_OUT_OF_LIMIT
    np.testing.assert_array_equal(server.stage.waves.get(1, np.zeros(0)), before)
    for w in server.stage.waves.values():
        assert np.isfinite(w).all()


# ---- the model file of hw feedforward -------------------------------------------------
def _model_file(tmp_path, **meta: object):
    import json

    from piezodob.experiments.modelio import save_model
    from piezodob.hysteresis import PrandtlIshlinskii

    model = PrandtlIshlinskii(np.array([0.0, 30.0]), np.array([2e-6, 1e-6]))
    path = save_model(model, tmp_path / "model.json", meta={
        "units": {"input": "V", "output": "m"}, "input_range": [-20.0, 120.0],
        "lag": {"samples": 1, "seconds": 0.001}})
    data = json.loads(path.read_text())
    data.update(meta)
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize(("meta", "named"), [
    ({"lag": {"samples": 1, "seconds": "1ms"}}, "lag.seconds"),
    ({"lag": {"samples": 1, "seconds": [0.001]}}, "lag.seconds"),
    ({"lag": {"samples": 1, "seconds": -0.5}}, "lag.seconds"),
    ({"lag": {"samples": 1, "seconds": 1e300}}, "lag.seconds"),
    ({"units": {"input": "mV", "output": "m"}}, "units.input"),
])
def test_hw_feedforward_refuses_a_bad_model_file(fake_factory: Fake, tmp_path, capsys,
                                                 meta: dict, named: str) -> None:
    path = _model_file(tmp_path, **meta)
    fake = fake_factory()
    host, port = fake.address
    rc = cli.main(["hw", "feedforward", "--host", host, "--port", str(port), "--client",
                   "builtin", "--timeout", "0.5", "--model", str(path), "--reference",
                   "sine:offset=150um,amplitude=100um,frequency=1",
                   "--out", str(tmp_path / "ff")])
    err = capsys.readouterr().err
    assert rc == 2 and str(path) in err and named in err, err
    assert not any(line.startswith(("SVA", "WAV")) for line in fake.lines)  # nothing sent


def test_hw_feedforward_refuses_a_model_of_a_wider_range(server, tmp_path, capsys) -> None:
    path = _model_file(tmp_path, input_range=[-50.0, 150.0])
    host, port = server.address
    rc = cli.main(["hw", "feedforward", "--host", host, "--port", str(port), "--client",
                   "builtin", "--model", str(path), "--reference",
                   "sine:offset=150um,amplitude=100um,frequency=1",
                   "--out", str(tmp_path / "ff")])
    err = capsys.readouterr().err
    assert rc == 2 and "'input_range'" in err and "beyond the controller's limits" in err
    assert server.stage.waves == {} and not (tmp_path / "ff").exists()


# ---- Ctrl-C during a wave ------------------------------------------------------------
@pytest.mark.parametrize("client", ["builtin", "pipython"])
def test_ctrl_c_during_a_wave_exits_130_with_the_stage_restored(tmp_path, capsys,
                                                                client: str) -> None:
    import os
    import signal
    import threading
    import time

    from .conftest import DAC_LSB, make_server

    if client == "pipython" and not pipython_available():
        pytest.skip("PIPython is not installed (the optional [pi] extra)")
    path = _model_file(tmp_path)
    srv = make_server(speed=2.0, watchdog=False)  # only the client restores
    seen: list[int] = []

    def interrupt() -> None:  # Ctrl-C while the first table plays
        for _ in range(3000):
            if srv.stage.wg.mode:
                seen.append(srv.stage.tick)
                os.kill(os.getpid(), signal.SIGINT)
                return
            time.sleep(0.005)

    th = threading.Thread(target=interrupt, daemon=True)
    th.start()
    try:
        host, port = srv.address
        rc = cli.main(["hw", "feedforward", "--host", host, "--port", str(port), "--client",
                       client, "--model", str(path), "--reference",
                       "sine:offset=150um,amplitude=100um,frequency=1",
                       "--out", str(tmp_path / "ff"), "--timeout", "2"])
        th.join(timeout=20)
        st = srv.stage
        assert seen and rc == 130, capsys.readouterr().err
        # restored before the exit: no wave, servo off, the voltage of before (0 V)
        assert st.wg.mode == 0 and not st.servo and abs(st.sva) <= DAC_LSB
        assert "could not restore" not in capsys.readouterr().err
        assert not (tmp_path / "ff").exists()
    finally:
        srv.stop()


@pytest.mark.parametrize("seed", ["-1", str(2**130)])
def test_sim_controller_refuses_a_bad_seed(seed: str, capsys) -> None:
    rc = cli.main(["sim-controller", "--port", "0", "--seed", seed])
    assert rc == 2 and "seed must be an integer" in capsys.readouterr().err


@pytest.mark.skipif(not pipython_available(), reason="PIPython is not installed (the "
                    "optional [pi] extra; PI's licence grants its use with PI hardware, "
                    "so CI does not install it)")
def test_pipython_to_a_controller_that_hangs_up_at_once_is_an_error() -> None:
    # PISocket's flush spins for good on a peer that closed (its reads never fail)
    import socket
    import threading

    from piezodob.hw.pipython_link import PIPythonLink

    listener = socket.create_server(("127.0.0.1", 0))
    listener.settimeout(5)

    def hang_up() -> None:
        try:
            conn, _ = listener.accept()
            conn.close()
        except OSError:
            pass

    threading.Thread(target=hang_up, daemon=True).start()
    outcome: list[BaseException] = []

    def attempt() -> None:
        try:
            PIPythonLink(*listener.getsockname()[:2], timeout=0.3).close()
        except BaseException as exc:  # the outcome is what is checked
            outcome.append(exc)

    th = threading.Thread(target=attempt, daemon=True)
    th.start()
    th.join(timeout=20)  # a guard against the hang, not a timing
    listener.close()
    assert outcome and isinstance(outcome[0], DeviceConnectionError), outcome


@pytest.mark.parametrize("axis", ["1\nSVA 1 200", "1 2", "", "x" * 17])
def test_an_axis_that_is_no_identifier_is_refused(fake_factory: Fake, capsys,
                                                  axis: str) -> None:
    fake = fake_factory()
    host, port = fake.address
    rc = cli.main(["hw", "monitor", "--host", host, "--port", str(port), "--client",
                   "builtin", "--timeout", "0.5", "--axis", axis, "--duration", "0.1"])
    assert rc == 2 and "axis must be a GCS axis identifier" in capsys.readouterr().err
    assert not any(line.startswith("SVA") for line in fake.lines)


@pytest.mark.parametrize("operators", ["0", "100000"])
def test_hw_identify_refuses_a_bad_fit_before_the_run(fake_factory: Fake, tmp_path,
                                                      capsys, operators: str) -> None:
    fake = fake_factory()
    host, port = fake.address
    rc = cli.main(["hw", "identify", "--host", host, "--port", str(port), "--client",
                   "builtin", "--timeout", "0.5", "--operators", operators,
                   "--out", str(tmp_path / "id")])
    assert rc == 2 and "--operators must be within" in capsys.readouterr().err
    assert not any(line.startswith(("SVA", "WAV", "WGO")) for line in fake.lines)


def test_a_failing_servo_cycle_makes_the_stage_safe_and_the_clock_goes_on(raw: Raw,
                                                                          server) -> None:
    st = server.stage
    real = st._wave_values
    calls: list[int] = []

    def broken(*args: object):  # type: ignore[no-untyped-def]
        calls.append(1)
        if len(calls) == 1:
            raise RuntimeError("a bug in the wave generator")
        return real(*args)  # type: ignore[arg-type]

    st._wave_values = broken  # type: ignore[method-assign]
    raw.send("WAV 1 X LIN 100 10 0 100 0 0\n")
    raw.send("WSL 1 1\n")
    raw.send("WGO 1 1\n")
    assert raw.err() == 0
    for _ in range(200):  # the clock's next cycles
        if server.faults_seen:
            break
        raw.ask("ERR?")
    assert server.faults_seen and "a bug in the wave generator" in server.faults_seen[0]
    assert st.wg.mode == 0 and not st.servo  # made safe
    tick = st.tick
    for _ in range(200):
        if st.tick > tick:
            break
        raw.ask("ERR?")
    assert st.tick > tick and raw.ask("*IDN?").startswith("(c)")  # still serving
