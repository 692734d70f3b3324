"""Independent jobs on a thread pool (experiments.runner.run_jobs / iter_jobs), and the
fast outputs of ``reproduce`` that rely on it: same results for any number of workers,
CSV text identical to ``np.savetxt``, decimated plot lines that keep the extremes."""

from __future__ import annotations

import io
import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from piezodob.experiments.bench import bench_from
from piezodob.experiments.budget import error_budget
from piezodob.experiments.config import load_scenario
from piezodob.experiments.runner import (
    Job,
    iter_jobs,
    run_jobs,
    run_scenario,
    run_tracking,
    tracking_jobs,
)
from piezodob.report.csvtext import format_csv, write_csv
from piezodob.report.figures import decimate


def _slow_square(i: int, delay: float) -> int:
    time.sleep(delay)
    return i * i


def _jobs(n: int = 12) -> list[Job[int]]:
    # later jobs finish first: completion order is not job order
    return [Job(_slow_square, (i, 0.002 * (n - i)), label=f"job {i}") for i in range(n)]


# --- the concurrency helper -------------------------------------------------------------

@pytest.mark.parametrize("workers", [1, 2, 4, 16])
def test_results_are_in_job_order_for_any_number_of_workers(workers: int) -> None:
    expected = [i * i for i in range(12)]
    assert run_jobs(_jobs(), workers) == expected
    assert run_jobs(_jobs(), workers, start_order=list(range(12))[::-1]) == expected
    assert run_jobs([lambda i=i: i + 1 for i in range(5)], workers) == [1, 2, 3, 4, 5]
    assert run_jobs([], workers) == []


def test_default_workers_and_bad_arguments() -> None:
    assert run_jobs(_jobs(3)) == [0, 1, 4]
    with pytest.raises(ValueError, match="workers must be >= 1, got 0"):
        run_jobs(_jobs(3), 0)
    with pytest.raises(ValueError, match="start_order must be a permutation"):
        run_jobs(_jobs(3), 2, start_order=[0, 0, 1])


def _fail(msg: str, delay: float = 0.0) -> int:
    time.sleep(delay)
    raise RuntimeError(msg)


@pytest.mark.parametrize("workers", [1, 3])
def test_an_exception_propagates_with_its_message(workers: int) -> None:
    jobs = [*_jobs(4), Job(_fail, ("job 4 diverged at t = 1.5 s",)), *_jobs(4)]
    with pytest.raises(RuntimeError, match=r"^job 4 diverged at t = 1\.5 s$"):
        run_jobs(jobs, workers)


def test_the_first_failure_in_job_order_wins() -> None:
    # job 1 fails late, job 3 early: the error is job 1's, as in a serial run
    jobs = [Job(_slow_square, (0, 0.0)), Job(_fail, ("first", 0.05)),
            Job(_slow_square, (2, 0.0)), Job(_fail, ("second", 0.0))]
    for workers in (1, 4):
        with pytest.raises(RuntimeError, match=r"^first$"):
            run_jobs(jobs, workers)


def test_a_failure_cancels_the_jobs_not_started() -> None:
    started: list[int] = []

    def work(i: int) -> int:
        started.append(i)
        if i == 0:
            raise ValueError("boom")
        time.sleep(0.01)
        return i

    with pytest.raises(ValueError, match="boom"):
        run_jobs([Job(work, (i,)) for i in range(200)], 2)
    assert len(started) < 200


def test_results_come_while_later_jobs_run() -> None:
    # job 1 waits until the caller has received job 0's result: iter_jobs must hand
    # results over one by one, not after the whole batch
    got_first = threading.Event()

    def second() -> bool:
        return got_first.wait(timeout=10.0)

    with iter_jobs([Job(_slow_square, (3, 0.0)), Job(second)], 2) as results:
        assert next(results) == 9
        got_first.set()
        assert next(results) is True
        with pytest.raises(StopIteration):
            next(results)


def test_progress_reports_each_label_once_from_any_thread() -> None:
    seen: list[str] = []
    threads: set[str] = set()
    inside = threading.Lock()

    def progress(msg: str) -> None:
        assert inside.acquire(blocking=False), "progress called concurrently"
        try:
            seen.append(msg)
            threads.add(threading.current_thread().name)
            time.sleep(0.001)
        finally:
            inside.release()

    run_jobs(_jobs(), 4, progress)
    assert sorted(seen) == sorted(f"job {i}" for i in range(12))
    seen.clear()
    run_jobs(_jobs(), 1, progress)
    assert seen == [f"job {i}" for i in range(12)]


# --- simulations: serial and threaded runs agree -----------------------------------------

@pytest.fixture(scope="module")
def identified():
    return run_scenario(load_scenario("identification"), quick=True, workers=2)


def test_identification_is_the_same_serial_and_threaded(identified) -> None:
    serial = run_scenario(load_scenario("identification"), quick=True, workers=1)
    assert serial.metrics == identified.metrics
    for name, trace in serial.traces.items():
        for key, arr in trace.items():
            np.testing.assert_array_equal(arr, identified.traces[name][key])


def _short(name: str, duration: float) -> dict:
    data = load_scenario(name).timed(True)
    data["duration"] = duration
    data["windows"] = {}
    return data


def test_tracking_jobs_serial_and_threaded_agree(identified) -> None:
    data = _short("force-dob-on", 3.0)
    bench = bench_from(data.get("bench", {}))
    serial = run_jobs(tracking_jobs(data, bench, identified.model), 1)
    threaded = run_jobs(tracking_jobs(data, bench, identified.model), 3)
    assert [m for _, m in serial] == [m for _, m in threaded]
    for (a, _), (b, _) in zip(serial, threaded, strict=True):
        for attr in ("t", "reference", "x", "xdot", "y", "u", "v", "actuator_force",
                     "external_force"):
            np.testing.assert_array_equal(getattr(a, attr), getattr(b, attr))
        assert a.signals.keys() == b.signals.keys()
        for key in a.signals:
            np.testing.assert_array_equal(a.signals[key], b.signals[key])
    oc = run_tracking(data, bench, identified.model, workers=2)
    assert list(oc.metrics) == list(data["controllers"])
    assert list(oc.metrics.values()) == [m for _, m in serial]


def test_error_budget_reusing_the_scenario_run(identified) -> None:
    # the budget's baseline is the scenario's own mdob-smc run: passing that run
    # gives the same rows as running it again
    data = _short("sine", 1.5)
    bench = bench_from(data.get("bench", {}))
    oc = run_tracking(data, bench, identified.model, ["mdob-smc"])
    fresh = error_budget(data, bench, identified.model, workers=1)
    reused = error_budget(data, bench, identified.model, baseline=oc.results["mdob-smc"],
                          workers=2)
    assert json.dumps(fresh) == json.dumps(reused)
    assert fresh[0]["cause"] == "baseline" and fresh[0]["change_pct"] == 0.0


def test_reproduce_outputs_do_not_depend_on_the_workers(tmp_path: Path) -> None:
    from piezodob.report.reproduce import reproduce

    a = reproduce(tmp_path / "serial", quick=True, workers=1)
    b = reproduce(tmp_path / "threaded", quick=True, workers=2)
    assert a["markdown"] == b["markdown"]
    for rel in ("metrics.json", *(f"traces/{n}.csv" for n in
                                  ("sine", "multisine", "force-dob-late", "force-dob-on"))):
        assert (tmp_path / "serial" / rel).read_bytes() == \
            (tmp_path / "threaded" / rel).read_bytes(), rel


# --- CSV text identical to np.savetxt ----------------------------------------------------

def _savetxt(data: np.ndarray, header: list[str]) -> bytes:
    buf = io.StringIO()
    np.savetxt(buf, data, delimiter=",", header=",".join(header), comments="", fmt="%.10g")
    return buf.getvalue().encode()


def test_csv_text_is_byte_identical_to_savetxt(tmp_path: Path) -> None:
    special = [0.0, -0.0, np.nan, -np.nan, np.inf, -np.inf, 1.0, 10.0, 1e9, 9999999999.0,
               9999999999.5, 99999.999995, 1e10, 1e-4, 9.9999999995e-5, 1e-5, 0.5,
               123456.7891, 1e300, -1e-300, 5e-324, 1.7976931348623157e308, 0.1, 1 / 3,
               1e22, 1e23, 1e-13, 1e-14, 1e31, 1e32, 12345678905.0, 0.00012345678905, 2.5e-5]
    with np.errstate(over="ignore"):
        cells = [w for v in special for w in (v, -v, np.nextafter(v, np.inf),
                                              np.nextafter(v, -np.inf))]
    rng = np.random.default_rng(7)
    bits = rng.integers(-2**63, 2**63 - 1, 20000 * 3, dtype=np.int64).view(np.float64)
    ties = (rng.integers(10**9, 10**10, 3000) + 0.5) * 10.0 ** rng.integers(-12, 8, 3000)
    scaled = rng.standard_normal(9000) * 10.0 ** rng.integers(-20, 20, 9000)
    for data in (np.array(cells).reshape(-1, 4), bits.reshape(-1, 3),
                 ties.reshape(-1, 3), scaled.reshape(-1, 9),
                 np.column_stack([np.arange(5000) * 1e-3, rng.standard_normal(5000) * 150])):
        header = [f"c{i}:x_um" for i in range(data.shape[1])]
        expected = _savetxt(data, header)
        assert format_csv(data, header) == expected
        write_csv(tmp_path / "t.csv", data, header)
        assert (tmp_path / "t.csv").read_bytes() == expected
    assert format_csv(np.zeros((0, 2)), ["a", "b"]) == b"a,b\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.csv"]  # no temporaries left
    with pytest.raises(ValueError, match="2-D"):
        format_csv(np.zeros(3))


# --- decimated plot lines ----------------------------------------------------------------

def test_decimate_keeps_every_bucket_extreme_in_order() -> None:
    rng = np.random.default_rng(3)
    n = 75_000
    t = np.arange(n) * 1e-3
    y = np.cumsum(rng.standard_normal(n))
    y[12_345] = 1e3  # one-sample spike
    td, yd = decimate(t, y, buckets=1000)
    assert 2000 <= td.size <= 4002
    assert np.all(np.diff(td) > 0)  # original order, no duplicates
    assert td[0] == t[0] and td[-1] == t[-1]
    assert yd.max() == y.max() == 1e3 and yd.min() == y.min()
    size = -(-n // 1000)
    for b in range(0, n, size):  # each bucket's extremes are kept
        sel = (td >= t[b]) & (td <= t[min(b + size, n) - 1])
        assert yd[sel].max() == y[b:b + size].max() and yd[sel].min() == y[b:b + size].min()
    # short lines are left alone; NaN is skipped when picking extremes
    short = np.arange(10.0)
    assert decimate(short, short)[0] is short
    y[:200] = np.nan
    _, yd = decimate(t, y, buckets=1000)
    assert np.isnan(yd[0]) and np.nanmax(yd) == 1e3
