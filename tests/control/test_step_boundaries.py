"""No input from Python crashes a built-in controller's ``step`` (issue 11, item 1):
arrays of the wrong length, dtype or shape, lists, read-only outputs, a negative or
non-integer ``k``; each raises the documented error.  The property test runs in a
subprocess so that a segmentation fault fails the test instead of killing the run."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

SRC = Path(__file__).resolve().parents[2] / "src"

SCRIPT = textwrap.dedent('''
    import numpy as np
    from hypothesis import given, settings, strategies as st, HealthCheck
    from piezodob.errors import DataError, PiezodobTypeError
    from piezodob.experiments.registry import CONTROLLERS, build_controller
    from piezodob.hysteresis import PrandtlIshlinskii

    MODEL = PrandtlIshlinskii([0.0, 20.0, 60.0], [2.6e-6, 0.4e-6, 0.2e-6])
    CTRLS = [build_controller(n, MODEL) for n in CONTROLLERS]
    NAMES = ("state", "y", "ref", "oracle", "u_out", "sig")

    def good(c):
        return {"state": c.initial_state(), "y": np.array([1e-4, 1.0]),
                "ref": np.zeros((3, 1)), "oracle": np.full(3, np.nan),
                "u_out": np.zeros(1), "sig": np.zeros(len(c.signal_names))}

    def mutate(a, how, draw_size):
        if how == "list":
            return a.tolist()
        if how == "int":
            return a.astype(np.int64)
        if how == "float32":
            return a.astype(np.float32)
        if how == "resize":
            return np.zeros(draw_size) if a.ndim == 1 else np.zeros((draw_size, 1))
        if how == "2d":
            return a.reshape(1, -1) if a.ndim == 1 else a.ravel()
        if how == "readonly":
            b = a.copy()
            b.setflags(write=False)
            return b
        if how == "empty":
            return np.zeros(0)
        if how == "strided":
            return np.repeat(a, 2, axis=0)[::2]
        return a

    @settings(max_examples=250, deadline=None, suppress_health_check=list(HealthCheck))
    @given(i=st.integers(0, len(CTRLS) - 1), which=st.sampled_from(NAMES),
           how=st.sampled_from(["list", "int", "float32", "resize", "2d", "readonly",
                                "empty", "strided", "none"]),
           size=st.integers(0, 80), k=st.one_of(st.integers(-3, 5), st.just(1.5),
                                                st.just(True), st.just(None)))
    def run(i, which, how, size, k):
        c = CTRLS[i]
        args = good(c)
        args[which] = mutate(args[which], how, size)
        try:
            c.step(args["state"], k, args["y"], args["ref"], args["oracle"],
                   args["u_out"], args["sig"])
        except (DataError, PiezodobTypeError) as exc:
            assert str(exc).startswith("step(): "), exc
        else:
            out = args["u_out"]
            assert np.isfinite(np.asarray(out, dtype=float)[0])

    run()
    print("ok")
''')


def test_step_never_crashes_on_bad_arguments() -> None:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(SRC),
                                                         os.environ.get("PYTHONPATH", "")])}
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True,
                         timeout=600, env=env)
    assert out.returncode == 0, (f"exit {out.returncode}\n{out.stdout[-3000:]}\n"
                                 f"{out.stderr[-3000:]}")
    assert out.stdout.strip().endswith("ok")
