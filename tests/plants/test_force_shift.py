"""``shift_force_table``: a chunked loop's force equals the whole run's."""

from __future__ import annotations

import numpy as np
import pytest

from piezodob.plants.forces import (
    ContactForce,
    SineForce,
    SwitchedForce,
    force_eval,
    shift_force_table,
)


@pytest.mark.parametrize("t0", [0.0, 0.37, 12.5, 1234.56789])
def test_shifted_table_is_the_force_later(t0: float) -> None:
    force = (SwitchedForce(3.0, t_on=10.0, t_off=20.0, rise_time=0.5)
             + SineForce(1.5, 7.3, phase=0.4, offset=0.2, t_on=5.0, t_off=2000.0)
             + ContactForce(1e-5, 1e5, 10.0))
    tab = force.table()
    shifted = shift_force_table(tab, t0)
    for t in np.linspace(0.0, 30.0, 301):
        for x in (0.0, 2e-5):
            want = force_eval(tab, t0 + t, x, 1e-3)
            # the sine's phase 2 pi f t0 is reduced modulo 2 pi: rounding of order
            # eps * 2 pi f (t0 + t) in the argument
            tol = 1.5 * 2 * np.pi * 7.3 * (t0 + t + 1) * 2.3e-16 + 1e-12
            assert force_eval(shifted, t, x, 1e-3) == pytest.approx(want, abs=tol)
    assert np.array_equal(tab, force.table())  # the input is untouched
