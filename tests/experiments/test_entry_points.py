"""Entry-point controllers (``"module:factory"``) named by a scenario.

Reading a scenario imports nothing; a command imports the entry points it runs
(:func:`piezodob.experiments.runner.resolve_controllers`), from ``sys.path`` and then
the scenario file's folder, whatever that folder is called; whatever the user's module
or factory raises (``SystemExit`` too) is the user's error (exit 2); the controller a
factory returns is checked like any other (its ``Ts`` against the loop's).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from piezodob.errors import ParameterError, ScenarioError, TimebaseError

MODULE = '''
import numpy as np
from piezodob.control import KIND_PYTHON


class Hold:
    kind = KIND_PYTHON
    signal_names = ()
    uses_oracle = False

    def __init__(self, Ts):
        self.Ts = Ts

    def params(self):
        return np.zeros(0)

    def initial_state(self):
        return np.zeros(0)

    def step(self, state, k, y, ref, oracle, u_out, sig):
        u_out[0] = 10.0


def make(model, Ts, delay):
    return Hold(Ts)


def make_other_ts(model, Ts, delay):
    return Hold(2.0 * Ts)


def make_exit(model, Ts, delay):
    raise SystemExit(0)


def make_raise(model, Ts, delay):
    raise RuntimeError("boom in the factory")


class BadMember(Hold):
    @property
    def signal_names(self):
        raise RuntimeError("boom in signal_names")


def make_bad_member(model, Ts, delay):
    return BadMember(Ts)
'''


def _scenario(folder: Path, module: str, factory: str, model_file: Path | None = None,
              body: str = MODULE) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{module}.py").write_text(body, encoding="utf-8")
    text = (f'name = "mine"\nkind = "tracking"\nduration = 1.0\n'
            f'controllers = ["ff", "{module}:{factory}"]\n'
            '[reference]\noffset_um = 30.0\namplitudes_um = [10.0]\nomegas = [3.0]\n')
    if model_file is not None:
        text += f'[model]\nfile = {json.dumps(str(model_file))}\n'
    path = folder / "mine.toml"
    path.write_text(text, encoding="utf-8")
    return path


@pytest.fixture
def clean_modules(monkeypatch: pytest.MonkeyPatch):
    """The test's modules are imported afresh and forgotten afterwards."""
    monkeypatch.setattr(sys, "path", list(sys.path))
    before = set(sys.modules)
    yield
    for name in set(sys.modules) - before:
        if name.startswith("ep_"):
            del sys.modules[name]


@pytest.fixture(scope="module")
def model_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A model file: the scenarios skip the identification (fast)."""
    from piezodob.experiments.modelio import save_model
    from piezodob.experiments.registry import probe_model

    path = tmp_path_factory.mktemp("model") / "model.json"
    save_model(probe_model(), path)
    return path


def test_reading_a_scenario_imports_nothing(tmp_path: Path, clean_modules) -> None:
    """A module that fails on import: the scenario reads, and a study or a bench of it
    builds, without importing it (before: imported when read, refused)."""
    from piezodob.experiments.config import load_scenario
    from piezodob.studies.montecarlo import MonteCarloStudy
    from piezodob.studies.spread import load_spread

    path = _scenario(tmp_path, "ep_lazy", "make", body="raise RuntimeError('imported!')\n")
    sc = load_scenario(str(path))
    assert "ep_lazy" not in sys.modules
    MonteCarloStudy(sc, "ff", 4, load_spread("default"))
    assert "ep_lazy" not in sys.modules
    from piezodob.experiments.runner import resolve_controllers

    resolve_controllers(sc, ["ff"])  # a command that runs only ff imports nothing
    assert "ep_lazy" not in sys.modules
    with pytest.raises(ScenarioError, match=r"mine\.toml: controller 'ep_lazy:make': "
                       r"cannot import 'ep_lazy': RuntimeError: imported!"):
        resolve_controllers(sc)


def test_the_scenario_folder_is_searched_whatever_its_name(tmp_path: Path,
                                                            clean_modules) -> None:
    """A folder called ``x (copy)``: its module is imported, not one of the same name
    in the parent folder (before: the source was cut at " (")."""
    from piezodob.experiments.config import apply_overrides, load_scenario
    from piezodob.experiments.runner import resolve_controllers

    (tmp_path / "ep_paren.py").write_text("raise RuntimeError('the parent folder')\n")
    path = _scenario(tmp_path / "stage (copy)", "ep_paren", "make")
    sc = apply_overrides(load_scenario(str(path)), ["duration=2.0"])
    assert sc.folder == path.parent.resolve()
    resolve_controllers(sc)
    assert Path(sys.modules["ep_paren"].__file__).parent == path.parent.resolve()


def test_a_factory_is_checked_like_any_controller(tmp_path: Path, clean_modules) -> None:
    from piezodob.experiments.registry import build_controller, probe_model

    _scenario(tmp_path, "ep_check", "make")
    m = probe_model()
    with pytest.raises(TimebaseError, match=r"controller 'ep_check:make_other_ts': Hold was "
                       r"designed for Ts = 0.002 s but the loop runs at Ts = 0.001 s"):
        build_controller("ep_check:make_other_ts", m, Ts=1e-3, search=tmp_path)
    with pytest.raises(ParameterError, match=r"ep_check:make_exit\(model, Ts=0.001, "
                       r"delay=0\) raised SystemExit: 0$"):
        build_controller("ep_check:make_exit", m, Ts=1e-3, search=tmp_path)
    assert build_controller("ep_check:make", m, Ts=1e-3, search=tmp_path).Ts == 1e-3


def test_module_that_exits_on_import_is_the_users_error(tmp_path: Path,
                                                        clean_modules) -> None:
    from piezodob.experiments.registry import resolve_entry_point

    (tmp_path / "ep_exit.py").write_text("import sys\nsys.exit('bye')\n")
    with pytest.raises(ParameterError, match=r"cannot import 'ep_exit': SystemExit: bye$"):
        resolve_entry_point("ep_exit:make", tmp_path)


@pytest.mark.parametrize(("factory", "message"), [
    ("make_exit", "raised SystemExit: 0"),
    ("make_raise", "raised RuntimeError: boom in the factory"),
    ("make_other_ts", "Hold was designed for Ts = 0.002 s but the loop runs at Ts = 0.001 s"),
])
def test_simulate_reports_the_factory_as_the_users(tmp_path: Path, clean_modules, capsys,
                                                   model_file: Path, factory: str,
                                                   message: str) -> None:
    """Exit 2 with one line naming the entry point and the exception (before: exit 0
    for SystemExit, the other Ts refused only by the read-time probe build)."""
    from piezodob.cli import main

    mod = f"ep_sim_{factory}"
    path = _scenario(tmp_path / "s (1)", mod, factory, model_file)
    assert main(["simulate", str(path), "--quick"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"controller '{mod}:{factory}'" in err[0], err
    assert message in err[0]
    # the command that runs only ff never imports it
    assert main(["simulate", str(path), "--quick", "--controller", "ff"]) == 0


def test_debug_shows_the_users_traceback(tmp_path: Path, clean_modules, capsys,
                                         model_file: Path) -> None:
    from piezodob.cli import main

    path = _scenario(tmp_path, "ep_debug", "make_raise", model_file)
    assert main(["--debug", "simulate", str(path), "--quick"]) == 2
    err = capsys.readouterr().err
    assert 'raise RuntimeError("boom in the factory")' in err  # the user's frame


@pytest.mark.parametrize(("factory", "message", "frame"), [
    ("make_other_ts", "Hold was designed for Ts = 0.002 s but the loop runs at Ts = 0.001 s",
     "raise TimebaseError("),  # where check_controller found it (the chain was dropped)
    ("make_bad_member", "the BadMember that ep_dbg_make_bad_member:make_bad_member returned "
     "raised RuntimeError: boom in signal_names when checked",
     'raise RuntimeError("boom in signal_names")'),  # was an internal error (exit 1)
])
def test_the_check_of_what_a_factory_returns_keeps_its_chain(
        tmp_path: Path, clean_modules, capsys, model_file: Path, factory: str,
        message: str, frame: str) -> None:
    """A controller a factory returned that fails its check: one line (exit 2), and with
    --debug the traceback of where it failed (the user's frame for the user's error)."""
    from piezodob.cli import main
    from piezodob.experiments.registry import build_controller, probe_model

    mod = f"ep_dbg_{factory}"
    path = _scenario(tmp_path, mod, factory, model_file)
    with pytest.raises((ParameterError, TimebaseError), match=message) as info:
        build_controller(f"{mod}:{factory}", probe_model(), Ts=1e-3, search=tmp_path)
    assert info.value.__cause__ is not None
    assert main(["simulate", str(path), "--quick"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert main(["--debug", "simulate", str(path), "--quick"]) == 2
    err_text = capsys.readouterr().err
    assert frame in err_text and "direct cause" in err_text
    assert err_text.strip().splitlines()[-1] == err[0]
