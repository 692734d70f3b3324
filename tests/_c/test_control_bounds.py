"""The controller module's offsets and its benchmark loop (what the C reads is within
the vectors whatever the caller passes)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from piezodob._c import _control
from piezodob.experiments.registry import build_controller, probe_model


def test_huge_compensator_offsets_are_refused_not_wrapped() -> None:
    ctrl = build_controller("pid-ff", probe_model(), Ts=1e-3)
    p = np.asarray(ctrl.params(), dtype=np.float64)
    s = np.asarray(ctrl.initial_state(), dtype=np.float64)
    before = s.copy()
    for h, s0 in ((2**63 - 1000, 0), (0, 2**63 - 1000), (2**31, 0), (len(p), 0),
                  (0, len(s) + 1)):
        with pytest.raises(ValueError):
            _control.inverse_voltage(1e-6, p, h, s, s0)
        with pytest.raises(ValueError):
            _control.compensate(1e-6, p, h, s, s0)
    assert np.array_equal(s, before)


@pytest.mark.parametrize("name", ["ff", "pid-ff", "mdob-smc", "adrc1-ff"])
def test_step_loop_is_the_step_repeated(name: str) -> None:
    # the benchmark loop runs the same C step as `step`: the same commands, bit for bit
    ctrl = build_controller(name, probe_model(), Ts=1e-3)
    p = np.asarray(ctrl.params(), dtype=np.float64)
    s1 = np.asarray(ctrl.initial_state(), dtype=np.float64).copy()
    s2 = s1.copy()
    n_sig = len(ctrl.signal_names)
    ref = np.array([[20e-6], [1e-4], [0.0]])
    u, sig = np.empty(1), np.empty(n_sig)
    total = _control.step_loop(ctrl.kind, p, s1, 300, ref.ravel(), 1e-6, u, sig)
    acc = 0.0
    y = np.array([0.0, 1.0, np.nan])
    oracle = np.full(3, np.nan)
    for k in range(300):
        y[0] = ref[0, 0] + 1e-6 * math.sin(1e-3 * k)  # libm, as the C
        _control.step(ctrl.kind, p, s2, k, y, ref, oracle, u, sig)
        acc += u[0]
    assert total == acc and np.array_equal(s1, s2)
    with pytest.raises(ValueError, match="ref must have 3 values"):
        _control.step_loop(ctrl.kind, p, s1, 3, ref.ravel()[:2], 1e-6, u, sig)
