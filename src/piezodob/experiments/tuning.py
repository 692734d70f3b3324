r"""Gain tuning: differential evolution over batches of closed-loop runs.

:func:`tune` searches the gains of one controller on one tracking scenario
(:class:`~piezodob.experiments.evaluate.TrackingSetup`) for the smallest *cost*;
every population of candidates is simulated as one batch
(:func:`~piezodob.experiments.evaluate.evaluate`, in-kernel metrics, no traces).

Search space
    The gains to tune (``params``, default every gain the controller declares in
    :func:`~piezodob.experiments.gains.gain_specs`) each map to ``u`` in ``[0, 1]``:
    ``g = lo (hi / lo)^u`` for a gain declared logarithmic, ``g = lo + u (hi - lo)``
    otherwise.  The optimiser works on ``u`` only, so every candidate respects the
    bounds.  Gains not tuned keep the scenario's values (or the defaults).

Cost of one run [m] (:class:`CostModel`)
    .. math::

        J = e + e_\mathrm{pen}\left[\max\!\left(0, \frac{r}{r_\mathrm{max}} - 1\right)^2
            + w_\mathrm{sat}\,\frac{n_\mathrm{sat}}{N}\right],
        \qquad J = J_\mathrm{div} \text{ if the run diverged,}

    with ``e`` the RMS tracking error over the scenario's windows (each skips
    0.5 s after its start; the windows are pooled, weighted by their length), or over
    the whole run after the first 0.5 s when the scenario has none; ``r`` the RMS
    voltage rate ``(v_k - v_{k-1}) / Ts`` [V/s] and ``r_max`` its budget,
    :data:`RATE_FACTOR` times the rate the inverse-hysteresis feedforward alone needs
    for this reference (a chattering loop pays quadratically beyond it);
    ``n_sat / N`` the fraction of ticks the amplifier clipped.  ``e_pen`` =
    :data:`PENALTY_SCALE` (1 µm), ``w_sat`` = :data:`SATURATION_WEIGHT`,
    ``J_div`` = :data:`DIVERGED_COST` (1 mm: large, finite, so the optimiser can
    still rank the population).  Gains the controller rejects (e.g. an observer too
    fast for ``Ts``) cost ``J_div`` too, without a run.

Robust mode
    With ``robust`` (a list of :class:`~piezodob.experiments.evaluate.Variant`, or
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
from piezodob.experiments.evaluate import (
    VARIANT_RANGE,
    Evaluation,
    TrackingSetup,
    Variant,
    evaluate,
)
from piezodob.experiments.gains import GainSpec, check_gains, default_gains, gain_specs

__all__ = [
    "DIVERGED_COST",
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
    "default_variants",
    "gains_toml",
    "load_variants",
    "metrics_of",
    "optimise",
    "population_size",
    "read_gains_file",
    "resolve_params",
    "shipped_gains",
    "tune",
    "variants_from_spread",
]

#: voltage-rate budget, as a multiple of the rate the feedforward alone needs
RATE_FACTOR = 2.0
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
    rate_max : float
        Voltage-rate budget ``r_max`` [V/s], > 0.
    n_ticks : int
        Ticks of a run (for the saturated fraction).
    weights : tuple of float
        Weight of each of the setup's windows in the pooled error (their lengths after
        the skip); empty: the whole run.
    penalty_scale, saturation_weight, diverged_cost : float
        See :data:`PENALTY_SCALE`, :data:`SATURATION_WEIGHT`, :data:`DIVERGED_COST`.
    """

    rate_max: float
    n_ticks: int
    weights: tuple[float, ...] = ()
    penalty_scale: float = PENALTY_SCALE
    saturation_weight: float = SATURATION_WEIGHT
    diverged_cost: float = DIVERGED_COST

    @classmethod
    def for_setup(cls, setup: TrackingSetup, *, rate_max: float | None = None,
                  threads: int | None = None) -> CostModel:
        """The cost model of a setup; ``rate_max`` default: :data:`RATE_FACTOR` times the
        feedforward's RMS voltage rate on the nominal bench (one run)."""
        if rate_max is None:
            ff = evaluate(setup, "ff", threads=threads)
            rate_max = RATE_FACTOR * float(ff.rms_voltage_rate[0])
        if not (math.isfinite(rate_max) and rate_max > 0):
            raise ParameterError(f"rate_max must be a number > 0, got {rate_max!r}")
        weights = tuple(max(0.0, min(b, setup.duration) - a - WINDOW_SKIP)
                        for a, b in setup.windows.values())
        if weights and sum(weights) <= 0:
            weights = ()
        return cls(float(rate_max), round(setup.duration / setup.bench.Ts), weights)

    def error(self, ev: Evaluation) -> np.ndarray:
        """Pooled RMS error over the windows (or the whole run) per run [m]."""
        if not self.weights:
            return np.asarray(ev.rms_error, dtype=float)
        w = np.array(self.weights)
        cols = [np.asarray(v, dtype=float) for v in ev.windows.values()]
        e2 = sum(wi * np.nan_to_num(c, nan=0.0) ** 2 for wi, c in zip(w, cols, strict=True))
        return np.sqrt(e2 / w.sum())

    def __call__(self, ev: Evaluation) -> np.ndarray:
        """Cost of each run of an evaluation [m]."""
        e = self.error(ev)
        r = np.asarray(ev.rms_voltage_rate, dtype=float)
        sat = np.asarray(ev.saturated_ticks, dtype=float) / max(self.n_ticks, 1)
        over = np.maximum(0.0, r / self.rate_max - 1.0)
        J = e + self.penalty_scale * (over**2 + self.saturation_weight * sat)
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
                 "delay": "boolean"}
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
    ``variant`` attribute (:class:`piezodob.experiments.spread.Spread`); the samples'
    noise seeds are not used: a tuning keeps the scenario's noise (common random
    numbers, so candidates are compared on the same realisations).
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ParameterError(f"n must be an integer >= 1, got {n!r}")
    out = tuple(s.variant for s in spread.samples(seed, range(n)))
    if not all(isinstance(v, Variant) for v in out):
        raise ParameterError("the spread's samples must carry Variant objects")
    return out


def load_variants(path: str | Path, *, seed: int = 0,
                  n: int = ROBUST_SAMPLES) -> tuple[Variant, ...]:
    """Variants from a TOML file.

    Either ``[[variant]]`` tables with keys ``m, c, k, hysteresis, creep, noise``
    (multipliers of the scenario's values) and ``delay`` (boolean; absent: the
    scenario's), or a Monte Carlo spread file (:mod:`piezodob.experiments.spread`,
    when that module is installed), from which ``n`` variants are drawn with ``seed``
    (:func:`variants_from_spread`).

    Raises
    ------
    ScenarioError
        Unreadable file, neither form, unknown keys or bad values (one line, naming
        the file and key).
    """
    data = read_toml(path, ScenarioError)
    if "variant" not in data:
        from piezodob.experiments.spread import parse_spread

        return variants_from_spread(parse_spread(data, str(path)), n, seed)
    extra = set(data) - {"variant"}
    if extra:
        raise ScenarioError(f"{path}: unknown key {sorted(extra)[0]!r}; expected [[variant]] "
                            "tables")
    rows = data.get("variant")
    if not isinstance(rows, list) or not rows or not all(isinstance(r, dict) for r in rows):
        raise ScenarioError(f"{path}: expected at least one [[variant]] table")
    if len(rows) > MAX_VARIANTS:
        raise ScenarioError(f"{path}: key 'variant': {len(rows)} [[variant]] tables; at most "
                            f"{MAX_VARIANTS} (every candidate runs on each)")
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
        }


def _variant_dict(v: Variant) -> dict[str, Any]:
    return {k: getattr(v, k) for k in ("m", "c", "k", "hysteresis", "creep", "noise",
                                        "delay")}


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
        ``nominal``: ``rms_error_um``, ``max_error_um``, ``cost_um``, ``windows``
        (``name -> rms_error_um``), ``rms_voltage_rate_v_s``, ``saturated_ticks``,
        ``diverged``; with variants also ``variants``: per-variant ``rms_error_um``,
        ``cost_um``, ``diverged`` lists, ``p95_rms_error_um``, ``max_rms_error_um``,
        ``p95_cost_um``, ``n_diverged``, ``p95_over_nominal``.
    """
    try:
        setup.controller(controller, gains)
    except PiezodobError as exc:
        return model.diverged_cost, {"nominal": {"rejected": str(exc)}}
    vl = [Variant(), *variants]
    ev = evaluate(setup, controller, [dict(gains)] * len(vl), vl, threads=threads)
    J = model(ev)
    e = model.error(ev)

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
        out["variants"] = {
            "rms_error_um": [float(x) * um if math.isfinite(x) else None for x in rms],
            "cost_um": [float(x) * um for x in J[1:]],
            "diverged": [bool(x) for x in np.asarray(ev.diverged)[1:]],
            "p95_rms_error_um": p95 if math.isfinite(p95) else None,
            "max_rms_error_um": float(np.max(rms)) * um if np.all(np.isfinite(rms)) else None,
            "p95_cost_um": cost * um,
            "n_diverged": int(np.sum(np.asarray(ev.diverged)[1:])),
            "p95_over_nominal": (p95 / nominal["rms_error_um"]
                                 if math.isfinite(p95) and nominal["rms_error_um"] else None),
        }
    return cost, out


def _sensitivity(setup: TrackingSetup, controller: str, space: ParamSpace,
                 best: Mapping[str, float], variants: Sequence[Variant], model: CostModel,
                 threads: int | None) -> dict[str, dict[str, list[float]]]:
    """One-at-a-time sweeps of each tuned gain around ``best``, in one batch."""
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
    costs, _, _ = _costs(setup, controller, cands, variants or [Variant()], model, threads)
    out: dict[str, dict[str, list[float]]] = {}
    for g, name, c in zip(cands, owner, costs, strict=True):
        d = out.setdefault(name, {"values": [], "costs": []})
        d["values"].append(g[name])
        d["costs"].append(float(c))
    return out


def tune(setup: TrackingSetup, controller: str, params: Sequence[str] | None = None, *,
         budget: int = 2000, robust: Sequence[Variant] | str | None = None, seed: int = 0,
         threads: int | None = None, progress: Progress | None = None,
         bounds: Mapping[str, object] | None = None, rate_max: float | None = None,
         popsize: int = POPSIZE, sensitivity: bool = True,
         ratio_limit: float | None = None) -> TuneResult:
    """Tune the gains of ``controller`` on a tracking setup (module docstring).

    Parameters
    ----------
    setup : TrackingSetup
        The scenario, built once.
    controller : str
        A controller with declared gains (:func:`~piezodob.experiments.gains.gain_specs`).
    params : sequence of str, optional
        Gains to tune; default all declared ones.
    budget : int, default 2000
        Candidate evaluations (each on every variant in robust mode), at least one
        population (:func:`population_size`).
    robust : sequence of Variant or str, optional
        Variants every candidate is run on; the cost is their P95.  A name of
        :data:`ROBUST_SETS`: :func:`default_variants`.
    seed : int, default 0
        Optimiser seed (the noise seeds are the scenario's).
    threads : int, optional
        Threads of the batch runs (no effect on the result).
    progress : callable, optional
        Called with a message per generation.
    bounds : mapping, optional
        ``name -> "lo:hi"`` replacing declared bounds (see :func:`resolve_params`).
    rate_max : float, optional
        Voltage-rate budget [V/s] (default from the feedforward, :class:`CostModel`).
    popsize : int, default POPSIZE
        Population per tuned gain.
    sensitivity : bool, default True
        Compute the one-at-a-time sensitivity.
    ratio_limit : float, optional
        Robust mode: also keep the P95 within ``ratio_limit`` times the cost on the
        *first* variant (the nominal bench), by adding :data:`RATIO_WEIGHT` times the
        excess to the optimised cost (the reported metrics are unchanged).

    Returns
    -------
    TuneResult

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
    model = CostModel.for_setup(setup, rate_max=rate_max, threads=threads)
    base = default_gains(controller, setup.model, setup.bench.Ts, int(setup.bench.delay))
    base.update(setup.gains(controller))  # the scenario's own gains, if it gives any
    defaults = {n: float(base[n]) for n in space.names if n in base}
    x0 = space.to_unit(defaults) if len(defaults) == len(space.names) else None
    vl = list(variants) or [Variant()]

    def cost(U: np.ndarray) -> np.ndarray:
        return _costs(setup, controller, [space.to_gains(u) for u in U], vl, model,
                      threads, ratio_limit)[0]

    opt = optimise(cost, len(space.specs), int(budget), seed=int(seed), x0=x0,
                   popsize=popsize, progress=progress)
    best = space.to_gains(opt.u)
    if progress is not None:
        progress("before/after metrics and sensitivity")
    cost_best, m_best = metrics_of(setup, controller, best, variants, model, threads)
    cost_def, m_def = metrics_of(setup, controller, defaults, variants, model, threads)
    sens = (_sensitivity(setup, controller, space, best, variants, model, threads)
            if sensitivity else {})
    return TuneResult(
        scenario=setup.name, controller=controller, params=space.names,
        bounds={s.name: (s.lo, s.hi) for s in space.specs}, gains=best, cost=cost_best,
        metrics=m_best, default_gains=defaults, default_cost=cost_def,
        default_metrics=m_def, history=opt.history, sensitivity=sens,
        evaluations=opt.evaluations, variants=variants,
        settings={"budget": int(budget), "seed": int(seed),
                  "population": population_size(len(space.specs), popsize),
                  "rate_max_v_s": model.rate_max, "duration_s": setup.duration,
                  "ratio_limit": ratio_limit, "time_s": time.monotonic() - t0})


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
    from piezodob.experiments.registry import CONTROLLERS

    extra = set(data) - {"gains"}
    if extra:
        raise ScenarioError(f"{source}: unknown key {sorted(extra)[0]!r}; a gains file holds "
                            "[gains.<controller>] tables")
    tables = data.get("gains")
    if not isinstance(tables, dict) or not tables:
        raise ScenarioError(f"{source}: expected [gains.<controller>] tables")
    out = {}
    for ctrl, g in tables.items():
        if ctrl not in CONTROLLERS:
            raise ScenarioError(f"{source}: key 'gains.{ctrl}': unknown controller; known: "
                                f"{', '.join(CONTROLLERS)}")
        if not isinstance(g, dict):
            raise ScenarioError(f"{source}: key 'gains.{ctrl}': expected a table of gains")
        out[ctrl] = check_gains(ctrl, g, f"{source}: [gains.{ctrl}]")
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
