"""Docs that stay true (issue 12, item 6): the README and user-guide snippets run, the
worked example is printed as it is tested, and the layers import only downwards."""

from __future__ import annotations

import ast
import re
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "piezodob"
EXAMPLES = ROOT / "docs" / "examples"


def _blocks(path: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", path.read_text(encoding="utf-8"), re.S)


def _prelude() -> dict[str, object]:
    """What the README's first snippet assumes: a quasi-static record ``v, x``."""
    from piezodob.hysteresis import BoucWenHysteresis, decreasing_triangle

    _, v = decreasing_triangle(-20.0, 120.0, 4, 2.0, 1e-3)
    return {"v": v, "x": BoucWenHysteresis().apply(v), "x_desired": np.linspace(50e-6,
                                                                                  90e-6, 50)}


def _run(blocks: list[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    shutil.copytree(EXAMPLES, tmp_path / "docs" / "examples")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", list(sys.path))
    monkeypatch.setitem(sys.modules, "my_controller", None)  # imported afresh below
    del sys.modules["my_controller"]
    ns = _prelude()
    for i, code in enumerate(blocks):
        exec(compile(code, f"<snippet {i}>", "exec"), ns)


def test_readme_snippets_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _run(_blocks(ROOT / "README.md"), tmp_path, monkeypatch)
    assert (tmp_path / "run.png").is_file()


def test_user_guide_snippets_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    blocks = _blocks(ROOT / "docs" / "user-guide.md")
    # the tuning and Monte Carlo snippets, scaled down (same calls, smaller budgets)
    for old, new in (('budget=2000, robust="delay-mck"', 'budget=24, robust="default"'),
                     ('"dob-smc", 1000,', '"dob-smc", 8,'), ("workers=2", "workers=1")):
        hits = [i for i, b in enumerate(blocks) if old in b]
        assert len(hits) == 1, old
        blocks[hits[0]] = blocks[hits[0]].replace(old, new)
    _run(blocks, tmp_path, monkeypatch)
    assert (tmp_path / "out" / "manifest.json").is_file()


def test_the_example_is_printed_as_it_is_tested() -> None:
    text = (EXAMPLES / "my_controller.py").read_text(encoding="utf-8")
    assert text in _blocks(ROOT / "docs" / "user-guide.md")


@pytest.fixture(scope="module")
def example():
    sys.path.insert(0, str(EXAMPLES))
    try:
        import my_controller
    finally:
        sys.path.remove(str(EXAMPLES))
    return my_controller


def test_the_example_without_feedback_is_the_inverse_feedforward(example) -> None:
    """With ``kp = ki = 0`` and an ideal DAC the example applies ``H^-1(x_d)`` through
    the forward memory and Kuhnen's state map, ``ff`` through the inverse chain: the
    same voltages to rounding (theory: the two memories are the same state)."""
    from piezodob.control import InverseFeedforward
    from piezodob.experiments.registry import probe_model
    from piezodob.plants import PiezoActuator
    from piezodob.sim import DAC, MultiSine, simulate

    model = probe_model()
    ref = MultiSine(60e-6, [40e-6], [3.0])
    ours = simulate(PiezoActuator(), example.make(model, 1e-3, 0, kp=0.0, ki=0.0), ref, 2.0,
                    dac=DAC.ideal())
    ff = simulate(PiezoActuator(), InverseFeedforward(model), ref, 2.0, dac=DAC.ideal())
    assert ours.params["engine"] == "python" and ff.params["engine"] == "compiled"
    assert -20.0 < ours.v.min() and ours.v.max() < 120.0  # no clamping on this reference
    np.testing.assert_allclose(ours.v, ff.v, rtol=0.0, atol=1e-9)
    # with its PI feedback it tracks better than the compensation alone
    pi = simulate(PiezoActuator(), example.make(model, 1e-3, 0), ref, 2.0)
    late = pi.t >= 0.5
    assert np.sqrt(np.mean(pi.error[late] ** 2)) < 0.2 * np.sqrt(np.mean(ff.error[late] ** 2))


def test_the_example_runs_from_a_scenario(tmp_path: Path, capsys) -> None:
    from piezodob.cli import main

    shutil.copy(EXAMPLES / "my_controller.py", tmp_path / "my_controller.py")
    (tmp_path / "mine.toml").write_text(
        'name = "mine"\nkind = "tracking"\nduration = 2.0\n'
        'controllers = ["ff", "my_controller:make"]\n'
        '[reference]\noffset_um = 150.0\namplitudes_um = [120.0]\nomegas = [3.0]\n'
        '[gains."my_controller:make"]\nkp = 0.5\nki = 200.0\n', encoding="utf-8")
    assert main(["simulate", str(tmp_path / "mine.toml"), "--out", str(tmp_path / "o"),
                 "--json"]) == 0
    import json

    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    runs = m["scenarios"]["mine"]["controllers"]
    assert runs["my_controller:make"]["rms_error_um"] < 0.2 * runs["ff"]["rms_error_um"]
    # a factory that fails, and a module that does not exist: refused when read
    (tmp_path / "bad.toml").write_text(
        (tmp_path / "mine.toml").read_text().replace("kp = 0.5", "kq = 0.5"))
    capsys.readouterr()
    assert main(["simulate", str(tmp_path / "bad.toml"), "--out", str(tmp_path / "b")]) == 2
    assert "unexpected keyword argument 'kq'" in capsys.readouterr().err
    (tmp_path / "none.toml").write_text(
        (tmp_path / "mine.toml").read_text().replace("my_controller:make", "nomodule:make"))
    assert main(["simulate", str(tmp_path / "none.toml"), "--out", str(tmp_path / "n")]) == 2
    assert "cannot import 'nomodule'" in capsys.readouterr().err


# --- the layers of DESIGN.md: a lower layer never imports a higher one ---------------
LAYERS = ["hysteresis", "plants", "control", "sim", "experiments", "studies", "export",
          "report", "hw", "ui", "cli"]


def _layer(module: str) -> int | None:
    parts = module.split(".")
    if parts[0] != "piezodob" or len(parts) < 2:
        return None
    name = "cli" if parts[1] == "__main__" else parts[1]  # `python -m piezodob` is the CLI
    return LAYERS.index(name) if name in LAYERS else -1  # infrastructure below all


def _imports(path: Path) -> list[tuple[str, list[str]]]:
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append((node.module, [a.name for a in node.names]))
        elif isinstance(node, ast.Import):
            out.extend((a.name, []) for a in node.names)
    return out


def test_gains_import_neither_the_scenario_parser_nor_the_registry() -> None:
    """The gains are declared in one module that the scenario parser and the controller
    registry use, one way: no import circle among config, gains and registry (registry
    imports gains; config imports both; gains imports neither)."""
    exp = SRC / "experiments"
    edges = {name: {m.split(".")[-1] for m, _ in _imports(exp / f"{name}.py")
                    if m.startswith("piezodob.experiments.")}
             for name in ("config", "gains", "registry")}
    assert not edges["gains"] & {"config", "registry"}, edges
    assert "config" not in edges["registry"], edges
    from piezodob.experiments.gains import declared_controllers
    from piezodob.experiments.registry import CONTROLLERS

    assert declared_controllers() == CONTROLLERS  # each built-in declares its gains


def test_no_layer_imports_a_higher_one_or_a_private_name_of_another() -> None:
    bad = []
    for path in sorted(SRC.rglob("*.py")):
        rel = path.relative_to(SRC.parent).with_suffix("")
        me = ".".join(rel.parts).removesuffix(".__init__")
        mine = _layer(me)
        if mine is None:
            continue
        for module, names in _imports(path):
            theirs = _layer(module)
            if theirs is None:
                continue
            if theirs > mine:
                bad.append(f"{me} imports {module} (a higher layer)")
            if theirs >= 0 and theirs != mine:
                bad.extend(f"{me} imports the private {module}.{n}" for n in names
                           if n.startswith("_"))
            if module.split(".")[-1].startswith("_") and theirs >= 0 and theirs != mine:
                bad.append(f"{me} imports the private module {module}")
    assert not bad, "\n".join(bad)
