"""The declared-layout helper."""

from __future__ import annotations

import numpy as np
import pytest

from piezodob.control.adrc import ADRC_PARAMS
from piezodob.control.compensator import COMPENSATOR
from piezodob.control.guard import GUARD_PARAMS, GUARD_STATE
from piezodob.control.pid import PID_PARAMS
from piezodob.control.piezo_smc import SMC_PARAMS, SMC_SIGNALS, SMC_STATE
from piezodob.errors import ParameterError, PiezodobTypeError
from piezodob.layout import Layout


def test_offsets_sizes_names_and_nesting() -> None:
    inner = Layout("inner", ["a", ("b", 2)])
    lay = Layout("outer", ["x", ("sub", inner), ("v", 3), "y"])
    assert lay.size == 1 + 3 + 3 + 1
    assert lay.index("x") == 0 and lay.index("sub") == 1 and lay.index("sub.b") == 2
    assert lay.slice("v") == slice(4, 7) and lay.index("y") == 7
    assert lay.names() == ("x", "sub.a", "sub.b[0]", "sub.b[1]", "v[0]", "v[1]", "v[2]",
                           "y")
    assert len(lay.names()) == lay.size


def test_pack_and_unpack_round_trip() -> None:
    inner = Layout("inner", ["a", "b"])
    lay = Layout("outer", ["x", ("sub", inner), ("v", 2)])
    blk = lay.pack(x=1.0, v=[2.0, 3.0], **{"sub.b": 5.0})
    assert blk.tolist() == [1.0, 0.0, 5.0, 2.0, 3.0]
    back = lay.unpack(blk)
    assert back["x"] == 1.0 and back["sub"].tolist() == [0.0, 5.0]
    assert lay.pack(sub=np.array([7.0, 8.0]))[1:3].tolist() == [7.0, 8.0]


@pytest.mark.parametrize(
    ("fields", "exc", "match"),
    [(["a", "a"], ParameterError, "declared twice"),
     (["1a"], ParameterError, "not an identifier"),
     ([("a", -1)], ParameterError, "size -1"),
     ([3.0], PiezodobTypeError, "a field is a name")],
)
def test_bad_declarations(fields, exc, match) -> None:
    with pytest.raises(exc, match=match):
        Layout("bad", fields)


def test_bad_paths_and_values() -> None:
    lay = Layout("l", ["a", ("v", 2)])
    with pytest.raises(ParameterError, match="has no field 'b'; fields: a, v"):
        lay.index("b")
    with pytest.raises(ParameterError, match="not a sub-block"):
        lay.index("a.x")
    with pytest.raises(ParameterError, match="'v' has 2 slot"):
        lay.pack(v=[1.0])
    with pytest.raises(ParameterError, match="needs 3 values"):
        lay.unpack([1.0])


def test_controller_blocks_are_declared_once() -> None:
    # the compensator and guard blocks sit inside the controllers' layouts by name
    assert SMC_PARAMS.field("cb")[1].sub is COMPENSATOR
    assert SMC_PARAMS.field("guard")[1].sub is GUARD_PARAMS
    assert SMC_STATE.field("guard")[1].sub is GUARD_STATE
    assert PID_PARAMS.field("cb")[1].sub is COMPENSATOR
    assert ADRC_PARAMS.slice("Phi").stop - ADRC_PARAMS.slice("Phi").start == 9
    assert SMC_SIGNALS.names() == ("S", "d_hat", "u_force", "v_hat", "fault")


def test_indices_are_index_of_each_path() -> None:
    lay = Layout("l", ["a", ("v", 2), ("sub", Layout("s", ["x", "y"]))])
    assert lay.indices("a", "v", "sub.y") == (0, 1, 4)
    assert lay.indices() == ()
