"""The C engine's reference kernel (``_reference.multisine``): its argument checks
(its values are tested through ``MultiSine`` in tests/sim/test_reference.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from piezodob._c._reference import multisine


def _args(n: int = 4, m: int = 2) -> list:
    return [np.arange(n) * 1e-3, 1e-6, np.ones(m), np.ones(m), np.zeros(m),
            np.empty((n, 3, 1))]


def test_writes_value_velocity_and_acceleration() -> None:
    args = _args(3, 1)
    args[2][:] = 2.0
    args[3][:] = 5.0
    multisine(*args)
    # libm's sin and cos (Python's math module), the operations in the kernel's order
    want = [[1e-6 + (0.0 + 2.0 * math.sin(5.0 * tk + 0.0)),
             0.0 + (2.0 * 5.0) * math.cos(5.0 * tk + 0.0),
             -(0.0 + (2.0 * (5.0 * 5.0)) * math.sin(5.0 * tk + 0.0))] for tk in args[0]]
    assert args[5][:, :, 0].tobytes() == np.array(want).tobytes()


@pytest.mark.parametrize(("i", "bad", "err", "words"), [
    (0, np.arange(4), TypeError, "t must be an array of float64"),
    (1, "x", TypeError, "offset must be a real number"),
    (2, np.ones(3), ValueError, "same length, got 3, 2, 2"),
    (4, np.zeros((2, 1)), ValueError, "phases must have 1 dimension"),
    (5, np.empty((4, 3)), ValueError, "out must have 3 dimension"),
    (5, np.empty((5, 3, 1)), ValueError, "out must have shape (len(t), 3, 1) = (4, 3, 1)"),
    (5, np.empty((4, 3, 1))[::-1], TypeError, "out must be a C-contiguous, writable"),
])
def test_bad_arguments_are_named(i: int, bad: object, err: type, words: str) -> None:
    args = _args()
    args[i] = bad
    with pytest.raises(err, match=words.replace("(", r"\(").replace(")", r"\)")):
        multisine(*args)


def test_argument_count() -> None:
    with pytest.raises(TypeError, match="takes 6 positional arguments, got 5"):
        multisine(*_args()[:5])
