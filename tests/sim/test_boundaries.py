"""What simulate() and simulate_batch() accept from Python: nothing reaches compiled
code unchecked (issue 11, item 1)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from piezodob.control import InverseFeedforward
from piezodob.control.base import KIND_PYTHON
from piezodob.control.piezo_smc import KIND_PIEZO_SMC
from piezodob.errors import DataError, PiezodobTypeError
from piezodob.hysteresis import PrandtlIshlinskii
from piezodob.plants.piezo import PiezoActuator
from piezodob.sim import MultiSine, simulate, simulate_batch
from piezodob.sim.reference import Reference

MODEL = PrandtlIshlinskii([0.0, 20.0, 50.0], [3e-6, 0.5e-6, 0.2e-6])
SINE = MultiSine(150e-6, [20e-6], [3.0])


@dataclasses.dataclass(frozen=True, eq=False)
class _Impostor:
    """Claims PiezoSMC's compiled kind with parameter vectors that are far too short."""

    kind: int = KIND_PIEZO_SMC
    signal_names: tuple[str, ...] = ("S",)
    uses_oracle: bool = False
    Ts: float = 1e-3

    def params(self) -> np.ndarray:
        return np.zeros(2)

    def initial_state(self) -> np.ndarray:
        return np.zeros(1)

    def step(self, state, k, y, ref, oracle, u_out, sig) -> None:
        u_out[0] = 0.0


class _Short(Reference):
    def evaluate(self, t: np.ndarray) -> np.ndarray:
        return SINE.evaluate(t[:-5])


class _NaNAt(Reference):
    def evaluate(self, t: np.ndarray) -> np.ndarray:
        out = SINE.evaluate(t)
        out[7, 1, 0] = np.nan
        return out


def test_a_class_claiming_a_compiled_kind_is_refused() -> None:
    for engine in ("auto", "compiled", "python"):
        with pytest.raises(PiezodobTypeError, match="declares kind 3, the compiled kernel of "
                           "PiezoSMC or PiezoSMC1, but is not one"):
            simulate(PiezoActuator(), _Impostor(), SINE, 0.01, engine=engine)
    with pytest.raises(PiezodobTypeError, match="declares kind 3"):
        simulate_batch(PiezoActuator(), [_Impostor()], SINE, 0.01)
    # the same class declaring KIND_PYTHON runs in the Python engine
    res = simulate(PiezoActuator(), _Impostor(kind=KIND_PYTHON), SINE, 0.01)
    assert res.v.shape == (10,)
    with pytest.raises(PiezodobTypeError, match=r"kind must be an int, got '3'"):
        simulate(PiezoActuator(), _Impostor(kind="3"), SINE, 0.01)  # type: ignore[arg-type]


def test_references_are_checked_before_the_loop() -> None:
    ctrl = InverseFeedforward(MODEL)
    with pytest.raises(DataError, match=r"_Short.evaluate\(t\) must return shape .*\(10, "
                       r"\.\.\.\), got \(5, 3, 1\)"):
        simulate(PiezoActuator(), ctrl, _Short(), 0.01)
    with pytest.raises(DataError, match=r"not finite at tick 7 \(t = 0.007 s\)"):
        simulate(PiezoActuator(), ctrl, _NaNAt(), 0.01)
    with pytest.raises(DataError, match="not finite at tick 7"):
        simulate_batch(PiezoActuator(), [ctrl], _NaNAt(), 0.01)
    with pytest.raises(PiezodobTypeError, match="reference must be a Reference"):
        simulate(PiezoActuator(), ctrl, [150e-6] * 10, 0.01)  # type: ignore[arg-type]


def test_the_dac_cannot_exceed_the_amplifier_range() -> None:
    """Issue 11 item 7: a DAC range wider than the amplifier is refused (the plant's
    hysteresis is modelled over the amplifier range only); infinite limits are the
    amplifier's, so the applied voltage stays within it."""
    from piezodob.control import OpenLoop
    from piezodob.errors import ParameterError
    from piezodob.sim import DAC

    v = np.array([500.0, -300.0, 60.0])
    with pytest.raises(ParameterError, match=r"the DAC range \[-500, 500\] V exceeds the "
                       r"amplifier range \[-20, 120\] V"):
        simulate(PiezoActuator(), OpenLoop(v), SINE, 0.003, dac=DAC(lo=-500.0, hi=500.0))
    res = simulate(PiezoActuator(), OpenLoop(v), SINE, 0.003, dac=DAC.ideal())
    np.testing.assert_array_equal(res.v, [120.0, -20.0, 60.0])


class _CountingStates:
    """A Python controller that counts its ``initial_state()`` calls."""

    kind = KIND_PYTHON
    signal_names = ()
    uses_oracle = False
    Ts = None

    def __init__(self) -> None:
        self.states = 0

    def params(self) -> np.ndarray:
        return np.zeros(0)

    def initial_state(self) -> np.ndarray:
        self.states += 1
        return np.zeros(0)

    def step(self, state, k, y, ref, oracle, u_out, sig) -> None:
        u_out[:] = 0.0


def test_a_refused_run_never_asks_for_the_controllers_state(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Every refusal of ``simulate`` comes before ``initial_state()`` (a controller's
    state is made once per run that runs), so a bad setting gets its own error even
    when the controller's state would be refused too."""
    from piezodob import _resources
    from piezodob.errors import ParameterError, ResourceError
    from piezodob.plants.examples import xy_stage
    from piezodob.sim import DAC, Constant
    from piezodob.sim.loop import MAX_SUBSTEPS

    plant = PiezoActuator()
    refused = [
        (ParameterError, lambda c: simulate(plant, c, SINE, 0.01, n_sub=MAX_SUBSTEPS + 1)),
        (ParameterError, lambda c: simulate(plant, c, SINE, 1e-5)),
        (ResourceError, lambda c: simulate(plant, c, SINE, 100.0)),  # 10 MiB, below
        (PiezodobTypeError, lambda c: simulate(object(), c, SINE, 0.01)),  # type: ignore[arg-type]
        (PiezodobTypeError, lambda c: simulate(plant, c, SINE, 0.01, force=3.0)),  # type: ignore[arg-type]
        (ParameterError, lambda c: simulate(plant, c, SINE, 0.01, dac=DAC(lo=-500.0))),
        (ParameterError, lambda c: simulate(plant, c, SINE, 0.01, record=["nope"])),
        (ParameterError, lambda c: simulate(xy_stage(), c, Constant([0.0, 0.0]), 0.01,
                                            engine="compiled")),
    ]
    monkeypatch.setattr(_resources, "available_bytes", lambda: 10 * 2**20)
    for i, (error, run) in enumerate(refused):
        ctrl = _CountingStates()
        with pytest.raises(error):
            run(ctrl)
        assert ctrl.states == 0, i
    ctrl = _CountingStates()
    simulate(plant, ctrl, SINE, 0.003)
    assert ctrl.states == 1
