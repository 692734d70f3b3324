"""Scenario files: TOML, validated in one place.

Every problem is reported as a :class:`ScenarioError` (a ``ValueError``) whose
one-line message names the file, the key (or line) and what is allowed.  Files
are parsed with :mod:`tomllib` only, and reading a scenario never imports or runs
code.  A controller named by an entry point ``"module:factory"`` is the exception when
it runs: a command that runs it imports the module (which runs the module's code, as
running a script would) and calls the factory
(:func:`piezodob.experiments.runner.resolve_controllers` gives the order).

Schema (``[quick]`` holds the shortened values ``--quick`` uses)::

    name, kind ("tracking" | "identification"), title, description   strings
    duration                      s, > 0                 (tracking)
    controllers                   names, see registry.CONTROLLERS, or entry points
                                  "module:factory" (imported only when run)
    [reference]  kind "multisine" (default): offset_um, amplitudes_um (list),
                     omegas (list, rad/s), phases (list, rad)
                 kind "triangle": low_um, high_um, period (s), smoothing (s, the
                     turnaround time)
                 kind "steps": levels_um (list), dwell (s), rise_time (s)
    [force]      kind "switched" (default): magnitude_n, t_on, t_off (default inf),
                     rise_time
                 kind "sine": amplitude_n, frequency_hz, phase (rad), offset_n,
                     t_on, t_off
    [observer]   on                s: observer-based controllers start with it off
    [fault]      kind ("nan" | "dropout" | "stuck" | "spike"), t_start, t_end,
                 magnitude_um (spike), every (spike period in ticks)
    [windows]    name = [from, to] switch times (each skips 0.5 s after its start)
    [gains]      lam, eta1, eta2, phi, L, gamma (smc, dob-smc, mdob-smc), and
    [gains.<controller>] any declared gain of that controller
                 (piezodob.experiments.gains; overrides the flat keys)
    [model]      operators, kind ("classical" | "asymmetric"), file (model JSON)
    [plant]      the true actuator: m, c, k (Table 1 by default), hysteresis_scale
                 (Bouc-Wen gains d_p, A), creep_scale (creep weights), creep (false:
                 none)
    [plant.mode] a resonant stage (plants.piezo.SecondMode): frequency_hz, zeta,
                 mass (kg, default 0.1), sensed ("payload" by default: the sensor
                 measures the platform; or "actuator")
    [bench]      noise_nm, adc_bits, dac_bits, delay, seed, n_sub, Ts, told_delay
                 (the delay the controllers are told: default ``delay``; ``delay =
                 true, told_delay = false`` is an unannounced one-sample delay)
    [input]      v_min, v_max, cycles, period            (identification)
    [validation] reversals, rate, seed                   (identification)
    [quick]      time_scale (tracking: the duration and every switch time -- force,
                 observer, fault, windows -- are scaled by it; the reference is not:
                 a quick run is the first part of the full one), cycles, reversals
                 (identification)
    [feedforward] (tracking) shapes every controller's reference
                 (piezodob.experiments.feedforward): kind "inverse-dynamics" (the loop's
                 dynamics identified on the bench, inverted stably): method ("exact" |
                 "zpetc"), zero_radius, preview, robust, f_max_hz, realisations,
                 periods, weighting ("uniform" | "reference");
                 kind "table": file (a feedforward table, relative to the scenario's
                 folder)
"""

from __future__ import annotations

import copy
import math
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

from piezodob._io import read_text_file
from piezodob._validation import describe as _show  # one-line, bounded repr
from piezodob.errors import ScenarioError

if TYPE_CHECKING:
    from piezodob.experiments.feedforward import FeedforwardSpec
    from piezodob.plants.piezo import SecondMode

__all__ = [
    "Scenario",
    "ScenarioError",
    "apply_overrides",
    "builtin_names",
    "gains_for",
    "load_scenario",
    "mode_from",
    "parse_scenario",
    "parse_toml",
    "read_toml",
    "told_delay",
]

WINDOW_SKIP = 0.5  # s skipped after every switch (window start, run start)


_NUM = "number"
_POS = "number > 0"
_NONNEG = "number >= 0"
_INT = "integer >= 1"
_INT0 = "integer >= 0"
_BITS = "integer in [1, 64]"  # ADC/DAC resolution (sim.components.MAX_BITS)
_BOOL = "boolean"
_STR = "string"
_NUMLIST = "list of numbers"
_STRLIST = "list of strings"
_PAIR = "[from, to] pair of numbers with from < to"

_TOP = {"name": _STR, "kind": _STR, "title": _STR, "description": _STR, "duration": _POS,
        "controllers": _STRLIST}
_SECTIONS: dict[str, dict[str, str]] = {
    "reference": {"kind": _STR, "offset_um": _NUM, "amplitudes_um": _NUMLIST,
                  "omegas": _NUMLIST, "phases": _NUMLIST, "low_um": _NUM, "high_um": _NUM,
                  "period": _POS, "smoothing": _NONNEG, "levels_um": _NUMLIST,
                  "dwell": _POS, "rise_time": _NONNEG},
    "force": {"kind": _STR, "magnitude_n": _NUM, "t_on": _NONNEG, "t_off": _POS,
              "rise_time": _NONNEG, "amplitude_n": _NUM, "frequency_hz": _NONNEG,
              "phase": _NUM, "offset_n": _NUM},
    "observer": {"on": _NONNEG},
    "fault": {"kind": _STR, "t_start": _NONNEG, "t_end": _POS, "magnitude_um": _NUM,
              "every": _INT},
    "gains": {"lam": _POS, "eta1": _POS, "eta2": _NONNEG, "phi": _NONNEG, "L": _POS,
              "gamma": _POS},
    "model": {"operators": _INT, "kind": _STR, "file": _STR},
    "plant": {"m": _POS, "c": _POS, "k": _POS, "hysteresis_scale": _POS,
              "creep_scale": _NONNEG, "creep": _BOOL},
    "bench": {"noise_nm": _NONNEG, "adc_bits": _BITS, "dac_bits": _BITS, "delay": _BOOL,
              "told_delay": _BOOL, "seed": _INT0, "n_sub": _INT, "Ts": _POS},
    "input": {"v_min": _NUM, "v_max": _NUM, "cycles": _INT, "period": _POS},
    "validation": {"reversals": _INT, "rate": _POS, "seed": _INT0},
    "quick": {"time_scale": _POS, "cycles": _INT, "reversals": _INT},
    "feedforward": {"kind": _STR, "file": _STR, "method": _STR, "zero_radius": _POS,
                    "preview": _INT0, "robust": _BOOL, "f_max_hz": _POS,
                    "realisations": _INT, "periods": _INT, "weighting": _STR},
    "windows": {},  # free names, each a pair
}
#: ``[plant.mode]``: the resonant stage's payload mode (required, optional keys)
_MODE_KEYS = {"frequency_hz": _POS, "zeta": _POS, "mass": _POS, "sensed": _STR}
_MODE_REQUIRED = ("frequency_hz", "zeta")
_MODE_SENSED = ("payload", "actuator")
_KINDS = ("tracking", "identification")
#: a scenario name: it becomes a file name under --out, so no separators, no "..", no
#: leading dot
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")
_MODEL_KINDS = ("classical", "asymmetric")


#: Physical magnitude limits of numeric keys: ``|value| <= limit`` (lists element-wise).
#: Far beyond any piezo bench (1 m of travel, 1 MN, 10 kV, a year), they keep absurd
#: values from overflowing float64 inside the run.
_PHYSICAL: dict[str, tuple[float, str]] = {
    **{f"reference.{k}": (1e6, "um (1 m)") for k in ("offset_um", "amplitudes_um",
                                                      "low_um", "high_um", "levels_um")},
    "reference.omegas": (1e6, "rad/s"), "reference.phases": (1e6, "rad"),
    **{f"force.{k}": (1e6, "N") for k in ("magnitude_n", "amplitude_n", "offset_n")},
    "force.frequency_hz": (1e6, "Hz"), "force.phase": (1e6, "rad"),
    "fault.magnitude_um": (1e6, "um (1 m)"),
    "plant.m": (1e6, "kg"), "plant.c": (1e12, "N s/m"), "plant.k": (1e12, "N/m"),
    "plant.hysteresis_scale": (1e3, ""), "plant.creep_scale": (1e3, ""),
    "bench.noise_nm": (1e9, "nm (1 m)"), "bench.Ts": (1.0, "s"),
    "plant.mode.frequency_hz": (1e6, "Hz"), "plant.mode.zeta": (1e3, ""),
    "plant.mode.mass": (1e6, "kg"),
    "input.v_min": (1e4, "V"), "input.v_max": (1e4, "V"),
    "validation.rate": (1e6, "V/s"),
    **{k: (3.2e7, "s (a year)") for k in ("duration", "reference.period", "reference.dwell",
                                           "reference.smoothing", "reference.rise_time",
                                           "force.t_on", "force.rise_time", "fault.t_start",
                                           "fault.t_end", "observer.on", "input.period")},
}


def _is_num(v: object) -> bool:
    """A real number that is not NaN and fits a float (TOML integers are unbounded)."""
    if not isinstance(v, int | float) or isinstance(v, bool):
        return False
    try:
        return not math.isnan(float(v))
    except OverflowError:  # an integer beyond the float range
        return False


def _check(where: str, key: str, value: Any, rule: str) -> Any:
    bad = False
    if rule in (_NUM, _POS, _NONNEG):
        bad = not _is_num(value) or (rule == _POS and not value > 0) or (
            rule == _NONNEG and not value >= 0)
        if not bad and math.isinf(float(value)) and key != "t_off":
            bad = True
    elif rule in (_INT, _INT0, _BITS):
        bad = not isinstance(value, int) or isinstance(value, bool) or value < (
            0 if rule == _INT0 else 1) or (rule == _BITS and value > 64)
    elif rule == _BOOL:
        bad = not isinstance(value, bool)
    elif rule == _STR:
        bad = not isinstance(value, str) or not value
    elif rule == _NUMLIST:
        bad = not isinstance(value, list) or not value or not all(
            _is_num(x) and math.isfinite(x) for x in value)
    elif rule == _STRLIST:
        bad = not isinstance(value, list) or not value or not all(
            isinstance(x, str) for x in value)
    elif rule == _PAIR:
        bad = not (isinstance(value, list) and len(value) == 2 and all(
            _is_num(x) and math.isfinite(x) for x in value) and value[0] < value[1])
    if bad:
        article = "an" if rule[0] in "aeiou" else "a"
        raise ScenarioError(f"{where}: key {key!r}: expected {article} {rule}, "
                            f"got {_show(value)}")
    limit = _PHYSICAL.get(key)
    if limit is not None:
        for x in value if isinstance(value, list) else [value]:
            if abs(float(x)) > limit[0]:
                raise ScenarioError(f"{where}: key {key!r}: {_show(x)} is not physical for a "
                                    f"piezo bench; allowed |value| <= {limit[0]:g} "
                                    f"{limit[1]}".rstrip())
    return value


@dataclass(frozen=True)
class Scenario:
    """A validated scenario: its raw tables and where it came from.

    Attributes
    ----------
    data : dict
        The scenario's tables as parsed from TOML (validated).
    source : str
        Where it came from, for messages (a path, or ``<built-in NAME>.toml``).
    folder : pathlib.Path or None
        The folder of its file (searched for its entry-point controllers' modules, see
        :func:`piezodob.experiments.runner.resolve_controllers`); ``None`` for a
        built-in or in-memory scenario."""

    data: dict[str, Any]
    source: str
    folder: Path | None = None

    @property
    def name(self) -> str:
        """Scenario name."""
        return self.data["name"]

    @property
    def kind(self) -> str:
        """``"tracking"`` or ``"identification"``."""
        return self.data["kind"]

    @property
    def feedforward(self) -> FeedforwardSpec | None:
        """The ``[feedforward]`` table as a validated spec (``None`` without one)."""
        from piezodob.experiments.feedforward import spec_from

        return spec_from(self.data, self.source, self.folder)

    def section(self, name: str) -> dict[str, Any]:
        """A table (empty if absent)."""
        return self.data.get(name, {})

    def timed(self, quick: bool) -> dict[str, Any]:
        """The data with ``--quick`` applied (times scaled, counts replaced)."""
        d = copy.deepcopy(self.data)
        if not quick:
            return d
        q = d.get("quick", {})
        if self.kind == "identification":
            for key, sec in (("cycles", "input"), ("reversals", "validation")):
                if key in q:
                    d.setdefault(sec, {})[key] = q[key]
            return d
        s = q.get("time_scale", 1.0)
        d["duration"] = d["duration"] * s
        for key in ("t_on", "t_off", "rise_time"):
            if key in d.get("force", {}):
                d["force"][key] = d["force"][key] * s
        if "on" in d.get("observer", {}):
            d["observer"]["on"] *= s
        for key in ("t_start", "t_end"):
            if key in d.get("fault", {}):
                d["fault"][key] *= s
        for name, (a, b) in d.get("windows", {}).items():
            d["windows"][name] = [a * s, b * s]
        return d


#: kind -> (required keys, optional keys) of [reference] and [force]
_KindKeys = dict[str, tuple[tuple[str, ...], tuple[str, ...]]]
_REFERENCE_KINDS: _KindKeys = {
    "multisine": (("offset_um", "amplitudes_um", "omegas"), ("phases",)),
    "triangle": (("low_um", "high_um", "period"), ("smoothing",)),
    "steps": (("levels_um", "dwell"), ("rise_time",)),
}
_FORCE_KINDS: _KindKeys = {
    "switched": (("magnitude_n", "t_on"), ("t_off", "rise_time")),
    "sine": (("amplitude_n", "frequency_hz"), ("phase", "offset_n", "t_on", "t_off")),
}


def _check_kind_keys(source: str, section: str, table: dict[str, Any],
                     kinds: _KindKeys) -> None:
    """A table with a ``kind`` (the first of ``kinds`` by default): the kind is known,
    its required keys are present and no other kind's keys are given."""
    kind = table.get("kind", next(iter(kinds)))
    if kind not in kinds:
        raise ScenarioError(f"{source}: key '{section}.kind': expected one of "
                            f"{', '.join(kinds)}; got {_show(kind)}")
    required, optional = kinds[kind]
    for key in required:
        if key not in table:
            raise ScenarioError(f"{source}: missing key '{section}.{key}' ({section} kind "
                                f"{kind!r})")
    for key in table:
        if key != "kind" and key not in required and key not in optional:
            raise ScenarioError(f"{source}: key '{section}.{key}' does not apply to "
                                f"{section} kind {kind!r}; its keys: "
                                f"{', '.join((*required, *optional))}")


def _check_gain_table(source: str, controller: str, table: dict[str, Any]) -> None:
    """A ``[gains.<controller>]`` table: a known controller and its declared gains."""
    from piezodob.experiments.gains import check_gain_table
    from piezodob.experiments.registry import is_entry_point

    if is_entry_point(controller):  # its factory's own keyword arguments: numbers
        for key, v in table.items():
            if not (_is_num(v) and math.isfinite(float(v))):
                raise ScenarioError(f"{source}: [gains.\"{controller}\"]: gain {key!r}: "
                                    f"expected a finite number, got {_show(v)}")
        return
    check_gain_table(source, controller, table)


def gains_for(data: Mapping[str, Any], controller: str) -> dict[str, float]:
    """The gains a (validated) scenario gives ``controller``: the flat ``[gains]`` keys
    that it declares (sliding-mode controllers only), overridden by its
    ``[gains.<controller>]`` table.

    Parameters
    ----------
    data : mapping
        The validated tables of a scenario (:attr:`Scenario.data`).
    controller : str
        A controller name of the registry, or an entry point (whose table is its
        factory's keyword arguments, taken as they are).

    Raises
    ------
    ParameterError
        For a built-in name with no declared gains.
    """
    from piezodob.experiments.gains import FLAT_GAIN_CONTROLLERS, gain_specs
    from piezodob.experiments.registry import is_entry_point

    section = data.get("gains", {}) or {}
    if is_entry_point(controller):  # its own gains: whatever its factory takes
        table = section.get(controller)
        return {k: float(v) for k, v in table.items()} if isinstance(table, Mapping) else {}
    names = {s.name for s in gain_specs(controller)}
    out: dict[str, float] = {}
    if controller in FLAT_GAIN_CONTROLLERS:
        out.update({k: float(v) for k, v in section.items()
                    if not isinstance(v, Mapping) and k in names})
    table = section.get(controller)
    if isinstance(table, Mapping):
        out.update({k: float(v) for k, v in table.items()})
    return out


def _check_mode_table(source: str, table: object) -> None:
    """A ``[plant.mode]`` table: its keys, the required ones, a known sensed point and a
    mode the plant accepts (:class:`~piezodob.plants.piezo.SecondMode`)."""
    from piezodob.errors import ParameterError

    if not isinstance(table, dict):
        raise ScenarioError(f"{source}: key 'plant.mode': expected a table [plant.mode] "
                            f"with {', '.join(_MODE_KEYS)}, got {_show(table)}")
    for sub, v in table.items():
        rule = _MODE_KEYS.get(sub)
        if rule is None:
            raise ScenarioError(f"{source}: unknown key {_show(f'plant.mode.{sub}')}; allowed "
                                f"in [plant.mode]: {', '.join(_MODE_KEYS)}")
        _check(source, f"plant.mode.{sub}", v, rule)
    for key in _MODE_REQUIRED:
        if key not in table:
            raise ScenarioError(f"{source}: missing key 'plant.mode.{key}' (a [plant.mode] "
                                f"needs {' and '.join(_MODE_REQUIRED)})")
    sensed = table.get("sensed", "payload")
    if sensed not in _MODE_SENSED:
        raise ScenarioError(f"{source}: key 'plant.mode.sensed': expected one of "
                            f"{', '.join(_MODE_SENSED)}, got {_show(sensed)}")
    try:
        mode_from(table)
    except ParameterError as exc:
        raise ScenarioError(f"{source}: [plant.mode]: {exc}") from None


def mode_from(table: dict[str, Any]) -> SecondMode:
    """The :class:`~piezodob.plants.piezo.SecondMode` of a validated ``[plant.mode]``
    table (``sensed`` "payload" and ``mass`` 0.1 kg by default)."""
    from piezodob.plants.piezo import SecondMode

    return SecondMode(mass=table.get("mass", 0.1), frequency_hz=table["frequency_hz"],
                      damping_ratio=table["zeta"], sensed=table.get("sensed", "payload"))


def _check_controllers_build(source: str, data: dict[str, Any]) -> None:
    """Build every controller of a tracking scenario with its gains on a probe model, so
    that a gain the constructor rejects (``L * Ts >= 1``, an infeasible bandwidth) is
    refused when the scenario is read, before any identification or simulation."""
    from piezodob.errors import ParameterError, PiezodobTypeError
    from piezodob.experiments.bench import DEFAULT_TS
    from piezodob.experiments.registry import build_controller, is_entry_point, probe_model
    from piezodob.sim.loop import check_period

    bench = data.get("bench", {})
    Ts = bench.get("Ts", DEFAULT_TS)
    try:  # the loop's range first: a controller designed at 1e-9 s fails obscurely
        check_period("bench.Ts", Ts)
    except (ParameterError, PiezodobTypeError) as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    for name in data["controllers"]:
        if is_entry_point(name):  # the user's code: run only by a command that uses it
            continue
        try:
            build_controller(name, probe_model(), Ts=Ts, delay=int(told_delay(data)),
                             observer_on=data.get("observer", {}).get("on", 0.0),
                             gains=gains_for(data, name))
        except (ParameterError, PiezodobTypeError) as exc:
            raise ScenarioError(f"{source}: controller {name!r} with its gains (Ts = {Ts:g} "
                                f"s): {exc}") from None


def parse_scenario(data: dict[str, Any], source: str,
                   folder: str | Path | None = None) -> Scenario:
    """Validate parsed TOML ``data`` (``source`` names the file in messages).

    Nothing is imported or run: an entry-point controller (``"module:factory"``) is
    only checked for its form here; it is imported when a command runs it
    (:func:`piezodob.experiments.runner.resolve_controllers`).

    Parameters
    ----------
    data : dict
        The parsed tables.
    source : str
        Where they came from (a path; ``<...>`` for an in-memory or built-in one).
    folder : path-like, optional
        The folder of the scenario's file (:attr:`Scenario.folder`); default the
        parent of ``source`` when it is a path, ``None`` for ``<...>``."""
    from piezodob.experiments.registry import CONTROLLERS, is_entry_point

    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: expected a table of keys, got {type(data).__name__}")
    for key, value in data.items():
        if key in _SECTIONS:
            if not isinstance(value, dict):
                raise ScenarioError(f"{source}: key {key!r}: expected a table [{key}]")
            for sub, v in value.items():
                if key == "gains" and isinstance(v, dict):
                    _check_gain_table(source, sub, v)
                    continue
                if key == "plant" and sub == "mode":
                    _check_mode_table(source, v)
                    continue
                rule = _PAIR if key == "windows" else _SECTIONS[key].get(sub)
                if rule is None:
                    raise ScenarioError(
                        f"{source}: unknown key {_show(f'{key}.{sub}')}; allowed in [{key}]: "
                        f"{', '.join(sorted(_SECTIONS[key]))}")
                _check(source, f"{key}.{sub}", v, rule)
        elif key in _TOP:
            _check(source, key, value, _TOP[key])
        else:
            raise ScenarioError(
                f"{source}: unknown key {_show(key)}; allowed: "
                f"{', '.join(sorted([*_TOP, *_SECTIONS]))}")
    for key in ("name", "kind"):
        if key not in data:
            raise ScenarioError(f"{source}: missing key '{key}'")
    if not isinstance(data["name"], str) or not _NAME.fullmatch(data["name"]):
        raise ScenarioError(f"{source}: key 'name': expected 1 to 64 characters of letters, "
                            f"digits, '_', '-' and '.' starting with a letter or digit (it "
                            f"names the output files), got {_show(data['name'])}")
    if data["kind"] not in _KINDS:
        raise ScenarioError(f"{source}: key 'kind': expected one of {_KINDS}, "
                            f"got {_show(data['kind'])}")
    mk = data.get("model", {}).get("kind")
    if mk is not None and mk not in _MODEL_KINDS:
        raise ScenarioError(f"{source}: key 'model.kind': expected one of {_MODEL_KINDS}, "
                            f"got {_show(mk)}")
    if data["kind"] == "tracking":
        for key in ("duration", "controllers", "reference"):
            if key not in data:
                raise ScenarioError(f"{source}: missing key '{key}' (tracking scenario)")
        if not data["duration"] > WINDOW_SKIP:
            raise ScenarioError(f"{source}: key 'duration': must be > {WINDOW_SKIP} s (the "
                                f"metrics skip the first {WINDOW_SKIP} s), got "
                                f"{_show(data['duration'])}")
        _check_kind_keys(source, "reference", data["reference"], _REFERENCE_KINDS)
        ref = data["reference"]
        if ref.get("kind", "multisine") == "multisine":
            for key in ("amplitudes_um", "phases"):
                if key in ref and len(ref[key]) != len(ref["omegas"]):
                    raise ScenarioError(f"{source}: keys 'reference.{key}' and "
                                        "'reference.omegas' must have the same length")
        elif ref["kind"] == "triangle":
            if not ref["low_um"] < ref["high_um"]:
                raise ScenarioError(f"{source}: key 'reference.low_um' must be < "
                                    "reference.high_um")
            if ref.get("smoothing", 0.0) > ref["period"] / 2:
                raise ScenarioError(f"{source}: key 'reference.smoothing' must be <= "
                                    "reference.period / 2")
        elif ref.get("rise_time", 0.0) > ref["dwell"]:
            raise ScenarioError(f"{source}: key 'reference.rise_time' must be <= "
                                "reference.dwell")
        for i, name in enumerate(data["controllers"]):
            if not is_entry_point(name) and name not in CONTROLLERS:
                raise ScenarioError(f"{source}: key 'controllers[{i}]': unknown controller "
                                    f"{_show(name)}; known: {', '.join(CONTROLLERS)} (or an "
                                    "entry point 'package.module:factory')")
        f = data.get("force")
        if f is not None:
            _check_kind_keys(source, "force", f, _FORCE_KINDS)
            if f.get("t_off", math.inf) <= f.get("t_on", 0.0):
                raise ScenarioError(f"{source}: key 'force.t_off' must be > force.t_on")
        _check_controllers_build(source, data)
        fl = data.get("fault")
        if fl is not None:
            for key in ("kind", "t_start", "t_end"):
                if key not in fl:
                    raise ScenarioError(f"{source}: missing key 'fault.{key}'")
            if fl["kind"] not in ("nan", "dropout", "stuck", "spike"):
                raise ScenarioError(f"{source}: key 'fault.kind': expected one of nan, "
                                    f"dropout, stuck, spike; got {fl['kind']!r}")
            if fl["t_end"] <= fl["t_start"]:
                raise ScenarioError(f"{source}: key 'fault.t_end' must be > fault.t_start")
    else:
        inp = data.get("input", {})
        if inp.get("v_min", -20.0) >= inp.get("v_max", 120.0):
            raise ScenarioError(f"{source}: key 'input.v_min' must be < input.v_max")
    if folder is None and not source.startswith("<"):
        folder = Path(source).resolve().parent
    if "feedforward" in data:  # into its frozen spec once here, so that errors show now
        from piezodob.experiments.feedforward import spec_from

        if data["kind"] != "tracking":
            raise ScenarioError(f"{source}: table [feedforward] applies to tracking "
                                "scenarios only")
        spec_from(data, source, None if folder is None else Path(folder))
    return Scenario(data, source, None if folder is None else Path(folder))


def told_delay(data: dict[str, Any]) -> bool:
    """The computation delay a scenario's controllers are told: ``[bench] told_delay``,
    default the delay the bench applies (``[bench] delay``, default false)."""
    bench = data.get("bench", {})
    return bool(bench.get("told_delay", bench.get("delay", False)))


def builtin_names() -> list[str]:
    """Names of the scenarios shipped with the package."""
    files = resources.files("piezodob.experiments") / "scenarios"
    return sorted(p.name[:-5] for p in files.iterdir() if p.name.endswith(".toml"))


#: largest TOML file read (scenarios, gains, variants, spreads) [bytes]
MAX_TOML_BYTES = 16 * 1024 * 1024


def parse_toml(text: str, source: str, error: type[Exception]) -> dict[str, Any]:
    """Parse TOML ``text``; every problem is an ``error`` with a one-line message that
    names ``source`` (a UTF-8 byte-order mark is allowed, as in CSV and JSON)."""
    try:
        return tomllib.loads(text.removeprefix("\ufeff"))
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{source}: {exc}") from None
    except ValueError as exc:  # e.g. an integer with more than 4300 digits
        raise error(f"{source}: invalid value: {str(exc).split(':')[0]}") from None
    except RecursionError:
        raise error(f"{source}: arrays or inline tables nested too deeply") from None


def read_toml(path: str | Path, error: type[Exception]) -> dict[str, Any]:
    """A TOML file (a regular file of at most :data:`MAX_TOML_BYTES`), parsed by
    :func:`parse_toml`."""
    return parse_toml(read_text_file(path, error, max_bytes=MAX_TOML_BYTES), str(path),
                      error)


def load_scenario(name_or_file: str) -> Scenario:
    """Load a built-in scenario by name, or a TOML file by path.

    Parameters
    ----------
    name_or_file : str
        A built-in scenario's name (``piezodob scenarios`` lists them) or a path."""
    path = Path(name_or_file)
    if name_or_file in builtin_names():
        res = resources.files("piezodob.experiments") / "scenarios" / f"{name_or_file}.toml"
        text, source = res.read_text(encoding="utf-8"), f"<built-in {name_or_file}>.toml"
    elif path.suffix == ".toml" or path.exists():
        if not path.is_file():
            raise ScenarioError(f"{name_or_file}: no such scenario file")
        text = read_text_file(path, ScenarioError, max_bytes=MAX_TOML_BYTES)
        source = str(path)
    else:
        raise ScenarioError(f"unknown scenario {name_or_file!r}; built-in: "
                            f"{', '.join(builtin_names())} (or give a .toml file)")
    data = parse_toml(text, source, ScenarioError)
    if not data:
        raise ScenarioError(f"{source}: empty scenario file")
    return parse_scenario(data, source)


def _parse_value(text: str) -> object:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except (ValueError, RecursionError):  # TOMLDecodeError, too many digits, too deep
        return text  # a bare string


def _rule_of(parts: list[str]) -> str | None:
    """The validation rule of a key path (None if unknown)."""
    if len(parts) == 1:
        return _TOP.get(parts[0])
    if len(parts) == 2:
        return _SECTIONS.get(parts[0], {}).get(parts[1])
    if len(parts) == 3 and parts[:2] == ["plant", "mode"]:
        return _MODE_KEYS.get(parts[2])
    return None


def apply_overrides(scenario: Scenario, settings: list[str]) -> Scenario:
    """Apply ``--set key=value`` overrides (``key`` may be ``section.key``); the result
    is validated like a file."""
    data = copy.deepcopy(scenario.data)
    for item in settings:
        if not isinstance(item, str):
            raise ScenarioError(f"--set {_show(item)}: expected a 'key=value' string")
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise ScenarioError(f"--set {item!r}: expected key=value (e.g. force.magnitude_n=5)")
        value = _parse_value(text.strip())
        parts = key.strip().split(".")
        if _rule_of(parts) == _STR and not isinstance(value, str):
            value = text.strip()  # e.g. fault.kind=nan: the word, not the float
        if len(parts) > 3 or (len(parts) == 3 and parts[0] != "gains"
                              and parts[:2] != ["plant", "mode"]):
            raise ScenarioError(f"--set {item!r}: key must be 'name', 'section.name', "
                                "'gains.<controller>.name' or 'plant.mode.name'")
        if len(parts) == 3 and parts[0] == "plant":
            sec = data.setdefault("plant", {})
            if not isinstance(sec, dict) or not isinstance(sec.setdefault("mode", {}), dict):
                raise ScenarioError(f"--set {item!r}: 'plant.mode' is not a table")
            sec["mode"][parts[2]] = value
        elif len(parts) == 3:
            sec = data.setdefault("gains", {})
            if not isinstance(sec, dict):
                raise ScenarioError(f"--set {item!r}: 'gains' is not a table")
            table = sec.setdefault(parts[1], {})
            if not isinstance(table, dict):
                raise ScenarioError(f"--set {item!r}: 'gains.{parts[1]}' is not a table")
            table[parts[2]] = value
        elif len(parts) == 2:
            sec = data.setdefault(parts[0], {})
            if not isinstance(sec, dict):
                raise ScenarioError(f"--set {item!r}: '{parts[0]}' is not a table")
            sec[parts[1]] = value
        else:
            data[parts[0]] = value
    return parse_scenario(data, f"{scenario.source} (with --set)", scenario.folder)
