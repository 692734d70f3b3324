"""A model file's identification metadata validated field by field (``units``,
``lag``, ``sampling``): a bad value is a one-line ModelFileError naming the file and
the key."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from piezodob.experiments.modelio import (
    MAX_LAG_S,
    ModelFileError,
    load_model_meta,
    save_model,
)
from piezodob.hysteresis import PrandtlIshlinskii

META = {"units": {"input": "V", "output": "m"}, "input_range": [-20.0, 120.0],
        "output_range": [0.0, 3e-4], "lag": {"samples": 3, "seconds": 0.003},
        "sampling": {"n_samples": 1000, "dt": 0.001}}


def _file(tmp_path: Path, **changes: Any) -> Path:
    model = PrandtlIshlinskii(np.array([0.0, 10.0]), np.array([1e-6, 5e-7]))
    path = save_model(model, tmp_path / "model.json", meta=META)
    data = json.loads(path.read_text())
    for dotted, value in changes.items():
        keys = dotted.split("__")
        node = data
        for k in keys[:-1]:
            node = node[k]
        node[keys[-1]] = value
    path.write_text(json.dumps(data))
    return path


def test_a_file_as_saved_is_read(tmp_path: Path) -> None:
    assert load_model_meta(_file(tmp_path)) == META


@pytest.mark.parametrize(("key", "value", "named"), [
    ("lag__seconds", "0.003", "lag.seconds"),
    ("lag__seconds", [0.003], "lag.seconds"),
    ("lag__seconds", -0.001, "lag.seconds"),
    ("lag__seconds", 1e300, "lag.seconds"),
    ("lag__seconds", MAX_LAG_S * 2, "lag.seconds"),
    ("lag__samples", -1, "lag.samples"),
    ("lag__samples", 2.5, "lag.samples"),
    ("lag__samples", True, "lag.samples"),
    ("lag", "3 ms", "'lag'"),
    ("lag", [3, 0.003], "'lag'"),
    ("lag__extra", 1, "lag.'extra'"),
    ("units__input", "furlongs", "units.input"),
    ("units__output", "um", "units.output"),
    ("units", "V->m", "'units'"),
    ("sampling__dt", 0, "sampling.dt"),
    ("sampling__dt", "1ms", "sampling.dt"),
    ("sampling__n_samples", 0, "sampling.n_samples"),
])
def test_a_bad_field_is_refused_naming_file_and_key(tmp_path: Path, key: str,
                                                    value: object, named: str) -> None:
    path = _file(tmp_path, **{key: value})
    with pytest.raises(ModelFileError) as exc:
        load_model_meta(path)
    msg = str(exc.value)
    assert str(path) in msg and named in msg and "\n" not in msg


def test_a_lag_of_null_seconds_is_read(tmp_path: Path) -> None:
    # a record without a time column: the lag in samples only
    meta = load_model_meta(_file(tmp_path, lag__seconds=None, sampling__dt=None))
    assert meta["lag"] == {"samples": 3, "seconds": None}
