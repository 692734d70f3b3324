"""Many closed-loop runs of one tracking scenario: the unit of work of tuning and
Monte Carlo.

A :class:`TrackingSetup` is everything about a tracking scenario that does not change
from run to run (the timed scenario, its bench, the identified model, reference,
force, faults and metric windows), built once.  :func:`evaluate` runs ``K`` closed
loops of one controller on it in one batch (:func:`piezodob.sim.simulate_batch`,
metrics only), each with its own gains, plant/bench :class:`Variant` and noise seed.
Run ``i`` gives exactly the metrics of ``setup.run(controller, gains[i], variants[i],
seeds[i])``, which keeps the full trace (the same tick functions; tested).

Metrics (SI units) are those of ``metrics.json`` for a whole run: the RMS and maximum
error of the true position after the first :data:`~piezodob.experiments.config.
WINDOW_SKIP` seconds, and per scenario window after ``WINDOW_SKIP`` from its start;
plus the RMS voltage rate (chattering), the ticks whose command the amplifier clipped
and the divergence flag.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence, Sized
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np

from piezodob._validation import check_nonnegative, check_positive
from piezodob.control.base import Controller
from piezodob.errors import ParameterError, PiezodobTypeError
from piezodob.experiments.bench import Bench, bench_from, scaled_plant
from piezodob.experiments.config import WINDOW_SKIP, Scenario, ScenarioError, gains_for
from piezodob.experiments.gains import check_gains
from piezodob.hysteresis.base import PlayHysteresis
from piezodob.plants.forces import Force
from piezodob.plants.piezo import PiezoActuator
from piezodob.sim.batch import BatchResult, simulate_batch
from piezodob.sim.components import Sensor
from piezodob.sim.faults import SensorFault
from piezodob.sim.loop import simulate
from piezodob.sim.reference import MultiSine, StepSequence, TriangleScan
from piezodob.sim.result import SimulationResult

__all__ = ["VARIANT_RANGE", "Evaluation", "TrackingSetup", "Variant", "evaluate"]

_SCALES = ("m", "c", "k", "hysteresis", "creep", "noise")
#: allowed ``[lo, hi]`` of each multiplier of a :class:`Variant` (robust sets, Monte
#: Carlo spreads): a variation of the scenario's bench; beyond it, another bench (its
#: ``[plant]`` and ``[bench]`` tables)
VARIANT_RANGE: dict[str, tuple[float, float]] = {
    "m": (1e-3, 1e3), "c": (1e-3, 1e3), "k": (1e-3, 1e3), "hysteresis": (1e-3, 1e3),
    "creep": (0.0, 1e3), "noise": (0.0, 1e3)}


@dataclass(frozen=True)
class Variant:
    """One run's plant and bench variation, as multipliers of the scenario's values.

    Parameters
    ----------
    m, c, k : float, default 1
        Scale of the true mass, damping and stiffness, in ``[1e-3, 1e3]``.
    hysteresis : float, default 1
        Scale of the true Bouc–Wen gains ``d_p`` and ``A`` (the travel scales by about
        as much; the identified model, built on the nominal plant, then mismatches), in
        ``[1e-3, 1e3]``.
    creep : float, default 1
        Scale of the creep weights ``c_k``, in ``[0, 1e3]``.
    noise : float, default 1
        Scale of the sensor noise RMS, in ``[0, 1e3]`` (:data:`VARIANT_RANGE`).
    delay : bool or None, default None
        One-sample computation delay the bench applies; ``None`` keeps the scenario's
        ``[bench] delay``.
    told_delay : bool or None, default None
        The delay the controller is told (built with); ``None`` keeps the scenario's
        ``[bench] told_delay`` (default its ``delay``).  ``delay=True`` with the
        controller told none is an *unannounced* one-sample delay.

    Raises
    ------
    ParameterError
        A multiplier that is not a number in its range (one line naming it).
    """

    m: float = 1.0
    c: float = 1.0
    k: float = 1.0
    hysteresis: float = 1.0
    creep: float = 1.0
    noise: float = 1.0
    delay: bool | None = None
    told_delay: bool | None = None

    def __post_init__(self) -> None:
        for name in ("m", "c", "k", "hysteresis"):
            object.__setattr__(self, name, check_positive(f"variant {name}",
                                                          getattr(self, name)))
        for name in ("creep", "noise"):
            object.__setattr__(self, name, check_nonnegative(f"variant {name}",
                                                             getattr(self, name)))
        for name, (lo, hi) in VARIANT_RANGE.items():
            x = getattr(self, name)
            if not lo <= x <= hi:
                raise ParameterError(f"variant {name} = {x:g}: a multiplier of the scenario's "
                                     f"value must be in [{lo:g}, {hi:g}] (for another bench, "
                                     "change the scenario's [plant] or [bench])")
        for name in ("delay", "told_delay"):
            x = getattr(self, name)
            if x is not None and not isinstance(x, bool | np.bool_):
                raise PiezodobTypeError(f"variant {name} must be a bool or None, got {x!r}")
            if x is not None:
                object.__setattr__(self, name, bool(x))

    def as_dict(self) -> dict[str, Any]:
        """The fields as a plain dict."""
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class Evaluation:
    """Metrics of ``K`` runs; arrays of shape ``(K,)``.

    Attributes
    ----------
    rms_error, max_error : ndarray
        RMS and maximum ``|x - x_d|`` over the whole run after the start skip [m].
    rms_voltage_rate : ndarray
        RMS of ``(v_k - v_{k-1}) / Ts`` over the same ticks [V/s].
    saturated_ticks : ndarray of int
        Ticks whose command the amplifier clipped.
    diverged : ndarray of bool
        The state or the command became non-finite.
    windows : dict of str to ndarray
        RMS error [m] per scenario window (after its start skip).
    batch : BatchResult
        The batch run (the whole-run window first, then the scenario's windows).
    """

    rms_error: np.ndarray
    max_error: np.ndarray
    rms_voltage_rate: np.ndarray
    saturated_ticks: np.ndarray
    diverged: np.ndarray
    windows: dict[str, np.ndarray]
    batch: BatchResult


@dataclass(frozen=True, eq=False)
class TrackingSetup:
    """Everything about one tracking scenario that is shared by its runs.

    Build it with :meth:`from_scenario`.

    Attributes
    ----------
    name : str
        Scenario name.
    data : dict
        The timed scenario (``Scenario.timed``).
    bench : Bench
        The nominal bench.
    model : PlayHysteresis
        The identified model the controllers are built around.
    duration : float
        Run length [s].
    reference : MultiSine, TriangleScan or StepSequence
    force : Force
    faults : tuple of SensorFault
    windows : dict of str to (float, float)
        The scenario's metric windows [s] (before the start skip).
    """

    name: str
    data: dict[str, Any]
    bench: Bench
    model: PlayHysteresis
    duration: float
    reference: MultiSine | TriangleScan | StepSequence
    force: Force
    faults: tuple[SensorFault, ...]
    windows: dict[str, tuple[float, float]] = field(default_factory=dict)

    @classmethod
    def from_scenario(cls, scenario: Scenario, *, quick: bool = False,
                      model: PlayHysteresis | None = None,
                      progress: Callable[[str], None] | None = None) -> TrackingSetup:
        """The setup of a tracking ``scenario`` (``quick``: its shortened form); the
        model is identified on the scenario's bench unless ``model`` is given (or the
        scenario names a model file; ``progress`` is told when the identification is
        not cached yet)."""
        from piezodob.experiments.runner import faults_of, force_of, model_for, reference_of

        if scenario.kind != "tracking":
            raise ScenarioError(f"{scenario.source}: a tracking scenario is needed, got kind "
                                f"{scenario.kind!r}")
        if "feedforward" in scenario.data:
            raise ScenarioError(
                f"{scenario.source}: [feedforward] shapes the reference in simulate and "
                "reproduce only; tune, montecarlo and learn evaluate the controller alone "
                "(remove the table, or replay a learned table with simulate --feedforward)")
        data = scenario.timed(quick)
        bench = bench_from(data.get("bench", {}), data.get("plant", {}))
        mdl = model if model is not None else model_for(data, None, bench, scenario.source,
                                                        scenario.folder, progress=progress)
        windows = {k: (float(a), float(b)) for k, (a, b) in data.get("windows", {}).items()}
        return cls(scenario.name, data, bench, mdl, float(data["duration"]),
                   reference_of(data), force_of(data), faults_of(data), windows)

    # ---- one run's parts ----------------------------------------------------------------
    def plant(self, variant: Variant | None = None) -> PiezoActuator:
        """The true plant of a run: the nominal one scaled by ``variant``."""
        v = Variant() if variant is None else variant
        return scaled_plant(self.bench.plant, m=v.m, c=v.c, k=v.k, hysteresis=v.hysteresis,
                            creep=v.creep)

    def sensor(self, variant: Variant | None = None) -> Sensor:
        """The sensor of a run (noise scaled by ``variant``)."""
        v = Variant() if variant is None else variant
        s = self.bench.sensor
        return s if v.noise == 1.0 else dataclasses.replace(s, noise_rms=s.noise_rms * v.noise)

    def delay(self, variant: Variant | None = None) -> bool:
        """The computation delay of a run."""
        v = Variant() if variant is None else variant
        return self.bench.delay if v.delay is None else v.delay

    def told_delay(self, variant: Variant | None = None) -> bool:
        """The computation delay the controller of a run is told (built with)."""
        from piezodob.experiments.config import told_delay

        v = Variant() if variant is None else variant
        return told_delay(self.data) if v.told_delay is None else v.told_delay

    def gains(self, name: str, gains: Mapping[str, float] | None = None) -> dict[str, float]:
        """The scenario's gains of controller ``name`` with ``gains`` over them."""
        out = gains_for(self.data, name)
        out.update(check_gains(name, gains or {}, f"gains of {name}"))
        return out

    def controller(self, name: str, gains: Mapping[str, float] | None = None,
                   variant: Variant | None = None) -> Controller:
        """Controller ``name`` with :meth:`gains`, built for the nominal bench: told the
        scenario's ``[bench] told_delay`` (default its ``delay``) unless ``variant``
        says otherwise (:meth:`told_delay`), whatever delay the variant applies (so a
        variant with ``delay=True`` tests an unannounced delay)."""
        from piezodob.experiments.registry import build_controller

        return build_controller(name, self.model, Ts=self.bench.Ts,
                                delay=int(self.told_delay(variant)),
                                observer_on=self.data.get("observer", {}).get("on", 0.0),
                                gains=self.gains(name, gains))

    def metric_windows(self) -> list[tuple[float, float]]:
        """The whole run, then the scenario's windows, each after its start skip [s]."""
        return [(WINDOW_SKIP, math.inf),
                *((a + WINDOW_SKIP, b) for a, b in self.windows.values())]

    def run(self, name: str, gains: Mapping[str, float] | None = None,
            variant: Variant | None = None, seed: int | None = None,
            **kwargs: Any) -> SimulationResult:
        """One run with its full trace (``kwargs`` go to :func:`~piezodob.sim.simulate`,
        e.g. ``record=``)."""
        b = self.bench
        return simulate(self.plant(variant), self.controller(name, gains, variant),
                        self.reference,
                        self.duration, sensor=self.sensor(variant), dac=b.dac, Ts=b.Ts,
                        n_sub=b.n_sub, delay=self.delay(variant),
                        seed=b.seed if seed is None else seed, force=self.force,
                        faults=self.faults, **kwargs)


def _is_per_run(value: Any) -> bool:
    """A sequence of per-run values (a list, tuple or 1-D array; not a str or mapping)."""
    if isinstance(value, np.ndarray):
        return value.ndim == 1
    return isinstance(value, Sequence) and not isinstance(value, str | Mapping)


def _broadcast(name: str, value: Any, K: int) -> list[Any]:
    if _is_per_run(value):
        if len(value) != K:
            raise ParameterError(f"{name} has {len(value)} entries; there are {K} runs")
        return list(value)
    return [value] * K


def evaluate(setup: TrackingSetup, controller: str,
             gains: Sequence[Mapping[str, float]] | Mapping[str, float] | None = None,
             variants: Sequence[Variant] | Variant | None = None,
             seeds: Sequence[int] | int | None = None,
             threads: int | None = None) -> Evaluation:
    """Run ``K`` closed loops of ``controller`` on ``setup`` in one batch.

    Parameters
    ----------
    setup : TrackingSetup
    controller : str
        A registry name.
    gains : mapping or sequence of mappings, optional
        Per run (or one for all); over the scenario's gains.
    variants : Variant or sequence of Variant, optional
        Per run (or one for all); default the nominal bench.
    seeds : int or sequence of int, optional
        Noise seed per run (or one for all); default the scenario's ``[bench] seed``.
    threads : int, optional
        Threads of the batch (default one per core).

    Returns
    -------
    Evaluation
        ``K`` is the longest of the per-run arguments (1 if none is a sequence).

    Raises
    ------
    ParameterError
        Mismatched lengths, unknown gains, or what the controllers reject.
    """
    lengths = [len(cast(Sized, x)) for x in (gains, variants, seeds) if _is_per_run(x)]
    K = max(lengths, default=1)
    if K == 0:
        raise ParameterError("evaluate needs at least one run")
    g_list = [gains] * K if isinstance(gains, Mapping) else _broadcast("gains", gains, K)
    for i, g in enumerate(g_list):
        if g is not None and not isinstance(g, Mapping):
            raise PiezodobTypeError(f"gains[{i}] must be a mapping of gain names to values "
                                    f"or None, got {type(g).__name__}")
    v_list = [Variant() if v is None else v for v in _broadcast("variants", variants, K)]
    for i, v in enumerate(v_list):
        if not isinstance(v, Variant):
            raise PiezodobTypeError(f"variants[{i}] must be a Variant, got {type(v).__name__}")
    s_list = [setup.bench.seed if s is None else int(s) if isinstance(s, np.integer) else s
              for s in _broadcast("seeds", seeds, K)]
    built: dict[tuple[bool, tuple[tuple[str, float], ...]], Controller] = {}
    ctrls = []
    for g, v in zip(g_list, v_list, strict=True):  # one build per distinct set of gains
        told = setup.told_delay(v)                   # and told delay (robust runs repeat)
        key = (told, tuple(sorted((g or {}).items())))
        if key not in built:
            built[key] = setup.controller(controller, g, Variant(told_delay=told))
        ctrls.append(built[key])
    b = setup.bench
    res = simulate_batch([setup.plant(v) for v in v_list], ctrls, setup.reference,
                         setup.duration, seeds=s_list, Ts=b.Ts, n_sub=b.n_sub,
                         sensors=[setup.sensor(v) for v in v_list], dac=b.dac,
                         force=setup.force, delays=[setup.delay(v) for v in v_list],
                         faults=setup.faults, metric_windows=setup.metric_windows(),
                         threads=threads)
    windows = {name: res.rms_error[:, i + 1] for i, name in enumerate(setup.windows)}
    return Evaluation(res.rms_error[:, 0], res.max_error[:, 0], res.rms_voltage_rate[:, 0],
                      res.saturated_ticks[:, 0], res.diverged, windows, res)
