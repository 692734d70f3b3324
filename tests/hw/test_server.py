"""Protocol conformance of ``piezodob sim-controller`` over loopback sockets: reply
formats as the GCS 2 manual and PIPython's reader expect, error codes, malformed
input, the wave generator and data recorder, two clients, disconnects, real time."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest

from piezodob.errors import ParameterError
from piezodob.hw import gcs
from piezodob.hw.server import PARAMETERS, SimController, _segment
from piezodob.hw.stage import MAX_WAVE_POINTS, RECORDER_POINTS, SimulatedStage

from .conftest import DAC_LSB, Raw, make_server


def pipython_eol_ok(reply: str) -> bool:
    """PIPython's rule (GCSMessages._check_no_eol and eol): every LF but the last is
    preceded by a space, and the last is not."""
    body = reply[:-1]
    return (reply.endswith("\n") and not reply.endswith(" \n")
            and all(body[i - 1] == " " for i, c in enumerate(body) if c == "\n"))


def test_identification_queries(raw: Raw) -> None:
    idn = raw.ask("*IDN?")
    assert pipython_eol_ok(idn) and "E-727" in idn and idn.count(",") == 3
    assert raw.ask("CSV?") == "2.0\n"  # PIPython asks it to pick GCS 2
    assert raw.ask("ERR?") == "0\n"
    assert raw.ask("SAI?") == "1\n"
    hlp = raw.ask("HLP?")
    assert pipython_eol_ok(hlp)
    # PIPython drops the first and the last line, and reads each other's first word
    listed = {line.split()[0] for line in hlp.splitlines()[1:-1]}
    assert {"DRR?", "WAV", "WGO", "SVA", "MOV", "SPA?", "STP", "HPA?", "#24"} <= listed


def test_item_replies(raw: Raw) -> None:
    assert raw.ask("SVO? 1") == "1=0\n"
    assert raw.ask("SVO?") == "1=0\n"  # no argument: every axis
    assert raw.ask("VMA? 1") == "1=120.0\n"
    assert raw.ask("VMI? 1") == "1=-20.0\n"
    spa = raw.ask("SPA? 1 0x0E000200")
    assert spa == "1 0x0E000200=5e-05\n"
    # qSPA's conversion: the key with int(x, 0), the value by the type HPA? gives
    key, val = spa.strip().split("=")
    assert int(key.split()[1], 0) == 0x0E000200 and float(val) == 5e-5
    hpa = raw.ask("HPA?")
    assert pipython_eol_ok(hpa)
    rows = [line for line in hpa.splitlines() if "=" in line]
    assert {int(r.split("=")[0], 16) for r in rows} == set(PARAMETERS)
    assert all(r.split()[3] == PARAMETERS[int(r.split("=")[0], 16)][0]  # PIPython's
               for r in rows)  # 4th field: the type
    multi = raw.ask("SPA?")
    assert pipython_eol_ok(multi) and multi.count("=") == len(PARAMETERS)
    pos = gcs.parse_items(raw.ask("POS? 1"))
    assert abs(float(pos["1"][0])) < 0.1  # at rest at the safe 0 V: near 0 um


def test_single_character_commands(raw: Raw) -> None:
    raw.send("\x07")
    assert raw.reply() == chr(177) + "\n"  # ready
    raw.send("\x05")
    assert raw.reply() == "0\n"  # nothing moving
    raw.send("WAV 1 X LIN 1000 10 0 1000 0 0\nWSL 1 1\nWGC 1 0\nWGO 1 1\n\x09")
    assert raw.reply() == "1\n"  # generator 1 runs
    raw.send("\x05")
    assert raw.reply() == "1\n"
    raw.send("POS? 1\x05\n")  # in the middle of a line: answered at once
    assert raw.reply() == "1\n" and raw.reply().startswith("1=")
    raw.send("SVO? 1\n\x18")  # #24 after a line in the same packet: stop all
    assert raw.reply() == "1=0\n"
    assert raw.err() == 10  # PI_CNTR_STOP
    assert raw.ask("WGO? 1") == "1=0\n"


def test_all_or_nothing_and_long_lines(raw: Raw) -> None:
    assert raw.silent("SVA 1 50 2 10", wait=0.1) and raw.err() == gcs.E_INVALID_AXIS
    assert raw.ask("SVA? 1") == "1=0.0\n"  # the valid pair was not applied either
    assert raw.silent("DRC 1 1 2 9 1 7", wait=0.1)
    assert raw.err() == gcs.E_INVALID_RECORDER_CHAN
    assert raw.ask("DRC? 1") == "1=1 2\n"
    raw.send("DRT 1 0 0 2 0 0\n")  # one trigger for several tables
    assert raw.err() == 0
    assert raw.silent("SVA 1 50 1 200", wait=0.1)  # the second value beyond VMA
    assert raw.err() == gcs.E_VOLTAGE_OUT_OF_LIMITS
    assert raw.ask("SVA? 1") == "1=0.0\n"  # nor the first applied
    # an over-long line that would set 5 V: refused, and nothing of it runs
    raw.send("SVA 1 5" + " " * (gcs.MAX_LINE + 10) + "\n")
    assert raw.err() == gcs.E_RECEIVING_BUFFER_OVERFLOW
    assert raw.ask("SVA? 1") == "1=0.0\n"


def test_two_queries_in_one_packet_answer_in_order(raw: Raw) -> None:
    raw.send("SVO? 1\nERR?\nVMA? 1\n")
    assert [raw.reply(), raw.reply(), raw.reply()] == ["1=0\n", "0\n", "1=120.0\n"]


@pytest.mark.parametrize(("line", "code"), [
    ("FOO 1 2", gcs.E_UNKNOWN_COMMAND),
    ("SVA 1 200", gcs.E_VOLTAGE_OUT_OF_LIMITS),
    ("SVA 1 abc", gcs.E_INVALID_REAL_NR),
    ("SVA 1 nan", gcs.E_INVALID_REAL_NR),
    ("SVA 1", gcs.E_PARAM_SYNTAX),
    ("SVA 2 10", gcs.E_INVALID_AXIS),
    ("SVO 1 5", gcs.E_PARAM_OUT_OF_RANGE),
    ("MOV 1 10", gcs.E_MOVE_WITHOUT_SERVO),
    ("WGO 1 1", gcs.E_NO_WAVE_SELECTED),
    ("WGO 1 4", gcs.E_WGO_BIT_NOT_SUPPORTED),
    ("WSL 1 9", gcs.E_WAV_INDEX_ERROR),
    ("WAV 1 X PNT 1 3 1 2", gcs.E_WAV_PARAMETER_NR),
    ("WAV 1 X SWEEP 1 2 3", gcs.E_WAV_TYPE_NOT_SUPPORTED),
    ("WAV 1 X LIN 300000 1 0 10 0 0", gcs.E_WAV_PARAMETER_OUT_OF_LIMIT),
    ("WTR 1 0 0", gcs.E_PARAM_OUT_OF_RANGE),
    ("DRC 9 1 2", gcs.E_INVALID_RECORDER_CHAN),
    ("DRC 1 1 99", gcs.E_INVALID_RECORDER_SRC_OPT),
    ("SPA? 1 0x12345678", gcs.E_UNKNOWN_PARAMETER),
])
def test_bad_commands_send_nothing_and_set_the_code(raw: Raw, line: str, code: int) -> None:
    assert raw.silent(line, wait=0.15)
    assert raw.err() == code
    assert raw.err() == 0  # ERR? clears it


def test_a_failing_query_is_not_answered(raw: Raw) -> None:
    assert raw.silent("POS? 2", wait=0.2)
    assert raw.err() == gcs.E_INVALID_AXIS
    assert raw.silent("DRR? 1", wait=0.2)  # a start without a count
    assert raw.err() == gcs.E_PARAM_NR


def test_only_the_last_error_is_kept(raw: Raw) -> None:
    raw.send("FOO\nSVA 1 500\n")
    assert raw.err() == gcs.E_VOLTAGE_OUT_OF_LIMITS


def test_servo_rules(raw: Raw) -> None:
    raw.send("SVO 1 1\n")
    assert raw.err() == 0
    assert raw.silent("SVA 1 10", wait=0.1) and raw.err() == gcs.E_OPENLOOP_VALUE_SET_WHEN_SERVO_ON
    assert raw.silent("MOV 1 1000", wait=0.1) and raw.err() == gcs.E_POS_OUT_OF_LIMITS
    raw.send("WAV 1 X LIN 100 10 100 100 0 0\nWSL 1 1\nWGC 1 0\nWGO 1 1\n")
    assert raw.err() == 0
    assert raw.silent("SVO 1 0", wait=0.1)  # its table is in um: not as volts
    assert raw.err() == gcs.E_WAVE_GENERATOR_ACTIVE
    raw.send("WGO 1 0\n")
    raw.send("MOV 1 100\n")
    assert raw.err() == 0
    assert raw.ask("MOV? 1") == "1=100.0\n"
    # on target reports the last 10 ms within the window, not that the position stays
    # there: this stage's loop has a slow creep tail (it may pass through the window and
    # leave it by 0.1 um), so a reading taken later may be outside it. The tick-exact
    # rule is tested on the stage (test_stage.py); here: it is reached and served.
    deadline = time.monotonic() + 5
    while True:
        if raw.ask("ONT? 1") == "1=1\n":
            pos = float(gcs.parse_items(raw.ask("POS? 1"))["1"][0])
            if abs(pos - 100.0) < 0.05 + 0.02:  # the on-target window and the ADC step
                break
        assert time.monotonic() < deadline, "never on target"
        time.sleep(0.02)


def _play(raw: Raw, points: list[float], rate: int = 20) -> None:
    pts = " ".join(f"{p:.6f}" for p in points)
    raw.send(f"WAV 1 X PNT 1 {len(points)} {pts}\nDRC 1 1 2 2 1 7\nDRT 0 0 0\nRTR {rate}\n"
             f"WSL 1 1\nWGC 1 1\nWTR 1 {rate} 0\nWGO 1 1\n")
    assert raw.err() == 0
    deadline = time.monotonic() + 10
    while raw.ask("WGO? 1") != "1=0\n":
        assert time.monotonic() < deadline
        time.sleep(0.01)


def test_data_recorder_array(raw: Raw) -> None:
    points = list(np.linspace(0.0, 100.0, 50)) + [100.0] * 50
    _play(raw, points)
    # the recorder goes on after the wave's end, until it is full
    assert int(raw.ask("DRL? 1").split("=")[1]) >= len(points)
    reply = raw.ask("DRR? 1 100 1 2")
    assert pipython_eol_ok(reply)
    header, data = gcs.parse_array(reply)
    assert header["VERSION"] == "1" and header["TYPE"] == "1" and header["SEPARATOR"] == "32"
    assert header["DIM"] == "2" and header["NDATA"] == "100"
    assert float(header["SAMPLE_TIME"]) == pytest.approx(20 * 5e-5, rel=1e-12)
    assert header["NAME0"] == "Actual Position of axis 1"
    assert header["NAME1"] == "Voltage of output channel 1"
    # the recorder samples in step with the points: voltage k is point k (DAC step)
    assert np.max(np.abs(data[:, 1] - np.array(points))) <= DAC_LSB / 2 + 1e-9
    # the position follows the voltage up (some 3 um/V)
    assert data[-1, 0] > data[0, 0] + 200
    # every data line is a line PIPython's reader converts
    lines = reply.split("# END_HEADER \n")[1].splitlines()
    assert len(lines) == 100 and all(len(line.split()) == 2 for line in lines)
    # a part, and past the end
    _, part = gcs.parse_array(raw.ask("DRR? 11 5 2"))
    assert np.array_equal(part[:, 0], data[10:15, 1])
    h2, none = gcs.parse_array(raw.ask(f"DRR? {RECORDER_POINTS + 1} 10 1"))
    assert h2["NDATA"] == "0" and none.shape == (0, 1)


def test_lin_and_sin_p_segments() -> None:
    lin = _segment("LIN", 100, 50.0, 10.0, 60, 20, 0)
    assert np.all(lin[:20] == 10.0) and np.all(lin[80:] == 60.0)
    assert np.allclose(np.diff(lin[20:80]), 50.0 / 60)  # a straight line
    smooth = _segment("LIN", 100, 50.0, 10.0, 60, 20, 10)
    assert smooth[79] == pytest.approx(60.0) and np.diff(smooth[20:31]).argmax() >= 9
    sp = _segment("SIN_P", 100, 80.0, 5.0, 100, 0, 50)
    assert sp[0] == 5.0 and sp[50] == pytest.approx(85.0) and sp.min() >= 5.0
    assert np.allclose(sp[1:50], sp[99:50:-1])  # symmetric about the centre


def test_wave_table_limits(server: SimController, raw: Raw) -> None:
    raw.send("WAV 3 X LIN 200000 1 0 10 0 0\nWAV 3 & LIN 100000 1 0 10 0 0\n")
    assert raw.err() == gcs.E_WAV_LENGTH_EXCEEDS_LIMIT
    assert server.stage.waves[3].size == 200000 <= MAX_WAVE_POINTS  # the first kept
    assert raw.silent("WGO 1 1", wait=0.1)  # no table selected yet
    raw.send("WSL 1 4\nWGO 1 1\n")
    assert raw.err() == gcs.E_WAV_NOT_DEFINED
    raw.send("WAV 4 X PNT 1 2 10 200\nWSL 1 4\nWGO 1 1\n")  # 200 V: beyond VMA
    assert raw.err() == gcs.E_VOLTAGE_OUT_OF_LIMITS
    assert raw.ask("WGO? 1") == "1=0\n"


def test_waves_via_server(server: SimController, raw: Raw) -> None:
    raw.send("WAV 2 X SIN_P 100 80 5 100 0 50\nWAV 2 & LIN 100 50 10 60 20 0\n")
    assert raw.err() == 0
    expect = np.concatenate([_segment("SIN_P", 100, 80.0, 5.0, 100, 0, 50),
                             _segment("LIN", 100, 50.0, 10.0, 60, 20, 0)])
    assert np.array_equal(server.stage.waves[2], expect)


def test_a_second_client_is_refused_and_the_record_survives(server: SimController,
                                                             raw: Raw) -> None:
    _play(raw, list(np.linspace(0.0, 50.0, 40)))
    before = raw.ask("DRR? 1 40 1 2")
    other = socket.create_connection(server.address, timeout=2)
    try:
        other.sendall(b"WAV 1 X PNT 1 1 0\nDRC 1 1 0\nERR?\n")
        assert other.recv(100) == b""  # closed at once, nothing executed
    except (ConnectionResetError, BrokenPipeError):
        pass  # or reset, if the close met the data
    other.close()
    assert raw.ask("DRR? 1 40 1 2") == before
    assert server.refused == 1


def test_disconnect_during_playback_goes_safe(server: SimController) -> None:
    c1 = Raw(server.address)
    c1.send("SVA 1 60\nWAV 1 X LIN 20000 60 40 20000 0 0\nWSL 1 1\nWGC 1 0\nWTR 1 10 0\n"
            "WGO 1 1\n")
    assert c1.err() == 0 and c1.ask("WGO? 1") == "1=1\n"
    c1.close()  # mid-playback
    c2 = Raw(server.address)
    assert c2.ask("WGO? 1") == "1=0\n"
    assert c2.ask("SVO? 1") == "1=0\n"
    for _ in range(200):  # the watchdog's ramp (200 V/s, 100x faster than real time)
        v = float(gcs.parse_items(c2.ask("VOL? 1"))["1"][0])
        if abs(v) <= DAC_LSB:
            break
        time.sleep(0.01)
    assert abs(v - 0.0) <= DAC_LSB  # the safe voltage
    _play(c2, [1.0, 2.0, 3.0])  # the controller serves the next client normally
    c2.close()


def test_no_watchdog_keeps_the_state() -> None:
    srv = make_server(watchdog=False)
    try:
        c1 = Raw(srv.address)
        c1.send("SVA 1 50\n")
        assert c1.err() == 0
        c1.close()
        time.sleep(0.3)
        c2 = Raw(srv.address)
        assert float(gcs.parse_items(c2.ask("SVA? 1"))["1"][0]) == 50.0
        c2.close()
    finally:
        srv.stop()


def test_stage_keeps_up_with_the_wall_clock() -> None:
    srv = make_server(speed=1.0)
    try:
        time.sleep(1.0)
        # the stage follows the wall clock: never ahead of it, and (a loaded machine
        # may make it skip time, never replay it) most of the way there
        assert srv.stage.time <= srv.sim_time_now() + srv.stage.servo_time
        assert srv.stage.time > 0.5
    finally:
        srv.stop()


def test_binds_to_loopback_unless_told() -> None:
    stage = SimulatedStage.__new__(SimulatedStage)
    with pytest.raises(ParameterError, match="loopback"):
        SimController(stage, "0.0.0.0", 0)
