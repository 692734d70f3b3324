r"""Exact discretisation of linear time-invariant systems over one sampling period.

For ``x' = A x + B u(tau)`` on ``[0, Ts]`` the solution is

.. math::

    x(T_s) = e^{A T_s} x(0) + \int_0^{T_s} e^{A (T_s - s)} B\, u(s)\, ds,

and both terms are blocks of the exponential of one augmented matrix (Van Loan's
method), so a single :func:`scipy.linalg.expm` gives them exactly (to the rounding of
``expm``: a few ulps of the largest entries; the matrix is first balanced by an exact
power-of-two diagonal similarity).

:func:`zoh`
    The input is held constant (zero-order hold):
    ``exp([[A, B], [0, 0]] Ts) = [[Ad, Bd], [0, I]]``.
:func:`zoh_poly`
    The input is a polynomial in the time since the period's start,
    ``u(tau) = sum_j u_j tau^j``; the augmented system appends the chain of
    integrators that generates the monomials (derivation in its docstring).

This is the lowest layer: it knows nothing of the plants.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import scipy.linalg

from piezodob._validation import check_int, check_positive, describe
from piezodob.errors import ParameterError

__all__ = ["zoh", "zoh_poly"]


def _expm_balanced(F: np.ndarray) -> np.ndarray:
    """``expm(F)`` after a diagonal balancing ``F = D F~ D^{-1}``.

    ``D`` holds powers of two (LAPACK ``gebal``, no permutation), so the scaling is
    exact and ``expm(F) = D expm(F~) D^{-1}`` changes nothing in exact arithmetic; it
    evens out the row and column norms of badly scaled plants (stiff springs next to
    small input gains), which keeps the rounding error of the small entries small
    (about 1e-14 relative instead of 1e-13 for the piezo with a second mode).
    """
    fb, (scale, _) = scipy.linalg.matrix_balance(F, permute=False, separate=True)
    return scale[:, None] * scipy.linalg.expm(fb) / scale[None, :]


def _as_matrix_pair(A: npt.ArrayLike, B: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, bool]:
    """Validate ``A`` (square, finite) and ``B`` (``(n,)`` or ``(n, m)``, finite).

    Returns ``A``, ``B`` as a 2-D float64 matrix, and whether ``B`` was 1-D.
    """
    try:
        a = np.array(A, dtype=np.float64)
        b = np.array(B, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"A and B must be real arrays ({exc})") from None
    if a.ndim != 2 or a.shape[0] != a.shape[1] or a.shape[0] == 0:
        raise ParameterError(f"A must be a non-empty square matrix, got shape {a.shape}")
    n = a.shape[0]
    vector = b.ndim == 1
    if vector:
        b = b[:, None]
    if b.ndim != 2 or b.shape[0] != n:
        raise ParameterError(
            f"B must have shape ({n},) or ({n}, m) to match A of shape {a.shape}, "
            f"got shape {np.shape(B)}"
        )
    for name, arr in (("A", a), ("B", b)):
        bad = ~np.isfinite(arr)
        if bad.any():
            idx = tuple(int(i) for i in np.argwhere(bad)[0])
            raise ParameterError(f"{name}{list(idx)} is {describe(float(arr[idx]))}; "
                                 "all entries must be finite")
    return a, b, vector


def zoh(A: npt.ArrayLike, B: npt.ArrayLike, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    r"""Exact zero-order-hold discretisation of ``x' = A x + B u``.

    With ``u`` constant over ``[0, Ts]``, ``x(Ts) = Ad x(0) + Bd u`` where

    .. math::

        \exp\!\left(\begin{bmatrix} A & B \\ 0 & 0 \end{bmatrix} T_s\right)
        = \begin{bmatrix} A_d & B_d \\ 0 & I \end{bmatrix},\qquad
        A_d = e^{A T_s},\quad B_d = \int_0^{T_s} e^{A s}\, ds\; B .

    Parameters
    ----------
    A : array_like, shape (n, n)
        State matrix, finite.
    B : array_like, shape (n,) or (n, m)
        Input matrix (a vector for one input), finite.
    Ts : float
        Sampling period [s], ``> 0``.

    Returns
    -------
    Ad : numpy.ndarray, shape (n, n)
        ``exp(A Ts)``.
    Bd : numpy.ndarray, same shape as ``B``
        Held-input matrix.

    Raises
    ------
    ParameterError
        If a shape does not fit, an entry is not finite or ``Ts <= 0``.

    Examples
    --------
    >>> Ad, Bd = zoh([[-1.0]], [1.0], 0.5)
    >>> bool(np.isclose(Ad[0, 0], np.exp(-0.5))), bool(np.isclose(Bd[0], 1 - np.exp(-0.5)))
    (True, True)
    """
    a, b, vector = _as_matrix_pair(A, B)
    ts = check_positive("Ts", Ts)
    n, m = b.shape
    big = np.zeros((n + m, n + m))
    big[:n, :n] = a * ts
    big[:n, n:] = b * ts
    phi = _expm_balanced(big)
    ad = np.ascontiguousarray(phi[:n, :n])
    bd = np.ascontiguousarray(phi[:n, n:])
    return ad, (bd[:, 0].copy() if vector else bd)


def zoh_poly(
    A: npt.ArrayLike, B: npt.ArrayLike, Ts: float, degree: int
) -> tuple[np.ndarray, list[np.ndarray]]:
    r"""Exact discretisation of ``x' = A x + B u(tau)`` for a polynomial input.

    For ``u(tau) = sum_{j=0}^{d} u_j tau^j`` on ``[0, Ts]`` (``u_j`` vectors of the
    ``m`` inputs, ``d = degree``)

    .. math::

        x(T_s) = A_d\, x(0) + \sum_{j=0}^{d} G_j\, u_j,\qquad
        G_j = \int_0^{T_s} e^{A (T_s - s)} B\, s^j\, ds .

    Derivation
    ----------
    The monomials are generated by a chain of integrators. Let ``q_j(tau) = tau^j /
    j!``, so ``q_0' = 0``, ``q_j' = q_{j-1}``, ``q_j(0) = [j = 0]``, and
    ``u = sum_j u_j j! q_j``. To keep the augmented matrix linear in the unknown
    coefficients, put the coefficients in the *initial state* of a vector chain
    ``r_0, ..., r_d`` (each of length ``m``):

    .. math::

        x' = A x + B r_0,\qquad r_j' = r_{j+1}\ (j < d),\qquad r_d' = 0,\qquad
        r_j(0) = j!\, u_j ,

    whose solution is ``r_0(tau) = sum_j r_j(0) tau^j / j! = u(tau)`` (``r_j`` is the
    ``j``-th derivative of ``u``). The augmented system ``xi' = F xi``,
    ``xi = [x, r_0, ..., r_d]``, is linear and autonomous, so
    ``xi(Ts) = exp(F Ts) xi(0)`` exactly, and the block ``Phi_{x, r_j}`` of
    ``Phi = exp(F Ts)`` equals ``int_0^Ts e^{A (Ts - s)} B s^j / j! ds``. Hence

    .. math::

        A_d = \Phi_{xx},\qquad G_j = j!\,\Phi_{x, r_j}.

    For good scaling the chain is written in the dimensionless time ``tau / Ts``
    (``r~_j = Ts^j r_j``): the matrix passed to ``expm`` is

    .. math::

        F T_s \sim \begin{bmatrix}
            A T_s & B T_s & 0 & \cdots & 0\\
            0 & 0 & I & & \\
              &   & \ddots & \ddots & \\
              &   &   & 0 & I\\
            0 &   &   &   & 0
        \end{bmatrix},
        \qquad G_j = j!\, T_s^{j}\, \tilde\Phi_{x, \tilde r_j},

    whose blocks are all of order one (the similarity ``diag(I, I, Ts I, ...)``
    changes nothing in exact arithmetic). ``degree = 0`` reproduces :func:`zoh`.

    Parameters
    ----------
    A : array_like, shape (n, n)
        State matrix, finite.
    B : array_like, shape (n,) or (n, m)
        Input matrix, finite.
    Ts : float
        Period [s], ``> 0``.
    degree : int
        Polynomial degree ``d >= 0`` of the input.

    Returns
    -------
    Ad : numpy.ndarray, shape (n, n)
        ``exp(A Ts)``.
    G : list of numpy.ndarray
        ``degree + 1`` matrices ``G[j]``, each the shape of ``B`` (``(n,)`` for a
        1-D ``B``): the response at ``Ts`` to the input ``tau^j``.

    Raises
    ------
    ParameterError
        If a shape does not fit, an entry is not finite, ``Ts <= 0`` or
        ``degree < 0``.

    Examples
    --------
    Double integrator ``x'' = u`` with a unit ramp ``u = tau``: ``x(Ts) = Ts^3 / 6``.

    >>> Ad, G = zoh_poly([[0.0, 1.0], [0.0, 0.0]], [0.0, 1.0], 2.0, 1)
    >>> bool(np.isclose(G[1][0], 8.0 / 6.0)), bool(np.isclose(G[1][1], 2.0))
    (True, True)
    """
    a, b, vector = _as_matrix_pair(A, B)
    ts = check_positive("Ts", Ts)
    d = check_int("degree", degree, minimum=0)
    n, m = b.shape
    size = n + (d + 1) * m
    big = np.zeros((size, size))
    big[:n, :n] = a * ts
    big[:n, n : n + m] = b * ts
    eye = np.eye(m)
    for j in range(d):
        r0 = n + j * m
        big[r0 : r0 + m, r0 + m : r0 + 2 * m] = eye
    phi = _expm_balanced(big)
    ad = np.ascontiguousarray(phi[:n, :n])
    g: list[np.ndarray] = []
    for j in range(d + 1):
        c0 = n + j * m
        gj = phi[:n, c0 : c0 + m] * (math.factorial(j) * ts**j)
        g.append(gj[:, 0].copy() if vector else np.ascontiguousarray(gj))
    return ad, g
