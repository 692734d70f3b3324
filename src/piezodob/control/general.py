r"""Sliding-mode control of the general control-affine plant (paper sec. 2, Theorems 1–3).

Plant and surface
-----------------
The plant is ``X^(n) = f(t, X, ..., X^(n-1)) + b(...) u + d(t)`` with ``m`` coordinates
(:class:`~piezodob.plants.general.ControlAffinePlant`; ``d`` is *added*). With
``e = X - X_d`` the sliding variable of eq. 4 is, per coordinate (diagonal gains),

.. math:: S = \sum_{i=0}^{n-1} c_i \circ e^{(i)},\qquad c_{n-1} = 1,

and along the plant

.. math:: \dot S = f + b u + d - X_d^{(n)} + \sum_{i=0}^{n-2} c_i \circ e^{(i+1)}.

The surface is Hurwitz when ``s^{n-1} + c_{n-2} s^{n-2} + ... + c_0`` is (checked; for
``n = 2`` this is ``c_0 > 0``, the piezo's ``S = e' + lambda e``). The paper prints the
special case ``c_0 = 1`` and ``c_i = K_i``.

Control law (Theorems 1–3)
--------------------------
.. math:: u = b^{-1}\Big(-f - \hat d + X_d^{(n)} - \sum_{i<n-1} c_i e^{(i+1)}
          - \eta_1 S - \eta_2\,\sigma(S)\Big)

with ``sigma = sgn`` or, with a boundary layer ``phi``, ``sat(S / phi)``; this gives
``S' = -eta1 S - eta2 sigma(S) + (d - d_hat)``. What ``d_hat`` is depends on
``disturbance``:

``"none"``      ``d_hat = 0`` (plain SMC; robustness only through ``eta2``).
``"oracle"``    ``d_hat = d(t_k)`` taken from the oracle vector (Theorem 1, verification).
``"dob"``       the observer of eq. 9, ``d_hat' = L (X^(n) - f - b u - d_hat) = L (d - d_hat)``
                (Theorem 2; use ``eta2 >= d_bar / L`` for ``|d'| <= d_bar``).
``"modified"``  the modified observer of Theorem 3, ``d_hat' = L (d - d_hat) + gamma S``;
                normally with ``eta2 = 0``. With ``d_tilde = d - d_hat`` and constant ``d``,
                ``V = S^T S / 2 + d_tilde^T d_tilde / (2 gamma)`` gives
                ``V' = -S^T eta1 S - (L / gamma) d_tilde^T d_tilde`` (the cross terms
                ``S^T d_tilde`` cancel only with ``+gamma S``). The paper's eq. 18 prints
                ``+ b u``; eqs. 9 and 20 need ``- b u``.

Acceleration-free observer
--------------------------
Neither observer is implemented with ``X^(n)``: with ``d_hat = z + p``, ``p = L X^(n-1)``,

.. math:: \dot z = -L (f + b u + z + p) + \gamma S

(``gamma = 0`` for ``"dob"``) gives ``d_hat' = z' + L X^(n) = L (X^(n) - f - b u - d_hat)
+ gamma S`` exactly. It is discretized by forward Euler at the controller's ``Ts``;
``0 < L Ts < 1`` is required (the forward-Euler pole ``1 - L Ts`` must lie in ``(0, 1)``).
:func:`measured_observer_step` is the same observer written with a measured ``X^(n)``
(reference implementation for tests); the two are identical when ``X^(n)`` is taken as
the forward difference ``(X^(n-1)_{k+1} - X^(n-1)_k) / Ts``.

Discrete update at tick ``k`` (``t_k = k Ts``)
----------------------------------------------
1. State estimate ``Xs_k = [X_k, X'_k, ..., X^(n-1)_k]`` (from ``y_k`` and earlier samples,
   or from the oracle), ``S_k``, ``f_k = f(t_k, Xs_k)``, ``b_k``.
2. ``p_k = L X^(n-1)_k``; ``d_hat_k = z_k + p_k`` (``z_k`` was computed at tick ``k-1``
   from ``u_{k-1}`` and ``Xs_{k-1}``); at the switch-on tick ``z_k := -p_k`` so
   ``d_hat_k = 0`` (bumpless); before it ``d_hat_k = 0`` and ``z`` is not advanced.
3. ``u_k`` from the law above with ``d_hat_k``.
4. ``z_{k+1} = z_k + Ts (-L (f_k + b_k u_k + z_k + p_k) + gamma S_k)`` with this ``u_k``.

So ``d_hat_k`` depends on ``y_0..y_k`` and ``u_0..u_{k-1}``, never on ``u_k``.

State estimation (``estimator``)
--------------------------------
``"oracle"``      ``Xs_k`` is the true state from the oracle vector (``uses_oracle``).
``"difference"``  ``X_k = y_k``; ``D_i`` (estimate of ``X^(i)``) is the backward difference
                  of ``D_{i-1}`` through an optional first-order low-pass of time constant
                  ``tau`` (backward Euler, ``a = Ts / (tau + Ts)``):
                  ``D_i,k = D_i,k-1 + a ((D_{i-1},k - D_{i-1},k-1) / Ts - D_i,k-1)``.
                  Each stage lags by ``Ts/2 + tau`` at low frequency (exactly, for a
                  polynomial input of degree ``i + 1``), so ``D_i`` lags ``X^(i)`` by
                  ``i (Ts/2 + tau)``. The first tick assumes rest (derivatives zero).
"""

from __future__ import annotations

import inspect
import math
import re
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from piezodob._validation import check_finite, check_nonnegative
from piezodob.control.base import KIND_PYTHON
from piezodob.errors import DataError, ParameterError, PiezodobTypeError
from piezodob.plants.general import ControlAffinePlant

__all__ = [
    "DISTURBANCE_MODES",
    "ESTIMATORS",
    "GeneralSMC",
    "auxiliary_observer_step",
    "difference_estimate",
    "dob_smc",
    "measured_observer_step",
    "modified_dob_smc",
    "sliding_surface",
    "smc",
    "surface_gains_from_pole",
]

#: Accepted values of :attr:`GeneralSMC.disturbance`.
DISTURBANCE_MODES = ("none", "oracle", "dob", "modified")
#: Accepted values of :attr:`GeneralSMC.estimator`.
ESTIMATORS = ("oracle", "difference")


# --- pure helpers ------------------------------------------------------------------------
def surface_gains_from_pole(lam: ArrayLike, order: int) -> np.ndarray:
    r"""Surface gains putting every root of the surface polynomial at ``-lam``.

    ``S = (d/dt + lam)^{n-1} e``, i.e. ``c_i = binom(n-1, i) lam^{n-1-i}``.

    Parameters
    ----------
    lam : float or array_like, shape (m,)
        Pole(s) ``> 0`` [1/s].
    order : int
        Plant order ``n >= 1``.

    Returns
    -------
    numpy.ndarray, shape (n-1,) or (n-1, m)
        ``[c_0, ..., c_{n-2}]`` (rows), for a scalar or per-coordinate ``lam``.
    """
    lam_a = np.asarray(lam, dtype=np.float64)
    if not np.all(np.isfinite(lam_a)) or np.any(lam_a <= 0):
        raise ParameterError(f"lam must be finite and > 0, got {lam!r}")
    n = int(order)
    if n < 1:
        raise ParameterError(f"order must be >= 1, got {order!r}")
    rows = [math.comb(n - 1, i) * lam_a ** (n - 1 - i) for i in range(n - 1)]
    return np.array(rows, dtype=np.float64).reshape((n - 1, *lam_a.shape))


def sliding_surface(Xs: np.ndarray, ref: np.ndarray, c: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Sliding variable and the known part of its derivative.

    Parameters
    ----------
    Xs : numpy.ndarray, shape (n, m)
        ``[X, X', ..., X^(n-1)]``.
    ref : numpy.ndarray, shape (n + 1, m)
        ``[X_d, X_d', ..., X_d^(n)]``.
    c : numpy.ndarray, shape (n - 1, m)
        Gains ``c_0..c_{n-2}`` (``c_{n-1} = 1`` implied).

    Returns
    -------
    S : numpy.ndarray, shape (m,)
        ``sum_{i<n} c_i e^(i)``.
    Sdot_known : numpy.ndarray, shape (m,)
        ``sum_{i<n-1} c_i e^(i+1)``, so that ``S' = X^(n) - X_d^(n) + Sdot_known``.
    """
    n = Xs.shape[0]
    e = Xs - ref[:n]
    S = e[n - 1].copy()
    Sk = np.zeros(Xs.shape[1])
    for i in range(n - 1):
        S += c[i] * e[i]
        Sk += c[i] * e[i + 1]
    return S, Sk


def auxiliary_observer_step(z: np.ndarray, p: np.ndarray, f: np.ndarray, bu: np.ndarray,
                            S: np.ndarray, L: np.ndarray, gamma: np.ndarray | float,
                            Ts: float) -> np.ndarray:
    """Forward-Euler step of the acceleration-free observer (used in closed loop).

    ``z_{k+1} = z_k + Ts (-L (f_k + b_k u_k + z_k + p_k) + gamma S_k)``, with
    ``p_k = L X^(n-1)_k`` and ``d_hat_k = z_k + p_k``.

    Parameters
    ----------
    z, p, f, bu, S : numpy.ndarray, shape (m,)
        ``z_k``, ``p_k``, ``f_k``, ``b_k u_k``, ``S_k``.
    L, gamma : numpy.ndarray, shape (m,), or float
        Observer gain and sliding-variable gain (``gamma = 0``: the eq. 9 observer).
    Ts : float
        Sampling period [s].

    Returns
    -------
    numpy.ndarray, shape (m,)
        ``z_{k+1}``.
    """
    return z + Ts * (-L * (f + bu + z + p) + gamma * S)


def measured_observer_step(d_hat: np.ndarray, highest: np.ndarray, f: np.ndarray,
                           bu: np.ndarray, S: np.ndarray, L: np.ndarray,
                           gamma: np.ndarray | float, Ts: float) -> np.ndarray:
    """Forward-Euler step of the observer written with a measured ``X^(n)``.

    ``d_hat_{k+1} = d_hat_k + Ts (L (X^(n)_k - f_k - b_k u_k - d_hat_k) + gamma S_k)``
    (eq. 9 with the modified term of Theorem 3). Reference implementation for tests:
    with ``X^(n)_k = (X^(n-1)_{k+1} - X^(n-1)_k) / Ts`` it equals
    :func:`auxiliary_observer_step` followed by ``d_hat = z + L X^(n-1)``.

    Parameters
    ----------
    d_hat, highest, f, bu, S : numpy.ndarray, shape (m,)
        ``d_hat_k``, ``X^(n)_k``, ``f_k``, ``b_k u_k``, ``S_k``.
    L, gamma : numpy.ndarray, shape (m,), or float
        Gains.
    Ts : float
        Sampling period [s].

    Returns
    -------
    numpy.ndarray, shape (m,)
        ``d_hat_{k+1}``.
    """
    return d_hat + Ts * (L * (highest - f - bu - d_hat) + gamma * S)


def difference_estimate(prev: np.ndarray | None, y: ArrayLike, Ts: float, alpha: float,
                        order: int) -> np.ndarray:
    """One tick of the ``"difference"`` state estimator.

    ``D_0 = y_k``; for ``1 <= i < order``,
    ``D_i,k = D_i,k-1 + alpha ((D_{i-1},k - D_{i-1},k-1) / Ts - D_i,k-1)``:
    the backward difference of the previous stage's output through a backward-Euler
    first-order low-pass, ``alpha = Ts / (tau + Ts)`` (``alpha = 1``: no filter).
    In steady state each stage lags by ``Ts/2 + tau``: ``D_i`` equals
    ``X^(i)(t_k - i (Ts/2 + tau))`` exactly when ``X`` is a polynomial of degree
    ``i + 1``, and to first order in the lag otherwise.

    Parameters
    ----------
    prev : numpy.ndarray, shape (order, m), or None
        ``[D_0, ..., D_{order-1}]`` of the previous tick; ``None`` on the first tick
        (the plant is taken at rest: ``D_i = 0`` for ``i >= 1``).
    y : array_like, shape (m,)
        Measured ``X_k``.
    Ts : float
        Sampling period [s].
    alpha : float
        Filter coefficient in ``(0, 1]``.
    order : int
        Plant order ``n`` (number of rows).

    Returns
    -------
    numpy.ndarray, shape (order, m)
        ``[D_0, ..., D_{order-1}]`` at tick ``k``.
    """
    y = np.asarray(y, dtype=np.float64)
    new = np.zeros((order, y.size))
    new[0] = y
    if prev is not None:
        for i in range(1, order):
            raw = (new[i - 1] - prev[i - 1]) / Ts
            new[i] = prev[i] + alpha * (raw - prev[i])
    return new


# --- validation --------------------------------------------------------------------------
def _per_coord(name: str, value: object, m: int, *, strict: bool) -> np.ndarray:
    """A gain given as a scalar or one value per coordinate, as a read-only (m,) array."""
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise PiezodobTypeError(f"{name} must be a number or an array of numbers, "
                                f"got {value!r}") from None
    if a.shape == ():
        a = np.full(m, float(a))
    elif a.shape != (m,):
        raise ParameterError(
            f"{name} must be a scalar or have length {m} (one value per coordinate, "
            f"n_coords = {m}), got shape {a.shape}")
    for i, v in enumerate(a):
        if not math.isfinite(v):
            raise ParameterError(f"{name}[{i}] must be finite, got {v!r}")
        if strict and v <= 0.0:
            raise ParameterError(f"{name}[{i}] must be > 0, got {v!r}")
        if not strict and v < 0.0:
            raise ParameterError(f"{name}[{i}] must be >= 0, got {v!r}")
    a = a.copy()
    a.setflags(write=False)
    return a


def _surface_gains(c: Any, n: int, m: int) -> np.ndarray:
    """``c`` as a read-only (n-1, m) array, positive and Hurwitz per coordinate."""
    if n == 1:
        if c is not None and np.size(c) != 0:
            raise ParameterError(f"c must be None or empty for order 1 (S = e), got {c!r}")
        out = np.zeros((0, m))
        out.setflags(write=False)
        return out
    if c is None:
        raise ParameterError(f"c (the {n - 1} surface gains c_0..c_{n - 2}) is required "
                             f"for order {n}")
    try:
        a = np.asarray(c, dtype=np.float64)
    except (TypeError, ValueError):
        raise PiezodobTypeError(f"c must be a number or an array of numbers, "
                                f"got {c!r}") from None
    if a.shape == ():
        a = np.full((n - 1, m), float(a))
    elif a.shape == (n - 1,):
        a = np.repeat(a[:, None], m, axis=1)
    elif a.shape == (n - 1, m):
        a = a.copy()
    elif n == 2 and a.shape == (m,):
        a = a.reshape(1, m).copy()
    else:
        raise ParameterError(
            f"c must be a scalar, shape ({n - 1},) (c_0..c_{n - 2}, the same for every "
            f"coordinate) or shape ({n - 1}, {m}) (one column per coordinate), got shape "
            f"{a.shape}")
    for (i, j), v in np.ndenumerate(a):
        if not math.isfinite(v) or v <= 0.0:
            raise ParameterError(
                f"c[{i}, {j}] (gain of e^({i}) in S) must be finite and > 0 for a Hurwitz "
                f"surface, got {v!r}")
    if n > 3:  # n <= 3: positive coefficients are sufficient
        for j in range(m):
            roots = np.roots(np.concatenate([[1.0], a[::-1, j]]))
            if np.any(roots.real >= 0.0):
                raise ParameterError(
                    f"c[:, {j}] = {a[:, j].tolist()} gives a non-Hurwitz surface polynomial "
                    f"(roots {np.round(roots, 6).tolist()}); all roots of "
                    f"s^{n - 1} + c_{n - 2} s^{n - 2} + ... + c_0 must have negative real "
                    f"parts (try surface_gains_from_pole)")
    a.setflags(write=False)
    return a


# --- the controller ----------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class GeneralSMC:
    r"""Discrete-time SMC / DOB-SMC of the general plant ``X^(n) = f + b u + d``.

    The law, the observers, the update order at a tick and the state estimators are
    described in the module docstring. Prefer the constructors :func:`smc`,
    :func:`dob_smc` and :func:`modified_dob_smc`.

    Parameters
    ----------
    model : ControlAffinePlant
        Nominal model; ``model.fb(t_k, Xs_k)`` gives ``f`` and ``b`` (``b`` must be
        invertible along the trajectory).
    c : float or array_like or None
        Surface gains ``c_0..c_{n-2}``: a scalar, shape ``(n-1,)`` (same for every
        coordinate), ``(n-1, m)``, or for ``n = 2`` also ``(m,)``; ``None`` for ``n = 1``.
        Must make the surface Hurwitz (positive; checked by roots for ``n > 3``).
    eta1 : float or array_like, shape (m,)
        Linear reaching gain ``> 0`` [1/s].
    eta2 : float or array_like, shape (m,), default 0
        Switching gain ``>= 0`` [units of ``X^(n)``].
    phi : float or array_like, shape (m,), optional
        Boundary-layer width ``> 0`` (``sat(S/phi)`` replaces ``sgn(S)``); ``None`` for
        ``sgn``.
    disturbance : {"none", "oracle", "dob", "modified"}, default "none"
        Source of ``d_hat`` (module docstring).
    L : float or array_like, shape (m,), default 20
        Observer gain ``> 0`` [1/s], with ``0 < L Ts < 1`` (observers only).
    gamma : float or array_like, shape (m,), default 1
        Gain ``> 0`` of ``S`` in the modified observer (``"modified"`` only; ``"dob"``
        uses 0).
    estimator : {"difference", "oracle"}, default "difference"
        How ``X, ..., X^(n-1)`` are obtained (module docstring).
    tau : float, default 0
        Low-pass time constant ``>= 0`` [s] of the ``"difference"`` estimator.
    observer_on : float, default 0
        Time [s] from which ``d_hat`` is used (first tick ``k`` with ``k Ts >= observer_on``);
        switched on bumplessly (``d_hat = 0`` at that tick).
    Ts : float, default 1e-3
        Sampling period [s]; must equal the simulator's.

    Raises
    ------
    ParameterError
        A gain of the wrong length or out of range (the message names it and what is
        allowed), ``L Ts`` outside ``(0, 1)``, ``eta_eff Ts >= 2`` with
        ``eta_eff = eta1 + eta2 / phi`` (sampled ``S`` unstable even for an exact model),
        unknown ``disturbance`` / ``estimator``.
    PiezodobTypeError
        ``model`` is not a :class:`ControlAffinePlant`.

    Notes
    -----
    ``signal_names`` (``"S[i]"`` then ``"d_hat[i]"``, ``i < m``) and ``uses_oracle`` (true
    when ``estimator`` or ``disturbance`` is ``"oracle"``) are properties of the instance.
    The observer uses the *commanded* ``u_k``; with DAC quantization or saturation the
    difference becomes part of the estimated disturbance.
    """

    model: ControlAffinePlant = field(repr=False)
    # array_like on input; read-only float arrays once constructed
    c: Any
    eta1: Any
    eta2: Any = 0.0
    phi: Any = None
    disturbance: str = "none"
    L: Any = 20.0
    gamma: Any = 1.0
    estimator: str = "difference"
    tau: float = 0.0
    observer_on: float = 0.0
    Ts: float = 1e-3

    kind: ClassVar[int] = KIND_PYTHON
    if TYPE_CHECKING:  # derived in __post_init__ (for the type checker only)
        _observes: bool = field(init=False)
        _gamma_eff: np.ndarray = field(init=False)
        _k_on: int = field(init=False)
        _alpha: float = field(init=False)

    def __post_init__(self) -> None:
        if not isinstance(self.model, ControlAffinePlant):
            raise PiezodobTypeError(
                f"model must be a ControlAffinePlant, got {type(self.model).__name__}")
        m, n = self.model.n_coords, self.model.order
        if self.disturbance not in DISTURBANCE_MODES:
            raise ParameterError(f"disturbance must be one of {DISTURBANCE_MODES}, "
                                 f"got {self.disturbance!r}")
        if self.estimator not in ESTIMATORS:
            raise ParameterError(f"estimator must be one of {ESTIMATORS}, "
                                 f"got {self.estimator!r}")
        Ts = check_finite("Ts", self.Ts)
        if Ts <= 0:
            raise ParameterError(f"Ts must be > 0, got {Ts!r}")
        set_ = object.__setattr__
        set_(self, "Ts", Ts)
        set_(self, "c", _surface_gains(self.c, n, m))
        eta1 = _per_coord("eta1", self.eta1, m, strict=True)
        eta2 = _per_coord("eta2", self.eta2, m, strict=False)
        phi = None if self.phi is None else _per_coord("phi", self.phi, m, strict=True)
        set_(self, "eta1", eta1)
        set_(self, "eta2", eta2)
        set_(self, "phi", phi)
        set_(self, "L", _per_coord("L", self.L, m, strict=True))
        set_(self, "gamma", _per_coord("gamma", self.gamma, m, strict=True))
        set_(self, "tau", check_nonnegative("tau", self.tau))
        set_(self, "observer_on", check_nonnegative("observer_on", self.observer_on))
        eta_eff = eta1 + (eta2 / phi if phi is not None else 0.0)
        for i, v in enumerate(eta_eff):
            if v * Ts >= 2.0:
                what = "eta1 + eta2/phi" if self.phi is not None else "eta1"
                raise ParameterError(
                    f"{what} = {v!r} for coordinate {i} with Ts = {Ts!r}: the sampled "
                    f"sliding-variable pole 1 - {what}*Ts = {1.0 - v * Ts:.6g} must lie in "
                    f"(-1, 1); need {what} < 2/Ts = {2.0 / Ts:.6g}")
        observes = self.disturbance in ("dob", "modified")
        if observes:
            for i, v in enumerate(self.L):
                if not v * Ts < 1.0:
                    raise ParameterError(
                        f"L[{i}] * Ts = {v * Ts!r} (L[{i}] = {v!r}, Ts = {Ts!r}): the "
                        f"forward-Euler pole 1 - L Ts must lie in (0, 1), i.e. "
                        f"0 < L < 1/Ts = {1.0 / Ts:.6g}")
        set_(self, "_observes", observes)
        g = self.gamma if self.disturbance == "modified" else np.zeros(m)
        set_(self, "_gamma_eff", g)
        set_(self, "_k_on", max(0, math.ceil(self.observer_on / Ts - 1e-9)))
        set_(self, "_alpha", Ts / (self.tau + Ts))

    @property
    def signal_names(self) -> tuple[str, ...]:
        """``"S[i]"`` then ``"d_hat[i]"``, ``i < m``."""
        m = self.model.n_coords
        return tuple(f"S[{i}]" for i in range(m)) + tuple(f"d_hat[{i}]" for i in range(m))

    @property
    def uses_oracle(self) -> bool:
        """Whether the estimator or the disturbance source is the oracle."""
        return "oracle" in (self.estimator, self.disturbance)

    # state layout: [z (m), observer active (1), estimator started (1), D_0..D_{n-1} (n*m)]
    def params(self) -> np.ndarray:
        """``[c (row-major), eta1, eta2, phi (or zeros), L, gamma_eff, tau, Ts]``
        (informational; there is no compiled kernel)."""
        m = self.model.n_coords
        phi = self.phi if self.phi is not None else np.zeros(m)
        return np.concatenate([self.c.ravel(), self.eta1, self.eta2, phi, self.L,
                               self._gamma_eff, [self.tau, self.Ts]])

    def initial_state(self) -> np.ndarray:
        """``[z (m), active flag, estimator-started flag, previous estimates (n*m)]``,
        all zero."""
        m, n = self.model.n_coords, self.model.order
        return np.zeros(m + 2 + n * m)

    def _estimate(self, state: np.ndarray, y: np.ndarray, oracle: np.ndarray) -> np.ndarray:
        m, n = self.model.n_coords, self.model.order
        if self.estimator == "oracle":
            Xs = np.array(oracle[: n * m], dtype=np.float64).reshape(n, m)
            if not np.all(np.isfinite(Xs)):
                raise DataError("estimator='oracle' needs the true state in the oracle "
                                "vector (uses_oracle is true); got non-finite values")
            return Xs
        hist = state[m + 2 :].reshape(n, m)
        new = difference_estimate(None if state[m + 1] == 0.0 else hist, y[:m], self.Ts,
                                  self._alpha, n)
        state[m + 1] = 1.0
        hist[:] = new
        return new

    def step(self, state: np.ndarray, k: int, y: np.ndarray, ref: np.ndarray,
             oracle: np.ndarray, u_out: np.ndarray, sig: np.ndarray) -> None:
        """Compute ``u_k``; update the state (see the module docstring for the order)."""
        m, n = self.model.n_coords, self.model.order
        Xs = self._estimate(state, y, oracle)
        S, Sk = sliding_surface(Xs, ref, self.c)
        f, b = self.model.fb(k * self.Ts, Xs.ravel())
        active = k >= self._k_on
        p = None
        if self._observes and active:
            p = self.L * Xs[n - 1]
            if state[m] == 0.0:  # switch-on: bumpless, d_hat_k = 0
                state[:m] = -p
                state[m] = 1.0
            d_hat = state[:m] + p
        elif self.disturbance == "oracle" and active:
            d_hat = np.array(oracle[n * m :], dtype=np.float64)
        else:
            d_hat = np.zeros(m)
        if self.phi is None:
            sw = self.eta2 * np.sign(S)
        else:
            sw = self.eta2 * np.clip(S / self.phi, -1.0, 1.0)
        v = -f - d_hat + ref[n] - Sk - self.eta1 * S - sw
        try:
            u = np.linalg.solve(b, v)
        except np.linalg.LinAlgError:
            raise DataError(f"the nominal b is singular at t = {k * self.Ts:.6g} s "
                            f"(tick {k}): b = {b.tolist()}") from None
        if p is not None:
            state[:m] = auxiliary_observer_step(state[:m], p, f, b @ u, S, self.L,
                                                self._gamma_eff, self.Ts)
        u_out[:m] = u
        sig[:m] = S
        sig[m : 2 * m] = d_hat


# --- constructors ------------------------------------------------------------------------
def smc(model: ControlAffinePlant, c: ArrayLike | None, eta1: ArrayLike,
        eta2: ArrayLike = 0.0, *, phi: ArrayLike | None = None, oracle_disturbance: bool = False,
        estimator: str = "difference", tau: float = 0.0, Ts: float = 1e-3) -> GeneralSMC:
    """SMC of Theorem 1: ``d_hat = d(t_k)`` from the oracle (``oracle_disturbance=True``,
    verification only) or ``d_hat = 0``. Parameters as in :class:`GeneralSMC`."""
    return GeneralSMC(model, c, eta1, eta2, phi,
                      disturbance="oracle" if oracle_disturbance else "none",
                      estimator=estimator, tau=tau, Ts=Ts)


def dob_smc(model: ControlAffinePlant, c: ArrayLike | None, eta1: ArrayLike,
            eta2: ArrayLike, L: ArrayLike, *, phi: ArrayLike | None = None,
            estimator: str = "difference", tau: float = 0.0, observer_on: float = 0.0,
            Ts: float = 1e-3) -> GeneralSMC:
    """DOB-SMC of Theorem 2 (observer of eq. 9 plus the switching term; choose
    ``eta2 >= d_bar / L`` for ``|d'| <= d_bar``). Parameters as in :class:`GeneralSMC`."""
    return GeneralSMC(model, c, eta1, eta2, phi, disturbance="dob", L=L, estimator=estimator,
                      tau=tau, observer_on=observer_on, Ts=Ts)


def modified_dob_smc(model: ControlAffinePlant, c: ArrayLike | None, eta1: ArrayLike,
                     L: ArrayLike, gamma: ArrayLike = 1.0, *, estimator: str = "difference",
                     tau: float = 0.0, observer_on: float = 0.0, Ts: float = 1e-3
                     ) -> GeneralSMC:
    """Modified DOB-SMC of Theorem 3 (observer with ``+gamma S``, no switching term).
    Parameters as in :class:`GeneralSMC`."""
    return GeneralSMC(model, c, eta1, 0.0, None, disturbance="modified", L=L, gamma=gamma,
                      estimator=estimator, tau=tau, observer_on=observer_on, Ts=Ts)


def _parameters_of(func: Any, extra: str = "") -> None:
    """Append to ``func``'s docstring a numpydoc ``Parameters`` section with the entries of
    :class:`GeneralSMC`'s for its arguments (one text for both), then ``extra``."""
    doc = GeneralSMC.__doc__ or ""
    if "Parameters\n    ----------\n" not in doc:  # python -OO: no docstrings
        return
    body = doc.split("Parameters\n    ----------\n", 1)[1].split("\n\n", 1)[0]
    entries: dict[str, str] = {}
    for block in re.split(r"\n(?=    \w)", body):
        entries[block.strip().split(" :")[0]] = block
    names = [n for n in inspect.signature(func).parameters if n in entries]
    func.__doc__ = (func.__doc__ or "") + "\n\n    Parameters\n    ----------\n" + "\n".join(
        entries[n] for n in names) + extra


_parameters_of(smc, "\n    oracle_disturbance : bool, default False\n        ``d_hat`` from "
               "the oracle (verification only) instead of 0.")
_parameters_of(dob_smc)
_parameters_of(modified_dob_smc)
