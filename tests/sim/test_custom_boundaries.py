"""``simulate()`` driven by custom controllers and references that misbehave in every
way the protocol allows (issue 11, item 1): each run either completes with a finite
voltage inside the amplifier range or raises a documented error; none crashes.  The
property test runs in a subprocess so that a segmentation fault fails the test instead
of killing the run."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

SRC = Path(__file__).resolve().parents[2] / "src"

SCRIPT = textwrap.dedent('''
    import numpy as np
    from hypothesis import HealthCheck, given, settings, strategies as st
    from piezodob.control.base import KIND_PYTHON
    from piezodob.errors import (ControllerError, DataError, ParameterError,
                                 PiezodobTypeError)
    from piezodob.plants.piezo import PiezoActuator
    from piezodob.sim import MultiSine, simulate
    from piezodob.sim.loop import SimulationDivergedError
    from piezodob.sim.reference import Reference

    SINE = MultiSine(150e-6, [20e-6], [3.0])
    BAD_ARRAYS = {
        "ok": lambda n: np.zeros(n),
        "list": lambda n: [0.0] * n,
        "int": lambda n: np.zeros(n, dtype=np.int64),
        "float32": lambda n: np.zeros(n, dtype=np.float32),
        "short": lambda n: np.zeros(max(n - 1, 0)),
        "long": lambda n: np.zeros(n + 3),
        "2d": lambda n: np.zeros((1, n)),
        "nan": lambda n: np.full(n, np.nan),
        "none": lambda n: None,
        "str": lambda n: "state",
        "readonly": lambda n: np.zeros(n)[::1].copy().view(),
    }
    WRITES = [0.0, 60.0, 1e300, -1e300, float("nan"), float("inf"), "skip", "raise",
              "resize"]

    class Custom:
        def __init__(self, kind, state_how, n_state, write, sig_names, oracle):
            self.kind = kind
            self._state = state_how
            self._n = n_state
            self._write = write
            self.signal_names = sig_names
            self.uses_oracle = oracle
            self.Ts = None

        def params(self):
            return np.zeros(0)

        def initial_state(self):
            return BAD_ARRAYS[self._state](self._n)

        def step(self, state, k, y, ref, oracle, u_out, sig):
            w = self._write
            if w == "raise":
                raise RuntimeError("the user's own bug")
            if w == "skip":
                return
            if w == "resize":
                state.resize(0, refcheck=False)
                return
            u_out[0] = w
            if len(sig):
                sig[0] = w

    class Ref(Reference):
        def __init__(self, how):
            self.how = how

        def evaluate(self, t):
            out = SINE.evaluate(t)
            h = self.how
            if h == "list":
                return out.tolist()
            if h == "int":
                return out.astype(np.int64)
            if h == "short":
                return out[:-1]
            if h == "2d":
                return out[:, :, 0]
            if h == "wide":
                return np.concatenate([out, out], axis=2)
            if h == "noncontig":
                return np.asfortranarray(out)
            if h == "inf":
                out[0, 0, 0] = np.inf
                return out
            return out

    # a non-finite command is reported as a divergence (with the partial result)
    ALLOWED = (DataError, ParameterError, PiezodobTypeError, SimulationDivergedError)

    @settings(max_examples=300, deadline=None, suppress_health_check=list(HealthCheck))
    @given(kind=st.sampled_from([KIND_PYTHON, -7, 0, 3, 99, True, 1.5, "x", None]),
           state=st.sampled_from(sorted(BAD_ARRAYS)), n_state=st.integers(0, 40),
           write=st.sampled_from(WRITES),
           sig=st.sampled_from([(), ("a",), ("a", "b", "c"), "abc", (1, 2), None]),
           oracle=st.sampled_from([False, True, "yes", None]),
           ref=st.sampled_from(["ok", "list", "int", "short", "2d", "wide", "noncontig",
                                "inf"]),
           engine=st.sampled_from(["auto", "python", "compiled"]))
    def run(kind, state, n_state, write, sig, oracle, ref, engine):
        c = Custom(kind, state, n_state, write, sig, oracle)
        try:
            res = simulate(PiezoActuator(), c, Ref(ref), 0.005, engine=engine)
        except ALLOWED as exc:
            msg = str(exc)
            assert msg and "\\n" not in msg, repr(msg)
            return
        except ControllerError as exc:  # the user's exception, as its cause
            assert isinstance(exc.__cause__, RuntimeError), repr(exc.__cause__)
            assert str(exc.__cause__) == "the user's own bug"
            assert "\\n" not in str(exc), repr(str(exc))
            return
        v = res.v
        assert np.isfinite(v).all() and (v >= -20.0).all() and (v <= 120.0).all(), v

    run()
    print("ok")
''')


def test_simulate_never_crashes_on_bad_custom_parts() -> None:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(SRC),
                                                         os.environ.get("PYTHONPATH", "")])}
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True,
                         env=env, timeout=600)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), (
        f"exit {out.returncode}\n{out.stdout[-3000:]}\n{out.stderr[-6000:]}")


def test_initial_state_is_called_once_per_run() -> None:
    from typing import ClassVar

    import numpy as np

    from piezodob.control.base import KIND_PYTHON
    from piezodob.plants.piezo import PiezoActuator
    from piezodob.sim import MultiSine, simulate

    class Counting:
        kind: ClassVar[int] = KIND_PYTHON
        signal_names: ClassVar[tuple[str, ...]] = ()
        uses_oracle: ClassVar[bool] = False
        Ts: ClassVar[None] = None
        calls = 0

        def params(self) -> np.ndarray:
            return np.zeros(0)

        def initial_state(self) -> np.ndarray:
            Counting.calls += 1
            return np.zeros(1)

        def step(self, state, k, y, ref, oracle, u_out, sig) -> None:
            u_out[0] = 0.0

    simulate(PiezoActuator(), Counting(), MultiSine(0.0, [0.0], [0.0]), 0.01)
    assert Counting.calls == 1
