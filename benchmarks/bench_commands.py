"""Wall and CPU time of the commands README quotes (prints JSON; nothing is asserted).

Usage::

    python benchmarks/bench_commands.py [--repeats N] [--cold N] [--full] [--suite]

Each command runs as a child process, the way a user starts it.  For every run it
records the wall time, the CPU time of the child and of every process it waited for
(user + system, from ``os.wait4``/``RUSAGE_CHILDREN``), and the machine's one-minute
load average just before the run, so that a figure quoted from it says how busy the
machine was.  A ``cold`` run first deletes the bytecode caches (``__pycache__``) of
the piezodob package it runs, so that its modules are compiled to bytecode again: what
the first run after ``git clone`` and ``pip install -e`` pays (pip compiles the
dependencies' bytecode at install, not an editable project's; the C engine is built at
install, so nothing else is compiled at run time; a numba revision's cold run also gets
an empty ``NUMBA_CACHE_DIR``); ``warm`` runs reuse the caches the first warm run
filled.  The children run without ``PYTHONDONTWRITEBYTECODE`` (a user's default: a
sandbox that sets it would otherwise make every "warm" run recompile the package; the
JSON's ``parent_dont_write_bytecode`` says whether this shell had it).

- ``reproduce --quick``: cold (``--cold`` runs) and warm (``--repeats`` runs);
- ``simulate sine --quick``: cold and warm;
- ``analyze sine --controller mdob-smc1 --json`` (margins only: python-control is not
  imported) and ``... --out`` (the report: python-control and the figures): cold and warm;
- with ``--full``: the full ``reproduce``, cold and warm;
- with ``--suite``: the whole test suite (``python -m pytest -q``), once, warm.

The JSON holds each run and, per command, the median wall and CPU time.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]


def _cpu_children() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run_timed(cmd: list[str], env: dict[str, str] | None = None,
              cwd: Path | None = None) -> dict[str, Any]:
    """Run ``cmd`` to its end; its wall time, CPU time and the load before it."""
    load = os.getloadavg()[0]
    cpu0 = _cpu_children()
    t0 = time.perf_counter()
    p = subprocess.run(cmd, env=env, cwd=cwd, stdout=subprocess.DEVNULL,
                       stderr=subprocess.PIPE, text=True, check=False)
    wall = time.perf_counter() - t0
    cpu = _cpu_children() - cpu0
    out: dict[str, Any] = {"wall_s": round(wall, 2), "cpu_s": round(cpu, 2),
                           "load1_before": round(load, 2), "exit": p.returncode}
    if p.returncode != 0:
        out["stderr_tail"] = p.stderr[-500:]
    return out


def _package_dir() -> Path:
    """The directory of the piezodob package the commands run (found without importing
    it)."""
    spec = importlib.util.find_spec("piezodob")
    if spec is None or not spec.submodule_search_locations:
        raise SystemExit("piezodob is not importable here")
    return Path(next(iter(spec.submodule_search_locations)))


def _summary(runs: list[dict[str, Any]]) -> dict[str, Any]:
    return {"runs": runs,
            "median_wall_s": round(statistics.median(r["wall_s"] for r in runs), 2),
            "median_cpu_s": round(statistics.median(r["cpu_s"] for r in runs), 2)}


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; print one JSON object."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=3, help="warm runs per command")
    p.add_argument("--cold", type=int, default=1, help="cold-cache runs per command")
    p.add_argument("--full", action="store_true", help="also the full reproduce, warm")
    p.add_argument("--suite", action="store_true", help="also the test suite, once")
    p.add_argument("--only", default=None,
                   help="comma-separated labels to run (e.g. 'simulate sine --quick')")
    args = p.parse_args(argv)
    exe = [sys.executable, "-m", "piezodob"]
    # bytecode caches written as on a user's machine (see the module docstring)
    base_env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    commands = {"reproduce --quick": ["reproduce", "--quick"],
                "simulate sine --quick": ["simulate", "sine", "--quick"],
                "analyze sine --controller mdob-smc1 --json":
                    ["analyze", "sine", "--controller", "mdob-smc1", "--json"],
                "analyze sine --controller mdob-smc1 --out":
                    ["analyze", "sine", "--controller", "mdob-smc1"]}
    if args.full:
        commands["reproduce"] = ["reproduce"]
    if args.only:
        keep = [s.strip() for s in args.only.split(",")]
        commands = {k: v for k, v in commands.items() if k in keep}
    result: dict[str, Any] = {
        "cpus": os.cpu_count(), "python": platform.python_version(),
        "machine": platform.machine(), "date": time.strftime("%Y-%m-%d %H:%M UTC",
                                                             time.gmtime()),
        "parent_dont_write_bytecode": bool(os.environ.get("PYTHONDONTWRITEBYTECODE")),
        "commands": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for label, sub in commands.items():
            entry: dict[str, Any] = {}
            out = Path(tmp) / "out"
            extra = ["--out", str(out)] if sub[0] == "reproduce" or label.endswith(
                "--out") else []
            # every command's first run after an install (no JIT: the full run's too)
            cold = []
            for i in range(args.cold):
                fresh = Path(tmp) / f"cache-{'-'.join(sub)}-{i}"  # new for every run
                for cache in _package_dir().rglob("__pycache__"):
                    shutil.rmtree(cache, ignore_errors=True)
                env = {**base_env, "NUMBA_CACHE_DIR": str(fresh / "numba")}
                cold.append(run_timed([*exe, *sub, *extra], env=env))
                print(f"{label} cold {i + 1}: {cold[-1]}", file=sys.stderr)
            if cold:
                entry["cold"] = _summary(cold)
            run_timed([*exe, *sub, *extra], env=base_env)  # fills the warm cache
            warm = []
            for i in range(args.repeats):
                warm.append(run_timed([*exe, *sub, *extra], env=base_env))
                print(f"{label} warm {i + 1}: {warm[-1]}", file=sys.stderr)
            entry["warm"] = _summary(warm)
            result["commands"][label] = entry
        if args.suite:
            suite = run_timed([sys.executable, "-m", "pytest", "-q", "-p",
                               "no:cacheprovider"], env=base_env, cwd=ROOT)
            print(f"suite: {suite}", file=sys.stderr)
            result["suite"] = suite
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
