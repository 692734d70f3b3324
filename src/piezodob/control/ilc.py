"""Iterative learning control: the learning law, written once.

A trial (or one period of a periodic motion) of ``n`` ticks gives the error
``e_j = r - y_j`` (target minus measured) under the correction ``delta_j`` that shapes
the loop's input (:mod:`piezodob.control.shaping`).  The next correction is

    delta_{j+1} = Q (delta_j + g L e_j)

with ``L`` the learning filter (the loop model's regularised inverse, or a P/PD-type
law with a lead), ``g`` the learning gain and ``Q`` a zero-phase low-pass robustness
filter.  Both filters act in the frequency domain: exactly (circulant) on one period of
a periodic signal; on a finite trial ``L`` acts on the error zero-padded to twice its
length (its non-causal lead does not wrap around) and ``Q`` on ``delta + g L e`` held at
its end values beyond the trial (so that ``Q`` does not pull the correction towards the
zeros of a padding at both ends of every trial).

Convergence (``docs/theory.md``, "Iterative learning control"): with the loop
``y = G (r + delta)`` plus a repeating part, the error obeys
``e_{j+1} = Q (1 - g G L) e_j + (1 - Q) (...)`` at each frequency, so the error's
spectrum contracts monotonically, frequency by frequency, where

    rho(f) = |Q(f)| |1 - g L(f) G(f)| < 1 ,

and for every true loop ``G_true = G (1 + Delta)``, ``|Delta(f)| <= W(f)``, where

    rho_W(f) = |Q(f)| (|1 - g L G| + g |L G| W(f)) < 1 .

:func:`convergence` evaluates both on a frequency grid; ``W`` is the larger of the
model's identified bound and a required robustness envelope
(:class:`Robustness`: a relative gain error and a number of samples of unmodelled
delay).  :func:`design_filter` with ``q_cutoff_hz=None`` picks the highest cutoff of
``Q`` for which the robust condition holds with a margin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import numpy as np

from piezodob._validation import check_finite, check_in_range, check_int, check_positive
from piezodob.errors import DataError, ParameterError

__all__ = [
    "GUARD_TOLERANCE",
    "LAWS",
    "MIN_BAND_BINS",
    "ConvergenceCheck",
    "LearningFilter",
    "LoopModel",
    "Robustness",
    "convergence",
    "derivatives",
    "design_filter",
    "guard_stop",
    "noise_cutoff",
    "update",
]

#: the learning laws: the model's inverse, P-type, PD-type
LAWS = ("inverse", "p", "pd")
Law = Literal["inverse", "p", "pd"]

#: relative growth of the error from one trial to the next that the divergence guard
#: counts as growth (the trial-to-trial scatter of a noisy RMS is below it)
GUARD_TOLERANCE = 0.05
#: bins below which :func:`noise_cutoff` makes one band of the lowest frequencies
MIN_BAND_BINS = 32
#: the robust condition's margin: rho_W <= 1 - MARGIN where Q passes (design)
MARGIN = 0.1
#: frequencies of the convergence check, per decade, from 1e-3 of Nyquist to Nyquist
_PER_DECADE = 200


class LoopModel(Protocol):
    """What the learning law needs of a loop model
    (:class:`piezodob.control.dynamics.DynamicsModel` is one)."""

    @property
    def Ts(self) -> float:  # noqa: N802 - the sampling period's usual name
        """Sampling period [s]."""

    def frequency_response(self, f_hz: Any) -> np.ndarray:
        """The complex response at the frequencies ``f_hz`` [Hz]."""

    def uncertainty(self, f_hz: Any) -> np.ndarray:
        """The relative error bound at ``f_hz`` (0 where none is known)."""


@dataclass(frozen=True)
class Robustness:
    """The model error a learning design must tolerate besides the identified bound.

    Parameters
    ----------
    gain : float, default 0.2
        Relative gain error of the true loop, in ``[0, 1)``.
    delay : int, default 1
        Samples of delay the model may miss, ``>= 0``.
    """

    gain: float = 0.2
    delay: int = 1

    def __post_init__(self) -> None:
        g = check_finite("robustness gain", self.gain)
        if not 0.0 <= g < 1.0:
            raise ParameterError(f"robustness gain must be in [0, 1), got {g!r}")
        object.__setattr__(self, "gain", g)
        object.__setattr__(self, "delay", check_int("robustness delay", self.delay,
                                                    minimum=0))

    def envelope(self, f_hz: np.ndarray, Ts: float) -> np.ndarray:
        """``max |(1 + eps) exp(-j 2 pi f Ts m) - 1|`` over ``|eps| <= gain``,
        ``0 <= m <= delay`` (the worst relative error of such a loop) at ``f_hz``."""
        theta = 2.0 * math.pi * np.asarray(f_hz, dtype=float) * Ts
        worst = np.zeros_like(theta)
        for m in range(self.delay + 1):
            rot = np.exp(-1j * theta * m)
            for scale in (1.0 - self.gain, 1.0 + self.gain):
                worst = np.maximum(worst, np.abs(scale * rot - 1.0))
        return worst


@dataclass(frozen=True)
class LearningFilter:
    """The learning law's filters: ``L``, ``Q`` and the gain (build with
    :func:`design_filter`).

    Parameters
    ----------
    Ts : float
        Sampling period [s].
    law : {"inverse", "p", "pd"}
        ``"inverse"``: ``L = conj(G) / (|G|^2 + (reg |G(0)|)^2)`` (the model's
        regularised inverse, its delay led exactly); ``"p"``: ``L = kp z^lead``;
        ``"pd"``: ``L = (kp + kd (1 - z^-1)) z^lead``.
    gain : float
        Learning gain ``g`` in ``(0, 2)``.
    q_cutoff_hz : float
        Cutoff of ``Q(f) = 1 / (1 + (f / fc)^(2 q_order))`` (real: zero phase), in
        ``(0, Nyquist]``.
    q_order : int, default 4
        Order of ``Q``'s roll-off.
    model : LoopModel or None
        The loop model (needed by ``"inverse"``).
    kp, kd : float
        P and D gains of the P/PD laws.
    lead : int
        Samples of lead of the P/PD laws, ``>= 0``.
    regularization : float, default 1e-3
        The inverse's regularisation, relative to ``|G(0)|``.
    """

    Ts: float
    law: Law
    gain: float
    q_cutoff_hz: float
    q_order: int = 4
    model: LoopModel | None = field(default=None, compare=False)
    kp: float = 1.0
    kd: float = 0.0
    lead: int = 0
    regularization: float = 1e-3

    def __post_init__(self) -> None:
        Ts = check_positive("Ts", self.Ts)
        object.__setattr__(self, "Ts", Ts)
        if self.law not in LAWS:
            raise ParameterError(f"law must be one of {', '.join(LAWS)}, got {self.law!r}")
        g = check_finite("gain", self.gain)
        if not 0.0 < g < 2.0:
            raise ParameterError(f"gain must be in (0, 2), got {g!r}")
        object.__setattr__(self, "gain", g)
        fc = check_in_range("q_cutoff_hz", self.q_cutoff_hz, 0.0, 0.5 / Ts)
        if fc == 0.0:
            raise ParameterError(f"q_cutoff_hz must be in (0, {0.5 / Ts:g}], got 0.0")
        object.__setattr__(self, "q_cutoff_hz", fc)
        object.__setattr__(self, "q_order", check_int("q_order", self.q_order, minimum=1))
        object.__setattr__(self, "kp", check_finite("kp", self.kp))
        object.__setattr__(self, "kd", check_finite("kd", self.kd))
        object.__setattr__(self, "lead", check_int("lead", self.lead, minimum=0))
        object.__setattr__(self, "regularization",
                           check_positive("regularization", self.regularization))
        if self.law == "inverse":
            if self.model is None:
                raise ParameterError("law 'inverse' needs a loop model, got model=None")
            if not math.isclose(float(self.model.Ts), Ts, rel_tol=1e-12):
                raise ParameterError(f"the model's Ts={self.model.Ts!r} differs from "
                                     f"Ts={Ts!r}")

    def q_response(self, f_hz: Any) -> np.ndarray:
        """``Q(f)`` (real, in ``(0, 1]``) at ``f_hz`` [Hz]."""
        f = np.abs(np.asarray(f_hz, dtype=float))
        return 1.0 / (1.0 + (f / self.q_cutoff_hz) ** (2 * self.q_order))

    def learning_response(self, f_hz: Any) -> np.ndarray:
        """``L(f)`` (complex) at ``f_hz`` [Hz] (negative frequencies give the
        conjugate: ``L`` is a real filter)."""
        f = np.asarray(f_hz, dtype=float)
        if self.law == "inverse":
            if self.model is None:  # pragma: no cover - refused in __post_init__
                raise ParameterError("law 'inverse' needs a loop model")
            G = _response(self.model, f)
            g0 = abs(complex(_response(self.model, np.zeros(1))[0]))
            reg = (self.regularization * g0) ** 2
            return np.conj(G) / (np.abs(G) ** 2 + reg)
        w = 2.0 * math.pi * f * self.Ts
        lead = np.exp(1j * w * self.lead)
        if self.law == "p":
            return self.kp * lead
        return (self.kp + self.kd * (1.0 - np.exp(-1j * w))) * lead


def _response(model: LoopModel, f: np.ndarray) -> np.ndarray:
    """``G(f)`` for any real ``f`` (``G(-f) = conj(G(f))``)."""
    G = np.asarray(model.frequency_response(np.abs(f)), dtype=complex)
    return np.where(f < 0, np.conj(G), G)


@dataclass(frozen=True)
class ConvergenceCheck:
    """The monotone-convergence check of a learning filter on a loop model.

    Attributes
    ----------
    f_hz : ndarray
        The frequencies checked [Hz], up to Nyquist.
    rho : ndarray
        ``|Q (1 - g L G)|`` there (the nominal contraction).
    rho_robust : ndarray
        ``|Q| (|1 - g L G| + g |L G| W)`` there (the worst over the bound ``W``).
    bound : ndarray
        ``W``: the larger of the model's identified bound and the robustness envelope.
    """

    f_hz: np.ndarray
    rho: np.ndarray
    rho_robust: np.ndarray
    bound: np.ndarray

    @property
    def peak(self) -> float:
        """``max rho``."""
        return float(self.rho.max())

    @property
    def peak_robust(self) -> float:
        """``max rho_robust``."""
        return float(self.rho_robust.max())

    @property
    def monotone(self) -> bool:
        """Whether the nominal loop converges monotonically (``max rho < 1``)."""
        return self.peak < 1.0

    @property
    def robust(self) -> bool:
        """Whether every loop within the bound does (``max rho_robust < 1``)."""
        return self.peak_robust < 1.0

    @property
    def f_peak_hz(self) -> float:
        """Where ``rho_robust`` peaks [Hz]."""
        return float(self.f_hz[int(np.argmax(self.rho_robust))])

    def summary(self) -> dict[str, Any]:
        """The check as JSON-able numbers (what the reports and ``--json`` show)."""
        return {"monotone": self.monotone, "robust": self.robust,
                "peak_rho": self.peak, "peak_rho_robust": self.peak_robust,
                "f_peak_hz": self.f_peak_hz}


def check_frequencies(Ts: float, n: int = 0) -> np.ndarray:
    """The check's grid: log-spaced from ``1e-3`` of Nyquist to Nyquist, plus the
    bins of an ``n``-point period (``n > 0``)."""
    nyq = 0.5 / Ts
    grid = nyq * np.logspace(-3.0, 0.0, 3 * _PER_DECADE + 1)
    if n > 0:
        grid = np.union1d(grid, np.fft.rfftfreq(n, Ts)[1:])
    return grid


def convergence(filt: LearningFilter, model: LoopModel, *,
                robustness: Robustness | None = None,
                f_hz: Any = None) -> ConvergenceCheck:
    """The monotone-convergence check of ``filt`` on ``model`` (module docstring).

    Parameters
    ----------
    filt : LearningFilter
        The learning law.
    model : LoopModel
        The loop model ``G`` (its ``uncertainty`` is the identified bound).
    robustness : Robustness, optional
        The envelope required besides the identified bound (default
        ``Robustness()``: 20 % gain, one sample of delay).
    f_hz : array_like, optional
        The frequencies to check (default :func:`check_frequencies`).

    Returns
    -------
    ConvergenceCheck
    """
    robustness = Robustness() if robustness is None else robustness
    f = check_frequencies(filt.Ts) if f_hz is None else np.asarray(f_hz, dtype=float)
    if f.ndim != 1 or f.size == 0 or not np.all(np.isfinite(f)) or np.any(f < 0):
        raise ParameterError("f_hz must be a non-empty 1-D array of finite frequencies "
                             ">= 0")
    G = _response(model, f)
    LG = filt.learning_response(f) * G
    Q = filt.q_response(f)
    W = np.maximum(np.asarray(model.uncertainty(f), dtype=float),
                   robustness.envelope(f, filt.Ts))
    rho = Q * np.abs(1.0 - filt.gain * LG)
    rho_w = Q * (np.abs(1.0 - filt.gain * LG) + filt.gain * np.abs(LG) * W)
    return ConvergenceCheck(f, rho, rho_w, W)


def design_filter(model: LoopModel | None, *, Ts: float | None = None,
                  law: Law = "inverse", gain: float = 0.5,
                  q_cutoff_hz: float | None = None, q_order: int = 4,
                  kp: float = 1.0, kd: float = 0.0, lead: int | None = None,
                  robustness: Robustness | None = None) -> LearningFilter:
    """A learning filter for ``model``: with ``q_cutoff_hz=None``, ``Q``'s cutoff is
    the highest (on a grid of 1/24-decade steps up to Nyquist) for which the robust
    condition ``rho_W <= 1 - MARGIN`` holds at every frequency.

    Parameters
    ----------
    model : LoopModel or None
        The loop model (``None`` only for the P/PD laws with an explicit
        ``q_cutoff_hz`` and ``lead``, and ``Ts``).
    Ts : float, optional
        Sampling period; default the model's.
    law : {"inverse", "p", "pd"}
        The learning law (:class:`LearningFilter`).
    gain : float, default 0.5
        Learning gain.
    q_cutoff_hz : float, optional
        ``Q``'s cutoff; default chosen as above.
    q_order : int, default 4
        ``Q``'s order.
    kp, kd : float
        P/PD gains.
    lead : int, optional
        P/PD lead; default the sample at which the model's step response first reaches
        half its final value (its delay, in effect).
    robustness : Robustness, optional
        Default ``Robustness()``.

    Returns
    -------
    LearningFilter

    Raises
    ------
    ParameterError
        No cutoff satisfies the robust condition, or missing model information.
    """
    if Ts is None:
        if model is None:
            raise ParameterError("design_filter needs Ts when model is None")
        Ts = float(model.Ts)
    if lead is None:
        lead = 0 if model is None or law == "inverse" else _half_rise(model, Ts)
    if q_cutoff_hz is not None:
        return LearningFilter(Ts, law, gain, q_cutoff_hz, q_order, model, kp, kd, lead)
    if model is None:
        raise ParameterError("design_filter needs a model to choose q_cutoff_hz; give "
                             "q_cutoff_hz")
    nyq = 0.5 / Ts
    best = None
    for fc in nyq * np.logspace(-3.0, 0.0, 73):
        filt = LearningFilter(Ts, law, gain, float(fc), q_order, model, kp, kd, lead)
        if convergence(filt, model, robustness=robustness).peak_robust <= 1.0 - MARGIN:
            best = filt
    if best is None:
        raise ParameterError(
            f"no Q cutoff up to Nyquist ({nyq:g} Hz) makes the {law} law with gain {gain:g} "
            f"converge robustly (max rho_W <= {1.0 - MARGIN:g}); lower the gain or the "
            "robustness requirement")
    return best


def _half_rise(model: LoopModel, Ts: float) -> int:
    """The first sample at which the model's step response reaches half its final
    value (from the frequency response: the step response of ``G``)."""
    n = 4096
    f = np.fft.rfftfreq(n, Ts)
    h = np.fft.irfft(_response(model, f), n)  # the impulse response (circular)
    step = np.cumsum(h[: n // 2])
    final = step[-1]
    if not np.isfinite(final) or final == 0.0:
        return 0
    above = np.nonzero(step / final >= 0.5)[0]
    return int(above[0]) if above.size else 0


def _spectra(x: np.ndarray, periodic: bool) -> tuple[np.ndarray, int]:
    n = x.size
    n_fft = n if periodic else 2 * n
    return np.fft.rfft(x, n_fft), n_fft


def _signal(name: str, x: Any) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim != 1 or a.size < 2:
        raise DataError(f"{name} must be a 1-D array of at least 2 samples, got shape "
                        f"{a.shape}")
    bad = np.nonzero(~np.isfinite(a))[0]
    if bad.size:
        raise DataError(f"{name} is not finite at index {int(bad[0])} ({a[bad[0]]!r})")
    return a


def update(filt: LearningFilter, delta: Any, error: Any, *,
           periodic: bool) -> np.ndarray:
    """One learning step: ``Q (delta + g L error)`` (module docstring).

    Parameters
    ----------
    filt : LearningFilter
        The learning law.
    delta : array_like
        The correction of this trial (or period), ``(n,)`` [m].
    error : array_like
        Its error ``r - y``, ``(n,)`` [m].
    periodic : bool
        ``True``: one period of a periodic signal (circular filtering); ``False``: a
        finite trial (``L`` on the error zero-padded to ``2 n``, ``Q`` on the result
        held at its end values beyond the trial).

    Returns
    -------
    ndarray
        The next correction, ``(n,)``.
    """
    d = _signal("delta", delta)
    e = _signal("error", error)
    if d.size != e.size:
        raise DataError(f"delta and error must have the same length, got {d.size} and "
                        f"{e.size}")
    if periodic:
        D, n_fft = _spectra(d, True)
        E, _ = _spectra(e, True)
        f = np.fft.rfftfreq(n_fft, filt.Ts)
        return _real_irfft(filt.q_response(f) * (D + filt.gain * filt.learning_response(f)
                                                 * E), n_fft)
    # a trial: L on the zero-padded error (its lead must not wrap around); Q on
    # delta + g L e held at its end values beyond the trial, so that Q does not pull the
    # correction towards the zeros of a padding at both ends of every trial
    n = d.size
    E, n_fft = _spectra(e, False)
    f = np.fft.rfftfreq(n_fft, filt.Ts)
    v = d + _real_irfft(filt.gain * filt.learning_response(f) * E, n_fft)[:n]
    pad = n // 2 + 1
    held = np.concatenate([np.full(pad, v[0]), v, np.full(pad, v[-1])])
    f_held = np.fft.rfftfreq(held.size, filt.Ts)
    return _real_irfft(filt.q_response(f_held) * np.fft.rfft(held), held.size)[pad:pad + n]


def _real_irfft(spectrum: np.ndarray, n: int) -> np.ndarray:
    """``irfft`` of a real signal's spectrum (an even length's Nyquist bin taken real)."""
    if n % 2 == 0:
        spectrum = spectrum.copy()
        spectrum[-1] = spectrum[-1].real
    return np.fft.irfft(spectrum, n)


def derivatives(delta: Any, Ts: float, *, periodic: bool) -> np.ndarray:
    """The rows ``(delta, delta', delta'')`` of a correction, ``(n, 3)``.

    Parameters
    ----------
    delta : array_like
        ``(n,)`` [m].
    Ts : float
        Sampling period [s].
    periodic : bool
        ``True``: spectral derivatives of one period (exact for a band-limited periodic
        signal; the Nyquist bin's odd derivative is 0); ``False``: central
        differences (second order inside, one-sided at the ends).

    Returns
    -------
    ndarray
        ``(n, 3)`` [m, m/s, m/s^2].
    """
    d = _signal("delta", delta)
    Ts = check_positive("Ts", Ts)
    n = d.size
    out = np.empty((n, 3))
    out[:, 0] = d
    if periodic:
        D = np.fft.rfft(d)
        jw = 2j * math.pi * np.fft.rfftfreq(n, Ts)
        d1 = jw * D
        if n % 2 == 0:
            d1[-1] = 0.0
        out[:, 1] = np.fft.irfft(d1, n)
        out[:, 2] = np.fft.irfft(jw * jw * D, n)
    else:
        out[:, 1] = np.gradient(d, Ts, edge_order=2) if n >= 3 else np.gradient(d, Ts)
        dd = np.empty(n)
        if n >= 3:
            dd[1:-1] = (d[2:] - 2.0 * d[1:-1] + d[:-2]) / (Ts * Ts)
            dd[0], dd[-1] = dd[1], dd[-2]
        else:
            dd[:] = 0.0
        out[:, 2] = dd
    return out


def noise_cutoff(error_a: Any, error_b: Any, Ts: float, *, gain: float,
                 per_octave: int = 3) -> float:
    """The highest frequency up to which learning pays against the noise, from two
    errors of the same trial under independent noise.

    With ``A``, ``B`` the spectra of the two errors, the noise's power per bin is
    ``N = |A - B|^2 / 2`` (the difference holds twice one realisation's noise) and the
    repeating error's ``R = |(A + B) / 2|^2 - N / 2``.  Learning a band where
    ``L G = 1`` removes ``R`` and injects the noise the correction accumulates, in the
    steady state ``g / (2 - g)`` of ``N`` (the recursion ``delta <- delta + g L e`` on
    white noise), so it pays where ``R > g / (2 - g) N``.  Both powers are summed over
    bands of ``1 / per_octave`` octave (a line spectrum against a flat one; the
    frequencies below :data:`MIN_BAND_BINS` bins make one band), and a band must pay by
    more than the estimate's own scatter: on ``M`` bins of noise alone the
    estimate of ``R`` is ``sum Re(A conj(B))``, of mean 0 and standard deviation
    ``sqrt(M / 2)`` times one bin's noise power, i.e. ``1 / sqrt(2 M)`` of ``N``, so a
    band pays when ``R > (g / (2 - g) + 3 / sqrt(2 M)) N`` (three standard deviations:
    a band of noise alone passes about once in 700).

    Parameters
    ----------
    error_a, error_b : array_like
        The two errors ``(n,)`` [m] (windowed as the learning sees them).
    Ts : float
        Sampling period [s].
    gain : float
        The learning gain ``g`` in ``(0, 2)``.
    per_octave : int, default 3
        Bands per octave.

    Returns
    -------
    float
        The upper edge [Hz] of the highest band where learning pays (at most Nyquist);
        when none does, the lowest band's lower edge (``Q`` then passes little more than
        the trial's mean).
    """
    a = _signal("error_a", error_a)
    b = _signal("error_b", error_b)
    if a.size != b.size:
        raise DataError(f"error_a and error_b must have the same length, got {a.size} and "
                        f"{b.size}")
    Ts = check_positive("Ts", Ts)
    g = check_finite("gain", gain)
    if not 0.0 < g < 2.0:
        raise ParameterError(f"gain must be in (0, 2), got {g!r}")
    per_octave = check_int("per_octave", per_octave, minimum=1)
    A, B = np.fft.rfft(a), np.fft.rfft(b)
    f = np.fft.rfftfreq(a.size, Ts)
    noise = np.abs(A - B) ** 2 / 2.0
    rep = np.abs((A + B) / 2.0) ** 2 - noise / 2.0
    nyq = 0.5 / Ts
    # bands of at least ~8 bins (a third octave at f spans 0.26 f): below 32 bins, one
    # band; the ratio of the two estimates is far from normal over fewer bins
    f_lo = min(max(MIN_BAND_BINS * (f[1] if f.size > 1 else nyq), nyq * 2.0 ** -12), nyq)
    n_bands = math.ceil(per_octave * math.log2(nyq / f_lo)) if nyq > f_lo else 1
    edges = f_lo * 2.0 ** (np.arange(n_bands + 1) / per_octave)
    edges[-1] = nyq
    band = np.minimum(np.searchsorted(edges, f, side="right") - 1, n_bands - 1)  # -1: below
    keep = (band >= 0) & (band < n_bands)
    r = np.bincount(band[keep], weights=rep[keep], minlength=n_bands)
    n = np.bincount(band[keep], weights=noise[keep], minlength=n_bands)
    below = f < f_lo  # the lowest bins (DC): learned with the first band
    if below.any():
        r[0] += rep[below].sum()
        n[0] += noise[below].sum()
    m = np.bincount(band[keep], minlength=n_bands).astype(float)
    m[0] += np.count_nonzero(below)
    pays = np.flatnonzero(r > (g / (2.0 - g) + 3.0 / np.sqrt(2.0 * np.maximum(m, 1.0))) * n)
    return float(edges[pays[-1] + 1]) if pays.size else float(edges[0])


def guard_stop(history: list[float], tol: float = GUARD_TOLERANCE,
               scatter: list[float] | None = None, *, what: str = "trial") -> str | None:
    """Why the divergence guard stops the learning after the last trial (``None``: go
    on): the last error exceeds the first's (learning made it worse than not learning),
    or it grew twice in a row, each time by more than ``tol`` of the one before plus that
    trial's ``scatter`` (the part of its error that does not repeat, when it is measured:
    the noise's own scatter is not growth).

    Parameters
    ----------
    history : list of float
        The watched error (an RMS) of each trial so far, the first (unlearned) first.
    tol : float, default GUARD_TOLERANCE
        Relative growth that counts.
    scatter : list of float, optional
        Per trial, an allowance added to the growth threshold (default none).
    what : str, default "trial"
        What a trial is called in the reason ("trial", "iteration").

    Returns
    -------
    str or None
        The reason, one line.
    """
    if len(history) >= 2 and history[-1] > history[0]:
        return (f"guard: the measured error {history[-1]:.4g} um exceeds the first "
                f"{what}'s {history[0]:.4g} um")
    sc = [0.0] * len(history) if scatter is None else scatter
    if len(history) >= 3 and all(history[-i] > (1.0 + tol) * history[-i - 1] + sc[-i]
                                 for i in (1, 2)):
        return (f"guard: the measured error grew for two {what}s in a row "
                f"({history[-3]:.4g} -> {history[-2]:.4g} -> {history[-1]:.4g} um)")
    return None
