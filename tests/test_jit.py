"""Cached entry points and inlined parts (:mod:`piezodob._jit`).

The end-to-end test runs fresh interpreters on an empty ``NUMBA_CACHE_DIR``, so that
the compilation it inspects really happens in that process:

1. the first process compiles the PID step's cached *entry point* from Python (what
   ``PIDFeedforward.step`` runs), so it lands in the cache;
2. the second loads that entry from the cache, then compiles the PID and ADRC loops
   (and the affine family's loop of the XY stage with ``LinearFeedback``).

A loop built on the cached entry could only link its machine code (no inlining); built
on the part twin it inlines everything.  The second process checks, in the loops'
optimized LLVM IR, that no call to a controller step, a tick function, the compensator
or the guard is left; that ``controller_step`` with the loop's literal kind compiled no
other controller; and that the parts shared by the two controllers (the guard, the
compensator behind it) were compiled once, whatever offsets the controllers pass.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
from numba.core.caching import NullCache

from piezodob._jit import entry, offset, part, part_of
from piezodob.control.compensator import guarded_voltage
from piezodob.control.pid import pid_ff_step

FIRST = textwrap.dedent(
    """
    import numpy as np
    from piezodob.experiments.registry import build_controller, probe_model
    ctrl = build_controller("pid-ff", probe_model())
    s = ctrl.initial_state()
    ctrl.step(s, 0, np.array([0.0, 1.0]), np.zeros((3, 1)), np.full(3, np.nan),
              np.zeros(1), np.zeros(len(ctrl.signal_names)))
    from piezodob.control.pid import pid_ff_step
    print(sum(pid_ff_step.stats.cache_misses.values()))
    """
)
SECOND = textwrap.dedent(
    """
    import json, re
    import numpy as np
    from piezodob.experiments.registry import build_controller, probe_model
    from piezodob.control import compiled
    from piezodob.control.compensator import guarded_voltage, inverse_voltage
    from piezodob.control.guard import guard_sample
    from piezodob.control.pid import KIND_PID_FF, pid_ff_step
    from piezodob.control.adrc import KIND_ADRC_FF
    from piezodob.plants.piezo import PiezoActuator
    from piezodob.sim import Constant, simulate
    from piezodob.sim.piezo import piezo_loops

    model = probe_model()
    ctrl = build_controller("pid-ff", model)
    s = ctrl.initial_state()
    ctrl.step(s, 0, np.array([0.0, 1.0]), np.zeros((3, 1)), np.full(3, np.nan),
              np.zeros(1), np.zeros(len(ctrl.signal_names)))
    out = {"entry_hits": sum(pid_ff_step.stats.cache_hits.values())}
    calls = {}
    for name, kind in (("pid-ff", KIND_PID_FF), ("adrc-ff", KIND_ADRC_FF)):
        simulate(PiezoActuator(), build_controller(name, model), Constant(50e-6), 0.01)
        loop = piezo_loops[kind]
        ir = "\\n".join(loop.inspect_llvm().values())
        called = set(re.findall(r"call [^@]*@(_ZN8piezodob[0-9A-Za-z_]*)", ir))
        # (the loop's Python wrapper calls the loop itself)
        calls[name] = sorted(c for c in called if "_make_loop" not in c)
    out["calls"] = calls
    out["steps_compiled"] = sorted(k for k, d in compiled.STEP_PARTS.items()
                                   if d.signatures)
    out["n_guarded_voltage"] = len(guarded_voltage.signatures)
    out["n_inverse_voltage"] = len(inverse_voltage.signatures)
    out["n_guard_sample"] = len(guard_sample.signatures)
    # the affine family's loop likewise (the XY stage with per-axis PI feedback)
    from piezodob.control import LinearFeedback
    from piezodob.control.basic import KIND_LINEAR_FEEDBACK
    from piezodob.plants.examples import xy_stage
    from piezodob.sim.affine import affine_loops
    simulate(xy_stage(), LinearFeedback(kp=2e5, ki=2e7, Ts=1e-3, n_coords=2),
             Constant([100e-6, 150e-6]), 0.01, engine="compiled")
    ir = "\\n".join(affine_loops[KIND_LINEAR_FEEDBACK].inspect_llvm().values())
    called = set(re.findall(r"call [^@]*@(_ZN8piezodob[0-9A-Za-z_]*)", ir))
    out["calls"]["affine linear-feedback"] = sorted(c for c in called if "_make_loop" not in c)
    print(json.dumps(out))
    """
)


def _run(code: str, cache: Path) -> str:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    env.pop("NUMBA_BOUNDSCHECK", None)
    res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, timeout=600, check=False)
    assert res.returncode == 0, res.stderr[-3000:]
    return res.stdout.strip().splitlines()[-1]


def test_loops_inline_their_parts_even_when_the_entries_are_cached(tmp_path: Path) -> None:
    cache = tmp_path / "numba-cache"
    assert int(_run(FIRST, cache)) >= 1  # compiled, hence now in the cache
    out = json.loads(_run(SECOND, cache))
    assert out["entry_hits"] >= 1  # the second process loaded the entry from the cache
    for name, called in out["calls"].items():
        # nothing of piezodob is called from the loop: all of it was inlined
        assert called == [], (name, called)
    from piezodob.control.adrc import KIND_ADRC_FF
    from piezodob.control.pid import KIND_PID_FF

    assert out["steps_compiled"] == sorted([KIND_PID_FF, KIND_ADRC_FF])
    assert out["n_guarded_voltage"] == 1
    assert out["n_inverse_voltage"] == 1
    assert out["n_guard_sample"] == 1


def test_parts_are_never_cached_and_twins_share_the_source() -> None:
    assert isinstance(guarded_voltage._cache, NullCache)
    assert guarded_voltage.targetoptions["forceinline"] is True
    assert not isinstance(pid_ff_step._cache, NullCache)
    twin = part_of(pid_ff_step)
    assert twin.py_func is pid_ff_step.py_func
    assert isinstance(twin._cache, NullCache)
    assert twin.targetoptions["_nrt"] is False  # the entry's options are kept
    back = entry(twin)
    assert not isinstance(back._cache, NullCache)
    assert "forceinline" not in back.targetoptions


def test_offset_is_typed_int64_not_a_literal() -> None:
    import numba

    @part()
    def pick(a, i):  # type: ignore[no-untyped-def]
        return a[i]

    lit, off = 2, offset(3)

    @numba.njit
    def both(a):  # type: ignore[no-untyped-def]
        return pick(a, lit) + pick(a, off)

    assert both(np.arange(5.0)) == 5.0
    # the literal compiled its own specialisation, the offset the general int64 one
    assert len(pick.signatures) == 2
    assert sum("Literal" not in str(sig) for sig in pick.signatures) == 1
    assert isinstance(off, np.int64) and off == 3
