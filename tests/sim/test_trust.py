"""What the simulator takes from its caller is checked, not trusted (issue 23).

* numeric settings out of their physical range are refused before anything is
  allocated: ``Ts`` outside ``TS_RANGE``, a ``delay`` other than 0/1, metric windows
  beyond the run, a reference beyond any stage;
* a controller's declared ``kind``, state, parameters and signals are checked against
  the kernel it would run (a subclass of a built-in controller whose
  ``initial_state()`` was shorter corrupted the heap; with a shorter ``params()`` the
  compiled loop read past it);
* an exception in a user's ``step`` is the user's (ControllerError, exit 2), not an
  internal error.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from piezodob.control.base import KIND_PYTHON
from piezodob.control.basic import LinearFeedback, OpenLoop
from piezodob.control.piezo_smc import PiezoSMC
from piezodob.errors import ControllerError, DataError, ParameterError, PiezodobTypeError
from piezodob.experiments.bench import Bench, bench_from
from piezodob.hysteresis import PrandtlIshlinskii
from piezodob.plants.piezo import PiezoActuator
from piezodob.sim import MultiSine, simulate, simulate_batch
from piezodob.sim.loop import TS_RANGE

PLANT = PiezoActuator()
REF = MultiSine(50e-6, [10e-6], [3.0])
LF = LinearFeedback(kp=1e5, ki=1e7)


@pytest.mark.parametrize("Ts", [1e-12, 1e-9, 1e-7, 2.0])
def test_a_sampling_period_outside_the_physical_range_is_refused(Ts: float) -> None:
    """``bench.Ts`` = 1e-12 .. 1e-7 gave "Coefficient array is empty" / "Singular
    matrix" (internal errors): refused, saying what is allowed, by the loop, the batch
    and the bench."""
    allowed = r"outside the sampling periods a loop runs at: \[1e-06, 1\] s"
    with pytest.raises(ParameterError, match=allowed):
        simulate(PLANT, LF, REF, 1.0, Ts=Ts)
    with pytest.raises(ParameterError, match=allowed):
        simulate_batch(PLANT, [LF], REF, 1.0, Ts=Ts)
    with pytest.raises(ParameterError, match=r"bench\.Ts = .* outside"):
        bench_from({"Ts": Ts})
    assert TS_RANGE == (1e-6, 1.0)


def test_the_bench_is_validated_when_it_is_built() -> None:
    b = bench_from({})
    for change, match in (({"n_sub": 0}, "bench.n_sub must be >= 1"),
                          ({"n_sub": 2.5}, "bench.n_sub must be an integer"),
                          ({"delay": 2}, "bench.delay must be False/True or 0/1"),
                          ({"seed": -1}, "bench.seed must be >= 0"),
                          ({"plant": "x"}, "bench.plant must be a PiezoActuator")):
        with pytest.raises((ParameterError, PiezodobTypeError), match=match):
            dataclasses.replace(b, **change)
    assert isinstance(dataclasses.replace(b, delay=1), Bench)


def test_delay_is_zero_or_one_sample() -> None:
    for bad in (2, -1, 0.5, "yes", None):
        with pytest.raises(ParameterError, match=r"delay must be False/True or 0/1"):
            simulate(PLANT, LF, REF, 0.01, delay=bad)  # type: ignore[arg-type]
        with pytest.raises(ParameterError, match=r"delays\[1\] must be False/True or 0/1"):
            simulate_batch(PLANT, [LF, LF], REF, 0.01, delays=[False, bad])  # type: ignore[list-item]
    a = simulate(PLANT, LF, REF, 0.01, delay=1)
    b = simulate(PLANT, LF, REF, 0.01, delay=np.True_)  # type: ignore[arg-type]
    assert np.array_equal(a.v, b.v) and a.params["delay"] is True


def test_metric_windows_lie_within_the_run() -> None:
    for bad in ([(5.0, 10.0)], [(0.0, 0.05)], [(-0.1, 0.005)], [(0.01, math.inf)]):
        with pytest.raises(ParameterError, match=r"lies beyond the run: windows must be "
                           r"within \[0, 0.01\] s"):
            simulate(PLANT, LF, REF, 0.01, metric_windows=bad)
        with pytest.raises(ParameterError, match="lies beyond the run"):
            simulate_batch(PLANT, [LF], REF, 0.01, metric_windows=bad)
    r = simulate(PLANT, LF, REF, 0.01, metric_windows=[(0.0, 0.01), (0.005, math.inf)])
    assert r.window_metrics[:, 2].tolist() == [10.0, 5.0]  # ticks counted in each


def test_a_reference_beyond_any_stage_is_refused() -> None:
    """A multisine amplitude of 1e300 m was run; the limits are the scenarios' (1 m,
    and 1 m at 1e6 rad/s for the derivatives)."""
    for ref, what in ((MultiSine(0.0, [1e300], [1.0]), "value is 1e\\+297 m at tick 1"),
                      (MultiSine(0.0, [0.5], [1e7]), "first derivative is"),
                      (MultiSine(2.0, [0.0], [0.0]), "value is 2 m at tick 0")):
        with pytest.raises(DataError, match=f"MultiSine: the reference's {what}"):
            simulate(PLANT, LF, ref, 0.01)
        with pytest.raises(DataError, match="a piezo run allows at most"):
            simulate_batch(PLANT, [LF], ref, 0.01)


class _Custom:
    kind = KIND_PYTHON
    signal_names: tuple[str, ...] = ()
    uses_oracle = False
    Ts = 1e-3

    def params(self) -> np.ndarray:
        return np.zeros(0)

    def initial_state(self) -> np.ndarray:
        return np.zeros(1)

    def step(self, state, k, y, ref, oracle, u_out, sig) -> None:
        u_out[0] = 1.0


@pytest.mark.parametrize("kind", [99, 2**62, -2])
def test_a_kind_no_kernel_has_is_refused(kind: int) -> None:
    c = _Custom()
    c.kind = kind  # type: ignore[assignment]
    with pytest.raises(ParameterError, match=f"_Custom.kind is {kind}: a controller "
                       r"declares KIND_PYTHON \(-1, its step runs from Python\) or the kind "
                       r"of a built-in controller \(0, 1, 2, 3, 4, 5, 6, 7\)"):
        simulate(PLANT, c, REF, 0.01)


def test_members_that_are_not_methods_are_refused() -> None:
    for member in ("step", "params", "initial_state"):
        c = _Custom()
        setattr(c, member, None)
        with pytest.raises(PiezodobTypeError, match=f"_Custom.{member} must be a method, "
                           "got None"):
            simulate(PLANT, c, REF, 0.01)


@dataclasses.dataclass(frozen=True, eq=False)
class _ShortState(LinearFeedback):
    def initial_state(self) -> np.ndarray:
        return np.zeros(0)


@dataclasses.dataclass(frozen=True, eq=False)
class _ShortParams(LinearFeedback):
    def params(self) -> np.ndarray:
        return super().params()[:2]


@dataclasses.dataclass(frozen=True, eq=False)
class _OtherParams(LinearFeedback):
    def params(self) -> np.ndarray:
        return super().params() * 2.0


@dataclasses.dataclass(frozen=True, eq=False)
class _FewerSignals(LinearFeedback):
    @property
    def signal_names(self) -> tuple[str, ...]:
        return ()


@dataclasses.dataclass(frozen=True, eq=False)
class _OwnStep(LinearFeedback):
    def step(self, state, k, y, ref, oracle, u_out, sig) -> None:
        u_out[0] = 7.0


@dataclasses.dataclass(frozen=True, eq=False)
class _OwnStepPython(_OwnStep):
    kind = KIND_PYTHON


@dataclasses.dataclass(frozen=True, eq=False)
class _Same(LinearFeedback):
    pass


@pytest.mark.parametrize("engine", ["auto", "python"])
def test_a_subclass_keeps_the_layout_of_the_kernel_it_inherits(engine: str) -> None:
    """Each lie is refused by name, field, size found and size required, before the
    kernel runs (a shorter state corrupted the heap in both engines)."""
    args = {"kp": 1e5, "ki": 1e7}
    with pytest.raises(DataError, match=r"_ShortState.initial_state\(\) has 0 entries; "
                       r"the kernel of LinearFeedback it inherits needs 1"):
        simulate(PLANT, _ShortState(**args), REF, 0.01, engine=engine)
    with pytest.raises(DataError, match=r"_FewerSignals.signal_names has 0 names; the "
                       r"kernel of LinearFeedback it inherits writes 1 signals"):
        simulate(PLANT, _FewerSignals(**args), REF, 0.01, engine=engine)
    with pytest.raises(DataError, match=r"_OwnStep overrides step but declares kind 1"):
        simulate(PLANT, _OwnStep(**args), REF, 0.01, engine=engine)
    # its own step, from Python (before: the inherited kernel ran instead)
    r = simulate(PLANT, _OwnStepPython(**args), REF, 0.01, engine=engine)
    assert r.params["engine"] == "python" and np.all(r.u == 7.0)
    same = simulate(PLANT, _Same(**args), REF, 0.01, engine=engine)
    assert np.array_equal(same.v, simulate(PLANT, LF, REF, 0.01, engine=engine).v)
    assert same.params["engine"] == ("compiled" if engine == "auto" else "python")


def test_the_compiled_loop_reads_only_the_parameters_the_class_builds() -> None:
    args = {"kp": 1e5, "ki": 1e7}
    with pytest.raises(DataError, match=r"_ShortParams.params\(\) has 2 entries; the "
                       r"kernel of LinearFeedback it inherits needs 5"):
        simulate(PLANT, _ShortParams(**args), REF, 0.01)
    with pytest.raises(DataError, match=r"_OtherParams.params\(\) differs from the vector "
                       "LinearFeedback builds"):
        simulate(PLANT, _OtherParams(**args), REF, 0.01)
    with pytest.raises(DataError, match=r"controllers\[1\]: _ShortState.initial_state"):
        simulate_batch(PLANT, [LF, _ShortState(**args)], REF, 0.01)
    with pytest.raises(DataError, match=r"controllers\[0\]: _ShortParams.params"):
        simulate_batch(PLANT, [_ShortParams(**args)], REF, 0.01)
    res = simulate_batch(PLANT, [_Same(**args), LF], REF, 0.01)
    assert res.rms_error[0, 0] == res.rms_error[1, 0]


_PI = PrandtlIshlinskii(np.linspace(0.0, 60.0, 6),
                        np.array([0.6, 0.1, 0.08, 0.06, 0.04, 0.02]) * 1e-6)


def _subclasses(base: type, kind: int | None) -> dict[str, type]:
    """Subclasses of ``base`` that keep its ``step`` (kind ``base``'s if None, else
    ``kind``): with a 1-entry ``params()``, with the class's own vector changing on a
    later call, and with nothing overridden."""
    ns: dict[str, object] = {} if kind is None else {"kind": kind}

    def one(name: str, **members: object) -> type:
        return dataclasses.dataclass(frozen=True, eq=False)(
            type(name, (base,), {**ns, **members}))

    def later(self):  # the class's vector the first time, a short one after
        calls = self.__dict__.setdefault("_calls", [])
        calls.append(1)
        return base.params(self) if len(calls) == 1 else np.zeros(1)

    return {"short": one("Short", params=lambda self: np.zeros(1)),
            "later": one("Later", params=later), "same": one("Same")}


_BUILT = {"LinearFeedback": (LinearFeedback, {"kp": 1e5, "ki": 1e7}),
          "PiezoSMC": (PiezoSMC, {"model": _PI, "mode": "dob-smc"})}


@pytest.mark.parametrize("base", sorted(_BUILT))
@pytest.mark.parametrize("how", ["KIND_PYTHON", "compiled kind, engine='python'"])
def test_the_inherited_kernel_reads_only_checked_parameters_in_the_python_engine(
        base: str, how: str) -> None:
    """A subclass that keeps the kernel's ``step`` but overrides ``params()`` made the
    Python engine run the kernel on that vector unchecked (``np.zeros(1)``: read past
    it), whether it declared KIND_PYTHON or ran its compiled kind with
    engine='python'.  Refused like the compiled loop refuses it; the kernel then runs on
    the vector checked once (a later ``params()`` is not read)."""
    cls, args = _BUILT[base]
    sub = _subclasses(cls, KIND_PYTHON if how == "KIND_PYTHON" else None)
    with pytest.raises(DataError, match=r"^Short.params\(\) has 1 entries; the kernel of "
                       f"{base} it inherits needs"):
        simulate(PLANT, sub["short"](**args), REF, 0.01, engine="python")
    ref = simulate(PLANT, cls(**args), REF, 0.01, engine="python")
    for c in (sub["later"](**args), sub["same"](**args)):
        r = simulate(PLANT, c, REF, 0.01, engine="python")
        assert r.params["engine"] == "python" and np.array_equal(r.v, ref.v)
    if how == "KIND_PYTHON":  # no compiled kernel: refused by the batch
        with pytest.raises(PiezodobTypeError, match="has no compiled kernel"):
            simulate_batch(PLANT, [sub["short"](**args)], REF, 0.01)
    else:  # the batch runs compiled and checks it as the compiled loop does
        with pytest.raises(DataError, match=r"controllers\[0\]: Short.params\(\) has 1"):
            simulate_batch(PLANT, [sub["short"](**args)], REF, 0.01)


def test_a_subclass_of_the_two_kinds_of_kernel_is_checked_alike() -> None:
    """OpenLoop (no signals, a command table) subclassed with a longer state."""

    @dataclasses.dataclass(frozen=True, eq=False)
    class Longer(OpenLoop):
        def initial_state(self) -> np.ndarray:
            return np.zeros(super().initial_state().size + 3)

    with pytest.raises(DataError, match=r"Longer.initial_state\(\) has 3 entries; the "
                       r"kernel of OpenLoop it inherits needs 0"):
        simulate(PLANT, Longer(np.zeros(10)), REF, 0.01)


class _Raises(_Custom):
    def step(self, state, k, y, ref, oracle, u_out, sig) -> None:
        if k == 3:
            raise KeyError("gain")
        u_out[0] = 1.0


def test_an_exception_in_a_users_step_is_the_users() -> None:
    with pytest.raises(ControllerError, match=r"^_Raises.step raised KeyError: 'gain' "
                       r"\(tick 3, t = 0.003 s\)$") as info:
        simulate(PLANT, _Raises(), REF, 0.01)
    assert isinstance(info.value, ValueError)
    assert isinstance(info.value.__cause__, KeyError)
    assert (info.value.controller, info.value.tick) == ("_Raises", 3)

    class BadState(_Custom):
        def initial_state(self) -> np.ndarray:
            return 1 / 0  # type: ignore[return-value]

    with pytest.raises(ControllerError, match=r"BadState.initial_state\(\) raised "
                       "ZeroDivisionError: division by zero"):
        simulate(PLANT, BadState(), REF, 0.01)

    class Exits(_Custom):
        def step(self, state, k, y, ref, oracle, u_out, sig) -> None:
            sys.exit("bye")

    with pytest.raises(ControllerError, match=r"Exits.step raised SystemExit: bye \(tick 0"):
        simulate(PLANT, Exits(), REF, 0.01)


MODULE = '''
import numpy as np
from piezodob.control import KIND_PYTHON


class Flaky:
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
        if k == 5:
            raise RuntimeError("boom in step")
        u_out[0] = 10.0


def make(model, Ts, delay):
    return Flaky(Ts)
'''


def test_the_command_line_reports_a_users_step_as_the_users(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    """Exit 2, one line naming the class and the exception (before: "internal error
    ... please report", exit 1); the user's frame with --debug."""
    from piezodob.cli import main
    from piezodob.experiments.modelio import save_model
    from piezodob.experiments.registry import probe_model

    monkeypatch.setattr(sys, "path", list(sys.path))
    (tmp_path / "ep_flaky.py").write_text(MODULE, encoding="utf-8")
    save_model(probe_model(), tmp_path / "model.json")
    path = tmp_path / "mine.toml"
    path.write_text('name = "mine"\nkind = "tracking"\nduration = 1.0\n'
                    'controllers = ["ep_flaky:make"]\n[model]\nfile = "'
                    f'{tmp_path / "model.json"}"\n[reference]\noffset_um = 30.0\n'
                    'amplitudes_um = [10.0]\nomegas = [3.0]\n', encoding="utf-8")
    try:
        assert main(["simulate", str(path), "--quick"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1, err
        assert "Flaky.step raised RuntimeError: boom in step (tick 5" in err[0]
        assert "internal error" not in err[0]
        assert main(["--debug", "simulate", str(path), "--quick"]) == 2
        assert 'raise RuntimeError("boom in step")' in capsys.readouterr().err
    finally:
        sys.modules.pop("ep_flaky", None)


def test_a_batch_counts_its_runs_in_the_memory_estimate(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The estimate counted the ticks only: many short runs were allocated whatever
    they needed (each run has its bench, states and window sums)."""
    from piezodob import _resources
    from piezodob._resources import ResourceError

    monkeypatch.setattr(_resources, "available_bytes", lambda: 10_000_000)  # 10 MB
    with pytest.raises(ResourceError, match=r"simulate_batch: 4000 runs of 10 ticks on 1 "
                       r"threads needs about .* MiB of memory; 9.54 MiB is available: "
                       "fewer runs per batch"):
        simulate_batch(PLANT, [LF] * 4000, REF, 0.01, threads=1)
    assert simulate_batch(PLANT, [LF] * 40, REF, 0.01, threads=1).completed.tolist() == \
        [10] * 40


def test_the_error_budget_refuses_a_bench_too_fast_for_its_sampling_rows() -> None:
    from piezodob.experiments.budget import budget_variants
    from piezodob.experiments.registry import probe_model

    with pytest.raises(ParameterError, match=r"error budget: its sampling rows run 10x "
                       r"faster, at Ts = 5e-07 s, below the smallest period 1e-06 s"):
        budget_variants(bench_from({"Ts": 5e-6}), probe_model())
    assert len(budget_variants(bench_from({"Ts": 1e-5}), probe_model())) == 10


def test_fault_and_sensor_settings_within_their_physical_range() -> None:
    """A spike period of 10**30 ticks was an internal OverflowError; a fault that starts
    after the run never happened, silently; a noise of 1e300 m was run."""
    from piezodob.sim import Sensor, SensorFault

    with pytest.raises(ParameterError, match=r"every must be <= 4611686018427387904"):
        SensorFault("spike", 0.0, 0.005, magnitude=1e-6, every=10**30)
    with pytest.raises(ParameterError, match=r"magnitude must be in \[-1.0, 1.0\]"):
        SensorFault("spike", 0.0, 0.005, magnitude=1e300)
    with pytest.raises(ParameterError, match=r"t_start must be in \[0.0, 32000000.0\]"):
        SensorFault("stuck", 1e10, 2e10)
    late = SensorFault("stuck", 100.0, math.inf)
    with pytest.raises(ParameterError, match=r"faults\[1\] \(stuck from t = 100 s\) starts "
                       r"after the run's last tick at 0.009 s: it would never happen"):
        simulate(PLANT, LF, REF, 0.01, faults=[SensorFault("nan", 0.0, 0.001), late])
    with pytest.raises(ParameterError, match="would never happen"):
        simulate_batch(PLANT, [LF], REF, 0.01, faults=[late])
    with pytest.raises(ParameterError, match=r"noise_rms must be in \[0.0, 1.0\]"):
        Sensor(noise_rms=1e300)
    r = simulate(PLANT, LF, REF, 0.01, faults=[SensorFault("dropout", 0.005, math.inf)])
    assert r.injected_faults.tolist() == [0] * 5 + [2] * 5
