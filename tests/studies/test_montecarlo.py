"""Monte Carlo studies: spread files, identity of results across pools and Dask,
worker loss, resume after SIGKILL, the store's refusals, ``--sample`` and bad input."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from piezodob.cli import main
from piezodob.experiments.config import load_scenario
from piezodob.studies.mcstore import MANIFEST, StoreError
from piezodob.studies.montecarlo import (
    MonteCarloError,
    MonteCarloStudy,
    run_montecarlo,
    sample_metrics,
)
from piezodob.studies.spread import (
    DEFAULT_SPREAD_TOML,
    Choice,
    Fixed,
    LogUniform,
    Normal,
    SpreadError,
    Uniform,
    load_spread,
    parse_spread,
)

SRC = str(Path(__file__).resolve().parents[2] / "src")

SCENARIO = """\
name = "mc-test"
kind = "tracking"
duration = 1.5
controllers = ["dob-smc"]
[reference]
offset_um = 150.0
amplitudes_um = [120.0]
omegas = [3.0]
[windows]
late = [0.5, 1.5]
[model]
operators = 6
"""

SPREAD = """\
name = "wide"
m = { dist = "uniform", lo = 0.7, hi = 1.3 }
k = { dist = "normal", mean = 1.0, sd = 0.05 }
hysteresis = { dist = "lognormal", sigma = 0.03 }
noise = { dist = "loguniform", lo = 0.5, hi = 2.0 }
creep = { dist = "choice", values = [0.5, 1.0, 1.5], weights = [1, 2, 1] }
delay = { dist = "choice", values = [false, true], weights = [3, 1] }
"""


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("mc-inputs")
    (d / "mc-test.toml").write_text(SCENARIO)
    (d / "wide.toml").write_text(SPREAD)
    return d / "mc-test.toml", d / "wide.toml"


def _study(files: tuple[Path, Path], n: int = 24, batch: int = 5, seed: int = 7,
           controller: str = "dob-smc") -> MonteCarloStudy:
    return MonteCarloStudy(load_scenario(str(files[0])), controller, n,
                           load_spread(str(files[1])), seed=seed, batch_size=batch)


def _equal(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert set(a) == set(b)
    for k in a:
        assert np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f"), k


@pytest.fixture(scope="module")
def serial(files, tmp_path_factory) -> dict[str, np.ndarray]:
    """The reference: in-process, one batch after the other."""
    res = run_montecarlo(_study(files), tmp_path_factory.mktemp("serial"), pool="threads",
                         workers=1)
    return res.columns


# ---- spread files ------------------------------------------------------------------------
def test_default_spread_is_documented_one() -> None:
    s = load_spread("default")
    assert s.distribution("m") == Uniform(0.8, 1.2) == s.distribution("k") == \
        s.distribution("c")
    assert s.distribution("hysteresis") == Uniform(0.95, 1.05)
    assert s.distribution("noise") == LogUniform(0.5, 2.0)
    assert s.distribution("delay") == Choice((False, True), (1.0, 1.0))
    assert s.distribution("creep") == Fixed(1.0)
    assert s.noise_seed == "per-sample"
    draws = [s.sample(0, i).variant for i in range(400)]
    assert all(0.8 <= v.m <= 1.2 and 0.5 <= v.noise <= 2.0 for v in draws)
    assert 120 < sum(v.delay for v in draws) < 280


def test_spread_roundtrip_and_every_distribution(files) -> None:
    s = load_spread(str(files[1]))
    assert isinstance(s.distribution("k"), Normal)
    assert s.distribution("k").lo == pytest.approx(0.8)  # mean -/+ 4 sd by default
    back = parse_spread(tomllib.loads(s.to_toml()), "back.toml")
    assert back.fingerprint() == s.fingerprint()
    v = [s.sample(3, i).variant for i in range(300)]
    assert {x.creep for x in v} == {0.5, 1.0, 1.5}
    assert all(0.7 <= x.m <= 1.3 and 0.8 <= x.k <= 1.2 and x.c == 1.0 for x in v)


def test_sample_depends_on_seed_and_index_only(files) -> None:
    s = load_spread(str(files[1]))
    assert s.sample(5, 17) == s.sample(5, 17)
    assert s.samples(5, range(10, 20))[7] == s.sample(5, 17)
    assert s.sample(5, 17) != s.sample(6, 17)
    # a parameter's draws do not move when another parameter's distribution changes
    other = parse_spread(tomllib.loads(SPREAD.replace("lo = 0.7, hi = 1.3",
                                                      "lo = 0.9, hi = 1.0")), "x")
    assert other.sample(5, 17).variant.k == s.sample(5, 17).variant.k
    assert other.sample(5, 17).seed == s.sample(5, 17).seed


@pytest.mark.parametrize("text, match", [
    ("m = { dist = 'uniform', lo = 1.2, hi = 0.8 }", "negative width"),
    ("k = { dist = 'normal', mean = 1.0, sd = -0.1 }", "'k.sd'"),
    ("c = { dist = 'lognormal', sigma = -1 }", "'c.sigma'"),
    ("m = { dist = 'gauss', mean = 1 }", "unknown distribution 'gauss'"),
    ("mass = 1.1", "unknown parameter 'mass'"),
    ("creep = { dist = 'choice', values = [] }", "non-empty list"),
    ("creep = { dist = 'choice', values = [1, 2], weights = [1] }", "'creep.weights'"),
    ("creep = { dist = 'choice', values = [1, 2], weights = [0, 0] }", "sum to 0"),
    ("m = { dist = 'uniform', lo = 0.8 }", "missing key 'm.hi'"),
    ("m = { lo = 0.8, hi = 1.2 }", "missing key 'm.dist'"),
    ("m = { dist = 'uniform', lo = 0.8, hi = 1.2, sd = 1 }", "unknown key 'm.sd'"),
    ("m = { dist = 'uniform', lo = -0.1, hi = 1.2 }", "outside its allowed range"),
    ("m = { dist = 'normal', mean = 1.0, sd = 0.3 }", "outside its allowed range"),
    ("noise = { dist = 'loguniform', lo = 0, hi = 2 }", "loguniform needs lo > 0"),
    ("delay = { dist = 'uniform', lo = 0, hi = 1 }", "unknown distribution 'uniform'"),
    ("delay = { dist = 'choice', values = [0, 1] }", "true/false"),
    ("m = 0", r"expected a number in \[0.001, 1000\]"),
    ("m = 1e300", r"expected a number in \[0.001, 1000\]"),
    ("m = { dist = 'uniform', lo = 0.8, hi = 1e9 }", "outside its allowed range"),
    ("name = 'empty'", "the spread sets no parameter"),
    ("noise_seed = 'sometimes'", "noise_seed"),
    ("m = 'big'", "a number or a table"),
])
def test_bad_spreads_one_line_naming_file_and_key(tmp_path, text, match) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text + "\n")
    with pytest.raises(SpreadError, match=match) as err:
        load_spread(str(f))
    assert isinstance(err.value, ValueError)
    assert str(err.value).startswith(str(f)) and "\n" not in str(err.value)


def test_spread_files_that_are_not_there_or_not_toml(tmp_path) -> None:
    with pytest.raises(SpreadError, match="no such spread file"):
        load_spread(str(tmp_path / "nope.toml"))
    (tmp_path / "broken.toml").write_text("m = {")
    with pytest.raises(SpreadError, match=r"broken\.toml"):
        load_spread(str(tmp_path / "broken.toml"))
    assert "uniform" in DEFAULT_SPREAD_TOML


# ---- identity of results -----------------------------------------------------------------
def test_serial_rows_complete_and_stored(serial, files) -> None:
    assert serial["sample"].tolist() == list(range(24))
    assert not serial["diverged"].any()
    assert np.all(serial["rms_error_m"] > 0) and "window_late_rms_error_m" in serial
    s = load_spread(str(files[1]))
    assert serial["m"][13] == s.sample(7, 13).variant.m


def test_batch_size_and_process_pool_do_not_change_results(serial, files, tmp_path) -> None:
    res = run_montecarlo(_study(files, batch=4), tmp_path / "proc", workers=2)
    _equal(res.columns, serial)
    table = pq.read_table(tmp_path / "proc" / "samples")  # pyarrow reads the store directly
    assert table.num_rows == 24


def test_dask_local_cluster_and_worker_killed_mid_run(serial, files, tmp_path) -> None:
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster, Client(cluster) as client:
        res = run_montecarlo(_study(files), tmp_path / "dask", dask=cluster.scheduler_address)
        _equal(res.columns, serial)

        killed: list[int] = []

        def kill_one(b: int, finished: int) -> None:
            if killed:
                return
            busy = [w for w, keys in client.processing().items() if keys]
            pids = client.run(os.getpid, workers=busy[:1] or None)
            pid = next(iter(pids.values()))
            os.kill(pid, signal.SIGKILL)
            killed.append(finished)

        res2 = run_montecarlo(_study(files, batch=2), tmp_path / "dask-kill",
                              dask=cluster.scheduler_address, on_batch=kill_one)
        assert killed and killed[0] < 12  # the kill happened with batches left
        _equal(res2.columns, serial)


def test_resume_after_sigkill_completes_identically(serial, files, tmp_path) -> None:
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "piezodob.cli", "montecarlo", str(files[0]), "--controller",
           "dob-smc", "--n", "24", "--spread", str(files[1]), "--seed", "7", "--batch", "1",
           "--workers", "1", "--out", str(out)]
    env = {**os.environ, "PYTHONPATH": SRC}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:
            if (out / "samples").is_dir() and any((out / "samples").glob("batch-*.parquet")):
                break
            time.sleep(0.005)
        os.killpg(proc.pid, signal.SIGKILL)  # the CLI and its worker process
    finally:
        proc.wait()
    # finished batches: the files (the manifest may lag one batch behind the last rename;
    # the resume recognises such a file)
    done_at_kill = list((out / "samples").glob("batch-*.parquet"))
    assert 1 <= len(done_at_kill) < 24
    assert len(json.loads((out / MANIFEST).read_text())["finished"]) <= len(done_at_kill)
    rc = main([*cmd[3:], "--resume", "--json"])
    assert rc == 0
    table = pq.read_table(out / "samples")
    assert table.num_rows == 24  # no duplicate rows
    assert sorted(table.column("sample").to_pylist()) == list(range(24))
    res = run_montecarlo(_study(files, batch=1), out, resume=True, pool="threads", workers=1)
    _equal(res.columns, serial)


# ---- the store refuses other studies -----------------------------------------------------
def test_store_of_another_study_is_refused(files, tmp_path) -> None:
    out = tmp_path / "store"
    run_montecarlo(_study(files, n=3, batch=3), out, pool="threads", workers=1)
    with pytest.raises(StoreError, match="another study"):
        run_montecarlo(_study(files, n=3, batch=3, controller="pid-ff"), out, resume=True,
                       pool="threads", workers=1)
    with pytest.raises(StoreError, match="seed"):
        run_montecarlo(_study(files, n=3, batch=3, seed=8), out, resume=True,
                       pool="threads", workers=1)
    with pytest.raises(StoreError, match="--resume"):
        run_montecarlo(_study(files, n=3, batch=3), out, pool="threads", workers=1)
    sine = MonteCarloStudy(load_scenario("sine"), "dob-smc", 3, load_spread(str(files[1])),
                           seed=7, batch_size=3, quick=True)
    rc = main(["montecarlo", "sine", "--quick", "--controller", "dob-smc", "--n", "3",
               "--spread", str(files[1]), "--seed", "7", "--batch", "3", "--resume",
               "--out", str(out)])
    assert rc == 2 and sine.identity()["scenario"] == "sine"


# ---- CLI -----------------------------------------------------------------------------------
def test_cli_json_summary_report_and_sample_rerun(files, tmp_path, capsys) -> None:
    out = tmp_path / "cli"
    rc = main(["montecarlo", str(files[0]), "--controller", "dob-smc", "--n", "6",
               "--spread", str(files[1]), "--seed", "7", "--workers", "1", "--out", str(out),
               "--json"])
    assert rc == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1
    summary = json.loads(lines[0])
    assert summary["completed"] == 6 and summary["diverged"] == 0
    for m in ("rms_error_um", "max_error_um", "rms_voltage_rate_v_per_s", "saturated_ticks"):
        assert set(summary["metrics"][m]) >= {"p50", "p95", "p99", "max"}
    assert "late" in summary["windows"]
    html = (out / "montecarlo.html").read_text()
    assert "data:image/png;base64," in html and "--sample" in html
    worst = summary["worst"][0]
    argv = worst["command"].split()[1:]
    assert argv[argv.index("--sample") + 1] == str(worst["sample"])
    rc = main(argv)
    assert rc == 0
    rerun = json.loads(capsys.readouterr().out)
    row = {k: v[0] for k, v in pq.read_table(out / "samples").filter(
        pq.read_table(out / "samples").column("sample").to_numpy() == worst["sample"]
    ).to_pydict().items()}
    assert rerun["montecarlo"]["row"] == row  # bit for bit
    c = rerun["scenarios"]["mc-test"]["controllers"]["dob-smc"]
    assert c["rms_error_um"] == pytest.approx(row["rms_error_m"] * 1e6, rel=1e-12)


def test_sample_metrics_equal_rows(serial, files) -> None:
    st = _study(files)
    for i in (0, 11, 23):
        row = sample_metrics(st, i)["row"]
        for k, v in row.items():
            assert v == serial[k][i].item() or (v != v and serial[k][i] != serial[k][i]), k


@pytest.mark.parametrize("argv, match", [
    (["montecarlo", "no-such-scenario", "--controller", "dob-smc", "--n", "2", "--spread",
      "default"], "unknown scenario"),
    (["montecarlo", "sine", "--controller", "nope", "--n", "2", "--spread", "default"],
     "unknown controller"),
    (["montecarlo", "sine", "--controller", "dob-smc", "--n", "0", "--spread", "default"],
     "--n must be >= 1"),
    (["montecarlo", "sine", "--controller", "dob-smc", "--n", "2", "--spread",
      "missing.toml"], "no such spread file"),
    (["montecarlo", "identification", "--controller", "dob-smc", "--n", "2", "--spread",
      "default"], "tracking scenario"),
    (["montecarlo", "sine", "--controller", "dob-smc", "--n", "2", "--spread", "default",
      "--dask", "not an address"], "scheduler address"),
    (["simulate", "sine", "--controller", "dob-smc", "--sample", "-1", "--spread",
      "default"], "--sample must be >= 0"),
])
def test_cli_bad_input_exit_2_one_line(argv, match, tmp_path, capsys) -> None:
    rc = main([*argv, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert match in err and len(err.splitlines()) == 1


def test_unreachable_scheduler_fails_fast_with_one_line(tmp_path) -> None:
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t0 = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-m", "piezodob.cli", "montecarlo", "sine", "--controller",
         "dob-smc", "--n", "2", "--spread", "default", "--quick", "--dask",
         f"tcp://127.0.0.1:{port}", "--out", str(tmp_path / "o")],
        env={**os.environ, "PYTHONPATH": SRC}, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "cannot reach the Dask scheduler" in lines[0]
    assert time.monotonic() - t0 < 30  # a few seconds of timeout, plus the interpreter
    assert not (tmp_path / "o").exists()  # nothing written


def test_spread_reaching_an_invalid_plant_fails_before_any_run(files, tmp_path) -> None:
    f = tmp_path / "creep.toml"
    f.write_text('creep = { dist = "uniform", lo = 1, hi = 100 }\n')
    st = MonteCarloStudy(load_scenario(str(files[0])), "dob-smc", 4, load_spread(str(f)))
    with pytest.raises(MonteCarloError, match="creep = 100"):
        run_montecarlo(st, tmp_path / "o", pool="threads", workers=1)
    assert not (tmp_path / "o").exists()


def test_study_validation(files) -> None:
    sc = load_scenario(str(files[0]))
    sp = load_spread("default")
    with pytest.raises(MonteCarloError, match="n must be"):
        MonteCarloStudy(sc, "dob-smc", 0, sp)
    with pytest.raises(MonteCarloError, match="unknown controller"):
        MonteCarloStudy(sc, "nope", 3, sp)
    with pytest.raises(MonteCarloError, match="batch size"):
        MonteCarloStudy(sc, "dob-smc", 3, sp, batch_size=0)
    with pytest.raises(ValueError, match="unknown gain 'nope'"):
        MonteCarloStudy(sc, "dob-smc", 3, sp, gains={"nope": 1.0})
    st = MonteCarloStudy(sc, "dob-smc", 3, sp, gains={"L": 100})
    assert st.gains == {"L": 100.0} and st.identity()["gains"] == {"L": 100.0}
    assert MonteCarloStudy(sc, "dob-smc", 10_000, sp).batch_size >= 1


def test_gains_reach_the_runs(serial, files, tmp_path) -> None:
    st = MonteCarloStudy(load_scenario(str(files[0])), "dob-smc", 2,
                         load_spread(str(files[1])), seed=7, batch_size=2, gains={"L": 100.0})
    res = run_montecarlo(st, tmp_path / "g", pool="threads", workers=1)
    assert res.columns["m"].tolist() == serial["m"][:2].tolist()  # same samples
    assert not np.array_equal(res.columns["rms_error_m"], serial["rms_error_m"][:2])
    assert sample_metrics(st, 1)["row"]["rms_error_m"] == res.columns["rms_error_m"][1]
    assert "L" in json.loads((tmp_path / "g" / MANIFEST).read_text())["identity"]["gains"]


def test_summary_counts_divergence_and_saturation_and_orders_the_worst(files, tmp_path
                                                                        ) -> None:
    from piezodob.report.montecarlo import write_montecarlo_report
    from piezodob.studies.montecarlo import summarize

    st = _study(files, n=5)
    n = 5
    cols = {"sample": np.arange(n), "m": np.ones(n), "c": np.ones(n), "k": np.ones(n),
            "hysteresis": np.ones(n), "creep": np.ones(n), "noise": np.ones(n),
            "delay": np.zeros(n, bool), "seed": np.arange(n),
            "rms_error_m": np.array([1e-8, 2e-8, np.nan, 4e-8, 3e-8]),
            "max_error_m": np.array([2e-8, 3e-8, np.inf, 5e-8, 4e-8]),
            "rms_voltage_rate_v_per_s": np.full(n, 10.0),
            "saturated_ticks": np.array([0, 3, 9, 0, 0]),
            "diverged": np.array([False, False, True, False, False]),
            "window_late_rms_error_m": np.full(n, 1e-8)}
    s = summarize(st, cols)
    assert (s["diverged"], s["saturated"]) == (1, 2)
    assert s["p_diverged"] == pytest.approx(0.2) and s["p_saturated"] == pytest.approx(0.4)
    assert s["metrics"]["rms_error_um"]["max"] == pytest.approx(0.04)  # diverged left out
    assert [w["sample"] for w in s["worst"][:3]] == [2, 3, 4]
    assert s["worst"][0]["rms_error_um"] is None and s["worst"][0]["diverged"]
    json.dumps(s, allow_nan=False)
    html = write_montecarlo_report(tmp_path, s, cols).read_text()
    assert "--sample 2" in html and "0.2" in html
