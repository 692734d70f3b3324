"""Monte Carlo studies: N closed-loop runs on plants and benches drawn from a spread.

A study (:class:`MonteCarloStudy`) is a tracking scenario, a controller with its gains,
a :class:`~piezodob.studies.spread.Spread`, a seed and ``N``.  Sample ``i`` (its
:class:`~piezodob.studies.evaluate.Variant` and noise seed) is computed from the
seed and ``i`` alone (:meth:`Spread.sample`), so the results never depend on the batch
size, the pool or the workers.

The samples run in batches of ``batch_size`` consecutive indices, each one
:func:`~piezodob.studies.evaluate.evaluate` call (0.1–1 s of work), on

* a local process pool (default; ``pool="processes"``, ``workers`` processes, each
  running its batches on one thread with single-threaded BLAS);
* in-process threads (``pool="threads"``; ``workers=1`` runs serially in the calling
  thread);
* Dask distributed (``dask="local"`` starts a ``LocalCluster`` of ``workers`` processes
  with one thread each, bound to 127.0.0.1; ``dask="tcp://host:8786"`` uses a running
  scheduler), with ``client.map`` over the batches and ``as_completed``.

Each worker builds the scenario's :class:`~piezodob.studies.evaluate.TrackingSetup`
(identification included) once and keeps it in a small per-process cache keyed by the
scenario's content (:func:`worker_setup`); the tasks carry only the study description.
Finished batches are written by the calling process, one Parquet file each, to the
store (:mod:`piezodob.studies.mcstore`) as they complete; ``resume=True`` skips the
finished ones, so an interrupted study loses at most the batches in flight.

Row ``i`` of the store is exactly what ``piezodob simulate SCENARIO --controller NAME
--spread SPREAD --seed S --sample i`` prints (:func:`sample_metrics`).
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import hashlib
import itertools
import json
import logging
import math
import multiprocessing
import os
import re
import signal
import time
from collections.abc import Callable, Iterator, Mapping
from concurrent.futures import (
    FIRST_COMPLETED,
    Executor,
    Future,
    ProcessPoolExecutor,
    ThreadPoolExecutor,
)
from concurrent.futures import wait as _futures_wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, cast

import numpy as np

from piezodob._io import directory_lock
from piezodob._validation import describe as _show
from piezodob.errors import ParameterError, PiezodobError
from piezodob.experiments.config import Scenario, parse_scenario
from piezodob.studies.evaluate import TrackingSetup, evaluate
from piezodob.studies.mcstore import ResultStore
from piezodob.studies.spread import Sample, Spread

__all__ = [
    "METRICS",
    "MonteCarloError",
    "MonteCarloResult",
    "MonteCarloStudy",
    "check_rows_memory",
    "check_spread",
    "default_batch_size",
    "max_workers",
    "parse_dask_address",
    "probe_scheduler",
    "rerun_command",
    "run_batch",
    "run_montecarlo",
    "sample_metrics",
    "scenario_fingerprint",
    "summarize",
    "worker_setup",
]

#: per-run metric columns of the store (SI units) and their summary names
METRICS = {"rms_error_m": ("rms_error_um", 1e6), "max_error_m": ("max_error_um", 1e6),
           "rms_voltage_rate_v_per_s": ("rms_voltage_rate_v_per_s", 1.0),
           "saturated_ticks": ("saturated_ticks", 1.0)}
_PARAM_COLUMNS = ("m", "c", "k", "hysteresis", "creep", "noise")
#: seconds of work a default batch aims at, and the steps/s assumed for it (one core)
_BATCH_SECONDS = 0.3
_STEPS_PER_S = 3.0e6
_RUN_OVERHEAD_S = 1.0e-3  # building a run's plant matrices, controller, noise
CONNECT_TIMEOUT_S = 3.0
_WORST = 10
#: largest study seed (the manifest, the summary and the re-run commands keep it as a
#: 64-bit integer)
MAX_SEED = 2**63 - 1
#: batches queued per worker at a time (the others are submitted as these finish)
IN_FLIGHT_PER_WORKER = 2

Progress = Callable[[str], None]


class MonteCarloError(ParameterError):
    """A Monte Carlo study cannot be set up or run as asked (one-line message)."""


@dataclass(frozen=True, eq=False)
class MonteCarloStudy:
    """What a Monte Carlo study computes (the store's identity).

    Parameters
    ----------
    scenario : Scenario
        A tracking scenario.
    controller : str
        Controller name (:data:`piezodob.experiments.registry.CONTROLLERS`).
    n : int
        Number of samples, >= 1.
    spread : Spread
        How the plant and bench vary.
    seed : int, default 0
        The study's seed, >= 0.
    batch_size : int, optional
        Samples per batch (default :func:`default_batch_size`).
    quick : bool, default False
        The scenario's shortened form.
    gains : mapping, optional
        Gains over the scenario's (passed to ``TrackingSetup.controller``).
    """

    scenario: Scenario
    controller: str
    n: int
    spread: Spread
    seed: int = 0
    batch_size: int | None = None
    quick: bool = False
    gains: Mapping[str, float] | None = None
    _timed: dict[str, Any] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        from piezodob.experiments.registry import CONTROLLERS

        if not isinstance(self.scenario, Scenario):
            raise MonteCarloError(f"scenario must be a Scenario, got {_show(self.scenario)}")
        if self.scenario.kind != "tracking":
            raise MonteCarloError(f"{self.scenario.source}: Monte Carlo needs a tracking "
                                  f"scenario, got kind {self.scenario.kind!r}")
        if self.controller not in CONTROLLERS:
            raise MonteCarloError(f"unknown controller {_show(self.controller)}; known: "
                                  f"{', '.join(CONTROLLERS)}")
        for name, lo in (("n", 1), ("seed", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < lo:
                raise MonteCarloError(f"{name} must be an integer >= {lo}, got {_show(v)}")
        if self.seed > MAX_SEED:
            raise MonteCarloError(f"seed must be an integer in [0, 2**63 - 1], got "
                                  f"{_show(self.seed)}")
        if not isinstance(self.spread, Spread):
            raise MonteCarloError(f"spread must be a Spread, got {_show(self.spread)}")
        object.__setattr__(self, "_timed", self.scenario.timed(self.quick))
        if self.batch_size is None:
            object.__setattr__(self, "batch_size", default_batch_size(
                self._timed["duration"], self._timed.get("bench", {}).get("Ts", 1e-3), self.n))
        b = self.batch_size
        if isinstance(b, bool) or not isinstance(b, int | np.integer) or b < 1:
            raise MonteCarloError(f"batch size must be an integer >= 1, got {_show(b)}")
        if self.gains is not None:
            from piezodob.experiments.gains import check_gains

            object.__setattr__(self, "gains", check_gains(self.controller, self.gains,
                                                          "Monte Carlo gains"))

    @property
    def batch(self) -> int:
        """``batch_size`` as set (or defaulted) by the constructor."""
        return int(cast(int, self.batch_size))

    @property
    def n_batches(self) -> int:
        """Number of batches."""
        return math.ceil(self.n / self.batch)

    def batch_range(self, b: int) -> range:
        """Sample indices of batch ``b``."""
        return range(b * self.batch, min(self.n, (b + 1) * self.batch))

    def window_names(self) -> list[str]:
        """The scenario's metric windows (store columns ``window_<name>_rms_error_m``)."""
        return list(self._timed.get("windows", {}))

    def identity(self) -> dict[str, Any]:
        """JSON-able description of everything the rows depend on."""
        return {"scenario": self.scenario.name,
                "scenario_fingerprint": scenario_fingerprint(self.scenario, self.quick),
                "quick": bool(self.quick), "controller": self.controller,
                "gains": self.gains, "spread": self.spread.to_dict(),
                "spread_fingerprint": self.spread.fingerprint(), "seed": int(self.seed),
                "n": int(self.n), "batch_size": self.batch}


def max_workers() -> int:
    """Most workers a study starts: 4 per CPU (a worker process imports the package and
    builds the scenario's setup, some hundred MB each)."""
    return 4 * (os.cpu_count() or 1)


def default_batch_size(duration: float, Ts: float, n: int) -> int:
    """Samples per batch: about ``0.3 s`` of work on one core, and at least 8 batches
    when ``n`` allows (so that a few workers share the study)."""
    per_run = duration / Ts / _STEPS_PER_S + _RUN_OVERHEAD_S
    size = max(1, int(_BATCH_SECONDS / per_run))
    return max(1, min(size, math.ceil(n / 8)))


def scenario_fingerprint(scenario: Scenario, quick: bool) -> str:
    """SHA-256 of the timed scenario (and of its model file, if it names one)."""
    data = scenario.timed(quick)
    h = hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode())
    mfile = data.get("model", {}).get("file")
    if mfile:
        path = Path(mfile)
        if not path.is_absolute() and scenario.folder is not None:
            path = scenario.folder / path
        with contextlib.suppress(OSError):
            h.update(path.read_bytes())
    return h.hexdigest()


# ---- the worker side -------------------------------------------------------------------
@functools.lru_cache(maxsize=4)
def _setup_from_text(text: str, source: str, folder: str | None, quick: bool
                     ) -> TrackingSetup:
    if _in_worker():
        _limit_blas_threads()
    return TrackingSetup.from_scenario(parse_scenario(json.loads(text), source, folder),
                                       quick=quick)


def worker_setup(scenario: Scenario, quick: bool) -> TrackingSetup:
    """The scenario's :class:`TrackingSetup`, built once per process.

    The cache (at most 4 setups, least recently used dropped) is keyed by the
    scenario's content, its source and ``quick``; it is the only state a worker keeps
    between tasks, and it never changes a result (a setup is immutable).  In a worker
    process (a pool's or Dask's), building the first setup also makes OpenBLAS
    single-threaded for that process (:func:`_limit_blas_threads`).
    """
    folder = None if scenario.folder is None else str(scenario.folder)
    return _setup_from_text(json.dumps(scenario.data, sort_keys=True), scenario.source,
                            folder, bool(quick))


def _columns(study: MonteCarloStudy, samples: list[Sample], setup: TrackingSetup,
             threads: int | None) -> dict[str, np.ndarray]:
    ev = evaluate(setup, study.controller, study.gains, [s.variant for s in samples],
                  [setup.bench.seed if s.seed is None else s.seed for s in samples],
                  threads=threads)
    cols: dict[str, np.ndarray] = {
        "sample": np.array([s.index for s in samples], dtype=np.int64)}
    for name in _PARAM_COLUMNS:
        cols[name] = np.array([getattr(s.variant, name) for s in samples], dtype=np.float64)
    cols["delay"] = np.array([setup.delay(s.variant) for s in samples], dtype=bool)
    cols["seed"] = np.array([setup.bench.seed if s.seed is None else s.seed for s in samples],
                            dtype=np.int64)
    cols["rms_error_m"] = np.asarray(ev.rms_error, dtype=np.float64)
    cols["max_error_m"] = np.asarray(ev.max_error, dtype=np.float64)
    cols["rms_voltage_rate_v_per_s"] = np.asarray(ev.rms_voltage_rate, dtype=np.float64)
    cols["saturated_ticks"] = np.asarray(ev.saturated_ticks, dtype=np.int64)
    cols["diverged"] = np.asarray(ev.diverged, dtype=bool)
    for name, v in ev.windows.items():
        cols[f"window_{name}_rms_error_m"] = np.asarray(v, dtype=np.float64)
    return cols


def run_batch(study: MonteCarloStudy, b: int, threads: int | None = 1
              ) -> tuple[int, dict[str, np.ndarray]]:
    """Run batch ``b`` of ``study`` (the task of every pool); return ``(b, columns)``."""
    setup = worker_setup(study.scenario, study.quick)
    samples = study.spread.samples(study.seed, study.batch_range(b))
    return b, _columns(study, samples, setup, threads)


def _in_worker() -> bool:
    """Whether this process is a pool or Dask worker (not the caller's process)."""
    if multiprocessing.parent_process() is not None:
        return True
    try:
        from distributed import get_worker

        get_worker()
    except (ImportError, ValueError):
        return False
    return True


def _init_pool_worker() -> None:
    """Initializer of the local pool's processes: single-threaded BLAS, and Ctrl-C left
    to the calling process (which stops the pool after the batches in flight)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _limit_blas_threads()


def _limit_blas_threads() -> None:
    """Make OpenBLAS single-threaded in this (worker) process.

    The runs' small matrix functions (the exact period of each plant) are 30-50x
    slower with OpenBLAS's thread pool than on one thread on this kind of machine;
    a worker is one core anyway.  Linux only, best effort: the loaded OpenBLAS
    libraries are found in ``/proc/self/maps`` and told to use one thread.
    """
    import scipy.linalg  # noqa: F401  (loads scipy's OpenBLAS)

    try:
        with open("/proc/self/maps", encoding="utf-8") as fh:
            libs = {line.split()[-1] for line in fh if "openblas" in line.lower()}
    except OSError:
        return
    for path in libs:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for sym in ("openblas_set_num_threads", "scipy_openblas_set_num_threads",
                    "scipy_openblas_set_num_threads64_", "openblas_set_num_threads64_"):
            fn = getattr(lib, sym, None)
            if fn is not None:
                fn(1)
                break


# ---- the driver side -------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class MonteCarloResult:
    """A finished (or partly finished) study: its store, rows and summary."""

    study: MonteCarloStudy
    store: ResultStore
    columns: dict[str, np.ndarray]
    summary: dict[str, Any]


#: a scheduler address: ``tcp://HOST:PORT`` or ``HOST:PORT`` (HOST a name, an IPv4
#: address or a bracketed IPv6 address)
_ADDRESS = re.compile(r"^(?:tcp://)?(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9](?:[A-Za-z0-9.-]"
                      r"{0,251}[A-Za-z0-9])?):(?P<port>[0-9]{1,5})$")
#: largest handshake a scheduler sends when a client connects [bytes]
_MAX_HANDSHAKE = 64 * 1024


def parse_dask_address(dask: str) -> tuple[str, int]:
    """``(host, port)`` of a scheduler address ``tcp://HOST:PORT`` (or ``HOST:PORT``).

    Raises
    ------
    MonteCarloError
        Any other form, or a port outside 1..65535 (one line naming the value).
    """
    m = _ADDRESS.match(dask) if isinstance(dask, str) and len(dask) <= 300 else None
    if m is None or not 1 <= int(m["port"]) <= 65535:
        raise MonteCarloError(f"--dask {_show(dask)}: expected 'local' or a scheduler address "
                              "tcp://HOST:PORT (PORT in 1..65535), such as "
                              "tcp://127.0.0.1:8786")
    return m["host"].strip("[]"), int(m["port"])


def _recv_exactly(sock: Any, n: int, deadline: float) -> bytes:
    buf = bytearray()
    while len(buf) < n:
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError
        sock.settimeout(left)
        chunk = sock.recv(n - len(buf))
        if not chunk:
            raise ConnectionError("the peer closed the connection")
        buf += chunk
    return bytes(buf)


def probe_scheduler(dask: str, timeout: float) -> None:
    """Check that a Dask scheduler listens at ``dask`` before a client connects to it.

    A scheduler sends a small handshake as soon as a client connects (a length-prefixed
    msgpack map with its Python version and pickle protocol); the peer's first bytes are
    read within ``timeout`` seconds overall and checked, so that a listener that is not
    a scheduler (one that sends nothing, or anything else) is refused at once instead of
    stalling the client or making it allocate what a garbage length says.

    Raises
    ------
    MonteCarloError
        Nothing listens, no answer within ``timeout``, or the answer is not a Dask
        scheduler's handshake.
    """
    import socket
    import struct

    host, port = parse_dask_address(dask)
    deadline = time.monotonic() + timeout
    try:
        sock = socket.create_connection((host, port), timeout=timeout)
    except OSError as exc:
        raise MonteCarloError(f"cannot reach the Dask scheduler at {dask}: "
                              f"{exc.strerror or type(exc).__name__}") from None
    what = "a Dask scheduler's handshake"
    try:
        with sock:
            (size,) = struct.unpack("<Q", _recv_exactly(sock, 8, deadline))
            if not 16 <= size <= _MAX_HANDSHAKE:
                raise ValueError(f"a first frame of {size} bytes")
            body = _recv_exactly(sock, size, deadline)
            (n_frames,) = struct.unpack_from("<Q", body)
            if not 1 <= n_frames <= 8 or 8 * (1 + n_frames) > size:
                raise ValueError(f"{n_frames} frames")
            lengths = struct.unpack_from(f"<{n_frames}Q", body, 8)
            if 8 * (1 + n_frames) + sum(lengths) != size:
                raise ValueError("frame lengths that do not add up")
            from distributed.protocol import loads

            start, frames = 8 * (1 + n_frames), []
            for n in lengths:
                frames.append(body[start:start + n])
                start += n
            info = loads(frames, deserialize=False)
            if not (isinstance(info, dict) and "pickle-protocol" in info):
                raise ValueError("a message without the handshake's keys")
    except TimeoutError:
        raise MonteCarloError(f"{dask} is not a Dask scheduler: no handshake within "
                              f"{timeout:g} s") from None
    except MonteCarloError:
        raise
    except Exception as exc:  # whatever the peer sent, it is not a scheduler
        raise MonteCarloError(f"{dask} is not a Dask scheduler: expected {what}, got "
                              f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}"
                              ) from None


def _dask_client(dask: str, workers: int, timeout: float) -> tuple[Any, Any]:
    """``(client, cluster or None)`` for ``dask="local"`` or a scheduler address."""
    try:
        from distributed import Client, LocalCluster
    except ImportError as exc:  # pragma: no cover - a dependency
        raise MonteCarloError(f"--dask needs dask[distributed] ({exc})") from None
    if dask == "local":
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address=None,
                               silence_logs=logging.CRITICAL)
        try:
            return Client(cluster, set_as_default=False), cluster
        except BaseException:
            cluster.close()
            raise
    probe_scheduler(dask, timeout)
    host, port = parse_dask_address(dask)
    logger = logging.getLogger("distributed")
    level = logger.level
    logger.setLevel(logging.CRITICAL)  # the failed attempts would log tracebacks
    try:
        client = Client(f"tcp://{host}:{port}" if ":" not in host else f"tcp://[{host}]:{port}",
                        timeout=f"{timeout}s", set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise MonteCarloError(f"cannot reach the Dask scheduler at {dask}: no answer within "
                              f"{timeout:g} s ({type(exc).__name__})") from None
    finally:
        logger.setLevel(level)
    return client, None


def _progress_line(done: int, n: int, first: tuple[float, int] | None,
                   now: float | None = None) -> str:
    """The progress line after ``done`` of ``n`` runs; ``first`` is (the time, the runs
    done) when every worker had returned its first batch.  The rate and the time left
    are measured from then on, over the work completed since: the start-up before it
    (worker processes importing and building the scenario's setup, the first batches
    running) says nothing about the rate, and counting it made the first estimate
    several times too long.  The caller passes ``first`` once a whole round of batches (one per
    worker) has come back after that mark; until then no time left is given."""
    width = 24
    filled = int(width * done / n) if n else width
    line = f"montecarlo [{'#' * filled}{'.' * (width - filled)}] {done}/{n} runs"
    if first is None:
        return line
    t = time.monotonic() if now is None else now
    dt, runs = t - first[0], done - first[1]
    if dt <= 0 or runs <= 0:
        return line + ", measuring the rate"
    rate = runs / dt
    per_s = f"{rate:.0f}" if rate >= 10 else f"{rate:.2g}"  # never "0/s" for a slow study
    return line + f", {per_s}/s, {(n - done) / rate:.0f} s left"


@contextlib.contextmanager
def _local_pool(pool: str, workers: int) -> Iterator[Executor]:
    if pool == "threads":
        with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="piezodob-mc") as tex:
            yield tex
        return
    ctx = multiprocessing.get_context("spawn")
    ex = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_pool_worker)
    try:
        yield ex
    except BaseException:  # Ctrl-C, SIGTERM or an error: the batches in flight are dropped
        _stop_workers(ex)
        raise
    finally:
        ex.shutdown(wait=True, cancel_futures=True)


def _stop_workers(ex: ProcessPoolExecutor) -> None:
    """Terminate the pool's processes now (a batch still computing, or a worker still
    building its setup, would otherwise hold the caller for as long as it takes); the
    store keeps every batch already written."""
    procs = getattr(ex, "_processes", None) or {}
    for proc in list(procs.values()):
        with contextlib.suppress(Exception):
            proc.terminate()


def _bounded(submit: Callable[[int], Any], wait_first: Callable[[set[Any]], set[Any]],
             todo: list[int], limit: int, store: Callable[[Any], None],
             cancel: Callable[[set[Any]], None]) -> None:
    """Run the batches ``todo`` with at most ``limit`` submitted and not yet stored; each
    finished one is stored (``store(future)``) before the next is submitted."""
    pending = iter(todo)
    inflight = {submit(b) for b in itertools.islice(pending, limit)}
    try:
        while inflight:
            done = wait_first(inflight)
            inflight -= done
            for fut in done:
                store(fut)
            inflight |= {submit(b) for b in itertools.islice(pending, len(done))}
    except BaseException:
        cancel(inflight)
        raise


def run_montecarlo(study: MonteCarloStudy, out: str | os.PathLike[str], *,
                   resume: bool = False, workers: int | None = None,
                   pool: Literal["processes", "threads"] = "processes",
                   dask: str | None = None, connect_timeout: float = CONNECT_TIMEOUT_S,
                   progress: Progress | None = None,
                   on_batch: Callable[[int, int], None] | None = None,
                   extra: Mapping[str, Any] | None = None) -> MonteCarloResult:
    """Run (or resume) a study into the store at ``out``; return its rows and summary.

    Parameters
    ----------
    study : MonteCarloStudy
    out : path-like
        The store directory (see :mod:`piezodob.studies.mcstore`).
    resume : bool, default False
        Continue the study already in ``out`` (skipping its finished batches).
    workers : int, optional
        Processes (or threads, or Dask workers for ``dask="local"``); default the
        number of CPUs.  Ignored for a Dask scheduler address.
    pool : {"processes", "threads"}
        The local pool when ``dask`` is not given.
    dask : str, optional
        ``"local"`` or a scheduler address (``tcp://host:port``).
    connect_timeout : float, default 3
        Seconds to wait for a scheduler address to answer.
    progress : callable, optional
        Called with a one-line progress message after each batch.
    on_batch : callable, optional
        Called as ``on_batch(batch, finished_batches)`` after each batch is stored.
    extra : mapping, optional
        Informative manifest entries (e.g. the command line).

    Returns
    -------
    MonteCarloResult

    Raises
    ------
    MonteCarloError
        Bad settings, an unreachable scheduler.
    StoreError
        ``out`` holds another study's store (or this study's without ``resume``).
    """
    n_workers = (os.cpu_count() or 1) if workers is None else workers
    if isinstance(n_workers, bool) or not isinstance(n_workers, int) or n_workers < 1:
        raise MonteCarloError(f"workers must be an integer >= 1, got {_show(workers)}")
    if n_workers > max_workers():
        raise MonteCarloError(f"workers = {_show(n_workers)}: at most {max_workers()} (4 per "
                              "CPU; each worker process holds its own setup)")
    if pool not in ("processes", "threads"):
        raise MonteCarloError(f"pool must be 'processes' or 'threads', got {_show(pool)}")
    if dask is not None and not isinstance(dask, str):
        raise MonteCarloError(f"dask must be 'local' or an address, got {_show(dask)}")
    check_rows_memory(study)
    check_spread(study)
    client = cluster = None
    if dask is not None and dask != "local":
        # connect first: an address that does not answer fails before anything is written
        client, cluster = _dask_client(dask, n_workers, connect_timeout)
    try:
        with directory_lock(out):  # one study at a time writes a store
            store = ResultStore.open(out, study.identity(), n_batches=study.n_batches,
                                     resume=resume, extra=extra)
            todo = [b for b in range(study.n_batches) if b not in store.finished()]
            if dask == "local" and todo:
                client, cluster = _dask_client(dask, n_workers, connect_timeout)
            n_todo = sum(len(study.batch_range(b)) for b in todo)
            state: dict[str, Any] = {"done": 0, "batches": 0, "first": None}
            serial = client is None and pool == "threads" and n_workers == 1
            # the rate is measured once every worker has returned a batch (its start-up
            # behind it); a Dask cluster's worker count is not known here: its first
            n_round = 1 if serial or client is not None else min(n_workers, len(todo))
            if progress is not None and todo:
                where = ("Dask" if client is not None else "this process" if serial else
                         f"{n_round} worker "
                         f"{'threads' if pool == 'threads' else 'processes'}")
                progress(f"montecarlo: {n_todo} runs in {len(todo)} batches on {where}; "
                         "starting (each worker builds the scenario's setup first)")

            def store_batch(b: int, cols: dict[str, np.ndarray]) -> None:
                store.write_batch(b, cols)
                state["done"] += len(cols["sample"])
                state["batches"] += 1
                if state["first"] is None and state["batches"] >= n_round:
                    state["first"] = (time.monotonic(), state["done"], state["batches"])
                if progress is not None:
                    # the rate over one more whole round: a partial round measures the
                    # workers' staggered finishes, not their speed
                    mark = state["first"]
                    steady = mark is not None and state["batches"] >= mark[2] + n_round
                    progress(_progress_line(state["done"], n_todo,
                                            mark[:2] if steady else None))
                if on_batch is not None:
                    on_batch(b, len(store.finished()))

            if todo:
                if client is not None:
                    _run_dask(client, study, todo, store_batch)
                elif pool == "threads" and n_workers == 1:
                    for b in todo:
                        store_batch(*run_batch(study, b, threads=1))
                else:
                    n_pool = min(n_workers, len(todo))
                    with _local_pool(pool, n_pool) as ex:
                        def submit(b: int, ex: Executor = ex) -> Future[Any]:
                            return ex.submit(run_batch, study, b, 1)

                        _bounded(submit, _first_done, todo, IN_FLIGHT_PER_WORKER * n_pool,
                                 lambda fut: store_batch(*fut.result()), _cancel_all)
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    columns = store.read()
    summary = summarize(study, columns, spread_arg=(extra or {}).get("spread_arg"),
                        gains_arg=(extra or {}).get("gains_arg"))
    return MonteCarloResult(study, store, columns, summary)


def _first_done(fs: set[Any]) -> set[Any]:
    return set(_futures_wait(fs, return_when=FIRST_COMPLETED).done)


def _cancel_all(fs: set[Any]) -> None:
    for f in fs:
        f.cancel()


def _run_dask(client: Any, study: MonteCarloStudy, todo: list[int],
              store_batch: Callable[[int, dict[str, np.ndarray]], None]) -> None:
    from distributed import as_completed

    fp = study.identity()
    tag = hashlib.sha256(json.dumps(fp, sort_keys=True).encode()).hexdigest()[:16]
    try:
        threads = sum(int(w.get("nthreads", 1))
                      for w in client.scheduler_info().get("workers", {}).values())
    except Exception:  # the count only sizes the queue
        threads = 1
    limit = IN_FLIGHT_PER_WORKER * max(1, threads)

    pending = iter(todo)
    inflight: set[Any] = set()
    done = as_completed(loop=client.loop)

    def submit(n: int) -> None:
        for b in itertools.islice(pending, n):
            fut = client.submit(run_batch, study, b, 1, key=f"piezodob-mc-{tag}-{b}",
                                pure=False)
            inflight.add(fut)
            done.add(fut)

    submit(limit)  # at most `limit` batches queued; one more as each is stored
    try:
        for fut in done:
            inflight.discard(fut)
            store_batch(*fut.result())
            fut.release()
            submit(1)
    except BaseException:
        client.cancel(list(inflight))
        raise


def check_rows_memory(study: MonteCarloStudy) -> None:
    """Refuse a study whose rows would not fit in memory when the summary reads them
    (the store's columns, their concatenation and the sorted copy: 3 x 8 bytes per
    value), before anything is run or written.

    Raises
    ------
    ResourceError
        With the estimate (``--n`` too large for this machine).
    """
    from piezodob._resources import check_memory

    cols = 4 + len(_PARAM_COLUMNS) + len(METRICS) + len(study.window_names())
    check_memory(3.0 * 8.0 * cols * float(study.n),
                 f"montecarlo: the rows of {study.n} runs ({cols} columns)",
                 hint="run fewer samples (--n), or split the study")


def check_spread(study: MonteCarloStudy) -> None:
    """Build the scenario's true plant at each end of every parameter's support (cheap:
    no identification) so that a spread reaching an inadmissible plant (e.g. creep
    weights that leave no instantaneous gain) fails before any run.

    Raises
    ------
    MonteCarloError
        Naming the spread, the parameter, the value and the plant's objection.
    """
    from piezodob.experiments.bench import bench_from, scaled_plant

    data = study._timed
    plant = bench_from(data.get("bench", {}), data.get("plant", {})).plant
    for name in ("m", "c", "k", "hysteresis", "creep"):
        for x in study.spread.distribution(name).support():
            try:
                scaled_plant(plant, **{name: float(x)})
            except PiezodobError as exc:
                raise MonteCarloError(
                    f"{study.spread.source or study.spread.name}: {name} = {float(x):g} (an "
                    f"end of its distribution) gives an invalid plant: "
                    f"{str(exc).splitlines()[0]}") from None


# ---- results ---------------------------------------------------------------------------
def _stats(x: np.ndarray, scale: float) -> dict[str, float | None]:
    x = np.asarray(x, dtype=np.float64)[np.isfinite(x)] * scale
    if x.size == 0:
        return {"p50": None, "p95": None, "p99": None, "max": None, "mean": None}
    p50, p95, p99 = np.percentile(x, [50.0, 95.0, 99.0])
    return {"p50": float(p50), "p95": float(p95), "p99": float(p99),
            "max": float(np.max(x)), "mean": float(np.mean(x))}


def rerun_command(study: MonteCarloStudy, index: int, spread_arg: str | None = None,
                  gains_arg: str | None = None) -> str:
    """The ``piezodob simulate`` command that re-runs sample ``index`` of ``study``."""
    scen = study.scenario.name if study.scenario.source.startswith("<") else \
        study.scenario.source
    src = study.spread.source
    spread = spread_arg or (src if src and not src.startswith("<") else study.spread.name)
    parts = ["piezodob", "simulate", scen, "--controller", study.controller, "--spread",
             spread, "--seed", str(study.seed), "--sample", str(index)]
    if study.quick:
        parts.append("--quick")
    if gains_arg:
        parts += ["--gains", gains_arg]
    parts.append("--json")
    return " ".join(_quote(p) for p in parts)


def _quote(s: str) -> str:
    import shlex

    return shlex.quote(s)


def summarize(study: MonteCarloStudy, columns: Mapping[str, np.ndarray], *,
              spread_arg: str | None = None, gains_arg: str | None = None,
              worst: int = _WORST) -> dict[str, Any]:
    """The summary of a study's rows (the ``--json`` output).

    Percentiles (P50/P95/P99), maximum and mean of each metric are over the runs that
    did not diverge (a diverged run's metrics stop at its divergence); the divergence
    and saturation counts are over all runs.  ``worst`` lists the diverged runs first,
    then the largest RMS errors, each with the command that re-runs it.
    """
    n_done = len(columns.get("sample", ()))
    out: dict[str, Any] = {
        "scenario": study.scenario.name, "controller": study.controller,
        "n": int(study.n), "completed": n_done, "seed": int(study.seed),
        "spread": study.spread.name, "quick": bool(study.quick),
        "batch_size": study.batch, "gains": study.gains,
    }
    if n_done == 0:
        out.update(metrics={}, windows={}, diverged=0, saturated=0, p_diverged=None,
                   p_saturated=None, worst=[])
        return out
    div = np.asarray(columns["diverged"], dtype=bool)
    ok = ~div
    out["metrics"] = {name: _stats(np.asarray(columns[col])[ok], scale)
                      for col, (name, scale) in METRICS.items()}
    out["windows"] = {col[len("window_"):-len("_rms_error_m")]: {
        "rms_error_um": _stats(np.asarray(v)[ok], 1e6)}
        for col, v in columns.items() if col.startswith("window_")}
    sat = np.asarray(columns["saturated_ticks"]) > 0
    out["diverged"] = int(div.sum())
    out["saturated"] = int(sat.sum())
    out["p_diverged"] = float(div.mean())
    out["p_saturated"] = float(sat.mean())
    rms = np.where(div, np.inf, np.nan_to_num(np.asarray(columns["rms_error_m"]), nan=np.inf))
    order = np.lexsort((np.asarray(columns["sample"]), -rms))[:worst]
    rows = []
    for j in order:
        i = int(columns["sample"][j])
        rows.append({
            "sample": i, "diverged": bool(div[j]),
            "rms_error_um": _finite(columns["rms_error_m"][j] * 1e6),
            "max_error_um": _finite(columns["max_error_m"][j] * 1e6),
            "saturated_ticks": int(columns["saturated_ticks"][j]),
            "variant": {p: float(columns[p][j]) for p in _PARAM_COLUMNS}
            | {"delay": bool(columns["delay"][j])},
            "noise_seed": int(columns["seed"][j]),
            "command": rerun_command(study, i, spread_arg, gains_arg)})
    out["worst"] = rows
    return out


def _finite(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def sample_metrics(study: MonteCarloStudy, index: int) -> dict[str, Any]:
    """Re-run sample ``index`` of ``study`` alone: its store row, bit for bit.

    Parameters
    ----------
    study : MonteCarloStudy
        ``n`` and ``batch_size`` do not matter (a sample depends on the seed and its
        index alone).
    index : int
        The sample, >= 0.

    Returns
    -------
    dict
        ``{"sample", "variant", "noise_seed", "row"}``: ``row`` holds the store's
        columns for this sample (SI units, the same floats).

    Raises
    ------
    MonteCarloError
        A negative index.
    """
    if isinstance(index, bool) or not isinstance(index, int) or index < 0:
        raise MonteCarloError(f"--sample must be an integer >= 0, got {_show(index)}")
    setup = worker_setup(study.scenario, study.quick)
    sample = study.spread.sample(study.seed, index)
    cols = _columns(study, [sample], setup, 1)
    row = {k: v[0].item() for k, v in cols.items()}
    return {"sample": index, "variant": sample.variant.as_dict(),
            "noise_seed": row["seed"], "row": row}


