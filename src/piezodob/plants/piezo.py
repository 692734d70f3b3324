"""The piezo actuator of the paper's eq. 24/26, as the simulated bench sees it.

Model (SI units)::

    m x1'' + c x1' + k x1 = k X_s(t) - f_ext(t, x1, x1') - f_2
    X_s    = creep[ x_h ],          x_h = BoucWen(v)          (static position, m)
    f_2    = k2 (x1 - x2) + c2 (x1' - x2')     (optional second mode)
    m2 x2'' = f_2

``x1`` is the measured position (or, with a second mode sensed at the payload,
``x2``: :class:`SecondMode`).  ``k X_s`` is the hysteretic actuation force of
eq. 26 (``H_F = k H_x``): the Bouc–Wen hysteresis ``x_h`` of the held voltage
followed by linear creep.  ``f_ext`` is the external force of
:mod:`piezodob.plants.forces` (positive pushes towards negative ``x``).  The
optional second mode is a payload mass on a stiff, lightly damped spring: an
unmodelled resonance that a controller designed for the second-order model
does not know about.

Continuous state layout (``PiezoActuator.n_state = 4 + n_creep``)::

    s = [x1, x1', x2, x2', z_0, ..., z_{n_creep-1}]

(``x2, x2'`` stay 0 without a second mode; ``z_k`` are the creep lags, driven
by ``x_h``: ``z_k' = (x_h - z_k) / tau_k``).  The Bouc–Wen state ``h`` is a
discrete state: the voltage is piecewise constant, so ``h`` changes only when
the voltage jumps, and is advanced exactly then
(:func:`~piezodob.hysteresis.boucwen.bw_advance`).

Only the mechanical part ``s[0:4]`` is integrated numerically (RK4,
:func:`piezo_rhs`).  The creep lags are linear, driven by ``x_h`` (constant over
a period) and independent of the mechanics, so they are solved exactly:
``z_k(t_k + tau) = x_h + (z_k(t_k) - x_h) exp(-tau / tau_k)``.  The loop
precomputes these decay factors on the half-sub-step grid
(:func:`creep_decay_table`), evaluates the static position ``X_s`` at every RK4
stage time (:func:`static_positions`) and advances ``z`` to the period's end
(:func:`creep_advance`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from piezodob._c import _piezo as _cpiezo
from piezodob._c import _truth as _ctruth
from piezodob._validation import check_int, check_positive
from piezodob.errors import DataError, ParameterError, PiezodobTypeError
from piezodob.hysteresis.base import PlayHysteresis
from piezodob.hysteresis.boucwen import BoucWenParams
from piezodob.hysteresis.creep import CREEP_HEADER, CreepParams
from piezodob.hysteresis.play import pack_chain
from piezodob.layout import Layout

__all__ = [
    "CREEP_MODE",
    "PIEZO_PARAMS",
    "PIEZO_STATE",
    "PS_CREEP",
    "PS_V1",
    "PS_V2",
    "PS_X1",
    "PS_X2",
    "PZ_C",
    "PZ_C2",
    "PZ_CREEP",
    "PZ_HAS2",
    "PZ_K",
    "PZ_K2",
    "PZ_M",
    "PZ_M2",
    "PZ_NCREEP",
    "PiezoActuator",
    "SecondMode",
    "creep_advance",
    "creep_decay_table",
    "mode2_force",
    "piezo_mech",
    "piezo_rhs",
    "rk4_period",
    "static_position_at",
    "static_positions",
    "truth_advance",
]

#: Head of the plant array (:meth:`PiezoActuator.params_array`); the creep modes
#: follow it, ``[1/tau_k, c_k, w_k]`` per mode (:data:`CREEP_MODE`).  ``has2``: 0 no
#: second mode, 1 a second mode with the actuator sensed, 2 with the payload sensed.
PIEZO_PARAMS = Layout("piezo_params", ["m", "c", "k", "has2", "m2", "c2", "k2", "n_creep"])
#: One creep mode in the plant array (the same quantities as
#: :class:`~piezodob.hysteresis.creep.CreepParams`, rearranged per mode for the kernels).
CREEP_MODE = Layout("creep_mode", ["inv_tau", "c", "w"])
(PZ_M, PZ_C, PZ_K, PZ_HAS2, PZ_M2, PZ_C2, PZ_K2, PZ_NCREEP) = PIEZO_PARAMS.indices(
    "m", "c", "k", "has2", "m2", "c2", "k2", "n_creep"
)
#: first slot of the creep modes in the plant array
PZ_CREEP = PIEZO_PARAMS.size
#: The continuous state's mechanical part (the creep lags ``z_k`` follow it).
PIEZO_STATE = Layout("piezo_state", ["x1", "v1", "x2", "v2"])
(PS_X1, PS_V1, PS_X2, PS_V2) = PIEZO_STATE.indices(
    "x1", "v1", "x2", "v2"
)
#: first creep lag in the continuous state
PS_CREEP = PIEZO_STATE.size
#: size of a plant's derived cache (matrices, benches, rest states) beyond which no
#: more rest states are kept in it (one per initial voltage a run starts from)
_MAX_DERIVED = 256
_CM = CREEP_MODE.size
(_CM_INV_TAU, _CM_C, _CM_W) = CREEP_MODE.indices(
    "inv_tau", "c", "w"
)


@dataclass(frozen=True)
class SecondMode:
    """A payload on a spring: the unmodelled, lightly damped mode.

    Parameters
    ----------
    mass : float
        Payload mass [kg], > 0.
    frequency_hz : float
        Natural frequency of the payload on its spring (first mass held) [Hz], > 0.
    damping_ratio : float
        Damping ratio of that spring, > 0.
    sensed : {"actuator", "payload"}, default "actuator"
        The point the sensor measures: the actuator mass ``x1`` (the mode is then a
        resonance/anti-resonance pair, weak for a light payload), or the payload ``x2``
        (a flexure stage whose platform carries the sensor target: the mode limits the
        loop).  The sample, the recorded ``x`` and the metrics' error follow it (C
        ``pzd_piezo_tick.h``); in the plant array it is ``has2 = 2``.

    Notes
    -----
    With the actuator's ``m x1'' + c x1' + k x1 = k X_s - f_2`` and
    ``f_2 = k2 (x1 - x2) + c2 (x1' - x2')``, ``m2 x2'' = f_2``, the transfer functions
    from the static position ``X_s`` are, with ``P2(s) = m2 s^2 + c2 s + k2`` and
    ``D(s) = (m s^2 + c s + k) P2(s) + m2 s^2 (c2 s + k2)``::

        x1 / X_s = k P2(s) / D(s)
        x2 / X_s = k (c2 s + k2) / D(s)

    (``docs/theory.md``, "the resonant stage").
    """

    mass: float = 0.1
    frequency_hz: float = 300.0
    damping_ratio: float = 0.02
    sensed: str = "actuator"

    def __post_init__(self) -> None:
        for name in ("mass", "frequency_hz", "damping_ratio"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name)))
        if self.sensed not in ("actuator", "payload"):
            raise ParameterError(f"second mode sensed must be 'actuator' or 'payload', got "
                                 f"{self.sensed!r}")
        for name in ("stiffness", "damping"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ParameterError(
                    f"second mode {name} = {value!r} (from mass, frequency_hz, "
                    "damping_ratio) must be finite and > 0"
                )

    @property
    def stiffness(self) -> float:
        """Spring stiffness ``k2 = m2 (2 pi f)^2`` [N/m]."""
        try:
            return self.mass * (2.0 * math.pi * self.frequency_hz) ** 2
        except OverflowError:
            return math.inf

    @property
    def damping(self) -> float:
        """Damping ``c2 = 2 zeta sqrt(k2 m2)`` [N s/m]."""
        return 2.0 * self.damping_ratio * math.sqrt(self.stiffness * self.mass)


@dataclass(frozen=True)
class PiezoActuator:
    """Piezo actuator ``m x'' + c x' + k x = k H_x(v) - f_ext`` with a realistic truth.

    Parameters
    ----------
    m, c, k : float
        Mass [kg], damping [N s/m] and stiffness [N/m]; defaults from the
        paper's Table 1 (m = 2, c = 3000, k = 70 000), > 0.
    hysteresis : BoucWenParams
        The true hysteresis ``x_h(v)`` (a P-615-class stage by default, about
        420 µm over -20…120 V); its ``v_min``/``v_max`` are the amplifier limits.
    creep : CreepParams or None
        Creep after the hysteresis; ``None`` for none.
    second_mode : SecondMode or None
        Optional unmodelled payload mode (default none).
    pi_truth : PlayHysteresis or None
        If given, the true hysteresis ``x_h(v)`` is this PI model instead of the
        Bouc–Wen one (whose ``v_min``/``v_max`` still set the amplifier range): with
        the identified model here, its inverse is exact, which isolates the
        hysteresis-model residual in an error budget.
    """

    m: float = 2.0
    c: float = 3000.0
    k: float = 70000.0
    hysteresis: BoucWenParams = field(default_factory=BoucWenParams)
    creep: CreepParams | None = field(default_factory=CreepParams)
    second_mode: SecondMode | None = None
    pi_truth: PlayHysteresis | None = None

    def __post_init__(self) -> None:
        for name in ("m", "c", "k"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name)))
        if not isinstance(self.hysteresis, BoucWenParams):
            raise PiezodobTypeError(
                f"hysteresis must be a BoucWenParams, got {type(self.hysteresis).__name__}"
            )
        if self.creep is not None and not isinstance(self.creep, CreepParams):
            raise PiezodobTypeError(
                f"creep must be a CreepParams or None, got {type(self.creep).__name__}"
            )
        if self.pi_truth is not None and not isinstance(self.pi_truth, PlayHysteresis):
            raise PiezodobTypeError(
                f"pi_truth must be a PI hysteresis model or None, got "
                f"{type(self.pi_truth).__name__}"
            )
        if self.second_mode is not None and not isinstance(self.second_mode, SecondMode):
            raise PiezodobTypeError(
                f"second_mode must be a SecondMode or None, got "
                f"{type(self.second_mode).__name__}"
            )
        # derived arrays, computed once per instance (the instance is immutable)
        object.__setattr__(self, "_derived", {})

    # ---- limits and sizes -------------------------------------------------------------
    @property
    def v_min(self) -> float:
        """Lower amplifier limit [V]."""
        return self.hysteresis.v_min

    @property
    def v_max(self) -> float:
        """Upper amplifier limit [V]."""
        return self.hysteresis.v_max

    @property
    def n_creep(self) -> int:
        """Number of creep lags."""
        return 0 if self.creep is None else self.creep.n_modes

    @property
    def n_state(self) -> int:
        """Length of the continuous state vector (see module docstring)."""
        return 4 + self.n_creep

    # ---- arrays for the C kernels --------------------------------------------------------
    def params_array(self) -> np.ndarray:
        """:data:`PIEZO_PARAMS` (indices ``PZ_*``), then :data:`CREEP_MODE`
        ``[1/tau_k, c_k, w_k]`` for each creep mode ``k`` (a new array)."""
        return self._cached("pp", self._params_array).copy()

    def _params_array(self) -> np.ndarray:
        p = np.zeros(PZ_CREEP + _CM * self.n_creep)
        p[PZ_M], p[PZ_C], p[PZ_K] = self.m, self.c, self.k
        if self.second_mode is not None:
            p[PZ_HAS2] = 2.0 if self.second_mode.sensed == "payload" else 1.0
            p[PZ_M2] = self.second_mode.mass
            p[PZ_C2] = self.second_mode.damping
            p[PZ_K2] = self.second_mode.stiffness
        p[PZ_NCREEP] = self.n_creep
        if self.creep is not None:
            cp = self.creep.as_array()
            n = self.n_creep
            modes = p[PZ_CREEP:].reshape(n, _CM)
            modes[:, _CM_INV_TAU] = 1.0 / cp[CREEP_HEADER : CREEP_HEADER + n]
            modes[:, _CM_C] = cp[CREEP_HEADER + n : CREEP_HEADER + 2 * n]
            modes[:, _CM_W] = cp[CREEP_HEADER + 2 * n : CREEP_HEADER + 3 * n]
        return p

    def period_matrices(self, Ts: float) -> tuple[np.ndarray, np.ndarray]:
        """Exact one-period transition ``(M, e)`` of the mechanics and creep at ``Ts``
        (:func:`piezodob.plants.piezo_exact.period_matrices`), computed once per ``Ts``."""
        from piezodob.plants.piezo_exact import period_matrices

        key = ("exact", float(Ts))
        cache = self._derived  # type: ignore[attr-defined]
        if key not in cache:
            cache[key] = period_matrices(self.params_array(), Ts)
        return cache[key]

    def creep_decay_table(self, Ts: float, n_sub: int) -> np.ndarray:
        """Creep decay factors at the RK4 stage offsets (:func:`creep_decay_table`, the C
        ``pzd_creep_decay_table``)."""
        n = check_int("n_sub", n_sub, 1, 10**6)
        out = np.empty((self.n_creep, 2 * n + 1))
        _cpiezo.creep_decay_table(self._cached("pp", self._params_array), Ts / n, n, out)
        return out

    def bw_array(self) -> np.ndarray:
        """Parameter array of the Bouc–Wen truth (a new array)."""
        return self._cached("bw", self.hysteresis.as_array).copy()

    def truth_packed(self) -> np.ndarray:
        """Packed chain of ``pi_truth`` (empty: the Bouc–Wen truth is used; a new array)."""
        if self.pi_truth is None:
            return np.zeros(0)
        pi = self.pi_truth
        return self._cached("tq", lambda: pack_chain(pi.chain_arrays())).copy()

    def _cached(self, key: str, make: Callable[[], np.ndarray]) -> np.ndarray:
        cache = self._derived  # type: ignore[attr-defined]
        if key not in cache:
            a = make()
            a.setflags(write=False)
            cache[key] = a
        return cache[key]

    def truth_state(self, v0: float = 0.0, h0: float = 0.0) -> np.ndarray:
        """Hysteresis memory of the truth at rest at ``v0``: ``[h, PI play states...]``
        (``h`` is the Bouc–Wen state, the plays are those of ``pi_truth`` if any)."""
        if self.pi_truth is None:
            return np.array([float(h0)])
        _, z = self.pi_truth.apply(np.array([float(v0)]), return_state=True)
        return np.concatenate([[float(h0)], z])

    def _x_h_rest(self, v0: float, h0: float) -> float:
        if self.pi_truth is None:
            return float(_ctruth.bw_position(float(v0), float(h0),
                                             self._cached("bw", self.hysteresis.as_array)))
        return float(self.pi_truth.apply(np.array([float(v0)]))[0])

    # ---- initial conditions -------------------------------------------------------------
    def rest_state(self, v0: float = 0.0, h0: float = 0.0) -> tuple[np.ndarray, float]:
        """Continuous state and Bouc–Wen state of the actuator at rest at voltage ``v0``.

        Rest means: the creep has settled and both masses sit at the static
        position (no external force).
        """
        if not (self.v_min <= v0 <= self.v_max):
            raise ParameterError(
                f"v0 must be within the amplifier range [{self.v_min}, {self.v_max}] V, "
                f"got {v0!r}"
            )
        key = ("rest", float(v0), float(h0))
        cache = self._derived  # type: ignore[attr-defined]
        rest = cache.get(key)
        if rest is None:  # the plant is immutable: each rest state is computed once
            x_h = self._x_h_rest(v0, h0)
            rest = np.zeros(self.n_state)
            rest[PS_CREEP:] = x_h
            rest[PS_X1] = rest[PS_X2] = self.static_position(x_h, rest)
            rest.setflags(write=False)
            if len(cache) < _MAX_DERIVED:
                cache[key] = rest
        return rest.copy(), float(h0)

    def static_position(self, x_h: float, s: np.ndarray) -> float:
        """Static position ``X_s`` (hysteresis then creep) for state ``s``."""
        sa = np.ascontiguousarray(s, dtype=np.float64)
        if sa.ndim != 1 or sa.size != PS_CREEP + self.n_creep:
            raise DataError(f"s must be the plant state of {PS_CREEP + self.n_creep} values "
                            f"(4 mechanical, {self.n_creep} creep), got shape {sa.shape}")
        return _cpiezo.static_position_at(float(x_h), sa, self._cached("pp", self._params_array))

    def advance_hysteresis(self, h: float, v_prev: float, v_new: float) -> float:
        """Bouc–Wen state after the voltage jumps from ``v_prev`` to ``v_new``."""
        return float(_ctruth.bw_advance(float(h), float(v_prev), float(v_new),
                                       self._cached("bw", self.hysteresis.as_array)))


# ---- the plant's kernels, for Python ---------------------------------------------------
# Each is the C kernel of ``pzd_piezo.h`` (the one the simulation loop runs, module
# piezodob._c._piezo), called through its binding: the binding checks the arrays (float64,
# C-contiguous, sizes against the plant array's layout) and raises TypeError/ValueError.


def truth_advance(hv: np.ndarray, v_prev: float, v_new: float, bwp: np.ndarray,
                  tq: np.ndarray) -> float:
    """Advance the true hysteresis along the jump ``v_prev -> v_new`` (in place on
    ``hv``, see :meth:`PiezoActuator.truth_state`) and return ``x_h(v_new)``.

    Runs the C ``pzd_truth_advance``: the packed PI chain ``tq`` if it is not empty,
    else the Bouc–Wen truth of ``bwp`` (``hv[0]`` its state).
    """
    return _cpiezo.truth_advance(hv, v_prev, v_new, bwp, tq)


def static_position_at(x_h: float, s: np.ndarray, pp: np.ndarray) -> float:
    """``X_s = x_h + sum_k c_k (z_k - w_k x_h)`` (creep of :mod:`..creep`); the C
    ``pzd_static_position_at``."""
    return _cpiezo.static_position_at(x_h, s, pp)


def creep_decay_table(pp: np.ndarray, dt: float, n_sub: int) -> np.ndarray:
    """Creep decay factors ``E[k, q] = exp(-(q dt / 2) / tau_k)``, ``q = 0..2 n_sub``
    (a new array of shape ``(n_creep, 2 n_sub + 1)``; the C ``pzd_creep_decay_table``).

    ``q dt / 2`` runs over the RK4 stage offsets of one period (sub-step ``j``:
    ``q = 2j, 2j + 1, 2j + 2``).
    """
    n_sub = int(n_sub)
    out = np.empty((int(pp[PZ_NCREEP]), 2 * n_sub + 1))
    _cpiezo.creep_decay_table(pp, dt, n_sub, out)
    return out


def static_positions(
    x_h: float, s: np.ndarray, pp: np.ndarray, e: np.ndarray, out: np.ndarray
) -> None:
    """Static position ``X_s`` at the stage offsets of :func:`creep_decay_table`.

    ``out[q] = x_h + sum_k c_k (x_h + (z_k - x_h) E[k, q] - w_k x_h)`` with ``z_k``
    the creep lags of ``s`` at the period's start (exact solution of the lags); the C
    ``pzd_static_positions``.
    """
    _cpiezo.static_positions(x_h, s, pp, e, out)


def creep_advance(x_h: float, s: np.ndarray, e: np.ndarray) -> None:
    """Advance the creep lags of ``s`` exactly to the period's end (``q = 2 n_sub``);
    the C ``pzd_creep_advance``."""
    _cpiezo.creep_advance(x_h, s, e)


def mode2_force(k2: float, c2: float, x1: float, v1: float, x2: float, v2: float) -> float:
    """Force of the second mode's spring and damper, ``f_2 = k2 (x1 - x2) + c2 (x1' - x2')``
    (on the payload; its reaction acts on the actuator mass); the C ``pzd_mode2_force``."""
    return _cpiezo.mode2_force(k2, c2, x1, v1, x2, v2)


def piezo_mech(t: float, x1: float, v1: float, x2: float, v2: float, x_s: float, m: float,
               c: float, k: float, has2: bool, m2: float, c2: float, k2: float,
               ftab: np.ndarray) -> tuple[float, float, float, float, float]:
    """Scalar mechanical derivatives ``(x1', v1', x2', v2', f_ext)`` for static
    position ``x_s`` (``has2``: second mode present).

    The C ``pzd_piezo_mech``, through :func:`piezo_rhs` on a plant array without creep
    built from the arguments.
    """
    pp = np.zeros(PZ_CREEP)
    pp[PZ_M], pp[PZ_C], pp[PZ_K] = m, c, k
    pp[PZ_HAS2] = 1.0 if has2 else 0.0
    pp[PZ_M2], pp[PZ_C2], pp[PZ_K2] = m2, c2, k2
    out = np.empty(PS_CREEP)
    f_ext = _cpiezo.piezo_rhs(t, np.array([x1, v1, x2, v2], dtype=np.float64), x_s, pp,
                              ftab, out)
    return float(out[0]), float(out[1]), float(out[2]), float(out[3]), f_ext


def piezo_rhs(
    t: float,
    s: np.ndarray,
    x_s: float,
    pp: np.ndarray,
    ftab: np.ndarray,
    out: np.ndarray,
) -> float:
    """Time derivative of the mechanical state ``s[0:4]``; returns the external force
    (the C ``pzd_piezo_rhs``).

    Parameters
    ----------
    t : float
        Time [s] (for the external force).
    s : numpy.ndarray
        State (module docstring layout); only ``s[0:4]`` is read.
    x_s : float
        Static position (hysteresis then creep) at time ``t`` [m]; see
        :func:`static_positions`.
    pp, ftab : numpy.ndarray
        Plant array (:meth:`PiezoActuator.params_array`) and force table
        (``force.table()``).
    out : numpy.ndarray
        Receives ``d s[0:4] / dt`` in ``out[0:4]`` (further entries untouched;
        the creep lags are solved exactly, not integrated).
    """
    return _cpiezo.piezo_rhs(t, s, x_s, pp, ftab, out)


def rk4_period(t: float, dt: float, n_sub: int, s: np.ndarray, xs: np.ndarray,
               pp: np.ndarray, ftab: np.ndarray) -> None:
    """``n_sub`` classical RK4 steps of the mechanical state ``s[0:4]`` over one period
    (for forces that depend on the state, e.g. contact); ``xs`` holds the static
    position at the stage offsets ``q = 0..2 n_sub`` (:func:`static_positions`).  The C
    ``pzd_rk4_period``, in place on ``s``."""
    _cpiezo.rk4_period(t, dt, n_sub, s, xs, pp, ftab)
