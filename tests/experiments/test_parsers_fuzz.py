"""Property-based fuzzing of the file parsers: scenario TOML, measured CSV, model JSON.

Whatever the input, a parser either succeeds or raises its own documented error
(:class:`ScenarioError`, :class:`DataFileError`, :class:`ModelFileError`, all
``ValueError`` subclasses) with a one-line message; never ``KeyError``,
``IndexError``, ``AttributeError``, ``OverflowError``, ``RecursionError``, ...
"""

from __future__ import annotations

import copy
import json
import math
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from piezodob.experiments.config import (
    _SECTIONS,
    _TOP,
    Scenario,
    ScenarioError,
    apply_overrides,
    load_scenario,
    parse_scenario,
)
from piezodob.experiments.csvdata import DataFileError, read_vx_csv
from piezodob.experiments.modelio import MODEL_SCHEMA, ModelFileError, load_model
from piezodob.hysteresis.base import PlayHysteresis

FUZZ = settings(max_examples=300, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

HUGE_INTS = [2**63, -(2**63) - 1, 10**400, -(10**400), 10**4000]


def _outcome(fn: Callable[[], Any], allowed: type[Exception]) -> Any:
    """Run ``fn``; return its result, or ``None`` if it raised ``allowed`` with a
    one-line, non-empty message.  Anything else fails the test."""
    try:
        return fn()
    except allowed as exc:
        msg = str(exc)
        assert msg and "\n" not in msg, f"not a one-line message: {msg!r}"
        return None


# --- value strategies -----------------------------------------------------------------
scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(),
    st.sampled_from(HUGE_INTS),
    st.floats(),  # NaN, +-inf, subnormals, -0.0
    st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, 0.0, -0.0]),
    st.text(max_size=8),
    st.just(""),
    st.dates(),
    st.datetimes(),
)
schema_keys = st.sampled_from(sorted({*_TOP, *_SECTIONS,
                                      *(k for s in _SECTIONS.values() for k in s)}))
keys = st.one_of(schema_keys, st.text(max_size=6), st.integers(-3, 3))
values = st.recursive(
    scalars,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(keys, inner, max_size=4),
    max_leaves=12,
)


def _builtin(name: str) -> dict[str, Any]:
    return load_scenario(name).data


BASES = {name: _builtin(name) for name in ("sine", "force-dob-on", "identification")}


@st.composite
def mutated_scenarios(draw: st.DrawFn) -> dict[str, Any]:
    """A built-in scenario with a few keys replaced, deleted or added (so the fuzzing
    reaches the cross-key checks, not only the first type check)."""
    data = copy.deepcopy(BASES[draw(st.sampled_from(sorted(BASES)))])
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["set", "delete", "set_in_section"]))
        if op == "delete" and data:
            data.pop(draw(st.sampled_from(sorted(data, key=str))), None)
        elif op == "set":
            data[draw(keys)] = draw(values)
        else:
            sec = draw(st.sampled_from(sorted(_SECTIONS)))
            table = data.get(sec)
            if not isinstance(table, dict):
                table = data[sec] = {}
            sub = draw(st.one_of(st.sampled_from(sorted(_SECTIONS[sec]) or ["x"]), keys))
            table[sub] = draw(values)
    return data


# --- scenarios --------------------------------------------------------------------------
@FUZZ
@given(data=st.one_of(mutated_scenarios(), st.dictionaries(keys, values, max_size=6), values))
@example(data={"name": "x", "kind": "tracking", "duration": 10**400})
@example(data={"name": "x", "kind": "tracking", "duration": 1.0, "controllers": ["smc"],
               "reference": {"offset_um": 1, "amplitudes_um": [10**400], "omegas": [1]}})
@example(data={"name": "x", "kind": "tracking", "windows": {"w": [0, 10**400]}})
@example(data=[1, 2])
@example(data=None)
@example(data={"name": "x", "kind": "tracking", "a\nb": 1})
def test_parse_scenario_raises_only_scenario_error(data: Any) -> None:
    sc = _outcome(lambda: parse_scenario(data, "x.toml"), ScenarioError)
    if sc is not None:
        assert isinstance(sc, Scenario) and sc.kind in ("tracking", "identification")
        for quick in (False, True):  # a validated scenario can be timed
            sc.timed(quick)


def _toml_value(v: Any) -> str:
    """Loose TOML rendering of a value (may well be invalid TOML: that is the point)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return {math.inf: "inf", -math.inf: "-inf"}.get(v, "nan" if math.isnan(v) else repr(v))
    if isinstance(v, int):
        return str(v) if abs(v) < 10**4000 else "1" + "0" * 4500
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {_toml_value(x)}"
                               for k, x in v.items()) + "}"
    return str(v)


@st.composite
def toml_texts(draw: st.DrawFn) -> str:
    base = BASES[draw(st.sampled_from(sorted(BASES)))]
    lines = [f"{k} = {_toml_value(v)}" for k, v in base.items() if not isinstance(v, dict)]
    for sec, table in base.items():
        if isinstance(table, dict):
            lines.append(f"[{sec}]")
            lines += [f"{k} = {_toml_value(v)}" for k, v in table.items()]
    for _ in range(draw(st.integers(0, 3))):
        i = draw(st.integers(0, len(lines)))
        junk = draw(st.one_of(
            st.builds(lambda k, v: f"{k} = {_toml_value(v)}", schema_keys, values),
            st.text(max_size=20),
            st.sampled_from(["[reference", "duration = = 1", "x = [[[[[[", "\x00",
                             "[[controllers]]", "name = 'dup'", "a.b.c = 1"]),
        ))
        lines.insert(i, junk)
    return "\n".join(lines)


DEEP = ["v = " + "[" * 5000 + "]" * 5000, "v = " + "{a = " * 3000 + "1" + "}" * 3000]


@FUZZ
@given(content=st.one_of(toml_texts(), st.text(max_size=200), st.binary(max_size=200)))
@example(content=b"\x89PNG\r\n\x1a\n\x00\x00\xff\xfe garbage")
@example(content=b"\xff\xfe" + "name = 'x'".encode("utf-16-le"))
@example(content="name = 'x'\nkind = 'tracking'\nduration = 1" + "0" * 5000)
@example(content=DEEP[0])
@example(content=DEEP[1])
@example(content="")
def test_load_scenario_raises_only_scenario_error(content: str | bytes) -> None:
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "fuzz.toml"
        if isinstance(content, bytes):
            f.write_bytes(content)
        else:
            f.write_text(content, encoding="utf-8", errors="surrogatepass")
        _outcome(lambda: load_scenario(str(f)), ScenarioError)


def test_load_scenario_on_a_directory_and_a_missing_file(tmp_path: Path) -> None:
    d = tmp_path / "dir.toml"
    d.mkdir()
    for arg in (str(d), str(tmp_path / "missing.toml"), str(tmp_path)):
        with pytest.raises(ScenarioError):
            load_scenario(arg)


override_texts = st.one_of(
    st.builds(lambda k, v: f"{k}={_toml_value(v)}", st.one_of(
        schema_keys,
        st.builds(lambda s, k: f"{s}.{k}", st.sampled_from(sorted(_SECTIONS)), schema_keys),
        st.text(max_size=8)), values),
    st.text(max_size=30),
    st.sampled_from(["=", "==", "a.b.c=1", ".x=1", "force.=1", "reference=5",
                     "name.x=1", "force.t_on=" + "1" * 5000, "duration=" + "[" * 3000,
                     "gains.L=1e999", "duration=-0.0", "bench.seed=-1"]),
)


@FUZZ
@given(base=st.sampled_from(sorted(BASES)), items=st.lists(override_texts, max_size=3))
@example(base="sine", items=["duration=" + "9" * 400])
@example(base="sine", items=["reference.omegas=[" + "9" * 400 + "]"])
@example(base="sine", items=["duration=" + "{a=" * 3000 + "1" + "}" * 3000])
def test_apply_overrides_raises_only_scenario_error(base: str, items: list[str]) -> None:
    sc = load_scenario(base)
    out = _outcome(lambda: apply_overrides(sc, items), ScenarioError)
    if out is not None:
        out.timed(True)


# --- measured CSV ------------------------------------------------------------------------
cells = st.one_of(
    st.floats().map(repr),
    st.integers().map(str),
    st.sampled_from(["nan", "NaN", "inf", "-inf", "", " ", "1e999", "0x10", "1,5", '"3"',
                     '"', "1_000", "٣", "1" * 5000]),
    st.text(max_size=6),
)


@st.composite
def csv_texts(draw: st.DrawFn) -> str:
    sep = draw(st.sampled_from([",", ";", "\t", ", ", " "]))
    header = draw(st.lists(st.one_of(st.sampled_from(["v", "x", "t", " v ", "V", ""]),
                                     st.text(max_size=4)), max_size=5))
    if draw(st.booleans()):
        header = draw(st.permutations(["v", "x", *header[:2]]))
    n_cols = len(header)
    rows = draw(st.lists(st.lists(cells, min_size=max(n_cols - 1, 0), max_size=n_cols + 1),
                         max_size=8))
    lines = [sep.join(header)] + [sep.join(r) for r in rows]
    if draw(st.booleans()):
        lines.insert(draw(st.integers(0, len(lines))), "# comment")
    text = draw(st.sampled_from(["\n", "\r\n", "\r"])).join(lines)
    if draw(st.booleans()):
        text = "\ufeff" + text
    return text


@FUZZ
@given(content=st.one_of(csv_texts(), st.text(max_size=200), st.binary(max_size=200)))
@example(content="v,x\n1,2\n3,4\n5,6\n")
@example(content="v,x\n" + "1" * 200_000 + ",2\n")  # a field larger than csv's limit
@example(content="v,x\n\"1,2\n3,4\n5,6\n")
@example(content=b"v,x\n1,2\n\xb5,4\n5,6\n")  # latin-1 byte
@example(content="v,x\n1,2\n3,4\n5,6\x00\n")
@example(content="v,x\n1\x1e2,3\n")
def test_read_vx_csv_raises_only_data_file_error(content: str | bytes) -> None:
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "data.csv"
        if isinstance(content, bytes):
            f.write_bytes(content)
        else:
            f.write_text(content, encoding="utf-8", errors="surrogatepass", newline="")
        out = _outcome(lambda: read_vx_csv(f), DataFileError)
    if out is not None:
        v, x, t = out
        assert v.shape == x.shape and v.size >= 3
        assert np.isfinite(v).all() and np.isfinite(x).all()
        assert t is None or (t.shape == v.shape and np.isfinite(t).all())


def test_read_vx_csv_accepts_a_utf8_bom(tmp_path: Path) -> None:
    f = tmp_path / "bom.csv"
    f.write_bytes(b"\xef\xbb\xbfv,x\n0,0\n1,1\n0,0.5\n")
    v, x, _ = read_vx_csv(f)
    assert v.tolist() == [0.0, 1.0, 0.0] and x.tolist() == [0.0, 1.0, 0.5]


# --- model JSON --------------------------------------------------------------------------
json_scalars = st.one_of(st.none(), st.booleans(), st.integers(), st.sampled_from(HUGE_INTS[:4]),
                         st.floats(allow_nan=False, allow_infinity=False), st.text(max_size=6))
json_values = st.recursive(
    json_scalars,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner,
                                                                 max_size=4),
    max_leaves=12,
)
float_lists = st.one_of(
    st.lists(st.floats(-100, 100), max_size=5),
    st.lists(json_scalars, max_size=4),
    json_values,
    st.builds(lambda n: [float(i) for i in range(n)], st.integers(0, 5)),
)


@st.composite
def model_dicts(draw: st.DrawFn) -> dict[str, Any]:
    d: dict[str, Any] = {"schema": draw(st.one_of(st.just(MODEL_SCHEMA), json_values)),
                         "type": draw(st.one_of(st.sampled_from(["classical", "modified"]),
                                                json_values)),
                         "thresholds": draw(float_lists), "weights": draw(float_lists)}
    for key in ("offset", "dz_thresholds", "dz_weights", "fit", "extra"):
        if draw(st.booleans()):
            d[key] = draw(float_lists if key.startswith("dz") else json_values)
    return d


def _json_text(value: Any) -> str:
    return json.dumps(value, allow_nan=True)


@FUZZ
@given(content=st.one_of(
    model_dicts().map(_json_text),
    json_values.map(_json_text),
    st.text(max_size=100),
    st.binary(max_size=100),
))
@example(content='{"schema": "piezodob.model/1", "type": "classical", '
                 '"thresholds": [0, 1], "weights": [1, 1], "offset": 1' + "0" * 400 + "}")
@example(content='{"schema": "piezodob.model/1", "type": "classical", '
                 '"thresholds": [0, 1' + "0" * 400 + '], "weights": [1, 1]}')
@example(content='{"schema": "piezodob.model/1", "type": "classical", '
                 '"thresholds": [0, 1], "weights": [1, 1], "offset": 1' + "0" * 5000 + "}")
@example(content='{"schema": "piezodob.model/1", "type": "classical", '
                 '"thresholds": [0, 1e308], "weights": [1e308, 1e308]}')
@example(content='{"schema": "piezodob.model/1", "type": "classical", '
                 '"thresholds": [0, 1], "weights": [1, 1], "offset": NaN}')
@example(content='{"schema": "piezodob.model/1", "a\\nb": 1}')
@example(content="[" * 100_000 + "]" * 100_000)
@example(content='{"a": ' * 50_000 + "1" + "}" * 50_000)
@example(content="[1, 2, 3]")
@example(content="\ufeff{}")
def test_load_model_raises_only_model_file_error(content: str | bytes) -> None:
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "model.json"
        if isinstance(content, bytes):
            f.write_bytes(content)
        else:
            f.write_text(content, encoding="utf-8", errors="surrogatepass")
        model = _outcome(lambda: load_model(f), ModelFileError)
    if model is not None:
        assert isinstance(model, PlayHysteresis)
        model.apply(np.array([0.0, 1.0, -1.0]))
        model.inverse()


def test_load_model_on_a_directory(tmp_path: Path) -> None:
    with pytest.raises(ModelFileError, match="cannot read"):
        load_model(tmp_path)
