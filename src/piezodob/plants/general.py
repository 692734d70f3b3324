r"""The paper's general control-affine plant (eqs. 1–3); two worked examples are in
:mod:`piezodob.plants.examples`.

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
Python ``f``/``b`` call: C functions of the engine (``include/pzd_affine.h``), so the C
loop and the Python calls get the same numbers.

Compiled loop
-------------
:attr:`ControlAffinePlant.kind` is the code under which the C simulation loop
(:mod:`piezodob.sim.affine`) runs a built-in kernel: ``AFFINE_KIND_TWO_LINK``
(:func:`two_link_fb`), ``AFFINE_KIND_XY_STAGE`` (:func:`xy_stage_fb`), and
``AFFINE_KIND_PYTHON`` (``-1``) for every other plant (a Python ``f``/``b`` or a
kernel of one's own), which then runs on the Python path: a Python loop that calls
the C tick functions (sampling, DAC, delay, records) around the controller's ``step``
and the plant's RK4 in Python.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from piezodob._validation import (
    as_finite_1d,
    check_int,
    describe,
)
from piezodob.errors import DataError, ParameterError, PiezodobTypeError

__all__ = [
    "AFFINE_KIND_PYTHON",
    "AFFINE_KIND_TWO_LINK",
    "AFFINE_KIND_XY_STAGE",
    "ControlAffinePlant",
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
        Optional kernel ``fb_kernel(X, Xd, params, f_out, b_out)`` computing the same
        ``f`` and ``b`` in place (time invariant, ``order == 2`` only): one call fills
        both, and then :meth:`fb`, :meth:`highest_derivative` and :meth:`rhs` use it
        instead of ``f`` and ``b``.  It is called with ``X`` and ``Xd`` (position and
        velocity, float64 ``(m,)``, C-contiguous), ``params`` (the read-only float64
        array below) and two new float64 arrays ``f_out`` ``(m,)`` and ``b_out``
        ``(m, m)``, uninitialized, that it must fill completely; its return value is
        ignored.  The built-in kernels (:func:`two_link_fb`, :func:`xy_stage_fb`, in C)
        make the plant run in the C loop (:attr:`kind`); any other callable (a plain
        Python function, or any other object with ``__call__``) is called from Python,
        once per evaluation, on the Python path.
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
        if self.fb_kernel is not None and self.params is not None:
            from piezodob.plants.examples import BUILTIN_KERNELS  # the examples import this

            for kernel, _, n_params in BUILTIN_KERNELS:
                if self.fb_kernel is kernel and (self.n_coords != 2
                                                 or self.params.size != n_params):
                    raise ParameterError(
                        f"fb_kernel {kernel.__name__} is a two-coordinate plant with "
                        f"{n_params} parameters, got n_coords = {self.n_coords} and "
                        f"{self.params.size} parameters")

    @property
    def kind(self) -> int:
        """Kind code of :attr:`fb_kernel` for the compiled loop (module docstring).

        ``AFFINE_KIND_TWO_LINK`` or ``AFFINE_KIND_XY_STAGE`` when ``fb_kernel`` is that
        built-in kernel (whose ``n_coords == 2`` and parameter length the constructor
        enforces); otherwise ``AFFINE_KIND_PYTHON``. Always ``AFFINE_KIND_PYTHON`` for a subclass
        (it may override :meth:`rhs`, which the compiled loop would bypass).
        """
        if type(self) is not ControlAffinePlant or self.n_coords != 2 or self.params is None:
            return AFFINE_KIND_PYTHON
        from piezodob.plants.examples import BUILTIN_KERNELS  # the examples import this

        for kernel, code, n_params in BUILTIN_KERNELS:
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


def _pair(name: str, value: Any, check: Callable[[str, object], float]
          ) -> tuple[float, float]:
    try:  # a sequence; not a dict or set (no order), a string or a 0-d array
        items: tuple[Any, ...] | None = None if isinstance(
            value, str | bytes | dict | set | frozenset) else tuple(value)
    except TypeError:
        items = None
    if items is None or len(items) != 2:
        raise ParameterError(f"{name} must be a pair (x, y) of numbers, got {describe(value)}")
    return check(f"{name}[0]", items[0]), check(f"{name}[1]", items[1])


# --- kind codes of the built-in kernels (compiled loop) --------------------------------
AFFINE_KIND_PYTHON = -1  #: no built-in kernel: the plant runs on the Python path
AFFINE_KIND_TWO_LINK = 0  #: ``fb_kernel`` is :func:`two_link_fb`
AFFINE_KIND_XY_STAGE = 1  #: ``fb_kernel`` is :func:`xy_stage_fb`
