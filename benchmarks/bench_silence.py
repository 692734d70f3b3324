"""The longest silence on stderr of each command a user runs (issue 27).  Prints JSON.

Usage::

    python benchmarks/bench_silence.py [--tty] [--only NAME,NAME] [--speed S] [--mc-n N]

Each command runs as a child process (``python -m piezodob``, the tree on
``PYTHONPATH``) with stderr to a pipe, as a log or a CI job sees it (``_Progress``
writes a line every 5 s there), or with ``--tty`` to a pseudo-terminal (the line is
rewritten in place: each ``\\r`` is an update).  Every stderr update is timestamped as
it arrives; a command's longest silence is the longest gap between its start, its
updates and its end.  The targets of issue 27: no silence above 2 s on a terminal; in
a log no gap above the 5 s cadence (plus the polling slack of the heartbeat).

The commands, in order, share a fresh model cache (``PIEZODOB_CACHE_DIR`` in a
temporary directory), so the first one (``simulate``) pays the bench's model
identification, as a first run after installing does:

- ``simulate sine --quick``, ``reproduce --quick``;
- ``tune sine --controller smc --budget 60 --quick``;
- ``montecarlo sine --controller smc --n 256 --spread default --quick``;
- ``learn sine --controller smc --iterations 3 --quick``;
- ``export-c --controller smc``;
- against a ``sim-controller`` started on loopback at ``--speed`` (default 20) times
  real time: ``hw identify`` (the default 10 x 20 s triangle), ``identify --lag auto``
  on the record it wrote, ``hw feedforward`` with its model, ``hw learn --iterations 2``.

For each: ``wall_s``, ``cpu_s`` (the child's user + system, ``os.wait4``),
``max_silence_s`` and when it began (``silence_from_s``), the number of stderr updates
and the exit code; where a command gave a time left, ``first_eta``: the first one
(``eta_s``), when it was said and how long the command then really took.  Nothing is asserted.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import pty
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

SINE = "sine"


Update = tuple[float, str]


def _lines_pipe(p: subprocess.Popen[bytes], t0: float) -> list[Update]:
    assert p.stderr is not None
    return [(time.perf_counter() - t0, raw.decode(errors="replace").strip())
            for raw in iter(p.stderr.readline, b"")]


def _lines_tty(fd: int, t0: float) -> list[Update]:
    """The updates written to a terminal (``\\r`` or ``\\n`` ends one), timed."""
    out: list[Update] = []
    rest = b""
    while True:
        try:
            chunk = os.read(fd, 4096)
        except OSError:  # EIO: the child closed its end
            break
        if not chunk:
            break
        now = time.perf_counter() - t0
        *done, rest = re.split(rb"[\r\n]", rest + chunk)
        out.extend((now, d.decode(errors="replace").strip()) for d in done)
    return out


def _first_eta(updates: list[Update], wall: float) -> dict[str, float] | None:
    """The first "N s left" a command said, when, and how long the work it counted
    (the runs: until the first "N/N runs" update) then really took; ``to_exit_s``: to
    the command's end (the report written, the process gone)."""
    done = next((t for t, text in updates
                 if (m := re.search(r"(\d+)/(\d+) runs", text)) and m[1] == m[2]), wall)
    for t, text in updates:
        m = re.search(r"(\d+) s left", text)
        if m:
            return {"said_at_s": round(t, 2), "eta_s": float(m.group(1)),
                    "actual_left_s": round(done - t, 2), "to_exit_s": round(wall - t, 2)}
    return None


def run_timed(cmd: list[str], env: dict[str, str], cwd: Path, tty: bool = False
              ) -> dict[str, Any]:
    """Run ``cmd``; the times of its stderr updates, its wall and CPU time."""
    t0 = time.perf_counter()
    if tty:
        master, slave = pty.openpty()
        p = subprocess.Popen(cmd, env=env, cwd=cwd, stdout=subprocess.DEVNULL,
                             stderr=slave)
        os.close(slave)
        updates = _lines_tty(master, t0)
        os.close(master)
    else:
        p = subprocess.Popen(cmd, env=env, cwd=cwd, stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE)
        updates = _lines_pipe(p, t0)
    _, status, usage = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    p.returncode = os.waitstatus_to_exitcode(status)
    edges = [0.0, *(t for t, _ in updates), wall]
    gaps = [(b - a, a) for a, b in itertools.pairwise(edges)]
    gap, start = max(gaps)
    out: dict[str, Any] = {
        "wall_s": round(wall, 2), "cpu_s": round(usage.ru_utime + usage.ru_stime, 2),
        "max_silence_s": round(gap, 2), "silence_from_s": round(start, 2),
        "stderr_updates": len(updates), "exit": p.returncode}
    eta = _first_eta(updates, wall)
    if eta is not None:
        out["first_eta"] = eta
    if p.returncode != 0:
        out["stderr_tail"] = [u for _, u in updates[-3:]]
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", default=None, help="comma-separated command names")
    ap.add_argument("--tty", action="store_true",
                    help="stderr to a pseudo-terminal (the line rewritten in place) "
                    "instead of a pipe")
    ap.add_argument("--mc-n", type=int, default=256, help="montecarlo's --n (256)")
    ap.add_argument("--speed", type=float, default=20.0,
                    help="the sim-controller's speed (default 20x real time)")
    a = ap.parse_args()
    only = set(a.only.split(",")) if a.only else None
    py = [sys.executable, "-m", "piezodob"]
    results: dict[str, Any] = {"load1_before": round(os.getloadavg()[0], 2),
                               "speed": a.speed, "stderr": "tty" if a.tty else "pipe"}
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
                ("montecarlo", ["montecarlo", SINE, "--controller", "smc", "--n", str(a.mc_n),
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
                results[name] = run_timed([*py, *args], env, d, a.tty)
                print(f"{name}: {results[name]}", file=sys.stderr, flush=True)
        finally:
            srv.terminate()
            srv.wait(timeout=10)
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
