"""Spread files: how the plant and bench vary across the runs of a Monte Carlo study.

A spread gives, for each parameter of :class:`~piezodob.studies.evaluate.Variant`,
a distribution of its value, and says how the runs' sensor-noise seeds are chosen.
Spread files are TOML, parsed with :mod:`tomllib` only and validated in one place
(:func:`parse_spread`); every problem is a :class:`SpreadError` (a ``ValueError``)
whose one-line message names the file, the key and what is allowed.

Parameters (all multipliers of the scenario's nominal value, except ``delay``)::

    m, c, k       mass, damping, stiffness of the true plant        in [1e-3, 1e3]
    hysteresis    the true Bouc–Wen gains d_p and A (travel ~ x s)   in [1e-3, 1e3]
    creep         the creep weights c_k                              in [0, 1e3]
    noise         the sensor noise RMS                               in [0, 1e3]
    delay         one-sample computation delay       true / false / "scenario"

(the ranges of :data:`~piezodob.studies.evaluate.VARIANT_RANGE`: a spread varies
the scenario's bench; another bench is the scenario's ``[plant]`` and ``[bench]``).
A spread file must set at least one parameter or ``noise_seed`` (an empty one is
refused).

A parameter that is absent is fixed at its nominal value (``1``; for ``delay`` the
scenario's ``[bench].delay``).  A parameter is either a bare value (``m = 1.1``,
``delay = true``: fixed) or a table with a ``dist`` key::

    dist = "fixed"        value
    dist = "uniform"      lo, hi                 lo <= hi
    dist = "loguniform"   lo, hi                 0 < lo <= hi (uniform in log)
    dist = "normal"       mean, sd; lo, hi       sd >= 0; truncated to [lo, hi],
                                                 default mean -/+ 4 sd
    dist = "lognormal"    median, sigma; lo, hi  log x ~ normal(log median, sigma),
                                                 truncated to [lo, hi], default
                                                 median * exp(-/+ 4 sigma)
    dist = "choice"       values; weights        a non-empty list; optional weights
                                                 (same length, >= 0, sum > 0)

``delay`` takes ``fixed`` or ``choice`` of booleans.  The whole support of every
distribution must lie in the parameter's allowed range (so ``normal`` with
``mean = 1, sd = 0.3`` for ``m`` needs an explicit ``lo > 0``).

Top-level keys: ``name``, ``description`` (strings) and ``noise_seed``:
``"per-sample"`` (default: each run its own noise realisation, derived from the
study's seed), ``"scenario"`` (every run uses the scenario's ``[bench].seed``:
common random numbers, the parameters alone vary) or an integer (every run that seed).

Sampling
--------
Sample ``i`` of a study with seed ``S`` is computed from
``numpy.random.SeedSequence(S, spawn_key=(i,))`` (equal to
``SeedSequence(S).spawn(N)[i]``) alone, so it does not depend on ``N``, on the
batches or on the workers.  The first eight 64-bit words ``w_j`` of its state
(``generate_state(8, numpy.uint64)``) give one uniform draw ``u = (w_j >> 11) / 2**53``
per parameter (``j`` = 0 … 6 in the order of :data:`PARAMETERS`, whether the parameter
varies or not, so changing one parameter's distribution leaves the others' draws
unchanged) and, for ``j = 7``, the noise seed ``w_7 >> 1`` (63 bits).  Each
distribution maps ``u`` to a value by its inverse CDF.

The built-in spread ``default`` (:data:`DEFAULT_SPREAD_TOML`): ``m``, ``c``, ``k``
uniform in ±20 %, ``hysteresis`` uniform in ±5 %, ``noise`` log-uniform in
x0.5…2, ``delay`` 0 or 1 sample with equal probability, ``creep`` nominal,
per-sample noise seeds.
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.special import ndtr, ndtri

from piezodob._validation import describe as _show
from piezodob.experiments.config import ScenarioError, read_toml
from piezodob.studies.evaluate import VARIANT_RANGE, Variant

__all__ = [
    "DEFAULT_SPREAD_TOML",
    "DISTRIBUTIONS",
    "PARAMETERS",
    "Choice",
    "Distribution",
    "Fixed",
    "LogNormal",
    "LogUniform",
    "Normal",
    "Sample",
    "Spread",
    "SpreadError",
    "Uniform",
    "load_spread",
    "parse_spread",
]


class SpreadError(ScenarioError):
    """A spread file is invalid (one-line message naming the file and key)."""


#: The parameters a spread can vary, in the order of their random streams.
PARAMETERS = ("m", "c", "k", "hysteresis", "creep", "noise", "delay")
_NOISE_SEED_STREAM = len(PARAMETERS)
_NOISE_SEED_MODES = ("per-sample", "scenario")
_TWO_M53 = 2.0**-53  # a 53-bit integer to a double in [0, 1)
_TRUNC_SD = 4.0  # default truncation of normal / lognormal, in standard deviations


def _in_domain(param: str, x: float) -> bool:
    low, high = VARIANT_RANGE[param]  # a Variant's range: one place
    return math.isfinite(x) and low <= x <= high


def _domain_text(param: str) -> str:
    if param == "delay":
        return 'true, false or "scenario"'
    low, high = VARIANT_RANGE[param]
    return f"in [{low:g}, {high:g}]"


@dataclass(frozen=True)
class Fixed:
    """Always ``value``."""

    value: float | bool | str  # str: "scenario" (the delay only)

    def ppf(self, u: float) -> float | bool | str:
        """The value (``u`` is ignored)."""
        return self.value

    def support(self) -> tuple[Any, ...]:
        """The values the distribution can take (its extremes for continuous ones)."""
        return (self.value,)

    def to_dict(self) -> dict[str, Any]:
        """The distribution as a spread-file table."""
        return {"dist": "fixed", "value": self.value}


@dataclass(frozen=True)
class Uniform:
    """Uniform on ``[lo, hi]``."""

    lo: float
    hi: float

    def ppf(self, u: float) -> float:
        """Inverse CDF at ``u`` in ``[0, 1)``."""
        return self.lo + u * (self.hi - self.lo)

    def support(self) -> tuple[float, ...]:
        """``(lo, hi)``."""
        return (self.lo, self.hi)

    def to_dict(self) -> dict[str, Any]:
        """The distribution as a spread-file table."""
        return {"dist": "uniform", "lo": self.lo, "hi": self.hi}


@dataclass(frozen=True)
class LogUniform:
    """``log x`` uniform on ``[log lo, log hi]`` (``0 < lo <= hi``)."""

    lo: float
    hi: float

    def ppf(self, u: float) -> float:
        """Inverse CDF at ``u`` in ``[0, 1)``."""
        return math.exp(math.log(self.lo) + u * (math.log(self.hi) - math.log(self.lo)))

    def support(self) -> tuple[float, ...]:
        """``(lo, hi)``."""
        return (self.lo, self.hi)

    def to_dict(self) -> dict[str, Any]:
        """The distribution as a spread-file table."""
        return {"dist": "loguniform", "lo": self.lo, "hi": self.hi}


def _truncated_normal_ppf(u: float, mean: float, sd: float, lo: float, hi: float) -> float:
    if sd == 0.0:
        return mean
    a, b = ndtr((lo - mean) / sd), ndtr((hi - mean) / sd)
    x = mean + sd * float(ndtri(a + u * (b - a)))
    return min(max(x, lo), hi)  # rounding of ndtr/ndtri at the tails


@dataclass(frozen=True)
class Normal:
    """Normal ``(mean, sd)`` truncated to ``[lo, hi]``."""

    mean: float
    sd: float
    lo: float
    hi: float

    def ppf(self, u: float) -> float:
        """Inverse CDF at ``u`` in ``[0, 1)``."""
        return _truncated_normal_ppf(u, self.mean, self.sd, self.lo, self.hi)

    def support(self) -> tuple[float, ...]:
        """``(lo, hi)``."""
        return (self.lo, self.hi)

    def to_dict(self) -> dict[str, Any]:
        """The distribution as a spread-file table."""
        return {"dist": "normal", "mean": self.mean, "sd": self.sd, "lo": self.lo,
                "hi": self.hi}


@dataclass(frozen=True)
class LogNormal:
    """``log x`` normal ``(log median, sigma)``, ``x`` truncated to ``[lo, hi]``."""

    median: float
    sigma: float
    lo: float
    hi: float

    def ppf(self, u: float) -> float:
        """Inverse CDF at ``u`` in ``[0, 1)``."""
        y = _truncated_normal_ppf(u, math.log(self.median), self.sigma, math.log(self.lo),
                                  math.log(self.hi))
        return min(max(math.exp(y), self.lo), self.hi)

    def support(self) -> tuple[float, ...]:
        """``(lo, hi)``."""
        return (self.lo, self.hi)

    def to_dict(self) -> dict[str, Any]:
        """The distribution as a spread-file table."""
        return {"dist": "lognormal", "median": self.median, "sigma": self.sigma,
                "lo": self.lo, "hi": self.hi}


@dataclass(frozen=True)
class Choice:
    """One of ``values``, with probabilities proportional to ``weights``."""

    values: tuple[Any, ...]
    weights: tuple[float, ...]

    def ppf(self, u: float) -> Any:
        """The value whose cumulative-probability interval holds ``u``."""
        cum = np.cumsum(self.weights) / math.fsum(self.weights)
        i = int(np.searchsorted(cum, u, side="right"))
        return self.values[min(i, len(self.values) - 1)]

    def support(self) -> tuple[Any, ...]:
        """The values of non-zero weight."""
        return tuple(v for v, w in zip(self.values, self.weights, strict=True) if w > 0)

    def to_dict(self) -> dict[str, Any]:
        """The distribution as a spread-file table."""
        return {"dist": "choice", "values": list(self.values), "weights": list(self.weights)}


Distribution = Fixed | Uniform | LogUniform | Normal | LogNormal | Choice
#: Distribution names of a spread file and their keys (required, optional).
DISTRIBUTIONS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "fixed": (("value",), ()),
    "uniform": (("lo", "hi"), ()),
    "loguniform": (("lo", "hi"), ()),
    "normal": (("mean", "sd"), ("lo", "hi")),
    "lognormal": (("sigma",), ("median", "lo", "hi")),
    "choice": (("values",), ("weights",)),
}


@dataclass(frozen=True)
class Sample:
    """One Monte Carlo sample: its index, plant/bench variant and noise seed.

    ``seed`` is ``None`` when the spread uses the scenario's bench seed.
    """

    index: int
    variant: Variant
    seed: int | None


@dataclass(frozen=True)
class Spread:
    """A validated spread: one distribution per parameter and the noise-seed rule.

    Parameters
    ----------
    distributions : tuple of (str, Distribution)
        One entry per name of :data:`PARAMETERS`, in that order.
    noise_seed : str or int
        ``"per-sample"``, ``"scenario"`` or a fixed seed (see the module docstring).
    name : str
        A label (the file name or ``"default"``).
    source : str
        Where it came from (for messages).
    """

    distributions: tuple[tuple[str, Distribution], ...]
    noise_seed: str | int = "per-sample"
    name: str = ""
    source: str = ""

    def distribution(self, param: str) -> Distribution:
        """The distribution of ``param``."""
        return dict(self.distributions)[param]

    def sample(self, seed: int, index: int) -> Sample:
        """Sample ``index`` of a study with seed ``seed`` (computed from them alone).

        Parameters
        ----------
        seed : int
            The study's seed (``>= 0``).
        index : int
            The sample's index (``>= 0``).

        Returns
        -------
        Sample
        """
        words = np.random.SeedSequence(seed, spawn_key=(index,)).generate_state(
            len(PARAMETERS) + 1, np.uint64)
        values: dict[str, Any] = {}
        for j, (name, dist) in enumerate(self.distributions):
            u = float(words[j] >> np.uint64(11)) * _TWO_M53
            values[name] = dist.ppf(u)
        if isinstance(values["delay"], str):  # "scenario" (the nominal value)
            values["delay"] = None
        if self.noise_seed == "per-sample":
            noise_seed: int | None = int(words[_NOISE_SEED_STREAM] >> np.uint64(1))
        elif self.noise_seed == "scenario":
            noise_seed = None
        else:
            noise_seed = int(self.noise_seed)
        variant = Variant(**{k: (v if k == "delay" else float(v))  # type: ignore[arg-type]
                             for k, v in values.items()})
        return Sample(index, variant, noise_seed)

    def samples(self, seed: int, indices: Sequence[int] | range) -> list[Sample]:
        """:meth:`sample` for each index."""
        return [self.sample(seed, int(i)) for i in indices]

    def to_dict(self) -> dict[str, Any]:
        """The spread as a spread-file table (every parameter explicit)."""
        out: dict[str, Any] = {"name": self.name, "noise_seed": self.noise_seed}
        out.update({name: dist.to_dict() for name, dist in self.distributions})
        return out

    def fingerprint(self) -> str:
        """SHA-256 of :meth:`to_dict` without the name (what the samples depend on)."""
        d = self.to_dict()
        d.pop("name")
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()

    def to_toml(self) -> str:
        """The spread as spread-file TOML (every parameter explicit; loads back equal)."""
        lines = [f"name = {json.dumps(self.name)}"]
        ns = self.noise_seed
        lines.append(f"noise_seed = {json.dumps(ns) if isinstance(ns, str) else ns}")
        for name, dist in self.distributions:
            lines.append(f"\n[{name}]")
            for k, v in dist.to_dict().items():
                lines.append(f"{k} = {_toml_value(v)}")
        return "\n".join(lines) + "\n"


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, float):
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    return str(v)


#: The built-in ``--spread default``.
DEFAULT_SPREAD_TOML = """\
# piezodob's built-in spread ("--spread default")
name = "default"
description = "+-20 % m, c, k; hysteresis scale +-5 %; noise x0.5-2; delay 0 or 1 sample"
noise_seed = "per-sample"
m = { dist = "uniform", lo = 0.8, hi = 1.2 }
c = { dist = "uniform", lo = 0.8, hi = 1.2 }
k = { dist = "uniform", lo = 0.8, hi = 1.2 }
hysteresis = { dist = "uniform", lo = 0.95, hi = 1.05 }
noise = { dist = "loguniform", lo = 0.5, hi = 2.0 }
delay = { dist = "choice", values = [false, true] }
"""


def _is_num(v: object) -> bool:
    if isinstance(v, bool) or not isinstance(v, int | float):
        return False
    try:
        return not math.isnan(float(v))
    except OverflowError:
        return False


def _num(where: str, key: str, table: dict[str, Any], *, finite: bool = True) -> float:
    v = table[key]
    if not _is_num(v) or (finite and math.isinf(float(v))):
        raise SpreadError(f"{where}: key {key!r}: expected a {'finite ' if finite else ''}"
                          f"number, got {_show(v)}")
    return float(v)


def _check_support(where: str, param: str, dist: Distribution) -> None:
    for x in dist.support():
        if param == "delay":
            continue
        if not _in_domain(param, float(x)):
            raise SpreadError(f"{where}: the support of {param} reaches {_show(x)}, outside "
                              f"its allowed range ({_domain_text(param)}); "
                              f"narrow it (or set {param}.lo)")


def _parse_param(source: str, param: str, value: Any) -> Distribution:
    where = source
    if param == "delay":
        if isinstance(value, bool) or value == "scenario":
            return Fixed(value)
    elif _is_num(value):
        x = float(value)
        if not _in_domain(param, x):
            raise SpreadError(f"{where}: key {param!r}: expected a number "
                              f"{_domain_text(param)}, got {_show(value)}")
        return Fixed(x)
    if not isinstance(value, dict):
        what = "true, false or a table" if param == "delay" else "a number or a table"
        raise SpreadError(f"{where}: key {param!r}: expected {what} with 'dist', "
                          f"got {_show(value)}")
    if "dist" not in value:
        raise SpreadError(f"{where}: key {param!r}: missing key '{param}.dist'; one of "
                          f"{', '.join(DISTRIBUTIONS)}")
    kind = value["dist"]
    allowed_kinds = ("fixed", "choice") if param == "delay" else tuple(DISTRIBUTIONS)
    if kind not in allowed_kinds:
        raise SpreadError(f"{where}: key '{param}.dist': unknown distribution {_show(kind)} "
                          f"for {param}; allowed: {', '.join(allowed_kinds)}")
    required, optional = DISTRIBUTIONS[kind]
    for key in value:
        if key != "dist" and key not in required and key not in optional:
            raise SpreadError(f"{where}: unknown key '{param}.{key}' for dist = {kind!r}; "
                              f"allowed: {', '.join(('dist', *required, *optional))}")
    for key in required:
        if key not in value:
            raise SpreadError(f"{where}: missing key '{param}.{key}' (dist = {kind!r} needs "
                              f"{', '.join(required)})")
    t = {f"{param}.{k}": v for k, v in value.items()}
    p = f"{param}."

    def num(key: str, *, finite: bool = True) -> float:
        return _num(where, p + key, t, finite=finite)

    dist: Distribution
    if kind == "fixed":
        v = value["value"]
        if param == "delay":
            if not (isinstance(v, bool) or v == "scenario"):
                raise SpreadError(f"{where}: key '{param}.value': expected true, false or "
                                  f"\"scenario\", got {_show(v)}")
            dist = Fixed(v)
        else:
            dist = Fixed(num("value"))
    elif kind in ("uniform", "loguniform"):
        lo, hi = num("lo"), num("hi")
        if hi < lo:
            raise SpreadError(f"{where}: key '{param}.hi': {hi:g} is below {param}.lo = {lo:g} "
                              "(negative width); need lo <= hi")
        if kind == "loguniform" and not lo > 0:
            raise SpreadError(f"{where}: key '{param}.lo': loguniform needs lo > 0, "
                              f"got {lo:g}")
        dist = Uniform(lo, hi) if kind == "uniform" else LogUniform(lo, hi)
    elif kind == "normal":
        mean, sd = num("mean"), num("sd")
        if sd < 0:
            raise SpreadError(f"{where}: key '{param}.sd': expected a number >= 0 (a width), "
                              f"got {sd:g}")
        lo = num("lo", finite=False) if "lo" in value else mean - _TRUNC_SD * sd
        hi = num("hi", finite=False) if "hi" in value else mean + _TRUNC_SD * sd
        if not lo <= mean <= hi:
            raise SpreadError(f"{where}: keys '{param}.lo', '{param}.hi': the truncation "
                              f"[{lo:g}, {hi:g}] must hold the mean {mean:g}")
        dist = Normal(mean, sd, lo, hi)
    elif kind == "lognormal":
        sigma = num("sigma")
        median = num("median") if "median" in value else 1.0
        if sigma < 0:
            raise SpreadError(f"{where}: key '{param}.sigma': expected a number >= 0 "
                              f"(a width), got {sigma:g}")
        if not median > 0:
            raise SpreadError(f"{where}: key '{param}.median': expected a number > 0, "
                              f"got {median:g}")
        lo = num("lo", finite=False) if "lo" in value else median * math.exp(-_TRUNC_SD * sigma)
        hi = num("hi", finite=False) if "hi" in value else median * math.exp(_TRUNC_SD * sigma)
        if not 0 < lo <= median <= hi:
            raise SpreadError(f"{where}: keys '{param}.lo', '{param}.hi': the truncation "
                              f"[{lo:g}, {hi:g}] must be > 0 and hold the median {median:g}")
        dist = LogNormal(median, sigma, lo, hi)
    else:  # choice
        vals = value["values"]
        if not isinstance(vals, list) or not vals:
            raise SpreadError(f"{where}: key '{param}.values': expected a non-empty list, "
                              f"got {_show(vals)}")
        if param == "delay":
            if not all(isinstance(v, bool) for v in vals):
                raise SpreadError(f"{where}: key '{param}.values': expected a list of true/"
                                  f"false, got {_show(vals)}")
            values: tuple[Any, ...] = tuple(vals)
        else:
            if not all(_is_num(v) and math.isfinite(float(v)) for v in vals):
                raise SpreadError(f"{where}: key '{param}.values': expected a list of finite "
                                  f"numbers, got {_show(vals)}")
            values = tuple(float(v) for v in vals)
        w = value.get("weights", [1.0] * len(vals))
        if not isinstance(w, list) or len(w) != len(vals) or not all(
                _is_num(x) and math.isfinite(float(x)) and x >= 0 for x in w):
            raise SpreadError(f"{where}: key '{param}.weights': expected {len(vals)} finite "
                              f"numbers >= 0 (one per value), got {_show(w)}")
        if not math.fsum(w) > 0:
            raise SpreadError(f"{where}: key '{param}.weights': the weights sum to 0")
        dist = Choice(values, tuple(float(x) for x in w))
    _check_support(where, param, dist)
    return dist


def parse_spread(data: dict[str, Any], source: str) -> Spread:
    """Validate parsed spread-file ``data`` (``source`` names the file in messages).

    Parameters
    ----------
    data : dict
        The parsed TOML.
    source : str
        The file's name, for the messages.

    Returns
    -------
    Spread

    Raises
    ------
    SpreadError
        Unknown parameters or distributions, missing or unknown keys, inverted or
        negative widths, empty choices, supports outside a parameter's range, ...
    """
    if not isinstance(data, dict):
        raise SpreadError(f"{source}: expected a table of keys, got {type(data).__name__}")
    top = ("name", "description", "noise_seed")
    for key in data:
        if key not in PARAMETERS and key not in top:
            raise SpreadError(f"{source}: unknown parameter {_show(key)}; allowed: "
                              f"{', '.join((*PARAMETERS, *top))}")
    for key in ("name", "description"):
        if key in data and not isinstance(data[key], str):
            raise SpreadError(f"{source}: key {key!r}: expected a string, got "
                              f"{_show(data[key])}")
    if not any(key in data for key in (*PARAMETERS, "noise_seed")):
        raise SpreadError(f"{source}: the spread sets no parameter; give at least one of "
                          f"{', '.join(PARAMETERS)} (or noise_seed)")
    ns = data.get("noise_seed", "per-sample")
    if not ((isinstance(ns, str) and ns in _NOISE_SEED_MODES) or (
            isinstance(ns, int) and not isinstance(ns, bool) and 0 <= ns < 2**63)):
        raise SpreadError(f"{source}: key 'noise_seed': expected \"per-sample\", \"scenario\" "
                          f"or an integer in [0, 2**63), got {_show(ns)}")
    dists: list[tuple[str, Distribution]] = []
    for param in PARAMETERS:
        if param in data:
            dists.append((param, _parse_param(source, param, data[param])))
        else:
            dists.append((param, Fixed("scenario") if param == "delay" else Fixed(1.0)))
    name = data.get("name") or Path(source).stem
    return Spread(tuple(dists), ns, name, source)


def load_spread(name_or_file: str) -> Spread:
    """The built-in spread ``"default"``, or a spread TOML file.

    Parameters
    ----------
    name_or_file : str
        ``"default"`` or a path.

    Returns
    -------
    Spread

    Raises
    ------
    SpreadError
        A missing, unreadable or invalid file (one line naming it).
    """
    if name_or_file == "default":
        return parse_spread(tomllib.loads(DEFAULT_SPREAD_TOML), "<built-in default spread>")
    path = Path(name_or_file)
    if not path.exists():
        raise SpreadError(f"{name_or_file}: no such spread file (give a TOML file or "
                          "'default')")
    return parse_spread(read_toml(path, SpreadError), str(path))
