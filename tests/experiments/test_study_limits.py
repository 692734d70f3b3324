"""Studies refuse what they cannot do and stop when told.

Ctrl-C (SIGINT) stops ``tune`` and ``montecarlo`` promptly with exit 130, also when the
command was started with SIGINT ignored (a background job of a non-interactive
shell), and a Monte Carlo store stays resumable; ``--n`` is refused by a memory
estimate before anything runs; a malformed ``--dask`` address, and a peer that is not
a Dask scheduler, are one-line refusals; a result store whose files do not match its
manifest is refused with the file named; batches in flight are bounded.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from piezodob.cli import main
from piezodob.studies.mcstore import MANIFEST, ResultStore, StoreError
from piezodob.studies.montecarlo import MonteCarloError

SRC = str(Path(__file__).resolve().parents[2] / "src")


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": os.pathsep.join([SRC, os.environ.get("PYTHONPATH",
                                                                             "")])}


def _ignore_sigint() -> None:  # what a non-interactive shell does to a background job
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _interrupt_until_exit(proc: subprocess.Popen[str], limit: float) -> int | None:
    """SIGINT every 0.5 s (a user pressing Ctrl-C) until ``proc`` ends or ``limit``
    seconds pass; its exit code, or None if it is still running."""
    deadline = time.monotonic() + limit
    while time.monotonic() < deadline:
        proc.send_signal(signal.SIGINT)
        try:
            return proc.wait(timeout=0.5)
        except subprocess.TimeoutExpired:
            continue
    return None


def _stop(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()


def test_tune_started_with_sigint_ignored_stops_on_sigint(tmp_path: Path) -> None:
    """Before: the inherited SIG_IGN was kept and the tune ran to its end."""
    out = tmp_path / "tune"
    proc = subprocess.Popen(
        [sys.executable, "-m", "piezodob.cli", "tune", "sine", "--controller", "smc1",
         "--quick", "--budget", "100000", "--out", str(out)], env=_env(), text=True,
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, preexec_fn=_ignore_sigint,
        start_new_session=True)
    try:
        time.sleep(1.0)
        rc = _interrupt_until_exit(proc, 90.0)
        assert rc == 130, rc
        assert proc.stderr is not None and "interrupted" in proc.stderr.read()
    finally:
        _stop(proc)
    assert not out.exists() or not any(out.iterdir())  # nothing half-written


def test_montecarlo_stops_within_its_batch_on_sigint(tmp_path: Path) -> None:
    """A batch of 2000 runs (seconds of work) and a worker still building its setup:
    SIGINT ends the command at once, the store resumable (before: it waited for the
    batch in flight and every queued one was a future)."""
    out = tmp_path / "mc"
    proc = subprocess.Popen(
        [sys.executable, "-m", "piezodob.cli", "montecarlo", "sine", "--controller", "ff",
         "--n", "4000", "--batch", "2000", "--spread", "default", "--workers", "1",
         "--out", str(out)], env=_env(), text=True, stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while not (out / MANIFEST).is_file() and proc.poll() is None:
            assert time.monotonic() < deadline, "the store was never opened"
            time.sleep(0.05)
        time.sleep(1.0)  # the worker process is starting or building its setup
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=10.0)  # the batch alone is longer than that
        assert rc == 130
        assert proc.stderr is not None
        err = proc.stderr.read()
        assert "interrupted" in err and "--resume" in err, err
    finally:
        _stop(proc)
    manifest = json.loads((out / MANIFEST).read_text())
    assert manifest["finished"] == []
    assert [p for p in (out / "samples").iterdir() if not p.name.startswith(".")] == []


def test_n_is_refused_by_a_memory_estimate(tmp_path: Path, capsys) -> None:
    """Before: a MemoryError after 40 s (every batch index listed and queued)."""
    assert main(["montecarlo", "sine", "--controller", "ff", "--n", str(10**12), "--spread",
                 "default", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("piezodob: error: montecarlo: the rows of 1000000000000 runs"), err
    assert "of memory" in err and "--n" in err
    assert not (tmp_path / "o" / MANIFEST).exists()


def test_workers_are_bounded(tmp_path: Path, capsys) -> None:
    """Before: as many processes as asked (each a few hundred MB) were started."""
    from piezodob.studies.montecarlo import max_workers

    n = max_workers() + 1
    assert main(["montecarlo", "sine", "--controller", "ff", "--n", "2", "--spread",
                 "default", "--workers", str(n), "--out", str(tmp_path / "o")]) == 2
    assert f"workers = {n}: at most {n - 1} (4 per CPU" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("args", [["--seed", str(2**63)], ["--seed", str(10**50)]])
def test_montecarlo_seed_range(tmp_path: Path, capsys, args: list[str]) -> None:
    assert main(["montecarlo", "sine", "--controller", "ff", "--n", "2", "--spread",
                 "default", *args, "--out", str(tmp_path / "o")]) == 2
    assert "--seed must be in [0, 2**63 - 1]" in capsys.readouterr().err


# ---- --dask ------------------------------------------------------------------------
@pytest.mark.parametrize("address", ["tcp://127.0.0.1:99999", "tcp://[::1", "tcp://:8786",
                                     "udp://127.0.0.1:8786", "tcp://a b:1", "127.0.0.1"])
def test_malformed_dask_addresses_are_refused(tmp_path: Path, capsys, address: str) -> None:
    """Before: some (a port beyond 65535, an open bracket) were internal errors."""
    assert main(["montecarlo", "sine", "--controller", "ff", "--n", "2", "--spread",
                 "default", "--dask", address, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "expected 'local' or a scheduler address tcp://HOST:PORT" in err[0]
    assert not (tmp_path / "o").exists()


def test_dask_address_forms() -> None:
    from piezodob.studies.montecarlo import parse_dask_address

    assert parse_dask_address("tcp://127.0.0.1:8786") == ("127.0.0.1", 8786)
    assert parse_dask_address("sched.example.org:1") == ("sched.example.org", 1)
    assert parse_dask_address("tcp://[::1]:8786") == ("::1", 8786)


def _listener(reply: bytes | None) -> Iterator[str]:
    srv = socket.create_server(("127.0.0.1", 0))
    conns: list[socket.socket] = []
    stop = threading.Event()

    def serve() -> None:
        srv.settimeout(0.1)
        while not stop.is_set():
            try:
                conn, _ = srv.accept()
            except OSError:
                continue
            conns.append(conn)
            if reply is not None:
                conn.sendall(reply)

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    try:
        yield f"tcp://127.0.0.1:{srv.getsockname()[1]}"
    finally:
        stop.set()
        t.join()
        for c in conns:
            c.close()
        srv.close()


@pytest.fixture
def garbage_peer() -> Iterator[str]:
    """Sends a first frame whose length says 16 EiB (the client would allocate it)."""
    yield from _listener(b"\xff" * 64)


@pytest.fixture
def silent_peer() -> Iterator[str]:
    yield from _listener(None)


def test_a_peer_that_is_not_a_scheduler_is_refused(garbage_peer: str, silent_peer: str,
                                                   tmp_path: Path) -> None:
    """Before: the client tried to allocate what the garbage said, or waited for good."""
    from piezodob.studies.montecarlo import probe_scheduler

    with pytest.raises(MonteCarloError, match=r"is not a Dask scheduler: expected a Dask "
                       r"scheduler's handshake, got a first frame of 18446744073709551615"):
        probe_scheduler(garbage_peer, 2.0)
    t0 = time.monotonic()
    with pytest.raises(MonteCarloError, match=r"is not a Dask scheduler: no handshake within "
                       r"0.3 s"):
        probe_scheduler(silent_peer, 0.3)
    assert time.monotonic() - t0 < 30.0  # bounded (the value is the timeout's)
    from piezodob.experiments.config import load_scenario
    from piezodob.studies.montecarlo import MonteCarloStudy, run_montecarlo
    from piezodob.studies.spread import load_spread

    study = MonteCarloStudy(load_scenario("sine"), "ff", 2, load_spread("default"),
                            quick=True)
    with pytest.raises(MonteCarloError, match="is not a Dask scheduler"):
        run_montecarlo(study, tmp_path / "o", dask=silent_peer, connect_timeout=0.3)
    assert not (tmp_path / "o").exists()  # refused before anything was written
    closed = socket.create_server(("127.0.0.1", 0))
    port = closed.getsockname()[1]
    closed.close()
    with pytest.raises(MonteCarloError, match="cannot reach the Dask scheduler"):
        probe_scheduler(f"tcp://127.0.0.1:{port}", 1.0)


def test_a_real_scheduler_passes_the_probe() -> None:
    from distributed import Scheduler
    from distributed.utils import LoopRunner

    from piezodob.studies.montecarlo import probe_scheduler

    runner = LoopRunner(asynchronous=False)
    runner.start()
    try:
        async def start() -> Scheduler:
            return await Scheduler(host="127.0.0.1", port=0, dashboard=False)

        sched = runner.run_sync(start)
        try:
            probe_scheduler(sched.address, 5.0)
        finally:
            runner.run_sync(sched.close)
    finally:
        runner.stop()


# ---- the store against its manifest ------------------------------------------------
IDENT = {"study": "test", "n": 6, "batch_size": 2}


def _store(root: Path) -> ResultStore:
    store = ResultStore.open(root, IDENT, n_batches=3, resume=False)
    for b in (0, 1):
        store.write_batch(b, {"sample": np.arange(2 * b, 2 * b + 2),
                              "x": np.array([0.5, 1.5]) + b})
    return store


def _manifest(root: Path, **changes: object) -> None:
    m = json.loads((root / MANIFEST).read_text())
    m.update(changes)
    (root / MANIFEST).write_text(json.dumps(m))


def _reopen(root: Path, resume: bool = True) -> ResultStore:
    return ResultStore.open(root, IDENT, n_batches=3, resume=resume)


@pytest.mark.parametrize(("finished", "match"), [
    (2, "key 'finished': expected a list of batch indices in \\[0, 2\\], got 2"),
    (None, "key 'finished': expected a list of batch indices in \\[0, 2\\], got null"),
    ([0, 7], "key 'finished': expected a list of batch indices"),
    (["0"], "key 'finished': expected a list of batch indices"),
    ([0, 0], "a batch is listed twice"),
])
@pytest.mark.parametrize("resume", [True, False])
def test_manifest_fields_are_checked(tmp_path: Path, finished: object, match: str,
                                     resume: bool) -> None:
    """Before: an int or null was a TypeError (internal error)."""
    _store(tmp_path)
    _manifest(tmp_path, finished=finished)
    with pytest.raises(StoreError, match=match) as err:
        _reopen(tmp_path, resume)
    assert str(tmp_path / MANIFEST) in str(err.value)


def test_manifest_n_batches_is_checked(tmp_path: Path) -> None:
    _store(tmp_path)
    _manifest(tmp_path, n_batches="3")
    with pytest.raises(StoreError, match="key 'n_batches': expected this study's 3"):
        _reopen(tmp_path)


def test_files_that_do_not_match_the_manifest_are_refused(tmp_path: Path) -> None:
    """Before: a garbage file was skipped or merged, another batch's rows merged."""
    root = tmp_path / "s"
    samples = root / "samples"
    _store(root)
    assert _reopen(root).finished() == {0, 1}  # a consistent store resumes
    cases: list[tuple[str, bytes | None, str]] = [
        ("batch-000002.parquet", b"garbage, not Parquet", "not a readable batch file"),
        ("batch-000001.parquet", b"garbage, not Parquet", "not a readable batch file"),
        ("batch-000009.parquet", b"", "not a batch file of this study"),
        ("notes.txt", b"hello", "not a batch file of this study"),
        ("batch-000001.parquet", None, "listed as finished in"),
    ]
    for name, content, match in cases:
        saved = {p.name: p.read_bytes() for p in samples.iterdir()}
        path = samples / name
        if content is None:
            path.unlink()
        else:
            path.write_bytes(content)
        with pytest.raises(StoreError, match=match) as err:
            _reopen(root)
        assert str(path) in str(err.value), err.value
        for p in samples.iterdir():
            p.unlink()
        for n, data in saved.items():
            (samples / n).write_bytes(data)
    # a Parquet file of other rows (batch 0's copied as batch 2), or other columns
    pq.write_table(pq.read_table(samples / "batch-000000.parquet"),
                   samples / "batch-000002.parquet")
    with pytest.raises(StoreError, match=r"batch-000002\.parquet: holds samples other than "
                       r"batch 2's \(4 to 5\)"):
        _reopen(root)
    pq.write_table(pa.table({"sample": np.array([4, 5]), "y": np.zeros(2)}),
                   samples / "batch-000002.parquet")
    with pytest.raises(StoreError, match=r"batch-000002\.parquet: its columns \(sample, y\)"):
        _reopen(root)


# ---- batches in flight -------------------------------------------------------------
def test_batches_in_flight_are_bounded(tmp_path: Path, monkeypatch) -> None:
    """Before: every batch was a future from the start."""
    from concurrent.futures import ThreadPoolExecutor

    from piezodob.studies import montecarlo as mc

    seen: list[int] = []
    submit = ThreadPoolExecutor.submit

    def counting(self, fn, *a, **k):  # type: ignore[no-untyped-def]
        fut = submit(self, fn, *a, **k)
        seen.append(sum(not f.done() for f in live) + 1)
        live.append(fut)
        return fut

    live: list = []
    monkeypatch.setattr(ThreadPoolExecutor, "submit", counting)
    monkeypatch.setattr(mc, "run_batch", lambda study, b, threads=1: (b, {
        "sample": np.array([b], dtype=np.int64), "x": np.array([float(b)])}))
    monkeypatch.setattr(mc, "check_spread", lambda study: None)
    monkeypatch.setattr(mc, "summarize", lambda study, cols, **k: {})
    from piezodob.experiments.config import load_scenario
    from piezodob.studies.spread import load_spread

    study = mc.MonteCarloStudy(load_scenario("sine"), "ff", 40, load_spread("default"),
                               batch_size=1, quick=True)
    res = mc.run_montecarlo(study, tmp_path / "o", workers=2, pool="threads")
    assert list(res.columns["sample"]) == list(range(40))
    assert len(seen) == 40 and max(seen) <= mc.IN_FLIGHT_PER_WORKER * 2


# ---- one physical range for gains, the sampling period when a scenario is read --------
@pytest.mark.parametrize("controller", ["pid-ff", "adrc-ff", "smc", "mdob-smc", "adrc1-ff",
                                        "mdob-smc1"])
def test_every_gain_has_one_physical_range_for_every_command(controller: str) -> None:
    """``check_gains`` (scenarios, ``--set``, ``build_controller``) and ``export-c`` refuse
    the same values: beyond the search range widened PHYSICAL_MARGIN times each way."""
    from piezodob.errors import ParameterError
    from piezodob.experiments.gains import PHYSICAL_MARGIN, check_gains, gain_specs
    from piezodob.export.cexport import check_export_gains

    for spec in gain_specs(controller):
        lo, hi = spec.physical_range()
        assert hi == spec.hi * PHYSICAL_MARGIN
        assert lo == (spec.lo / PHYSICAL_MARGIN if spec.lo > 0 else spec.lo * PHYSICAL_MARGIN)
        assert check_gains(controller, {spec.name: hi}, "t") == {spec.name: hi}
        for bad in (hi * 1.01, 1e308):
            for check in (lambda g: check_gains(controller, g, "t"),
                          lambda g: check_export_gains(controller, g)):
                with pytest.raises(ParameterError, match=f"gain '{spec.name}'.*physical range"):
                    check({spec.name: bad})
        if spec.lo > 0:
            with pytest.raises(ParameterError, match="physical range"):
                check_gains(controller, {spec.name: lo / 1.01}, "t")


def test_absurd_gains_and_periods_are_refused_when_the_scenario_is_read(capsys) -> None:
    for arg in ("bench.Ts=1e-9", "bench.Ts=1e-12", "gains.pid-ff.kp=1e308"):
        assert main(["simulate", "sine", "--quick", "--controller", "pid-ff", "--set",
                     arg]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and ("outside" in err), err


def test_a_long_unknown_controller_name_is_echoed_cut_short(tmp_path: Path, capsys) -> None:
    name = "x" * 100_000
    for argv in (["simulate", "sine", "--quick", "--controller", name],
                 ["export-c", "--controller", name, "--set", "kp=1", "--out", str(tmp_path / "o")]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert "unknown controller" in err and len(err) < 400, len(err)
