r"""Identification of a loop's linear dynamics ``G`` from excitation records.

``G`` maps the loop's input (the reference a controller is given; for the open loop,
the hysteresis-compensated command ``x_cmd``) to the measured position
(:mod:`piezodob.control.dynamics`).  The method (``docs/theory.md``, "Identifying the
loop's dynamics"):

1. **Records, and what is not ``G``.**  Around the operating point ``u_rest`` the
   model is ``y_k = G (u - u_rest)_k + c_0 + c_1 t_k +
   c_2 t_k^2``: the output's operating point ``c_0`` and a slow drift (the creep of the
   truth, whose decay after the move to the operating point is smooth over a record)
   are nuisance parameters fitted with ``G``, and so is the loop's state at the
   record's start (its effect is a free response of ``1/A``; ``initial="rest"``
   assumes rest instead).
2. **ARX initialisation.**  For each candidate ``(n, m, d)``, linear least squares on
   ``y_k + a_1 y_{k-1} + ... + a_n y_{k-n} = b_0 u_{k-d} + ... + b_m u_{k-d-m} + c``
   (exact for noise-free data of a system in the model class).
3. **Output-error refinement.**  :func:`scipy.optimize.least_squares` minimises the
   *simulation* error ``y - (G (u - u_rest) + c_0 + c_1 t + c_2 t^2)`` from the ARX
   start: ARX
   weighs the equation error by ``A(q)``, which biases it with output noise (it
   over-weights high frequencies); the output error is the maximum-likelihood fit for
   white measurement noise, and what an inversion or a learning law will see.
4. **Order and delay selection** by the validation error (RMS simulation error on a
   second record, its own ``c_0, c_1`` fitted), with a parsimony rule: among the
   stable candidates whose error is within ``tol`` (default 5 %) of the best, the one
   with the fewest parameters ``n + m + 1`` (then the smaller error).  An unstable fit
   is refused.  Without a validation record the fit error is used (flagged).
5. **Overfit check.**  With white noise of RMS ``sigma`` and ``p`` parameters over
   ``N`` samples, a correct model's fit and validation RMS are ``sigma sqrt(1 -+ p/N)``
   (ratio ``~ 1 + p/N``, below 1.05 for ``N > 20 p``); a validation RMS above
   ``overfit_ratio`` (1.15) times the fit RMS means the model fits the noise or the
   record's particulars (a nonlinearity, a disturbance of that record): flagged
   (:attr:`DynamicsIdentification.overfit`).
6. **The uncertainty bound** from the empirical frequency response (of the validation
   record if any, else of the identification record): for a periodic excitation
   (multisine, PRBS), the average over whole periods after the first, exact at its
   DFT lines, with the standard deviation from the period-to-period spread; else
   Welch's H1 estimate with its coherence-based standard deviation.  At each line
   ``e = |G_emp - G| / |G| + 2 sigma_rel`` (the distance to the estimate plus two
   standard deviations of the estimate itself: ``|G_true - G| <= |G_emp - G| +
   |G_true - G_emp|``), a running maximum over a third of an octave (the bound must
   hold between the lines, not on average), then a safety factor (1.5: the standard
   deviations are themselves estimated from few periods or segments, and a lightly
   damped mode's error peaks between lines) and a floor of 1e-4.

Excitations (:func:`multisine`, :func:`chirp`, :func:`prbs`, :func:`make_excitation`)
are zero-mean signals of a given peak amplitude; :func:`bench_record` plays one through a
loop of the simulated bench and returns the record.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
import scipy.linalg
import scipy.optimize
import scipy.signal

from piezodob._validation import as_finite_1d, check_int, check_positive
from piezodob.control.dynamics import DynamicsModel, delayed_filter
from piezodob.errors import DataError, ParameterError

__all__ = [
    "DEFAULT_DELAYS",
    "DEFAULT_ORDERS",
    "EXCITATIONS",
    "OPEN_LOOP",
    "CandidateFit",
    "DynamicsIdentification",
    "DynamicsRecord",
    "EmpiricalResponse",
    "Excitation",
    "bench_record",
    "chirp",
    "default_band",
    "describe_table",
    "empirical_response",
    "identify_bench_dynamics",
    "identify_dynamics",
    "identify_record",
    "make_excitation",
    "multisine",
    "prbs",
    "uncertainty_bound",
]

#: the candidate orders ``(n, m)``: poles and numerator degree
DEFAULT_ORDERS: tuple[tuple[int, int], ...] = tuple(
    (n, m) for n in range(1, 5) for m in range(0, n + 1))
#: the candidate delays [samples]
DEFAULT_DELAYS: tuple[int, ...] = (0, 1, 2, 3)
#: the excitation kinds
EXCITATIONS = ("multisine", "chirp", "prbs")
#: the loop name of the open loop (the hysteresis compensator alone)
OPEN_LOOP = "open-loop"
_MAX_ORDER = 12
_BOUND_POINTS = 40
_BOUND_FLOOR = 1e-4


# ---- excitations ------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Excitation:
    """A zero-mean excitation signal, one value per tick.

    Attributes
    ----------
    u : numpy.ndarray
        The signal [input unit], peak ``amplitude``.
    Ts : float
        Sampling period [s].
    kind : str
        ``"multisine"``, ``"chirp"`` or ``"prbs"``.
    period : int or None
        Samples per period of a periodic excitation (``u`` is whole periods), else
        ``None``.
    band : tuple of float
        The excited band ``(f_min, f_max)`` [Hz].
    """

    u: np.ndarray
    Ts: float
    kind: str
    period: int | None
    band: tuple[float, float]


def _band(Ts: float, f_min: float, f_max: float) -> tuple[float, float]:
    lo, hi = check_positive("f_min", f_min), check_positive("f_max", f_max)
    nyq = 0.5 / check_positive("Ts", Ts)
    if not lo < hi <= nyq:
        raise ParameterError(f"the band must satisfy 0 < f_min < f_max <= 1/(2 Ts) = "
                             f"{nyq:g} Hz, got f_min {lo!r}, f_max {hi!r}")
    return lo, hi


def multisine(Ts: float, *, f_min: float, f_max: float, period: int, periods: int,
              amplitude: float = 1.0, seed: int | None = None) -> Excitation:
    """A flat-spectrum multisine with Schroeder phases, periodic in ``period`` samples.

    Every DFT line ``j / (period Ts)`` in ``[f_min, f_max]`` carries the same amplitude,
    with phases ``phi_j = -pi j (j - 1) / L`` over the ``L`` lines (Schroeder 1970: a low
    crest factor); the signal is scaled to the peak ``amplitude``.

    Parameters
    ----------
    Ts : float
        Sampling period [s].
    f_min, f_max : float
        The band [Hz] (``f_min >= 1 / (period Ts)``, ``f_max <= 1 / (2 Ts)``).
    period : int
        Samples per period (the frequency resolution is ``1 / (period Ts)``).
    periods : int
        Periods played (the first is discarded as the transient by
        :func:`empirical_response`).
    amplitude : float, default 1
        Peak value.
    seed : int, optional
        Random phases (uniform, from this seed) instead of Schroeder's: another
        realisation of the same spectrum, for a validation record.

    Raises
    ------
    ParameterError
        A band without a line, or a bad count.
    """
    lo, hi = _band(Ts, f_min, f_max)
    n = check_int("period", period, 4, 10**8)
    p = check_int("periods", periods, 1, 10**6)
    df = 1.0 / (n * Ts)
    lines = np.arange(max(1, math.ceil(lo / df - 1e-9)), min(n // 2, math.floor(hi / df + 1e-9))
                      + 1)
    if lines.size == 0:
        raise ParameterError(f"no DFT line of a {n}-sample period (resolution {df:g} Hz) "
                             f"lies in [{lo:g}, {hi:g}] Hz: a longer period or a wider band")
    L = lines.size
    spec = np.zeros(n // 2 + 1, complex)
    j = np.arange(1, L + 1)
    phi = (-np.pi * j * (j - 1) / L if seed is None else
           np.random.default_rng(check_int("seed", seed, 0)).uniform(0.0, 2 * np.pi, L))
    spec[lines] = np.exp(1j * phi)
    x = np.fft.irfft(spec, n)
    x *= check_positive("amplitude", amplitude) / float(np.max(np.abs(x)))
    return Excitation(np.tile(x, p), Ts, "multisine", n, (lines[0] * df, lines[-1] * df))


def chirp(Ts: float, *, f_min: float, f_max: float, duration: float,
          amplitude: float = 1.0, down: bool = False) -> Excitation:
    """A logarithmic sine sweep from ``f_min`` to ``f_max`` (``down``: the other way)
    over ``duration`` [s] (equal time per octave), peak ``amplitude``, faded in and out
    over 5 % of the duration each (a Tukey window: the loop starts from rest without a
    jump)."""
    lo, hi = _band(Ts, f_min, f_max)
    n = check_int("duration / Ts", round(check_positive("duration", duration) / Ts), 16)
    t = np.arange(n) * Ts
    f0, f1 = (hi, lo) if down else (lo, hi)
    x = scipy.signal.chirp(t, f0, t[-1], f1, method="logarithmic", phi=-90.0)
    x *= scipy.signal.windows.tukey(n, 0.1)
    return Excitation(check_positive("amplitude", amplitude) * x, Ts, "chirp", None, (lo, hi))


def prbs(Ts: float, *, f_max: float, bits: int = 10, periods: int = 3,
         amplitude: float = 1.0, shift: int = 0) -> Excitation:
    """A maximum-length pseudo-random binary sequence (±``amplitude``), each bit held
    ``h = max(1, round(1 / (2.5 f_max Ts)))`` ticks (its spectrum is flat within 3 dB up
    to about ``0.44 / (h Ts)``), periodic in ``(2^bits - 1) h`` samples; ``shift`` starts
    it that many bits later (another record of the same spectrum)."""
    hi = check_positive("f_max", f_max)
    b = check_int("bits", bits, 3, 20)
    h = max(1, round(1.0 / (2.5 * hi * check_positive("Ts", Ts))))
    seq = np.roll(scipy.signal.max_len_seq(b)[0].astype(float) * 2.0 - 1.0,
                  -check_int("shift", shift, 0))
    x = np.repeat(seq, h)
    n = x.size
    x = np.tile(x, check_int("periods", periods, 1, 10**6))
    f_lo = 1.0 / (n * Ts)
    return Excitation(check_positive("amplitude", amplitude) * x, Ts, "prbs", n,
                      (f_lo, min(0.44 / (h * Ts), 0.5 / Ts)))


def make_excitation(kind: str, Ts: float, *, f_min: float, f_max: float, duration: float,
                    amplitude: float, periods: int = 4, variant: int = 0) -> Excitation:
    """One excitation of ``kind`` over about ``duration`` seconds.

    ``multisine``: ``periods`` periods of ``duration / periods`` (the resolution, and the
    lowest line); ``chirp``: one sweep; ``prbs``: ``periods`` periods of the shortest
    maximum-length sequence whose period reaches ``duration / periods`` (its lowest line
    is one over that period).  ``variant`` > 0 gives another record of
    the same spectrum, for validation: time-reversed (multisine, ``variant`` 1: the
    same crest factor too) or random phases from that seed (``variant`` > 1), the sweep
    downwards (chirp), the sequence shifted by a third of its length (PRBS).

    Raises
    ------
    ParameterError
        An unknown kind or what the generator refuses.
    """
    if kind not in EXCITATIONS:
        raise ParameterError(f"excitation must be one of {', '.join(EXCITATIONS)}, got "
                             f"{kind!r}")
    check_positive("duration", duration)
    if kind == "multisine":
        n = max(4, round(duration / periods / Ts))
        ex = multisine(Ts, f_min=max(f_min, 1.0 / (n * Ts)), f_max=f_max, period=n,
                       periods=periods, amplitude=amplitude,
                       seed=variant if variant > 1 else None)
        if variant == 1:  # time-reversed: the same spectrum and crest factor
            ex = dataclasses.replace(ex, u=np.ascontiguousarray(ex.u[::-1]))
        return ex
    if kind == "chirp":
        return chirp(Ts, f_min=f_min, f_max=f_max, duration=duration, amplitude=amplitude,
                     down=variant % 2 == 1)
    h = max(1, round(1.0 / (2.5 * f_max * Ts)))
    bits = min(20, max(3, math.ceil(math.log2(duration / periods / (h * Ts) + 1))))
    return prbs(Ts, f_max=f_max, bits=bits, periods=periods, amplitude=amplitude,
                shift=variant * ((1 << bits) - 1) // 3 if variant > 0 else 0)


# ---- records ----------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class DynamicsRecord:
    """An excitation record of one loop: input and measured output per tick.

    Attributes
    ----------
    u, y : numpy.ndarray
        The loop's input and the measured position, same length [m] (``y_k`` sampled at
        ``t_k``, ``u_k`` the input at ``t_k``).
    Ts : float
        Sampling period [s].
    u_rest : float
        The input the loop rested at before the record (the operating point).
    period : int or None
        Samples per period of a periodic excitation.
    band : tuple of float
        The excited band [Hz].
    meta : dict
        What it was recorded from (loop, excitation, scenario, ...).
    """

    u: np.ndarray
    y: np.ndarray
    Ts: float
    u_rest: float
    period: int | None = None
    band: tuple[float, float] | None = None
    meta: dict[str, Any] = field(default_factory=dict)


def bench_record(bench: Any, hysteresis: Any, excitation: Excitation, *,
                 loop: str = OPEN_LOOP, offset: float = 150e-6, settle: float | None = None,
                 gains: dict[str, float] | None = None, seed: int | None = None
                 ) -> DynamicsRecord:
    """Play ``excitation`` around ``offset`` through a loop of the simulated bench.

    The loop's input ramps from the bench's rest (over ``settle / 2``, a raised cosine),
    rests at ``offset`` for ``settle / 2``, then follows ``offset + excitation``, a
    periodic one preceded by its last period (so that the record starts in the periodic
    steady state: on a hysteretic truth the first cycles of an oscillation also move
    the operating point); the record is the excitation's part.

    Parameters
    ----------
    bench : Bench
        The simulated bench (:func:`piezodob.experiments.bench.bench_from`).
    hysteresis : PlayHysteresis
        The identified hysteresis model the controllers compensate.
    excitation : Excitation
        The signal [m] (its ``Ts`` must be the bench's).
    loop : str, default "open-loop"
        ``"open-loop"``: the hysteresis compensator alone (the ``ff`` controller, no
        feedback), the input being its compensated command ``x_cmd``; or a built-in
        controller's name, the input being its reference.
    offset : float, default 150e-6
        The operating point [m].
    settle : float, optional
        Ramp and rest before the excitation [s]: default 10 s for the open loop (the
        creep after the move decays over decades: ten seconds leave a drift the fit's
        quadratic takes), 1 s through a controller (which rejects it).
    gains : dict, optional
        The controller's gains (the scenario's).
    seed : int, optional
        The sensor-noise seed (default the bench's).

    Returns
    -------
    DynamicsRecord
    """
    from piezodob.experiments.registry import build_controller
    from piezodob.sim import Sampled, simulate

    if not math.isclose(excitation.Ts, bench.Ts, rel_tol=1e-12):
        raise ParameterError(f"the excitation's Ts {excitation.Ts:g} s is not the bench's "
                             f"{bench.Ts:g} s")
    name = "ff" if loop == OPEN_LOOP else loop
    ctrl = build_controller(name, hysteresis, Ts=bench.Ts, delay=int(bench.delay),
                            gains=gains or {})
    if settle is None:
        settle = 10.0 if loop == OPEN_LOOP else 1.0
    n_ramp = max(2, round(0.5 * settle / bench.Ts))
    n_rest = max(1, round(0.5 * settle / bench.Ts))
    x0 = float(hysteresis.apply(np.array([0.0]))[0])  # the compensator's rest output
    ramp = x0 + (offset - x0) * 0.5 * (1.0 - np.cos(np.linspace(0.0, np.pi, n_ramp)))
    warm = excitation.u[excitation.u.size - excitation.period:] if excitation.period else \
        np.zeros(0)
    r = np.concatenate([ramp, np.full(n_rest, offset), offset + warm, offset + excitation.u])
    k0 = n_ramp + n_rest + warm.size
    smooth = excitation.kind != "prbs"
    ref = Sampled(r, bench.Ts, derivatives="central" if smooth else "none")
    kw = bench.kwargs()
    if seed is not None:
        kw["seed"] = int(seed)
    res = simulate(bench.plant, ctrl, ref, r.size * bench.Ts, **kw)
    u = res.signals["x_cmd"] if loop == OPEN_LOOP else r
    u_rest = float(u[n_ramp + n_rest - 1])  # the operating point, before the excitation
    v = res.v[k0:]
    sat = int(np.count_nonzero((v <= bench.plant.v_min) | (v >= bench.plant.v_max)))
    meta = {"loop": loop, "excitation": excitation.kind, "band_hz": list(excitation.band),
            "offset_um": offset * 1e6, "amplitude_um": float(np.max(np.abs(excitation.u)))
            * 1e6, "samples": int(r.size - k0), "Ts": bench.Ts, "source": "simulated bench",
            "saturated_ticks": sat, "plant": _plant_summary(bench.plant)}
    return DynamicsRecord(np.array(u[k0:]), np.array(res.y[k0:]), bench.Ts, u_rest,
                          excitation.period, excitation.band, meta)


def default_band(Ts: float, loop: str) -> tuple[float, float]:
    """The default excited band [Hz]: 1 Hz to ``0.45 / Ts`` for the open loop, to
    ``0.1 / Ts`` through a controller (whose reference's second derivative, fed
    forward, would drive the amplifier into its limits beyond)."""
    return 1.0, (0.45 if loop == OPEN_LOOP else 0.1) / Ts


def identify_bench_dynamics(bench: Any, hysteresis: Any, *, loop: str = OPEN_LOOP,
                            excitation: str = "multisine", amplitude: float = 5e-6,
                            band: tuple[float, float] | None = None, duration: float = 8.0,
                            offset: float = 150e-6, gains: dict[str, float] | None = None,
                            **fit: Any) -> tuple[DynamicsIdentification, dict[str, Any]]:
    """Identify a loop of the simulated bench: two records (the excitation and another
    realisation of its spectrum, ``make_excitation(variant=1)``, with another noise
    seed), the fit on the first, the selection and the bound on the second.

    Parameters
    ----------
    bench, hysteresis
        As for :func:`bench_record`.
    loop : str, default "open-loop"
        The loop (:func:`bench_record`).
    excitation : {"multisine", "chirp", "prbs"}
        The kind.
    amplitude : float, default 5e-6
        Its peak [m].
    band : (float, float), optional
        Default :func:`default_band`.
    duration : float, default 8
        Each record's length [s].
    offset : float, default 150e-6
        The operating point [m].
    gains : dict, optional
        The controller's gains.
    **fit
        :func:`identify_dynamics`'s settings (orders, delays, tol, ...).

    Returns
    -------
    (DynamicsIdentification, dict)
        The result and what it was identified from (for the model file).
    """
    lo, hi = band if band is not None else default_band(bench.Ts, loop)
    hi = min(hi, 0.5 / bench.Ts)
    e1, e2 = (make_excitation(excitation, bench.Ts, f_min=lo, f_max=hi, duration=duration,
                              amplitude=amplitude, variant=v) for v in (0, 1))
    r1 = bench_record(bench, hysteresis, e1, loop=loop, offset=offset, gains=gains)
    r2 = bench_record(bench, hysteresis, e2, loop=loop, offset=offset, gains=gains,
                      seed=bench.seed + 1)
    res = identify_record(r1, r2, **fit)
    sat = r1.meta["saturated_ticks"] + r2.meta["saturated_ticks"]
    if sat:
        res = dataclasses.replace(res, warnings=(*res.warnings, (
            f"the amplifier saturated on {sat} ticks of the records: the fit is not of a "
            "linear loop; a lower amplitude or a narrower band")))
    info = {**r1.meta, "validation": {"excitation": e2.kind, "variant": 1,
                                      "seed": bench.seed + 1},
            "saturated_ticks": sat, **{k: v for k, v in res.summary().items()
                                       if k != "table"}}
    return res, info


def _plant_summary(plant: Any) -> dict[str, Any]:
    d: dict[str, Any] = {"m": plant.m, "c": plant.c, "k": plant.k}
    sm = getattr(plant, "second_mode", None)
    if sm is not None:
        d["mode"] = {"frequency_hz": sm.frequency_hz, "zeta": sm.damping_ratio,
                     "mass": sm.mass, "sensed": sm.sensed}
    return d


# ---- the empirical frequency response ---------------------------------------------------

@dataclass(frozen=True, eq=False)
class EmpiricalResponse:
    """A nonparametric estimate of ``G`` at some frequencies.

    Attributes
    ----------
    f_hz : numpy.ndarray
        Frequencies [Hz], ascending.
    G : numpy.ndarray
        The estimate there (complex).
    std_rel : numpy.ndarray
        Its standard deviation relative to ``|G|``.
    method : str
        ``"periodic"`` (averaged whole periods, exact at the DFT lines) or ``"welch"``.
    """

    f_hz: np.ndarray
    G: np.ndarray
    std_rel: np.ndarray
    method: str


def empirical_response(u: npt.ArrayLike, y: npt.ArrayLike, Ts: float, *,
                       period: int | None = None, band: tuple[float, float] | None = None,
                       nperseg: int | None = None) -> EmpiricalResponse:
    """The empirical transfer estimate of ``y / u`` (module docstring, step 6).

    Parameters
    ----------
    u, y : array_like
        The record.
    Ts : float
        Sampling period [s].
    period : int, optional
        Samples per period of a periodic excitation: with at least two periods, the
        first is dropped (the transient) and the others averaged; the lines are the DFT
        bins where the input's amplitude exceeds 1 % of its largest.  Else Welch's H1
        estimate (``nperseg`` samples per segment, default ``N / 8``).
    band : (float, float), optional
        Keep only these frequencies [Hz].

    Raises
    ------
    DataError
        Records of different lengths, too short, or no excited line.
    """
    uu = as_finite_1d("u", u, min_length=16)
    yy = as_finite_1d("y", y, min_length=16)
    if uu.size != yy.size:
        raise DataError(f"u and y must have the same length, got {uu.size} and {yy.size}")
    check_positive("Ts", Ts)
    if period is not None and uu.size // period >= 2:
        P = uu.size // period
        U = np.fft.rfft(uu[period: P * period].reshape(P - 1, period), axis=1)
        yp = yy[period: P * period].reshape(P - 1, period)
        if P - 1 >= 2:  # a linear drift (the creep): the mean change from period to period
            slope = float(np.mean(np.diff(yp, axis=0))) / period
            yp = yp - slope * np.arange(yp.size).reshape(yp.shape)
        Y = np.fft.rfft(yp, axis=1)
        Um, Ym = U.mean(axis=0), Y.mean(axis=0)
        amp = np.abs(Um)
        amp[0] = 0.0  # the operating point is not an excited line
        lines = np.flatnonzero(amp > 0.01 * amp.max())
        f = lines / (period * Ts)
        G = Ym[lines] / Um[lines]
        if P - 1 >= 2:
            var = np.var(Y[:, lines] - G * U[:, lines], axis=0, ddof=1) / (P - 1)
            std = np.sqrt(var) / np.maximum(np.abs(Ym[lines]), 1e-300)
        else:
            std = np.zeros(lines.size)
        method = "periodic"
    else:
        seg = nperseg or max(16, uu.size // 8)
        fw, puu = scipy.signal.welch(uu, fs=1.0 / Ts, nperseg=seg)
        _, puy = scipy.signal.csd(uu, yy, fs=1.0 / Ts, nperseg=seg)
        _, coh = scipy.signal.coherence(uu, yy, fs=1.0 / Ts, nperseg=seg)
        keep = (fw > 0) & (puu > 1e-6 * puu.max())
        f, G = fw[keep], puy[keep] / puu[keep]
        n_avg = max(1.0, 2.0 * uu.size / seg - 1.0)  # 50 % overlap
        c = np.clip(coh[keep], 1e-12, 1.0)
        std = np.sqrt((1.0 - c) / (2.0 * n_avg * c))
        method = "welch"
    if band is not None:
        sel = (f >= band[0] * (1 - 1e-9)) & (f <= band[1] * (1 + 1e-9))
        f, G, std = f[sel], G[sel], std[sel]
    if f.size == 0:
        raise DataError("no excited frequency in the record (an input without energy in "
                        "the band)")
    return EmpiricalResponse(f, G, std, method)


def uncertainty_bound(model: DynamicsModel, emp: EmpiricalResponse, *,
                      safety: float = 1.5, octave_fraction: float = 1.0 / 3.0,
                      points: int = _BOUND_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """The relative error bound of ``model`` against ``emp`` (module docstring, step 6):
    ``(frequencies [Hz], bound)``, at most ``points`` log-spaced values (the maximum of
    each bin), ascending and positive."""
    gm = model.frequency_response(emp.f_hz)
    e = np.abs(emp.G - gm) / np.maximum(np.abs(gm), 1e-300) + 2.0 * emp.std_rel
    lf = np.log2(emp.f_hz)
    half = 0.5 * check_positive("octave_fraction", octave_fraction)
    run = np.array([e[(lf >= x - half) & (lf <= x + half)].max() for x in lf])
    edges = np.linspace(lf[0], lf[-1] + 1e-12, min(points, lf.size) + 1)
    idx = np.clip(np.searchsorted(edges, lf, side="right") - 1, 0, edges.size - 2)
    fb, rb = [], []
    for b in np.unique(idx):
        sel = idx == b
        fb.append(float(np.exp2(np.mean(lf[sel]))))
        rb.append(float(run[sel].max()))
    bound = np.maximum(check_positive("safety", safety) * np.array(rb), _BOUND_FLOOR)
    return np.array(fb), bound


# ---- the fit ----------------------------------------------------------------------------

@dataclass(frozen=True)
class CandidateFit:
    """One row of the selection table.

    Attributes
    ----------
    n, m, delay : int
        Poles, numerator degree, delay [samples].
    fit_rms, validation_rms : float
        RMS simulation error on the identification and the validation record [output
        unit] (``validation_rms`` is ``nan`` without a validation record).
    fit_pct, validation_pct : float
        The same in % of the record's RMS output variation.
    stable : bool
        Whether the refined fit is stable (an unstable one is never selected).
    refined : bool
        Whether the output-error refinement ran (else the row is the ARX fit, never
        selected).
    """

    n: int
    m: int
    delay: int
    fit_rms: float
    fit_pct: float
    validation_rms: float
    validation_pct: float
    stable: bool
    refined: bool = True

    @property
    def n_params(self) -> int:
        """``n + m + 1``."""
        return self.n + self.m + 1


@dataclass(frozen=True, eq=False)
class DynamicsIdentification:
    """What :func:`identify_dynamics` found.

    Attributes
    ----------
    model : DynamicsModel
        The selected model, with its uncertainty bound.
    table : tuple of CandidateFit
        Every candidate, in the order tried.
    selected : CandidateFit
        The selected row.
    empirical : EmpiricalResponse
        The empirical response the bound was computed from.
    overfit : bool
        The validation error exceeds ``overfit_ratio`` times the fit error.
    validated : bool
        Whether a validation record was used.
    warnings : tuple of str
        What a user should know (no validation, an overfit, ...).
    """

    model: DynamicsModel
    table: tuple[CandidateFit, ...]
    selected: CandidateFit
    empirical: EmpiricalResponse
    overfit: bool
    validated: bool
    warnings: tuple[str, ...] = ()

    def summary(self) -> dict[str, Any]:
        """JSON-ready: the order, delay, errors, DC gain, bound range, the table."""
        s = self.selected
        return {
            "order": {"n": s.n, "m": s.m}, "delay": s.delay,
            "fit_error_pct": s.fit_pct, "fit_rms_um": s.fit_rms * 1e6,
            "validation_error_pct": None if math.isnan(s.validation_pct) else s.validation_pct,
            "validation_rms_um": None if math.isnan(s.validation_rms)
            else s.validation_rms * 1e6,
            "dc_gain": self.model.dc_gain, "overfit": self.overfit,
            "validated": self.validated, "empirical": self.empirical.method,
            "bound_max": max(self.model.bound_rel) if self.model.bound_rel else 0.0,
            "bound_band_hz": [self.model.bound_freq_hz[0], self.model.bound_freq_hz[-1]]
            if self.model.bound_freq_hz else [],
            "warnings": list(self.warnings),
            "table": [{"n": c.n, "m": c.m, "delay": c.delay, "fit_pct": c.fit_pct,
                       "validation_pct": None if math.isnan(c.validation_pct)
                       else c.validation_pct, "stable": c.stable, "refined": c.refined}
                      for c in self.table],
        }


def _mgs(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Thin QR by modified Gram-Schmidt, each column orthogonalised twice ("twice is
    enough"): for the few columns here, vector operations beat a LAPACK call, whose
    threads contend on a loaded machine."""
    k = X.shape[1]
    Q = np.array(X, dtype=float, order="F")
    R = np.zeros((k, k))
    for j in range(k):
        v = Q[:, j]
        for _ in range(2):
            for i in range(j):
                c = float(np.dot(Q[:, i], v))
                R[i, j] += c
                v -= c * Q[:, i]
        nv = float(np.sqrt(np.dot(v, v)))
        R[j, j] = nv
        if nv > 0.0:
            v /= nv
    return Q, R


def _regressors(t: np.ndarray, trend: bool) -> np.ndarray:
    """The nuisance columns (offset, and a quadratic drift if ``trend``),
    orthonormalised."""
    tt = (t - t[0]) / max(float(t[-1] - t[0]), 1e-300)
    cols = [np.ones_like(t)] + ([tt, tt * tt] if trend else [])
    return _mgs(np.column_stack(cols))[0]


def _arx(u: np.ndarray, y: np.ndarray, Z: np.ndarray, n: int, m: int, d: int,
         rest: bool) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares ARX with the nuisance columns ``Z``: from rest (``u`` before the
    record is 0, the equations from ``k = n``) or from an unknown state (the equations
    from ``k = max(n, d + m)``, on the record's own samples only)."""
    N = y.size
    k = np.arange(n if rest else max(n, d + m), N)
    cols = [-y[k - i] for i in range(1, n + 1)]
    for j in range(m + 1):
        idx = k - d - j
        cols.append(np.where(idx >= 0, u[np.clip(idx, 0, None)], 0.0))
    X = np.column_stack([*cols, Z[k]])
    q, r = _mgs(X)  # least squares by QR: as exact as the SVD
    if np.all(np.abs(np.diag(r)) > 1e-13 * np.abs(np.diag(r)).max()):
        theta = scipy.linalg.solve_triangular(r, q.T @ y[k])
    else:  # a singular regression (an input without energy)
        theta = np.linalg.lstsq(X, y[k], rcond=None)[0]
    a = np.concatenate([[1.0], theta[:n]])
    b = theta[n: n + m + 1]
    return a, b


def _stabilise(a: np.ndarray) -> np.ndarray:
    """Reflect poles outside the unit circle inside (a start for the refinement)."""
    if a.size <= 1:
        return a
    p = np.roots(a)
    big = np.abs(p) >= 0.999
    if not big.any():
        return a
    r = np.abs(p[big])
    p[big] = p[big] / r * np.minimum(0.99, 1.0 / r)  # 1/conj(p)'s modulus, at most 0.99
    return np.real(np.poly(p))


def _max_pole(a: np.ndarray) -> float:
    return float(np.max(np.abs(np.roots(a)))) if a.size > 1 else 0.0


def _shift(x: np.ndarray, s: int) -> np.ndarray:
    out = np.zeros_like(x)
    if s < x.size:
        out[s:] = x[: x.size - s]
    return out


def _basis(a: np.ndarray, Z: np.ndarray, n_ic: int) -> np.ndarray:
    """Orthonormal columns of the nuisance: ``Z`` and, for an unknown initial state, the
    free responses ``q^-i / A`` (``i < n_ic``): the effect of any state at the record's
    start is ``(1/A) c`` with ``c`` nonzero only on its first ``max(n, d + m)``
    samples."""
    if n_ic == 0:
        return Z
    imp = np.zeros(Z.shape[0])
    imp[0] = 1.0
    h = scipy.signal.lfilter([1.0], a, imp)
    return _mgs(np.column_stack([Z, *(_shift(h, i) for i in range(n_ic))]))[0]


def _perp(x: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """``x`` minus its projection on the columns of ``Q`` (orthonormal)."""
    return np.asarray(x - Q @ (Q.T @ x))


def _refine(u: np.ndarray, y: np.ndarray, Z: np.ndarray, a0: np.ndarray, b0: np.ndarray,
            d: int, n_ic: int) -> tuple[np.ndarray, np.ndarray]:
    """Output-error least squares from the ARX start (normalised data), the nuisance
    (offset, drift, initial state) projected out at each step (variable projection),
    with the Jacobian ``dr/db_j = -q^-(d+j) u / A``, ``dr/da_i = q^-i (B/A q^-d u) / A``
    projected likewise (Kaufman's approximation)."""
    n, nb = a0.size - 1, b0.size
    big = 10.0 * (np.abs(y).max() + 1.0)

    def split(th: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.concatenate([[1.0], th[:n]]), th[n: n + nb]

    def resid(th: np.ndarray) -> np.ndarray:
        a, b = split(th)
        if n and _max_pole(a) >= 1.0:
            return np.full(y.size, big)
        r = _perp(y - delayed_filter(b, a, d, u), _basis(a, Z, n_ic))
        return r if np.all(np.isfinite(r)) else np.full(y.size, big)

    def jac(th: np.ndarray) -> np.ndarray:
        a, b = split(th)
        J = np.zeros((y.size, th.size))
        if n and _max_pole(a) >= 1.0:
            return J
        w = scipy.signal.lfilter([1.0], a, u)
        g = scipy.signal.lfilter([1.0], a, _shift(scipy.signal.lfilter(b, a, u), d))
        for i in range(n):
            J[:, i] = _shift(g, i + 1)
        for j in range(nb):
            J[:, n + j] = -_shift(w, d + j)
        return _perp(J, _basis(a, Z, n_ic))

    th0 = np.concatenate([a0[1:], b0])
    sol = scipy.optimize.least_squares(resid, th0, jac=jac, method="lm", x_scale="jac",
                                       xtol=1e-13, ftol=1e-13, gtol=1e-13,
                                       max_nfev=20 * (th0.size + 1))
    return split(sol.x)


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x * x)))


def _as_record(rec: Any, Ts: float, what: str) -> DynamicsRecord:
    if isinstance(rec, DynamicsRecord):
        return rec
    try:
        parts = tuple(rec)
    except TypeError:
        raise DataError(f"{what} must be a DynamicsRecord or a pair (u, y)") from None
    if len(parts) not in (2, 3):
        raise DataError(f"{what} must be a pair (u, y) or (u, y, u_rest), got {len(parts)} "
                        "items")
    u = as_finite_1d(f"{what} u", parts[0], min_length=16)
    y = as_finite_1d(f"{what} y", parts[1], min_length=16)
    return DynamicsRecord(u, y, Ts, float(parts[2]) if len(parts) == 3 else float(u[0]))


def identify_dynamics(u: npt.ArrayLike, y: npt.ArrayLike, Ts: float, *,
                      orders: Iterable[tuple[int, int]] = DEFAULT_ORDERS,
                      delays: Iterable[int] = DEFAULT_DELAYS,
                      validation: Any = None, u_rest: float | None = None,
                      period: int | None = None, band: tuple[float, float] | None = None,
                      trend: bool = True, tol: float = 0.05, safety: float = 1.5,
                      overfit_ratio: float = 1.15, refine_delays: int = 2,
                      initial: str = "estimate") -> DynamicsIdentification:
    """Fit the loop's linear dynamics to a record (module docstring).

    Parameters
    ----------
    u, y : array_like
        The loop's input and the measured output, one value per tick, from rest at
        ``u_rest``.
    Ts : float
        Sampling period [s].
    orders : iterable of (int, int), default DEFAULT_ORDERS
        Candidate ``(n, m)``: ``n`` poles (>= 0), numerator degree ``m`` (>= 0).
    delays : iterable of int, default DEFAULT_DELAYS
        Candidate delays [samples].
    validation : DynamicsRecord or (u2, y2) or (u2, y2, u_rest2), optional
        A second record (a pair rests at its first input).  Strongly recommended.
    u_rest : float, optional
        The input before the record (default ``u[0]``).
    period : int, optional
        Samples per period of a periodic excitation (the empirical response is then
        exact at its lines).
    band : (float, float), optional
        The excited band [Hz]: the bound is computed there.
    trend : bool, default True
        Fit a quadratic drift of the output with the offset (the creep).
    tol : float, default 0.05
        The parsimony rule's tolerance (relative to the best validation error).
    safety : float, default 1.5
        The bound's safety factor.
    overfit_ratio : float, default 1.15
        Validation RMS over fit RMS above which the result is flagged as an overfit (a
        correct model on white noise: ``sqrt((N + p) / (N - p))``, below 1.05 for
        ``N > 20 p``).
    initial : {"estimate", "rest"}, default "estimate"
        The loop's state at each record's start: estimated (the free responses it
        causes are nuisance columns, projected out with the offset and the drift), or
        at rest at ``u_rest`` (then exact from the first sample, as for a simulation
        from rest).
    refine_delays : int, default 2
        Per order, the output-error refinement runs for this many delays, the best by
        the ARX model's simulation error (the others keep their ARX fit and are not
        selected).

    Returns
    -------
    DynamicsIdentification

    Raises
    ------
    DataError
        Records too short for the orders, of different lengths, or no stable candidate.
    ParameterError
        A bad order, delay or setting.
    """
    uu = as_finite_1d("u", u, min_length=16)
    yy = as_finite_1d("y", y, min_length=16)
    if uu.size != yy.size:
        raise DataError(f"u and y must have the same length, got {uu.size} and {yy.size}")
    ts = check_positive("Ts", Ts)
    cands = [(check_int("n", n, 0, _MAX_ORDER), check_int("m", m, 0, _MAX_ORDER))
             for n, m in orders]
    dels = [check_int("delay", d, 0, 10_000) for d in delays]
    if not cands or not dels:
        raise ParameterError("orders and delays must not be empty")
    tol = float(tol)
    if not (math.isfinite(tol) and tol >= 0):
        raise ParameterError(f"tol must be >= 0, got {tol!r}")
    check_positive("overfit_ratio", overfit_ratio)
    refine_delays = check_int("refine_delays", refine_delays, 1)
    if initial not in ("estimate", "rest"):
        raise ParameterError(f"initial must be 'estimate' or 'rest', got {initial!r}")
    from_rest = initial == "rest"
    p_max = max(n + m + 1 for n, m in cands) + 2
    if uu.size < 4 * p_max + max(dels):
        raise DataError(f"the record has {uu.size} samples, too few for {p_max} parameters "
                        f"(at least {4 * p_max + max(dels)})")
    val = None if validation is None else _as_record(validation, ts, "validation")
    if val is not None and not math.isclose(val.Ts, ts, rel_tol=1e-12):
        raise DataError(f"the validation record's Ts {val.Ts:g} s is not the record's "
                        f"{ts:g} s")
    ur = float(uu[0]) if u_rest is None else float(u_rest)
    # normalised data: O(1) coefficients whatever the units
    su = _rms(uu - ur) or 1.0
    sy = _rms(yy - yy.mean()) or 1.0
    un = (uu - ur) / su
    yn = yy / sy
    t = np.arange(uu.size) * ts
    Z = _regressors(t, trend)
    if val is not None:
        uv = (val.u - val.u_rest) / su
        yv = val.y / sy
        Zv = _regressors(np.arange(val.u.size) * ts, trend)
        sy_v = _rms(val.y - val.y.mean()) or 1.0
    def score(a: np.ndarray, b: np.ndarray, d: int, n_ic: int) -> tuple[float, float, float]:
        with np.errstate(all="ignore"):
            r = _perp(yn - delayed_filter(b, a, d, un), _basis(a, Z, n_ic))
            vr = vp = math.nan
            if val is not None:
                rv = _perp(yv - delayed_filter(b, a, d, uv), _basis(a, Zv, n_ic))
                vr = _rms(rv) * sy if np.all(np.isfinite(rv)) else math.inf
                vp = 100.0 * vr / sy_v
        fr = _rms(r) * sy
        return (fr if math.isfinite(fr) else math.inf), vr, vp

    rows: list[CandidateFit] = []
    fits: list[tuple[np.ndarray, np.ndarray]] = []
    for n, m in cands:
        # ARX for every delay; the output-error refinement for the best few by the ARX
        # model's simulation error (the delay's neighbourhood: the refinement does not
        # move the delay, and the ARX ranking of delays is sharp)
        starts = []
        for d in dels:
            n_ic = 0 if from_rest else max(n, d + m)
            a0, b0 = _arx(un, yn, Z, n, m, d, from_rest)
            a0 = _stabilise(a0)
            starts.append((score(a0, b0, d, n_ic)[0], d, a0, b0, n_ic))
        starts.sort(key=lambda x: x[0])
        for rank, (_fr0, d, a0, b0, n_ic) in enumerate(starts):
            refined = rank < refine_delays
            a, b = _refine(un, yn, Z, a0, b0, d, n_ic) if refined else (a0, b0)
            stable = bool(_max_pole(a) < 1.0 - 1e-9 and b.size > 0 and b[0] != 0.0)
            fr, vr, vp = score(a, b, d, n_ic)
            rows.append(CandidateFit(n, m, d, fr, 100.0 * fr / sy, vr, vp, stable, refined))
            fits.append((a, b))
    ok = [i for i, c in enumerate(rows) if c.stable and c.refined and math.isfinite(
        c.validation_rms if val is not None else c.fit_rms)]
    if not ok:
        raise DataError("no candidate order gives a stable fit (unstable or non-finite "
                        "for every (n, m, delay)); check the record (a loop at rest before "
                        "it, an input that excites it)")
    scores = {i: rows[i].validation_rms if val is not None else rows[i].fit_rms for i in ok}
    best = min(scores.values())
    near = [i for i in ok if scores[i] <= best * (1.0 + tol) + 1e-300]
    pick = min(near, key=lambda i: (rows[i].n_params, scores[i]))
    sel = rows[pick]
    a, b = fits[pick]
    model = DynamicsModel.from_transfer(b * (sy / su), a, ts, delay=sel.delay)
    warnings: list[str] = []
    overfit = False
    if val is None:
        warnings.append("no validation record: the order was selected on the fit error "
                        "(which always prefers more parameters up to the tolerance)")
    elif sel.validation_rms > overfit_ratio * max(sel.fit_rms, 1e-9 * sy):
        overfit = True
        warnings.append(f"overfit: the validation RMS error {sel.validation_rms:.3g} is "
                        f"{sel.validation_rms / sel.fit_rms:.2g} times the fit's "
                        f"{sel.fit_rms:.3g} (above {overfit_ratio:g}): the model fits the "
                        "record's noise or particulars (a longer record, lower orders), or "
                        "the loop is not linear at this amplitude")
    src = val if val is not None else DynamicsRecord(uu, yy, ts, ur, period, band)
    emp = empirical_response(src.u, src.y, ts, period=src.period,
                             band=src.band if src.band is not None else band)
    fb, rb = uncertainty_bound(model, emp, safety=safety)
    model = DynamicsModel(model.num, model.den, model.delay, ts, tuple(fb.tolist()),
                          tuple(rb.tolist()))
    return DynamicsIdentification(model, tuple(rows), sel, emp, overfit, val is not None,
                                  tuple(warnings))


def identify_record(record: DynamicsRecord, validation: DynamicsRecord | None = None,
                    **kwargs: Any) -> DynamicsIdentification:
    """:func:`identify_dynamics` on a :class:`DynamicsRecord` (its ``u_rest``, ``period``
    and ``band``), with an optional validation record; ``kwargs`` are the fit's
    settings (orders, delays, tol, safety, ...)."""
    return identify_dynamics(record.u, record.y, record.Ts, u_rest=record.u_rest,
                             period=record.period, band=record.band, validation=validation,
                             **kwargs)


def describe_table(result: DynamicsIdentification, rows: Sequence[CandidateFit] | None = None
                   ) -> str:
    """The selection table as text (one row per candidate, the selected one marked)."""
    lines = ["   n  m  d   fit %    validation %  stable  refined"]
    for c in sorted(rows if rows is not None else result.table,
                    key=lambda c: (c.n, c.m, c.delay)):
        mark = "*" if c == result.selected else " "
        vp = "-" if math.isnan(c.validation_pct) else f"{c.validation_pct:12.4g}"
        lines.append(f"{mark} {c.n:2d} {c.m:2d} {c.delay:2d} {c.fit_pct:8.4g} {vp:>14} "
                     f"{'yes' if c.stable else 'no':>7}  {'yes' if c.refined else 'no'}")
    return "\n".join(lines)
