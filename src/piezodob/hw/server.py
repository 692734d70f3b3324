"""``piezodob sim-controller``: a TCP server that speaks the GCS 2 subset of
:mod:`piezodob.hw.gcs` in front of a :class:`~piezodob.hw.stage.SimulatedStage` that
runs in step with the wall clock.

Threads: one advances the stage to the wall-clock time every 2 ms (the
compiled loop releases the GIL); one accepts connections; one serves the connected
client.  A lock makes every command atomic with respect to the stage, so a query sees
the stage as of the moment it arrives.  One client at a time: a second connection is
closed (after a grace of half a second, in which a client that has just disconnected is
cleared up); it never touches the first one's state or record.  When the client
disconnects, the watchdog (on by default) stops the wave generator, switches the servo
off and sets the safe voltage, as a controller with a connection watchdog does.

The server binds to loopback unless told otherwise (``allow_remote``).
"""

from __future__ import annotations

import ipaddress
import math
import re
import socket
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

import piezodob
from piezodob.errors import GCSError, ParameterError
from piezodob.hw import gcs
from piezodob.hw.stage import (
    MAX_CHUNK,
    MAX_WAVE_POINTS,
    N_RECORD_TABLES,
    N_WAVE_TABLES,
    RECORD_OPTIONS,
    RECORDER_POINTS,
    TRIGGER_OPTIONS,
    SimulatedStage,
)

__all__ = ["AXIS", "PARAMETERS", "GCSInterpreter", "ServerFault", "SimController",
           "is_loopback"]

#: The one axis (and piezo and sensor channel) of the simulated controller.
AXIS = "1"
#: ``SPA?`` parameters: id -> (type as ``HPA?`` gives it, name); the values come from
#: the stage, and are read-only (``SPA`` refuses them with error 64).  The data
#: recorder's two are the ones PIPython's ``getmaxnumvalues`` reads on an E-727 (the
#: points of all tables together, and the number of tables).
PARAMETERS = {0x0E000200: ("FLOAT", "Servo update time [s]"),
              0x07000000: ("FLOAT", "Range limit min [um]"),
              0x07000001: ("FLOAT", "Range limit max [um]"),
              0x16000200: ("INT", "Data recorder max points"),
              0x16000300: ("INT", "Data recorder channel number")}
_WG = "1"  # the one wave generator
#: The single-character commands (no LF): motion status, ready, wave generator status,
#: stop all.
SINGLE_CHAR = (5, 7, 9, 24)
_SINGLE = re.compile(b"[" + bytes(SINGLE_CHAR) + b"]")
#: Seconds a reply may take to be sent (a long ``DRR?`` to a slow reader).
SEND_TIMEOUT_S = 30.0
#: Seconds a new connection waits for the previous client's to be cleared up before
#: it is refused.
CLIENT_GRACE_S = 0.5
#: Wall-clock seconds between the clock thread's advances of the stage (each command
#: also brings the stage to the present first, when it is at most a chunk behind).
CLOCK_S = 0.002
#: Wall-clock seconds the stage may fall behind before the clock is re-based.
MAX_BEHIND_S = 0.05


def is_loopback(host: str) -> bool:
    """Whether ``host`` names a loopback address (``localhost`` included)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class ServerFault:
    """A fault the server injects (for tests of the client side).

    Parameters
    ----------
    command : str
        The mnemonic it applies to (``"WAV"``, ``"DRR?"``).
    nth : int
        Its ``nth`` occurrence (1-based) on a connection.
    action : {"error", "stall", "drop"}
        Fail with ``code`` (without executing); never answer; close the connection.
    code : int
        The GCS error code of ``"error"``.
    """

    command: str
    nth: int = 1
    action: str = "error"
    code: int = gcs.E_PARAM_OUT_OF_RANGE

    def __post_init__(self) -> None:
        if self.action not in ("error", "stall", "drop"):
            raise ParameterError(f"ServerFault.action must be 'error', 'stall' or 'drop', "
                                 f"got {self.action!r}")


def _int(s: str) -> int:
    try:
        return int(s, 0)
    except ValueError:
        raise GCSError(gcs.E_PARAM_SYNTAX) from None


def _float(s: str) -> float:
    try:
        x = float(s)
    except ValueError:
        raise GCSError(gcs.E_INVALID_REAL_NR) from None
    if not math.isfinite(x):
        raise GCSError(gcs.E_INVALID_REAL_NR)
    return x


def _pairs(args: list[str]) -> list[tuple[str, str]]:
    if not args or len(args) % 2:
        raise GCSError(gcs.E_PARAM_SYNTAX)
    return list(zip(args[::2], args[1::2], strict=True))


def _ids(args: list[str], valid: Sequence[str]) -> list[str]:
    """The queried ids (all if none), each checked."""
    ids = args or list(valid)
    for a in ids:
        if a not in valid:
            raise GCSError(gcs.E_INVALID_AXIS)
    return ids


def _items(ids: list[str], value: Callable[[str], str]) -> str:
    return gcs.join_lines([f"{i}={value(i)}" for i in ids])


class GCSInterpreter:
    """GCS commands to :class:`SimulatedStage` calls, one line at a time.

    Parameters
    ----------
    stage : SimulatedStage
        The stage.
    idn : str
        The ``*IDN?`` answer.
    """

    def __init__(self, stage: SimulatedStage, idn: str) -> None:
        self.stage = stage
        self.idn = idn
        self.error = gcs.E_NO_ERROR
        self._table: dict[str, Callable[[list[str]], str | Callable[[], str] | None]] = {
            "*IDN?": lambda a: self.idn, "ERR?": self._err, "CSV?": lambda a: "2.0",
            "HLP?": self._hlp, "SAI?": lambda a: AXIS,
            "SVO": self._svo, "SVO?": self._q_axis(lambda: "1" if stage.servo else "0"),
            "SVA": self._sva, "SVA?": self._q_axis(lambda: gcs.fmt(stage.sva)),
            "VOL?": self._q_axis(lambda: gcs.fmt(stage.voltage)),
            "POS?": self._q_axis(lambda: gcs.fmt(stage.position_um)),
            "MOV": self._mov, "MOV?": self._q_axis(lambda: gcs.fmt(stage.target_um)),
            "ONT?": self._q_axis(lambda: "1" if stage.on_target else "0"),
            "TMN?": self._q_axis(lambda: gcs.fmt(stage.tmin_um)),
            "TMX?": self._q_axis(lambda: gcs.fmt(stage.tmax_um)),
            "VMA?": self._q_axis(lambda: gcs.fmt(stage.v_max)),
            "VMI?": self._q_axis(lambda: gcs.fmt(stage.v_min)),
            "WAV": self._wav, "WMS?": self._wms,
            "WSL": self._wsl, "WSL?": self._q_wg(lambda: str(stage.wg.table)),
            "WGC": self._wgc, "WGC?": self._q_wg(lambda: str(stage.wg.cycles)),
            "WTR": self._wtr,
            "WTR?": self._q_wg(lambda: f"{stage.wg.rate} {stage.wg.interpolation}"),
            "WGO": self._wgo, "WGO?": self._q_wg(lambda: str(stage.wg.mode)),
            "DRC": self._drc, "DRC?": self._q_drc, "DRT": self._drt, "DRT?": self._q_drt,
            "RTR": self._rtr, "RTR?": lambda a: str(stage.rec_rate),
            "DRL?": self._q_drl, "DRR?": self._drr, "SPA?": self._spa, "HPA?": self._hpa,
            "SPA": self._spa_set, "HDR?": self._hdr, "TNR?": lambda a: str(N_RECORD_TABLES),
            "TWG?": lambda a: "1", "WAV?": self._q_wav, "GWD?": self._gwd,
            "STP": self._stp, "#5": self._moving, "#7": lambda a: chr(177),
            "#9": lambda a: "1" if stage.wg.mode else "0", "#24": self._stp,
        }

    @property
    def commands(self) -> tuple[str, ...]:
        """The mnemonics understood."""
        return tuple(self._table)

    def handle(self, line: str) -> str | None:
        """Execute one command line; the reply (with its line ends) or ``None``."""
        out = self.execute(line)
        return out() if callable(out) else out

    def execute(self, line: str) -> str | Callable[[], str] | None:
        """As :meth:`handle`, but a long reply (``DRR?``) comes as a function that
        writes it: its data are taken now, and the text can be written after the
        stage's lock is released."""
        if len(line) > gcs.MAX_LINE:
            self.error = gcs.E_RECEIVING_BUFFER_OVERFLOW
            return None
        args: list[str]
        if len(line) == 1 and ord(line) in SINGLE_CHAR:
            name, args = f"#{ord(line)}", []
        else:
            name, args = gcs.split_command(line)
        if not name:
            return None
        fn = self._table.get(name)
        if fn is None:
            self.error = gcs.E_UNKNOWN_COMMAND
            return None
        if name != "DRT":
            self.stage.next_command()  # trigger source 2
        try:
            out = fn(args)
        except GCSError as exc:
            self.error = exc.code
            return None
        if out is None or callable(out):
            return out
        return out if out.endswith("\n") else out + "\n"

    # ---- helpers -------------------------------------------------------------------------
    def _q_axis(self, value: Callable[[], str]) -> Callable[[list[str]], str]:
        return lambda a: _items(_ids(a, [AXIS]), lambda _: value())

    def _q_wg(self, value: Callable[[], str]) -> Callable[[list[str]], str]:
        return lambda a: _items(_ids(a, [_WG]), lambda _: value())

    # ---- commands ------------------------------------------------------------------------
    def _err(self, args: list[str]) -> str:
        code, self.error = self.error, gcs.E_NO_ERROR
        return str(code)

    def _hlp(self, args: list[str]) -> str:
        # a first and a last line that are not commands, as PIPython's parser expects
        return gcs.join_lines(["The following commands are available (piezodob "
                               "sim-controller, a GCS 2 subset):"]
                              + [f"{c}" for c in self._table] + ["end of help"])

    def _hpa(self, args: list[str]) -> str:
        # "id=<TAB>level<TAB>items<TAB>type<TAB>...": PIPython takes the type of SPA?
        # values from the 4th field
        return gcs.join_lines(["The following parameters are valid:"]
                              + [f"0x{p:08X}=\t0\t1\t{kind}\taxis\t{name}"
                                 for p, (kind, name) in PARAMETERS.items()]
                              + ["end of help"])

    def _hdr(self, args: list[str]) -> str:
        # sections as PIPython's get_hdr_options reads them; "N datapoints per table"
        return gcs.join_lines(
            ["#RecordOptions"] + [f"{k}={v}" for k, v in RECORD_OPTIONS.items()]
            + ["#TriggerOptions"] + [f"{k}={v}" for k, v in TRIGGER_OPTIONS.items()]
            + ["#Additional information", f"{N_RECORD_TABLES} datarecorder",
               f"{RECORDER_POINTS} datapoints per table", "end of help"])

    def _moving(self, args: list[str]) -> str:
        return "1" if self.stage.moving else "0"

    def _svo(self, args: list[str]) -> None:
        pairs = [(_ids([a], [AXIS])[0], _int(v)) for a, v in _pairs(args)]
        for _, v in pairs:
            if v not in (0, 1):
                raise GCSError(gcs.E_PARAM_OUT_OF_RANGE)
        for _, v in pairs:
            self.stage.set_servo(bool(v))

    def _sva(self, args: list[str]) -> None:
        values = [(_ids([a], [AXIS]), _float(v)) for a, v in _pairs(args)]
        for _, v in values:  # every item is checked before any is applied
            self.stage.set_open_loop(v, apply=False)
        for _, v in values:
            self.stage.set_open_loop(v)

    def _mov(self, args: list[str]) -> None:
        values = [(_ids([a], [AXIS]), _float(v)) for a, v in _pairs(args)]
        for _, v in values:
            self.stage.move(v, apply=False)
        for _, v in values:
            self.stage.move(v)

    def _wav(self, args: list[str]) -> None:
        if len(args) < 3:
            raise GCSError(gcs.E_WAV_PARAMETER_NR)
        table, mode, kind = _int(args[0]), args[1], args[2].upper()
        if not 1 <= table <= N_WAVE_TABLES:
            raise GCSError(gcs.E_WAV_INDEX_ERROR)
        if mode not in ("X", "&", "+"):
            raise GCSError(gcs.E_PARAM_SYNTAX)
        rest = args[3:]
        if kind == "PNT":
            if len(rest) < 2:
                raise GCSError(gcs.E_WAV_PARAMETER_NR)
            first, n = _int(rest[0]), _int(rest[1])
            if first < 1 or n < 1 or n > MAX_WAVE_POINTS:
                raise GCSError(gcs.E_WAV_PARAMETER_OUT_OF_LIMIT)
            if len(rest) != 2 + n:
                raise GCSError(gcs.E_WAV_PARAMETER_NR)
            seg = np.array([_float(x) for x in rest[2:]])
        elif kind in ("LIN", "SIN_P"):
            if len(rest) != 6:
                raise GCSError(gcs.E_WAV_PARAMETER_NR)
            with np.errstate(over="ignore", invalid="ignore"):
                seg = _segment(kind, _int(rest[0]), _float(rest[1]), _float(rest[2]),
                               _int(rest[3]), _int(rest[4]), _int(rest[5]))
        else:
            raise GCSError(gcs.E_WAV_TYPE_NOT_SUPPORTED)
        if mode == "+":  # added point by point to the table (a sum may overflow: the
            old = self.stage.waves.get(table, np.zeros(0))  # stage refuses non-finite)
            n = max(old.size, seg.size)
            with np.errstate(over="ignore", invalid="ignore"):
                seg = np.pad(old, (0, n - old.size)) + np.pad(seg, (0, n - seg.size))
        self.stage.define_wave(table, mode == "&", seg)

    def _q_wav(self, args: list[str]) -> str:
        # WAV? [table param ...]: parameter 1, the table's length in points
        pairs = ([(t, _int(p)) for t, p in _pairs(args)] if args
                 else [(str(t), 1) for t in range(1, N_WAVE_TABLES + 1)])
        lines = []
        for t, p in pairs:
            table = _int(t)
            if not 1 <= table <= N_WAVE_TABLES:
                raise GCSError(gcs.E_WAV_INDEX_ERROR)
            if p != 1:
                raise GCSError(gcs.E_WAV_PARAMETER_NR)
            lines.append(f"{table} {p}={self.stage.waves.get(table, np.zeros(0)).size}")
        return gcs.join_lines(lines)

    def _gwd(self, args: list[str]) -> Callable[[], str]:
        # GWD? [start n [table ...]]: the tables' points, a GCS array as DRR?'s
        if len(args) == 1:
            raise GCSError(gcs.E_PARAM_NR)
        tables = ([_int(t) for t in args[2:]] if len(args) > 2
                  else sorted(self.stage.waves) or [1])
        for t in tables:
            if not 1 <= t <= N_WAVE_TABLES:
                raise GCSError(gcs.E_WAV_INDEX_ERROR)
        waves = [self.stage.waves.get(t, np.zeros(0)) for t in tables]
        start = _int(args[0]) if args else 1
        n = _int(args[1]) if args else min(w.size for w in waves)
        if start < 1 or n < 0:
            raise GCSError(gcs.E_PARAM_OUT_OF_RANGE)
        stop = min(min(w.size for w in waves), start - 1 + n)  # as far as all reach
        data = (np.column_stack([w[start - 1:stop] for w in waves]) if stop > start - 1
                else np.zeros((0, len(tables))))
        header: dict[str, object] = {
            "VERSION": 1, "TYPE": 1, "SEPARATOR": 32, "DIM": len(tables),
            "SAMPLE_TIME": f"{self.stage.wg.rate * self.stage.servo_time:.9g}",
            "NDATA": data.shape[0]}
        for i, t in enumerate(tables):
            header[f"NAME{i}"] = f"Wave table {t}"
        return lambda: gcs.array_lines(header, data)

    def _wms(self, args: list[str]) -> str:
        ids = _ids(args, [str(i) for i in range(1, N_WAVE_TABLES + 1)])
        return _items(ids, lambda _: str(MAX_WAVE_POINTS))

    def _wsl(self, args: list[str]) -> None:
        values = [(_ids([g], [_WG]), _int(t)) for g, t in _pairs(args)]
        for _, t in values:
            self.stage.select_wave(t, apply=False)
        for _, t in values:
            self.stage.select_wave(t)

    def _wgc(self, args: list[str]) -> None:
        values = [(_ids([g], [_WG]), _int(n)) for g, n in _pairs(args)]
        for _, n in values:
            self.stage.set_cycles(n, apply=False)
        for _, n in values:
            self.stage.set_cycles(n)

    def _wtr(self, args: list[str]) -> None:
        if len(args) != 3:
            raise GCSError(gcs.E_PARAM_NR)
        _ids([args[0]], [_WG])
        self.stage.set_table_rate(_int(args[1]), _int(args[2]))

    def _wgo(self, args: list[str]) -> None:
        values = [(_ids([g], [_WG]), _int(m)) for g, m in _pairs(args)]
        for _, m in values:
            self.stage.start_wave(m)

    def _drc(self, args: list[str]) -> None:
        if not args or len(args) % 3:
            raise GCSError(gcs.E_PARAM_SYNTAX)
        triples = [(_int(args[i]), args[i + 1], _int(args[i + 2]))
                   for i in range(0, len(args), 3)]
        saved = dict(self.stage.rec_config)
        try:
            for t, src, opt in triples:
                self.stage.configure_record(t, src, opt)
        except GCSError:
            self.stage.rec_config = saved  # all or nothing
            raise

    def _tables(self, args: list[str]) -> list[int]:
        ids = args or [str(t) for t in range(1, N_RECORD_TABLES + 1)]
        out = [_int(t) for t in ids]
        if any(not 1 <= t <= N_RECORD_TABLES for t in out):
            raise GCSError(gcs.E_INVALID_RECORDER_CHAN)
        return out

    def _q_drc(self, args: list[str]) -> str:
        cfg = self.stage.rec_config
        return gcs.join_lines([f"{t}={cfg.get(t, ('0', 0))[0]} {cfg.get(t, ('0', 0))[1]}"
                               for t in self._tables(args)])

    def _drt(self, args: list[str]) -> None:
        # DRT table source value [table source value ...]; one trigger for all tables
        if not args or len(args) % 3:
            raise GCSError(gcs.E_PARAM_NR)
        sources = set()
        for i in range(0, len(args), 3):
            if _int(args[i]) != 0:
                self._tables([args[i]])
            sources.add(_int(args[i + 1]))
        if len(sources) != 1:
            raise GCSError(gcs.E_PARAM_OUT_OF_RANGE)
        self.stage.set_trigger(sources.pop())

    def _q_drt(self, args: list[str]) -> str:
        return gcs.join_lines([f"{t}={self.stage.rec_trigger} 0" for t in self._tables(args)])

    def _rtr(self, args: list[str]) -> None:
        if len(args) != 1:
            raise GCSError(gcs.E_PARAM_NR)
        self.stage.set_record_rate(_int(args[0]))

    def _q_drl(self, args: list[str]) -> str:
        return gcs.join_lines([f"{t}={self.stage.recorded}" for t in self._tables(args)])

    def _drr(self, args: list[str]) -> Callable[[], str]:
        if len(args) == 1:
            raise GCSError(gcs.E_PARAM_NR)
        start = _int(args[0]) if args else 1
        n = _int(args[1]) if args else self.stage.recorded
        tables = self._tables(args[2:]) if len(args) > 2 else sorted(self.stage.rec_config)
        data = self.stage.read_record(tables, start, n)
        header: dict[str, object] = {
            "VERSION": 1, "TYPE": 1, "SEPARATOR": 32, "DIM": len(tables),
            "SAMPLE_TIME": f"{self.stage.record_period:.9g}", "NDATA": data.shape[0]}
        for i, name in enumerate(self.stage.record_names(tables)):
            header[f"NAME{i}"] = name
        return lambda: gcs.array_lines(header, data)

    def _spa(self, args: list[str]) -> str:
        if len(args) % 2:
            raise GCSError(gcs.E_PARAM_SYNTAX)
        pairs = ([(a, _int(p)) for a, p in _pairs(args)] if args
                 else [(AXIS, p) for p in PARAMETERS])
        values = {0x0E000200: self.stage.servo_time, 0x07000000: self.stage.tmin_um,
                  0x07000001: self.stage.tmax_um,
                  0x16000200: RECORDER_POINTS * N_RECORD_TABLES,
                  0x16000300: N_RECORD_TABLES}
        lines = []
        for a, p in pairs:
            _ids([a], [AXIS])
            if p not in PARAMETERS:
                raise GCSError(gcs.E_UNKNOWN_PARAMETER)
            lines.append(f"{a} 0x{p:08X}={gcs.fmt(values[p])}")
        return gcs.join_lines(lines)

    def _spa_set(self, args: list[str]) -> None:
        # SPA item param value [...]: every parameter here is read-only
        if not args or len(args) % 3:
            raise GCSError(gcs.E_PARAM_SYNTAX)
        for i in range(0, len(args), 3):
            _ids([args[i]], [AXIS])
            if _int(args[i + 1]) not in PARAMETERS:
                raise GCSError(gcs.E_UNKNOWN_PARAMETER)
        raise GCSError(gcs.E_READ_ONLY_PARAMETER)

    def _stp(self, args: list[str]) -> None:
        self.stage.start_wave(0)
        if self.stage.servo:
            self.stage.target_um = self.stage.position_um
        self.error = 10  # PI_CNTR_STOP, as a controller reports after a stop


def _segment(kind: str, seg_len: int, amp: float, offset: float, wave_len: int,
             start: int, extra: int) -> np.ndarray:
    """A ``LIN`` or ``SIN_P`` segment of ``seg_len`` points.

    ``LIN``: ``offset`` before ``start``, a line to ``offset + amp`` over ``wave_len``
    points (with ``extra`` points of constant acceleration at each end: a trapezoidal
    velocity), then ``offset + amp``.  ``SIN_P``: over ``wave_len`` points from
    ``start`` (wrapping around the segment), a half cosine up from ``offset`` to
    ``offset + amp`` at point ``extra`` (the curve's centre) and a half cosine back,
    ``offset`` elsewhere.
    """
    if not (1 <= seg_len <= MAX_WAVE_POINTS and 1 <= wave_len <= seg_len
            and 0 <= start < seg_len and 0 <= extra <= wave_len):
        raise GCSError(gcs.E_WAV_PARAMETER_OUT_OF_LIMIT)
    out = np.full(seg_len, offset, dtype=np.float64)
    i = np.arange(wave_len, dtype=np.float64)
    if kind == "LIN":
        if 2 * extra > wave_len:
            raise GCSError(gcs.E_WAV_PARAMETER_OUT_OF_LIMIT)
        vel = (np.minimum(1.0, np.minimum((i + 0.5) / extra, (wave_len - i - 0.5) / extra))
               if extra > 0 else np.ones(wave_len))
        pos = np.cumsum(vel) / vel.sum()
        end = min(seg_len, start + wave_len)
        out[start:end] = offset + amp * pos[: end - start]
        out[end:] = offset + amp
        return out
    c = float(extra)
    up = i <= c
    shape = np.where(up, (1.0 - np.cos(np.pi * i / max(c, 1e-300))) / 2.0,
                     (1.0 + np.cos(np.pi * (i - c) / max(wave_len - c, 1e-300))) / 2.0)
    if c == 0:
        shape = (1.0 + np.cos(np.pi * i / wave_len)) / 2.0
    out[(start + np.arange(wave_len)) % seg_len] = offset + amp * shape
    return out


class SimController:
    """The simulated controller: a GCS server on TCP in front of a real-time stage.

    Parameters
    ----------
    stage : SimulatedStage
        The stage it drives.
    host : str, default "127.0.0.1"
        Address to bind.  Anything but loopback needs ``allow_remote=True``.
    port : int, default 50000
        TCP port (PI's); 0 picks a free one (see :attr:`address`).
    speed : float, default 1
        Simulated seconds per wall-clock second (1: real time).
    allow_remote : bool, default False
        Allow a non-loopback ``host``.
    watchdog : bool, default True
        Bring the stage to its safe state when the client disconnects.
    faults : sequence of ServerFault, optional
        Faults to inject (tests).
    """

    def __init__(self, stage: SimulatedStage, host: str = "127.0.0.1", port: int = 50000,
                 *, speed: float = 1.0, allow_remote: bool = False, watchdog: bool = True,
                 faults: Sequence[ServerFault] = ()) -> None:
        if not is_loopback(host) and not allow_remote:
            raise ParameterError(f"host {host!r} is not a loopback address; the simulated "
                                 "controller binds to loopback unless told otherwise "
                                 "(--allow-remote)")
        if not (isinstance(port, int) and 0 <= port <= 65535):
            raise ParameterError(f"port must be an integer in [0, 65535], got {port!r}")
        if not (math.isfinite(speed) and 0.01 <= speed <= 1000):
            raise ParameterError(f"speed must be within [0.01, 1000], got {speed!r}")
        self.stage = stage
        self.speed = float(speed)
        self.watchdog = watchdog
        self.faults = tuple(faults)
        idn = (f"(c)2026 piezodob, E-727 (simulated), 0, piezodob {piezodob.__version__}")
        self.interp = GCSInterpreter(stage, idn)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._sock = socket.create_server((host, port))
        self._sock.settimeout(0.1)
        self._client: socket.socket | None = None
        self._idle = threading.Event()
        self._idle.set()
        self._threads: list[threading.Thread] = []
        self._t0 = 0.0
        self._sim0 = 0.0
        #: connections refused because a client was connected
        self.refused = 0
        #: the longest the stage was behind the wall clock [simulated s]
        self.max_lag = 0.0
        #: times the clock was re-based because the stage fell too far behind
        self.overruns = 0
        #: the last (at most ten) failures of the stage's advance, each made safe
        self.faults_seen: list[str] = []

    @property
    def address(self) -> tuple[str, int]:
        """``(host, port)`` bound."""
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    def start(self) -> SimController:
        """Start the clock and accept connections (in background threads)."""
        self._t0 = time.monotonic()
        self._sim0 = self.stage.time
        for target in (self._clock, self._accept):
            th = threading.Thread(target=target, daemon=True, name=f"sim-controller-"
                                  f"{target.__name__.strip('_')}")
            th.start()
            self._threads.append(th)
        return self

    def stop(self) -> None:
        """Stop serving and close every connection."""
        self._stop.set()
        self.drop_client()
        for th in self._threads:
            th.join(timeout=5)
        self._sock.close()

    def __enter__(self) -> SimController:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def drop_client(self) -> None:
        """Cut the connection of the client (if any), as a pulled cable would."""
        c = self._client
        if c is not None:
            try:
                c.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    def sim_time_now(self) -> float:
        """The simulated time the stage should be at now [s]."""
        return self._sim0 + (time.monotonic() - self._t0) * self.speed

    def _catch_up(self) -> None:
        """Advance the stage to now if that is at most a chunk away (the caller holds
        the lock); further behind, the clock thread is catching up or re-basing and the
        query sees the stage as the clock has it."""
        st = self.stage
        n = math.floor(self.sim_time_now() / st.servo_time + 1e-9) - st.tick
        if 0 < n <= MAX_CHUNK:
            self._advance(n)

    # ---- threads ----------------------------------------------------------------------
    def _clock(self) -> None:
        """Keep the stage at the wall-clock time, a chunk per hold of the lock (commands
        interleave).  Behind by more than :data:`MAX_BEHIND_S` of wall time (the
        machine was busy: the process's GIL, another program), the clock is re-based
        rather than caught up, and the overrun counted: a controller does not replay
        missed cycles."""
        stage = self.stage
        while not self._stop.is_set():
            with self._lock:
                due = self.sim_time_now()
                behind = due - stage.time
                self.max_lag = max(self.max_lag, behind)
                if behind > MAX_BEHIND_S * self.speed:
                    self.overruns += 1
                    self._t0, self._sim0 = time.monotonic(), stage.time
                    n = 0
                else:
                    n = min(MAX_CHUNK, math.floor(due / stage.servo_time + 1e-9) - stage.tick)
                if n > 0 and not self._advance(n):
                    n = 0
            if n < MAX_CHUNK:
                time.sleep(CLOCK_S)

    def _advance(self, n: int) -> bool:
        """``stage.advance(n)`` (the caller holds the lock); should it fail (a bug, never
        a client's input), the stage goes safe, the fault is kept (:attr:`faults_seen`) and
        the clock goes on: no client can stop the controller."""
        try:
            self.stage.advance(n)
            return True
        except Exception as exc:
            self.faults_seen.append(f"{type(exc).__name__}: {exc}"[:200])
            del self.faults_seen[:-10]
            self.stage.go_safe()
            return False

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._sock.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            # one client at a time; one that just closed gets a moment to be cleared
            if not self._idle.wait(timeout=CLIENT_GRACE_S):
                self.refused += 1
                conn.close()
                continue
            self._idle.clear()
            # replies are small and answer requests: no Nagle wait for an ACK
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._client = conn
            th = threading.Thread(target=self._serve, args=(conn,), daemon=True,
                                  name="sim-controller-client")
            th.start()

    def _serve(self, conn: socket.socket) -> None:
        counts: dict[str, int] = {}
        buf = b""
        skipping = False  # discarding an over-long line up to its LF
        conn.settimeout(0.2)

        def send(reply: str) -> None:
            conn.settimeout(SEND_TIMEOUT_S)  # a long DRR? to a slow reader
            conn.sendall(reply.encode("latin-1"))
            conn.settimeout(0.2)

        try:
            while not self._stop.is_set():
                try:
                    data = conn.recv(1 << 16)
                except TimeoutError:
                    continue
                if not data:
                    break
                buf += data
                while True:
                    # a single-character command acts at once, wherever it comes
                    m = _SINGLE.search(buf)
                    i = buf.find(b"\n")
                    if m is not None and (i < 0 or m.start() < i):
                        j = m.start()
                        line, buf = chr(buf[j]), buf[:j] + buf[j + 1:]
                    elif i < 0:
                        if skipping:
                            buf = b""
                        elif len(buf) > gcs.MAX_LINE:
                            with self._lock:
                                self.interp.error = gcs.E_RECEIVING_BUFFER_OVERFLOW
                            buf, skipping = b"", True
                        break
                    else:
                        raw, buf = buf[:i], buf[i + 1:]
                        if skipping:
                            skipping = False
                            continue
                        if len(raw) > gcs.MAX_LINE:
                            with self._lock:
                                self.interp.error = gcs.E_RECEIVING_BUFFER_OVERFLOW
                            continue
                        line = raw.decode("ascii", "replace").strip(" \r\t")
                    reply, action = self._execute(line, counts)
                    if action == "drop":
                        return
                    if reply:
                        send(reply)
        except OSError:
            pass
        finally:
            with self._lock:
                if self.watchdog:
                    self.stage.go_safe()
            self._client = None
            self._idle.set()
            try:
                conn.close()
            except OSError:
                pass

    def _execute(self, line: str, counts: dict[str, int]) -> tuple[str | None, str]:
        name, _ = gcs.split_command(line)
        counts[name] = counts.get(name, 0) + 1
        for f in self.faults:
            if f.command.upper() == name and f.nth == counts[name]:
                if f.action == "error":
                    with self._lock:
                        self.interp.error = f.code
                    return None, "error"
                return None, f.action
        with self._lock:
            self._catch_up()
            out = self.interp.execute(line)
        return (out() if callable(out) else out), ""
