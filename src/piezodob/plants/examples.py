"""Two worked examples of the general control-affine plant (:mod:`.general`): a planar
two-link manipulator and a cross-coupled XY stage, each with a kernel
``kernel(X, Xd, p, f_out, b_out)`` written once in C (``include/pzd_affine.h``, called
here through :mod:`piezodob._c._affine`) that the C simulation loop runs directly (kind
codes ``AFFINE_KIND_TWO_LINK``, ``AFFINE_KIND_XY_STAGE``).  The C is the only
implementation: these functions and the simulation run the same code.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from piezodob._c import _affine as _c_affine
from piezodob._validation import check_finite, check_nonnegative, check_positive
from piezodob.errors import ParameterError
from piezodob.layout import Layout
from piezodob.plants.general import (
    AFFINE_KIND_TWO_LINK,
    AFFINE_KIND_XY_STAGE,
    ControlAffinePlant,
    _kernel_plant,
    _pair,
)

__all__ = [
    "BUILTIN_KERNELS", "TL_FV1", "TL_FV2", "TL_G", "TL_L1", "TL_L2", "TL_M1", "TL_M2",
    "TL_N_PARAMS", "TWO_LINK_PARAMS", "XY_CX", "XY_CY", "XY_KAPPA", "XY_KX", "XY_KY",
    "XY_MX", "XY_MY", "XY_N_PARAMS", "XY_STAGE_PARAMS", "TwoLinkParams", "XYStageParams",
    "two_link_energy", "two_link_fb", "two_link_manipulator", "two_link_mass_matrix",
    "xy_stage", "xy_stage_fb",
]


def _arg(a: np.ndarray) -> np.ndarray:
    """An input array of a kernel as the C-contiguous float64 array the C takes (the
    same array when it is one already)."""
    return np.ascontiguousarray(a, dtype=np.float64)


# --- example a: two-link planar manipulator --------------------------------------------
#: The two-link arm's parameter array (:meth:`TwoLinkParams.as_array`), the layout the
#: kernels read (``PZD_TWO_LINK_PARAMS_*`` in C).
TWO_LINK_PARAMS = Layout("two_link_params", ["m1", "m2", "l1", "l2", "g", "fv1", "fv2"])
TL_M1 = TWO_LINK_PARAMS.index("m1")  #: point mass at the end of link 1 [kg]
TL_M2 = TWO_LINK_PARAMS.index("m2")  #: point mass at the end of link 2 [kg]
TL_L1 = TWO_LINK_PARAMS.index("l1")  #: length of link 1 [m]
TL_L2 = TWO_LINK_PARAMS.index("l2")  #: length of link 2 [m]
TL_G = TWO_LINK_PARAMS.index("g")  #: gravitational acceleration [m/s²] (acts along -y)
TL_FV1 = TWO_LINK_PARAMS.index("fv1")  #: viscous friction of joint 1 [N m s/rad]
TL_FV2 = TWO_LINK_PARAMS.index("fv2")  #: viscous friction of joint 2 [N m s/rad]
TL_N_PARAMS = TWO_LINK_PARAMS.size  #: length of the two-link parameter array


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


def two_link_mass_matrix(q: np.ndarray, p: np.ndarray, out: np.ndarray) -> None:
    """Fill ``out`` (2, 2) with the mass matrix ``M(q)`` of :class:`TwoLinkParams`.

    Parameters
    ----------
    q : numpy.ndarray, shape (2,)
        Joint angles [rad].
    p : numpy.ndarray, shape (TL_N_PARAMS,)
        :meth:`TwoLinkParams.as_array`.
    out : numpy.ndarray, shape (2, 2)
        Output (C-contiguous float64, written in place).
    """
    _c_affine.two_link_mass_matrix(_arg(q), _arg(p), out)


def two_link_energy(q: np.ndarray, qd: np.ndarray, p: np.ndarray) -> float:
    """Total mechanical energy ``q'^T M q'/2 + V(q)`` [J] of the two-link arm.

    Parameters
    ----------
    q, qd : numpy.ndarray, shape (2,)
        Joint angles [rad] and rates [rad/s].
    p : numpy.ndarray, shape (TL_N_PARAMS,)
        :meth:`TwoLinkParams.as_array`.
    """
    return _c_affine.two_link_energy(_arg(q), _arg(qd), _arg(p))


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
    _c_affine.two_link_fb(_arg(q), _arg(qd), _arg(p), f_out, b_out)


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
#: The XY stage's parameter array (:meth:`XYStageParams.as_array`), the layout the
#: kernels read (``PZD_XY_STAGE_PARAMS_*`` in C).
XY_STAGE_PARAMS = Layout("xy_stage_params", ["mx", "my", "cx", "cy", "kx", "ky", "kappa"])
XY_MX = XY_STAGE_PARAMS.index("mx")  #: moving mass of the x axis [kg]
XY_MY = XY_STAGE_PARAMS.index("my")  #: moving mass of the y axis [kg]
XY_CX = XY_STAGE_PARAMS.index("cx")  #: damping of the x axis [N s/m]
XY_CY = XY_STAGE_PARAMS.index("cy")  #: damping of the y axis [N s/m]
XY_KX = XY_STAGE_PARAMS.index("kx")  #: stiffness of the x axis [N/m]
XY_KY = XY_STAGE_PARAMS.index("ky")  #: stiffness of the y axis [N/m]
XY_KAPPA = XY_STAGE_PARAMS.index("kappa")  #: input cross-coupling kappa [-]
XY_N_PARAMS = XY_STAGE_PARAMS.size  #: length of the XY-stage parameter array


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
    _c_affine.xy_stage_fb(_arg(X), _arg(Xd), _arg(p), f_out, b_out)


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


#: (kernel, kind code, length of its parameter array) of the built-in kernels
BUILTIN_KERNELS = (
    (two_link_fb, AFFINE_KIND_TWO_LINK, TL_N_PARAMS),
    (xy_stage_fb, AFFINE_KIND_XY_STAGE, XY_N_PARAMS),
)
