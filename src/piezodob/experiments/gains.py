"""The tunable gains of every built-in controller, declared once.

Each controller name of :mod:`piezodob.experiments.registry` declares its gains as
:class:`GainSpec` rows: the keyword the builder takes, the search bounds a tuner uses,
whether the search is logarithmic, the unit and a one-line meaning.  Scenario files
give gains per controller in ``[gains.<controller>]`` tables; the flat ``[gains]`` keys
of earlier versions (``lam, eta1, eta2, phi, L, gamma``) still apply to the three
sliding-mode controllers ``smc``, ``dob-smc`` and ``mdob-smc``.

The bounds are *search* bounds: a tuner never leaves them.  What a scenario, ``--set``
or ``export-c`` accepts is the *physical range*, the search range widened
:data:`PHYSICAL_MARGIN` times each way (:meth:`GainSpec.physical_range`), checked in
one place, :func:`check_gains`; inside it the controller's own constructor validates
the combination (``L * Ts < 1``, a feasible bandwidth).

This module imports neither the scenario parser nor the controller registry: the
dependency is one way, :mod:`~piezodob.experiments.registry` builds controllers with
gains checked here and :mod:`~piezodob.experiments.config` validates a scenario's
``[gains]`` with :func:`check_gain_table`, the one check of a ``[gains.<controller>]``
table (of a scenario, a gains file, ``--gains``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from piezodob._validation import describe as _show
from piezodob.errors import ParameterError, ScenarioError

__all__ = [
    "FLAT_GAIN_CONTROLLERS",
    "PHYSICAL_MARGIN",
    "GainSpec",
    "check_gain_table",
    "check_gains",
    "declared_controllers",
    "gain_specs",
    "register_gains",
    "with_gain_tables",
]


#: how far a gain may lie beyond the tuner's search range, either way: a factor of 1000
#: covers every stage the method is for; what lies beyond it (1e308, 5e-324) is a typo,
#: or an overflow in a single-precision target's arithmetic
PHYSICAL_MARGIN = 1e3


@dataclass(frozen=True)
class GainSpec:
    """One tunable gain of a controller.

    Parameters
    ----------
    name : str
        Keyword of the controller builder (and key in ``[gains.<controller>]``).
    lo, hi : float
        Search bounds, ``lo < hi`` (``lo > 0`` when ``log``).
    log : bool
        Search ``log(gain)`` uniformly (gains that matter by their order of magnitude).
    unit : str
        SI unit, for tables.
    doc : str
        One-line meaning.
    """

    name: str
    lo: float
    hi: float
    log: bool
    unit: str
    doc: str

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lo) and math.isfinite(self.hi) and self.lo < self.hi):
            raise ParameterError(f"gain {self.name!r}: bounds must be finite with lo < hi, "
                                 f"got [{self.lo!r}, {self.hi!r}]")
        if self.log and not self.lo > 0.0:
            raise ParameterError(f"gain {self.name!r}: a log-scaled gain needs lo > 0, "
                                 f"got {self.lo!r}")

    def physical_range(self) -> tuple[float, float]:
        """The values accepted from a user: the search range widened
        :data:`PHYSICAL_MARGIN` times each way (a range that starts at or below 0 keeps
        its lower bound: such a gain may be 0, or negative where ``lo`` is)."""
        lo = self.lo / PHYSICAL_MARGIN if self.lo > 0.0 else self.lo * PHYSICAL_MARGIN
        return lo, self.hi * PHYSICAL_MARGIN


def _g(name: str, lo: float, hi: float, log: bool, unit: str, doc: str) -> GainSpec:
    return GainSpec(name, lo, hi, log, unit, doc)


_SMC_COMMON = (
    _g("lam", 10.0, 1500.0, True, "1/s", "sliding-surface slope lambda (error decay)"),
    _g("eta1", 50.0, 2.0e5, True, "N s/m", "proportional reaching gain"),
    _g("L", 1.0, 900.0, True, "1/s", "disturbance-observer gain"),
    _g("vel_hz", 5.0, 450.0, True, "Hz", "cut-off of the filtered-difference velocity"),
    _g("preview", 0.0, 2.0e-3, False, "s", "reference preview tau"),
)
_SWITCHING = (
    _g("eta2", 0.0, 20.0, False, "N", "switching gain"),
    _g("phi", 1.0e-5, 1.0e-1, True, "m/s", "boundary layer of sat(S/phi)"),
)

_SMC1_ETA1 = _g("eta1", 3.0e4, 1.0e7, True, "N/m", "reaching gain of the first-order surface")
_SMC1_L = _g("L", 10.0, 2500.0, True, "1/s", "disturbance-observer gain")
_SWITCHING1 = (
    _g("eta2", 0.0, 0.2, False, "N", "switching gain"),
    _g("phi", 1.0e-9, 1.0e-5, True, "m", "boundary layer of sat(S/phi)"),
)

#: name -> declared gains (the registry's controllers; further ones are added with
#: :func:`register_gains` by the modules that define them)
_SPECS: dict[str, tuple[GainSpec, ...]] = {
    "ff": (),
    "pid-ff": (
        _g("kp", 0.05, 200.0, True, "m/m", "proportional gain"),
        _g("ki", 1.0, 1.0e5, True, "1/s", "integral gain"),
        _g("kd", 0.0, 0.05, False, "s", "derivative gain"),
        _g("tau_d", 0.0, 0.01, False, "s", "derivative filter time constant"),
    ),
    "smc": (*_SMC_COMMON[:2], *_SMC_COMMON[3:], *_SWITCHING),
    "dob-smc": (*_SMC_COMMON, *_SWITCHING),
    "mdob-smc": (*_SMC_COMMON,
                 _g("gamma", 1.0e-3, 1.0e7, True, "N/m", "sliding-surface feedback of the "
                    "modified observer")),
    "adrc-ff": (
        _g("omega_c", 10.0, 1500.0, True, "rad/s", "controller bandwidth"),
        _g("omega_o", 20.0, 3000.0, True, "rad/s", "observer bandwidth"),
    ),
    "adrc1-ff": (
        _g("omega_c", 50.0, 1200.0, True, "rad/s", "controller bandwidth (error pole)"),
        _g("omega_o", 50.0, 2500.0, True, "rad/s", "observer bandwidth"),
    ),
    "smc1": (_SMC1_ETA1, *_SWITCHING1),
    "dob-smc1": (_SMC1_ETA1, _SMC1_L, *_SWITCHING1),
    "mdob-smc1": (_SMC1_ETA1, _SMC1_L,
                  _g("gamma", 1.0e3, 1.0e9, True, "N/(m s)", "sliding-surface feedback of the "
                     "modified observer")),
}

#: controllers the flat ``[gains]`` keys of a scenario apply to
FLAT_GAIN_CONTROLLERS = ("smc", "dob-smc", "mdob-smc")


def register_gains(controller: str, specs: tuple[GainSpec, ...]) -> None:
    """Declare the gains of a controller name (idempotent for equal declarations).

    Raises
    ------
    ParameterError
        If ``controller`` is declared already with other gains.
    """
    old = _SPECS.get(controller)
    if old is not None and old != specs:
        raise ParameterError(f"controller {controller!r} declares its gains already")
    _SPECS[controller] = tuple(specs)


def gain_specs(controller: str) -> tuple[GainSpec, ...]:
    """The declared gains of ``controller``.

    Raises
    ------
    ParameterError
        For a controller name with no declaration.
    """
    try:
        return _SPECS[controller]
    except KeyError:
        raise ParameterError(f"unknown controller {_show(controller)}; known: "
                             f"{', '.join(_SPECS)}") from None


def _finite(value: float) -> bool:
    try:
        return math.isfinite(float(value))
    except OverflowError:  # an integer beyond the float range
        return False


def check_gains(controller: str, gains: Mapping[str, Any], where: str) -> dict[str, float]:
    """Validate ``gains`` for ``controller``: known names, finite real numbers, positive
    for the log-scaled gains, non-negative where the search bounds are, and within the
    physical range (:meth:`GainSpec.physical_range`).

    ``where`` names the source in messages (a file and table, a command-line flag).

    Raises
    ------
    ParameterError
        Naming the key and what is allowed.
    """
    specs = {s.name: s for s in gain_specs(controller)}
    if not isinstance(gains, Mapping):
        raise ScenarioError(f"{where}: expected a table of gains, got {_show(gains)}")
    out: dict[str, float] = {}
    for key, value in gains.items():
        if key not in specs:
            allowed = ", ".join(specs) or "none"
            raise ScenarioError(f"{where}: unknown gain {_show(key)} for {controller}; "
                                f"allowed: {allowed}")
        if isinstance(value, bool) or not isinstance(value, int | float) or not (
                _finite(value)):
            raise ScenarioError(f"{where}: gain {key!r}: expected a finite number, got "
                                f"{_show(value)}")
        v, spec = float(value), specs[key]
        if spec.log and not v > 0.0:  # a gain searched in log scale is a positive one
            raise ScenarioError(f"{where}: gain {key!r} must be > 0 ({spec.doc}), got "
                                f"{_show(value)}")
        if spec.lo >= 0.0 and v < 0.0:
            raise ScenarioError(f"{where}: gain {key!r} must be >= 0 ({spec.doc}), got "
                                f"{_show(value)}")
        lo, hi = spec.physical_range()
        if not lo <= v <= hi:
            raise ScenarioError(
                f"{where}: gain {key!r} = {v:g} {spec.unit} is outside its physical range "
                f"[{lo:g}, {hi:g}] ({spec.doc}; the search range [{spec.lo:g}, {spec.hi:g}] "
                f"widened {PHYSICAL_MARGIN:g}x each way)")
        out[key] = v
    return out


def declared_controllers() -> tuple[str, ...]:
    """The controller names whose gains are declared (the registry's built-in ones), in
    the registry's order."""
    return tuple(_SPECS)


def check_gain_table(source: str, controller: str, table: object) -> dict[str, float]:
    """Validate one ``[gains.<controller>]`` table of a scenario, a gains file or
    ``--gains``: a controller whose gains are declared, a table, and its gains
    (:func:`check_gains`).  The one check of such a table.

    ``source`` names the file in messages.

    Raises
    ------
    ScenarioError
        Naming the table, the key and what is allowed.
    """
    if controller not in _SPECS:
        raise ScenarioError(f"{source}: table [gains.{controller}]: unknown controller "
                            f"{_show(controller)}; known: {', '.join(_SPECS)}")
    if not isinstance(table, Mapping):
        raise ScenarioError(f"{source}: key 'gains.{controller}': expected a table of gains")
    return check_gains(controller, table, f"{source}: [gains.{controller}]")


def with_gain_tables(data: Mapping[str, Any],
                     tables: Mapping[str, Mapping[str, float]]) -> dict[str, Any]:
    """A deep copy of scenario ``data`` whose ``[gains.<controller>]`` tables have
    ``tables`` over them (each gain given replaces the scenario's, the others stay)."""
    import copy

    out = copy.deepcopy(dict(data))
    sec = out.setdefault("gains", {})
    for c, g in tables.items():
        old = sec.get(c)
        sec[c] = {**(old if isinstance(old, Mapping) else {}), **g}
    return out
