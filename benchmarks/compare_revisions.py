"""The engine's speed at two or more git revisions, measured side by side.  Prints JSON.

These machines' speed drifts by 2x within minutes, so figures from separate runs say
little about a change, and even runs one after the other can mislead.  This script
checks each revision out into a temporary git worktree (building its C engine there
when it has one: ``setup.py`` with ``src/piezodob/_c/mod_*.c``) and starts one
long-lived child process per revision (its own code, its own warm numba cache for a
numba revision: the running environment must then have numba installed).  It then asks the
children in turn for one timing at a time (revision A, B, A, B, ..., each sample
well under a second), so that a slow spell hits every revision alike.  It reports,
per figure, each revision's median and the median over the rounds of the paired ratio
to the first revision's sample of the same round (a ratio above 1 is better for the
rates, worse for ``fixed_cost_s`` and ``compile_seconds_cold``, which are times).

Figures (the cases of ``benchmarks/bench_sim.py``, on the revision's own code; one
sample each):

fixed_cost_s
    Median of 21 one-tick ``simulate()`` calls of the Fig. 13 case.
control_steps_per_s
    Ticks per second of 5 s of the Fig. 13 loop (``mdob-smc``, every channel recorded).
loop_steps_per_s:<name>
    Ticks per second of 2 s of the same loop with each built-in controller of
    ``bench_sim.CONTROLLERS`` (gains from the registry, the identified model).
batch_steps_per_s_1, batch_steps_per_s_2
    ``simulate_batch`` on 1 and 2 threads, one call: ``K = 16`` runs of 10 s
    (``bench_sim``'s plant variants and batch settings).
compile_seconds_cold (with ``--cold``; not interleaved: one process per sample, the
revisions alternating)
    ``bench_sim.py --compile-probe`` on an empty ``NUMBA_CACHE_DIR``: everything a
    first ``piezodob reproduce`` compiles (with the revision's own controller list).

Revisions from 8a7bccf on (the first with engine v2's ``bench_sim``) have what the
children call.

Run: ``python benchmarks/compare_revisions.py [REV ...] [--rounds N] [--cold N]``
(default revisions: ``8a7bccf HEAD``; ``.`` is the current checkout, uncommitted
changes included).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
BASE_FIGURES = ("fixed_cost_s", "control_steps_per_s", "batch_steps_per_s_1",
                "batch_steps_per_s_2")

# one child per revision: reads a figure's name per line, answers its sample as JSON
CHILD = r"""
import dataclasses, json, os, statistics, sys, time
import numpy as np
root = sys.argv[1]
sys.path[:0] = [os.path.join(root, "src"), os.path.join(root, "benchmarks")]
import bench_sim as B
import piezodob
from piezodob.sim import simulate_batch
if not piezodob.__file__.startswith(root):
    raise SystemExit(f"imported {piezodob.__file__}, not the revision under {root}")
case = B._build_case()
ts, bench = case["Ts"], case["bench"]
rng = np.random.default_rng(B.BATCH_SEED)  # bench_sim's plant variants, K = 16
plants = [dataclasses.replace(case["plant"], m=case["plant"].m * a, c=case["plant"].c * b,
                              k=case["plant"].k * c) for a, b, c in rng.uniform(0.8, 1.2, (16, 3))]
def timed(f):
    t0 = time.perf_counter()
    f()
    return time.perf_counter() - t0
def fixed():
    return statistics.median(timed(lambda: B._run(case, ts)) for _ in range(21))
def fig13():
    return round(5.0 / ts) / timed(lambda: B._run(case, 5.0))
def batch(threads):
    run = lambda: simulate_batch(plants, [case["controller"]] * len(plants), case["reference"],
                                 B.BATCH_DURATION, seeds=list(range(len(plants))), Ts=ts,
                                 n_sub=bench.n_sub, sensors=bench.sensor, dac=bench.dac,
                                 force=case["force"], threads=threads)
    return len(plants) * round(B.BATCH_DURATION / ts) / timed(run)
jobs = {"fixed_cost_s": fixed, "control_steps_per_s": fig13,
        "batch_steps_per_s_1": lambda: batch(1), "batch_steps_per_s_2": lambda: batch(2)}
for name in B.CONTROLLERS:
    ctrl = B.build_controller(name, case["model"], Ts=ts)
    jobs["loop_steps_per_s:" + name] = (
        lambda ctrl=ctrl: round(2.0 / ts) / timed(lambda: B._run(case, 2.0, ctrl)))
for f in jobs.values():  # warm-up: compile or load every loop, period matrices
    f()
print("ready", flush=True)
for line in sys.stdin:
    name = line.strip()
    print(json.dumps(jobs[name]() if name in jobs else None), flush=True)
"""


def _env(root: Path, cache: str) -> dict[str, str]:
    return {**os.environ, "NUMBA_CACHE_DIR": cache, "PYTHONPATH": str(root / "src")}


class _Child:
    """A revision's long-lived measuring process."""

    def __init__(self, root: Path, cache: str) -> None:
        self.proc = subprocess.Popen([sys.executable, "-c", CHILD, str(root)],
                                     env=_env(root, cache), stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True)

    def _line(self) -> str:
        line = self.proc.stdout.readline() if self.proc.stdout is not None else ""
        if not line:
            raise RuntimeError(f"child {self.proc.args[-1]} ended ({self.proc.wait()})")
        return line.strip()

    def wait_ready(self) -> None:
        while self._line() != "ready":  # (anything the imports print comes first)
            pass

    def sample(self, figure: str) -> float | None:
        """One sample of ``figure`` (None: the revision does not measure it)."""
        stdin = self.proc.stdin
        if stdin is None:
            raise RuntimeError("child has no stdin")
        stdin.write(figure + "\n")
        stdin.flush()
        value = json.loads(self._line())
        return None if value is None else float(value)

    def close(self) -> None:
        """End the child (it stops at the end of its input); kill it if it does not."""
        if self.proc.stdin is not None:
            self.proc.stdin.close()
        try:
            self.proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def _cold(root: Path, tmp: Path) -> float:
    with tempfile.TemporaryDirectory(dir=tmp) as cache:
        out = subprocess.run([sys.executable, str(root / "benchmarks" / "bench_sim.py"),
                              "--compile-probe"], env=_env(root, cache), capture_output=True,
                             text=True, check=False)
    if out.returncode != 0:
        raise RuntimeError(f"compile probe of {root} failed:\n{out.stderr[-3000:]}")
    return float(json.loads(out.stdout.strip().splitlines()[-1])["total"])


def _resolve(rev: str) -> str:
    """The revision's short commit (``.`` stays ``.``)."""
    if rev == ".":
        return "."
    return subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", rev],
                          capture_output=True, text=True, check=True).stdout.strip()


def _checkout(sha: str, tmp: Path) -> Path:
    """A directory holding the tree of ``sha`` (the checkout itself for ``.``), its C
    engine built in place if it has one."""
    if sha == ".":
        return REPO
    path = tmp / f"rev-{sha}"
    subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", "-f", str(path),
                    sha], capture_output=True, text=True, check=True)
    if (path / "setup.py").exists() and list((path / "src/piezodob/_c").glob("mod_*.c")):
        print(f"building the C engine of {sha}", file=sys.stderr)
        subprocess.run([sys.executable, "setup.py", "-q", "build_ext", "--inplace"], cwd=path,
                       capture_output=True, text=True, check=True)
    return path


def _figures() -> list[str]:
    """Every figure: the base ones and one loop per controller of this checkout's
    ``bench_sim.CONTROLLERS``."""
    sys.path.insert(0, str(REPO / "benchmarks"))
    import bench_sim

    return [*BASE_FIGURES, *(f"loop_steps_per_s:{n}" for n in bench_sim.CONTROLLERS)]


def _summary(samples: dict[str, dict[str, list[float]]], first: str) -> dict[str, Any]:
    med = {sha: {k: statistics.median(v) for k, v in figs.items() if v}
           for sha, figs in samples.items()}
    paired = {sha: {k: statistics.median(a / b for a, b in zip(v, samples[first][k],
                                                              strict=True))
                    for k, v in figs.items() if v and samples[first].get(k)}
              for sha, figs in samples.items()}
    return {"median": med, "paired_ratio_to_first": paired}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("revs", nargs="*", default=["8a7bccf", "HEAD"])
    parser.add_argument("--rounds", type=int, default=15)
    parser.add_argument("--cold", type=int, default=0, metavar="N",
                        help="also N cold compile probes per revision")
    args = parser.parse_args()
    if args.rounds < 1 or args.cold < 0:
        parser.error("--rounds must be >= 1 and --cold >= 0")
    with tempfile.TemporaryDirectory(prefix="piezodob_revs_") as tmp_s:
        tmp = Path(tmp_s)
        trees: list[tuple[str, Path]] = []
        children: list[_Child] = []
        try:
            for rev in args.revs:
                sha = _resolve(rev)
                if sha in [t[0] for t in trees]:
                    raise SystemExit(f"revision {rev} ({sha}) is given twice")
                trees.append((sha, _checkout(sha, tmp)))
            for sha, path in trees:
                print(f"starting {sha}", file=sys.stderr)
                children.append(_Child(path, str(tmp / f"cache-{sha}")))
                children[-1].wait_ready()
            figures = _figures()
            samples: dict[str, dict[str, list[float]]] = {
                sha: {f: [] for f in figures} for sha, _ in trees}
            pairs = list(zip(trees, children, strict=True))
            for i in range(args.rounds):
                print(f"round {i + 1}/{args.rounds}", file=sys.stderr)
                for fig in figures:  # every other round in reverse order: no position bias
                    for (sha, _), child in (pairs if i % 2 == 0 else pairs[::-1]):
                        value = child.sample(fig)
                        if value is not None:
                            samples[sha][fig].append(value)
            for c in children:
                c.close()
            children = []
            for i in range(args.cold):
                for sha, path in (trees if i % 2 == 0 else trees[::-1]):
                    print(f"cold compile {i + 1}/{args.cold}: {sha}", file=sys.stderr)
                    samples[sha].setdefault("compile_seconds_cold", []).append(
                        _cold(path, tmp))
        finally:
            for c in children:
                c.proc.kill()
                c.proc.wait()
            for _, path in trees:
                if path != REPO:
                    subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force",
                                    str(path)], capture_output=True, check=False)
            subprocess.run(["git", "-C", str(REPO), "worktree", "prune"], capture_output=True,
                           check=False)
    print(json.dumps({"revisions": [sha for sha, _ in trees], "rounds": args.rounds,
                      **_summary(samples, trees[0][0]), "samples": samples}, indent=2))


if __name__ == "__main__":
    main()
