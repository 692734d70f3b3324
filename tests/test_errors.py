"""One error root (issue 12, item 1): every error piezodob raises on purpose is a
``PiezodobError`` (and a ``ValueError`` or ``TypeError``); the command line gives
exit 2 for those and file-system errors, exit 1 for anything else."""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import numpy as np
import pytest

import piezodob
from piezodob import errors
from piezodob.errors import PiezodobError, TimebaseError


def _package_exceptions() -> list[type[BaseException]]:
    found: dict[str, type[BaseException]] = {}
    for info in pkgutil.walk_packages(piezodob.__path__, "piezodob."):
        if info.name.endswith(".__main__"):  # importing it runs the command line
            continue
        mod = importlib.import_module(info.name)
        for _, obj in inspect.getmembers(mod, inspect.isclass):
            if issubclass(obj, BaseException) and obj.__module__.startswith("piezodob"):
                found[f"{obj.__module__}.{obj.__qualname__}"] = obj
    return list(found.values())


def test_every_package_exception_has_the_one_root() -> None:
    excs = _package_exceptions()
    assert len(excs) >= 15
    for exc in excs:
        if exc.__name__ == "_Terminated" or exc is PiezodobError or issubclass(exc, Warning):
            continue  # SIGTERM, the root itself, warnings
        assert issubclass(exc, PiezodobError), exc
        assert issubclass(exc, ValueError | TypeError), exc


def test_the_hierarchy_is_listed_in_the_module() -> None:
    for name in errors.__all__:
        assert name in errors.__doc__, name


def test_the_same_mistake_raises_the_same_type() -> None:
    from piezodob.control import InverseFeedforward, PiezoSMC
    from piezodob.errors import PiezodobTypeError

    for cls in (InverseFeedforward, PiezoSMC):
        with pytest.raises(PiezodobTypeError, match="PI hysteresis model"):
            cls("not a model")


def test_cli_exit_codes(monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    from piezodob import cli

    def bug(args, progress):
        return 1 // 0

    monkeypatch.setattr(cli, "_cmd_simulate", bug)
    assert cli.main(["simulate", "sine"]) == 1
    err = capsys.readouterr().err
    assert err == ("piezodob: internal error (ZeroDivisionError: integer division or modulo "
                   "by zero) - please report; rerun with --debug for the traceback\n")

    def plain_value_error(args, progress):  # not the user's mistake: a bug
        raise ValueError("x")

    monkeypatch.setattr(cli, "_cmd_simulate", plain_value_error)
    assert cli.main(["simulate", "sine"]) == 1
    assert "internal error (ValueError: x)" in capsys.readouterr().err

    def user_error(args, progress):
        raise TimebaseError("Ts differs")

    monkeypatch.setattr(cli, "_cmd_simulate", user_error)
    assert cli.main(["simulate", "sine"]) == 2
    assert capsys.readouterr().err == "piezodob: error: Ts differs\n"

    def disk(args, progress):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(cli, "_cmd_simulate", disk)
    assert cli.main(["simulate", "sine"]) == 2
    monkeypatch.setattr(cli, "_cmd_simulate", bug)
    assert cli.main(["--debug", "simulate", "sine"]) == 1
    assert "Traceback" in capsys.readouterr().err


def test_a_controller_run_at_another_period_is_refused() -> None:
    """Issue 12, item 2: ``PiezoSMC(Ts=1e-3)`` in a 0.1 ms loop integrated with its own
    1 ms, silently; now the mismatch names both periods."""
    from piezodob.control import OpenLoop, PiezoSMC
    from piezodob.experiments.registry import probe_model
    from piezodob.plants.piezo import PiezoActuator
    from piezodob.sim import MultiSine, simulate, simulate_batch

    ref = MultiSine(150e-6, [20e-6], [3.0])
    ctrl = PiezoSMC(probe_model(), Ts=1e-3)
    msg = (r"PiezoSMC was designed for Ts = 0.001 s but the loop runs at Ts = 0.0001 s; "
           r"build the controller with Ts=0.0001 or run the loop with Ts=0.001")
    with pytest.raises(TimebaseError, match=msg):
        simulate(PiezoActuator(), ctrl, ref, 0.5, Ts=1e-4)
    with pytest.raises(TimebaseError, match=r"controllers\[1\]: PiezoSMC was designed"):
        simulate_batch(PiezoActuator(), [PiezoSMC(probe_model(), Ts=1e-4), ctrl], ref, 0.01,
                       Ts=1e-4)
    simulate(PiezoActuator(), PiezoSMC(probe_model(), Ts=1e-4), ref, 0.01, Ts=1e-4)
    # a command table has no period of its own
    simulate(PiezoActuator(), OpenLoop(np.zeros(3)), ref, 0.003, Ts=1e-4)
