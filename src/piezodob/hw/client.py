"""The GCS link to a controller: PI's PIPython when it is installed, else a small
built-in client for the same DLL-free TCP path (``PISocket``).

Both implement :class:`Link`, three calls that the workflows build on (PIPython's is
:class:`piezodob.hw.pipython_link.PIPythonLink`):

``command(text)``
    send a command, then ``ERR?``; a non-zero code raises :class:`~piezodob.errors.GCSError`
    (PIPython's default error check after every command);
``query(text)``
    send a query and return its reply (then the same error check);
``read_record(tables, start, n)``
    ``DRR?``: the GCS array's header and data.

The built-in client speaks exactly the subset of :mod:`piezodob.hw.gcs` over
``socket``; it is no replacement for PIPython (no serial or USB, no DLL, no GCS 3).
PIPython is proprietary and optional (``pip install piezodob[pi]``); it is imported
only when asked for or found.

Every reply has a deadline for the whole of it, on both links: it must be complete
within ``timeout`` seconds of the request, plus one second per :data:`MIN_REPLY_RATE`
bytes received, that extension at most :data:`MAX_EXTENSION_S` (a ``DRR?`` block of
the workflows, under 1 MB, at a sane rate always makes it; a controller that sends a
byte now and then never holds the link for more than about ``timeout``, and none, at
any rate, for more than ``timeout + MAX_EXTENSION_S``), and at most :data:`MAX_REPLY`
bytes long.  A timeout (a per-read one would be reset by each byte) is not enough on
its own.  The built-in client scans each byte for the reply's end once.
"""

from __future__ import annotations

import importlib.util
import math
import socket
import time
from typing import Literal, Protocol

import numpy as np

from piezodob.errors import (
    DeviceConnectionError,
    DeviceError,
    DeviceTimeoutError,
    GCSError,
    UsageError,
)
from piezodob.hw import gcs

__all__ = ["Link", "SocketLink", "check_address", "connect", "pipython_available",
           "reply_deadline"]

#: Seconds of quiet that end the draining of a link that lost step ...
DRAIN_S = 0.2
#: ... and the longest the draining may take: a link that never goes quiet is closed.
DRAIN_MAX_S = 1.0
#: The least average rate of a reply beyond its first ``timeout`` seconds [bytes/s].
MIN_REPLY_RATE = 100_000
#: The longest extension of a reply's deadline beyond its ``timeout`` [s].
MAX_EXTENSION_S = 30.0
#: The longest reply accepted [bytes]: a ``DRR?`` block of the workflows
#: (``axis.READ_BLOCK`` = 20 000 points of 2 tables, at most ~20 bytes a value) is
#: under 1 MB; a whole E-727 recorder (262 144 values) read by PIPython's helpers
#: about 5 MB.
MAX_REPLY = 8 << 20
#: The longest ``timeout`` accepted [s].
MAX_TIMEOUT_S = 3600.0


def reply_deadline(start: float, timeout: float, received: int) -> float:
    """The time (``time.monotonic``) by which a reply requested at ``start`` must be
    complete, ``received`` bytes of it having come (module docstring): at most
    ``start + timeout + MAX_EXTENSION_S``."""
    return start + timeout + min(received / MIN_REPLY_RATE, MAX_EXTENSION_S)


def check_address(host: object, port: object, timeout: object) -> tuple[str, int, float]:
    """``(host, port, timeout)`` checked: a non-empty host name, a port in
    ``[1, 65535]``, a finite timeout in ``(0, MAX_TIMEOUT_S]`` seconds.

    Raises
    ------
    UsageError
        Naming the bad value and what is allowed.
    """
    if not isinstance(host, str) or not host.strip() or len(host) > 253:
        raise UsageError(f"host must be a host name or address, got {str(host)[:80]!r}")
    if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535:
        raise UsageError(f"port must be an integer in [1, 65535], got {str(port)[:40]}")
    try:
        t = float(timeout)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise UsageError(f"timeout must be a number of seconds, got {str(timeout)[:40]!r}"
                         ) from None
    if not (math.isfinite(t) and 0 < t <= MAX_TIMEOUT_S):
        raise UsageError(f"timeout must be a number of seconds in (0, {MAX_TIMEOUT_S:g}], "
                         f"got {timeout!r}")
    return host, port, t


class Link(Protocol):
    """A GCS connection (module docstring)."""

    @property
    def name(self) -> str:
        """What the link is (``"built-in GCS client"``, ``"PIPython 2.11.0.6"``)."""
        ...

    def command(self, text: str) -> None:
        """Send a command; raise :class:`GCSError` if the controller reports one."""
        ...

    def query(self, text: str) -> str:
        """Send a query and return its reply text."""
        ...

    def read_record(self, tables: list[int], start: int, n: int
                    ) -> tuple[dict[str, str], np.ndarray]:
        """``DRR? start n tables``: header and ``(points, tables)`` data."""
        ...

    def close(self) -> None:
        """Close the connection."""
        ...


class SocketLink:
    """The built-in client: GCS over TCP (module docstring).

    Parameters
    ----------
    host : str
        Controller address.
    port : int, default 50000
        TCP port.
    timeout : float, default 5
        Seconds to wait for a connection, and for a reply (its deadline: module
        docstring).

    Raises
    ------
    UsageError
        For a bad host, port or timeout (:func:`check_address`).
    DeviceConnectionError
        If no connection can be made.
    """

    name = "built-in GCS client"

    def __init__(self, host: str, port: int = 50000, timeout: float = 5.0) -> None:
        host, port, timeout = check_address(host, port, timeout)
        self.host, self.port, self.timeout = host, port, timeout
        try:
            self._sock = socket.create_connection((host, port), timeout=timeout)
        except OSError as exc:
            raise DeviceConnectionError(f"cannot connect to {host}:{port}: "
                                        f"{exc.strerror or exc}") from None
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._buf = bytearray()
        self._scanned = 0  # bytes of _buf scanned for a reply's end (none there)
        self._closed = False
        self._why = ""  # why the link closed itself
        self._stale = False  # a reply may still be on its way (after a timeout)

    def _send(self, text: str) -> None:
        if self._stale:
            self._drain()
        if self._closed:
            raise DeviceConnectionError(f"the connection to {self.host}:{self.port} is "
                                        f"closed{self._why}")
        try:
            self._sock.sendall(text.encode("ascii"))
        except OSError as exc:
            self._closed = True
            raise DeviceConnectionError(f"connection to {self.host}:{self.port} lost while "
                                        f"sending {text.split()[0]!r}: {exc}") from None

    def _drain(self) -> None:
        """After a timeout or an interrupted read, drop what still arrives, until the
        line is quiet for a moment, so that the next reply is the next command's."""
        self._buf = bytearray()
        self._scanned = 0
        self._stale = False
        end = time.monotonic() + DRAIN_MAX_S
        self._sock.settimeout(DRAIN_S)
        try:
            while self._sock.recv(1 << 16):
                if time.monotonic() > end:  # it never goes quiet: give the link up
                    self._why = (f" (the controller kept sending for {DRAIN_MAX_S:g} s "
                                 "after a reply timed out)")
                    self.close()
                    return
            self._closed = True  # the peer closed it
        except TimeoutError:
            pass
        except OSError:
            self._closed = True

    def _reply(self, what: str) -> str:
        """Read one reply (up to LF not preceded by a space)."""
        try:
            return self._read_reply(what)
        except BaseException:  # a timeout, Ctrl-C: the rest may come later
            self._stale = True
            raise

    def _read_reply(self, what: str) -> str:
        start = time.monotonic()
        while True:
            end = gcs.reply_end(self._buf, self._scanned)
            if end >= 0:
                out = bytes(self._buf[:end + 1])
                del self._buf[:end + 1]
                self._scanned = 0
                return out.decode("ascii", "replace")
            self._scanned = len(self._buf)
            if len(self._buf) > MAX_REPLY:
                raise DeviceError(f"the answer to {what!r} from {self.host}:{self.port} "
                                  f"exceeds {MAX_REPLY} bytes without its end")
            now = time.monotonic()
            left = reply_deadline(start, self.timeout, len(self._buf)) - now
            if left <= 0:
                got = f" ({len(self._buf)} bytes of it came)" if self._buf else ""
                raise DeviceTimeoutError(f"no complete answer to {what!r} from {self.host}:"
                                         f"{self.port} within {now - start:.3g} s (timeout "
                                         f"{self.timeout:g} s){got}")
            self._sock.settimeout(left)
            try:
                data = self._sock.recv(1 << 16)
            except TimeoutError:
                continue
            except OSError as exc:
                self._closed = True
                raise DeviceConnectionError(f"connection to {self.host}:{self.port} lost "
                                            f"waiting for {what!r}: {exc}") from None
            if not data:
                self._closed = True
                raise DeviceConnectionError(f"the controller at {self.host}:{self.port} "
                                            f"closed the connection (waiting for {what!r})")
            self._buf += data

    def _check(self, text: str) -> None:
        self._send("ERR?\n")
        reply = self._reply("ERR?").strip()
        try:
            code = int(reply)
        except ValueError:
            self._stale = True  # a late answer: drain before the next command
            raise DeviceError(f"unexpected answer to 'ERR?' after {text!r}: "
                              f"{reply!r}") from None
        if code:
            raise GCSError(code, text, gcs.ERROR_TEXT.get(code, ""))

    def command(self, text: str) -> None:
        """Send a command and check the error state (:class:`Link`)."""
        self._send(text.rstrip("\n") + "\n")
        self._check(text)

    def query(self, text: str) -> str:
        """Send a query and return its reply (:class:`Link`)."""
        self._send(text.rstrip("\n") + "\n")
        try:
            reply = self._reply(text)
        except DeviceTimeoutError:
            # a failing query is not answered, and its error code says why; a late
            # answer is drained first (the next send does), so ERR? gets ERR?'s
            try:
                self._check(text)
            except DeviceConnectionError:  # the drain gave the link up: the timeout
                pass  # says why
            raise
        self._check(text)
        return reply

    def read_record(self, tables: list[int], start: int, n: int
                    ) -> tuple[dict[str, str], np.ndarray]:
        """``DRR?`` (:class:`Link`)."""
        text = f"DRR? {start} {n} " + " ".join(str(t) for t in tables)
        return gcs.parse_array(self.query(text), text)

    def close(self) -> None:
        """Close the socket."""
        self._closed = True
        try:
            self._sock.close()
        except OSError:
            pass


def pipython_available() -> bool:
    """Whether PIPython can be imported (without importing it)."""
    return importlib.util.find_spec("pipython") is not None


def connect(host: str, port: int = 50000, *, timeout: float = 5.0,
            client: Literal["auto", "builtin", "pipython"] = "auto") -> Link:
    """A :class:`Link` to the controller at ``host:port``.

    Parameters
    ----------
    host : str
        Address.
    port : int, default 50000
        Port.
    timeout : float, default 5
        Seconds.
    client : {"auto", "builtin", "pipython"}, default "auto"
        PIPython if importable (``"auto"``), or the one named.

    Raises
    ------
    UsageError
        For an unknown ``client``, or ``"pipython"`` without PIPython; a bad host, port
        or timeout (:func:`check_address`).
    DeviceConnectionError
        If the controller is unreachable or closes the connection at once (another
        client is connected).
    """
    if client not in ("auto", "builtin", "pipython"):
        raise UsageError(f"client must be 'auto', 'builtin' or 'pipython', got {client!r}")
    host, port, timeout = check_address(host, port, timeout)
    use_pi = client == "pipython" or (client == "auto" and pipython_available())
    link: Link
    if use_pi:
        from piezodob.hw.pipython_link import PIPythonLink

        link = PIPythonLink(host, port, timeout)
    else:
        link = SocketLink(host, port, timeout)
    try:
        link.query("*IDN?")
    except DeviceConnectionError as exc:
        link.close()
        raise DeviceConnectionError(f"{exc}; is another client connected?") from None
    return link
