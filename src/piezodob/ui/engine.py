"""What the tuning page computes: a short closed loop and the loop's Bode plot and margins.

A :class:`TuningEngine` keeps one :class:`~piezodob.studies.evaluate.TrackingSetup` per
scenario (the identified model, the bench, the reference; built once, on first use)
and answers :meth:`TuningEngine.evaluate`: the controller with the page's gains run for
a short window of the scenario (:data:`WINDOW_SKIP` plus ``window`` seconds, the same
engine and tick functions as ``simulate``), and the loop ``L(z)`` broken at the plant
input on the scenario's nominal linear plant (:func:`bode_margins`).

The loop is the one :mod:`piezodob.control.margins` defines: the controller linearised
from its compiled kernel (:func:`~piezodob.control.margins.linearize`), the plant held
by a ZOH (:func:`~piezodob.control.margins.plant_zoh`), the bench's computation delay
``z^-d``.  The margins are :func:`~piezodob.control.margins.margins_on` on the grid
the page plots: the crossovers it brackets, refined on the exact response, with the
closed loop's eigenvalues deciding stability -- the same computation as
:func:`~piezodob.control.margins.loop_margins`, on a coarser grid.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from piezodob.control.margins import linearize, margin_grid, margins_on
from piezodob.errors import ParameterError, ScenarioError
from piezodob.experiments.config import WINDOW_SKIP, builtin_names, load_scenario
from piezodob.experiments.gains import check_gains, gain_specs
from piezodob.studies.evaluate import TrackingSetup

__all__ = ["MAX_WINDOW", "BodeData", "TuningEngine", "bode_margins", "gains_toml",
           "tracking_scenarios"]

#: the longest window a page may ask for [s] (beyond the start skip)
MAX_WINDOW = 10.0
#: frequencies of the page's Bode plot (log-spaced, 0.1 rad/s to Nyquist)
N_FREQ = 400
#: the most points of a time series sent to the page (longer windows are decimated)
MAX_POINTS = 800


def tracking_scenarios() -> list[str]:
    """The built-in scenarios the page offers: the tracking ones."""
    out = []
    for name in builtin_names():
        sc = load_scenario(name)
        if sc.kind == "tracking" and "feedforward" not in sc.data:
            out.append(name)
    return out


@dataclass(frozen=True)
class BodeData:
    """The page's Bode plot and margins of one loop.

    Attributes
    ----------
    freq_hz : ndarray
        Frequencies [Hz].
    mag_db : ndarray
        ``20 log10 |L|``.
    phase_deg : ndarray
        Unwrapped phase of ``L`` [deg].
    phase_margin_deg, crossover_hz : float
        Smallest phase margin over the gain crossovers and its frequency (``inf`` and
        ``nan`` without a crossover).
    gain_margin_db : float
        Smallest ``-20 log10 |L|`` at the phase crossovers (``inf`` if none).
    delay_margin_samples : float
        Smallest ``(PM mod 360 deg) / omega_gc`` in samples.
    spectral_radius : float
        Largest closed-loop pole magnitude (stable below 1).
    """

    freq_hz: np.ndarray
    mag_db: np.ndarray
    phase_deg: np.ndarray
    phase_margin_deg: float
    crossover_hz: float
    gain_margin_db: float
    delay_margin_samples: float
    spectral_radius: float

    @property
    def stable(self) -> bool:
        """Whether every closed-loop pole lies inside the unit circle."""
        return self.spectral_radius < 1.0


def bode_margins(controller: object, delay: int, m: float, c: float, k: float,
                 n_freq: int = N_FREQ) -> BodeData:
    """Bode data and margins of ``controller`` on the linear plant ``(m, c, k)`` with
    ``delay`` samples of computation delay (module docstring).

    Parameters
    ----------
    controller : built-in piezo controller
        As :func:`~piezodob.control.margins.linearize` takes it.
    delay : {0, 1}
        The bench's delay.
    m, c, k : float
        The linear plant [kg, N s/m, N/m].
    n_freq : int, default 400
        Log-spaced frequencies from 0.1 rad/s to Nyquist.

    Returns
    -------
    BodeData
    """
    Ts = float(controller.Ts)  # type: ignore[attr-defined]
    w = margin_grid(n_freq, Ts)
    L, lm = margins_on(linearize(controller), Ts, delay, m, c, k, w)
    with np.errstate(divide="ignore"):
        mag_db = 20.0 * np.log10(np.abs(L))
    phase = np.degrees(np.unwrap(np.angle(L)))
    gm_db = 20.0 * math.log10(lm.gain_margin) if math.isfinite(lm.gain_margin) else math.inf
    return BodeData(w / (2 * math.pi), mag_db, phase, lm.phase_margin_deg,
                    lm.crossover_rad_s / (2 * math.pi), gm_db, lm.delay_margin_samples,
                    lm.spectral_radius)


def _num(x: float) -> float | None:
    """A float JSON can hold (``None`` for inf/nan)."""
    return float(x) if math.isfinite(x) else None


def _rounded(a: np.ndarray, digits: int, stride: int = 1) -> list[float | None]:
    """``a[::stride]`` rounded, as a list JSON can hold (``None`` for inf/nan)."""
    r = np.round(np.asarray(a, dtype=float)[::stride], digits)
    if np.isfinite(r).all():
        return list(r.tolist())
    return [v if math.isfinite(v) else None for v in r.tolist()]


def gains_toml(controller: str, gains: Mapping[str, float]) -> str:
    """The ``[gains.<controller>]`` table a scenario file, ``simulate --gains`` and
    ``tune`` accept, for ``gains`` (validated by :func:`~piezodob.experiments.gains.
    check_gains`; each value written so that it reads back exactly).

    Raises
    ------
    ScenarioError
        For an unknown gain or a value outside its physical range.
    """
    g = check_gains(controller, gains, f"gains of {controller}")
    specs = {s.name: s for s in gain_specs(controller)}
    lines = [f"# gains of {controller}, from the piezodob ui page", f"[gains.{controller}]"]
    for name, v in g.items():
        lines.append(f"{name} = {v!r}  # {specs[name].unit}: {specs[name].doc}")
    return "\n".join(lines) + "\n"


class TuningEngine:
    """The page's computations over the built-in tracking scenarios (module docstring).

    Thread-safe: the server runs requests on a thread pool; each scenario's setup is
    built once, under a lock, and the runs themselves share nothing.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._setups: dict[str, TrackingSetup] = {}
        self._scenarios: list[str] | None = None
        self._latest: dict[str, int] = {}

    def scenarios(self) -> list[str]:
        """The tracking scenarios offered (built-in)."""
        with self._lock:
            if self._scenarios is None:
                self._scenarios = tracking_scenarios()
            return list(self._scenarios)

    def setup(self, scenario: str) -> TrackingSetup:
        """The scenario's setup (built on first use: it may identify the model).

        Raises
        ------
        ScenarioError
            For a name that is not an offered scenario.
        """
        if scenario not in self.scenarios():
            raise ScenarioError(f"unknown scenario {scenario!r} for the page; offered: "
                                f"{', '.join(self.scenarios())}")
        with self._lock:
            s = self._setups.get(scenario)
            if s is None:
                s = TrackingSetup.from_scenario(load_scenario(scenario))
                self._setups[scenario] = s
            return s

    def controllers(self, scenario: str) -> dict[str, Any]:
        """The scenario's controllers, each with its declared gains (name, search
        bounds, log scale, unit, meaning, physical range) and its starting values (the
        scenario's gains over the defaults), and the scenario's duration."""
        from piezodob.experiments.registry import CONTROLLERS, default_gains
        from piezodob.report.palette import color_of

        s = self.setup(scenario)
        out = []
        names = [c for c in s.data["controllers"] if c in CONTROLLERS]
        for name in names:
            values = default_gains(name, s.model, s.bench.Ts, int(s.told_delay()))
            values.update(s.gains(name))
            specs = []
            for spec in gain_specs(name):
                lo, hi = spec.physical_range()
                specs.append({"name": spec.name, "lo": spec.lo, "hi": spec.hi,
                              "log": spec.log, "unit": spec.unit, "doc": spec.doc,
                              "min": lo, "max": hi, "value": values.get(spec.name)})
            out.append({"name": name, "color": color_of(name), "gains": specs})
        return {"scenario": scenario, "title": s.data.get("title", scenario),
                "duration": s.duration, "skip": WINDOW_SKIP, "controllers": out}

    def is_stale(self, client: str, seq: int) -> bool:
        """Record request ``seq`` of ``client`` and say whether a later one was seen
        already (then the page no longer needs this one's answer)."""
        with self._lock:
            last = self._latest.get(client, -1)
            if seq < last:
                return True
            self._latest[client] = seq
            return False

    def evaluate(self, scenario: str, controller: str, gains: Mapping[str, Any],
                 window: float = 1.0) -> dict[str, Any]:
        """Run ``controller`` with ``gains`` for ``WINDOW_SKIP + window`` seconds of
        ``scenario`` and analyse its loop.

        Parameters
        ----------
        scenario : str
            An offered scenario.
        controller : str
            One of its built-in controllers.
        gains : mapping
            Gains over the scenario's (checked: names, physical range).
        window : float, default 1
            Seconds after the start skip, in ``(0, MAX_WINDOW]`` (at most the
            scenario's duration in all).

        Returns
        -------
        dict
            ``time``: ``t`` [s], ``reference``/``position`` [µm], ``voltage`` [V]
            (every tick up to :data:`MAX_POINTS`, else decimated), ``error_nm`` from
            the sample ``error_start`` of ``t`` on (after the skip), ``rms_error_nm``,
            ``max_error_nm``, ``status``; ``bode``: ``freq_hz``, ``mag_db``,
            ``phase_deg`` and the margins, ``stable``.

        Raises
        ------
        ParameterError
            Bad scenario, controller, gains (from their checks) or window.
        """
        if isinstance(window, bool) or not isinstance(window, int | float) or not (
                0.0 < float(window) <= MAX_WINDOW):
            raise ParameterError(f"window must be a number of seconds in (0, {MAX_WINDOW:g}],"
                                 f" got {window!r}")
        s = self.setup(scenario)
        if controller not in s.data["controllers"]:
            raise ScenarioError(f"controller {controller!r} is not one of scenario "
                                f"{scenario!r}'s: {', '.join(s.data['controllers'])}")
        g = check_gains(controller, gains, f"gains of {controller}")
        duration = min(s.duration, WINDOW_SKIP + float(window))
        short = dataclasses.replace(s, duration=duration)
        ctrl = short.controller(controller, g)
        res = short.run(controller, g)  # builds its own (a controller keeps no state)
        st = max(1, math.ceil(res.t.size / MAX_POINTS))
        t = res.t[::st]
        k0 = int(np.searchsorted(t, WINDOW_SKIP - 1e-12))  # the first sent tick after the skip
        keep = res.t >= WINDOW_SKIP - 1e-12
        err = res.error[keep] * 1e9
        finite = err[np.isfinite(err)]
        p = s.plant()
        bode = bode_margins(ctrl, int(s.delay()), p.m, p.c, p.k)
        return {
            "scenario": scenario, "controller": controller, "gains": g,
            "time": {
                "t": _rounded(t, 6),
                "reference": _rounded(res.reference * 1e6, 4, st),
                "position": _rounded(res.x * 1e6, 4, st),
                "voltage": _rounded(res.v, 3, st),
                "error_start": k0,
                "error_nm": _rounded(res.error[::st][k0:] * 1e9, 2),
                "rms_error_nm": _num(float(np.sqrt(np.mean(finite ** 2))))
                if finite.size else None,
                "max_error_nm": _num(float(np.max(np.abs(finite)))) if finite.size else None,
                "status": res.status, "message": res.message,
            },
            "bode": {
                "freq_hz": _rounded(bode.freq_hz, 5),
                "mag_db": _rounded(bode.mag_db, 3),
                "phase_deg": _rounded(bode.phase_deg, 3),
                "phase_margin_deg": _num(bode.phase_margin_deg),
                "crossover_hz": _num(bode.crossover_hz),
                "gain_margin_db": _num(bode.gain_margin_db),
                "delay_margin_samples": _num(bode.delay_margin_samples),
                "spectral_radius": bode.spectral_radius,
                "stable": bode.stable,
                "delay": int(s.delay()),
            },
        }
