"""What a user's own objects and arrays get from the C engine's Python side: converted
when the meaning is clear, else the package's error naming the value (never a plain
error from a binding)."""

from __future__ import annotations

import numpy as np
import pytest

from piezodob.control.basic import LinearFeedback
from piezodob.errors import DataError, ParameterError, PiezodobError, PiezodobTypeError
from piezodob.plants import PiezoActuator
from piezodob.plants.examples import xy_stage, xy_stage_fb
from piezodob.plants.forces import Force, SwitchedForce
from piezodob.plants.general import ControlAffinePlant
from piezodob.sim import Constant, MultiSine, simulate

REF = MultiSine(150e-6, [10e-6], [3.0])


class _TableForce(Force):
    def __init__(self, tab: object) -> None:
        self.tab = tab

    def table(self) -> np.ndarray:
        return self.tab  # type: ignore[return-value]


def test_a_user_force_table_of_another_layout_or_dtype_is_converted() -> None:
    ref = SwitchedForce(1.0, 0.0, 1.0)
    tab = ref.table()
    for other in (np.asfortranarray(np.vstack([tab, tab * 0.0])), tab.astype(np.float32)):
        f = _TableForce(other)
        assert f(0.5, 0.0, 0.0) == ref(0.5, 0.0, 0.0)
        a = simulate(PiezoActuator(), LinearFeedback(0.5, 100.0), REF, 0.01, force=f)
        b = simulate(PiezoActuator(), LinearFeedback(0.5, 100.0), REF, 0.01, force=ref)
        assert np.array_equal(a.x, b.x)


@pytest.mark.parametrize(("tab", "error"), [
    ([[1.0] * 8], PiezodobTypeError),
    (np.zeros((2, 7)), DataError),
    (np.zeros(8), DataError),
])
def test_a_bad_user_force_table_is_the_packages_error(tab: object, error: type) -> None:
    f = _TableForce(tab)
    with pytest.raises(error, match=r"_TableForce\.table\(\) must"):
        f(0.0, 0.0, 0.0)
    with pytest.raises(error):
        simulate(PiezoActuator(), LinearFeedback(0.5, 100.0), REF, 0.01, force=f)


def test_a_builtin_kernel_with_the_wrong_parameters_is_refused_when_built() -> None:
    base = xy_stage()
    with pytest.raises(ParameterError, match="xy_stage_fb is a two-coordinate plant with 7"):
        ControlAffinePlant(2, 2, base.f, base.b, fb_kernel=xy_stage_fb, params=np.zeros(3))
    ok = simulate(base, LinearFeedback(0.5, 10.0, n_coords=2),
                  Constant(np.array([1e-6, 2e-6])), 0.01)
    assert ok.params["engine"] == "compiled"


def test_plant_helpers_name_a_bad_state_or_count() -> None:
    p = PiezoActuator()
    with pytest.raises(DataError, match="s must be the plant state of 11 values"):
        p.static_position(1e-6, np.zeros(2))
    with pytest.raises(PiezodobTypeError, match="n_sub must be an integer"):
        p.creep_decay_table(1e-3, 2.5)  # type: ignore[arg-type]
    assert issubclass(DataError, PiezodobError)
