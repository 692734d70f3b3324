"""A simulated controller on a loopback port for each test that asks for one."""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator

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
