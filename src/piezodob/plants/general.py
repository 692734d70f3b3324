r"""The paper's general control-affine plant (eqs. 1–3) and two examples.

Model
-----
.. math:: X^{(n)} = f(t, X, \dot X, \dots, X^{(n-1)})
          + b(t, X, \dot X, \dots, X^{(n-1)})\,u + d(t)

with ``m`` generalized coordinates ``X`` (``n_coords``) and order ``n`` (``order``);
``f`` is an ``(m,)`` vector, ``b`` an ``(m, m)`` matrix, ``u`` the input and ``d`` the
total disturbance, both ``(m,)``. Note the sign: here ``d`` is **added** to the highest
derivative (eq. 3), whereas the piezo plant of eq. 24 subtracts its ``d``; for
``m x'' + c x' + k x = u - d_24`` the general-form disturbance is ``d = -d_24 / m``.

State layout
------------
The state is the flat vector ``[X, X', ..., X^(n-1)]`` of length ``order * m``:
``state[i*m:(i+1)*m] = X^(i)``. ``state.reshape(order, m)`` is the ``(order, m)``
array ``Xs`` that ``f`` and ``b`` receive (row ``i`` is ``X^(i)``), and
:meth:`ControlAffinePlant.rhs` returns ``[X', ..., X^(n-1), X^(n)]`` in the same layout.

Examples
--------
:func:`two_link_manipulator`
    Planar two-link revolute arm with point masses at the link ends
    (``m = 2``, ``n = 2``); kernel :func:`two_link_fb`, parameters :class:`TwoLinkParams`.
:func:`xy_stage`
    Two-axis, cross-coupled linear stage (``m = 2``, ``n = 2``); kernel
    :func:`xy_stage_fb`, parameters :class:`XYStageParams`.

Both kernels have the signature ``kernel(X, Xd, p, f_out, b_out)`` (position and
velocity ``(m,)``, float64 parameter array ``p``, outputs ``f_out`` ``(m,)`` and
``b_out`` ``(m, m)`` filled in place), are time invariant, and are the code the plant's
Python ``f``/``b`` call, so a compiled loop gets the same numbers.

Compiled loop
-------------
:attr:`ControlAffinePlant.kind` is the code under which the compiled simulation loop
(:mod:`piezodob.sim.affine`) calls a built-in kernel: ``AFFINE_KIND_TWO_LINK``
(:func:`two_link_fb`), ``AFFINE_KIND_XY_STAGE`` (:func:`xy_stage_fb`), and
``AFFINE_KIND_PYTHON`` (``-1``) for every other plant (a Python ``f``/``b`` or a
kernel of one's own), which then runs on the Python path.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial

import numba
import numpy as np
from numpy.typing import ArrayLike

from piezodob._validation import (
    as_finite_1d,
    check_finite,
    check_int,
    check_nonnegative,
    check_positive,
    describe,
)
from piezodob.errors import DataError, ParameterError, PiezodobTypeError

__all__ = [
    "AFFINE_KIND_PYTHON",
    "AFFINE_KIND_TWO_LINK",
    "AFFINE_KIND_XY_STAGE",
    "TL_FV1",
    "TL_FV2",
    "TL_G",
    "TL_L1",
    "TL_L2",
    "TL_M1",
    "TL_M2",
    "TL_N_PARAMS",
    "XY_CX",
    "XY_CY",
    "XY_KAPPA",
    "XY_KX",
    "XY_KY",
    "XY_MX",
    "XY_MY",
    "XY_N_PARAMS",
    "ControlAffinePlant",
    "TwoLinkParams",
    "XYStageParams",
    "two_link_energy",
    "two_link_fb",
    "two_link_manipulator",
    "two_link_mass_matrix",
    "xy_stage",
    "xy_stage_fb",
]


# --- the general plant -----------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ControlAffinePlant:
    r"""Control-affine plant ``X^(n) = f + b u + d`` (paper eqs. 1–3).

    Parameters
    ----------
    n_coords : int
        Number ``m >= 1`` of generalized coordinates.
    order : int
        Order ``n >= 1`` of the highest derivative.
    f : callable
        ``f(t, Xs) -> array_like, shape (m,)`` with ``Xs`` the ``(order, m)`` array
        ``[X, X', ..., X^(n-1)]`` (module docstring).
    b : callable
        ``b(t, Xs) -> array_like, shape (m, m)``.
    fb_kernel : callable or None, default None
        Optional numba kernel ``fb_kernel(X, Xd, params, f_out, b_out)`` computing the
        same ``f`` and ``b`` in place (time invariant, ``order == 2`` only), for
        compiled loops.
    params : array_like or None, default None
        The float64 parameter array of ``fb_kernel`` (required with it). Stored as a
        read-only copy.

    Raises
    ------
    ParameterError
        If ``n_coords`` or ``order`` is out of range, or ``fb_kernel`` is given for
        ``order != 2`` or without ``params``.
    PiezodobTypeError
        If ``f``, ``b`` or ``fb_kernel`` is not callable.

    Notes
    -----
    The shapes of what ``f`` and ``b`` return are checked on every evaluation
    (:meth:`fb`, :meth:`highest_derivative`, :meth:`rhs`); a wrong shape raises a
    :class:`~piezodob.errors.ParameterError` naming the function and the expected shape.
    Equality is identity (the plant holds callables).
    """

    n_coords: int
    order: int
    f: Callable[[float, np.ndarray], ArrayLike] = field(repr=False)
    b: Callable[[float, np.ndarray], ArrayLike] = field(repr=False)
    fb_kernel: Callable[..., None] | None = None
    params: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "n_coords", check_int("n_coords", self.n_coords, minimum=1))
        object.__setattr__(self, "order", check_int("order", self.order, minimum=1))
        for name in ("f", "b"):
            if not callable(getattr(self, name)):
                raise PiezodobTypeError(
                    f"{name} must be callable as {name}(t, Xs), got "
                    f"{type(getattr(self, name)).__name__}"
                )
        if self.fb_kernel is not None:
            if not callable(self.fb_kernel):
                raise PiezodobTypeError(
                    f"fb_kernel must be callable, got {type(self.fb_kernel).__name__}"
                )
            if self.order != 2:
                raise ParameterError(
                    f"fb_kernel(X, Xd, params, f_out, b_out) needs order == 2, "
                    f"got order = {self.order}"
                )
            if self.params is None:
                raise ParameterError("fb_kernel needs its params array, got params=None")
        if self.params is not None:
            p = as_finite_1d("params", self.params, error=ParameterError)
            if p is not self.params or p.flags.writeable or p.base is not None:
                p = p.copy()
                p.setflags(write=False)
            object.__setattr__(self, "params", p)

    @property
    def kind(self) -> int:
        """Kind code of :attr:`fb_kernel` for the compiled loop (module docstring).

        ``AFFINE_KIND_TWO_LINK`` or ``AFFINE_KIND_XY_STAGE`` when ``fb_kernel`` is that
        built-in kernel, ``n_coords == 2`` and ``params`` has the kernel's length;
        otherwise ``AFFINE_KIND_PYTHON``. Always ``AFFINE_KIND_PYTHON`` for a subclass
        (it may override :meth:`rhs`, which the compiled loop would bypass).
        """
        if type(self) is not ControlAffinePlant or self.n_coords != 2 or self.params is None:
            return AFFINE_KIND_PYTHON
        for kernel, code, n_params in _BUILTIN_KERNELS:
            if self.fb_kernel is kernel and self.params.size == n_params:
                return code
        return AFFINE_KIND_PYTHON

    @property
    def state_size(self) -> int:
        """Length ``order * n_coords`` of the flat state."""
        return self.order * self.n_coords

    def unpack(self, state: ArrayLike) -> np.ndarray:
        """Return the flat state as the ``(order, m)`` array ``[X, X', ..., X^(n-1)]``.

        Parameters
        ----------
        state : array_like, shape (order * m,)
            Flat state (module docstring).

        Returns
        -------
        numpy.ndarray, shape (order, m)
            C-contiguous float64 array; row ``i`` is ``X^(i)``.

        Raises
        ------
        DataError
            If ``state`` does not have shape ``(order * m,)``.
        """
        s = np.ascontiguousarray(state, dtype=np.float64)
        if s.shape != (self.state_size,):
            raise DataError(
                f"state must have shape ({self.state_size},) = order*n_coords "
                f"({self.order}*{self.n_coords}), got shape {s.shape}"
            )
        return s.reshape(self.order, self.n_coords)

    def vector(self, name: str, value: ArrayLike | None) -> np.ndarray:
        """``value`` as an ``(n_coords,)`` float array (a scalar applies to every
        coordinate, ``None`` is zero); :class:`DataError` naming ``name`` otherwise."""
        m = self.n_coords
        if value is None:
            return np.zeros(m)
        v = np.asarray(value, dtype=np.float64)
        if v.shape == ():
            return np.full(m, float(v))
        if v.shape != (m,):
            raise DataError(f"{name} must be a scalar or have shape ({m},), got shape {v.shape}")
        return v

    def _fb(self, t: float, Xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m = self.n_coords
        if self.fb_kernel is not None:  # one kernel call fills both f and b
            Xc = np.ascontiguousarray(Xs, dtype=np.float64)
            f_out = np.empty(m)
            b_out = np.empty((m, m))
            self.fb_kernel(Xc[0], Xc[1], self.params, f_out, b_out)
            return f_out, b_out
        f = np.asarray(self.f(t, Xs), dtype=np.float64)
        if f.shape != (m,):
            raise ParameterError(
                f"f(t, Xs) must return an array of shape ({m},) (one value per "
                f"coordinate), got shape {f.shape}"
            )
        b = np.asarray(self.b(t, Xs), dtype=np.float64)
        if b.shape != (m, m):
            raise ParameterError(
                f"b(t, Xs) must return an array of shape ({m}, {m}), got shape {b.shape}"
            )
        return f, b

    def _highest(
        self, t: float, Xs: np.ndarray, u: ArrayLike, d: ArrayLike | None
    ) -> np.ndarray:
        u_v = self.vector("u", u)
        d_v = self.vector("d", d)
        f, b = self._fb(t, Xs)
        return f + b @ u_v + d_v

    def fb(self, t: float, state: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Evaluate ``f`` and ``b`` at a state.

        Parameters
        ----------
        t : float
            Time [s].
        state : array_like, shape (order * m,)
            Flat state (module docstring).

        Returns
        -------
        f : numpy.ndarray, shape (m,)
        b : numpy.ndarray, shape (m, m)

        Raises
        ------
        DataError
            If ``state`` has the wrong shape.
        ParameterError
            If ``f`` or ``b`` returns an array of the wrong shape.
        """
        return self._fb(t, self.unpack(state))

    def highest_derivative(
        self, t: float, state: ArrayLike, u: ArrayLike, d: ArrayLike | None = None
    ) -> np.ndarray:
        """Return ``X^(n) = f + b u + d``.

        Parameters
        ----------
        t : float
            Time [s].
        state : array_like, shape (order * m,)
            Flat state ``[X, X', ..., X^(n-1)]``.
        u : array_like, shape (m,) or scalar
            Input (a scalar is applied to every coordinate).
        d : array_like, shape (m,) or scalar, optional
            Disturbance added to ``X^(n)`` (eq. 3 sign); default zero.

        Returns
        -------
        numpy.ndarray, shape (m,)

        Raises
        ------
        DataError
            If ``state``, ``u`` or ``d`` has the wrong shape.
        ParameterError
            If ``f`` or ``b`` returns the wrong shape.
        """
        return self._highest(t, self.unpack(state), u, d)

    def rhs(
        self, t: float, state: ArrayLike, u: ArrayLike, d: ArrayLike | None = None
    ) -> np.ndarray:
        """Time derivative of the flat state, ``[X', ..., X^(n-1), X^(n)]``.

        Parameters
        ----------
        t : float
            Time [s].
        state : array_like, shape (order * m,)
            Flat state ``[X, X', ..., X^(n-1)]``.
        u : array_like, shape (m,) or scalar
            Input (a scalar is applied to every coordinate).
        d : array_like, shape (m,) or scalar, optional
            Disturbance (eq. 3 sign); default zero.

        Returns
        -------
        numpy.ndarray, shape (order * m,)

        Raises
        ------
        DataError
            If ``state``, ``u`` or ``d`` has the wrong shape.
        ParameterError
            If ``f`` or ``b`` returns the wrong shape.
        """
        Xs = self.unpack(state)
        m = self.n_coords
        out = np.empty(self.state_size)
        out[: self.state_size - m] = Xs[1:].ravel()
        out[self.state_size - m :] = self._highest(t, Xs, u, d)
        return out


def _kernel_part(kernel: Callable[..., None], p: np.ndarray, m: int, which: int, t: float,
                 Xs: np.ndarray) -> np.ndarray:
    """``f`` (``which = 0``) or ``b`` (``which = 1``) from a kernel filling both."""
    Xs = np.ascontiguousarray(Xs, dtype=np.float64)
    out = (np.empty(m), np.empty((m, m)))
    kernel(Xs[0], Xs[1], p, *out)
    return out[which]


def _kernel_plant(kernel: Callable[..., None], params: np.ndarray, m: int
                  ) -> ControlAffinePlant:
    p = np.array(params, dtype=np.float64)
    p.setflags(write=False)  # one read-only array shared by f, b and the plant
    return ControlAffinePlant(
        n_coords=m, order=2,
        f=partial(_kernel_part, kernel, p, m, 0), b=partial(_kernel_part, kernel, p, m, 1),
        fb_kernel=kernel, params=p,
    )


def _pair(name: str, value: object, check: Callable[[str, object], float]
          ) -> tuple[float, float]:
    try:  # a sequence; not a dict or set (no order), a string or a 0-d array
        items = None if isinstance(value, str | bytes | dict | set | frozenset) else tuple(
            value)  # type: ignore[call-overload]
    except TypeError:
        items = None
    if items is None or len(items) != 2:
        raise ParameterError(f"{name} must be a pair (x, y) of numbers, got {describe(value)}")
    return check(f"{name}[0]", items[0]), check(f"{name}[1]", items[1])


# --- example a: two-link planar manipulator --------------------------------------------
TL_M1 = 0  #: point mass at the end of link 1 [kg]
TL_M2 = 1  #: point mass at the end of link 2 [kg]
TL_L1 = 2  #: length of link 1 [m]
TL_L2 = 3  #: length of link 2 [m]
TL_G = 4  #: gravitational acceleration [m/s²] (acts along -y)
TL_FV1 = 5  #: viscous friction of joint 1 [N m s/rad]
TL_FV2 = 6  #: viscous friction of joint 2 [N m s/rad]
TL_N_PARAMS = 7  #: length of the two-link parameter array


@dataclass(frozen=True)
class TwoLinkParams:
    r"""Parameters of the planar two-link arm (point masses at the link ends).

    Model (standard textbook form, e.g. Spong, Hutchinson & Vidyasagar; Craig):
    ``q1`` is the angle of link 1 from the ``+x`` axis, ``q2`` the angle of link 2
    relative to link 1, gravity acts along ``-y``; mass ``m1`` sits at the end of link 1
    and ``m2`` at the end of link 2 (massless links). With ``c2 = cos q2``,
    ``s2 = sin q2``, ``h = m2 l1 l2 s2``:

    .. math::

        M(q) = \begin{bmatrix}
            (m_1 + m_2) l_1^2 + m_2 l_2^2 + 2 m_2 l_1 l_2 c_2 & m_2 l_2^2 + m_2 l_1 l_2 c_2\\
            m_2 l_2^2 + m_2 l_1 l_2 c_2 & m_2 l_2^2
        \end{bmatrix},\quad
        C(q,\dot q)\dot q = \begin{bmatrix}
            -h (2\dot q_1 \dot q_2 + \dot q_2^2)\\ h \dot q_1^2 \end{bmatrix},

    .. math::

        G(q) = \begin{bmatrix}
            (m_1 + m_2) g l_1 \cos q_1 + m_2 g l_2 \cos(q_1 + q_2)\\
            m_2 g l_2 \cos(q_1 + q_2)\end{bmatrix},

    ``M q'' + C q' + G + F_v q' = tau``, so ``f = -M^{-1}(C q' + G + F_v q')`` and
    ``b = M^{-1}``. ``det M = m2 l1² l2² (m1 + m2 s2²) > 0``. The energy
    ``E = q'^T M q' / 2 + (m1 + m2) g l1 sin q1 + m2 g l2 sin(q1 + q2)`` is conserved
    when ``tau = 0``, ``d = 0`` and ``F_v = 0``.

    Parameters
    ----------
    m1, m2 : float
        Point masses [kg], ``> 0``.
    l1, l2 : float
        Link lengths [m], ``> 0``.
    g : float
        Gravitational acceleration [m/s²], ``>= 0``.
    friction : tuple of float
        Viscous joint friction ``(fv1, fv2)`` [N m s/rad], each ``>= 0``.

    Raises
    ------
    ParameterError
        If a value is out of its allowed range (the message names it).
    """

    m1: float = 1.0
    m2: float = 1.0
    l1: float = 1.0
    l2: float = 1.0
    g: float = 9.81
    friction: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("m1", "m2", "l1", "l2"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name)))
        object.__setattr__(self, "g", check_nonnegative("g", self.g))
        object.__setattr__(self, "friction", _pair("friction", self.friction, check_nonnegative))

    def as_array(self) -> np.ndarray:
        """Return ``[m1, m2, l1, l2, g, fv1, fv2]`` (indices ``TL_*``) as float64."""
        return np.array([self.m1, self.m2, self.l1, self.l2, self.g, *self.friction],
                        dtype=np.float64)


@numba.njit(cache=True)
def two_link_mass_matrix(q: np.ndarray, p: np.ndarray, out: np.ndarray) -> None:
    """Fill ``out`` (2, 2) with the mass matrix ``M(q)`` of :class:`TwoLinkParams`."""
    m1, m2, l1, l2 = p[TL_M1], p[TL_M2], p[TL_L1], p[TL_L2]
    c2 = math.cos(q[1])
    m22 = m2 * l2 * l2
    m12 = m22 + m2 * l1 * l2 * c2
    out[0, 0] = (m1 + m2) * l1 * l1 + m22 + 2.0 * m2 * l1 * l2 * c2
    out[0, 1] = m12
    out[1, 0] = m12
    out[1, 1] = m22


@numba.njit(cache=True)
def two_link_energy(q: np.ndarray, qd: np.ndarray, p: np.ndarray) -> float:
    """Total mechanical energy ``q'^T M q'/2 + V(q)`` [J] of the two-link arm."""
    M = np.empty((2, 2))
    two_link_mass_matrix(q, p, M)
    kinetic = 0.5 * (M[0, 0] * qd[0] * qd[0] + 2.0 * M[0, 1] * qd[0] * qd[1]
                     + M[1, 1] * qd[1] * qd[1])
    m1, m2, l1, l2, g = p[TL_M1], p[TL_M2], p[TL_L1], p[TL_L2], p[TL_G]
    potential = (m1 + m2) * g * l1 * math.sin(q[0]) + m2 * g * l2 * math.sin(q[0] + q[1])
    return kinetic + potential


@numba.njit(cache=True)
def two_link_fb(
    q: np.ndarray, qd: np.ndarray, p: np.ndarray, f_out: np.ndarray, b_out: np.ndarray
) -> None:
    """Fill ``f_out = -M^{-1}(C q' + G + F_v q')`` and ``b_out = M^{-1}`` (two-link arm).

    Parameters
    ----------
    q, qd : numpy.ndarray, shape (2,)
        Joint angles [rad] and rates [rad/s].
    p : numpy.ndarray, shape (TL_N_PARAMS,)
        :meth:`TwoLinkParams.as_array`.
    f_out : numpy.ndarray, shape (2,)
        Output: drift ``f`` [rad/s²].
    b_out : numpy.ndarray, shape (2, 2)
        Output: input matrix ``b = M^{-1}`` [1/(kg m²)].
    """
    m1, m2, l1, l2, g = p[TL_M1], p[TL_M2], p[TL_L1], p[TL_L2], p[TL_G]
    c2 = math.cos(q[1])
    s2 = math.sin(q[1])
    m22 = m2 * l2 * l2
    m12 = m22 + m2 * l1 * l2 * c2
    m11 = (m1 + m2) * l1 * l1 + m22 + 2.0 * m2 * l1 * l2 * c2
    det = m11 * m22 - m12 * m12
    i11 = m22 / det
    i12 = -m12 / det
    i22 = m11 / det
    h = m2 * l1 * l2 * s2
    c12 = math.cos(q[0] + q[1])
    n1 = (-h * (2.0 * qd[0] * qd[1] + qd[1] * qd[1])
          + (m1 + m2) * g * l1 * math.cos(q[0]) + m2 * g * l2 * c12 + p[TL_FV1] * qd[0])
    n2 = h * qd[0] * qd[0] + m2 * g * l2 * c12 + p[TL_FV2] * qd[1]
    f_out[0] = -(i11 * n1 + i12 * n2)
    f_out[1] = -(i12 * n1 + i22 * n2)
    b_out[0, 0] = i11
    b_out[0, 1] = i12
    b_out[1, 0] = i12
    b_out[1, 1] = i22


def two_link_manipulator(
    m1: float = 1.0,
    m2: float = 1.0,
    l1: float = 1.0,
    l2: float = 1.0,
    g: float = 9.81,
    friction: tuple[float, float] = (0.0, 0.0),
) -> ControlAffinePlant:
    """Planar two-link revolute arm as a :class:`ControlAffinePlant`.

    ``q'' = f(q, q') + b(q) tau + d`` with ``f = -M^{-1}(C q' + G + F_v q')`` and
    ``b = M^{-1}``; the model is documented in :class:`TwoLinkParams`. State
    ``[q1, q2, q1', q2']`` [rad, rad/s], input ``tau`` [N m].

    Parameters
    ----------
    m1, m2, l1, l2, g, friction
        See :class:`TwoLinkParams`.

    Returns
    -------
    ControlAffinePlant
        ``n_coords = 2``, ``order = 2``, ``fb_kernel =`` :func:`two_link_fb`,
        ``params`` = :meth:`TwoLinkParams.as_array` (indices ``TL_*``).

    Raises
    ------
    ParameterError
        If a parameter is out of range (the message names it).
    """
    params = TwoLinkParams(m1=m1, m2=m2, l1=l1, l2=l2, g=g, friction=friction)
    return _kernel_plant(two_link_fb, params.as_array(), 2)


# --- example b: cross-coupled XY stage -------------------------------------------------
XY_MX = 0  #: moving mass of the x axis [kg]
XY_MY = 1  #: moving mass of the y axis [kg]
XY_CX = 2  #: damping of the x axis [N s/m]
XY_CY = 3  #: damping of the y axis [N s/m]
XY_KX = 4  #: stiffness of the x axis [N/m]
XY_KY = 5  #: stiffness of the y axis [N/m]
XY_KAPPA = 6  #: input cross-coupling kappa [-]
XY_N_PARAMS = 7  #: length of the XY-stage parameter array


@dataclass(frozen=True)
class XYStageParams:
    r"""Parameters of a two-axis (NanoCube-like) stage with input cross-coupling.

    .. math:: M \ddot X + C \dot X + K X = \Gamma u,\qquad
              \Gamma = \begin{bmatrix} 1 & \kappa\\ \kappa & 1 \end{bmatrix},

    with ``M = diag(m)``, ``C = diag(c)``, ``K = diag(k)``, so
    ``f = -M^{-1}(C X' + K X)`` and ``b = M^{-1} Gamma`` (invertible for
    ``|kappa| < 1``). ``u`` is the actuation force of each axis [N] (for a piezo axis,
    ``k_i H_i(v_i)`` after hysteresis compensation, as in the paper's eq. 31).
    Defaults are the paper's Table 1 values for each axis, with 5 % coupling.

    Parameters
    ----------
    m : tuple of float
        Moving masses ``(m_x, m_y)`` [kg], ``> 0``.
    c : tuple of float
        Damping ``(c_x, c_y)`` [N s/m], ``>= 0``.
    k : tuple of float
        Stiffness ``(k_x, k_y)`` [N/m], ``> 0``.
    coupling : float
        ``kappa``, ``|kappa| < 1``.

    Raises
    ------
    ParameterError
        If a value is out of its allowed range (the message names it).
    """

    m: tuple[float, float] = (2.0, 2.0)
    c: tuple[float, float] = (3000.0, 3000.0)
    k: tuple[float, float] = (70000.0, 70000.0)
    coupling: float = 0.05

    def __post_init__(self) -> None:
        object.__setattr__(self, "m", _pair("m", self.m, check_positive))
        object.__setattr__(self, "c", _pair("c", self.c, check_nonnegative))
        object.__setattr__(self, "k", _pair("k", self.k, check_positive))
        kappa = check_finite("coupling", self.coupling)
        if not abs(kappa) < 1.0:
            raise ParameterError(
                f"coupling must satisfy |coupling| < 1 (Gamma invertible), got {kappa!r}"
            )
        object.__setattr__(self, "coupling", kappa)

    def as_array(self) -> np.ndarray:
        """Return ``[m_x, m_y, c_x, c_y, k_x, k_y, kappa]`` (indices ``XY_*``) as float64."""
        return np.array([*self.m, *self.c, *self.k, self.coupling], dtype=np.float64)


@numba.njit(cache=True)
def xy_stage_fb(
    X: np.ndarray, Xd: np.ndarray, p: np.ndarray, f_out: np.ndarray, b_out: np.ndarray
) -> None:
    """Fill ``f_out = -M^{-1}(C X' + K X)`` and ``b_out = M^{-1} Gamma`` (XY stage).

    Parameters
    ----------
    X, Xd : numpy.ndarray, shape (2,)
        Positions [m] and velocities [m/s].
    p : numpy.ndarray, shape (XY_N_PARAMS,)
        :meth:`XYStageParams.as_array`.
    f_out : numpy.ndarray, shape (2,)
        Output: drift ``f`` [m/s²].
    b_out : numpy.ndarray, shape (2, 2)
        Output: input matrix ``b`` [1/kg].
    """
    mx, my, kappa = p[XY_MX], p[XY_MY], p[XY_KAPPA]
    f_out[0] = -(p[XY_CX] * Xd[0] + p[XY_KX] * X[0]) / mx
    f_out[1] = -(p[XY_CY] * Xd[1] + p[XY_KY] * X[1]) / my
    b_out[0, 0] = 1.0 / mx
    b_out[0, 1] = kappa / mx
    b_out[1, 0] = kappa / my
    b_out[1, 1] = 1.0 / my


def xy_stage(
    m: tuple[float, float] = (2.0, 2.0),
    c: tuple[float, float] = (3000.0, 3000.0),
    k: tuple[float, float] = (70000.0, 70000.0),
    coupling: float = 0.05,
) -> ControlAffinePlant:
    """Cross-coupled two-axis stage as a :class:`ControlAffinePlant`.

    ``X'' = -M^{-1}(C X' + K X) + M^{-1} Gamma u + d``; the model is documented in
    :class:`XYStageParams`. State ``[x, y, x', y']`` [m, m/s], input ``u`` [N].

    Parameters
    ----------
    m, c, k, coupling
        See :class:`XYStageParams`.

    Returns
    -------
    ControlAffinePlant
        ``n_coords = 2``, ``order = 2``, ``fb_kernel =`` :func:`xy_stage_fb`,
        ``params`` = :meth:`XYStageParams.as_array` (indices ``XY_*``).

    Raises
    ------
    ParameterError
        If a parameter is out of range (the message names it).
    """
    params = XYStageParams(m=m, c=c, k=k, coupling=coupling)
    return _kernel_plant(xy_stage_fb, params.as_array(), 2)


# --- kind codes of the built-in kernels (compiled loop) --------------------------------
AFFINE_KIND_PYTHON = -1  #: no built-in kernel: the plant runs on the Python path
AFFINE_KIND_TWO_LINK = 0  #: ``fb_kernel`` is :func:`two_link_fb`
AFFINE_KIND_XY_STAGE = 1  #: ``fb_kernel`` is :func:`xy_stage_fb`

#: (kernel, kind code, length of its parameter array) of the built-in kernels
_BUILTIN_KERNELS = (
    (two_link_fb, AFFINE_KIND_TWO_LINK, TL_N_PARAMS),
    (xy_stage_fb, AFFINE_KIND_XY_STAGE, XY_N_PARAMS),
)
