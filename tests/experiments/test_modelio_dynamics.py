"""model.json /3: the loops' identified dynamics beside the hysteresis model."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from piezodob.control.dynamics import DynamicsModel
from piezodob.errors import ModelFileError
from piezodob.experiments.modelio import (
    MODEL_SCHEMA,
    MODEL_SCHEMA_DYNAMICS,
    add_dynamics,
    load_all_dynamics,
    load_dynamics,
    load_model,
    load_model_meta,
    save_model,
)
from piezodob.hysteresis import PrandtlIshlinskii

HYST = PrandtlIshlinskii(np.linspace(0.0, 60.0, 5), np.geomspace(1.0, 0.1, 5) * 1e-6)
G = DynamicsModel((0.0112, 0.00686), (1.0, -1.205, 0.2231), 1, 1e-3, (1.0, 100.0),
                  (0.01, 0.05))


def test_round_trip_with_dynamics_is_exact(tmp_path: Path) -> None:
    p = tmp_path / "model.json"
    save_model(HYST, p, meta={"units": {"input": "V", "output": "m"}},
               dynamics={"open-loop": (G, {"excitation": "multisine"}), "mdob-smc1": G})
    data = json.loads(p.read_text())
    assert data["schema"] == MODEL_SCHEMA_DYNAMICS
    assert load_dynamics(p) == G and load_dynamics(p, "mdob-smc1") == G
    assert load_all_dynamics(p)["open-loop"][1] == {"excitation": "multisine"}
    assert np.array_equal(load_model(p).weights, HYST.weights)
    assert load_model_meta(p)["units"] == {"input": "V", "output": "m"}


def test_older_files_still_read_and_a_plain_file_stays_v2(tmp_path: Path) -> None:
    p = tmp_path / "model.json"
    save_model(HYST, p)
    assert json.loads(p.read_text())["schema"] == MODEL_SCHEMA  # no dynamics: /2
    assert load_all_dynamics(p) == {}
    d = json.loads(p.read_text())
    d["schema"] = "piezodob.model/1"
    p.write_text(json.dumps(d))
    assert load_all_dynamics(p) == {}
    with pytest.raises(ModelFileError, match=r"no dynamics of loop 'open-loop' \(the file "
                       r"has: none\); identify them with `piezodob identify --dynamics`"):
        load_dynamics(p)


def test_add_dynamics_merges_into_an_existing_file(tmp_path: Path) -> None:
    p = tmp_path / "model.json"
    save_model(HYST, p, extra={"rms": 1.0})
    add_dynamics(p, "open-loop", G, {"scenario": "sine"})
    add_dynamics(p, "smc", G)
    data = json.loads(p.read_text())
    assert data["schema"] == MODEL_SCHEMA_DYNAMICS and data["fit"] == {"rms": 1.0}
    assert sorted(load_all_dynamics(p)) == ["open-loop", "smc"]
    g2 = DynamicsModel((0.5,), (1.0, -0.5), 2, 1e-3)
    add_dynamics(p, "smc", g2)  # replaced
    assert load_dynamics(p, "smc") == g2 and load_dynamics(p) == G
    with pytest.raises(ModelFileError, match=r"no dynamics of loop 'pid-ff' \(the file has: "
                       r"open-loop, smc\).*--controller pid-ff"):
        load_dynamics(p, "pid-ff")


@pytest.mark.parametrize("edit, match", [
    (lambda d: d["dynamics"].update({"open-loop": 3}), r"dynamics\.open-loop: expected an "
                                                        r"object"),
    (lambda d: d["dynamics"]["open-loop"].pop("Ts"), r"dynamics\.open-loop: missing key 'Ts'"),
    (lambda d: d["dynamics"]["open-loop"].update({"den": [1.0, -2.0]}),
     r"dynamics\.open-loop: .*pole of modulus 2"),
    (lambda d: d["dynamics"]["open-loop"].update({"identified_from": []}),
     r"identified_from: expected an object"),
    (lambda d: d.update({"dynamics": []}), r"key 'dynamics': expected an object of loops"),
    (lambda d: d.update({"schema": MODEL_SCHEMA}), r"unknown key 'dynamics'"),
])
def test_bad_dynamics_sections_name_the_file_and_key(tmp_path: Path, edit, match: str) -> None:
    p = tmp_path / "model.json"
    save_model(HYST, p, dynamics={"open-loop": G})
    d = json.loads(p.read_text())
    edit(d)
    p.write_text(json.dumps(d))
    with pytest.raises(ModelFileError, match=match):
        load_all_dynamics(p)
