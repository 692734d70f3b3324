"""Requests that would not fit in memory are refused up front, with the estimate
(issue 11, item 5)."""

from __future__ import annotations

import numpy as np
import pytest

from piezodob import _resources
from piezodob._resources import ResourceError, check_memory, format_bytes
from piezodob.control import OpenLoop
from piezodob.hysteresis import fit_pi
from piezodob.plants.piezo import PiezoActuator
from piezodob.sim import MultiSine, simulate


def test_format_and_threshold(monkeypatch: pytest.MonkeyPatch) -> None:
    assert format_bytes(512) == "512 B"
    assert format_bytes(1.5 * 2**30) == "1.5 GiB"
    monkeypatch.setattr(_resources, "available_bytes", lambda: 1000)
    check_memory(800, "x")  # exactly the usable fraction is allowed
    with pytest.raises(ResourceError, match="x needs about 801 B of memory; 1000 B is "
                       "available: do less"):
        check_memory(801, "x", "do less")


def test_simulate_and_fit_refuse_before_allocating(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(_resources, "available_bytes", lambda: 10_000_000)  # 10 MB
    ref = MultiSine(0.0, [0.0], [0.0])
    with pytest.raises(ResourceError, match=r"simulate: 100000 ticks with 7 recorded "
                       r"channels needs about"):
        simulate(PiezoActuator(), OpenLoop(np.zeros(3)), ref, 100.0)
    # fewer channels and decimation bring it within the limit
    simulate(PiezoActuator(), OpenLoop(np.zeros(3)), ref, 1.0, record=["x"], decimate=10)
    v = np.sin(np.linspace(0.0, 20.0, 20_000))
    with pytest.raises(ResourceError, match="fit_pi: 20000 samples x 100 operators"):
        fit_pi(v, v, 100)


def test_scenarios_refuse_before_any_work(monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    from piezodob.cli import main

    assert main(["simulate", "sine", "--set", "duration=40000000"]) == 2
    err = capsys.readouterr().err
    assert "needs about" in err and "duration 4e+07 s" in err
    assert main(["simulate", "identification", "--set", "input.cycles=1000000"]) == 2
    assert "identification: 2e+10 samples" in capsys.readouterr().err
