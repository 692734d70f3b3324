r"""Loop margins of the built-in piezo controllers on the nominal linear plant.

Every built-in piezo controller is, away from its limits (no clamping, no switching
beyond the boundary layer, no faults), a linear time-invariant discrete system from the
sample ``y_k`` to the voltage ``v_k``.  With a *linear* hysteresis model
``H(v) = w v`` in place of the identified one, :func:`linearize` obtains that system,
``s_{k+1} = A s_k + B y_k``, ``v_k = C s_k + D y_k``, directly from the controller's
compiled kernel (one-sided differences about rest, which are exact for an affine map
up to rounding): whatever the kernel does -- observers, predictors, the delay handling
-- is what is analysed, with no second copy of the equations.

The plant is the linearised actuator behind the same linear model,
``m x'' + c x' + k x = k w v``, discretised exactly for the held voltage (ZOH), and the
bench's computation delay multiplies the loop by ``z^-delay`` (``simulate(...,
delay=True)``: the command computed at ``t_k`` is applied on ``[t_{k+1}, t_{k+2})``).
The loop broken at the plant input, for negative feedback, is

.. math:: L(z) = -C_c(z)\,G(z)\,z^{-d},\qquad C_c(z) = C (zI - A)^{-1} B + D,

and :func:`loop_margins` returns its phase margin (smallest over all gain crossovers),
the delay margin ``PM / omega_gc`` in samples (the extra delay that would destabilise
the loop), the gain margin, and the spectral radius of the closed loop (the margins
mean something only if the loop is stable, which the eigenvalues decide).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from piezodob._validation import check_int, check_positive
from piezodob.discrete import zoh
from piezodob.errors import ParameterError, PiezodobTypeError
from piezodob.hysteresis.pi import PrandtlIshlinskii

__all__ = ["LoopMargins", "closed_loop_matrix", "corner_margins", "frequency_response",
           "linearize", "loop_margins", "margin_grid", "margins_on", "plant_response",
           "plant_zoh"]

#: gain of the linear model used for the analysis [m/V] (any value: it cancels)
_W = 3.0e-6
_H = 1e-9  # perturbation of the differences (the map is affine: exact up to rounding)


@dataclass(frozen=True)
class LoopMargins:
    """Margins of a sampled loop (module docstring).

    Attributes
    ----------
    phase_margin_deg : float
        Smallest phase margin over the gain crossovers [deg] (``inf`` if none; negative
        at a crossover of a conditionally stable loop).
    crossover_rad_s : float
        The gain-crossover frequency of that margin [rad/s].
    delay_margin_samples : float
        Smallest ``(PM mod 360 deg) / omega_gc`` over the gain crossovers, in samples
        ``Ts``: the additional pure delay that makes a stable loop marginally stable.
    gain_margin : float
        Smallest factor ``1 / |L|`` at the phase crossovers (``inf`` if none).
    spectral_radius : float
        Largest closed-loop pole magnitude (< 1: stable).
    """

    phase_margin_deg: float
    crossover_rad_s: float
    delay_margin_samples: float
    gain_margin: float
    spectral_radius: float

    @property
    def stable(self) -> bool:
        """Whether every closed-loop pole lies inside the unit circle."""
        return self.spectral_radius < 1.0


def _linear_copy(controller: object) -> object:
    if not dataclasses.is_dataclass(controller) or not hasattr(controller, "model"):
        raise PiezodobTypeError(
            "loop margins need a built-in piezo controller (a dataclass with a model), got "
            f"{type(controller).__name__}")
    kw: dict[str, object] = {"model": PrandtlIshlinskii(np.array([0.0]), np.array([_W]))}
    if hasattr(controller, "observer_on"):
        kw["observer_on"] = 0.0  # the observer on from the start of the warm-up
    return dataclasses.replace(controller, **kw)  # type: ignore[type-var]


def linearize(controller: object, warmup: int = 5) -> tuple[np.ndarray, np.ndarray,
                                                            np.ndarray, np.ndarray]:
    """The controller's linear discrete system ``y -> v`` about rest (module docstring).

    Parameters
    ----------
    controller : built-in piezo controller
        Rebuilt with the linear model ``H(v) = 3e-6 v`` (its other settings kept).
    warmup : int, default 5
        Ticks at rest (``y = 0``, reference 0) before the operating point, so that the
        estimators have started (the observer is analysed switched on:
        ``observer_on`` is set to 0 in the copy).

    Returns
    -------
    A, B, C, D : numpy.ndarray
        ``s_{k+1} = A s_k + B y_k``, ``v_k = C s_k + D y_k`` (``B``, ``C`` vectors,
        ``D`` scalar array); ``s`` is the controller's whole state vector.
    """
    ctrl = _linear_copy(controller)
    warmup = check_int("warmup", warmup, minimum=1)
    s0 = ctrl.initial_state()  # type: ignore[attr-defined]
    n_sig = len(ctrl.signal_names)  # type: ignore[attr-defined]
    ref = np.zeros((3, 1))
    oracle = np.zeros(3)
    u = np.empty(1)
    sig = np.empty(n_sig)
    for k in range(warmup):
        ctrl.step(s0, k, np.array([0.0, 1.0]), ref, oracle, u, sig)  # type: ignore[attr-defined]

    def tick(s: np.ndarray, y: float) -> tuple[np.ndarray, float]:
        s = s.copy()
        ctrl.step(s, warmup, np.array([y, 1.0]), ref, oracle, u, sig)  # type: ignore[attr-defined]
        return s, float(u[0])

    f0, v0 = tick(s0, 0.0)
    n = s0.size
    A = np.empty((n, n))
    C = np.empty(n)
    for i in range(n):
        x = s0.copy()
        x[i] += _H
        fi, vi = tick(x, 0.0)
        A[:, i] = (fi - f0) / _H
        C[i] = (vi - v0) / _H
    fy, vy = tick(s0, _H)
    return _prune(A, (fy - f0) / _H, C, np.array((vy - v0) / _H))


def _prune(A: np.ndarray, B: np.ndarray, C: np.ndarray,
           D: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Drop the inert entries of the state (flags, counters, the memory of the linear
    model, unused slots): those no other entry and not the output depend on, and those
    that depend on nothing but themselves; repeated until none is left.  They carry
    eigenvalues 0 or 1 that are not modes of the loop."""
    keep = np.ones(A.shape[0], dtype=bool)
    while True:
        idx = np.nonzero(keep)[0]
        Ak = A[np.ix_(idx, idx)]
        off = Ak - np.diag(np.diag(Ak))
        used = (np.abs(off).sum(axis=0) > 0) | (C[idx] != 0)  # influences something
        moved = (np.abs(off).sum(axis=1) > 0) | (B[idx] != 0)  # influenced by something
        drop = idx[~(used & moved)]
        if drop.size == 0:
            break
        keep[drop] = False
    idx = np.nonzero(keep)[0]
    return A[np.ix_(idx, idx)], B[idx], C[idx], D


def plant_zoh(m: float, c: float, k: float, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """``(Ad, Bd)`` of ``m x'' + c x' + k x = k w v`` (state ``[x, x']``, input the voltage
    through the analysis model's gain ``w``) for a held voltage."""
    A = np.array([[0.0, 1.0], [-k / m, -c / m]])
    return zoh(A, np.array([0.0, k * _W / m]), Ts)


def closed_loop_matrix(controller: object, delay: int | None = None, *, m: float = 2.0,
                       c: float = 3000.0, k: float = 70000.0) -> np.ndarray:
    """One-tick matrix of the closed loop: plant ``[x, x']``, the voltage waiting out the
    bench's delay (if any), the controller state.  ``delay`` defaults to the
    controller's own ``delay``."""
    d = _delay_of(controller, delay)
    return _closed_loop(linearize(controller), float(controller.Ts),  # type: ignore[attr-defined]
                        d, m, c, k)


Linear = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def _closed_loop(lin: Linear, Ts: float, d: int, m: float, c: float, k: float) -> np.ndarray:
    Ac, Bc, Cc, Dc = lin
    Ad, Bd = plant_zoh(m, c, k, Ts)
    n = Ac.shape[0]
    H = np.array([1.0, 0.0])
    if d == 0:
        # v_k = C s_k + D x_k  acts on the period k
        top = np.hstack([Ad + float(Dc) * np.outer(Bd, H), np.outer(Bd, Cc)])
        bot = np.hstack([np.outer(Bc, H), Ac])
        return np.vstack([top, bot])
    # state [x, x', v_pending, s]: the pending voltage acts now, the new one waits
    M = np.zeros((3 + n, 3 + n))
    M[:2, :2] = Ad
    M[:2, 2] = Bd
    M[2, :2] = float(Dc) * H
    M[2, 3:] = Cc
    M[3:, :2] = np.outer(Bc, H)
    M[3:, 3:] = Ac
    return M


def _delay_of(controller: object, delay: int | None) -> int:
    if delay is None:
        delay = int(getattr(controller, "delay", 0))
    return check_int("delay", delay, 0, 1)


def loop_margins(controller: object, delay: int | None = None, *, m: float = 2.0,
                 c: float = 3000.0, k: float = 70000.0, n_freq: int = 4000) -> LoopMargins:
    """Margins of ``controller`` on the linear plant ``(m, c, k)`` with ``delay`` samples
    of computation delay (default: the delay the controller is told it runs with).

    Parameters
    ----------
    controller : built-in piezo controller
        ``PIDFeedforward``, ``ADRCFeedforward``, ``ADRC1Feedforward``, ``PiezoSMC``,
        ``PiezoSMC1``, ``InverseFeedforward`` (no feedback: no crossover).
    delay : {0, 1}, optional
        The bench's delay.
    m, c, k : float
        The true linear plant [kg, N s/m, N/m]; default Table 1.
    n_freq : int, default 4000
        Log-spaced frequencies from 0.1 rad/s to Nyquist (crossovers are refined by
        Brent's method).

    Returns
    -------
    LoopMargins
    """
    d = _delay_of(controller, delay)
    for name, val in (("m", m), ("c", c), ("k", k)):
        check_positive(name, val)
    n_freq = check_int("n_freq", n_freq, minimum=100)
    return _margins(linearize(controller), float(controller.Ts),  # type: ignore[attr-defined]
                    d, m, c, k, n_freq)


def corner_margins(controller: object, spread: float = 0.2, delay: int | None = None, *,
                   m: float = 2.0, c: float = 3000.0, k: float = 70000.0,
                   n_freq: int = 1500) -> list[tuple[tuple[float, float, float], LoopMargins]]:
    """:func:`loop_margins` on the ``2^3`` corners ``(m, c, k) (1 +/- spread)`` (the
    controller linearised once): ``[((m_i, c_i, k_i), LoopMargins), ...]``."""
    d = _delay_of(controller, delay)
    spread = check_positive("spread", spread)
    if not spread < 1.0:
        raise ParameterError(f"spread must be < 1 (a relative change), got {spread!r}")
    lin = linearize(controller)
    Ts = float(controller.Ts)  # type: ignore[attr-defined]
    out = []
    for fm, fc, fk in itertools.product((1 - spread, 1 + spread), repeat=3):
        p = (m * fm, c * fc, k * fk)
        out.append((p, _margins(lin, Ts, d, *p, n_freq)))
    return out


def frequency_response(lin: Linear, Ts: float, d: int, m: float, c: float, k: float,
                       w: np.ndarray) -> np.ndarray:
    r"""The loop ``L(e^{j omega Ts}) = -C_c G z^{-d}`` at the frequencies ``w`` (module
    docstring): the one place the loop's frequency response is computed.

    Parameters
    ----------
    lin : tuple of ndarray
        ``(A, B, C, D)`` of the controller (:func:`linearize`).
    Ts : float
        Sampling period [s].
    d : int
        Samples of computation delay.
    m, c, k : float
        The linear plant [kg, N s/m, N/m].
    w : ndarray
        Frequencies [rad/s], below Nyquist.

    Returns
    -------
    ndarray of complex
    """
    return _response(lin, plant_zoh(m, c, k, Ts), Ts, d, w)


def _response(lin: Linear, plant: tuple[np.ndarray, np.ndarray], Ts: float, d: int,
              w: np.ndarray) -> np.ndarray:
    """:func:`frequency_response` with the plant's ZOH ``(Ad, Bd)`` given."""
    Ac, Bc, Cc, Dc = lin
    z = np.exp(1j * np.asarray(w, dtype=float) * Ts)
    n = Ac.shape[0]
    if n:
        Cz = np.linalg.solve(z[:, None, None] * np.eye(n) - Ac,
                             np.broadcast_to(Bc.astype(complex), (z.size, n))[..., None])
        ctrl = Cz[:, :, 0] @ Cc + complex(Dc)
    else:
        ctrl = np.full(z.size, complex(Dc))
    return np.asarray(-ctrl * _plant_response(plant, z) * z ** (-d))


def _plant_response(plant: tuple[np.ndarray, np.ndarray], z: np.ndarray) -> np.ndarray:
    """The held voltage to position ``G(z)`` of the ZOH plant ``(Ad, Bd)`` at ``z``."""
    Ad, Bd = plant
    Gz = np.linalg.solve(z[:, None, None] * np.eye(2) - Ad,
                         np.broadcast_to(Bd.astype(complex), (z.size, 2))[..., None])
    return np.asarray(Gz[:, 0, 0])


def plant_response(m: float, c: float, k: float, Ts: float, w: np.ndarray) -> np.ndarray:
    """``G(e^{j omega Ts})`` of the ZOH plant :func:`plant_zoh` (held voltage through the
    analysis gain to position), the factor of :func:`frequency_response`'s loop.

    Parameters
    ----------
    m, c, k : float
        The linear plant [kg, N s/m, N/m].
    Ts : float
        Sampling period [s].
    w : ndarray
        Frequencies [rad/s], below Nyquist.

    Returns
    -------
    ndarray of complex
    """
    return _plant_response(plant_zoh(m, c, k, Ts), np.exp(1j * np.asarray(w, float) * Ts))


def margin_grid(n_freq: int, Ts: float) -> np.ndarray:
    """The ``n_freq`` log-spaced frequencies [rad/s] from 0.1 rad/s to (just below)
    Nyquist on which the margins' crossovers are bracketed."""
    return np.geomspace(0.1, math.pi / Ts * (1 - 1e-9), n_freq)


def margins_on(lin: Linear, Ts: float, d: int, m: float, c: float, k: float,
               w: np.ndarray) -> tuple[np.ndarray, LoopMargins]:
    """The loop's response on the increasing grid ``w`` and its margins, each crossover
    bracketed by the grid and refined on the exact response (Brent's method, relative
    tolerance ``1e-12``).

    Parameters
    ----------
    lin, Ts, d, m, c, k
        As :func:`frequency_response`.
    w : ndarray
        Increasing frequencies [rad/s] (:func:`margin_grid`); a crossover between two
        of them is found, one that two neighbours hide (an even number of crossings
        within one interval) is not.

    Returns
    -------
    L : ndarray of complex
        ``frequency_response`` on ``w``.
    margins : LoopMargins
    """
    from scipy.optimize import brentq

    plant = plant_zoh(m, c, k, Ts)

    def loop(x: float) -> complex:
        return complex(_response(lin, plant, Ts, d, np.array([x]))[0])

    def refine(f: Callable[[float], float], lo: float, hi: float) -> float:
        # the grid's batched response and the one-point one differ in the last bits:
        # a grid point within rounding of the crossing may show no sign change here
        flo, fhi = f(lo), f(hi)
        if flo == 0.0 or fhi == 0.0 or (flo > 0.0) == (fhi > 0.0):
            return lo if abs(flo) <= abs(fhi) else hi
        return float(brentq(f, lo, hi, xtol=1e-300, rtol=1e-12, maxiter=200))

    Ls = _response(lin, plant, Ts, d, w)
    pm, wpm, dm = math.inf, math.nan, math.inf
    g = np.abs(Ls) - 1.0
    for i in np.nonzero(np.sign(g[:-1]) != np.sign(g[1:]))[0]:
        wc = refine(lambda x: abs(loop(x)) - 1.0, w[i], w[i + 1])
        ph = math.degrees(np.angle(loop(wc)))
        margin = (ph + 180.0 + 180.0) % 360.0 - 180.0
        if margin < pm:
            pm, wpm = margin, wc
        # the extra delay that turns this crossover onto -1 (phase lag wc * tau)
        dm = min(dm, math.radians(margin % 360.0) / wc / Ts)
    gm = math.inf
    im = Ls.imag
    for i in np.nonzero(np.sign(im[:-1]) != np.sign(im[1:]))[0]:
        if Ls[i].real >= 0.0 and Ls[i + 1].real >= 0.0:
            continue
        wp = refine(lambda x: loop(x).imag, w[i], w[i + 1])
        Lp = loop(wp)
        if Lp.real < 0.0:
            gm = min(gm, 1.0 / abs(Lp))
    rho = float(np.max(np.abs(np.linalg.eigvals(_closed_loop(lin, Ts, d, m, c, k)))))
    return Ls, LoopMargins(float(pm), float(wpm), float(dm), float(gm), rho)


def _margins(lin: Linear, Ts: float, d: int, m: float, c: float, k: float,
             n_freq: int) -> LoopMargins:
    return margins_on(lin, Ts, d, m, c, k, margin_grid(n_freq, Ts))[1]
