"""Compile closed loops ahead, on the second core, when the numba cache is cold.

A first ``piezodob reproduce`` on a fresh cache spends most of its time compiling: the
identification's kernels, then one closed loop per controller kind.  Numba compiles
under one lock per process, so those compilations run one after the other.  When the
loops of some kinds are not cached, :func:`start` launches a child process that
compiles them (running a controller of each kind for one tick on the default bench,
so that the loops get exactly the argument types of every run) and writes them to the
cache, while this process goes on (``reproduce``: the identification, then the loops
of the other kinds, :func:`compile_loops`).  :meth:`Precompiler.wait` then waits for
the child; its loops are loaded from the cache when first called.  Each kind's loop
has a cache index of its own (:func:`piezodob._jit.own_index`), so the two processes
never write the same index.

Nothing depends on the child: if it fails, is stopped or is not started (a warm cache,
one core, a cache directory private to each process, ``PIEZODOB_NO_PRECOMPILE=1``),
each loop is compiled where it is first called, as without it, and the results are
the same.

Run: ``python -m piezodob.experiments.precompile NAME [NAME ...]`` (the child).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from typing import IO

__all__ = ["DISABLE_ENV", "Precompiler", "compile_loops", "loops_cached", "one_per_kind",
           "start"]

#: set to a true value (``1``, ``true``, ``yes``, ``on``) to never start the child
DISABLE_ENV = "PIEZODOB_NO_PRECOMPILE"
_TRUE_VALUES = frozenset({"1", "true", "yes", "on"})
#: how long :meth:`Precompiler.wait` waits for the child at most [s]
WAIT_S = 600.0


def one_per_kind(names: Iterable[str], skip: Iterable[int] = ()) -> list[str]:
    """The first controller of each compiled kind among ``names``, leaving out the kinds
    in ``skip`` (builds each controller once, on the registry's probe model)."""
    from piezodob.experiments.registry import build_controller, probe_model

    model = probe_model()
    seen = set(skip)
    out = []
    for name in names:
        kind = int(build_controller(name, model).kind)
        if kind not in seen:
            seen.add(kind)
            out.append(name)
    return out


def loops_cached(kinds: Iterable[int]) -> bool:
    """Whether the numba cache holds a compiled loop of every controller kind in
    ``kinds`` (True when that cannot be told, so that nothing is started)."""
    from piezodob.sim.piezo import piezo_loops

    try:
        for kind in kinds:
            loop = piezo_loops[kind]
            cache = loop._cache
            # an entry of this closure: its key without the signature (numba's _index_key)
            _, magic, hashes = cache._index_key(None, loop.targetctx.codegen())
            if not any(key[1:] == (magic, hashes) for key in cache._cache_file._load_index()):
                return False
    except Exception:  # numba's private cache API changed: assume cached
        return True
    return True


def _cache_is_shared(kinds: Iterable[int]) -> bool:
    """Whether another process would use the cache directory of these kinds' loops too
    (not the per-process fallback of :mod:`piezodob._numba_cache`)."""
    from piezodob import _numba_cache
    from piezodob.sim.piezo import piezo_loops

    private = _numba_cache._private_tmp_dir
    if private is None:
        return True
    try:
        paths = [os.path.abspath(piezo_loops[k]._cache._cache_path) for k in kinds]
    except Exception:  # numba's private cache API changed
        return False
    return not any(path.startswith(os.path.abspath(private)) for path in paths)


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

    def __init__(self, proc: subprocess.Popen[bytes], log: IO[bytes]) -> None:
        self._proc = proc
        self._log = log
        #: the last line the child wrote to stderr, when it failed
        self.error = ""

    def wait(self, timeout: float = WAIT_S) -> bool:
        """Wait for the child; True if it finished and succeeded (else :attr:`error`
        says why).  A child still running after ``timeout`` is stopped (the loops it did
        not write are compiled where they are used)."""
        try:
            rc = self._proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.stop()
            self.error = f"still compiling after {timeout:g} s: stopped"
            return False
        if rc != 0:
            self._log.seek(0)
            lines = self._log.read().decode("utf-8", "replace").strip().splitlines()
            self.error = f"exit {rc}" + (f": {lines[-1]}" if lines else "")
        return rc == 0

    def stop(self) -> None:
        """Stop the child if it still runs, and release its log."""
        if self._proc.poll() is None:
            self._proc.kill()
            self._proc.wait()
        self._log.close()


def start(ahead: Mapping[int, str]) -> Precompiler | None:
    """Start compiling, in a child process, the loop of each ``kind: controller name``
    of ``ahead`` if the cache lacks any of them, the cache is shared between processes
    and a second core is there; None otherwise (also when the child cannot start)."""
    if os.environ.get(DISABLE_ENV, "").strip().lower() in _TRUE_VALUES:
        return None
    if (os.cpu_count() or 1) < 2 or loops_cached(ahead) or not _cache_is_shared(ahead):
        return None
    try:
        log = tempfile.TemporaryFile()
    except OSError:
        return None
    try:
        proc = subprocess.Popen([sys.executable, "-m", "piezodob.experiments.precompile",
                                 *ahead.values()], stdin=subprocess.DEVNULL,
                                stdout=subprocess.DEVNULL, stderr=log)
    except (OSError, ValueError):
        log.close()
        return None
    return Precompiler(proc, log)


def main(argv: Sequence[str] | None = None) -> int:
    """The child: compile the loops of the controllers named in ``argv``."""
    compile_loops(list(sys.argv[1:] if argv is None else argv))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
