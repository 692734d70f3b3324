"""Requests that would not fit in memory are refused up front, with the estimate
(issue 11, item 5)."""

from __future__ import annotations

import numpy as np
import pytest

from piezodob import _resources
from piezodob._resources import ResourceError, check_memory, format_bytes
from piezodob.control import OpenLoop
from piezodob.hysteresis import fit_pi
from piezodob.plants.piezo import PiezoActuator
from piezodob.sim import MultiSine, simulate


def test_format_and_threshold(monkeypatch: pytest.MonkeyPatch) -> None:
    assert format_bytes(512) == "512 B"
    assert format_bytes(1.5 * 2**30) == "1.5 GiB"
    monkeypatch.setattr(_resources, "available_bytes", lambda: 10 * 2**20)
    check_memory(8 * 2**20, "x")  # exactly the usable fraction is allowed
    with pytest.raises(ResourceError, match="x needs about 8 MiB of memory; 10 MiB is "
                       "available: do less"):
        check_memory(8 * 2**20 + 1, "x", "do less")


def test_small_requests_do_not_ask_the_system(monkeypatch: pytest.MonkeyPatch) -> None:
    """Below ``UNCHECKED_BYTES`` the check costs nothing (a 1-tick ``simulate`` would
    otherwise spend most of its time reading ``/proc/meminfo``)."""
    def refuse() -> int:
        raise AssertionError("available_bytes was read")

    monkeypatch.setattr(_resources, "available_bytes", refuse)
    check_memory(_resources.UNCHECKED_BYTES - 1, "x")
    with pytest.raises(AssertionError):
        check_memory(_resources.UNCHECKED_BYTES, "x")


def test_simulate_and_fit_refuse_before_allocating(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(_resources, "available_bytes", lambda: 10_000_000)  # 10 MB
    ref = MultiSine(0.0, [0.0], [0.0])
    with pytest.raises(ResourceError, match=r"simulate: 100000 ticks with 7 recorded "
                       r"channels needs about"):
        simulate(PiezoActuator(), OpenLoop(np.zeros(3)), ref, 100.0)
    # fewer channels and decimation bring it within the limit
    simulate(PiezoActuator(), OpenLoop(np.zeros(3)), ref, 1.0, record=["x"], decimate=10)
    v = np.sin(np.linspace(0.0, 20.0, 20_000))
    with pytest.raises(ResourceError, match="fit_pi: 20000 samples x 100 operators"):
        fit_pi(v, v, 100)


def test_scenarios_refuse_before_any_work(monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    from piezodob.cli import main

    assert main(["simulate", "sine", "--set", "duration=30000000"]) == 2
    err = capsys.readouterr().err
    assert "needs about" in err and "duration 3e+07 s" in err
    assert main(["simulate", "identification", "--set", "input.cycles=1000000"]) == 2
    assert "identification: 2e+10 samples" in capsys.readouterr().err


def test_time_estimate_and_format() -> None:
    from piezodob._resources import check_time, format_seconds
    from piezodob.hysteresis.identify import FIT_SECONDS_PER_UNIT, fit_seconds

    assert format_seconds(30.0) == "30 s"
    assert format_seconds(450.0) == "7.5 min"
    assert fit_seconds(1000, 9) == FIT_SECONDS_PER_UNIT * 1000 * 100
    check_time(10.0, 10.0, "x", "y")  # exactly the limit is allowed
    check_time(1e9, None, "x", "y")  # no limit
    with pytest.raises(ResourceError, match=r"x would take about 11 s \(estimate; the limit "
                       r"is 10 s\): do less"):
        check_time(11.0, 10.0, "x", "do less")


def test_too_many_operators_are_refused_within_a_second(tmp_path, capsys) -> None:
    """``identify --operators 6001`` ran for minutes; now it is refused at once with the
    estimate (any record long enough to hold 6001 operators exceeds the 60 s limit)."""
    import time

    from piezodob.cli import main

    t = np.linspace(0.0, 3.0, 6001)
    v = 50.0 + 40.0 * np.sin(2 * np.pi * t)
    csv = tmp_path / "rec.csv"
    csv.write_text("v,x\n" + "\n".join(f"{a:.17g},{0.1 * a:.17g}" for a in v) + "\n")
    t0 = time.perf_counter()
    assert main(["identify", str(csv), "--operators", "6001", "--out",
                 str(tmp_path / "m.json")]) == 2
    assert time.perf_counter() - t0 < 1.0
    err = capsys.readouterr().err
    # the command line estimates the initial memory (about 85 more fits): hours
    assert "fit_pi: 6001 samples x 6001 operators would take about 2.07 h" in err
    assert not (tmp_path / "m.json").exists()
    with pytest.raises(ResourceError, match=r"6001 operators would take about 1\.44 min"):
        fit_pi(v, 0.1 * v, 6001)


def _fake_files(monkeypatch: pytest.MonkeyPatch, files: dict[str, bytes]) -> None:
    monkeypatch.setattr(_resources, "_read", lambda path: files.get(path, b""))


def test_the_memory_estimate_respects_the_control_group(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Issue 23: a container's limit counts, not only the machine's free memory: the
    room is ``memory.max - memory.current`` (v2) or ``memory.limit_in_bytes -
    memory.usage_in_bytes`` (v1), at the process's group or, in a cgroup namespace,
    at the mount."""
    gib = 1 << 30
    _fake_files(monkeypatch, {
        "/proc/self/cgroup": b"0::/user.slice/run-1.scope\n",
        "/sys/fs/cgroup/user.slice/run-1.scope/memory.max": b"%d\n" % (2 * gib),
        "/sys/fs/cgroup/user.slice/run-1.scope/memory.current": b"%d\n" % (gib // 2),
        "/proc/meminfo": b"MemTotal: 100 kB\nMemAvailable:   33554432 kB\n",  # 32 GiB
    })
    assert _resources._cgroup_bytes() == 3 * gib // 2
    assert _resources._machine_bytes() == 32 * gib
    assert _resources.available_bytes() == min(3 * gib // 2, _resources._rlimit_bytes())
    _fake_files(monkeypatch, {  # v1, the group's own path not mounted: the mount's
        "/proc/self/cgroup": b"5:devices:/x\n4:memory:/process/abc\n",
        "/sys/fs/cgroup/memory/memory.limit_in_bytes": b"%d\n" % gib,
        "/sys/fs/cgroup/memory/memory.usage_in_bytes": b"%d\n" % (gib // 4)})
    assert _resources._cgroup_bytes() == 3 * gib // 4
    _fake_files(monkeypatch, {  # no limit
        "/proc/self/cgroup": b"0::/\n4:memory:/\n", "/sys/fs/cgroup/memory.max": b"max\n",
        "/sys/fs/cgroup/memory/memory.limit_in_bytes": b"9223372036854771712\n"})
    assert _resources._cgroup_bytes() >= 1 << 62


_UNDER_RLIMIT = """
import resource, sys
from piezodob import _resources
status = open("/proc/self/status").read()
vm = int(status.split("VmSize:")[1].split()[0]) * 1024
resource.setrlimit(resource.RLIMIT_AS, (vm + (300 << 20), resource.RLIM_INFINITY))
room = _resources.available_bytes()
assert (200 << 20) < room <= (300 << 20), room
try:
    _resources.check_memory(1 << 30, "a 1 GiB run")
except _resources.ResourceError as exc:
    print(exc)
"""


def test_the_memory_estimate_respects_the_process_limit() -> None:
    """Issue 23: under ``ulimit -v`` a request beyond the room left in the address space
    is refused from the estimate (it failed with a MemoryError after tens of seconds),
    however much memory the machine has free."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _UNDER_RLIMIT], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "a 1 GiB run needs about 1 GiB of memory; " in out.stdout
    assert "MiB is available" in out.stdout
