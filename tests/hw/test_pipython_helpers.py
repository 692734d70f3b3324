"""The queries PIPython's ``pitools`` and ``datarectools`` issue on an E-727, served by
``sim-controller``: over raw sockets (the reply formats PIPython parses: ``HLP?`` first
words, ``HDR?`` sections, GCS arrays), and through PIPython itself where it is
installed; the GCS error state after an unknown query; a PIPython session that ends
without an error in ``GCSDevice``'s destructor."""

from __future__ import annotations

import sys
import time

import numpy as np
import pytest

from piezodob.errors import GCSError
from piezodob.hw import gcs
from piezodob.hw.client import pipython_available
from piezodob.hw.pipython_link import PIPythonLink
from piezodob.hw.server import PARAMETERS
from piezodob.hw.stage import N_RECORD_TABLES, RECORDER_POINTS

from .conftest import Raw, make_server

needs_pipython = pytest.mark.skipif(not pipython_available(), reason=(
    "PIPython is not installed (the optional [pi] extra; PI's licence grants its use "
    "with PI hardware, so CI does not install it: these run where a user did)"))


def hlp_commands(reply: str) -> set[str]:
    """The mnemonics of ``HLP?`` as PIPython reads them: the first and the last line
    are not commands, each other line's first word is one."""
    return {line.split()[0].upper() for line in reply.splitlines()[1:-1]}


def test_help_lists_every_command_pipython_checks_for(raw: Raw) -> None:
    cmds = hlp_commands(raw.ask("HLP?"))
    # HasSPA (getparam, getservotime, getmaxnumvalues), HasqHDR, HasDRC/DRT, HasRTR,
    # HasqDRL, HasqONT, HasIsMoving (#5), HasIsControllerReady (#7), and the queries
    for c in ("SPA", "SPA?", "HPA?", "HDR?", "DRC", "DRT", "RTR", "RTR?", "DRL?", "DRR?",
              "TNR?", "TWG?", "GWD?", "WAV?", "WAV", "WMS?", "ONT?", "#5", "#7", "#24"):
        assert c in cmds, c


def test_counts_wave_tables_and_the_data_recorder(raw: Raw) -> None:
    assert raw.ask("TWG?") == "1\n"  # wave generators
    assert raw.ask("TNR?") == f"{N_RECORD_TABLES}\n"  # record tables
    # getmaxnumvalues on an E-727: DATA_REC_MAX_POINTS / DATA_REC_CHAN_NUMBER
    pts = gcs.parse_items(raw.ask("SPA? 1 0x16000200"))["1 0x16000200"][0]
    chans = gcs.parse_items(raw.ask("SPA? 1 0x16000300"))["1 0x16000300"][0]
    assert int(pts) // int(chans) == RECORDER_POINTS
    hdr = raw.ask("HDR?")
    lines = [line.strip() for line in hdr.splitlines()]
    assert lines.index("#RecordOptions") < lines.index("#TriggerOptions") < lines.index(
        "#Additional information")
    assert f"{RECORDER_POINTS} datapoints per table" in lines
    assert raw.err() == 0


def test_wave_table_length_and_content(raw: Raw) -> None:
    raw.send("WAV 2 X PNT 1 4 1.5 2.5 3.5 4.5\n")
    assert raw.err() == 0
    assert raw.ask("WAV? 2 1") == "2 1=4\n"
    every = gcs.parse_items(raw.ask("WAV?"))
    assert every["2 1"] == ["4"] and every["1 1"] == ["0"] and len(every) == 8
    header, data = gcs.parse_array(raw.ask("GWD? 2 3 2"))
    assert header["NDATA"] == "3" and header["DIM"] == "1"
    np.testing.assert_array_equal(data[:, 0], [2.5, 3.5, 4.5])
    assert raw.silent("WAV? 9 1") and raw.err() == gcs.E_WAV_INDEX_ERROR
    assert raw.silent("WAV? 2 7") and raw.err() == gcs.E_WAV_PARAMETER_NR


def test_parameters_are_read_only(raw: Raw) -> None:
    assert raw.silent("SPA 1 0x0E000200 1e-4") and raw.err() == gcs.E_READ_ONLY_PARAMETER
    assert raw.silent("SPA 1 0x1234 1") and raw.err() == gcs.E_UNKNOWN_PARAMETER
    assert raw.silent("SPA 1 0x0E000200") and raw.err() == gcs.E_PARAM_SYNTAX
    assert gcs.parse_items(raw.ask("SPA? 1 0x0E000200"))["1 0x0E000200"] == ["5e-05"]


def test_trigger_on_the_next_command_and_at_once() -> None:
    srv = make_server(speed=5.0)  # light on a loaded machine: the clock keeps up
    raw = Raw(srv.address)
    try:
        raw.send("DRT 0 2 0\n")  # Datarecorder.arm's default: the next command, any
        time.sleep(0.05)
        assert gcs.parse_items(raw.ask("DRL? 1"))["1"] == ["0"]  # this query starts it
        assert gcs.parse_items(raw.ask("DRT? 1"))["1"] == ["0", "0"]  # the default again
        time.sleep(0.05)
        assert int(gcs.parse_items(raw.ask("DRL? 1"))["1"][0]) > 0
        raw.send("DRT 0 4 0\n")  # at once: the record starts again
        assert raw.err() == 0
        assert gcs.parse_items(raw.ask("DRT? 1"))["1"] == ["4", "0"]
        assert raw.silent("DRT 0 3 0") and raw.err() == gcs.E_PARAM_OUT_OF_RANGE
    finally:
        raw.close()
        srv.stop()


def test_an_unknown_query_sets_error_2_and_leaves_nothing_stale(raw: Raw) -> None:
    assert raw.silent("XYZ? 1")  # no answer, as a controller does
    assert raw.err() == gcs.E_UNKNOWN_COMMAND  # read and cleared by ERR?
    assert raw.err() == 0
    raw.send("SVA 1 5\n")  # the next valid command has no error of its own
    assert raw.err() == 0


def test_every_param_listed_by_hpa_is_read_by_spa(raw: Raw) -> None:
    items = gcs.parse_items(raw.ask("SPA?"))
    assert {int(k.split()[1], 16) for k in items} == set(PARAMETERS)
    for key, (kind, _) in PARAMETERS.items():
        (int if kind == "INT" else float)(items[f"1 0x{key:08X}"][0])


@needs_pipython
def test_pipython_helpers_work_against_the_simulated_controller() -> None:
    from pipython import datarectools

    srv = make_server(speed=20.0)
    try:
        # short: getmaxnumvalues asks first for a parameter an E-727 does not have,
        # which is not answered (PIPython waits for its timeout, then reads ERR?)
        link = PIPythonLink(*srv.address, timeout=0.5)
        try:
            dev = link.device
            assert dev.qTWG() == 1 and dev.qTNR() == N_RECORD_TABLES
            dev.WAV_PNT(table=1, firstpoint=1, numpoints=3, append="X",
                        wavepoint=[1.0, 2.0, 3.0])
            assert dev.qWAV(1, 1)[1][1] == 3.0
            dev.qGWD([1], 1, 3)
            while dev.bufstate is not True:
                time.sleep(0.01)
            assert dev.bufdata == [[1.0, 2.0, 3.0]]
            assert datarectools.getservotime(dev) == pytest.approx(50e-6, rel=1e-9)
            assert datarectools.getmaxnumvalues(dev) == RECORDER_POINTS
            # in a with block: its callback, registered with every PIPython gateway,
            # is dropped at the end (else it acts on the next connection made)
            with datarectools.Datarecorder(dev) as drec:
                drec.numvalues = 200
                drec.options = [datarectools.RecordOptions.ACTUAL_POSITION_2,
                                datarectools.RecordOptions.PIEZO_VOLTAGE_7]
                drec.sources = ["1", "1"]
                drec.arm()  # its default trigger: the next command
                dev.SVA(1, 10.0)
                header, data = drec.getdata(timeout=10)
                assert int(header["NDATA"]) == 200 and len(data) == 2
                assert abs(data[1][-1] - 10.0) < 0.01  # the voltage it was set to
                assert 2 in drec.trigopts and 7 in drec.recopts
            assert dev.qERR() == 0
        finally:
            link.close()
    finally:
        srv.stop()


@needs_pipython
def test_an_unknown_query_through_pipython_leaves_the_next_command_clean() -> None:
    srv = make_server()
    try:
        link = PIPythonLink(*srv.address, timeout=0.3)
        with pytest.raises(GCSError) as exc:
            link.query("XYZ? 1")
        assert exc.value.code == gcs.E_UNKNOWN_COMMAND
        link.command("SVA 1 5")  # no stale error
        assert link.query("ERR?") == "0\n"
        link.close()
        link.close()  # twice is harmless
    finally:
        srv.stop()


@needs_pipython
def test_a_pipython_session_ends_without_a_destructor_error(monkeypatch) -> None:
    import gc

    unraisable: list[object] = []  # what "Exception ignored in ..." would print
    monkeypatch.setattr(sys, "unraisablehook", unraisable.append)
    srv = make_server()
    try:
        link = PIPythonLink(*srv.address, timeout=1.0)
        assert "E-727" in link.query("*IDN?")
        link.close()
        dev = link.device
        # what GCSDevice's destructor does: close the device and its gateway again
        # (a bare PISocket's second close raises OSError: Bad file descriptor)
        dev.__exit__(None, None, None)
        del dev, link
        gc.collect()
    finally:
        srv.stop()
    assert not unraisable, [getattr(u, "exc_value", u) for u in unraisable]


@needs_pipython
def test_pitools_motion_helpers_work_against_the_simulated_controller() -> None:
    from pipython import pitools

    srv = make_server(speed=20.0)
    try:
        link = PIPythonLink(*srv.address, timeout=0.5)
        try:
            dev = link.device
            pitools.startup(dev)  # servo on, as it leaves an E-727's piezo axes
            assert pitools.getservo(dev, None) == {"1": True}
            pitools.moveandwait(dev, ["1"], [50.0], timeout=10)
            assert abs(dev.qPOS("1")["1"] - 50.0) < 0.1  # the on-target window
            pitools.setservo(dev, "1", False)
            pitools.writewavepoints(dev, 1, [1.0, 2.0, 3.0], 2)
            assert dev.qWAV(1, 1)[1][1] == 3.0
            pitools.waitonwavegen(dev, timeout=5)
            pitools.stopall(dev)  # #24, and its error 10 taken by PIPython
            assert dev.qERR() == 0
        finally:
            link.close()
    finally:
        srv.stop()
