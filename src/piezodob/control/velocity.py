"""Velocity estimation from sampled, quantized position (for the piezo controllers).

Three estimators share one compiled entry point, :func:`velocity_step`, and a
fixed-size parameter vector (8 slots) and state vector (4 slots):

``FilteredDifference(cutoff_hz)``  (kind 0)
    ``v_k = a v_{k-1} + (1 - a) (y_k - y_{k-1}) / Ts``, ``a = exp(-2 pi f_c Ts)``:
    a backward difference through a first-order low-pass.  Lag about
    ``Ts/2 + 1/(2 pi f_c)``; noise gain ``~ sqrt(2) sigma / Ts * sqrt((1-a)/(1+a))``.
``LevantDifferentiator(accel_bound)``  (kind 1)
    Levant's first-order robust exact differentiator, explicit Euler:
    ``z0 += Ts (-l1 sqrt(L) |z0 - y|^(1/2) sgn(z0 - y) + z1)``,
    ``z1 += Ts (-l0 L sgn(z0 - y))``, ``v = z1``; exact for ``|x''| <= L`` without
    noise; with noise of size ``eps`` its accuracy is ``O(sqrt(L eps))``.
``OracleVelocity()``  (kind 3)
    The true velocity, for verification and error budgets only.
``ModelObserver(bandwidth)``  (kind 2)
    A current-estimator Luenberger observer on the known linear model
    ``m x'' + c x' + k x = u - d_hat`` discretized exactly for the held input
    (as the plant really is), predicting with the force the controller applied
    and its own disturbance estimate; both observer poles at
    ``exp(-bandwidth Ts)`` (Ackermann).  No differentiation of noise; its bias is
    the part of the disturbance that ``d_hat`` has not yet captured.

All three are initialised from the first sample (``v_0 = 0``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from scipy.linalg import expm

from piezodob._validation import check_positive

__all__ = [
    "FilteredDifference",
    "LevantDifferentiator",
    "ModelObserver",
    "OracleVelocity",
    "VelocityEstimator",
    "velocity_hold",
    "velocity_step",
]

VEL_FILTERED, VEL_LEVANT, VEL_MODEL, VEL_ORACLE = 0, 1, 2, 3
N_VEL_PARAMS = 8
N_VEL_STATE = 4


@dataclass(frozen=True)
class FilteredDifference:
    """Backward difference through a first-order low-pass of cut-off ``cutoff_hz`` [Hz]."""

    cutoff_hz: float = 150.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "cutoff_hz", check_positive("cutoff_hz", self.cutoff_hz))

    def arrays(self, m: float, c: float, k: float, Ts: float) -> tuple[int, np.ndarray]:
        """Kind code and parameter vector for :func:`velocity_step`."""
        q = np.zeros(N_VEL_PARAMS)
        q[0] = math.exp(-2.0 * math.pi * self.cutoff_hz * Ts)
        q[1] = Ts
        return VEL_FILTERED, q


@dataclass(frozen=True)
class LevantDifferentiator:
    """Levant's robust exact differentiator for ``|x''| <= accel_bound`` [m/s^2]."""

    accel_bound: float = 1.0
    lambda1: float = 1.5
    lambda0: float = 1.1

    def __post_init__(self) -> None:
        for name in ("accel_bound", "lambda1", "lambda0"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name)))

    def arrays(self, m: float, c: float, k: float, Ts: float) -> tuple[int, np.ndarray]:
        """Kind code and parameter vector for :func:`velocity_step`."""
        q = np.zeros(N_VEL_PARAMS)
        q[:4] = (self.accel_bound, self.lambda1, self.lambda0, Ts)
        return VEL_LEVANT, q


@dataclass(frozen=True)
class ModelObserver:
    """Luenberger observer on the nominal linear model, poles at ``-bandwidth`` [rad/s]."""

    bandwidth: float = 600.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "bandwidth", check_positive("bandwidth", self.bandwidth))

    def arrays(self, m: float, c: float, k: float, Ts: float) -> tuple[int, np.ndarray]:
        """Kind code and parameters ``[Ad (4), Bd (2), K (2)]``.

        ``Ad, Bd`` is the exact ZOH discretization of ``x'' = (u - c x' - k x)/m``;
        ``K`` places both eigenvalues of ``(I - K C) Ad`` at ``exp(-bandwidth Ts)``.
        """
        A = np.array([[0.0, 1.0], [-k / m, -c / m]])
        B = np.array([0.0, 1.0 / m])
        big = np.zeros((3, 3))
        big[:2, :2] = A
        big[:2, 2] = B
        e = expm(big * Ts)
        Ad, Bd = e[:2, :2], e[:2, 2]
        zp = math.exp(-self.bandwidth * Ts)
        # Ackermann for the pair (Ad, C Ad): char. poly (z - zp)^2
        C = np.array([1.0, 0.0])
        obs = np.vstack([C @ Ad, C @ Ad @ Ad])
        p_Ad = Ad @ Ad - 2.0 * zp * Ad + zp**2 * np.eye(2)
        K = p_Ad @ np.linalg.solve(obs, np.array([0.0, 1.0]))
        q = np.concatenate([Ad.ravel(), Bd, K])
        return VEL_MODEL, q


@dataclass(frozen=True)
class OracleVelocity:
    """The true velocity (verification and error budgets only: a real controller
    cannot have it).  A controller using it declares ``uses_oracle``."""

    def arrays(self, m: float, c: float, k: float, Ts: float) -> tuple[int, np.ndarray]:
        """Kind code (the controller reads the oracle itself)."""
        return VEL_ORACLE, np.zeros(N_VEL_PARAMS)


VelocityEstimator = FilteredDifference | LevantDifferentiator | ModelObserver | OracleVelocity


@numba.njit(cache=True, error_model="numpy")
def velocity_step(kind: int, q: np.ndarray, s: np.ndarray, y: float, u_prev: float) -> float:
    """Advance the estimator with sample ``y`` and return the velocity estimate.

    ``u_prev`` is the net force of the previous period (applied force minus the
    disturbance estimate), used by the model observer only.  ``s[3]`` is the
    initialisation flag (0 before the first sample).
    """
    if s[3] == 0.0:
        s[0] = y
        s[1] = 0.0
        s[2] = 0.0
        s[3] = 1.0
        return 0.0
    if kind == VEL_FILTERED:
        a = q[0]
        v = a * s[1] + (1.0 - a) * (y - s[0]) / q[1]
        s[0] = y
        s[1] = v
        return v
    if kind == VEL_LEVANT:
        L = q[0]
        Ts = q[3]
        d = s[0] - y
        sg = 1.0 if d > 0.0 else (-1.0 if d < 0.0 else 0.0)
        z0 = s[0] + Ts * (-q[1] * math.sqrt(L * abs(d)) * sg + s[1])
        z1 = s[1] + Ts * (-q[2] * L * sg)
        s[0] = z0
        s[1] = z1
        return z1
    # model observer: predict with the held net force, correct with the sample
    xp = q[0] * s[0] + q[1] * s[1] + q[4] * u_prev
    vp = q[2] * s[0] + q[3] * s[1] + q[5] * u_prev
    innov = y - xp
    s[0] = xp + q[6] * innov
    s[1] = vp + q[7] * innov
    return s[1]


@numba.njit(cache=True, error_model="numpy")
def velocity_hold(kind: int, q: np.ndarray, s: np.ndarray, y_pred: float,
                  u_prev: float) -> float:
    """Advance the estimator over a tick without a valid sample; return the held estimate.

    The difference-based estimators take ``y_pred`` as their last position (so the next
    valid sample is differenced against the prediction); the model observer predicts
    without a correction.
    """
    if kind == VEL_MODEL and s[3] != 0.0:
        xp = q[0] * s[0] + q[1] * s[1] + q[4] * u_prev
        vp = q[2] * s[0] + q[3] * s[1] + q[5] * u_prev
        s[0] = xp
        s[1] = vp
    elif s[3] != 0.0:
        s[0] = y_pred
    return s[1]
