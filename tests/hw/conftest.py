"""A simulated controller on a loopback port for each test that asks for one."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from piezodob.experiments.bench import bench_from
from piezodob.hw import gcs
from piezodob.hw.server import SimController
from piezodob.hw.stage import SimulatedStage
from piezodob.sim.components import DAC, Q_LSB

#: the DAC's step over the default bench's amplifier range (16 bits over -20 ... 120 V):
#: a voltage the stage outputs is within half of it of the value asked for
DAC_LSB = float(DAC(bits=16).array(-20.0, 120.0)[Q_LSB])


class Raw:
    """A bare socket to the server: send lines, read replies as bytes arrive."""

    def __init__(self, address: tuple[str, int]) -> None:
        self.sock = socket.create_connection(address, timeout=5)
        self.buf = b""

    def send(self, text: str) -> None:
        self.sock.sendall(text.encode("ascii"))

    def reply(self, timeout: float = 5.0) -> str:
        """One complete reply (LF not preceded by a space)."""
        deadline = time.monotonic() + timeout
        while True:
            j = gcs.reply_end(self.buf)
            if j >= 0:
                out, self.buf = self.buf[: j + 1], self.buf[j + 1:]
                return out.decode("latin-1")
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"no reply; have {self.buf[:200]!r}")
            self.sock.settimeout(left)
            try:
                data = self.sock.recv(1 << 16)
            except TimeoutError:
                continue
            if not data:
                raise ConnectionError("closed")
            self.buf += data

    def ask(self, text: str) -> str:
        self.send(text + "\n")
        return self.reply()

    def silent(self, text: str, wait: float = 0.3) -> bool:
        """Send; True if nothing came back within ``wait``."""
        self.send(text + "\n")
        try:
            self.reply(timeout=wait)
        except TimeoutError:
            return True
        return False

    def err(self) -> int:
        return int(self.ask("ERR?"))

    def close(self) -> None:
        self.sock.close()


def make_server(speed: float = 100.0, **kw: object) -> SimController:
    stage_kw = {k: kw.pop(k) for k in ("servo_time", "safe_voltage", "seed") if k in kw}
    return SimController(SimulatedStage(bench_from({}), **stage_kw), port=0, speed=speed,
                         **kw).start()  # type: ignore[arg-type]


@pytest.fixture
def server() -> Iterator[SimController]:
    srv = make_server()
    yield srv
    srv.stop()


@pytest.fixture
def raw(server: SimController) -> Iterator[Raw]:
    r = Raw(server.address)
    yield r
    r.close()


#: What a fake E-727 answers by default (commands, without "?", get no answer).
FAKE_ANSWERS = {"*IDN?": "fake E-727\n", "ERR?": "0\n", "CSV?": "2.0\n",
                "SPA? 1 0x0E000200": "1 0x0E000200=5e-05\n", "VMI? 1": "1=-20\n",
                "VMA? 1": "1=120\n", "WGO? 1": "1=0\n", "SVO? 1": "1=0\n", "VOL? 1": "1=0\n",
                "WMS? 1": "1=262144\n", "DRL? 1": "1=0\n", "HLP?": "help:\nend\n"}


class FakeController:
    """A listener on a loopback port that serves one connection: each line is answered
    with ``answers[line]`` (else :data:`FAKE_ANSWERS`, else nothing), each reply
    ``drip`` seconds per byte; the line ``stream[0]`` is answered with ``stream[1]``
    sent again and again, ``stream[2]`` seconds apart (a reply that never ends); it
    gives up after ``max_s`` seconds (bounded in time, whatever the client does)."""

    def __init__(self, answers: dict[str, str] | None = None, *, drip: float = 0.0,
                 max_s: float = 5.0, stream: tuple[str, bytes, float] | None = None
                 ) -> None:
        self.answers = {**FAKE_ANSWERS, **(answers or {})}
        self.drip, self.max_s, self.stream = drip, max_s, stream
        self.streamed = 0  # bytes of the endless reply sent
        self.lines: list[str] = []
        self._listener = socket.create_server(("127.0.0.1", 0))
        self._listener.settimeout(max_s)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    @property
    def address(self) -> tuple[str, int]:
        host, port = self._listener.getsockname()[:2]
        return str(host), int(port)

    def _serve(self) -> None:
        end = time.monotonic() + self.max_s
        try:
            conn, _ = self._listener.accept()
        except OSError:
            return
        conn.settimeout(0.05)
        buf = b""
        try:
            while not self._stop.is_set() and time.monotonic() < end:
                try:
                    data = conn.recv(4096)
                except TimeoutError:
                    continue
                if not data:
                    return
                buf += data
                while b"\n" in buf:
                    raw, buf = buf.split(b"\n", 1)
                    line = raw.decode("ascii", "replace").strip()
                    self.lines.append(line)
                    if self.stream is not None and line == self.stream[0]:
                        self._endless(conn, end)
                        return
                    reply = self.answers.get(line)
                    if reply is None:
                        continue
                    if not self.drip:
                        conn.sendall(reply.encode("ascii"))
                        continue
                    for b in reply.encode("ascii"):
                        if self._stop.is_set() or time.monotonic() > end:
                            return
                        conn.sendall(bytes([b]))
                        time.sleep(self.drip)
        except OSError:
            pass
        finally:
            conn.close()

    def _endless(self, conn: socket.socket, end: float) -> None:
        assert self.stream is not None
        _, chunk, pause = self.stream
        conn.settimeout(1.0)
        while not self._stop.is_set() and time.monotonic() < end:
            try:
                conn.sendall(chunk)
            except TimeoutError:  # the client stopped reading
                continue
            self.streamed += len(chunk)
            if pause:
                time.sleep(pause)

    def close(self) -> None:
        self._stop.set()
        self._listener.close()
        self._thread.join(timeout=self.max_s + 1)


@pytest.fixture
def fake_factory() -> Iterator[Callable[..., FakeController]]:
    """Make fake controllers (each closed at the end of the test)."""
    made: list[FakeController] = []

    def make(answers: dict[str, str] | None = None, **kw: Any) -> FakeController:
        made.append(FakeController(answers, **kw))
        return made[-1]

    yield make
    for f in made:
        f.close()
