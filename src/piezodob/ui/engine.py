"""What the tuning page computes: a short closed loop and the loop's Bode plot and margins.

A :class:`TuningEngine` keeps one :class:`~piezodob.studies.evaluate.TrackingSetup` per
scenario (the identified model, the bench, the reference; built once, on first use)
and answers :meth:`TuningEngine.evaluate`: the controller with the page's gains run for
a short window of the scenario (:data:`WINDOW_SKIP` plus ``window`` seconds, the same
engine and tick functions as ``simulate``), and the loop ``L(z)`` broken at the plant
input on the scenario's nominal linear plant (:func:`loop_response`).

The loop is the one :mod:`piezodob.control.margins` defines: the controller linearised
from its compiled kernel (:func:`~piezodob.control.margins.linearize`), the plant held
by a ZOH (:func:`~piezodob.control.margins.plant_zoh`), the bench's computation delay
``z^-d``.  The margins here are read off the same frequency grid the page plots
(crossovers interpolated linearly in ``log omega``), so that a slider move costs a few
milliseconds; :func:`~piezodob.control.margins.loop_margins` refines them by bisection
(tested to agree within the grid's resolution).  Stability is decided by the
eigenvalues of the closed loop (:func:`~piezodob.control.margins.closed_loop_matrix`).
"""

from __future__ import annotations

import dataclasses
import math
import threading
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from piezodob.control.margins import closed_loop_matrix, linearize, plant_zoh
from piezodob.errors import ParameterError, ScenarioError
from piezodob.experiments.config import WINDOW_SKIP, builtin_names, load_scenario
from piezodob.experiments.gains import check_gains, gain_specs
from piezodob.studies.evaluate import TrackingSetup

__all__ = ["MAX_WINDOW", "BodeData", "TuningEngine", "bode_margins", "gains_toml",
           "loop_response", "tracking_scenarios"]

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


def loop_response(lin: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], Ts: float,
                  delay: int, m: float, c: float, k: float, w: np.ndarray) -> np.ndarray:
    r"""``L(e^{j omega Ts})`` of the loop broken at the plant input (negative feedback),
    :math:`L(z) = -C_c(z) G(z) z^{-d}` as :mod:`piezodob.control.margins` defines it.

    Parameters
    ----------
    lin : tuple of ndarray
        ``(A, B, C, D)`` of the controller, :func:`~piezodob.control.margins.linearize`.
    Ts : float
        Sampling period [s].
    delay : int
        Samples of computation delay the bench applies.
    m, c, k : float
        The linear plant [kg, N s/m, N/m].
    w : ndarray
        Frequencies [rad/s], below Nyquist.

    Returns
    -------
    ndarray of complex
    """
    Ac, Bc, Cc, Dc = lin
    Ad, Bd = plant_zoh(m, c, k, Ts)
    z = np.exp(1j * np.asarray(w, dtype=float) * Ts)
    n = Ac.shape[0]
    if n:
        Cz = np.linalg.solve(z[:, None, None] * np.eye(n) - Ac,
                             np.broadcast_to(Bc.astype(complex), (z.size, n))[..., None])
        ctrl = Cz[:, :, 0] @ Cc + complex(Dc)
    else:
        ctrl = np.full(z.size, complex(Dc))
    Gz = np.linalg.solve(z[:, None, None] * np.eye(2) - Ad,
                         np.broadcast_to(Bd.astype(complex), (z.size, 2))[..., None])
    return np.asarray(-ctrl * Gz[:, 0, 0] * z ** (-delay))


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


def _crossing(x: np.ndarray, f: np.ndarray, i: int) -> float:
    """The zero of ``f`` between samples ``i`` and ``i + 1``, linear in ``x``."""
    f0, f1 = f[i], f[i + 1]
    s = f0 / (f0 - f1) if f0 != f1 else 0.5
    return float(x[i] + s * (x[i + 1] - x[i]))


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
    lin = linearize(controller)
    w = np.geomspace(0.1, math.pi / Ts * (1 - 1e-9), n_freq)
    L = loop_response(lin, Ts, delay, m, c, k, w)
    mag = np.abs(L)
    with np.errstate(divide="ignore"):
        mag_db = 20.0 * np.log10(mag)
    phase = np.degrees(np.unwrap(np.angle(L)))
    lw = np.log(w)
    pm, wgc, dm = math.inf, math.nan, math.inf
    g = np.log(np.maximum(mag, 1e-300))
    for i in np.nonzero(np.sign(g[:-1]) != np.sign(g[1:]))[0]:
        wc = math.exp(_crossing(lw, g, int(i)))
        ph = phase[i] + (phase[i + 1] - phase[i]) * (math.log(wc) - lw[i]) / (lw[i + 1] - lw[i])
        margin = (ph + 360.0) % 360.0 - 180.0
        if margin < pm:
            pm, wgc = margin, wc
        dm = min(dm, math.radians(margin % 360.0) / wc / Ts)
    gm = math.inf
    im = L.imag
    for i in np.nonzero(np.sign(im[:-1]) != np.sign(im[1:]))[0]:
        s = im[i] / (im[i] - im[i + 1])
        re = L.real[i] + s * (L.real[i + 1] - L.real[i])
        if re < 0.0:
            gm = min(gm, 1.0 / abs(re))
    rho = float(np.max(np.abs(np.linalg.eigvals(
        closed_loop_matrix(controller, delay, m=m, c=c, k=k)))))
    return BodeData(w / (2 * math.pi), mag_db, phase, float(pm), float(wgc / (2 * math.pi)),
                    float(20.0 * math.log10(gm)) if math.isfinite(gm) else math.inf,
                    float(dm), rho)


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
