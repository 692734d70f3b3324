"""The GCS link to a controller: PI's PIPython when it is installed, else a small
built-in client for the same DLL-free TCP path (``PISocket``).

Both implement :class:`Link`, three calls that the workflows build on:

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
"""

from __future__ import annotations

import importlib.util
import socket
import time
from typing import Any, Literal, Protocol

import numpy as np

from piezodob.errors import (
    DeviceConnectionError,
    DeviceError,
    DeviceTimeoutError,
    GCSError,
    UsageError,
)
from piezodob.hw import gcs

__all__ = ["Link", "PIPythonLink", "SocketLink", "connect", "pipython_available"]

#: Seconds of quiet that end the draining of a link that lost step.
DRAIN_S = 0.2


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
        Seconds to wait for a connection or for each part of a reply.

    Raises
    ------
    DeviceConnectionError
        If no connection can be made.
    """

    name = "built-in GCS client"

    def __init__(self, host: str, port: int = 50000, timeout: float = 5.0) -> None:
        self.host, self.port, self.timeout = host, port, float(timeout)
        try:
            self._sock = socket.create_connection((host, port), timeout=timeout)
        except OSError as exc:
            raise DeviceConnectionError(f"cannot connect to {host}:{port}: "
                                        f"{exc.strerror or exc}") from None
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._buf = b""
        self._closed = False
        self._stale = False  # a reply may still be on its way (after a timeout)

    def _send(self, text: str) -> None:
        if self._closed:
            raise DeviceConnectionError(f"the connection to {self.host}:{self.port} is "
                                        "closed")
        if self._stale:
            self._drain()
        try:
            self._sock.sendall(text.encode("ascii"))
        except OSError as exc:
            self._closed = True
            raise DeviceConnectionError(f"connection to {self.host}:{self.port} lost while "
                                        f"sending {text.split()[0]!r}: {exc}") from None

    def _drain(self) -> None:
        """After a timeout or an interrupted read, drop what still arrives, until the
        line is quiet for a moment, so that the next reply is the next command's."""
        self._buf = b""
        self._sock.settimeout(DRAIN_S)
        try:
            while self._sock.recv(1 << 16):
                pass
            self._closed = True  # the peer closed it
        except TimeoutError:
            pass
        except OSError:
            self._closed = True
        self._stale = False

    def _reply(self, what: str) -> str:
        """Read one reply (up to LF not preceded by a space)."""
        try:
            return self._read_reply(what)
        except BaseException:  # a timeout, Ctrl-C: the rest may come later
            self._stale = True
            raise

    def _read_reply(self, what: str) -> str:
        deadline = time.monotonic() + self.timeout
        while True:
            end = gcs.reply_end(self._buf)
            if end >= 0:
                out, self._buf = self._buf[:end + 1], self._buf[end + 1:]
                return out.decode("ascii", "replace")
            left = deadline - time.monotonic()
            if left <= 0:
                raise DeviceTimeoutError(f"no answer to {what!r} from {self.host}:"
                                         f"{self.port} within {self.timeout:g} s")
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
            deadline = time.monotonic() + self.timeout  # data came: the clock restarts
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
            self._check(text)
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


class PIPythonLink:
    """:class:`Link` through PIPython's ``GCSDevice`` on a ``PISocket`` gateway.

    Parameters
    ----------
    host, port, timeout
        As :class:`SocketLink`.
    """

    def __init__(self, host: str, port: int = 50000, timeout: float = 5.0) -> None:
        try:
            import pipython
            from pipython import GCSDevice
            from pipython.pidevice.interfaces.pisocket import PISocket
        except ImportError as exc:
            raise UsageError(f"PIPython is not importable ({exc}); install it with "
                             "pip install 'piezodob[pi]' or use the built-in client") from None
        self.host, self.port = host, port
        try:
            gateway = PISocket(host=host, port=port)
            gateway.settimeout(int(timeout * 1000))
            self._gateway: Any = gateway
            self._dev: Any = GCSDevice(gateway=gateway)
        except Exception as exc:  # PIPython raises its own types
            raise DeviceConnectionError(f"PIPython cannot connect to {host}:{port}: "
                                        f"{exc}") from None
        self._version = getattr(pipython, "__version__", "")

    @property
    def name(self) -> str:
        """``"PIPython <version>"``."""
        return f"PIPython {self._version}".strip()

    def _call(self, text: str, fn: Any, *args: Any) -> Any:
        try:
            return fn(*args)
        except Exception as exc:  # translate PIPython's GCSError
            code = getattr(exc, "val", None)
            if isinstance(code, int) and code > 0:
                raise GCSError(code, text, gcs.ERROR_TEXT.get(code, "")) from None
            if isinstance(code, int) and code == -7:  # PIPython's COM timeout
                # a failing query is not answered: its code is pending; fetch it
                pending = self._pending_error()
                if pending:
                    raise GCSError(pending, text, gcs.ERROR_TEXT.get(pending, "")) from None
                raise DeviceTimeoutError(f"no answer to {text!r} (PIPython)") from None
            raise DeviceConnectionError(f"PIPython: {text!r} failed: {exc}") from None

    def _pending_error(self) -> int:
        try:
            return int(self._dev.qERR())
        except Exception:  # the link is gone too: the caller reports the timeout
            return 0

    def command(self, text: str) -> None:
        """:class:`Link`."""
        self._call(text, self._dev.send, text)

    def query(self, text: str) -> str:
        """:class:`Link`."""
        return str(self._call(text, self._dev.read, text))

    def read_record(self, tables: list[int], start: int, n: int
                    ) -> tuple[dict[str, str], np.ndarray]:
        """:class:`Link`, through ``qDRR`` and its background reader."""
        text = f"DRR? {start} {n} " + " ".join(str(t) for t in tables)
        header = self._call(text, self._dev.qDRR, tables, start, n)

        def wait() -> Any:
            while self._dev.bufstate is not True:
                time.sleep(0.01)
            return self._dev.bufdata

        data = np.array(self._call(text, wait), dtype=np.float64).T
        return {str(k): str(v) for k, v in dict(header).items()}, data.reshape(-1, len(tables))

    def close(self) -> None:
        """:class:`Link`: closes the socket (``GCSDevice.CloseConnection`` would not:
        it is the DLL's)."""
        for close in (self._dev.close, self._gateway.close):
            try:
                close()
            except Exception:  # closing a dead link is not an error
                pass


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
        For an unknown ``client``, or ``"pipython"`` without PIPython.
    DeviceConnectionError
        If the controller is unreachable or closes the connection at once (another
        client is connected).
    """
    if client not in ("auto", "builtin", "pipython"):
        raise UsageError(f"client must be 'auto', 'builtin' or 'pipython', got {client!r}")
    use_pi = client == "pipython" or (client == "auto" and pipython_available())
    link: Link = PIPythonLink(host, port, timeout) if use_pi else SocketLink(host, port,
                                                                            timeout)
    try:
        link.query("*IDN?")
    except DeviceConnectionError as exc:
        link.close()
        raise DeviceConnectionError(f"{exc}; is another client connected?") from None
    return link
