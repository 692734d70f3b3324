r"""External forces on the piezo actuator.

Sign convention
---------------
**A positive force pushes the actuator towards negative ``x``.** The plant is

.. math:: m\ddot x + c\dot x + k x = k H(v) - f_\mathrm{ext}(t, x, \dot x),

so ``f_ext`` enters with a minus sign; when it is the only disturbance it is the
paper's ``d(t)`` of eq. 24. A :class:`ContactForce` (an environment beyond a wall at
``x > wall_position``) is therefore positive: it pushes the actuator back.

Forces
------
:class:`SwitchedForce`
    0 before ``t_on``, a smooth (C¹) raised-cosine rise to ``magnitude`` over
    ``rise_time``, hold, and the mirror-image fall starting at ``t_off`` (the
    force of the paper's Figs. 12–13).
:class:`SineForce`
    ``offset + amplitude sin(2 pi f t + phase)`` on ``[t_on, t_off)``.
:class:`ContactForce`
    A unilateral spring–damper environment beyond a wall (paper Fig. 2).
:class:`NoForce`, :class:`ForceSum`
    Zero, and a sum of forces; ``a + b`` of any two forces is a :class:`ForceSum`.

Force table
-----------
Every force compiles to a float64 table of shape ``(n_terms, 8)``, one row
``[kind, p0, p1, p2, p3, p4, p5, p6]`` per term, and :func:`force_eval` (the C kernel
``pzd_force_eval`` that the simulation loop runs) returns the sum of the rows (an empty
``(0, 8)`` table is zero force). ``force(t, x, xdot)`` runs the same C on
``force.table()``, so both give bit-identical results. Unused columns are 0.

============================  ====  ==============================================
kind                          code  columns p0 … p6
============================  ====  ==============================================
:data:`FORCE_ZERO`            0     (none: the row contributes 0; usable as padding)
:data:`FORCE_SWITCHED`        1     magnitude [N], t_on [s], t_off [s] (may be inf),
                                    rise_time [s]
:data:`FORCE_SINE`            2     amplitude [N], frequency [Hz], phase [rad],
                                    offset [N], t_on [s], t_off [s] (may be inf)
:data:`FORCE_CONTACT`         3     wall_position [m], stiffness [N/m],
                                    damping [N s/m]
============================  ====  ==============================================

A row of any other kind makes :func:`force_eval` return NaN (loudly wrong rather
than silently zero).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from piezodob._c import _piezo as _cpiezo
from piezodob._validation import check_finite, check_nonnegative, check_positive, describe
from piezodob.errors import DataError, ParameterError, PiezodobTypeError

__all__ = [
    "FORCE_CONTACT",
    "FORCE_SINE",
    "FORCE_SWITCHED",
    "FORCE_TABLE_WIDTH",
    "FORCE_ZERO",
    "ContactForce",
    "Force",
    "ForceSum",
    "NoForce",
    "SineForce",
    "SwitchedForce",
    "force_eval",
    "shift_force_table",
]

FORCE_ZERO = 0  #: kind code of a zero (padding) row
FORCE_SWITCHED = 1  #: kind code of a :class:`SwitchedForce` row
FORCE_SINE = 2  #: kind code of a :class:`SineForce` row
FORCE_CONTACT = 3  #: kind code of a :class:`ContactForce` row
FORCE_TABLE_WIDTH = 8  #: number of columns of a force table: kind and p0 … p6


# --- evaluation (the C) -----------------------------------------------------------------
def force_eval(table: np.ndarray, t: float, x: float, xdot: float) -> float:
    """External force: the sum of the rows of a force table.

    Runs the C ``pzd_force_eval`` (``pzd_piezo.h``), the kernel the simulation loop
    evaluates the force with.

    Parameters
    ----------
    table : numpy.ndarray, shape (n_terms, 8), float64, C-contiguous
        Force table (module docstring); ``(0, 8)`` is zero force.
    t : float
        Time [s].
    x, xdot : float
        Actuator position [m] and velocity [m/s].

    Returns
    -------
    float
        ``f_ext`` [N]; positive pushes towards negative ``x``. The rows are added
        in order, starting from 0.0. NaN if a row has an unknown kind code.

    Raises
    ------
    TypeError, ValueError
        If ``table`` is not a C-contiguous float64 array of 2 dimensions.
    """
    return _cpiezo.force_eval(table, t, x, xdot)


def shift_force_table(table: np.ndarray, t0: float) -> np.ndarray:
    """The force table whose time starts at ``t0``: ``force_eval(shifted, t, ...)``
    equals ``force_eval(table, t0 + t, ...)`` (to rounding), for a loop that runs in
    chunks with its tick counter restarting at 0 in each.

    Parameters
    ----------
    table : numpy.ndarray, shape (n_terms, 8)
        A force table (module docstring).
    t0 : float
        The time of the new origin [s], finite.

    Returns
    -------
    numpy.ndarray
        A new table: switching times and sine windows moved by ``-t0``, sine phases
        advanced by ``2 pi f t0`` (reduced modulo ``2 pi``); contact rows unchanged.
    """
    t0 = check_finite("t0", t0)
    out = np.array(table, dtype=np.float64, copy=True)
    for row in out:
        kind = int(row[0])
        if kind == FORCE_SWITCHED:
            row[2] -= t0
            row[3] -= t0
        elif kind == FORCE_SINE:
            row[3] = math.fmod(row[3] + math.fmod(2.0 * math.pi * row[2] * t0,
                                                  2.0 * math.pi), 2.0 * math.pi)
            row[5] -= t0
            row[6] -= t0
    return out


def _row(kind: int, *params: float) -> np.ndarray:
    row = np.zeros((1, FORCE_TABLE_WIDTH), dtype=np.float64)
    row[0, 0] = kind
    row[0, 1 : 1 + len(params)] = params
    return row


def _check_window(t_on: object, t_off: object) -> tuple[float, float]:
    """Validate a switching window: finite ``t_on`` and ``t_off > t_on`` (inf allowed)."""
    on = check_finite("t_on", t_on)
    if isinstance(t_off, bool) or not isinstance(t_off, int | float | np.integer | np.floating):
        raise PiezodobTypeError(f"t_off must be a real number, got {describe(t_off)}")
    try:
        off = float(t_off)
    except OverflowError:  # an int beyond the float range
        raise ParameterError(
            f"t_off must be a number > t_on or +inf, got {describe(t_off)} (beyond the float "
            "range; use math.inf for never)"
        ) from None
    if math.isnan(off) or off == -math.inf:
        raise ParameterError(f"t_off must be a number > t_on or +inf, got {off!r}")
    if off <= on:
        raise ParameterError(f"t_off must be > t_on = {on!r}, got t_off = {off!r}")
    return on, off


# --- Python classes --------------------------------------------------------------------
class Force(ABC):
    """Base class of the external forces (sign convention: module docstring).

    Subclasses provide :meth:`table`; calling a force evaluates that table with
    :func:`force_eval`, and ``+`` builds a :class:`ForceSum`.
    """

    @abstractmethod
    def table(self) -> np.ndarray:
        """Return the force table, a new float64 array of shape ``(n_terms, 8)``.

        Returns
        -------
        numpy.ndarray
            One row ``[kind, p0, …, p6]`` per term (layout: module docstring).
        """

    def checked_table(self) -> np.ndarray:
        """:meth:`table`, checked: a C-contiguous float64 array of shape
        ``(n_terms, 8)`` (what the C kernels read; a subclass's table of another layout
        or dtype is converted).

        Returns
        -------
        numpy.ndarray
            The table.

        Raises
        ------
        PiezodobTypeError
            :meth:`table` did not return a numpy array.
        DataError
            Its shape is not ``(n_terms, 8)``.
        """
        tab = self.table()
        if not isinstance(tab, np.ndarray):
            raise PiezodobTypeError(f"{type(self).__name__}.table() must return a numpy "
                                    f"array, got {type(tab).__name__}")
        if tab.ndim != 2 or tab.shape[1] != FORCE_TABLE_WIDTH:
            raise DataError(f"{type(self).__name__}.table() must have shape (n_terms, "
                            f"{FORCE_TABLE_WIDTH}), got {tab.shape}")
        return np.ascontiguousarray(tab, dtype=np.float64)

    def __call__(self, t: float, x: float, xdot: float) -> float:
        """Evaluate the force.

        Parameters
        ----------
        t : float
            Time [s].
        x, xdot : float
            Actuator position [m] and velocity [m/s].

        Returns
        -------
        float
            ``f_ext`` [N], bit-identical to ``force_eval(self.table(), t, x, xdot)`` (the C
            ``pzd_force_eval`` of ``pzd_piezo.h``, which the simulation loop runs).
        """
        return _cpiezo.force_eval(self.checked_table(), float(t), float(x), float(xdot))

    def __add__(self, other: object) -> ForceSum:
        if not isinstance(other, Force):
            return NotImplemented
        return ForceSum((self, other))

    def __radd__(self, other: object) -> Force:
        # lets the builtin sum() start from 0
        if isinstance(other, int) and not isinstance(other, bool) and other == 0:
            return self
        return NotImplemented


@dataclass(frozen=True)
class NoForce(Force):
    """Zero external force (an empty table)."""

    def table(self) -> np.ndarray:
        """Return an empty ``(0, 8)`` table (zero force)."""
        return np.zeros((0, FORCE_TABLE_WIDTH), dtype=np.float64)


@dataclass(frozen=True)
class SwitchedForce(Force):
    r"""A force switched on at ``t_on`` and off at ``t_off``, with smooth ramps.

    .. math::

        f(t) = F\,s(t),\qquad
        s(t) = \begin{cases}
            0 & t < t_\mathrm{on}\\
            \rho\bigl((t - t_\mathrm{on})/T_r\bigr) & t_\mathrm{on} \le t < t_\mathrm{on} + T_r\\
            1 & t_\mathrm{on} + T_r \le t < t_\mathrm{off}\\
            1 - \rho\bigl((t - t_\mathrm{off})/T_r\bigr)
                & t_\mathrm{off} \le t < t_\mathrm{off} + T_r\\
            0 & t \ge t_\mathrm{off} + T_r
        \end{cases}
        \qquad \rho(\tau) = \tfrac12\bigl(1 - \cos(\pi\tau)\bigr).

    The raised-cosine ramp ``rho`` has zero slope at both ends, so ``f`` is C¹ (its
    largest slope is ``pi F / (2 T_r)``). With ``rise_time = 0`` the force is a step:
    ``F`` on ``[t_on, t_off)`` and 0 elsewhere.

    Parameters
    ----------
    magnitude : float
        Held value ``F`` [N], finite (positive pushes towards negative ``x``).
    t_on : float
        Switch-on time [s], finite.
    t_off : float, default inf
        Switch-off time [s], ``> t_on``; ``inf`` for never.
    rise_time : float, default 0.0
        Duration ``T_r`` of each ramp [s], ``0 <= rise_time <= t_off - t_on`` (the
        rise ends before the fall starts).

    Raises
    ------
    ParameterError
        If a value is out of its allowed range (the message names it).
    """

    magnitude: float
    t_on: float
    t_off: float = math.inf
    rise_time: float = 0.0

    def __post_init__(self) -> None:
        magnitude = check_finite("magnitude", self.magnitude)
        t_on, t_off = _check_window(self.t_on, self.t_off)
        rise = check_nonnegative("rise_time", self.rise_time)
        if rise > t_off - t_on:
            raise ParameterError(
                f"rise_time must be <= t_off - t_on = {t_off - t_on!r} (the rise must end "
                f"before the fall starts), got rise_time = {rise!r}"
            )
        for name, value in (
            ("magnitude", magnitude), ("t_on", t_on), ("t_off", t_off), ("rise_time", rise)
        ):
            object.__setattr__(self, name, value)

    def table(self) -> np.ndarray:
        """Return the one-row table ``[1, magnitude, t_on, t_off, rise_time, 0, 0, 0]``."""
        return _row(FORCE_SWITCHED, self.magnitude, self.t_on, self.t_off, self.rise_time)


@dataclass(frozen=True)
class SineForce(Force):
    r"""A sinusoidal force on a time window.

    .. math::

        f(t) = \begin{cases}
            f_0 + A \sin(2\pi f t + \varphi) & t_\mathrm{on} \le t < t_\mathrm{off}\\
            0 & \text{otherwise.}
        \end{cases}

    The phase is referred to ``t = 0`` (not to ``t_on``); the offset is switched with
    the sine.

    Parameters
    ----------
    amplitude : float
        ``A`` [N], finite.
    frequency_hz : float
        ``f`` [Hz], ``>= 0``.
    phase : float, default 0.0
        ``phi`` [rad], finite.
    offset : float, default 0.0
        ``f_0`` [N], finite.
    t_on : float, default 0.0
        Start of the window [s], finite.
    t_off : float, default inf
        End of the window [s], ``> t_on``; ``inf`` for never.

    Raises
    ------
    ParameterError
        If a value is out of its allowed range (the message names it).
    """

    amplitude: float
    frequency_hz: float
    phase: float = 0.0
    offset: float = 0.0
    t_on: float = 0.0
    t_off: float = math.inf

    def __post_init__(self) -> None:
        values = {
            "amplitude": check_finite("amplitude", self.amplitude),
            "frequency_hz": check_nonnegative("frequency_hz", self.frequency_hz),
            "phase": check_finite("phase", self.phase),
            "offset": check_finite("offset", self.offset),
        }
        values["t_on"], values["t_off"] = _check_window(self.t_on, self.t_off)
        for name, value in values.items():
            object.__setattr__(self, name, value)

    def table(self) -> np.ndarray:
        """Return ``[2, amplitude, frequency_hz, phase, offset, t_on, t_off, 0]``."""
        return _row(
            FORCE_SINE,
            self.amplitude, self.frequency_hz, self.phase, self.offset, self.t_on, self.t_off,
        )


@dataclass(frozen=True)
class ContactForce(Force):
    r"""A unilateral spring–damper environment beyond a wall (paper Fig. 2).

    .. math::

        f(x, \dot x) = \begin{cases}
            \max\bigl(0,\ k_e (x - x_w) + c_e \dot x\bigr) & x > x_w\\
            0 & x \le x_w
        \end{cases}

    The environment only pushes (``f >= 0``, towards negative ``x``), never pulls: when
    the actuator retracts fast enough that the damping term outweighs the spring, the
    force is 0 (the surface loses contact).

    Parameters
    ----------
    wall_position : float
        ``x_w`` [m], finite.
    stiffness : float
        ``k_e`` [N/m], ``> 0``.
    damping : float, default 0.0
        ``c_e`` [N s/m], ``>= 0``.

    Raises
    ------
    ParameterError
        If a value is out of its allowed range (the message names it).
    """

    wall_position: float
    stiffness: float
    damping: float = 0.0

    def __post_init__(self) -> None:
        for name, value in (
            ("wall_position", check_finite("wall_position", self.wall_position)),
            ("stiffness", check_positive("stiffness", self.stiffness)),
            ("damping", check_nonnegative("damping", self.damping)),
        ):
            object.__setattr__(self, name, value)

    def table(self) -> np.ndarray:
        """Return ``[3, wall_position, stiffness, damping, 0, 0, 0, 0]``."""
        return _row(FORCE_CONTACT, self.wall_position, self.stiffness, self.damping)


@dataclass(frozen=True)
class ForceSum(Force):
    """The sum of several forces.

    Nested sums are flattened, so ``(a + b) + c`` has ``terms == (a, b, c)``; the
    table is the terms' tables stacked in order. An empty sum is zero force.

    Parameters
    ----------
    terms : tuple of Force
        The forces to add.

    Raises
    ------
    PiezodobTypeError
        If a term is not a :class:`Force`.
    """

    terms: tuple[Force, ...] = ()

    def __post_init__(self) -> None:
        if isinstance(self.terms, Force) or not isinstance(self.terms, tuple | list):
            raise PiezodobTypeError(
                f"terms must be a tuple of Force, got {type(self.terms).__name__}"
            )
        flat: list[Force] = []
        for i, term in enumerate(self.terms):
            if isinstance(term, ForceSum):
                flat.extend(term.terms)
            elif isinstance(term, Force):
                flat.append(term)
            else:
                raise PiezodobTypeError(
                    f"terms[{i}] must be a Force, got {type(term).__name__}"
                )
        object.__setattr__(self, "terms", tuple(flat))

    def table(self) -> np.ndarray:
        """Return the terms' tables stacked in order, shape ``(n_terms, 8)``."""
        if not self.terms:
            return NoForce().table()
        return np.ascontiguousarray(np.vstack([term.table() for term in self.terms]))
