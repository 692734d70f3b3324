"""Run scenarios: the identification experiment and the tracking comparisons.

Independent simulations (the controllers of a scenario, the error-budget variants,
...) are described as :class:`Job` objects and run by :func:`run_jobs` /
:func:`iter_jobs`, serially or on a thread pool; results come back in job order
whatever the schedule, so a run's outputs do not depend on the number of workers.
"""

from __future__ import annotations

import json
import math
import os
import threading
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Generic, TypeVar

import numpy as np

from piezodob._resources import check_memory
from piezodob._validation import describe
from piezodob.control.dynamics import DynamicsModel
from piezodob.control.shaping import FeedforwardTable
from piezodob.errors import ParameterError
from piezodob.experiments.bench import Bench, bench_from
from piezodob.experiments.config import Scenario, ScenarioError, gains_for, told_delay
from piezodob.experiments.feedforward import FeedforwardSpec
from piezodob.experiments.identification import (
    IdentificationOutcome,
    identified_model,
    run_identification,
)
from piezodob.experiments.metrics import tracking_metrics
from piezodob.experiments.modelio import load_model, load_model_meta
from piezodob.experiments.registry import build_controller
from piezodob.hysteresis import ModifiedPI
from piezodob.hysteresis.base import PlayHysteresis
from piezodob.plants.forces import NoForce, SineForce, SwitchedForce
from piezodob.sim import MultiSine, SimulationResult, simulate
from piezodob.sim.faults import SensorFault
from piezodob.sim.loop import run_bytes
from piezodob.sim.reference import StepSequence, TriangleScan

__all__ = ["Job", "JobResults", "TrackingOutcome", "default_workers", "file_dynamics",
           "iter_jobs", "resolve_controllers", "run_jobs", "run_scenario", "run_tracking",
           "tracking_jobs", "tracking_outcome"]

Progress = Callable[[str], None]
T = TypeVar("T")


@dataclass(frozen=True, eq=False)
class Job(Generic[T]):
    """One independent piece of work, ``fn(*args, **kwargs)``.

    Parameters
    ----------
    fn : callable
        The work; it must not depend on other jobs of the same batch (it may run on
        another thread, concurrently with them).
    args : tuple, optional
        Positional arguments of ``fn``.
    kwargs : dict, optional
        Keyword arguments of ``fn``.
    label : str, optional
        Progress message shown when the job starts.
    cost : float, default 1.0
        Estimate of the run time (any unit, e.g. simulated ticks); used only by
        callers that order the start of the jobs (``start_order``).
    """

    fn: Callable[..., T]
    args: tuple[Any, ...] = ()
    kwargs: dict[str, Any] = field(default_factory=dict)
    label: str | None = None
    cost: float = 1.0

    def __call__(self) -> T:
        """Run the job; return ``fn``'s result."""
        return self.fn(*self.args, **self.kwargs)


def default_workers() -> int:
    """The default number of worker threads: ``os.cpu_count()`` (at least 1)."""
    return max(1, os.cpu_count() or 1)


def _reporter(progress: Progress | None) -> Callable[[str | None], None]:
    """``progress`` made safe to call from several threads (one message at a time)."""
    lock = threading.Lock()

    def report(label: str | None) -> None:
        if progress is not None and label is not None:
            with lock:
                progress(label)

    return report


def _start(job: Job[T] | Callable[[], T], report: Callable[[str | None], None]) -> T:
    report(job.label if isinstance(job, Job) else None)
    return job()


class JobResults(Iterator[T]):
    """The results of a batch of jobs, in job order (returned by :func:`iter_jobs`).

    An iterator and a context manager: leaving the ``with`` block (or :meth:`close`)
    cancels the jobs not yet started and waits for those running.
    """

    def __init__(self, jobs: list[Job[T] | Callable[[], T]],
                 report: Callable[[str | None], None],
                 futures: list[Future[T]] | None, pool: ThreadPoolExecutor | None) -> None:
        self._jobs = jobs
        self._report = report
        self._futures = futures
        self._pool = pool
        self._next = 0

    def __next__(self) -> T:
        i = self._next
        if i >= len(self._jobs):
            self.close()
            raise StopIteration
        self._next = i + 1
        try:
            if self._futures is None:  # serial: run it now, in this thread
                return _start(self._jobs[i], self._report)
            return self._futures[i].result()
        except BaseException:
            self._next = len(self._jobs)
            self.close()
            raise

    def close(self) -> None:
        """Cancel the jobs not yet started; wait for the running ones."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
        self._next = len(self._jobs)

    def __enter__(self) -> JobResults[T]:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def iter_jobs(jobs: Iterable[Job[T] | Callable[[], T]], workers: int | None = None,
              progress: Progress | None = None, *,
              start_order: Sequence[int] | None = None) -> JobResults[T]:
    """Start independent jobs; iterate over their results in job order.

    With more than one worker, every job is submitted to a thread pool at once
    (the caller can do other work meanwhile); the results are then taken in job
    order, each as soon as it is ready.

    Parameters
    ----------
    jobs : iterable of Job or zero-argument callables
        The work; the jobs must be independent of each other.
    workers : int, optional
        Worker threads (default :func:`default_workers`); 1 runs the jobs one after
        the other in the calling thread, each when its result is asked for.
    progress : callable, optional
        Called with a job's ``label`` when it starts (from the thread running it;
        calls are serialised by a lock).
    start_order : sequence of int, optional
        With threads, the order in which the jobs are started (a permutation of
        ``range(len(jobs))``, e.g. the longest first); default, job order.  It has
        no effect on the results or their order.

    Returns
    -------
    JobResults
        Iterator of the results, in job order; use it in a ``with`` block.

    Raises
    ------
    ValueError
        ``workers < 1`` or a ``start_order`` that is not a permutation.

    Notes
    -----
    Iterating re-raises the exception of the first job, in job order, that raised,
    when its result is reached (after the results before it); the jobs not yet
    started are then cancelled and those running waited for.  The threads run
    concurrently only where the work releases the GIL (numpy, compiled loops built
    with ``nogil=True``); otherwise the results are the same, just not sooner.
    """
    jobs = list(jobs)
    n_workers = default_workers() if workers is None else int(workers)
    if n_workers < 1:
        raise ParameterError(f"workers must be >= 1, got {workers}")
    order = list(range(len(jobs))) if start_order is None else [int(i) for i in start_order]
    if sorted(order) != list(range(len(jobs))):
        raise ParameterError(f"start_order must be a permutation of range({len(jobs)})")
    report = _reporter(progress)
    if n_workers == 1 or len(jobs) <= 1:
        return JobResults(jobs, report, None, None)
    pool = ThreadPoolExecutor(max_workers=min(n_workers, len(jobs)),
                              thread_name_prefix="piezodob-job")
    futures: dict[int, Future[T]] = {}
    try:
        for i in order:
            futures[i] = pool.submit(_start, jobs[i], report)
    except BaseException:
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    return JobResults(jobs, report, [futures[i] for i in range(len(jobs))], pool)


def run_jobs(jobs: Iterable[Job[T] | Callable[[], T]], workers: int | None = None,
             progress: Progress | None = None, *,
             start_order: Sequence[int] | None = None) -> list[T]:
    """Run independent jobs (see :func:`iter_jobs`); return the results in job order.

    Parameters
    ----------
    jobs : iterable of Job or zero-argument callables
        The work; the jobs must be independent of each other.
    workers : int, optional
        Worker threads (default :func:`default_workers`; 1: serial).
    progress : callable, optional
        Called with each job's ``label`` when it starts.
    start_order : sequence of int, optional
        The order in which the jobs are started (results are in job order anyway).

    Returns
    -------
    list
        ``[job() for job in jobs]``, computed concurrently.

    Raises
    ------
    ValueError
        Bad ``workers`` or ``start_order``.
    Exception
        The exception of the first failing job (in job order), as raised by it.
    """
    with iter_jobs(jobs, workers, progress, start_order=start_order) as results:
        return list(results)


@dataclass(eq=False)
class TrackingOutcome:
    """Per-controller results and metrics of a tracking scenario (and, with a
    feedforward, the table each controller's reference was shaped by)."""

    scenario: str
    data: dict[str, Any]
    results: dict[str, SimulationResult] = field(default_factory=dict)
    metrics: dict[str, dict[str, Any]] = field(default_factory=dict)
    tables: dict[str, FeedforwardTable] = field(default_factory=dict)


def reference_of(data: dict[str, Any]) -> MultiSine | TriangleScan | StepSequence:
    """The scenario's reference (µm in the file, metres inside)."""
    r = data["reference"]
    kind = r.get("kind", "multisine")
    if kind == "triangle":
        return TriangleScan(r["low_um"] * 1e-6, r["high_um"] * 1e-6, r["period"],
                            r.get("smoothing", 0.0))
    if kind == "steps":
        return StepSequence(np.array(r["levels_um"]) * 1e-6, r["dwell"],
                            r.get("rise_time", 0.0))
    return MultiSine(r["offset_um"] * 1e-6, np.array(r["amplitudes_um"]) * 1e-6,
                     np.array(r["omegas"], dtype=float),
                     np.array(r["phases"], dtype=float) if "phases" in r else None)


def force_of(data: dict[str, Any]) -> SwitchedForce | SineForce | NoForce:
    """The scenario's external force (none if absent)."""
    f = data.get("force")
    if not f:
        return NoForce()
    if f.get("kind", "switched") == "sine":
        return SineForce(f["amplitude_n"], f["frequency_hz"], phase=f.get("phase", 0.0),
                         offset=f.get("offset_n", 0.0), t_on=f.get("t_on", 0.0),
                         t_off=f.get("t_off", math.inf))
    return SwitchedForce(f["magnitude_n"], f["t_on"], f.get("t_off", math.inf),
                         rise_time=f.get("rise_time", 0.0))


def faults_of(data: dict[str, Any]) -> tuple[SensorFault, ...]:
    """The scenario's injected measurement fault (none if absent)."""
    f = data.get("fault")
    if not f:
        return ()
    return (SensorFault(f["kind"], f["t_start"], f["t_end"],
                        magnitude=f.get("magnitude_um", 0.0) * 1e-6, every=f.get("every", 1)),)


#: where a run's feedforward table travels in its metrics until tracking_outcome
_TABLE = "_table"

#: channels a tracking run records (the plant's and up to this many signals)
_RECORDED = 16


def check_tracking_memory(data: dict[str, Any], bench: Bench, names: Sequence[str]) -> None:
    """Refuse a (timed) tracking scenario whose runs would not fit in memory (every
    controller's trace is kept until the scenario's outputs are written).

    Raises
    ------
    ResourceError
        With the estimate.
    """
    n_ticks = round(data["duration"] / bench.Ts)
    check_memory(len(names) * run_bytes(n_ticks, _RECORDED),
                 f"scenario {data['name']!r}: {len(names)} controllers x {n_ticks} ticks "
                 f"(duration {data['duration']:g} s, Ts {bench.Ts:g} s)")


def _run_controller(data: dict[str, Any], bench: Bench, model: PlayHysteresis,
                    name: str, feedforward: FeedforwardSpec | None = None,
                    dynamics: Mapping[str, DynamicsModel] | None = None
                    ) -> tuple[SimulationResult, dict[str, Any]]:
    """One controller on a (timed) tracking scenario: its run and metrics (with a
    ``feedforward``: the controller wrapped in :class:`~piezodob.control.shaping.Shaped`,
    the metrics against the target, and a ``feedforward`` entry saying what ran)."""
    ref = reference_of(data)
    ctrl = build_controller(name, model, Ts=bench.Ts, delay=int(told_delay(data)),
                            observer_on=data.get("observer", {}).get("on", 0.0),
                            gains=gains_for(data, name))
    info: dict[str, Any] | None = None
    if feedforward is not None:
        from piezodob.control.shaping import Shaped
        from piezodob.experiments.feedforward import feedforward_table

        loop = "open-loop" if name == "ff" else name  # the model file's loop names
        table, info = feedforward_table(feedforward, bench, model, name, ref,
                                        data["duration"], gains=gains_for(data, name),
                                        dynamics=(dynamics or {}).get(loop))
        ctrl = Shaped(ctrl, table)
    res = simulate(bench.plant, ctrl, ref, data["duration"], force=force_of(data),
                   faults=faults_of(data), **bench.kwargs())
    metrics = tracking_metrics(res, data.get("windows", {}), ref.peak_to_peak, ref)
    if info is not None:  # the table rides along to tracking_outcome, which takes it out
        metrics["feedforward"] = {**info, _TABLE: table}
    return res, metrics


def tracking_jobs(data: dict[str, Any], bench: Bench, model: PlayHysteresis,
                  controllers: Sequence[str] | None = None, *,
                  feedforward: FeedforwardSpec | None = None,
                  dynamics: Mapping[str, DynamicsModel] | None = None
                  ) -> list[Job[tuple[SimulationResult, dict[str, Any]]]]:
    """One job per controller of a (timed) tracking scenario.

    Parameters
    ----------
    data : dict
        The timed scenario (``Scenario.timed``).
    bench : Bench
        The simulated bench.
    model : PlayHysteresis
        The identified model the controllers are built around.
    controllers : sequence of str, optional
        Default: the scenario's ``controllers``.
    feedforward : FeedforwardSpec, optional
        Shape each controller's reference (:attr:`Scenario.feedforward
        <piezodob.experiments.config.Scenario.feedforward>`).
    dynamics : mapping, optional
        Identified loop dynamics by loop name (``"open-loop"`` for ``ff``; a model
        file's, :func:`piezodob.experiments.modelio.load_all_dynamics`): the
        inverse-dynamics feedforward of such a loop inverts it instead of identifying
        the loop on the bench.

    Returns
    -------
    list of Job
        Each returns ``(SimulationResult, tracking metrics)``; feed the results to
        :func:`tracking_outcome`.
    """
    names = list(controllers or data["controllers"])
    check_tracking_memory(data, bench, names)
    return [Job(_run_controller, (data, bench, model, name, feedforward, dynamics),
                label=f"{data['name']}: {name}",
                cost=data["duration"] / bench.Ts * bench.n_sub) for name in names]


def tracking_outcome(data: dict[str, Any], controllers: Sequence[str],
                     runs: Sequence[tuple[SimulationResult, dict[str, Any]]]
                     ) -> TrackingOutcome:
    """The outcome of a tracking scenario from its jobs' results (in controller order)."""
    out = TrackingOutcome(data["name"], data)
    for name, (res, metrics) in zip(controllers, runs, strict=True):
        out.results[name] = res
        out.metrics[name] = metrics
        table = metrics.get("feedforward", {}).pop(_TABLE, None)
        if table is not None:
            out.tables[name] = table
    return out


def run_tracking(data: dict[str, Any], bench: Bench, model: PlayHysteresis,
                 controllers: list[str] | None = None,
                 progress: Progress | None = None, *, workers: int = 1,
                 feedforward: FeedforwardSpec | None = None,
                 dynamics: Mapping[str, DynamicsModel] | None = None) -> TrackingOutcome:
    """Run each controller of a (timed) tracking scenario on the bench.

    ``workers`` threads run the controllers concurrently (see :func:`run_jobs`);
    the outcome is the same for any number.  ``feedforward`` shapes each controller's
    reference (:func:`tracking_jobs`).
    """
    names = list(controllers or data["controllers"])
    runs = run_jobs(tracking_jobs(data, bench, model, names, feedforward=feedforward,
                                  dynamics=dynamics), workers, progress)
    return tracking_outcome(data, names, runs)


def model_for(data: dict[str, Any], identified: PlayHysteresis | None, bench: Bench,
              source: str, folder: str | Path | None = None, *,
              progress: Callable[[str], None] | None = None) -> PlayHysteresis:
    """The model a tracking scenario uses: its ``[model].file`` (relative to ``folder``,
    the scenario file's, default the parent of ``source``); else ``identified``
    when it matches the scenario's ``[model]`` settings (operators, kind); else a
    fresh identification with those settings (cached: ``progress`` is told when the
    cache does not hold it yet)."""
    mod = data.get("model", {})
    if "file" in mod:
        path = Path(mod["file"])
        if not path.is_absolute() and folder is not None:
            path = Path(folder) / path
        elif not path.is_absolute() and not source.startswith("<"):
            path = Path(source).parent / path
        model = load_model(path)
        check_model_ranges(data, bench, load_model_meta(path), str(path))
        return model
    if identified is not None:
        kind = "asymmetric" if isinstance(identified, ModifiedPI) else "classical"
        if (mod.get("operators", identified.n_operators) == identified.n_operators
                and mod.get("kind", kind) == kind):
            return identified
    return identified_model({"model": mod}, bench, progress=progress)  # cached by content


def check_model_ranges(data: dict[str, Any], bench: Bench, meta: dict[str, Any],
                       where: str) -> None:
    """Warn (:class:`~piezodob.errors.ModelRangeWarning`) when a tracking scenario uses a
    model beyond what it was identified over: the bench's amplifier range beyond the
    identified input range, or the reference beyond the identified output range."""
    import warnings

    from piezodob.errors import ModelRangeWarning

    vin, xout = meta.get("input_range"), meta.get("output_range")
    amp = (bench.plant.v_min, bench.plant.v_max)
    if vin is not None and (amp[0] < vin[0] or amp[1] > vin[1]):
        warnings.warn(ModelRangeWarning(
            f"{where}: the amplifier range [{amp[0]:g}, {amp[1]:g}] V reaches beyond the "
            f"model's identified input range [{vin[0]:.4g}, {vin[1]:.4g}] V"), stacklevel=2)
    if xout is not None and "reference" in data:
        t = np.linspace(0.0, float(data["duration"]), 4001)
        x = reference_of(data).evaluate(t)[:, 0, 0]
        lo, hi = float(x.min()), float(x.max())
        if lo < xout[0] or hi > xout[1]:
            warnings.warn(ModelRangeWarning(
                f"{where}: the reference spans [{lo * 1e6:.4g}, {hi * 1e6:.4g}] um, beyond "
                f"the model's identified output range [{xout[0] * 1e6:.4g}, "
                f"{xout[1] * 1e6:.4g}] um"), stacklevel=2)


def resolve_controllers(scenario: Scenario, names: Sequence[str] | None = None) -> None:
    """Import the entry-point controllers a command is about to run, in a fixed order.

    Reading a scenario imports nothing; a command that runs controllers calls this
    first, before any identification or simulation, for exactly the controllers it runs
    (``names``, default the scenario's ``controllers``), in their order.  Each entry
    point ``"module:factory"``'s module is looked for on ``sys.path`` first, then in
    the scenario file's folder (:attr:`Scenario.folder`); importing it runs its code.
    Its factory is called later, when the controller is built for its run (with the
    identified model), and what it returns is checked like any controller.

    Raises
    ------
    ScenarioError
        Naming the scenario and the controller: a module that cannot be imported (what
        its code raised, ``SystemExit`` included), a missing factory.
    """
    from piezodob.experiments.registry import CONTROLLERS, is_entry_point, resolve_entry_point

    for name in list(scenario.data.get("controllers", [])) if names is None else names:
        if is_entry_point(name):
            try:
                resolve_entry_point(name, scenario.folder)
            except ParameterError as exc:
                raise ScenarioError(f"{scenario.source}: {exc}") from exc.__cause__
        elif name not in CONTROLLERS:
            raise ScenarioError(f"unknown controller {describe(name, 60)}; known: "
                                f"{', '.join(CONTROLLERS)} (or an entry point "
                                "'package.module:factory')")


def run_scenario(scenario: Scenario, *, quick: bool = False, controllers: list[str] | None
                 = None, identified: PlayHysteresis | None = None,
                 progress: Progress | None = None,
                 workers: int = 1) -> IdentificationOutcome | TrackingOutcome:
    """Run one scenario (``quick`` shortens it; ``workers`` threads run its independent
    simulations, with the same outcome for any number).

    Parameters
    ----------
    scenario : Scenario
        The scenario (:func:`~piezodob.experiments.config.load_scenario`).
    quick : bool, default False
        Its shortened version.
    controllers : list of str, optional
        A subset of its controllers (tracking scenarios).
    identified : PlayHysteresis, optional
        A model already identified on this bench, used when the scenario's ``[model]``
        settings match it (else the scenario identifies its own).
    progress : callable, optional
        Called with a short message as the work advances.
    workers : int, default 1
        Threads for the independent simulations."""
    data = scenario.timed(quick)
    bench = bench_from(data.get("bench", {}), data.get("plant"))
    if scenario.kind == "identification":
        if progress:
            progress(f"{scenario.name}: fit and validation")
        return run_identification(data, bench, workers=workers)
    resolve_controllers(scenario, controllers or None)
    check_tracking_memory(data, bench, controllers or data["controllers"])
    model = model_for(data, identified, bench, scenario.source, scenario.folder,
                      progress=progress)
    spec = scenario.feedforward
    dynamics = (file_dynamics(data, scenario.source, scenario.folder)
                if spec is not None and spec.kind == "inverse-dynamics" else None)
    return run_tracking(data, bench, model, controllers, progress, workers=workers,
                        feedforward=spec, dynamics=dynamics)


def file_dynamics(data: dict[str, Any], source: str, folder: str | Path | None = None
                  ) -> dict[str, DynamicsModel]:
    """The loop dynamics stored in the scenario's ``[model].file`` (relative to
    ``folder`` as :func:`model_for` resolves it), by loop name; empty without a file or
    a ``dynamics`` section."""
    from piezodob.experiments.modelio import load_all_dynamics

    mod = data.get("model", {})
    if "file" not in mod:
        return {}
    path = Path(mod["file"])
    if not path.is_absolute() and folder is not None:
        path = Path(folder) / path
    elif not path.is_absolute() and not source.startswith("<"):
        path = Path(source).parent / path
    return {loop: entry[0] for loop, entry in load_all_dynamics(path).items()}


def jsonable(obj: Any) -> Any:
    """Floats that JSON can hold (NaN/inf become None)."""
    if isinstance(obj, dict):
        return {k: jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if isinstance(obj, float | np.floating):
        f = float(obj)
        return f if math.isfinite(f) else None
    return obj


def dumps(obj: Any) -> str:
    """JSON text of ``obj`` (see :func:`jsonable`)."""
    return json.dumps(jsonable(obj), indent=2)
