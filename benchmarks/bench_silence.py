"""The longest silence on stderr of each command a user runs (issue 27).  Prints JSON.

Usage::

    python benchmarks/bench_silence.py [--only NAME,NAME] [--speed S]

Each command runs as a child process (``python -m piezodob``, the tree on
``PYTHONPATH``) with stderr to a pipe, as a log or a CI job sees it (not a terminal:
``_Progress`` writes a line every 5 s there).  Every stderr line is timestamped as it
arrives; a command's longest silence is the longest gap between its start, its stderr
lines and its end.  The target of issue 27: no silence above 2 s on a terminal, i.e.
no gap above the 5 s log cadence plus a little in a log.

The commands, in order, share a fresh model cache (``PIEZODOB_CACHE_DIR`` in a
temporary directory), so the first one (``simulate``) pays the bench's model
identification, as a first run after installing does:

- ``simulate sine --quick``, ``reproduce --quick``;
- ``tune sine --controller smc --budget 60 --quick``;
- ``montecarlo sine --controller smc --n 64 --spread default --quick``;
- ``learn sine --controller smc --iterations 3 --quick``;
- ``export-c --controller smc``;
- against a ``sim-controller`` started on loopback at ``--speed`` (default 20) times
  real time: ``hw identify`` (the default 10 x 20 s triangle), ``identify --lag auto``
  on the record it wrote, ``hw feedforward`` with its model, ``hw learn --iterations 2``.

For each: ``wall_s``, ``cpu_s`` (the child's user + system, ``os.wait4``),
``max_silence_s`` and when it began (``silence_from_s``), the number of stderr lines and
the exit code.  Nothing is asserted.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

SINE = "sine"


def run_timed(cmd: list[str], env: dict[str, str], cwd: Path) -> dict[str, Any]:
    """Run ``cmd``; the timestamps of its stderr lines, its wall and CPU time."""
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, env=env, cwd=cwd, stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE)
    stamps: list[float] = []
    lines: list[str] = []
    assert p.stderr is not None
    for raw in iter(p.stderr.readline, b""):
        stamps.append(time.perf_counter() - t0)
        lines.append(raw.decode(errors="replace").rstrip())
    _, status, usage = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    p.returncode = os.waitstatus_to_exitcode(status)
    edges = [0.0, *stamps, wall]
    gaps = [(b - a, a) for a, b in itertools.pairwise(edges)]
    gap, start = max(gaps)
    out: dict[str, Any] = {"wall_s": round(wall, 2),
                           "cpu_s": round(usage.ru_utime + usage.ru_stime, 2),
                           "max_silence_s": round(gap, 2), "silence_from_s": round(start, 2),
                           "stderr_lines": len(lines), "exit": p.returncode}
    if p.returncode != 0:
        out["stderr_tail"] = lines[-3:]
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", default=None, help="comma-separated command names")
    ap.add_argument("--speed", type=float, default=20.0,
                    help="the sim-controller's speed (default 20x real time)")
    a = ap.parse_args()
    only = set(a.only.split(",")) if a.only else None
    py = [sys.executable, "-m", "piezodob"]
    results: dict[str, Any] = {"load1_before": round(os.getloadavg()[0], 2),
                               "speed": a.speed}
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        env = {**os.environ, "PIEZODOB_CACHE_DIR": str(d / "cache"),
               "PYTHONUNBUFFERED": "1"}
        srv = subprocess.Popen([*py, "sim-controller", "--port", "0", "--speed",
                                str(a.speed)], env=env, cwd=d, stdout=subprocess.DEVNULL,
                               stderr=subprocess.PIPE, text=True)
        try:
            assert srv.stderr is not None
            line = srv.stderr.readline()
            port = line.split("listening on ")[1].split(" ")[0].rsplit(":", 1)[1]
            hw = ["--host", "127.0.0.1", "--port", port, "--client", "builtin"]
            ref = "sine:offset=150um,amplitude=120um,frequency=1"
            commands: list[tuple[str, list[str]]] = [
                ("simulate", ["simulate", SINE, "--quick"]),
                ("reproduce", ["reproduce", "--quick", "--out", "rep"]),
                ("tune", ["tune", SINE, "--controller", "smc", "--budget", "60", "--quick",
                          "--out", "tune"]),
                ("montecarlo", ["montecarlo", SINE, "--controller", "smc", "--n", "64",
                                "--spread", "default", "--quick", "--out", "mc"]),
                ("learn", ["learn", SINE, "--controller", "smc", "--iterations", "3",
                           "--quick", "--out", "learn"]),
                ("export-c", ["export-c", "--controller", "smc", "--out", "c"]),
                ("hw-identify", ["hw", "identify", *hw, "--out", "hwid"]),
                ("identify-lag-auto", ["identify", "hwid/record.csv", "--lag", "auto",
                                       "--out", "lag-model.json"]),
                ("hw-feedforward", ["hw", "feedforward", *hw, "--model", "hwid/model.json",
                                    "--reference", ref, "--out", "hwff"]),
                ("hw-learn", ["hw", "learn", *hw, "--model", "hwid/model.json",
                              "--reference", ref, "--iterations", "2", "--out", "hwlearn"]),
            ]
            for name, args in commands:
                if only is not None and name not in only:
                    continue
                results[name] = run_timed([*py, *args], env, d)
                print(f"{name}: {results[name]}", file=sys.stderr, flush=True)
        finally:
            srv.terminate()
            srv.wait(timeout=10)
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
