"""Velocity estimation from sampled, quantized position (for the piezo controllers).

The estimators are C, written once: ``src/piezodob/_c/include/pzd_velocity.h``
(``pzd_velocity_step`` advances one with a sample, ``pzd_velocity_hold`` over a tick
without one), inlined into the sliding-mode controllers.  The classes here hold the
settings and pack, for the estimator's kind, a fixed-size parameter vector (8 slots;
their ``arrays``) and declare its state vector (4 slots, :data:`VEL_STATE`):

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

import numpy as np

from piezodob._validation import check_positive
from piezodob.control.design import current_estimator_gain
from piezodob.discrete import zoh
from piezodob.layout import Layout

__all__ = [
    "FilteredDifference",
    "LevantDifferentiator",
    "ModelObserver",
    "OracleVelocity",
    "VelocityEstimator",
]

VEL_FILTERED, VEL_LEVANT, VEL_MODEL, VEL_ORACLE = 0, 1, 2, 3

#: The estimators' parameter blocks (one block of :data:`N_VEL_PARAMS` slots, read
#: by kind): the filtered difference's pole ``a`` and ``Ts``; Levant's bound ``L``,
#: gains ``lambda1``, ``lambda0`` and ``Ts``; the model observer's ``Ad`` (2x2,
#: row-major), ``Bd`` (2) and gain ``K`` (2).
FILTERED_PARAMS = Layout("filtered_difference", ["a", "Ts"])
LEVANT_PARAMS = Layout("levant", ["L", "lambda1", "lambda0", "Ts"])
MODEL_PARAMS = Layout("model_observer", [("Ad", 4), ("Bd", 2), ("K", 2)])
N_VEL_PARAMS = max(FILTERED_PARAMS.size, LEVANT_PARAMS.size, MODEL_PARAMS.size)
#: Estimator state: position-like and velocity-like states, a spare slot, and the
#: initialisation flag.
VEL_STATE = Layout("velocity_state", ["x", "v", "spare", "started"])
N_VEL_STATE = VEL_STATE.size


@dataclass(frozen=True)
class FilteredDifference:
    """Backward difference through a first-order low-pass of cut-off ``cutoff_hz`` [Hz].

    Parameters
    ----------
    cutoff_hz : float, default 150
        The low-pass cut-off [Hz], > 0.
    """

    cutoff_hz: float = 150.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "cutoff_hz", check_positive("cutoff_hz", self.cutoff_hz))

    def arrays(self, m: float, c: float, k: float, Ts: float) -> tuple[int, np.ndarray]:
        """Kind code and parameter vector for ``pzd_velocity_step``."""
        q = np.zeros(N_VEL_PARAMS)
        q[: FILTERED_PARAMS.size] = FILTERED_PARAMS.pack(
            a=math.exp(-2.0 * math.pi * self.cutoff_hz * Ts), Ts=Ts)
        return VEL_FILTERED, q


@dataclass(frozen=True)
class LevantDifferentiator:
    """Levant's robust exact differentiator for ``|x''| <= accel_bound`` [m/s^2].

    Parameters
    ----------
    accel_bound : float, default 1
        The Lipschitz constant ``L`` of the velocity: ``|x''| <= accel_bound`` [m/s^2].
    lambda1, lambda0 : float, default 1.5 and 1.1
        The differentiator's gains (Levant's first-order values).
    """

    accel_bound: float = 1.0
    lambda1: float = 1.5
    lambda0: float = 1.1

    def __post_init__(self) -> None:
        for name in ("accel_bound", "lambda1", "lambda0"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name)))

    def arrays(self, m: float, c: float, k: float, Ts: float) -> tuple[int, np.ndarray]:
        """Kind code and parameter vector for ``pzd_velocity_step``."""
        q = np.zeros(N_VEL_PARAMS)
        q[: LEVANT_PARAMS.size] = LEVANT_PARAMS.pack(
            L=self.accel_bound, lambda1=self.lambda1, lambda0=self.lambda0, Ts=Ts)
        return VEL_LEVANT, q


@dataclass(frozen=True)
class ModelObserver:
    """Luenberger observer on the nominal linear model, poles at ``-bandwidth`` [rad/s].

    Parameters
    ----------
    bandwidth : float, default 600
        The observer's (double) pole [rad/s], > 0.
    """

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
        Ad, Bd = zoh(A, B, Ts)
        K = current_estimator_gain(Ad, np.array([1.0, 0.0]), math.exp(-self.bandwidth * Ts),
                                   np.array([1.0, Ts]))
        q = np.zeros(N_VEL_PARAMS)
        q[: MODEL_PARAMS.size] = MODEL_PARAMS.pack(Ad=Ad, Bd=Bd, K=K)
        return VEL_MODEL, q


@dataclass(frozen=True)
class OracleVelocity:
    """The true velocity (verification and error budgets only: a real controller
    cannot have it).  A controller using it declares ``uses_oracle``."""

    def arrays(self, m: float, c: float, k: float, Ts: float) -> tuple[int, np.ndarray]:
        """Kind code (the controller reads the oracle itself)."""
        return VEL_ORACLE, np.zeros(N_VEL_PARAMS)


VelocityEstimator = FilteredDifference | LevantDifferentiator | ModelObserver | OracleVelocity
