r"""Bouc–Wen hysteresis: the "true" actuator hysteresis of the simulated bench.

This model is deliberately *not* a Prandtl–Ishlinskii model, so that identifying a PI
model on it (and compensating with the PI inverse) is a fair test with a real model
error, as on the bench.

Model
-----
Classical Bouc–Wen with exponent ``n = 1``, written in the input (voltage) domain, so
that it is rate independent by construction:

.. math::

    \frac{dh}{dv} = A - \bigl(\beta\,\operatorname{sgn}(h\,\dot v) + \gamma\bigr)\,|h|,
    \qquad
    x_\mathrm{lin} = d_p\,v - h,
    \qquad
    x = g(x_\mathrm{lin}).

``h`` is the hysteretic displacement in **metres** (same unit as ``x``), so ``d_p`` and
``A`` are in m/V and ``beta``, ``gamma`` in 1/V. With ``h(0) = 0`` the ascending branch
lies below the line ``d_p v`` and the descending one above it, as for a piezo stack.

Exact update
------------
Along a monotone input segment of direction ``s = sgn(dv)`` and length ``u = |dv|`` and
while ``sgn(h)`` is fixed, the ODE is linear in ``h``:

.. math::

    \frac{dh}{du} = sA - \lambda h,\qquad
    \lambda = \beta + \gamma\,\operatorname{sgn}(h)\,s,\qquad
    h(u) = h_0 e^{-\lambda u} + sA\,\frac{1 - e^{-\lambda u}}{\lambda}

(with ``(1 - e^{-\lambda u})/\lambda := u`` when ``lambda = 0``, i.e. ``beta == gamma``
on the branch moving towards zero). When ``h`` and ``s`` have opposite signs, ``h``
moves towards zero and reaches it after

.. math::

    u_0 = \frac{\ln(1 + \lambda |h_0| / A)}{\lambda}\quad(= |h_0|/A \text{ if } \lambda = 0),

with ``lambda = beta - gamma``; the segment is split there and finished on the branch
``lambda = beta + gamma``. :func:`bw_advance` implements exactly this, so splitting a
monotone segment into more samples changes the result only by rounding: the discrete
model is exactly rate independent. Between two samples the input is taken to be
monotone (any monotone path gives the same result).

Admissible parameters
---------------------
``A > 0``, ``beta + gamma > 0`` and ``gamma <= beta``. Then ``|h|`` never exceeds
``max(|h_0|, h_max)`` with ``h_max = A / (beta + gamma)`` (the fixed point of the branch
moving away from zero; on the branch moving towards zero ``|h|`` decreases). Every branch
of ``x_lin(v)`` is strictly increasing when ``d_p > 2 A beta / (beta + gamma)`` (the
largest value of ``dh/dv`` for ``|h| <= h_max``, reached on the branch moving towards zero
at ``|h| = h_max``); this is required.

Static output map
-----------------
``g`` adds a mild asymmetry and a soft saturation. With ``v_c = (v_min + v_max)/2``,
``R = d_p (v_max - v_min)/2`` and ``xi = (x_lin - d_p v_c)/R`` (``xi = ±1`` at the
amplifier limits when ``h = 0``):

.. math::

    f(\xi) = \xi + a\,\xi^2 - \tfrac{s}{3}\,\xi^3,\qquad
    f'(\xi) = 1 + 2a\xi - s\xi^2,\qquad
    g(x_\mathrm{lin}) = R\,\bigl(F(\xi) - F(\xi_0)\bigr),

where ``a`` is ``asymmetry``, ``s`` is ``saturation``, ``xi_0`` is the value of ``xi`` at
``x_lin = 0`` (so ``g(0) = 0``) and ``F`` equals ``f`` on the reachable interval
``[xi_lo, xi_hi] = [-1 - h_max/R, 1 + h_max/R]`` and continues it linearly (C¹) outside.
``f'`` is concave (``s >= 0``), so ``g`` is strictly increasing everywhere iff
``f'(xi_lo) > 0`` and ``f'(xi_hi) > 0``; this is validated. The slope of ``g`` is
``1 + 2a - s`` at the top of the range and ``1 - 2a - s`` at the bottom.

Known property (intended model error)
-------------------------------------
Unlike Preisach/PI models, Bouc–Wen has no return-point memory: a minor loop does not
close on its first cycle (it accommodates over the following cycles). With the defaults a
10 V loop in the middle of the descending branch opens by about 18 µm, a 35 V loop below
the top of the range by about 8 µm. A 10-operator PI model fitted to the decreasing
triangle reproduces the defaults to about 0.5 % RMS (1.8 % max) of travel and random
quasi-static validation data to about 0.8 % RMS (3 % max).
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
    check_nonnegative,
    check_positive,
)
from piezodob.errors import ParameterError
from piezodob.hysteresis.loops import LoopMetrics, measure_loop
from piezodob.layout import Layout

__all__ = [
    "BW_A",
    "BW_ASYMMETRY",
    "BW_BETA",
    "BW_D_P",
    "BW_GAMMA",
    "BW_G_OFFSET",
    "BW_H_MAX",
    "BW_N_PARAMS",
    "BW_R",
    "BW_SATURATION",
    "BW_V_MAX",
    "BW_V_MIN",
    "BW_XI_HI",
    "BW_XI_LO",
    "BW_Y_C",
    "BoucWenHysteresis",
    "BoucWenParams",
    "bw_advance",
    "bw_apply",
    "bw_position",
]

# --- layout of the float64 parameter array returned by BoucWenParams.as_array() -------
#: d_p [m/V], Bouc–Wen A [m/V], beta [1/V], gamma [1/V], the quadratic (asymmetry) and
#: cubic (saturation) coefficients of f, the centre d_p (v_min + v_max)/2 [m] and
#: half-span d_p (v_max - v_min)/2 [m] of the linear travel, the polynomial part
#: [xi_lo, xi_hi] = [-1 - h_max/R, 1 + h_max/R] of F, F(xi_0) (so that g(0) = 0), the
#: amplifier limits [V] and the bound h_max = A/(beta + gamma) of |h| [m].
BW_PARAMS = Layout("bouc_wen_params", ["d_p", "A", "beta", "gamma", "asymmetry",
                                       "saturation", "y_c", "R", "xi_lo", "xi_hi",
                                       "g_offset", "v_min", "v_max", "h_max"])
(BW_D_P, BW_A, BW_BETA, BW_GAMMA, BW_ASYMMETRY, BW_SATURATION, BW_Y_C, BW_R, BW_XI_LO, BW_XI_HI,
 BW_G_OFFSET, BW_V_MIN, BW_V_MAX, BW_H_MAX) = BW_PARAMS.indices(
    "d_p", "A", "beta", "gamma", "asymmetry", "saturation", "y_c", "R", "xi_lo", "xi_hi",
    "g_offset", "v_min", "v_max", "h_max"
)
BW_N_PARAMS = BW_PARAMS.size  #: length of the parameter array


# --- the kernels: C (pzd_boucwen.h, piezodob._c._truth), arguments checked there ----
#: ``f_slope(xi, a, s)``: the slope ``f'(xi) = 1 + 2 a xi - s xi^2`` of the shape
#: polynomial ``f(xi) = xi + a xi^2 - (s/3) xi^3``.
f_slope = _truth.f_slope
#: ``f_ext(xi, a, s, lo, hi)``: ``f`` on ``[lo, hi]``, continued by its tangent lines
#: outside.
f_ext = _truth.f_ext
#: ``bw_advance(h, v_prev, v_new, p)``: the state ``h`` [m] advanced exactly (closed form,
#: to rounding) along a monotone input from ``v_prev`` to ``v_new`` [V], whatever its
#: speed: the relaxation ``dh/du = sA - lam h`` towards ``h = 0`` at the rate
#: ``beta - gamma`` and away from it at ``beta + gamma`` (``p`` from
#: :meth:`BoucWenParams.as_array`).
bw_advance = _truth.bw_advance
#: ``bw_position(v, h, p)``: the static position ``x = g(d_p v - h)`` [m].
bw_position = _truth.bw_position
#: ``bw_apply(v, h0, p)``: positions and states ``(x, h)`` along the samples ``v`` [V]
#: (monotone between samples; ``h[0] = h0``).
bw_apply = _truth.bw_apply


@dataclass(frozen=True)
class BoucWenParams:
    """Parameters of the Bouc–Wen actuator hysteresis (SI units).

    The defaults describe a P-615-class stage driven over -20…120 V: 420.2 µm of
    major-loop travel and a major-loop hysteresis width of 12.47 % of travel (52.4 µm,
    widest near 54 V), as measured by :meth:`BoucWenHysteresis.major_loop`;
    ``h_max = 28 µm``.

    Parameters
    ----------
    d_p : float
        Linear piezo gain [m/V], ``> 0``. Must exceed ``2 A beta / (beta + gamma)`` so
        that every branch is strictly increasing.
    A : float
        Initial slope of ``h`` after a reversal from ``h = 0`` [m/V], ``> 0``.
    beta, gamma : float
        Bouc–Wen shape parameters [1/V]; ``beta + gamma > 0`` and ``gamma <= beta``.
        ``A / (beta + gamma)`` is the bound of ``|h|``.
    asymmetry : float
        Quadratic coefficient ``a`` of the output map ``g`` [-] (finite; the slope of
        ``g`` is ``1 + 2a - s`` at the top of the range and ``1 - 2a - s`` at the bottom).
    saturation : float
        Cubic (soft-saturation) coefficient ``s`` of ``g`` [-], ``>= 0``.
    v_min, v_max : float
        Amplifier voltage range [V], ``v_min < v_max``. ``g`` is polynomial (and checked
        to be strictly increasing) over the positions reachable in this range.

    Raises
    ------
    ParameterError
        If a value is out of its allowed range (the message names it).
    """

    d_p: float = 3.44e-6
    A: float = 1.40e-6
    beta: float = 0.04
    gamma: float = 0.01
    asymmetry: float = 0.03
    saturation: float = 0.05
    v_min: float = -20.0
    v_max: float = 120.0

    def __post_init__(self) -> None:
        d_p = check_positive("d_p", self.d_p)
        A = check_positive("A", self.A)
        beta = check_finite("beta", self.beta)
        gamma = check_finite("gamma", self.gamma)
        a = check_finite("asymmetry", self.asymmetry)
        s = check_nonnegative("saturation", self.saturation)
        v_min = check_finite("v_min", self.v_min)
        v_max = check_finite("v_max", self.v_max)
        for name, value in (
            ("d_p", d_p),
            ("A", A),
            ("beta", beta),
            ("gamma", gamma),
            ("asymmetry", a),
            ("saturation", s),
            ("v_min", v_min),
            ("v_max", v_max),
        ):
            object.__setattr__(self, name, value)
        if beta + gamma <= 0.0:
            raise ParameterError(f"beta + gamma must be > 0 (beta={beta!r}, gamma={gamma!r})")
        if gamma > beta:
            raise ParameterError(
                f"gamma must be <= beta (got gamma={gamma!r} > beta={beta!r}); "
                "otherwise h can stall away from zero on a reversal"
            )
        slope_max = 2.0 * A * beta / (beta + gamma)
        if not d_p > slope_max:  # also rejects a NaN bound (A * beta overflowed)
            raise ParameterError(
                f"d_p must be > 2*A*beta/(beta+gamma) = {slope_max!r} so that every "
                f"branch is strictly increasing, got d_p={d_p!r}"
            )
        if v_min >= v_max:
            raise ParameterError(f"v_min must be < v_max, got v_min={v_min!r}, v_max={v_max!r}")
        travel = 0.5 * d_p * (v_max - v_min)
        if not (0.0 < travel < math.inf and self.h_max < math.inf):
            raise ParameterError(
                f"the linear half travel d_p*(v_max - v_min)/2 = {travel!r} m and h_max = "
                f"A/(beta+gamma) = {self.h_max!r} m must be finite and > 0 (got d_p={d_p!r}, "
                f"v_min={v_min!r}, v_max={v_max!r}, A={A!r})"
            )
        xi_lo, xi_hi = self._xi_range()
        for where, xi in (("bottom", xi_lo), ("top", xi_hi)):
            slope = f_slope(xi, a, s)
            if not slope > 0.0:  # also rejects NaN
                raise ParameterError(
                    f"asymmetry={a!r} and saturation={s!r} make the output map g "
                    f"non-increasing at the {where} of the range (g' = {slope!r} at "
                    f"xi = {xi!r}); need 1 + 2*asymmetry*xi - saturation*xi**2 > 0 "
                    f"for xi in [{xi_lo!r}, {xi_hi!r}]"
                )

    # derived quantities --------------------------------------------------------------
    @property
    def h_max(self) -> float:
        """Bound of the hysteretic state, ``A / (beta + gamma)`` [m]."""
        return self.A / (self.beta + self.gamma)

    def _xi_range(self) -> tuple[float, float]:
        R = 0.5 * self.d_p * (self.v_max - self.v_min)
        margin = self.h_max / R
        return -1.0 - margin, 1.0 + margin

    def as_array(self) -> np.ndarray:
        """Return the parameters as a float64 array for the compiled kernels.

        Returns
        -------
        numpy.ndarray
            Shape ``(BW_N_PARAMS,)``; the index constants ``BW_*`` of this module give
            the layout: ``[d_p, A, beta, gamma, asymmetry, saturation, y_c, R, xi_lo,
            xi_hi, g_offset, v_min, v_max, h_max]`` with ``y_c = d_p (v_min+v_max)/2``,
            ``R = d_p (v_max-v_min)/2``, ``[xi_lo, xi_hi]`` the polynomial part of the
            output map, ``g_offset = F(xi_0)`` and ``h_max = A/(beta+gamma)``.
        """
        y_c = 0.5 * self.d_p * (self.v_min + self.v_max)
        R = 0.5 * self.d_p * (self.v_max - self.v_min)
        xi_lo, xi_hi = self._xi_range()
        g_off = f_ext(-y_c / R, self.asymmetry, self.saturation, xi_lo, xi_hi)
        p = np.empty(BW_N_PARAMS, dtype=np.float64)
        p[BW_D_P] = self.d_p
        p[BW_A] = self.A
        p[BW_BETA] = self.beta
        p[BW_GAMMA] = self.gamma
        p[BW_ASYMMETRY] = self.asymmetry
        p[BW_SATURATION] = self.saturation
        p[BW_Y_C] = y_c
        p[BW_R] = R
        p[BW_XI_LO] = xi_lo
        p[BW_XI_HI] = xi_hi
        p[BW_G_OFFSET] = g_off
        p[BW_V_MIN] = self.v_min
        p[BW_V_MAX] = self.v_max
        p[BW_H_MAX] = self.h_max
        return p


# --- Python-level model ---------------------------------------------------------------
class BoucWenHysteresis:
    """Rate-independent Bouc–Wen actuator hysteresis (see the module docstring).

    Parameters
    ----------
    params : BoucWenParams, optional
        Model parameters; the P-615-class defaults when omitted.

    Examples
    --------
    >>> import numpy as np
    >>> model = BoucWenHysteresis()
    >>> x = model.apply(np.linspace(0.0, 100.0, 11))
    """

    def __init__(self, params: BoucWenParams | None = None) -> None:
        self.params = BoucWenParams() if params is None else params
        if not isinstance(self.params, BoucWenParams):
            raise ParameterError(
                f"params must be a BoucWenParams, got {type(self.params).__name__}"
            )
        self._p = self.params.as_array()

    @property
    def p(self) -> np.ndarray:
        """A copy of the float64 parameter array for the compiled kernels."""
        return self._p.copy()

    @property
    def h_max(self) -> float:
        """Bound of ``|h|``, ``A/(beta+gamma)`` [m]."""
        return self.params.h_max

    def _check_h0(self, h0: float) -> float:
        h0 = check_finite("h0", h0)
        if abs(h0) > self.h_max * (1.0 + 1e-9):
            raise ParameterError(
                f"|h0| must be <= h_max = A/(beta+gamma) = {self.h_max!r}, got h0={h0!r}"
            )
        return h0

    def apply_with_state(self, v: npt.ArrayLike, h0: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Run the model along ``v`` and return positions and states.

        Parameters
        ----------
        v : array_like
            Input voltage samples [V], 1-D; monotone between samples.
        h0 : float, optional
            State [m] at ``v[0]``, ``|h0| <= h_max``. ``0`` is the demagnetised state.

        Returns
        -------
        x : numpy.ndarray
            Position [m] at each sample.
        h : numpy.ndarray
            State [m] at each sample; ``h[-1]`` is the final state, to be passed as
            ``h0`` to continue the signal.
        """
        va = as_finite_1d("v", v)
        return bw_apply(va, self._check_h0(h0), self._p)

    def apply(self, v: npt.ArrayLike, h0: float = 0.0) -> np.ndarray:
        """Position [m] along the input ``v`` [V] starting from state ``h0`` [m] at ``v[0]``.

        See :meth:`apply_with_state` for the parameters and for the final state.
        """
        return self.apply_with_state(v, h0)[0]

    def position(self, v: npt.ArrayLike, h: npt.ArrayLike) -> np.ndarray:
        """Static position ``g(d_p v - h)`` [m] for arrays (or scalars) ``v`` [V], ``h`` [m].

        The arguments are broadcast together; the result has the broadcast shape.
        """
        vb, hb = np.broadcast_arrays(
            np.asarray(v, dtype=np.float64), np.asarray(h, dtype=np.float64)
        )
        flat = _truth.bw_position_many(
            np.ascontiguousarray(vb).ravel(), np.ascontiguousarray(hb).ravel(), self._p
        )
        return flat.reshape(vb.shape)

    def major_loop(self, *, n_points: int = 2001, n_cycles: int = 3) -> LoopMetrics:
        """Steady major loop over the amplifier range ``v_min -> v_max -> v_min``.

        Returns
        -------
        LoopMetrics
            ``output_range`` is the travel [m], ``width_percent`` the hysteresis width
            in percent of travel.
        """
        return measure_loop(
            self.apply,
            self.params.v_min,
            self.params.v_max,
            n_points=n_points,
            n_cycles=n_cycles,
        )
