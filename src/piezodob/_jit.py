"""How the package's kernels are compiled: cached entry points and inlined parts.

Two kinds of compiled function, so that the speed of a loop never depends on what the
numba cache happens to hold:

*Entry points* (``@numba.njit(cache=True, ...)``)
    The functions Python calls: the simulation loops, the controllers' ``step``
    kernels, the fitting kernels.  Cached on disk (numba's own cache).
*Parts* (:func:`part`)
    Every function the simulation's loops and the controllers' kernels call (the tick
    functions, the compensator, the guard, the plant's period, the forces, ...).  (The
    fitting kernels of :mod:`piezodob.hysteresis` still call cached entry points; they
    are not on a loop's path.)  Compiled into each caller and inlined there by
    LLVM (``forceinline``: the ``alwaysinline`` attribute), and **never cached on their
    own**.  A cached function reaches a new caller only as machine code, which LLVM
    cannot inline: the caller would pass every array as a struct on each call (measured
    about 4x slower for the affine RK4 loop).  An uncached part is always compiled from
    its IR when a caller is, so it is always inlined; a cached caller holds its parts'
    code inlined, so a warm cache compiles nothing.

    Numba's own ``inline="always"`` inlines at the level of its IR instead: the callee's
    IR is deep-copied into every call site and typed again there, which made the first
    ``piezodob reproduce`` on a fresh cache spend most of its time compiling
    (``benchmarks/compile_profile.py``).  A part is typed once per signature and
    process, however many callers it has.

A part that Python also calls often gets a cached twin (:func:`entry`) over the same
Python function, and an entry point that kernels also call gets an inlined twin
(:func:`part_of`); the source is one function either way.

A part is compiled once per distinct argument *type*, and numba types a module-level
Python ``int`` passed as an argument as a literal of its value: a helper called with
three different literal offsets compiles three times.  Callers pass such offsets
through :func:`offset` (a numpy ``int64`` constant: the same value, typed ``int64``),
so that one compiled helper serves all of them; LLVM still folds the constant after
inlining.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numba
import numpy as np

__all__ = ["entry", "offset", "own_index", "part", "part_of"]

_NOT_COPIED = ("forceinline", "inline")


def part(**options: Any) -> Callable[[Callable[..., Any]], Any]:
    """Decorator: compile a function as a part (inlined into its callers, not cached).

    Parameters
    ----------
    **options
        numba ``njit`` options (``_nrt``, ...); ``forceinline`` and ``cache`` are set
        here.  ``error_model`` defaults to ``"numpy"`` (IEEE results, a division by
        zero gives inf or NaN, as in the loops, whose finiteness checks catch it): an
        option a part leaves unset numba takes from whichever caller compiles it first.
    """
    return numba.njit(forceinline=True, cache=False, **{"error_model": "numpy", **options})


def _options(dispatcher: Any) -> dict[str, Any]:
    return {k: v for k, v in dispatcher.targetoptions.items()
            if k not in _NOT_COPIED and k != "nopython"}


def entry(dispatcher: Any) -> Any:
    """A cached entry point over the Python function of the part ``dispatcher`` (same
    options), for calls from Python."""
    return numba.njit(cache=True, **_options(dispatcher))(dispatcher.py_func)


def part_of(dispatcher: Any) -> Any:
    """An inlined part over the Python function of the entry point ``dispatcher`` (same
    options), for calls from other kernels."""
    return part(**_options(dispatcher))(dispatcher.py_func)


def own_index(fn: Callable[..., Any], tag: object) -> Callable[..., Any]:
    """``fn`` (a closure made once per ``tag``, before ``njit``) renamed so that numba
    keeps its cache entries in an index file of its own.  Numba names the index after
    the function's ``__qualname__`` and does not lock it: two processes compiling two
    closures of one function at once (:mod:`piezodob.experiments.precompile`) could
    otherwise lose an entry, or point one at the other's machine code."""
    fn.__qualname__ = f"{fn.__qualname__}_{tag}"
    return fn


def offset(i: int) -> np.int64:
    """Offset ``i`` typed ``int64`` by numba (not a literal of its value), for passing
    a layout's slot to a shared part (see the module docstring)."""
    return np.int64(i)
