r"""Exact discretisation of the piezo mechanics and creep over one sampling period.

Model over one period
---------------------
Over ``[t_k, t_k + Ts]`` the amplifier voltage is held, so the hysteresis output
``x_h`` is constant and the plant of :mod:`piezodob.plants.piezo` is linear with a
known input (``tau = t - t_k``)::

    m x1'' = k X_s - f(tau) - c x1' - k x1 - f2
    f2     = k2 (x1 - x2) + c2 (x1' - x2')       (second mode; else f2 = 0, x2, x2' frozen)
    m2 x2'' = f2
    X_s    = x_h + sum_i c_i (z_i - w_i x_h)
    z_i'   = (x_h - z_i) / tau_i

With ``xi = [mech, z]`` (``mech = [x1, x1']`` or ``[x1, x1', x2, x2']``) and the inputs
``[x_h, f]`` this is ``xi' = A xi + B [x_h, f(tau)]``: the force acts on ``x1'`` only
(``-1/m``), ``x_h`` on ``x1'`` (``k (1 - sum_i c_i w_i) / m``) and on every lag
(``1/tau_i``), and the lags on ``x1'`` (``k c_i / m``).

What is exact
-------------
The external force, when it depends on time only, is held as the quadratic through its
values ``fa, fb, fc`` at ``t_k``, ``t_k + Ts/2``, ``t_k + Ts``
(:func:`force_quadratic`)::

    f(tau) = f0 + f1 tau + f2 tau^2,   f0 = fa,   f1 = (-3 fa + 4 fb - fc) / Ts,
                                       f2 = 2 (fa - 2 fb + fc) / Ts^2.

For this input the state at the period's end is an exact linear function of the
state at its start (:func:`piezodob.discrete.zoh_poly`, one ``expm``)::

    mech(Ts) = M @ [mech(0), z(0), x_h, f0, f1, f2]            (period_matrices)
    z(Ts)    = x_h + (z(0) - x_h) * e,   e_i = exp(-Ts / tau_i)

so :func:`advance_exact` has no truncation error at all: the step response to ``x_h``,
the creep and both modes are exact for any ``Ts`` (no stability limit, no sub-steps);
only the rounding of ``expm`` (about 1e-15 relative to the entries of ``M``, 1e-14
with the lightly damped second mode) and of the 10–20 multiply-adds per state remain.
(One rounding is worth knowing: ``e_i = exp(-Ts/tau_i)`` is stored to 1.1e-16
absolute, so for ``tau_i = 1e4 s`` the per-period decrement ``1 - e_i = 1e-7`` is
known to about 1e-9 relative: the slowest lag drifts by ~6e-18 m per second after a
100 µm step, 6e-14 relative.)

What is approximated, and by how much
-------------------------------------
Only the force's quadratic hold. For ``f`` three times continuously differentiable on
the period, with nodes ``0, h, 2h`` (``h = Ts/2``), the interpolation error is

.. math::

    f(\tau) - p(\tau) = \frac{f'''(\xi)}{6}\,\tau(\tau - h)(\tau - 2h),

and ``|tau (tau - h)(tau - 2h)|`` (with ``u = tau - h``: ``|u^3 - h^2 u|``, extreme at
``u = h / sqrt 3``) is at most ``2 h^3 / (3 sqrt 3)``; hence

.. math::

    \max_{[0, T_s]} |f - p| \le E_f = \frac{\max|f'''|}{6}\cdot\frac{2h^3}{3\sqrt3}
        = \frac{\max|f'''|\,(T_s/2)^3}{9\sqrt3} = \frac{\max|f'''|\,T_s^3}{72\sqrt3}.

The error this leaves in the position is the force error passed through the
force-to-position impulse response ``g`` (the response of ``x1`` to a unit impulse of
``-f``): ``delta x1(t) = -int_0^t g(t - s) delta f(s) ds``. An impulse ``1`` on
``x1`` gives the passive plant the energy ``1 / (2 m)``; the dampers only remove
energy, so ``m x1'^2 / 2 <= 1 / (2 m)`` forever, ``|g'| <= 1/m`` and

.. math:: |g(t)| \le t / m

(with or without the second mode). So, from an exact state at the period's start,

.. math::

    |\delta x_1(T_s)| \le E_f \int_0^{T_s} \frac{t}{m}\,dt = \frac{E_f\,T_s^2}{2m},
    \qquad |\delta \dot x_1(T_s)| \le \frac{E_f\,T_s}{m},

and over a run of duration ``T`` (the per-period errors are propagated by the stable
plant, i.e. the same convolution over ``[0, T]``)

.. math::

    |\delta x_1(T)| \le E_f\,\|g\|_{L^1(0, T)}
        \le E_f \min\!\Bigl(\frac{T^2}{2m},\ \|g\|_{L^1(0,\infty)}\Bigr),

with ``||g||_1 = 1/k`` for the overdamped single mode (``c^2 >= 4 m k``: ``g >= 0``
and ``int g = 1/k``, the static compliance), ``coth(pi sigma / (2 omega_d)) / k`` for
an underdamped one, and ``sum_l |r_l| / |Re lambda_l|`` (residues and poles of ``g``)
with the second mode. :func:`hold_error_bound` evaluates these bounds. The creep does
not enter: the force does not drive the lags.

Numbers for the defaults (``m = 2``, ``k = 70 000``, overdamped, ``Ts = 1 ms``):

* a 2 N, 50 Hz sine (``max|f'''| = 2 (2 pi 50)^3 = 6.20e7 N/s^3``):
  ``E_f = 4.97e-4 N``, per period ``1.24e-10 m``, over any duration ``7.1e-9 m``;
* a 2 N raised-cosine switch with 0.1 s ramps (``max|f'''| = (F/2)(pi/T_r)^3 =
  3.10e4 N/s^3``, kinks of ``f''`` on the sampling grid): ``E_f = 2.49e-7 N``, per
  period ``6.2e-14 m``, over any duration ``3.6e-12 m``.

These are worst-case bounds (``|f - p|`` at its maximum everywhere, no sign
changes). The error's actual size is set by a cancellation: the interpolation error
of a cubic has zero mean over the period (Simpson's rule is exact for cubics). With
``t_m`` the period's midpoint and ``omega(s) = (s - t_m + h)(s - t_m)(s - t_m - h)``,
``f - p = f[t_m - h, t_m, t_m + h, s] omega(s)``, the divided difference is
``f'''(t_m)/6 + f''''(t_m) (s - t_m)/24 + ...``, ``int omega = 0`` and
``int (s - t_m) omega ds = -4 h^5 / 15``, so one period contributes
``(2 h^5/45) g'(T - t_m) f'''(t_m) - (h^5/90) g(T - t_m) f''''(t_m) + O(h^6)`` to
``delta x1(T)``. Summed over the periods (a midpoint rule of step ``2h``), with the
first term integrated by parts (``g(0) = 0``), the leading-order error is the plant's
response to the force ``(h^4 / 60) f''''``:

.. math::

    \delta x_1(T) \approx \pm\frac{(T_s/2)^4}{60}\int_0^T g(T - t)\, f''''(t)\, dt,

an ``O(Ts^4)`` error. For a sine ``A sin(omega t)`` its steady amplitude is
``(Ts/2)^4 A omega^4 |G(j omega)| / 60`` (``G`` the force-to-position frequency
response): ``2.1e-11 m`` for the 2 N, 50 Hz sine above (``|G| = 1.05e-6 m/N``). The
measured steady error is ``1.98e-11 m`` (the next order lowers it by ~8 % at 1 ms),
the maximum over 1 s from rest ``2.4e-11 m``; for the switched force ``5.6e-15 m``.

For comparison, 10 RK4 sub-steps per period with the true force at the stage times
(the previous integrator) have a ``1.1e-13 m`` steady error on that sine, but
``2.5e-12 m`` in the transient of an ``x_h`` step, which this scheme reproduces
exactly. The same construction with a degree-4 hold through 5 equally spaced nodes
(:func:`piezodob.discrete.zoh_poly` with ``degree=4``) brings the sine's error to
``6e-15 m``.

A force that is not ``C^3`` inside a period (a step, a kink of ``f''``) has its
jump's effect bounded by the ``C^1`` or ``C^0`` interpolation error of that period
instead; put the switching instants on the sampling grid to avoid it. A force that
depends on the state (a contact) is outside this scheme.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from piezodob._c import _piezo as _cpiezo
from piezodob._validation import as_finite_1d, check_nonnegative, check_positive
from piezodob.discrete import zoh_poly
from piezodob.errors import ParameterError
from piezodob.plants.piezo import (
    CREEP_MODE,
    PZ_C,
    PZ_C2,
    PZ_CREEP,
    PZ_HAS2,
    PZ_K,
    PZ_K2,
    PZ_M,
    PZ_M2,
    PZ_NCREEP,
)

__all__ = [
    "advance_exact",
    "force_quadratic",
    "hold_error_bound",
    "period_matrices",
]


def _check_pp(pp: npt.ArrayLike) -> np.ndarray:
    p = as_finite_1d("pp", pp, min_length=PZ_CREEP, error=ParameterError)
    n = p[PZ_NCREEP]
    if not (n >= 0 and n == int(n)):
        raise ParameterError(f"pp[PZ_NCREEP] = {n!r} must be a whole number >= 0")
    if p.size != PZ_CREEP + CREEP_MODE.size * int(n):
        raise ParameterError(
            f"pp has {p.size} entries, expected {PZ_CREEP} + {CREEP_MODE.size} * n_creep = "
            f"{PZ_CREEP + CREEP_MODE.size * int(n)} (PiezoActuator.params_array())"
        )
    return p


def _continuous_system(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """``A``, ``B`` of ``[mech, z]' = A [mech, z] + B [x_h, f]`` and ``nm``."""
    m, c, k = p[PZ_M], p[PZ_C], p[PZ_K]
    two = p[PZ_HAS2] > 0.0
    nm = 4 if two else 2
    n = int(p[PZ_NCREEP])
    a = np.zeros((nm + n, nm + n))
    b = np.zeros((nm + n, 2))
    a[0, 1] = 1.0
    a[1, 0] = -k / m
    a[1, 1] = -c / m
    if two:
        m2, c2, k2 = p[PZ_M2], p[PZ_C2], p[PZ_K2]
        a[1, 0] -= k2 / m
        a[1, 1] -= c2 / m
        a[1, 2] = k2 / m
        a[1, 3] = c2 / m
        a[2, 3] = 1.0
        a[3, 0] = k2 / m2
        a[3, 1] = c2 / m2
        a[3, 2] = -k2 / m2
        a[3, 3] = -c2 / m2
    gain = 1.0
    for i in range(n):
        mode = p[PZ_CREEP + CREEP_MODE.size * i : PZ_CREEP + CREEP_MODE.size * (i + 1)]
        inv_tau, ci, wi = (mode[CREEP_MODE.index(f)] for f in ("inv_tau", "c", "w"))
        a[1, nm + i] = k * ci / m
        a[nm + i, nm + i] = -inv_tau
        b[nm + i, 0] = inv_tau
        gain -= ci * wi
    b[1, 0] = k * gain / m
    b[1, 1] = -1.0 / m
    return a, b, nm


def period_matrices(pp: npt.ArrayLike, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact one-period transition of the piezo mechanics and creep.

    Parameters
    ----------
    pp : array_like
        Plant array, :meth:`PiezoActuator.params_array()
        <piezodob.plants.piezo.PiezoActuator.params_array>`.
    Ts : float
        Sampling period [s], ``> 0``.

    Returns
    -------
    M : numpy.ndarray, shape (nm, nm + n + 4), float64, C-contiguous
        ``mech(Ts) = M @ [mech(0), z(0), x_h, f0, f1, f2]`` with ``mech = [x1, x1']``
        (``nm = 2``) or ``[x1, x1', x2, x2']`` (``nm = 4``, second mode), ``n`` creep
        lags, and the force ``f0 + f1 tau + f2 tau^2`` (module docstring).
    e : numpy.ndarray, shape (n,)
        Creep decay factors ``exp(-Ts / tau_i)``: ``z(Ts) = x_h + (z(0) - x_h) e``.

    Raises
    ------
    ParameterError
        If ``pp`` is not a plant array or ``Ts`` is not > 0.
    """
    p = _check_pp(pp)
    ts = check_positive("Ts", Ts)
    a, b, nm = _continuous_system(p)
    n = a.shape[0] - nm
    ad, g = zoh_poly(a, b, ts, 2)
    mat = np.empty((nm, nm + n + 4))
    mat[:, : nm + n] = ad[:nm, :]
    mat[:, nm + n] = g[0][:nm, 0]
    mat[:, nm + n + 1] = g[0][:nm, 1]
    mat[:, nm + n + 2] = g[1][:nm, 1]
    mat[:, nm + n + 3] = g[2][:nm, 1]
    inv_tau = p[PZ_CREEP + CREEP_MODE.index("inv_tau") :: CREEP_MODE.size]
    e = np.exp(-ts * inv_tau)
    return np.ascontiguousarray(mat), np.ascontiguousarray(e)


def advance_exact(
    M: np.ndarray, e: np.ndarray, s: np.ndarray, x_h: float, f0: float, f1: float, f2: float
) -> None:
    """Advance the plant state ``s`` in place over one period, exactly.

    Runs the C ``pzd_advance_exact`` (``pzd_piezo.h``, the kernel of the simulation
    loop's exact integrator), whose binding checks the arrays' sizes.

    Parameters
    ----------
    M, e : numpy.ndarray
        From :func:`period_matrices` for this plant and period.
    s : numpy.ndarray
        Plant state ``[x1, x1', x2, x2', z_0, ..., z_{n-1}]`` (layout of
        :mod:`piezodob.plants.piezo`), float64, C-contiguous; overwritten with the state
        at the period's end. Without a second mode (``M.shape[0] == 2``) ``s[2]``,
        ``s[3]`` are untouched.
    x_h : float
        Hysteresis output held over the period [m].
    f0, f1, f2 : float
        External force ``f0 + f1 tau + f2 tau^2`` over the period [N, N/s, N/s^2]
        (:func:`force_quadratic`).
    """
    _cpiezo.advance_exact(M, e, s, x_h, f0, f1, f2)


def force_quadratic(fa: float, fb: float, fc: float, Ts: float) -> tuple[float, float, float]:
    """Coefficients of the quadratic through ``(0, fa)``, ``(Ts/2, fb)``, ``(Ts, fc)``
    (the C ``pzd_force_quadratic``).

    Parameters
    ----------
    fa, fb, fc : float
        Force at the period's start, middle and end [N].
    Ts : float
        Period [s].

    Returns
    -------
    f0, f1, f2 : float
        ``f(tau) = f0 + f1 tau + f2 tau^2``: ``f0 = fa``,
        ``f1 = (-3 fa + 4 fb - fc) / Ts``, ``f2 = 2 (fa - 2 fb + fc) / Ts^2``.
    """
    return _cpiezo.force_quadratic(fa, fb, fc, Ts)


def _impulse_l1(p: np.ndarray) -> float:
    """``||g||_{L1(0, inf)}`` of the force-to-position impulse response (or a bound)."""
    m, c, k = p[PZ_M], p[PZ_C], p[PZ_K]
    if not p[PZ_HAS2] > 0.0:
        disc = c * c - 4.0 * m * k
        if disc >= 0.0:  # overdamped: g >= 0, its integral is the compliance 1/k
            return 1.0 / k
        sigma = c / (2.0 * m)
        omega_d = math.sqrt(-disc) / (2.0 * m)
        return 1.0 / (k * math.tanh(math.pi * sigma / (2.0 * omega_d)))
    # second mode: |g(t)| <= sum_l |r_l| exp(Re(lambda_l) t), integrated
    a, b, nm = _continuous_system(p)
    a = a[:nm, :nm]
    lam, vec = np.linalg.eig(a)
    if not np.all(lam.real < 0.0):
        return math.inf
    w = np.linalg.solve(vec, b[:nm, 1])
    r = vec[0, :] * w
    return float(np.sum(np.abs(r) / -lam.real))


def hold_error_bound(
    pp: npt.ArrayLike, Ts: float, f3_max: float, duration: float | None = None
) -> float:
    """Bound on the position error of the force's quadratic hold (module docstring).

    Parameters
    ----------
    pp : array_like
        Plant array (:meth:`PiezoActuator.params_array()
        <piezodob.plants.piezo.PiezoActuator.params_array>`).
    Ts : float
        Sampling period [s], ``> 0``.
    f3_max : float
        Bound on ``|f'''|`` of the (time-only) force inside every period [N/s^3],
        ``>= 0``.
    duration : float, optional
        Length ``T`` of the run [s], ``>= Ts``; default ``Ts`` (one period, from an
        exact state).

    Returns
    -------
    float
        ``E_f min(T^2 / (2 m), ||g||_1)`` [m] with
        ``E_f = f3_max (Ts/2)^3 / (9 sqrt 3)``, a bound on ``|x1|`` error of
        :func:`advance_exact` with :func:`force_quadratic` against the true force,
        at every period's end up to ``T``, rounding aside.

    Raises
    ------
    ParameterError
        If an argument is out of range.
    """
    p = _check_pp(pp)
    ts = check_positive("Ts", Ts)
    f3 = check_nonnegative("f3_max", f3_max)
    t = ts if duration is None else check_positive("duration", duration)
    if t < ts:
        raise ParameterError(f"duration must be >= Ts = {ts!r}, got {t!r}")
    e_f = f3 * (0.5 * ts) ** 3 / (9.0 * math.sqrt(3.0))
    l1 = min(t * t / (2.0 * p[PZ_M]), _impulse_l1(p))
    return e_f * l1
