"""The GCS link through PI's PIPython (``GCSDevice`` on its ``PISocket`` gateway), with
the reply deadline of :mod:`piezodob.hw.client` and a close that leaves nothing for
PIPython's destructor to fail on.

PIPython is proprietary and optional (``pip install piezodob[pi]``); it is imported
only when a link is made.  Three things of PIPython's the link works around, through
PIPython's own classes: a ``PISocket`` closed twice (``GCSDevice``'s destructor closes
it again) raises ``OSError``; its flush spins for good on a controller that hangs up
at once; and ``GCSDevice`` registers a callback with every PIPython gateway of the
process, which only its exit removes.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from piezodob.errors import (
    DeviceConnectionError,
    DeviceError,
    DeviceTimeoutError,
    GCSError,
    UsageError,
)
from piezodob.hw import gcs
from piezodob.hw.client import DRAIN_MAX_S, DRAIN_S, MAX_REPLY, check_address, reply_deadline

__all__ = ["PIPythonLink"]


def _deadline_socket(base: Any, host: str, port: int, timeout: float) -> Any:
    """PIPython's ``PISocket`` (``base``) for ``host:port``, not connected yet, with the
    reply deadline of the module docstring on every read and a close that may be
    called twice (``GCSDevice``'s destructor closes its gateway again)."""

    class DeadlineSocket(base):
        """``PISocket`` with a deadline for each whole reply (module docstring)."""

        def __init__(self) -> None:
            self.deadline_timeout = timeout
            self.expired = ""  # why the last reply ran out of time, if it did
            self._start = time.monotonic()
            self._got = 0
            super().__init__(host=host, port=port, autoconnect=False)
            self.settimeout(math.ceil(timeout * 1000))

        def send(self, msg: str) -> None:
            self._start, self._got, self.expired = time.monotonic(), 0, ""
            super().send(msg)

        def read(self) -> str:
            data = str(super().read())
            self._got += len(data)
            if self._got > MAX_REPLY:
                self.expired = f"an answer of more than {MAX_REPLY} bytes without its end"
                raise DeviceError(f"PIPython: {self.expired} from {host}:{port}")
            now = time.monotonic()
            # without any byte, PIPython's own timeout ends the wait (its callers, such
            # as getparam, expect that one); a trickle resets it, the deadline not, and
            # a stream that never pauses is cut by it too (checked on every read)
            if self._got and now > reply_deadline(self._start, timeout, self._got):
                self.expired = (f"no complete answer from {host}:{port} within "
                                f"{now - self._start:.3g} s (timeout {timeout:g} s)")
                raise DeviceTimeoutError(f"PIPython: {self.expired}")
            return data

        def flush(self) -> None:
            # PISocket's own loops until a read fails, and a closed peer's never does:
            # it would spin for good on a controller that closes the connection at once
            end = time.monotonic() + DRAIN_MAX_S
            while super().read():  # "": nothing now, or the peer closed
                if time.monotonic() > end:
                    raise DeviceConnectionError(f"PIPython: {host}:{port} keeps sending "
                                                "without being asked")

        def drain(self) -> bool:
            """Drop what still arrives until the line is quiet for :data:`DRAIN_S`
            (at most :data:`DRAIN_MAX_S`); whether it went quiet."""
            end = quiet = time.monotonic()
            end += DRAIN_MAX_S
            while (now := time.monotonic()) < end:
                if super().read():
                    quiet = now
                elif now - quiet >= DRAIN_S:
                    return True
                else:
                    time.sleep(0.005)
            return False

        def close(self) -> None:
            if self.connected:
                try:
                    super().close()
                except OSError:  # its shutdown, of a link the peer has cut already
                    pass

        def unload(self) -> None:
            self.close()

    return DeadlineSocket()


class PIPythonLink:
    """:class:`Link` through PIPython's ``GCSDevice`` on its ``PISocket`` gateway (with
    the reply deadline of the module docstring).

    Parameters
    ----------
    host, port, timeout
        As :class:`SocketLink`.
    """

    def __init__(self, host: str, port: int = 50000, timeout: float = 5.0) -> None:
        host, port, timeout = check_address(host, port, timeout)
        try:
            import pipython
            from pipython import GCSDevice
            from pipython.pidevice.interfaces.pisocket import PISocket
        except ImportError as exc:
            raise UsageError(f"PIPython is not importable ({exc}); install it with "
                             "pip install 'piezodob[pi]' or use the built-in client") from None
        self.host, self.port = host, port
        self._closed = False
        self._stale = False
        # the device first, on the gateway not yet connected: GCSDevice registers a
        # callback with every PIPython gateway of the process, which its exit
        # unregisters; were the connection (and the device's first queries, which
        # the callback sends) to fail inside its constructor, the callback would stay
        # and act on the next connection made
        self._gateway: Any = _deadline_socket(PISocket, host, port, timeout)
        self._dev: Any = GCSDevice(gateway=self._gateway)
        try:
            self._gateway.ConnectTCPIP(host, port)
        except Exception as exc:  # PIPython raises its own types
            self._closed = True
            try:
                self._dev.__exit__(None, None, None)
            except Exception:
                pass
            if isinstance(exc, DeviceError):  # the deadline ran out
                raise
            raise DeviceConnectionError(f"PIPython cannot connect to {host}:{port}: "
                                        f"{exc}") from None
        self._version = getattr(pipython, "__version__", "")

    @property
    def name(self) -> str:
        """``"PIPython <version>"``."""
        return f"PIPython {self._version}".strip()

    @property
    def device(self) -> Any:
        """PIPython's ``GCSDevice`` of the link, for PIPython's own helpers
        (``pitools``, ``datarectools``); :meth:`close` closes it."""
        return self._dev

    def _call(self, text: str, fn: Any, *args: Any) -> Any:
        if self._stale:  # an interrupted call's answer may still come: drop it first
            self._stale = False
            if not self._gateway.drain():
                self.close()
        if self._closed:
            raise DeviceConnectionError(f"the connection to {self.host}:{self.port} is "
                                        "closed")
        try:
            return fn(*args)
        except BaseException as exc:  # translate PIPython's GCSError
            if not isinstance(exc, Exception):  # Ctrl-C in the middle of a reply
                self._stale = True
                raise
            code = getattr(exc, "val", None)
            expired = self._gateway.expired
            if expired or (isinstance(code, int) and code == -7):  # -7: its COM timeout
                self._gateway.expired = ""
                if not self._gateway.drain():  # a late answer that never ends
                    self.close()
                    raise DeviceTimeoutError(f"{expired or 'no answer'} to {text!r}; the "
                                             "controller kept sending, the connection "
                                             "is closed") from None
                # a failing query is not answered: its code is pending; fetch it
                pending = self._pending_error()
                if pending:
                    raise GCSError(pending, text, gcs.ERROR_TEXT.get(pending, "")) from None
                raise DeviceTimeoutError(f"{expired or 'no answer'} to {text!r} "
                                         "(PIPython)") from None
            if isinstance(exc, DeviceError):
                raise
            if isinstance(code, int) and code > 0:
                raise GCSError(code, text, gcs.ERROR_TEXT.get(code, "")) from None
            raise DeviceConnectionError(f"PIPython: {text!r} failed: "
                                        f"{str(exc).splitlines()[0] if str(exc) else exc!r}"
                                        ) from None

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
        """:class:`Link`, through ``qDRR`` and its background reader (its reads have
        the deadline of the request)."""
        text = f"DRR? {start} {n} " + " ".join(str(t) for t in tables)
        header = self._call(text, self._dev.qDRR, tables, start, n)

        def wait() -> Any:
            while self._dev.bufstate is not True:
                time.sleep(0.01)
            return self._dev.bufdata

        raw = self._call(text, wait)
        try:
            data = np.array(raw, dtype=np.float64).T
        except (TypeError, ValueError):
            raise DeviceError(f"unexpected reply to {text!r}: the data columns are not "
                              "numbers of one length") from None
        if data.size and (data.ndim != 2 or data.shape[1] != len(tables)):
            raise DeviceError(f"unexpected reply to {text!r}: {len(tables)} columns "
                              "expected")
        return {str(k): str(v) for k, v in dict(header).items()}, data.reshape(-1, len(tables))

    def close(self) -> None:
        """:class:`Link`: PIPython's own close (``GCSDevice`` as a context manager:
        its callback unregistered, the device and its socket closed); the device's
        destructor, which closes them again, then finds nothing to fail on."""
        if self._closed:
            return
        self._closed = True
        try:
            self._dev.__exit__(None, None, None)
        except Exception:  # closing a dead link is not an error
            pass
        self._gateway.close()
