r"""Linear creep: a bank of first-order lags with logarithmically spaced time constants.

Model
-----
The creep acts on the hysteretic position ``u = x_h`` (the output of the rate-independent
hysteresis, e.g. :class:`~piezodob.hysteresis.boucwen.BoucWenHysteresis`):

.. math::

    \dot z_k = \frac{u - z_k}{\tau_k},\qquad
    x = u + \sum_k c_k\,\bigl(z_k - w_k\,u\bigr),\qquad
    w_k = 1 - e^{-t_\mathrm{ref}/\tau_k},

with ``c_k >= 0`` and ``0 < tau_0 < tau_1 < ...``. The response to a unit step of ``u``
from a settled state is

.. math::

    s(t) = 1 + \sum_k c_k\,\bigl(e^{-t_\mathrm{ref}/\tau_k} - e^{-t/\tau_k}\bigr),

so ``s(t_ref) = 1`` exactly: ``t_ref`` is the time after a step at which the position
equals the hysteresis output. With the default ``t_ref = 0.1 s`` this is the catalogue
convention of piezo stage makers, ``x(t) ≈ x(0.1 s) (1 + c lg(t / 0.1 s))``: one mode per
decade with weight ``c`` gives a creep of ``c`` per decade. ``t_ref = inf`` makes the
static (settled) gain 1 instead, ``t_ref = 0`` the instantaneous gain. The static gain is
``1 + sum_k c_k e^{-t_ref/tau_k}`` and the instantaneous gain ``1 - sum_k c_k w_k`` (must
be ``> 0``).

With ``tau_k = 10^k`` spaced one per decade and equal weights ``c``, the increment over
any decade telescopes:

.. math::

    s(10t) - s(t) = c\,\bigl(e^{-t/\tau_\mathrm{max}} - e^{-10t/\tau_\mathrm{min}}\bigr),

i.e. ``c (1 - eps)`` with ``eps = 1 - exp(-t/tau_max) + exp(-10 t/tau_min)``. The
defaults (``tau`` = 0.01 … 10⁴ s, one per decade, ``c = 0.015``) give ``eps < 1 %`` for
every decade starting at ``0.1 s <= t <= 100 s``: 1.5 % of the step per decade between
0.1 s and 1000 s.

Discretization
--------------
For ``u`` held constant over ``[t, t + dt]`` (zero-order hold, as in the sampled-data
loop) the lags are integrated exactly:

.. math::

    z_k(t + dt) = z_k(t) + \bigl(1 - e^{-dt/\tau_k}\bigr)\,\bigl(u - z_k(t)\bigr).

The output is an algebraic function of ``(z, u)`` and may be evaluated at any instant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from piezodob._c import _truth
from piezodob._validation import (
    as_finite_1d,
    check_finite,
    check_int,
    check_nonnegative,
    check_positive,
    check_strictly_increasing,
    describe,
)
from piezodob.errors import DataError, ParameterError

__all__ = [
    "CREEP_HEADER",
    "CREEP_N",
    "CREEP_T_REF",
    "CreepParams",
    "LinearCreep",
    "creep_apply",
    "creep_output",
    "creep_step",
]

# --- layout of the float64 parameter array returned by CreepParams.as_array() ---------
CREEP_N = 0  #: number of modes n (stored as a float)
CREEP_T_REF = 1  #: reference time t_ref [s] (informational; already folded into w)
CREEP_HEADER = 2  #: tau_k = p[2 + k], c_k = p[2 + n + k], w_k = p[2 + 2n + k]

_DEFAULT_TAU = (1e-2, 1e-1, 1.0, 10.0, 100.0, 1e3, 1e4)
_DEFAULT_C = (0.015,) * 7


@dataclass(frozen=True)
class CreepParams:
    """Parameters of the linear creep model (SI units).

    Parameters
    ----------
    tau : sequence of float
        Time constants ``tau_k`` [s], positive and strictly increasing.
    c : sequence of float
        Mode weights ``c_k`` [-], ``>= 0``, same length as ``tau``.
    t_ref : float
        Reference time [s], ``>= 0`` (``math.inf`` allowed): the step response equals the
        step at ``t = t_ref``.

    Raises
    ------
    ParameterError
        If a value is out of its allowed range (the message names it), or the
        instantaneous gain ``1 - sum_k c_k (1 - exp(-t_ref/tau_k))`` is not positive.

    Notes
    -----
    The defaults (7 modes, 0.01 … 10⁴ s, ``c_k = 0.015``, ``t_ref = 0.1 s``) give 1.5 % of
    the step per time decade between 0.1 s and 1000 s; see :meth:`log_spaced`.
    ``tau`` and ``c`` are stored as tuples of floats.
    """

    tau: tuple[float, ...] = _DEFAULT_TAU
    c: tuple[float, ...] = _DEFAULT_C
    t_ref: float = 0.1

    def __post_init__(self) -> None:
        try:
            tau = as_finite_1d("tau", self.tau)
            c = as_finite_1d("c", self.c)
        except DataError as exc:
            raise ParameterError(str(exc)) from None
        if tau.size != c.size:
            raise ParameterError(
                f"tau and c must have the same length, got {tau.size} and {c.size}"
            )
        for k in range(tau.size):
            check_positive(f"tau[{k}]", tau[k])
            check_nonnegative(f"c[{k}]", c[k])
        check_strictly_increasing("tau", tau)
        t_ref = self.t_ref
        if isinstance(t_ref, bool) or not isinstance(t_ref, int | float | np.integer
                                                     | np.floating):
            raise ParameterError(f"t_ref must be a real number >= 0, got {describe(t_ref)}")
        try:
            t_ref = float(t_ref)
        except OverflowError:  # an int beyond the float range
            raise ParameterError(
                f"t_ref must be >= 0 (inf allowed), got {describe(t_ref)} (beyond the float "
                "range; use math.inf)"
            ) from None
        if math.isnan(t_ref) or t_ref < 0.0:
            raise ParameterError(f"t_ref must be >= 0 (inf allowed), got {t_ref!r}")
        object.__setattr__(self, "tau", tuple(float(x) for x in tau))
        object.__setattr__(self, "c", tuple(float(x) for x in c))
        object.__setattr__(self, "t_ref", t_ref)
        g0 = self.instantaneous_gain
        if g0 <= 0.0:
            raise ParameterError(
                f"the instantaneous gain 1 - sum(c_k*(1 - exp(-t_ref/tau_k))) must be > 0, "
                f"got {g0!r} (reduce c or t_ref)"
            )

    @classmethod
    def log_spaced(
        cls,
        rate_per_decade: float = 0.015,
        t_min: float = 0.1,
        t_max: float = 1000.0,
        modes_per_decade: int = 1,
        t_ref: float = 0.1,
    ) -> CreepParams:
        """Creep of ``rate_per_decade`` of the step per time decade over ``[t_min, t_max]``.

        Places ``modes_per_decade`` modes per decade from ``t_min/10`` to ``10 t_max``
        (one decade of margin at each end, so the log-law holds over the whole
        interval) with equal weights ``rate_per_decade / modes_per_decade``.

        Parameters
        ----------
        rate_per_decade : float
            Creep per decade as a fraction of the step, ``>= 0`` (e.g. 0.015).
        t_min, t_max : float
            Interval [s] of the log-law, ``0 < t_min < t_max``; ``t_max/t_min`` should be
            a whole number of decades.
        modes_per_decade : int
            Modes per decade, ``>= 1``.
        t_ref : float
            Reference time [s] (see the class).

        Returns
        -------
        CreepParams
        """
        rate = check_nonnegative("rate_per_decade", rate_per_decade)
        lo = check_positive("t_min", t_min)
        hi = check_positive("t_max", t_max)
        if lo >= hi:
            raise ParameterError(f"t_min must be < t_max, got t_min={lo!r}, t_max={hi!r}")
        m = check_int("modes_per_decade", modes_per_decade, minimum=1)
        decades = math.log10(hi / lo) + 2.0
        n = round(decades * m) + 1
        tau = np.logspace(math.log10(lo) - 1.0, math.log10(hi) + 1.0, n)
        return cls(tau=tuple(tau), c=(rate / m,) * n, t_ref=t_ref)

    @property
    def n_modes(self) -> int:
        """Number of lag modes."""
        return len(self.tau)

    def _w(self) -> np.ndarray:
        with np.errstate(over="ignore"):  # t_ref / tau beyond float: the mode has settled
            return -np.expm1(-self.t_ref / np.asarray(self.tau))

    @property
    def instantaneous_gain(self) -> float:
        """Step response at ``t = 0+``: ``1 - sum_k c_k w_k``."""
        return float(1.0 - np.dot(self.c, self._w()))

    @property
    def static_gain(self) -> float:
        """Settled step response: ``1 + sum_k c_k exp(-t_ref/tau_k)``."""
        return float(1.0 + np.dot(self.c, np.exp(-self.t_ref / np.asarray(self.tau))))

    def step_response(self, t: npt.ArrayLike) -> np.ndarray:
        """Analytical unit-step response ``s(t)`` from a settled state (``t >= 0`` [s])."""
        ta = np.asarray(t, dtype=np.float64)
        tau = np.asarray(self.tau)
        c = np.asarray(self.c)
        e_ref = np.exp(-self.t_ref / tau)
        return 1.0 + np.sum(c * (e_ref - np.exp(-ta[..., None] / tau)), axis=-1)

    def as_array(self) -> np.ndarray:
        """Return the parameters as a float64 array for the compiled kernels.

        Returns
        -------
        numpy.ndarray
            Shape ``(2 + 3n,)``: ``[n, t_ref, tau_0..tau_{n-1}, c_0..c_{n-1},
            w_0..w_{n-1}]`` with ``w_k = 1 - exp(-t_ref/tau_k)``. Constants
            ``CREEP_N``, ``CREEP_T_REF`` and ``CREEP_HEADER`` give the layout.
        """
        n = self.n_modes
        p = np.empty(CREEP_HEADER + 3 * n, dtype=np.float64)
        p[CREEP_N] = n
        p[CREEP_T_REF] = self.t_ref
        p[CREEP_HEADER : CREEP_HEADER + n] = self.tau
        p[CREEP_HEADER + n : CREEP_HEADER + 2 * n] = self.c
        p[CREEP_HEADER + 2 * n : CREEP_HEADER + 3 * n] = self._w()
        return p


# --- the kernels: C (pzd_creep.h, piezodob._c._truth), arguments checked there -------
#: ``creep_step(z, u, dt, p)``: advance the lag states ``z`` [m] in place over ``dt``
#: [s] with the hysteretic position ``u`` [m] held: ``z_k += -expm1(-dt / tau_k) (u -
#: z_k)`` (``p`` from :meth:`CreepParams.as_array`).
creep_step = _truth.creep_step
#: ``creep_output(z, u, p)``: the position ``x = u + sum_k c_k (z_k - w_k u)`` [m].
creep_output = _truth.creep_output
#: ``creep_apply(u, dt, z, p)``: the model along a zero-order-held input (sample ``u[k]``
#: held over ``[k dt, (k+1) dt)``; ``x[k]`` the output at ``t_k^+``, after ``u`` switched,
#: before the lags move); ``z`` is overwritten with the states at ``N dt``.
creep_apply = _truth.creep_apply


# --- Python-level model ---------------------------------------------------------------
class LinearCreep:
    """Linear log(t)-type creep acting on the hysteretic position (module docstring).

    Parameters
    ----------
    params : CreepParams, optional
        Model parameters; the 1.5 %/decade defaults when omitted.
    """

    def __init__(self, params: CreepParams | None = None) -> None:
        self.params = CreepParams() if params is None else params
        if not isinstance(self.params, CreepParams):
            raise ParameterError(f"params must be a CreepParams, got {type(self.params).__name__}")
        self._p = self.params.as_array()

    @property
    def p(self) -> np.ndarray:
        """A copy of the float64 parameter array for the compiled kernels."""
        return self._p.copy()

    def settled_state(self, u0: float) -> np.ndarray:
        """Lag states of a model that has rested at input ``u0`` [m] forever."""
        return np.full(self.params.n_modes, check_finite("u0", u0))

    def apply_with_state(
        self, x_h: npt.ArrayLike, dt: float, z0: npt.ArrayLike | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Run the model along the held input ``x_h`` and return positions and final states.

        Parameters
        ----------
        x_h : array_like
            Hysteretic position [m] at ``t_k = k dt``, held until ``t_{k+1}``.
        dt : float
            Sample interval [s], ``> 0``.
        z0 : array_like, optional
            Lag states at ``t_0``, shape ``(n_modes,)``; by default the model has rested
            at ``x_h[0]`` (``z0 = x_h[0]`` for every mode).

        Returns
        -------
        x : numpy.ndarray
            Position [m] at ``t_k^+``.
        z : numpy.ndarray
            Lag states at ``t_N = N dt`` (pass as ``z0`` to continue).
        """
        u = as_finite_1d("x_h", x_h)
        step = check_positive("dt", dt)
        if z0 is None:
            z = self.settled_state(float(u[0]))
        else:
            z = as_finite_1d("z0", z0).copy()
            if z.size != self.params.n_modes:
                raise DataError(
                    f"z0 must have {self.params.n_modes} entries (one per mode), got {z.size}"
                )
        x = creep_apply(u, step, z, self._p)
        return x, z

    def apply(self, x_h: npt.ArrayLike, dt: float, z0: npt.ArrayLike | None = None) -> np.ndarray:
        """Position [m] with creep for the held hysteretic position ``x_h`` [m].

        See :meth:`apply_with_state` for the parameters.
        """
        return self.apply_with_state(x_h, dt, z0)[0]
