"""Compile the closed loops ahead, on the second core, when the numba cache is cold.

A first ``piezodob reproduce`` on a fresh cache spends most of its time compiling: the
identification's kernels, then one closed loop per controller kind.  Numba compiles
under one lock per process, so those compilations run one after the other.  When the
loops are not cached yet, :func:`start` launches a child process that compiles them
(running each built-in controller for one tick on the default bench, so the loops get
exactly the argument types of every run) and writes them to the cache, while this
process goes on (``reproduce``: the identification, then the other loops with
:func:`compile_loops`).  :meth:`Precompiler.wait` then waits for the child; its loops
are loaded from the cache when first called.

Nothing depends on the child: if it fails, is killed or is not started (a warm cache,
one core, ``PIEZODOB_NO_PRECOMPILE=1``), each loop is compiled where it is first
called, as without it, and the results are the same.

Run: ``python -m piezodob.experiments.precompile NAME [NAME ...]`` (the child).
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Sequence

__all__ = ["DISABLE_ENV", "Precompiler", "compile_loops", "loops_cached", "start"]

#: set to ``1`` to never start the child
DISABLE_ENV = "PIEZODOB_NO_PRECOMPILE"
#: how long :meth:`Precompiler.wait` waits for the child at most [s]
WAIT_S = 600.0


def _kinds(names: Sequence[str]) -> list[int]:
    from piezodob.experiments.registry import build_controller, probe_model

    model = probe_model()
    return sorted({int(build_controller(n, model).kind) for n in names})


def loops_cached(names: Sequence[str]) -> bool:
    """Whether the numba cache holds a compiled loop of the kind of every controller in
    ``names`` (True when that cannot be told, so that nothing is started)."""
    from piezodob.sim.piezo import piezo_loops

    try:
        for kind in _kinds(names):
            loop = piezo_loops[kind]
            cache = loop._cache
            # the loops of all kinds share one index (one Python function); an entry is
            # this kind's if its key has this closure's hashes (the key without the
            # signature: numba's _index_key)
            _, magic, hashes = cache._index_key(None, loop.targetctx.codegen())
            if not any(key[1:] == (magic, hashes) for key in cache._cache_file._load_index()):
                return False
    except Exception:  # numba's private cache API changed: assume cached
        return True
    return True


def compile_loops(names: Sequence[str]) -> None:
    """Compile (or load) the loop of each controller in ``names``: one tick of it on the
    default bench, as :mod:`piezodob.experiments.runner` builds a run."""
    import numpy as np

    from piezodob.experiments.bench import bench_from
    from piezodob.experiments.registry import build_controller, probe_model
    from piezodob.sim import Constant, simulate

    bench = bench_from({})
    model = probe_model()
    for name in names:
        ctrl = build_controller(name, model, Ts=bench.Ts)
        simulate(bench.plant, ctrl, Constant(np.array([50e-6])), bench.Ts, **bench.kwargs())


class Precompiler:
    """A running child process compiling loops (see :func:`start`)."""

    def __init__(self, proc: subprocess.Popen[bytes]) -> None:
        self._proc = proc

    def wait(self, timeout: float = WAIT_S) -> bool:
        """Wait for the child; True if it finished and succeeded.  A child still running
        after ``timeout`` is stopped (the loops it did not write are compiled here)."""
        try:
            return self._proc.wait(timeout=timeout) == 0
        except subprocess.TimeoutExpired:
            self.stop()
            return False

    def stop(self) -> None:
        """Stop the child if it still runs."""
        if self._proc.poll() is None:
            self._proc.kill()
            self._proc.wait()


def start(names: Sequence[str]) -> Precompiler | None:
    """Start compiling the loops of the controllers ``names`` in a child process, if the
    cache lacks any of them and a second core is there; None otherwise."""
    if os.environ.get(DISABLE_ENV) == "1" or (os.cpu_count() or 1) < 2:
        return None
    if loops_cached(names):
        return None
    proc = subprocess.Popen([sys.executable, "-m", "piezodob.experiments.precompile",
                             *names], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    return Precompiler(proc)


def main(argv: Sequence[str] | None = None) -> int:
    """The child: compile the loops of the controllers named in ``argv``."""
    compile_loops(list(sys.argv[1:] if argv is None else argv))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
