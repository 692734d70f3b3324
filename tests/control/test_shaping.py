"""Reference shaping (piezodob.control.shaping): the feedforward table and its file, the
Shaped wrapper's semantics (the inner controller given r + delta, the loop's target kept),
and the repetitive controller (theory first: the internal-model property)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from piezodob.control import FeedforwardTable, LinearFeedback, Shaped, load_table, save_table
from piezodob.errors import DataError, ParameterError, PiezodobTypeError
from piezodob.experiments.registry import build_controller, probe_model
from piezodob.plants import PiezoActuator
from piezodob.sim import MultiSine, simulate

REF = MultiSine(60e-6, [40e-6], [3.0])
RNG = np.random.default_rng(7)


def _table(n: int = 40, periodic: bool = True) -> FeedforwardTable:
    return FeedforwardTable(RNG.normal(size=(n, 3)) * [1e-7, 1e-4, 1e-1], 1e-3, periodic,
                            {"method": "test", "iterations": 3})


def test_row_semantics() -> None:
    """Row of tick k: delta[k % n] periodic, else delta[k] for k < n and zeros after."""
    t = _table(5, periodic=True)
    for k in range(12):
        assert np.array_equal(t.row(k), t.delta[k % 5])
    t = _table(5, periodic=False)
    for k in range(12):
        assert np.array_equal(t.row(k), t.delta[k] if k < 5 else np.zeros(3))
    with pytest.raises(ParameterError):
        t.row(-1)


def test_table_validation() -> None:
    with pytest.raises(DataError, match="shape"):
        FeedforwardTable(np.zeros((4, 2)), 1e-3, True)
    with pytest.raises(DataError, match=r"delta\[2, 1\]"):
        FeedforwardTable(np.array([[0, 0, 0]] * 2 + [[0, np.nan, 0]]), 1e-3, True)
    with pytest.raises(ParameterError, match="Ts"):
        FeedforwardTable(np.zeros((4, 3)), 0.0, True)
    with pytest.raises(PiezodobTypeError, match="periodic"):
        FeedforwardTable(np.zeros((4, 3)), 1e-3, 1)  # type: ignore[arg-type]


def test_save_load_bit_for_bit(tmp_path: Path) -> None:
    """Floats written with repr: the reloaded table is the same bit for bit (signed zeros,
    subnormals and extremes included)."""
    d = RNG.normal(size=(64, 3)) * 1e-6
    d[0] = [-0.0, 5e-324, 1.7976931348623157e308]
    d[1] = [0.1 + 0.2, -1e-300, 2.0**-1074 * 3]
    t = FeedforwardTable(d, 1e-3 / 3, False, {"scenario": "x", "rms": [1.5, 2.5]})
    save_table(t, tmp_path / "t.json")
    u = load_table(tmp_path / "t.json")
    assert u.delta.tobytes() == t.delta.tobytes()
    assert u.Ts == t.Ts and u.periodic is False and dict(u.meta) == dict(t.meta)
    data = json.loads((tmp_path / "t.json").read_text())
    assert data["format"] == "piezodob-feedforward" and data["version"] == 1


@pytest.mark.parametrize(("edit", "match"), [
    (lambda d: d.update(format="other"), "key 'format'"),
    (lambda d: d.update(version=2), "key 'version'"),
    (lambda d: d.pop("Ts"), "key 'Ts' is missing"),
    (lambda d: d.update(Ts=-1.0), "key 'Ts'"),
    (lambda d: d.update(periodic="yes"), "key 'periodic'"),
    (lambda d: d["delta"].__setitem__(3, [0.0, 1.0]), "key 'delta', row 3"),
    (lambda d: d["delta"][5].__setitem__(2, "x"), r"row 5, column 2 \(delta_dd\)"),
    (lambda d: d.update(n_rows=7), "key 'n_rows'"),
    (lambda d: d.update(delta=[]), "key 'delta'"),
])
def test_bad_files_name_file_key_index(tmp_path: Path, edit, match: str) -> None:
    save_table(_table(8), tmp_path / "t.json")
    data = json.loads((tmp_path / "t.json").read_text())
    edit(data)
    (tmp_path / "t.json").write_text(json.dumps(data))
    with pytest.raises(DataError, match=match) as info:
        load_table(tmp_path / "t.json")
    assert "t.json" in str(info.value)


def test_bad_files_json_and_nan(tmp_path: Path) -> None:
    p = tmp_path / "t.json"
    p.write_text("{")
    with pytest.raises(DataError, match="invalid JSON"):
        load_table(p)
    save_table(_table(4), p)
    p.write_text(p.read_text().replace("[", "[NaN, ", 2).replace("[NaN, ", "[", 1))
    with pytest.raises(DataError, match=r"t\.json"):
        load_table(p)
    with pytest.raises(DataError, match="cannot read"):
        load_table(tmp_path / "missing.json")


def test_shaped_validation() -> None:
    inner = build_controller("pid-ff", probe_model())
    with pytest.raises(PiezodobTypeError, match="built-in"):
        Shaped(object(), _table())
    with pytest.raises(ParameterError, match="itself a reference-shaping"):
        Shaped(Shaped(inner, _table()), _table())
    with pytest.raises(ParameterError, match="period"):
        Shaped(inner, FeedforwardTable(np.zeros((3, 3)), 2e-3, True))
    with pytest.raises(ParameterError, match="one coordinate"):
        Shaped(LinearFeedback(kp=1.0, n_coords=2), _table())


@pytest.mark.parametrize("name", ["ff", "pid-ff", "mdob-smc1", "adrc-ff", "smc"])
def test_zero_table_is_the_inner_controller_bit_for_bit(name: str) -> None:
    """Shaped(inner, zeros) gives exactly the inner controller's run, in both engines;
    the loop's reference (and so its metrics) is the target."""
    inner = build_controller(name, probe_model())
    sh = Shaped(inner, FeedforwardTable.zeros(700, 1e-3))
    a = simulate(PiezoActuator(), inner, REF, 1.5)
    for engine in ("python", "auto"):
        b = simulate(PiezoActuator(), sh, REF, 1.5, engine=engine)  # type: ignore[arg-type]
        assert np.array_equal(a.v, b.v) and np.array_equal(a.y, b.y)
        assert np.array_equal(a.reference, b.reference)
        for s in inner.signal_names:
            assert np.array_equal(a.signals[s], b.signals[s], equal_nan=True), s
        assert np.array_equal(b.signals["r_shaped"], a.reference)


def _manual_run(ctrl, inner, table, ref: np.ndarray, y: np.ndarray) -> None:
    """ctrl (Shaped) against inner driven by hand with r + table.row(k)."""
    s, si = ctrl.initial_state(), inner.initial_state()
    u, ui = np.zeros(1), np.zeros(1)
    sig, sigi = np.zeros(len(ctrl.signal_names)), np.zeros(len(inner.signal_names))
    nan3 = np.full(3, np.nan)
    for k in range(ref.shape[0]):
        yk = np.array([y[k], 1.0, 0.0])
        ctrl.step(s, k, yk, ref[k].reshape(3, 1).copy(), nan3, u, sig)
        rs = (ref[k] + table.row(k)).reshape(3, 1)
        inner.step(si, k, yk, rs, nan3, ui, sigi)
        assert u[0] == ui[0], k
        assert np.array_equal(sig[:-1], sigi, equal_nan=True), k
        assert sig[-1] == rs[0, 0]


@pytest.mark.parametrize("periodic", [True, False])
def test_shaped_gives_the_inner_r_plus_delta(periodic: bool) -> None:
    """Tick by tick: the wrapper's command and signals are the inner controller's on
    r + table.row(k) (beyond a non-periodic table's end: r)."""
    inner = build_controller("pid-ff", probe_model())
    table = _table(37, periodic)
    t = np.arange(120) * 1e-3
    ref = REF.evaluate(t)[:, :, 0]
    y = ref[:, 0] + RNG.normal(size=t.size) * 1e-8
    _manual_run(Shaped(inner, table), inner, table, ref, y)


@pytest.mark.parametrize("name", ["pid-ff", "mdob-smc1", "adrc1-ff"])
def test_shaped_python_and_compiled_engines_agree_bit_for_bit(name: str) -> None:
    inner = build_controller(name, probe_model())
    sh = Shaped(inner, _table(333, periodic=False))
    a = simulate(PiezoActuator(), sh, REF, 1.0, engine="python")
    b = simulate(PiezoActuator(), sh, REF, 1.0, engine="compiled")
    assert a.params["engine"] == "python" and b.params["engine"] == "compiled"
    assert a.v.tobytes() == b.v.tobytes() and a.y.tobytes() == b.y.tobytes()
    for s in sh.signal_names:
        assert a.signals[s].tobytes() == b.signals[s].tobytes(), s
    c = simulate(PiezoActuator(), inner, REF, 1.0)
    assert not np.array_equal(a.v, c.v)  # the table shapes it
    assert np.array_equal(a.reference, c.reference)
