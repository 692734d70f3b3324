"""The numba versions of the built-in plants' kernels (:mod:`piezodob.plants.examples`),
kept only until numba leaves: the reference of the C engine's tests
(``tests/_c/test_affine.py``) and what the numba loop (:mod:`piezodob.sim._affine_numba`)
inlines.  The C that replaces them is ``include/pzd_affine.h``: ``pzd_two_link_mass_matrix``,
``pzd_two_link_energy``, ``pzd_two_link_fb``, ``pzd_xy_stage_fb``."""

from __future__ import annotations

import math

import numba
import numpy as np

from piezodob.plants.examples import (
    TL_FV1,
    TL_FV2,
    TL_G,
    TL_L1,
    TL_L2,
    TL_M1,
    TL_M2,
    XY_CX,
    XY_CY,
    XY_KAPPA,
    XY_KX,
    XY_KY,
    XY_MX,
    XY_MY,
)

__all__: list[str] = []


@numba.njit(cache=True)
def _two_link_mass_matrix_numba(q: np.ndarray, p: np.ndarray, out: np.ndarray) -> None:
    """:func:`two_link_mass_matrix` in numba (the reference of the C kernel's tests)."""
    m1, m2, l1, l2 = p[TL_M1], p[TL_M2], p[TL_L1], p[TL_L2]
    c2 = math.cos(q[1])
    m22 = m2 * l2 * l2
    m12 = m22 + m2 * l1 * l2 * c2
    out[0, 0] = (m1 + m2) * l1 * l1 + m22 + 2.0 * m2 * l1 * l2 * c2
    out[0, 1] = m12
    out[1, 0] = m12
    out[1, 1] = m22


@numba.njit(cache=True)
def _two_link_energy_numba(q: np.ndarray, qd: np.ndarray, p: np.ndarray) -> float:
    """:func:`two_link_energy` in numba (the reference of the C kernel's tests)."""
    M = np.empty((2, 2))
    _two_link_mass_matrix_numba(q, p, M)
    kinetic = 0.5 * (M[0, 0] * qd[0] * qd[0] + 2.0 * M[0, 1] * qd[0] * qd[1]
                     + M[1, 1] * qd[1] * qd[1])
    m1, m2, l1, l2, g = p[TL_M1], p[TL_M2], p[TL_L1], p[TL_L2], p[TL_G]
    potential = (m1 + m2) * g * l1 * math.sin(q[0]) + m2 * g * l2 * math.sin(q[0] + q[1])
    return kinetic + potential


@numba.njit(cache=True)
def _two_link_fb_numba(
    q: np.ndarray, qd: np.ndarray, p: np.ndarray, f_out: np.ndarray, b_out: np.ndarray
) -> None:
    """:func:`two_link_fb` in numba (what the numba loop inlines, and the reference of
    the C kernel's tests)."""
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


@numba.njit(cache=True)
def _xy_stage_fb_numba(
    X: np.ndarray, Xd: np.ndarray, p: np.ndarray, f_out: np.ndarray, b_out: np.ndarray
) -> None:
    """:func:`xy_stage_fb` in numba (what the numba loop inlines, and the reference of
    the C kernel's tests)."""
    mx, my, kappa = p[XY_MX], p[XY_MY], p[XY_KAPPA]
    f_out[0] = -(p[XY_CX] * Xd[0] + p[XY_KX] * X[0]) / mx
    f_out[1] = -(p[XY_CY] * Xd[1] + p[XY_KY] * X[1]) / my
    b_out[0, 0] = 1.0 / mx
    b_out[0, 1] = kappa / mx
    b_out[1, 0] = kappa / my
    b_out[1, 1] = 1.0 / my
