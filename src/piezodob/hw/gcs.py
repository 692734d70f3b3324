"""The text of PI's GCS 2 command language, the subset piezodob speaks: the error codes,
the line syntax, the reply formats, and the GCS array of ``DRR?``.

Written once here and used by both ends, the simulated controller
(:mod:`piezodob.hw.server`) and the built-in client (:mod:`piezodob.hw.client`):

- A command is one line: a mnemonic (``MOV``, ``POS?``, ``*IDN?``), then arguments
  separated by spaces, ending with LF.  A query's mnemonic ends with ``?``.
- A reply ends with LF; a reply of several lines ends every line but the last with a
  space before the LF (``" \\n"``).  That is how a reader knows more follows.
- Per-item replies are ``item=value`` lines (``1=12.5``), two-key ones
  ``item param=value`` (``1 0xE000200=5e-05``).
- A command that fails sends nothing and sets the error code, which ``ERR?`` reports
  and clears (only the last one is kept); a failing query sends nothing either.
- ``DRR?`` answers a GCS array: header lines ``# KEY = value`` up to ``# END_HEADER``,
  then one line per point with the tables' values separated by spaces.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence

import numpy as np

from piezodob.errors import DeviceError

__all__ = ["ERROR_TEXT", "array_lines", "fmt", "join_lines", "parse_array", "parse_items",
           "reply_end", "split_command"]

E_NO_ERROR = 0
E_PARAM_SYNTAX = 1
E_UNKNOWN_COMMAND = 2
E_MOVE_WITHOUT_SERVO = 5
E_POS_OUT_OF_LIMITS = 7
E_INVALID_AXIS = 15
E_PARAM_OUT_OF_RANGE = 17
E_PARAM_NR = 24
E_INVALID_REAL_NR = 25
E_MISSING_PARAM = 26
E_UNKNOWN_PARAMETER = 54
E_INVALID_RECORDER_CHAN = 57
E_INVALID_RECORDER_SRC_OPT = 58
E_INVALID_RECORDER_SRC_CHAN = 59
E_READ_ONLY_PARAMETER = 64
E_WAVE_GENERATOR_ACTIVE = 73
E_NO_WAVE_SELECTED = 75
E_OPENLOOP_VALUE_SET_WHEN_SERVO_ON = 79
E_VOLTAGE_OUT_OF_LIMITS = 302
E_RECEIVING_BUFFER_OVERFLOW = 304
E_WAV_INDEX_ERROR = 400
E_WAV_NOT_DEFINED = 401
E_WAV_TYPE_NOT_SUPPORTED = 402
E_WAV_LENGTH_EXCEEDS_LIMIT = 403
E_WAV_PARAMETER_NR = 404
E_WAV_PARAMETER_OUT_OF_LIMIT = 405
E_WGO_BIT_NOT_SUPPORTED = 406

#: The codes the simulated controller reports, with the GCS 2 manual's text.
ERROR_TEXT = {
    E_NO_ERROR: "No error",
    E_PARAM_SYNTAX: "Parameter syntax error",
    E_UNKNOWN_COMMAND: "Unknown command",
    E_MOVE_WITHOUT_SERVO: "Unallowable move attempted on unreferenced axis, or move "
                          "attempted with servo off",
    E_POS_OUT_OF_LIMITS: "Position out of limits",
    E_INVALID_AXIS: "Invalid axis identifier",
    E_PARAM_OUT_OF_RANGE: "Parameter out of range",
    E_PARAM_NR: "Incorrect number of parameters",
    E_INVALID_REAL_NR: "Invalid floating point number",
    E_MISSING_PARAM: "Parameter missing",
    E_UNKNOWN_PARAMETER: "Unknown parameter",
    E_INVALID_RECORDER_CHAN: "Data Record Table does not exist",
    E_INVALID_RECORDER_SRC_OPT: "Source does not exist; number too low or too high",
    E_INVALID_RECORDER_SRC_CHAN: "Source Record Table number too low or too high",
    E_READ_ONLY_PARAMETER: "Parameter is read-only",
    E_WAVE_GENERATOR_ACTIVE: "Motion commands are not allowed when wave generator is "
                             "active",
    E_NO_WAVE_SELECTED: "Generator started (WGO) without having selected a wave table "
                        "(WSL)",
    E_OPENLOOP_VALUE_SET_WHEN_SERVO_ON: "Open-loop commands (SVA, SVR) are not allowed "
                                        "when servo is on",
    E_VOLTAGE_OUT_OF_LIMITS: "Voltage out of limits",
    E_RECEIVING_BUFFER_OVERFLOW: "Received command is too long",
    E_WAV_INDEX_ERROR: "Wave generator index error",
    E_WAV_NOT_DEFINED: "Wave table not defined",
    E_WAV_TYPE_NOT_SUPPORTED: "Wave type not supported",
    E_WAV_LENGTH_EXCEEDS_LIMIT: "Wave length exceeds limit",
    E_WAV_PARAMETER_NR: "Wave parameter number error",
    E_WAV_PARAMETER_OUT_OF_LIMIT: "Wave parameter out of range",
    E_WGO_BIT_NOT_SUPPORTED: "WGO command bit not supported",
}

#: The longest command line accepted [characters] (longer: error 304).
MAX_LINE = 1 << 20
#: The most tables (columns) a GCS array may have.
MAX_ARRAY_DIM = 1024


def fmt(x: float) -> str:
    """A number as the controller writes it: integers plainly, others with 10
    significant digits (``repr`` would do, but a fixed width keeps ``DRR?`` small)."""
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    if math.isfinite(x) and x == int(x) and abs(x) < 1e15:
        return f"{x:.1f}"
    return f"{x:.10g}"


def join_lines(lines: Sequence[str]) -> str:
    """A reply of ``lines``: every line but the last ends with ``" \\n"``."""
    return " \n".join(lines) + "\n"


#: An LF that ends a reply: not preceded by a space (a look-behind, so that a scan from
#: an offset still sees the byte before it).
_REPLY_END = re.compile(rb"(?<! )\n")


def reply_end(buf: bytes | bytearray, start: int = 0) -> int:
    """Index of the LF that ends the first whole reply in ``buf`` (the first LF not
    preceded by a space), or -1 if the reply is not complete yet.

    ``start`` resumes a scan: a reader that found no end in ``buf[:start]`` passes the
    length it scanned, so each byte is scanned once however the reply arrives (the
    byte before ``start`` is still read, for a space that came just before the LF).
    """
    m = _REPLY_END.search(buf, start)
    return m.start() if m else -1


def split_command(line: str) -> tuple[str, list[str]]:
    """``"MOV 1 10.5"`` -> ``("MOV", ["1", "10.5"])`` (the mnemonic upper-cased)."""
    parts = line.split()
    return (parts[0].upper(), parts[1:]) if parts else ("", [])


def parse_items(reply: str, command: str = "") -> dict[str, list[str]]:
    """``"1=0 \\n2=1\\n"`` -> ``{"1": ["0"], "2": ["1"]}`` (the keys of ``item param=``
    lines are ``"item param"``).

    Raises
    ------
    DeviceError
        For a line without ``=``, naming the command and the line.
    """
    out: dict[str, list[str]] = {}
    for line in reply.splitlines():
        line = line.strip()
        if not line:
            continue
        key, sep, val = line.partition("=")
        if not sep:
            raise DeviceError(f"unexpected reply to {command!r}: {line!r} (expected "
                              "item=value)")
        out[" ".join(key.split())] = val.split()
    return out


def array_lines(header: dict[str, object], data: np.ndarray) -> str:
    """The ``DRR?`` reply: ``header`` (``VERSION``, ``TYPE``, ``SEPARATOR``, ``DIM``,
    ``SAMPLE_TIME``, ``NDATA``, ``NAMEi``) then one line per row of ``data``."""
    lines = [f"# {k} = {v}" for k, v in header.items()] + ["# END_HEADER"]
    lines += [" ".join(f"{x:.10g}" for x in row) for row in data]
    return join_lines(lines)


def parse_array(reply: str, command: str = "") -> tuple[dict[str, str], np.ndarray]:
    """Header (``# KEY = value`` lines, values as text) and ``(points, tables)`` data
    of a GCS array reply.

    Raises
    ------
    DeviceError
        Without ``# END_HEADER``, or with rows of different lengths or non-numbers.
    """
    head, sep, body = reply.partition("# END_HEADER")
    if not sep:
        raise DeviceError(f"unexpected reply to {command!r}: no '# END_HEADER'")
    header: dict[str, str] = {}
    for line in head.splitlines():
        key, eq, val = line.lstrip("#").partition("=")
        if eq:
            header[key.strip()] = val.strip()
    rows = [r.split() for r in body.splitlines() if r.strip()]
    dim_text = header.get("DIM", str(len(rows[0]) if rows else 0))
    try:
        dim = int(dim_text)
    except ValueError:
        dim = -1
    if not 0 <= dim <= MAX_ARRAY_DIM:
        raise DeviceError(f"unexpected reply to {command!r}: DIM = {dim_text[:40]!r} is not "
                          f"a number of tables in [0, {MAX_ARRAY_DIM}]")
    if any(len(r) != dim for r in rows):
        raise DeviceError(f"unexpected reply to {command!r}: rows of {dim} values "
                          "expected")
    try:
        data = np.array([[float(x) for x in r] for r in rows], dtype=np.float64)
    except ValueError:
        raise DeviceError(f"unexpected reply to {command!r}: a data line is not "
                          "numbers") from None
    return header, data.reshape(len(rows), dim)
