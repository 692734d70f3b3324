"""Time of ``piezodob tune`` (issue 26's targets), as a user runs it (prints JSON).

Usage::

    python benchmarks/bench_tune_time.py [--controller mdob-smc1] [--scenario sine]
                                         [--robust] [--workload]

Each run is the command line in a fresh process (start-up, imports, identification or
the cache, the tuning, the cliff check, the outputs), with the default budget (2000):

1. ``cold``: ``piezodob tune sine --controller mdob-smc1`` with an empty model cache
   (``PIEZODOB_CACHE_DIR`` a new folder): the first tune on a bench (target <= 30 s);
2. ``warm``: the same command again, the identified model read from the cache (target
   <= 20 s);
3. ``--robust``: also ``--robust delay-mck`` (10 variants per candidate), warm;
4. ``--workload``: also the built-in default workload (no scenario), warm.

Wall and CPU time (the child's user + system, ``resource.getrusage``) per run; the
machine may be shared, so the CPU time is the steadier figure.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

TARGETS_S = {"cold": 30.0, "warm": 20.0}


def _run(argv: list[str], env: dict[str, str]) -> dict[str, float | int]:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "piezodob", *argv], env=env,
                          capture_output=True, text=True, check=False)
    wall = time.monotonic() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if proc.returncode != 0:
        sys.stderr.write(proc.stderr)
    return {"wall_s": round(wall, 2), "cpu_s": round(cpu, 2), "exit": proc.returncode}


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; print one JSON object."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--controller", default="mdob-smc1")
    p.add_argument("--scenario", default="sine")
    p.add_argument("--robust", action="store_true")
    p.add_argument("--workload", action="store_true")
    args = p.parse_args(argv)
    out: dict[str, object] = {"controller": args.controller, "scenario": args.scenario,
                              "cpus": os.cpu_count(), "load_avg": os.getloadavg()[0]}
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "PIEZODOB_CACHE_DIR": os.path.join(tmp, "cache")}
        base = ["--quiet", "tune", "--controller", args.controller, "--out",
                os.path.join(tmp, "out")]
        out["cold"] = _run([*base, args.scenario], env)
        out["warm"] = _run([*base, args.scenario], env)
        if args.robust:
            out["robust_delay_mck"] = _run([*base, args.scenario, "--robust", "delay-mck"],
                                           env)
        if args.workload:
            out["default_workload"] = _run(base, env)
    out["targets_s"] = TARGETS_S
    out["met"] = {k: out[k]["wall_s"] <= v for k, v in TARGETS_S.items()}  # type: ignore[index]
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
