r"""Gain tuning: differential evolution over batches of closed-loop runs.

:func:`tune` searches the gains of one controller on a *workload*
(:class:`Workload`: one or more tracking scenarios, :class:`~piezodob.experiments.
evaluate.TrackingSetup`, each with a weight) for the smallest *cost*; every population
of candidates is simulated as one batch per scenario
(:func:`~piezodob.studies.evaluate.evaluate`, in-kernel metrics, no traces).

Workload cost
    .. math:: J = \frac{\sum_i w_i J_i}{\sum_i w_i}

    with ``J_i`` the cost of scenario ``i`` (below; in robust mode its P95 over the
    variants).  :data:`DEFAULT_WORKLOAD` (``piezodob tune`` without a scenario) is
    tracking and disturbance rejection: ``sine`` shortened to 10 s, the whole
    ``staircase`` and ``force-dob-on`` in its quick form (the 3 N force over the middle
    third), weighted so that the default gains' costs count about equally.

Search space
    The gains to tune (``params``, default every gain the controller declares in
    :func:`~piezodob.experiments.gains.gain_specs`) each map to ``u`` in ``[0, 1]``:
    ``g = lo (hi / lo)^u`` for a gain declared logarithmic, ``g = lo + u (hi - lo)``
    otherwise.  The optimiser works on ``u`` only, so every candidate respects the
    bounds.  Gains not tuned keep the scenario's values (or the defaults).

Cost of one run [m] (:class:`CostModel`)
    .. math::

        J = e + \underbrace{e_\mathrm{pen}\left[\max\!\left(0, \frac{r}{r_\mathrm{max}}
            - 1\right)^2 + w_\mathrm{sat}\,\frac{n_\mathrm{sat}}{N}\right]}_{\text{penalty}},
        \qquad J = J_\mathrm{div} \text{ if the run diverged,}

    with ``e`` the RMS tracking error over the scenario's windows (each skips
    0.5 s after its start; the windows are pooled, weighted by their length), or over
    the whole run after the first 0.5 s when the scenario has none; ``r`` the RMS
    voltage rate ``(v_k - v_{k-1}) / Ts`` [V/s] and ``r_max`` its budget, given by the
    user (``rate_max``, ``--rate-budget``): by default there is none and the rate term
    is 0.  (The old default, twice the rate of the feedforward alone, 180 V/s on
    ``sine``, sat below what the closed loops need on steps and scans, so the penalty
    outweighed the error: ``benchmarks/bench_tune_rates.py``.)  A chattering loop pays
    quadratically beyond a given budget;
    ``n_sat / N`` the fraction of ticks the amplifier clipped.  ``e_pen`` =
    :data:`PENALTY_SCALE` (1 µm), ``w_sat`` = :data:`SATURATION_WEIGHT`,
    ``J_div`` = :data:`DIVERGED_COST` (1 mm: large, finite, so the optimiser can
    still rank the population).  Gains the controller rejects (e.g. an observer too
    fast for ``Ts``) cost ``J_div`` too, without a run.  :meth:`CostModel.parts` gives
    the tracking error and the penalty apart; the outputs show both.

Cliff check (:func:`cliff_check`)
    Every result, before it is written, is run on :func:`check_variants`: the
    unannounced one-sample delay (the bench delays, the controller is not told), the
    8 corners of ±20 % in ``m, c, k``, and those corners with the unannounced delay.
    The check gives their RMS errors and P95, the linearised loop margins
    (:func:`piezodob.control.margins.loop_margins`: phase, gain and delay margin, on
    the nominal linear plant with the delay the controller is told) and warnings:
    P95 above :data:`CLIFF_RATIO` times the nominal error, a divergence, a delay margin
    below one sample, a gain within :data:`BOUND_MARGIN` of a bound of its search
    range (in the search coordinate: log for a log-scaled gain), a penalty larger than
    the tracking error, an "improvement" of the cost that the tracking error does not
    share.

Robust mode (off by default: it multiplies the time by the number of variants, and
the cliff check makes the cliff visible without it)
    With ``robust`` (a list of :class:`~piezodob.studies.evaluate.Variant`, or
    the name of a built-in set, :func:`default_variants`) every candidate is run on each variant
    and its cost is the 95th percentile (linear interpolation) of the variants' costs.

Optimiser (:func:`optimise`)
    :func:`scipy.optimize.differential_evolution` with ``vectorized=True`` and
    ``updating="deferred"`` (one batch per generation), Latin-hypercube start with the
    defaults (clipped into the bounds) as one member, ``popsize`` =
    :data:`POPSIZE` x the number of gains, ``maxiter = budget // population - 1``,
    ``tol = 0`` (the budget is spent), no polish, seeded: the same seed gives the same
    result, bit for bit, for any number of threads.

Outputs (:func:`write_outputs`): the tuned gains as a scenario TOML fragment
(``[gains.<controller>]``), ``tune.json``, a before/after table, the convergence and
sensitivity figures and ``report.html``.
"""

from __future__ import annotations

import json
import math
import time
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from piezodob._validation import describe as _show
from piezodob.errors import ParameterError, PiezodobError
from piezodob.experiments.config import WINDOW_SKIP, ScenarioError, read_toml
from piezodob.experiments.gains import GainSpec, check_gain_table, gain_specs
from piezodob.experiments.registry import default_gains
from piezodob.studies.evaluate import (
    VARIANT_RANGE,
    Evaluation,
    TrackingSetup,
    Variant,
    evaluate,
)

__all__ = [
    "BOUND_MARGIN",
    "CLIFF_RATIO",
    "DEFAULT_WORKLOAD",
    "DIVERGED_COST",
    "MAX_SCENARIOS",
    "MAX_SEED",
    "MAX_VARIANTS",
    "PENALTY_SCALE",
    "POPSIZE",
    "RATE_FACTOR",
    "ROBUST_SAMPLES",
    "ROBUST_SETS",
    "SATURATION_WEIGHT",
    "SENSITIVITY_FACTORS",
    "CostModel",
    "OptimiseResult",
    "ParamSpace",
    "TuneResult",
    "Workload",
    "WorkloadEntry",
    "WorkloadSpec",
    "build_workload",
    "check_variants",
    "cliff_check",
    "default_variants",
    "gains_toml",
    "load_variants",
    "load_workload",
    "metrics_of",
    "optimise",
    "parse_workload",
    "penalty_warnings",
    "population_size",
    "read_gains_file",
    "resolve_params",
    "shipped_gains",
    "tune",
    "variants_from_spread",
    "workload_cost",
    "workload_from_names",
]

#: the old default voltage-rate budget, as a multiple of the rate the feedforward alone
#: needs (:meth:`CostModel.for_setup` with ``rate_max="feedforward"``); no longer the
#: default: closed loops need more (module docstring)
RATE_FACTOR = 2.0
#: the cliff check warns when the P95 over :func:`check_variants` exceeds this multiple
#: of the nominal RMS error
CLIFF_RATIO = 2.0
#: the check warns when a gain lies within this fraction of its search range of a bound
BOUND_MARGIN = 0.02
#: scale of the penalties [m]
PENALTY_SCALE = 1e-6
#: weight of the excess of the P95 over ``ratio_limit`` times the nominal cost
RATIO_WEIGHT = 10.0
#: weight of the saturated fraction of ticks (x PENALTY_SCALE)
SATURATION_WEIGHT = 10.0
#: cost of a diverged run or of gains the controller rejects [m]
DIVERGED_COST = 1e-3
#: differential-evolution population per tuned gain
POPSIZE = 10
#: multipliers of the one-at-a-time sensitivity sweep around the optimum
SENSITIVITY_FACTORS = (0.5, 0.71, 0.84, 1.0, 1.19, 1.41, 2.0)
#: the shipped tuned gains (package data), made by ``python benchmarks/tune_shipped.py``
SHIPPED_FILE = "tuned.toml"

Progress = Callable[[str], None]


# =========================================================================================
# search space
# =========================================================================================
@dataclass(frozen=True)
class ParamSpace:
    """The tuned gains and their map to the unit cube.

    Parameters
    ----------
    specs : tuple of GainSpec
        One per tuned gain (bounds, log-scaling), in search order.
    """

    specs: tuple[GainSpec, ...]

    @property
    def names(self) -> tuple[str, ...]:
        """The tuned gains' names."""
        return tuple(s.name for s in self.specs)

    def to_gains(self, u: np.ndarray) -> dict[str, float]:
        """Gains of one point ``u`` of ``[0, 1]^n`` (clipped into the cube)."""
        u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
        out = {}
        for s, ui in zip(self.specs, u, strict=True):
            g = s.lo * (s.hi / s.lo) ** ui if s.log else s.lo + ui * (s.hi - s.lo)
            out[s.name] = float(min(max(g, s.lo), s.hi))
        return out

    def to_unit(self, gains: Mapping[str, float]) -> np.ndarray:
        """The point of ``[0, 1]^n`` of ``gains`` (clipped into the bounds)."""
        u = []
        for s in self.specs:
            g = min(max(float(gains[s.name]), s.lo), s.hi)
            u.append(math.log(g / s.lo) / math.log(s.hi / s.lo) if s.log
                     else (g - s.lo) / (s.hi - s.lo))
        return np.clip(np.array(u, dtype=float), 0.0, 1.0)


def _parse_bound(name: str, text: object) -> tuple[float, float]:
    if isinstance(text, tuple | list) and len(text) == 2:
        lo, hi = text
    elif isinstance(text, str) and text.count(":") == 1:
        a, b = text.split(":")
        try:
            lo, hi = float(a), float(b)
        except ValueError:
            raise ParameterError(f"bounds of {name!r}: expected lo:hi numbers, got "
                                 f"{text!r}") from None
    else:
        raise ParameterError(f"bounds of {name!r}: expected lo:hi, got {text!r}")
    try:
        lo, hi = float(lo), float(hi)
    except (TypeError, ValueError):
        raise ParameterError(f"bounds of {name!r}: expected numbers, got {text!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ParameterError(f"bounds of {name!r}: expected finite numbers, got {lo}:{hi}")
    if not lo < hi:
        raise ParameterError(f"bounds of {name!r} are {'empty' if lo == hi else 'inverted'}"
                             f" ({lo:g}:{hi:g}); expected lo < hi")
    return lo, hi


def resolve_params(controller: str, params: Sequence[str] | None = None,
                   bounds: Mapping[str, object] | None = None) -> ParamSpace:
    """The search space of ``controller``: the chosen gains with their bounds.

    Parameters
    ----------
    controller : str
        A controller name with declared gains.
    params : sequence of str, optional
        Gains to tune (default: all declared ones), without repetitions.
    bounds : mapping, optional
        Bounds replacing the declared ones, ``name -> "lo:hi"`` or ``(lo, hi)``; a
        log-scaled gain needs ``lo > 0``.

    Returns
    -------
    ParamSpace

    Raises
    ------
    ParameterError
        Unknown gain names (the message lists the allowed ones), a controller without
        gains, bounds that are empty, inverted, not numbers or outside what a
        log-scaled gain allows.
    """
    specs = {s.name: s for s in gain_specs(controller)}
    if not specs:
        raise ParameterError(f"controller {controller!r} has no tunable gains")
    names = list(specs) if params is None else [str(p).strip() for p in params]
    if not names or any(not n for n in names):
        raise ParameterError(f"empty parameter name in {params!r}; allowed for {controller}: "
                             f"{', '.join(specs)}")
    unknown = [n for n in names if n not in specs]
    if unknown:
        raise ParameterError(f"unknown parameter{'s' if len(unknown) > 1 else ''} "
                             f"{', '.join(map(repr, unknown))} of {controller}; allowed: "
                             f"{', '.join(specs)}")
    if len(set(names)) != len(names):
        raise ParameterError(f"parameters repeated in {', '.join(names)}")
    chosen = {n: specs[n] for n in names}
    for n, text in (bounds or {}).items():
        if n not in specs:
            raise ParameterError(f"--bounds: unknown parameter {n!r} of {controller}; "
                                 f"allowed: {', '.join(specs)}")
        if n not in chosen:
            raise ParameterError(f"--bounds: {n!r} is not among the tuned parameters "
                                 f"({', '.join(names)})")
        lo, hi = _parse_bound(n, text)
        s = specs[n]
        if s.log and lo <= 0:
            raise ParameterError(f"bounds of {n!r}: {n} is searched on a log scale, so lo "
                                 f"must be > 0, got {lo:g}")
        chosen[n] = GainSpec(s.name, lo, hi, s.log, s.unit, s.doc)
    return ParamSpace(tuple(chosen.values()))


# =========================================================================================
# cost
# =========================================================================================
@dataclass(frozen=True)
class CostModel:
    """The cost of a run [m] (see the module docstring).

    Parameters
    ----------
    rate_max : float or None
        Voltage-rate budget ``r_max`` [V/s], > 0; ``None``: no rate penalty.
    n_ticks : int
        Ticks of a run (for the saturated fraction).
    weights : tuple of float
        Weight of each of the setup's windows in the pooled error (their lengths after
        the skip); empty: the whole run.
    penalty_scale, saturation_weight, diverged_cost : float
        See :data:`PENALTY_SCALE`, :data:`SATURATION_WEIGHT`, :data:`DIVERGED_COST`.
    """

    rate_max: float | None
    n_ticks: int
    weights: tuple[float, ...] = ()
    penalty_scale: float = PENALTY_SCALE
    saturation_weight: float = SATURATION_WEIGHT
    diverged_cost: float = DIVERGED_COST

    def __post_init__(self) -> None:
        r = self.rate_max
        if r is not None and (isinstance(r, bool) or not isinstance(r, int | float)
                              or not (math.isfinite(r) and r > 0)):
            raise ParameterError(f"rate_max must be a number > 0 [V/s] or None (no rate "
                                 f"penalty), got {_show(r)}")
        if r is not None:
            object.__setattr__(self, "rate_max", float(r))

    @classmethod
    def for_setup(cls, setup: TrackingSetup, *, rate_max: float | str | None = None,
                  threads: int | None = None, whole_run: bool = False) -> CostModel:
        """The cost model of a setup; ``rate_max`` [V/s] default ``None`` (no rate
        penalty); ``"feedforward"``: the old default, :data:`RATE_FACTOR` times the
        feedforward's RMS voltage rate on the nominal bench (one run).  ``whole_run``:
        the tracking error over the whole run after its first 0.5 s, transients at
        the windows' starts included, instead of the scenario's windows."""
        if rate_max == "feedforward":
            ff = evaluate(setup, "ff", threads=threads)
            rate_max = RATE_FACTOR * float(ff.rms_voltage_rate[0])
        elif isinstance(rate_max, str):
            raise ParameterError(f"rate_max must be a number > 0 [V/s], None or "
                                 f"'feedforward', got {rate_max!r}")
        weights = () if whole_run else tuple(max(0.0, min(b, setup.duration) - a - WINDOW_SKIP)
                                             for a, b in setup.windows.values())
        if weights and sum(weights) <= 0:
            weights = ()
        return cls(rate_max, round(setup.duration / setup.bench.Ts), weights)

    def error(self, ev: Evaluation) -> np.ndarray:
        """Pooled RMS error over the windows (or the whole run) per run [m]."""
        if not self.weights:
            return np.asarray(ev.rms_error, dtype=float)
        w = np.array(self.weights)
        cols = [np.asarray(v, dtype=float) for v in ev.windows.values()]
        e2 = sum(wi * np.nan_to_num(c, nan=0.0) ** 2 for wi, c in zip(w, cols, strict=True))
        return np.sqrt(e2 / w.sum())

    def parts(self, ev: Evaluation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Tracking error, voltage-rate penalty and saturation penalty of each run [m]
        (their sum is the cost of a run that did not diverge)."""
        e = self.error(ev)
        sat = np.asarray(ev.saturated_ticks, dtype=float) / max(self.n_ticks, 1)
        if self.rate_max is None:
            rate = np.zeros_like(e)
        else:
            r = np.asarray(ev.rms_voltage_rate, dtype=float)
            rate = self.penalty_scale * np.maximum(0.0, r / self.rate_max - 1.0) ** 2
        return e, rate, self.penalty_scale * self.saturation_weight * sat

    def __call__(self, ev: Evaluation) -> np.ndarray:
        """Cost of each run of an evaluation [m]."""
        e, rate, sat = self.parts(ev)
        J = e + rate + sat
        bad = np.asarray(ev.diverged, dtype=bool) | ~np.isfinite(J)
        return np.where(bad, self.diverged_cost, np.minimum(J, self.diverged_cost))


# =========================================================================================
# robust variants
# =========================================================================================
#: names of the built-in robustness sets (:func:`default_variants`)
ROBUST_SETS = ("default", "delay-mck")


def default_variants(name: str = "default") -> tuple[Variant, ...]:
    """A built-in robustness set (``--robust default`` / ``--robust delay-mck``).

    Both are deterministic, 10 variants: the nominal bench without and with the
    one-sample computation delay, then the 8 corners of ±20 % in ``m``, ``c``, ``k``,
    each with the delay.  In ``"default"`` the corners also have the true hysteresis
    scaled alternately by 0.95 / 1.05 and the sensor noise alternately by 0.5 / 2 (the
    ranges of the Monte Carlo default spread); ``"delay-mck"`` varies only the delay
    and ``m, c, k`` (the set the shipped tuned gains are made robust to).

    Raises
    ------
    ParameterError
        Unknown ``name``.
    """
    if name not in ROBUST_SETS:
        raise ParameterError(f"unknown robustness set {name!r}; built-in: "
                             f"{', '.join(ROBUST_SETS)} (or give a file of [[variant]] tables)")
    full = name == "default"
    out = [Variant(delay=False), Variant(delay=True)]
    i = 0
    for m in (0.8, 1.2):
        for c in (0.8, 1.2):
            for k in (0.8, 1.2):
                out.append(Variant(m=m, c=c, k=k,
                                   hysteresis=(0.95, 1.05)[i % 2] if full else 1.0,
                                   noise=(0.5, 2.0)[(i // 2) % 2] if full else 1.0,
                                   delay=True))
                i += 1
    return tuple(out)


_VARIANT_KEYS = {**{k: f"number in [{lo:g}, {hi:g}]" for k, (lo, hi) in VARIANT_RANGE.items()},
                 "delay": "boolean", "told_delay": "boolean"}
#: most variants a robust set may hold (every candidate runs on each of them)
MAX_VARIANTS = 256
#: largest optimiser seed: scipy's differential evolution seeds numpy's legacy
#: ``RandomState``, whose seeds are 32-bit
MAX_SEED = 2**32 - 1


#: variants drawn from a Monte Carlo spread file given to ``--robust``
ROBUST_SAMPLES = 16


def variants_from_spread(spread: Any, n: int = ROBUST_SAMPLES,
                         seed: int = 0) -> tuple[Variant, ...]:
    """``n`` variants drawn from a Monte Carlo spread.

    ``spread`` is anything with ``samples(seed, indices)`` returning objects with a
    ``variant`` attribute (:class:`piezodob.studies.spread.Spread`); the samples'
    noise seeds are not used: a tuning keeps the scenario's noise (common random
    numbers, so candidates are compared on the same realisations).
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ParameterError(f"n must be an integer >= 1, got {n!r}")
    out = tuple(s.variant for s in spread.samples(seed, range(n)))
    if not all(isinstance(v, Variant) for v in out):
        raise ParameterError("the spread's samples must carry Variant objects")
    return out


def _table_rows(data: Mapping[str, Any], key: str, source: object, most: int, noun: str,
                why: str = "") -> list[dict[str, Any]]:
    """The ``[[key]]`` tables of a TOML file: at least one, at most ``most``."""
    rows = data.get(key)
    if not isinstance(rows, list) or not rows or not all(isinstance(r, dict) for r in rows):
        raise ScenarioError(f"{source}: expected at least one [[{key}]] table")
    if len(rows) > most:
        raise ScenarioError(f"{source}: key '{key}': {len(rows)} {noun}; at most {most}{why}")
    return rows


def load_variants(path: str | Path, *, seed: int = 0,
                  n: int = ROBUST_SAMPLES) -> tuple[Variant, ...]:
    """Variants from a TOML file.

    Either ``[[variant]]`` tables with keys ``m, c, k, hysteresis, creep, noise``
    (multipliers of the scenario's values), ``delay`` (the delay the bench applies,
    boolean; absent: the scenario's) and ``told_delay`` (the delay the controller is
    told; absent: the scenario's ``told_delay``), or a Monte Carlo spread file
    (:mod:`piezodob.studies.spread`, when that module is installed), from which
    ``n`` variants are drawn with ``seed`` (:func:`variants_from_spread`).

    Raises
    ------
    ScenarioError
        Unreadable file, neither form, unknown keys or bad values (one line, naming
        the file and key).
    """
    data = read_toml(path, ScenarioError)
    if "variant" not in data:
        from piezodob.studies.spread import parse_spread

        return variants_from_spread(parse_spread(data, str(path)), n, seed)
    extra = set(data) - {"variant"}
    if extra:
        raise ScenarioError(f"{path}: unknown key {sorted(extra)[0]!r}; expected [[variant]] "
                            "tables")
    rows = _table_rows(data, "variant", path, MAX_VARIANTS, "[[variant]] tables",
                       " (every candidate runs on each)")
    out = []
    for i, row in enumerate(rows):
        kw: dict[str, Any] = {}
        for key, value in row.items():
            where = f"{path}: key 'variant[{i}].{key}'"
            if key not in _VARIANT_KEYS:
                raise ScenarioError(f"{where}: unknown; allowed: {', '.join(_VARIANT_KEYS)}")
            rule = _VARIANT_KEYS[key]
            if rule == "boolean":
                if not isinstance(value, bool):
                    raise ScenarioError(f"{where}: expected a boolean, got {value!r}")
            else:
                lo, hi = VARIANT_RANGE[key]
                ok = (isinstance(value, int | float) and not isinstance(value, bool)
                      and lo <= value <= hi)
                if not ok:
                    raise ScenarioError(f"{where}: expected a {rule}, got {value!r}")
                value = float(value)
            kw[key] = value
        out.append(Variant(**kw))
    return tuple(out)


# =========================================================================================
# workloads
# =========================================================================================
#: most scenarios a workload may hold
MAX_SCENARIOS = 32
#: what a workload entry's tracking error is taken over
ERROR_KINDS = ("windows", "run")
_ENTRY_KEYS = {"name": "non-empty string (a built-in scenario or a .toml path)",
               "weight": "number > 0", "set": "list of 'key=value' strings",
               "quick": "boolean", "error": "'windows' or 'run'"}


@dataclass(frozen=True)
class WorkloadEntry:
    """One scenario of a :class:`WorkloadSpec`.

    Parameters
    ----------
    scenario : str
        A built-in scenario name or a scenario file path.
    weight : float, default 1
        Weight ``w_i`` > 0 of its cost.
    overrides : tuple of str
        ``key=value`` settings applied to it (as ``--set``).
    quick : bool, default False
        Its shortened form.
    error : {"windows", "run"}, default "windows"
        The tracking error of its cost: pooled over the scenario's windows (each after
        its 0.5 s skip), or over the whole run after its first 0.5 s ("run": the
        transients at a force's switching, which the windows skip, included).

    Raises
    ------
    ParameterError
        An empty name, a weight that is not a finite number > 0, overrides that are
        not strings, a ``quick`` that is not a bool, another ``error``.
    """

    scenario: str
    weight: float = 1.0
    overrides: tuple[str, ...] = ()
    quick: bool = False
    error: str = "windows"

    def __post_init__(self) -> None:
        if not isinstance(self.scenario, str) or not self.scenario.strip():
            raise ParameterError(f"workload scenario must be a non-empty name, got "
                                 f"{_show(self.scenario)}")
        w = self.weight
        if (isinstance(w, bool) or not isinstance(w, int | float)
                or not (math.isfinite(w) and w > 0)):
            raise ParameterError(f"weight of {self.scenario!r} must be a number > 0, got "
                                 f"{_show(w)}")
        object.__setattr__(self, "weight", float(w))
        if (not isinstance(self.overrides, tuple | list)
                or not all(isinstance(o, str) for o in self.overrides)):
            raise ParameterError(f"overrides of {self.scenario!r} must be 'key=value' "
                                 f"strings, got {_show(self.overrides)}")
        object.__setattr__(self, "overrides", tuple(self.overrides))
        if not isinstance(self.quick, bool):
            raise ParameterError(f"quick of {self.scenario!r} must be a bool, got "
                                 f"{_show(self.quick)}")
        if self.error not in ERROR_KINDS:
            raise ParameterError(f"error of {self.scenario!r} must be one of "
                                 f"{', '.join(map(repr, ERROR_KINDS))}, got {_show(self.error)}")


@dataclass(frozen=True)
class WorkloadSpec:
    """A workload as written: its scenarios, before any is loaded or identified.

    Parameters
    ----------
    name : str
        A label (reports).
    entries : tuple of WorkloadEntry
        1 to :data:`MAX_SCENARIOS` scenarios.
    folder : Path, optional
        Where relative scenario paths are resolved (the workload file's folder).
    """

    name: str
    entries: tuple[WorkloadEntry, ...]
    folder: Path | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ParameterError(f"workload name must be a non-empty string, got "
                                 f"{_show(self.name)}")
        ents = tuple(self.entries)
        if not ents or not all(isinstance(e, WorkloadEntry) for e in ents):
            raise ParameterError("a workload needs at least one WorkloadEntry")
        if len(ents) > MAX_SCENARIOS:
            raise ParameterError(f"a workload holds at most {MAX_SCENARIOS} scenarios, got "
                                 f"{len(ents)}")
        object.__setattr__(self, "entries", ents)


#: the built-in workload (``piezodob tune --controller C`` without a scenario):
#: harmonic tracking (``sine`` shortened to 10 s), step-and-settle moves (the whole
#: ``staircase``) and disturbance rejection (``force-dob-on`` quick: the 3 N force from
#: 2.5 s to 5 s of 7.5 s, its error over the whole run so that the rejection of the
#: force's steps, which the windows skip, counts).  The weights make the default gains'
#: costs count about equally (their nominal errors differ: the staircase's and the
#: force run's are 10-20 times the sine's, benchmarks/bench_tune_rates.py)
DEFAULT_WORKLOAD = WorkloadSpec("default", (
    WorkloadEntry("sine", 1.0, ("duration=10",)),
    WorkloadEntry("staircase", 0.1),
    WorkloadEntry("force-dob-on", 0.1, quick=True, error="run")))


def parse_workload(data: Mapping[str, Any], source: str,
                   folder: str | Path | None = None) -> WorkloadSpec:
    """A workload from parsed TOML: optional ``name``, then ``[[scenario]]`` tables with
    ``name`` (required), ``weight`` (default 1), ``set`` (overrides), ``quick`` and
    ``error`` (``"windows"`` or ``"run"``, :class:`WorkloadEntry`).

    Raises
    ------
    ScenarioError
        Unknown keys, missing names, bad values (one line naming ``source`` and the key).
    """
    extra = set(data) - {"name", "scenario"}
    if extra:
        raise ScenarioError(f"{source}: unknown key {sorted(extra)[0]!r}; a workload has "
                            "'name' and [[scenario]] tables")
    name = data.get("name", Path(source).stem if not source.startswith("<") else "workload")
    if not isinstance(name, str) or not name:
        raise ScenarioError(f"{source}: key 'name': expected a non-empty string, got "
                            f"{_show(name)}")
    rows = _table_rows(data, "scenario", source, MAX_SCENARIOS, "tables")
    entries = []
    for i, row in enumerate(rows):
        for key in row:
            if key not in _ENTRY_KEYS:
                raise ScenarioError(f"{source}: key 'scenario[{i}].{key}': unknown; allowed: "
                                    f"{', '.join(_ENTRY_KEYS)}")
        if "name" not in row:
            raise ScenarioError(f"{source}: key 'scenario[{i}].name': missing (a built-in "
                                "scenario or a .toml path)")
        checks = {
            "name": lambda v: isinstance(v, str) and bool(v.strip()),
            "weight": lambda v: (isinstance(v, int | float) and not isinstance(v, bool)
                                 and math.isfinite(v) and v > 0),
            "set": lambda v: isinstance(v, list) and all(isinstance(x, str) for x in v),
            "quick": lambda v: isinstance(v, bool),
            "error": lambda v: v in ERROR_KINDS}
        for key, value in row.items():
            if not checks[key](value):
                raise ScenarioError(f"{source}: key 'scenario[{i}].{key}': expected a "
                                    f"{_ENTRY_KEYS[key]}, got {_show(value)}")
        kw = {"scenario": row["name"], "weight": row.get("weight", 1.0),
              "overrides": tuple(row.get("set", ())), "quick": row.get("quick", False),
              "error": row.get("error", "windows")}
        entries.append(WorkloadEntry(**kw))
    return WorkloadSpec(name, tuple(entries), None if folder is None else Path(folder))


def load_workload(path: str | Path) -> WorkloadSpec:
    """A workload file (:func:`parse_workload`); relative scenario paths are resolved
    against its folder.

    Raises
    ------
    ScenarioError
        Unreadable or invalid file (one line naming it and the key).
    """
    data = read_toml(path, ScenarioError)
    return parse_workload(data, str(path), Path(path).parent)


def workload_from_names(text: str) -> WorkloadSpec:
    """A workload of comma-separated scenario names or files, each of weight 1
    (``--on sine,staircase,force-dob-on``).

    Raises
    ------
    ScenarioError
        An empty list or an empty name.
    """
    names = [n.strip() for n in str(text).split(",")]
    if not names or any(not n for n in names):
        raise ScenarioError(f"--on {text!r}: expected comma-separated scenario names "
                            "(e.g. sine,staircase,force-dob-on)")
    if len(names) > MAX_SCENARIOS:
        raise ScenarioError(f"--on: {len(names)} scenarios; at most {MAX_SCENARIOS}")
    return WorkloadSpec(",".join(names), tuple(WorkloadEntry(n) for n in names))


@dataclass(frozen=True, eq=False)
class Workload:
    """Built scenarios and their weights: what :func:`tune` optimises.

    Parameters
    ----------
    name : str
        A label.
    setups : tuple of TrackingSetup
        The scenarios, built (one identification per distinct bench, cached).
    weights : tuple of float
        One per setup, > 0; the cost uses them normalised to sum 1.
    labels : tuple of str, optional
        Distinct names for the outputs (default the scenarios' names, a repeated one
        numbered).
    errors : tuple of str, optional
        Per setup, what its tracking error is taken over (:class:`WorkloadEntry`);
        default ``"windows"`` for all.
    """

    name: str
    setups: tuple[TrackingSetup, ...]
    weights: tuple[float, ...]
    labels: tuple[str, ...] = ()
    errors: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        setups = tuple(self.setups)
        if not setups or not all(isinstance(s, TrackingSetup) for s in setups):
            raise ParameterError("a workload needs at least one TrackingSetup")
        w = tuple(self.weights)
        if len(w) != len(setups):
            raise ParameterError(f"a workload has {len(setups)} setups and {len(w)} weights")
        for x in w:
            if (isinstance(x, bool) or not isinstance(x, int | float)
                    or not (math.isfinite(x) and x > 0)):
                raise ParameterError(f"workload weights must be numbers > 0, got {_show(x)}")
        labels = tuple(self.labels)
        if not labels:
            seen: dict[str, int] = {}
            out = []
            for s in setups:
                seen[s.name] = seen.get(s.name, 0) + 1
                out.append(s.name if seen[s.name] == 1 else f"{s.name}#{seen[s.name]}")
            labels = tuple(out)
        if len(labels) != len(setups) or len(set(labels)) != len(labels):
            raise ParameterError(f"workload labels must be distinct, one per setup, got "
                                 f"{labels!r}")
        errors = tuple(self.errors) or ("windows",) * len(setups)
        if len(errors) != len(setups) or not all(e in ERROR_KINDS for e in errors):
            raise ParameterError(f"workload errors must be one of {', '.join(ERROR_KINDS)} "
                                 f"per setup, got {errors!r}")
        object.__setattr__(self, "setups", setups)
        object.__setattr__(self, "weights", tuple(float(x) for x in w))
        object.__setattr__(self, "labels", labels)
        object.__setattr__(self, "errors", errors)

    def cost_models(self, rate_max: float | str | None = None,
                    threads: int | None = None) -> list[CostModel]:
        """One :class:`CostModel` per setup (its error over its windows or the run)."""
        return [CostModel.for_setup(s, rate_max=rate_max, threads=threads,
                                    whole_run=e == "run")
                for s, e in zip(self.setups, self.errors, strict=True)]

    @classmethod
    def single(cls, setup: TrackingSetup) -> Workload:
        """The workload of one scenario (weight 1)."""
        return cls(setup.name, (setup,), (1.0,))

    @property
    def normalised(self) -> tuple[float, ...]:
        """The weights divided by their sum."""
        total = math.fsum(self.weights)
        return tuple(w / total for w in self.weights)


def _resolve(entry: WorkloadEntry, folder: Path | None) -> str:
    from piezodob.experiments.config import builtin_names

    name = entry.scenario
    if name in builtin_names() or folder is None or Path(name).is_absolute():
        return name
    return str(folder / name)


def build_workload(spec: WorkloadSpec, *, overrides: Sequence[str] = (),
                   quick: bool = False, progress: Progress | None = None) -> Workload:
    """Load, override and build every scenario of ``spec`` (identification through the
    disk cache: one per distinct bench).

    Parameters
    ----------
    spec : WorkloadSpec
    overrides : sequence of str
        ``key=value`` settings applied to every scenario after its own.
    quick : bool
        Every scenario's shortened form (an entry's ``quick`` applies anyway).
    progress : callable, optional
        Called with a message per scenario.

    Raises
    ------
    ScenarioError
        An unknown or invalid scenario, a scenario that is not a tracking one.
    """
    from piezodob.experiments.config import apply_overrides, load_scenario

    scenarios = []
    for i, e in enumerate(spec.entries):  # every scenario read and checked before any work
        sc = load_scenario(_resolve(e, spec.folder))
        settings = [*e.overrides, *overrides]
        if settings:
            sc = apply_overrides(sc, settings)
        if sc.kind != "tracking":
            raise ScenarioError(f"workload {spec.name!r}: scenario[{i}] {e.scenario!r} is "
                                f"of kind {sc.kind!r}; tuning needs tracking scenarios")
        scenarios.append(sc)
    setups = []
    for sc, e in zip(scenarios, spec.entries, strict=True):
        if progress is not None:
            progress(f"{sc.name}: building the setup (identification, cached)")
        setups.append(TrackingSetup.from_scenario(sc, quick=quick or e.quick,
                                                  progress=progress))
    return Workload(spec.name, tuple(setups), tuple(e.weight for e in spec.entries),
                    errors=tuple(e.error for e in spec.entries))


# =========================================================================================
# optimiser core
# =========================================================================================
def population_size(n_params: int, popsize: int = POPSIZE) -> int:
    """Candidates per generation of :func:`optimise` for ``n_params`` gains (>= 5)."""
    return max(5, popsize * n_params)


@dataclass(frozen=True)
class OptimiseResult:
    """What :func:`optimise` found: the best point ``u`` of the unit cube, its
    ``cost``, the best cost after each generation (``history``, the initial population
    first) and the number of cost ``evaluations``."""

    u: np.ndarray
    cost: float
    history: tuple[float, ...]
    evaluations: int


def optimise(cost: Callable[[np.ndarray], np.ndarray], n_params: int, budget: int, *,
             seed: int = 0, x0: np.ndarray | None = None, popsize: int = POPSIZE,
             progress: Progress | None = None) -> OptimiseResult:
    """Minimise ``cost`` over ``[0, 1]^n_params`` by vectorised differential evolution.

    Parameters
    ----------
    cost : callable
        ``cost(U)`` with ``U`` of shape ``(S, n_params)`` returns ``S`` finite costs
        (one generation, evaluated in one call).
    n_params : int
        Dimension, >= 1.
    budget : int
        Cost evaluations allowed, at least one population
        (:func:`population_size`); ``budget // population`` generations are run.
    seed : int, default 0
        Seed of the optimiser.
    x0 : ndarray, optional
        A point of the cube placed in the initial population (e.g. the defaults).
    popsize : int, default POPSIZE
        Population per dimension.
    progress : callable, optional
        Called with a message after each generation.

    Returns
    -------
    OptimiseResult

    Raises
    ------
    ParameterError
        ``budget`` smaller than one population, ``n_params < 1``.
    """
    from scipy.optimize import differential_evolution

    if isinstance(n_params, bool) or not isinstance(n_params, int) or n_params < 1:
        raise ParameterError(f"n_params must be an integer >= 1, got {n_params!r}")
    pop = population_size(n_params, popsize)
    if isinstance(budget, bool) or not isinstance(budget, int | np.integer):
        raise ParameterError(f"budget must be an integer, got {budget!r}")
    if budget < pop:
        raise ParameterError(f"budget {budget} is smaller than one population of {pop} "
                             f"candidates ({n_params} parameter{'s' * (n_params > 1)}); "
                             f"give at least {pop}")
    generations = int(budget) // pop
    history: list[float] = []
    count = [0]
    best = [math.inf]

    def batch(x: np.ndarray) -> np.ndarray:
        U = np.atleast_2d(np.asarray(x, dtype=float).T)  # scipy gives (n, S)
        f = np.asarray(cost(U), dtype=float).reshape(-1)
        if f.shape != (U.shape[0],):
            raise ParameterError(f"cost returned {f.shape} values for {U.shape[0]} points")
        count[0] += U.shape[0]
        best[0] = min(best[0], float(np.min(f)))
        history.append(best[0])
        if progress is not None:
            progress(f"generation {len(history)}/{generations}: best cost "
                     f"{best[0] * 1e6:.4g} µm")
        return f

    res = differential_evolution(
        batch, [(0.0, 1.0)] * n_params, popsize=popsize, maxiter=generations - 1, tol=0.0,
        atol=0.0, seed=seed, polish=False, init="latinhypercube", vectorized=True,
        updating="deferred",
        x0=None if x0 is None else np.clip(np.asarray(x0, dtype=float), 0.0, 1.0))
    return OptimiseResult(np.asarray(res.x, dtype=float), float(res.fun), tuple(history), count[0])


# =========================================================================================
# tune
# =========================================================================================
@dataclass(frozen=True)
class TuneResult:
    """What :func:`tune` found.

    Attributes
    ----------
    scenario, controller : str
        What was tuned.
    params : tuple of str
        The tuned gains.
    bounds : dict
        ``name -> (lo, hi)`` searched.
    gains : dict
        The best gains found (the tuned ones).
    cost : float
        Their cost [m] (P95 over the variants in robust mode).
    metrics : dict
        Their metrics (:meth:`metrics_of` layout): nominal bench, and the variants.
    default_gains : dict
        The gains the controller uses when not told (the "before").
    default_cost : float
        Their cost [m].
    default_metrics : dict
        Their metrics.
    history : tuple of float
        Best cost [m] after each generation (the initial population first).
    sensitivity : dict
        ``name -> {"values": [...], "costs": [...]}``: the cost with one gain moved by
        :data:`SENSITIVITY_FACTORS` (clipped into its bounds), the others at the optimum.
    evaluations : int
        Candidates evaluated by the optimiser (each on every variant).
    variants : tuple of Variant
        The robustness set (empty: nominal only).
    settings : dict
        ``budget``, ``seed``, ``population``, ``rate_max``, ``quick``, ``duration``,
        wall ``time_s``.
    scenarios : dict
        Per scenario of the workload (its label): ``weight`` (normalised), ``cost`` and
        ``default_cost`` [m], ``metrics`` and ``default_metrics`` (:func:`metrics_of`).
        ``cost``/``metrics`` above are the workload's cost and the *first* scenario's
        metrics.
    check, default_check : dict
        The cliff check of the tuned and the default gains (:func:`cliff_check`).
    warnings : tuple of str
        What the check and the cost comparison flag (:func:`cliff_check`,
        :func:`penalty_warnings`); empty: nothing.
    """

    scenario: str
    controller: str
    params: tuple[str, ...]
    bounds: dict[str, tuple[float, float]]
    gains: dict[str, float]
    cost: float
    metrics: dict[str, Any]
    default_gains: dict[str, float]
    default_cost: float
    default_metrics: dict[str, Any]
    history: tuple[float, ...]
    sensitivity: dict[str, dict[str, list[float]]]
    evaluations: int
    variants: tuple[Variant, ...] = ()
    settings: dict[str, Any] = field(default_factory=dict)
    scenarios: dict[str, dict[str, Any]] = field(default_factory=dict)
    check: dict[str, Any] = field(default_factory=dict)
    default_check: dict[str, Any] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (µm for errors)."""
        return {
            "scenario": self.scenario, "controller": self.controller,
            "params": list(self.params),
            "bounds": {k: list(v) for k, v in self.bounds.items()},
            "gains": self.gains, "cost_um": self.cost * 1e6, "metrics": self.metrics,
            "default_gains": self.default_gains, "default_cost_um": self.default_cost * 1e6,
            "default_metrics": self.default_metrics,
            "history_um": [h * 1e6 for h in self.history],
            "sensitivity": {k: {"values": v["values"],
                                "costs_um": [c * 1e6 for c in v["costs"]]}
                            for k, v in self.sensitivity.items()},
            "evaluations": self.evaluations,
            "variants": [_variant_dict(v) for v in self.variants],
            "settings": self.settings,
            "scenarios": {k: {"weight": v["weight"], "cost_um": v["cost"] * 1e6,
                              "default_cost_um": v["default_cost"] * 1e6,
                              "metrics": v["metrics"],
                              "default_metrics": v["default_metrics"]}
                          for k, v in self.scenarios.items()},
            "check": self.check, "default_check": self.default_check,
            "warnings": list(self.warnings),
        }


def _variant_dict(v: Variant) -> dict[str, Any]:
    return {k: getattr(v, k) for k in ("m", "c", "k", "hysteresis", "creep", "noise",
                                        "delay", "told_delay")}


def _grid(gains: Sequence[Mapping[str, float]],
          variants: Sequence[Variant]) -> tuple[list[Mapping[str, float]], list[Variant]]:
    """Every candidate on every variant, candidate-major."""
    return ([g for g in gains for _ in variants], [v for _ in gains for v in variants])


def _costs(setup: TrackingSetup, controller: str, candidates: Sequence[Mapping[str, float]],
           variants: Sequence[Variant], model: CostModel,
           threads: int | None, ratio_limit: float | None = None,
           ) -> tuple[np.ndarray, Evaluation | None, np.ndarray]:
    """Cost per candidate (P95 over variants, plus the ratio penalty when
    ``ratio_limit`` is given), the evaluation and the feasible mask."""
    V = len(variants)
    out = np.full(len(candidates), model.diverged_cost)
    ok = np.ones(len(candidates), dtype=bool)
    try:  # the common case: every candidate is acceptable, built once
        ev = evaluate(setup, controller, *_grid(candidates, variants), threads=threads)
        feas = list(candidates)
    except PiezodobError:  # some gains the controller rejects: find them
        for i, g in enumerate(candidates):
            try:
                setup.controller(controller, g)
            except PiezodobError:
                ok[i] = False
        if not ok.any():
            return out, None, ok
        feas = [g for g, k in zip(candidates, ok, strict=True) if k]
        ev = evaluate(setup, controller, *_grid(feas, variants), threads=threads)
    J = model(ev).reshape(len(feas), V)
    if V > 1:
        p95 = np.percentile(J, 95, axis=1)
        if ratio_limit is not None:  # the first variant is the nominal reference
            p95 = p95 + RATIO_WEIGHT * np.maximum(0.0, p95 - ratio_limit * J[:, 0])
        out[ok] = np.minimum(p95, model.diverged_cost)
    else:
        out[ok] = J[:, 0]
    return out, ev, ok


def metrics_of(setup: TrackingSetup, controller: str, gains: Mapping[str, float],
               variants: Sequence[Variant], model: CostModel,
               threads: int | None = None) -> tuple[float, dict[str, Any]]:
    """Cost [m] and metrics of one set of gains: the nominal bench and the variants.

    Returns
    -------
    cost : float
        As the optimiser sees it (P95 over ``variants`` if given, else nominal).
    metrics : dict
        ``nominal``: ``rms_error_um``, ``max_error_um``, ``cost_um``, ``tracking_um``
        (the error part of the cost: over the windows), ``penalty_um`` (the rest:
        voltage rate and saturation), ``rate_penalty_um``, ``saturation_penalty_um``,
        ``windows`` (``name -> rms_error_um``), ``rms_voltage_rate_v_s``,
        ``saturated_ticks``, ``diverged``; with variants also ``variants``: per-variant
        ``rms_error_um``, ``cost_um``, ``diverged`` lists, ``p95_rms_error_um``,
        ``max_rms_error_um``, ``p95_cost_um``, ``p95_tracking_um`` (the P95 of the
        tracking error), ``p95_penalty_um`` (``p95_cost_um - p95_tracking_um``: the part
        of the optimised cost the tracking error does not explain), ``n_diverged``,
        ``p95_over_nominal``.
    """
    try:
        setup.controller(controller, gains)
    except PiezodobError as exc:
        return model.diverged_cost, {"nominal": {"rejected": str(exc)}}
    vl = [Variant(), *variants]
    ev = evaluate(setup, controller, [dict(gains)] * len(vl), vl, threads=threads)
    J = model(ev)
    e, rate, sat = model.parts(ev)

    def f(a: Any, i: int) -> float | None:
        x = float(np.asarray(a)[i])
        return x if math.isfinite(x) else None

    um = 1e6

    def f_um(a: Any, i: int) -> float | None:
        x = f(a, i)
        return None if x is None else x * um

    nominal: dict[str, Any] = {
        "rms_error_um": f_um(ev.rms_error, 0),
        "max_error_um": f_um(ev.max_error, 0),
        "window_error_um": f_um(e, 0),
        "cost_um": float(J[0]) * um,
        "tracking_um": f_um(e, 0),
        "penalty_um": f_um(rate + sat, 0),
        "rate_penalty_um": f_um(rate, 0),
        "saturation_penalty_um": f_um(sat, 0),
        "windows": {n: (f(w, 0) or math.nan) * um for n, w in ev.windows.items()},
        "rms_voltage_rate_v_s": f(ev.rms_voltage_rate, 0),
        "saturated_ticks": int(np.asarray(ev.saturated_ticks)[0]),
        "diverged": bool(np.asarray(ev.diverged)[0]),
    }
    out: dict[str, Any] = {"nominal": nominal}
    cost = float(J[0])
    if variants:
        rms = np.where(np.asarray(ev.diverged, dtype=bool)[1:], np.inf,
                       np.nan_to_num(np.asarray(ev.rms_error, dtype=float)[1:], nan=np.inf))
        cost = float(np.percentile(J[1:], 95))
        p95 = float(np.percentile(rms, 95)) * um
        e_v = np.where(np.asarray(ev.diverged, dtype=bool)[1:], np.inf,
                       np.nan_to_num(np.asarray(e, dtype=float)[1:], nan=np.inf))
        p95_e = float(np.percentile(e_v, 95)) * um
        out["variants"] = {
            "rms_error_um": [float(x) * um if math.isfinite(x) else None for x in rms],
            "cost_um": [float(x) * um for x in J[1:]],
            "diverged": [bool(x) for x in np.asarray(ev.diverged)[1:]],
            "p95_rms_error_um": p95 if math.isfinite(p95) else None,
            "max_rms_error_um": float(np.max(rms)) * um if np.all(np.isfinite(rms)) else None,
            "p95_cost_um": cost * um,
            "p95_tracking_um": p95_e if math.isfinite(p95_e) else None,
            "p95_penalty_um": (max(0.0, cost * um - p95_e) if math.isfinite(p95_e)
                               else None),
            "n_diverged": int(np.sum(np.asarray(ev.diverged)[1:])),
            "p95_over_nominal": (p95 / nominal["rms_error_um"]
                                 if math.isfinite(p95) and nominal["rms_error_um"] else None),
        }
    return cost, out


def workload_cost(workload: Workload, controller: str,
                  candidates: Sequence[Mapping[str, float]], variants: Sequence[Variant],
                  models: Sequence[CostModel], threads: int | None = None,
                  ratio_limit: float | None = None) -> np.ndarray:
    """The workload's cost of each candidate [m]: ``sum_i w_i J_i / sum_i w_i`` with
    ``J_i`` the scenario's cost (P95 over ``variants`` when more than one; plus the
    ratio penalty when ``ratio_limit`` is given)."""
    total = np.zeros(len(candidates))
    for setup, w, model in zip(workload.setups, workload.normalised, models, strict=True):
        total += w * _costs(setup, controller, candidates, variants, model, threads,
                            ratio_limit)[0]
    return total


def _sensitivity(workload: Workload, controller: str, space: ParamSpace,
                 best: Mapping[str, float], variants: Sequence[Variant],
                 models: Sequence[CostModel],
                 threads: int | None) -> dict[str, dict[str, list[float]]]:
    """One-at-a-time sweeps of each tuned gain around ``best`` (the workload's cost)."""
    cands: list[dict[str, float]] = []
    owner: list[str] = []
    for s in space.specs:
        b = best[s.name]
        if b > 0:
            values = [b * f for f in SENSITIVITY_FACTORS]
        else:  # a linear gain at 0: steps of its range
            values = [s.lo + (s.hi - s.lo) * f for f in (0.0, 0.025, 0.05, 0.1, 0.2)]
        for v in values:
            g = dict(best)
            g[s.name] = float(min(max(v, s.lo), s.hi))
            cands.append(g)
            owner.append(s.name)
    costs = workload_cost(workload, controller, cands, variants or [Variant()], models,
                          threads)
    out: dict[str, dict[str, list[float]]] = {}
    for g, name, c in zip(cands, owner, costs, strict=True):
        d = out.setdefault(name, {"values": [], "costs": []})
        d["values"].append(g[name])
        d["costs"].append(float(c))
    return out


# =========================================================================================
# the cliff check
# =========================================================================================
def check_variants(spread: float = 0.2) -> tuple[Variant, ...]:
    """The cliff check's variants: the unannounced one-sample delay (``delay=True``, the
    controller told none), the 8 corners ``(m, c, k) (1 +/- spread)`` on the scenario's
    delay, and the same corners with the unannounced delay (17)."""
    corners = [(m, c, k) for m in (1 - spread, 1 + spread) for c in (1 - spread, 1 + spread)
               for k in (1 - spread, 1 + spread)]
    return (Variant(delay=True, told_delay=False),
            *(Variant(m=m, c=c, k=k) for m, c, k in corners),
            *(Variant(m=m, c=c, k=k, delay=True, told_delay=False) for m, c, k in corners))


def _margins_of(setup: TrackingSetup, controller: str,
                gains: Mapping[str, float]) -> dict[str, Any] | None:
    """Linearised loop margins on the scenario's nominal linear plant with the delay the
    controller is told, and the closed loop's stability with one unannounced sample."""
    from piezodob.control.margins import closed_loop_matrix, loop_margins

    try:
        ctrl = setup.controller(controller, gains)
        p = setup.bench.plant
        told = int(setup.told_delay())
        lm = loop_margins(ctrl, told, m=p.m, c=p.c, k=p.k)
        rho = (float(np.max(np.abs(np.linalg.eigvals(
            closed_loop_matrix(ctrl, 1, m=p.m, c=p.c, k=p.k))))) if told == 0 else None)
    except (PiezodobError, TypeError, ValueError, np.linalg.LinAlgError):
        return None  # no linear form (a feedforward, an entry point): no margins

    def num(x: float) -> float | None:
        return float(x) if math.isfinite(x) else None

    return {"phase_margin_deg": num(lm.phase_margin_deg),
            "gain_margin": num(lm.gain_margin),
            "delay_margin_samples": num(lm.delay_margin_samples),
            "crossover_hz": num(lm.crossover_rad_s / (2 * math.pi)),
            "stable": lm.stable, "spectral_radius": lm.spectral_radius,
            "spectral_radius_unannounced_delay": rho}


def cliff_check(workload: Workload | TrackingSetup, controller: str,
                gains: Mapping[str, float], space: ParamSpace | None = None, *,
                models: Sequence[CostModel] | None = None,
                threads: int | None = None) -> dict[str, Any]:
    """Evaluate ``gains`` off the nominal bench (module docstring, "Cliff check").

    Parameters
    ----------
    workload : Workload or TrackingSetup
    controller : str
    gains : mapping
        The gains to check (over each scenario's).
    space : ParamSpace, optional
        The search space: gains within :data:`BOUND_MARGIN` of a bound are flagged.
    models : sequence of CostModel, optional
        One per scenario (its tracking error pools the windows); default
        :meth:`CostModel.for_setup` without a rate budget.
    threads : int, optional

    Returns
    -------
    dict
        ``scenarios``: per label ``nominal_um`` (the tracking error, pooled over the
        windows), ``unannounced_delay_um``, ``corners_um`` (8), ``corners_delay_um``
        (8), ``p95_um`` (over the 17 variants), ``worst_um``, ``p95_over_nominal``,
        ``n_diverged``, ``margins`` (:func:`~piezodob.control.margins.loop_margins`:
        ``phase_margin_deg``, ``gain_margin``, ``delay_margin_samples``,
        ``crossover_hz``, ``stable``, ``spectral_radius``,
        ``spectral_radius_unannounced_delay``; ``None`` without a linear form);
        ``bounds``: per tuned gain its position ``u`` in ``[0, 1]`` of the search range;
        ``warnings``: list of one-line messages.
    """
    wl = Workload.single(workload) if isinstance(workload, TrackingSetup) else workload
    cms = list(models) if models is not None else wl.cost_models()
    vl = [Variant(), *check_variants()]
    n_c = (len(vl) - 2) // 2
    um = 1e6
    warnings: list[str] = []
    margin_msgs: dict[str, list[str]] = {}
    per: dict[str, Any] = {}
    for label, setup, cm in zip(wl.labels, wl.setups, cms, strict=True):
        try:
            ev = evaluate(setup, controller, [dict(gains)] * len(vl), vl, threads=threads)
        except PiezodobError as exc:
            per[label] = {"rejected": str(exc)}
            warnings.append(f"{label}: the gains are rejected: {exc}")
            continue
        div = np.asarray(ev.diverged, dtype=bool)
        e = np.where(div, np.inf, np.nan_to_num(cm.error(ev), nan=np.inf)) * um

        def fin(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        nominal = float(e[0])
        p95 = float(np.percentile(e[1:], 95))
        ratio = p95 / nominal if math.isfinite(p95) and nominal > 0 else None
        row: dict[str, Any] = {
            "nominal_um": fin(nominal), "unannounced_delay_um": fin(float(e[1])),
            "corners_um": [fin(x) for x in e[2:2 + n_c]],
            "corners_delay_um": [fin(x) for x in e[2 + n_c:]],
            "p95_um": fin(p95), "worst_um": fin(float(np.max(e[1:]))),
            "p95_over_nominal": ratio, "n_diverged": int(div[1:].sum()),
            "margins": _margins_of(setup, controller, gains)}
        per[label] = row
        if row["n_diverged"]:
            warnings.append(f"{label}: {row['n_diverged']} of {len(vl) - 1} check variants "
                            "diverge (unannounced delay, ±20 % m, c, k)")
        if ratio is None or ratio > CLIFF_RATIO:
            warnings.append(
                f"{label}: P95 over the unannounced delay and ±20 % m, c, k is "
                f"{'not finite' if ratio is None else f'{p95:.4g} µm, {ratio:.3g}x'} the "
                f"nominal {nominal:.4g} µm (limit {CLIFF_RATIO:g}x): a delay or plant cliff"
                "; try --robust delay-mck")
        mg = row["margins"]
        if mg is not None and mg["stable"] and (mg["delay_margin_samples"] or 0) < 1.0:
            margin_msgs.setdefault(
                f"the linearised loop's delay margin is {mg['delay_margin_samples'] or 0:.3g} "
                "samples (< 1: one unannounced sample of delay destabilises it)",
                []).append(label)  # the same loop on scenarios sharing a bench: once
    warnings += [f"{', '.join(labels)}: {msg}" for msg, labels in margin_msgs.items()]
    bounds: dict[str, float] = {}
    if space is not None:
        u = space.to_unit({n: gains[n] for n in space.names})
        for spec, ui in zip(space.specs, u, strict=True):
            bounds[spec.name] = float(ui)
            if ui <= BOUND_MARGIN or ui >= 1 - BOUND_MARGIN:
                side = spec.lo if ui <= 0.5 else spec.hi
                warnings.append(f"{spec.name} = {gains[spec.name]:.4g} sits within "
                                f"{BOUND_MARGIN * 100:g} % of its search bound {side:g} "
                                f"({spec.lo:g}:{spec.hi:g}): widen --bounds {spec.name}=LO:HI")
    return {"scenarios": per, "bounds": bounds, "warnings": warnings}


def penalty_warnings(scenarios: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """Warnings on the cost's parts, per scenario (``TuneResult.scenarios`` layout):
    the tuned gains' penalty above their tracking error, and a cost lowered while the
    tracking error is not (an "improvement" that is penalty only).  In robust mode the
    parts are the P95 ones (``p95_tracking_um``, ``p95_penalty_um``), as the cost is."""
    out = []

    def parts(m: Mapping[str, Any]) -> tuple[float | None, float | None]:
        if "variants" in m:
            return m["variants"].get("p95_tracking_um"), m["variants"].get("p95_penalty_um")
        n = m.get("nominal", {})
        return n.get("tracking_um"), n.get("penalty_um")

    for label, sc in scenarios.items():
        te, tp = parts(sc["metrics"])
        de, _ = parts(sc["default_metrics"])
        if te is not None and tp is not None and tp > te:
            out.append(f"{label}: the penalty ({tp:.4g} µm: voltage rate, saturation) "
                       f"dominates the tracking error ({te:.4g} µm)")
        if (te is not None and de is not None and sc["cost"] < sc["default_cost"]
                and te >= de):
            out.append(f"{label}: the cost improved ({sc['default_cost'] * 1e6:.4g} -> "
                       f"{sc['cost'] * 1e6:.4g} µm) but the tracking error did not "
                       f"({de:.4g} -> {te:.4g} µm): the improvement is penalty only")
    return out


def tune(setup: TrackingSetup | Workload, controller: str,
         params: Sequence[str] | None = None, *,
         budget: int = 2000, robust: Sequence[Variant] | str | None = None, seed: int = 0,
         threads: int | None = None, progress: Progress | None = None,
         bounds: Mapping[str, object] | None = None, rate_max: float | str | None = None,
         popsize: int = POPSIZE, sensitivity: bool = True,
         ratio_limit: float | None = None, check: bool = True) -> TuneResult:
    """Tune the gains of ``controller`` on a scenario or a workload (module docstring).

    Parameters
    ----------
    setup : TrackingSetup or Workload
        The scenario, or the weighted scenarios, built once.
    controller : str
        A controller with declared gains (:func:`~piezodob.experiments.gains.gain_specs`).
    params : sequence of str, optional
        Gains to tune; default all declared ones.
    budget : int, default 2000
        Candidate evaluations (each on every scenario and variant), at least one
        population (:func:`population_size`).
    robust : sequence of Variant or str, optional
        Variants every candidate is run on; a scenario's cost is their P95.  A name of
        :data:`ROBUST_SETS`: :func:`default_variants`.  Default none (nominal only).
    seed : int, default 0
        Optimiser seed (the noise seeds are the scenarios').
    threads : int, optional
        Threads of the batch runs (no effect on the result).
    progress : callable, optional
        Called with a message per generation.
    bounds : mapping, optional
        ``name -> "lo:hi"`` replacing declared bounds (see :func:`resolve_params`).
    rate_max : float, "feedforward" or None, optional
        Voltage-rate budget [V/s]; default none (no rate penalty); ``"feedforward"``:
        the old default (:class:`CostModel`).
    popsize : int, default POPSIZE
        Population per tuned gain.
    sensitivity : bool, default True
        Compute the one-at-a-time sensitivity.
    ratio_limit : float, optional
        Robust mode: also keep the P95 within ``ratio_limit`` times the cost on the
        *first* variant (the nominal bench), by adding :data:`RATIO_WEIGHT` times the
        excess to the optimised cost (the reported metrics are unchanged).
    check : bool, default True
        Run the cliff check (:func:`cliff_check`) on the tuned and the default gains.

    Returns
    -------
    TuneResult
        The default gains (the "before") are those of the workload's first scenario.

    Raises
    ------
    ParameterError
        Unknown parameter names, bad bounds, budget too small, bad ``robust``.
    """
    t0 = time.monotonic()
    space = resolve_params(controller, params, bounds)
    if (isinstance(seed, bool) or not isinstance(seed, int | np.integer)
            or not 0 <= seed <= MAX_SEED):
        raise ParameterError(f"seed must be an integer in [0, 2**32 - 1], got {_show(seed)}")
    if ratio_limit is not None and not (isinstance(ratio_limit, int | float)
                                        and math.isfinite(ratio_limit) and ratio_limit >= 1):
        raise ParameterError(f"ratio_limit must be a number >= 1, got {ratio_limit!r}")
    if isinstance(robust, str):
        variants: tuple[Variant, ...] = default_variants(robust)
    elif robust is None:
        variants = ()
    else:
        variants = tuple(robust)
        if not variants or not all(isinstance(v, Variant) for v in variants):
            raise ParameterError("robust must be a non-empty list of Variant")
        if len(variants) > MAX_VARIANTS:
            raise ParameterError(f"robust: {len(variants)} variants; at most {MAX_VARIANTS}")
    population_check = population_size(len(space.specs), popsize)
    if isinstance(budget, bool) or not isinstance(budget, int | np.integer):
        raise ParameterError(f"budget must be an integer, got {budget!r}")
    if budget < population_check:
        raise ParameterError(f"budget {budget} is smaller than one population of "
                             f"{population_check} candidates for {len(space.specs)} "
                             f"parameters; give at least {population_check}")
    wl = Workload.single(setup) if isinstance(setup, TrackingSetup) else setup
    if not isinstance(wl, Workload):
        raise ParameterError(f"tune needs a TrackingSetup or a Workload, got "
                             f"{type(setup).__name__}")
    first = wl.setups[0]
    models = wl.cost_models(rate_max, threads)
    base = default_gains(controller, first.model, first.bench.Ts, int(first.told_delay()))
    base.update(first.gains(controller))  # the scenario's own gains, if it gives any
    defaults = {n: float(base[n]) for n in space.names if n in base}
    x0 = space.to_unit(defaults) if len(defaults) == len(space.names) else None
    vl = list(variants) or [Variant()]

    def cost(U: np.ndarray) -> np.ndarray:
        return workload_cost(wl, controller, [space.to_gains(u) for u in U], vl, models,
                             threads, ratio_limit)

    opt = optimise(cost, len(space.specs), int(budget), seed=int(seed), x0=x0,
                   popsize=popsize, progress=progress)
    best = space.to_gains(opt.u)
    if progress is not None:
        progress("before/after metrics, cliff check and sensitivity")
    per: dict[str, dict[str, Any]] = {}
    for label, s, w, cm in zip(wl.labels, wl.setups, wl.normalised, models, strict=True):
        c_b, m_b = metrics_of(s, controller, best, variants, cm, threads)
        c_d, m_d = metrics_of(s, controller, defaults, variants, cm, threads)
        per[label] = {"weight": w, "cost": c_b, "default_cost": c_d, "metrics": m_b,
                      "default_metrics": m_d}
    cost_best = math.fsum(v["weight"] * v["cost"] for v in per.values())
    cost_def = math.fsum(v["weight"] * v["default_cost"] for v in per.values())
    warn = penalty_warnings(per)
    chk = dchk = {}
    if check:
        if progress is not None:
            progress("cliff check: unannounced delay, ±20 % m, c, k, loop margins")
        chk = cliff_check(wl, controller, best, space, models=models, threads=threads)
        dchk = cliff_check(wl, controller, defaults, None, models=models, threads=threads)
        warn += chk["warnings"]
    sens = (_sensitivity(wl, controller, space, best, variants, models, threads)
            if sensitivity else {})
    first_label = wl.labels[0]
    return TuneResult(
        scenario=first.name if len(wl.setups) == 1 else wl.name, controller=controller,
        params=space.names,
        bounds={s.name: (s.lo, s.hi) for s in space.specs}, gains=best, cost=cost_best,
        metrics=per[first_label]["metrics"], default_gains=defaults, default_cost=cost_def,
        default_metrics=per[first_label]["default_metrics"], history=opt.history,
        sensitivity=sens, evaluations=opt.evaluations, variants=variants,
        settings={"budget": int(budget), "seed": int(seed),
                  "population": population_size(len(space.specs), popsize),
                  "rate_max_v_s": models[0].rate_max, "duration_s": first.duration,
                  "durations_s": {lb: s.duration for lb, s in zip(wl.labels, wl.setups,
                                                                  strict=True)},
                  "ratio_limit": ratio_limit, "time_s": time.monotonic() - t0},
        scenarios=per, check=chk, default_check=dchk, warnings=tuple(warn))


# =========================================================================================
# gains files
# =========================================================================================
def _toml_key(name: str) -> str:
    ok = name and all(ch.isalnum() or ch in "-_" for ch in name)
    return name if ok else json.dumps(name)


def gains_toml(tables: Mapping[str, Mapping[str, float]], header: Sequence[str] = ()) -> str:
    """TOML text of ``[gains.<controller>]`` tables (floats written exactly, ``repr``).

    Parameters
    ----------
    tables : mapping
        ``controller -> {gain: value}``.
    header : sequence of str
        Comment lines put first (without the ``#``).
    """
    lines = [f"# {h}".rstrip() for h in header]
    for ctrl, gains in tables.items():
        if lines:
            lines.append("")
        lines.append(f"[gains.{_toml_key(ctrl)}]")
        for k, v in gains.items():
            lines.append(f"{_toml_key(k)} = {float(v)!r}")
    return "\n".join(lines) + "\n"


def _parse_gains(data: Mapping[str, Any], source: str) -> dict[str, dict[str, float]]:
    extra = set(data) - {"gains"}
    if extra:
        raise ScenarioError(f"{source}: unknown key {sorted(extra)[0]!r}; a gains file holds "
                            "[gains.<controller>] tables")
    tables = data.get("gains")
    if not isinstance(tables, dict) or not tables:
        raise ScenarioError(f"{source}: expected [gains.<controller>] tables")
    out = {}
    for ctrl, g in tables.items():
        out[ctrl] = check_gain_table(source, ctrl, g)
    return out


def read_gains_file(path: str | Path) -> dict[str, dict[str, float]]:
    """The ``[gains.<controller>]`` tables of a TOML file (a tuner's output).

    Raises
    ------
    ScenarioError
        Unreadable or invalid file, unknown controllers or gains (one line).
    """
    data = read_toml(path, ScenarioError)
    return _parse_gains(data, str(path))


def shipped_gains() -> dict[str, dict[str, float]]:
    """The tuned gains shipped with the package (``experiments/tuned.toml``), per
    controller; made by ``python benchmarks/tune_shipped.py`` (header of the file)."""
    res = resources.files("piezodob.experiments") / SHIPPED_FILE
    data = tomllib.loads(res.read_text(encoding="utf-8"))
    return _parse_gains(data, f"<built-in {SHIPPED_FILE}>")
