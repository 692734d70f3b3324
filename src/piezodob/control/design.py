r"""What the PID and ADRC baselines share: the linearised actuator and its nominal
parameters, the argument checks, and the discrete designs (the ZOH transfer function of
the actuator, Ackermann's current-estimator gain).

Both baselines act on the *linearised* actuator.  With the command position ``x_cmd``
[m] turned into a voltage by the exact inverse of the identified model,
``v = H^{-1}(x_cmd)``, the actuator ``m x'' + c x' + k x = k X_s - f_ext`` becomes

.. math:: m\ddot x + c\dot x + k x = k\,x_\mathrm{app} - d,
          \qquad G(s) = \frac{X(s)}{X_\mathrm{app}(s)} = \frac{k}{m s^2 + c s + k},

where ``x_app = H(v_applied)`` is the position the applied (clamped) voltage stands for
(equal to ``x_cmd`` unless the amplifier saturates) and ``d = k x_app - k X_s + f_ext``
is the paper's lumped disturbance (hysteresis-model residual, creep, external force;
:meth:`piezodob.sim.result.SimulationResult.lumped_disturbance`).  Table 1
(``m = 2, c = 3000, k = 70 000``) gives an over-damped plant, poles at -23.8 and
-1476 rad/s (damping ratio 4.0).

Common to both (the hysteresis compensator, as in :mod:`piezodob.control.piezo_smc`):
the controller keeps the *forward* model's play states; each tick it maps them to the
inverse model's (Kuhnen's state map), evaluates ``v_raw = H^{-1}(x_cmd)``, clamps it to
the amplifier range ``[v_min, v_max]`` and advances the forward model with the clamped
voltage, which gives ``x_app = H(v)``.  So the hysteresis memory only ever sees voltages
the amplifier can produce, and the integrator / observer can be told what was really
applied.  ``u_out[0]`` is the clamped voltage.

Derivations and tuning rules: ``docs/theory.md`` (section "Baselines").
"""

from __future__ import annotations

import numpy as np

from piezodob._validation import check_finite, check_int, check_positive
from piezodob.discrete import zoh
from piezodob.errors import ParameterError, PiezodobTypeError

__all__ = ["DEFAULT_BANDWIDTH", "current_estimator_gain", "zoh_transfer"]

#: Table 1 of the paper: nominal mass [kg], damping [N s/m], stiffness [N/m]
_M, _C, _K = 2.0, 3000.0, 70000.0
#: The sliding-mode design's surface pole lambda [rad/s]: the common bandwidth
DEFAULT_BANDWIDTH = 150.0

def _check_limits(v_min: object, v_max: object) -> tuple[float, float]:
    lo = check_finite("v_min", v_min)
    hi = check_finite("v_max", v_max)
    if lo >= hi:
        raise ParameterError(f"v_min must be < v_max, got v_min = {lo!r}, v_max = {hi!r}")
    return lo, hi


def _check_bool(name: str, value: object) -> bool:
    if not isinstance(value, bool | np.bool_):
        raise PiezodobTypeError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def _check_delay(delay: object) -> int:
    """Samples of computation delay: 0 or 1."""
    return check_int("delay", delay, 0, 1)


def _check_ts(Ts: object) -> float:
    return check_positive("Ts", Ts)


def zoh_transfer(m: float, c: float, k: float, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """``G(z)`` of ``k / (m s^2 + c s + k)`` behind a zero-order hold: ``(num, den)``,
    coefficients in *increasing* powers of ``z``."""
    A = np.array([[0.0, 1.0], [-k / m, -c / m]])
    Ad, Bd = zoh(A, np.array([0.0, k / m]), Ts)
    # SISO transfer function of (Ad, Bd, C = [1, 0]): den = det(zI - Ad) and
    # num = det(zI - Ad + Bd C) - det(zI - Ad) (the identity scipy.signal.ss2tf uses)
    C = np.array([1.0, 0.0])
    den = np.poly(Ad)
    num = np.trim_zeros(np.poly(Ad - np.outer(Bd, C)) - den, "f")
    return num[::-1].astype(np.float64), np.asarray(den, dtype=np.float64)[::-1]


def current_estimator_gain(Phi: np.ndarray, H: np.ndarray, q: float,
                            scale: np.ndarray) -> np.ndarray:
    """Ackermann's current-estimator gain: every eigenvalue of ``(I - L H) Phi`` at ``q``,
    ``L = alpha(Phi) [H Phi; ...; H Phi^n]^{-1} e_n``, ``alpha(z) = (z - q)^n``, evaluated
    in states scaled by ``diag(scale)`` for conditioning."""
    n = Phi.shape[0]
    S = np.diag(scale)
    Si = np.diag(1.0 / scale)
    Ps = S @ Phi @ Si
    Hs = H @ Si
    obsv = np.vstack([Hs @ np.linalg.matrix_power(Ps, j) for j in range(1, n + 1)])
    alpha = np.linalg.matrix_power(Ps - q * np.eye(n), n)
    e_n = np.zeros(n)
    e_n[-1] = 1.0
    return Si @ (alpha @ np.linalg.solve(obsv, e_n))
