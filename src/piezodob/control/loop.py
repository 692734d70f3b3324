r"""The linearised sampled loop of a built-in controller as python-control systems.

:class:`LoopPoint` is one operating point of the analysis of
:mod:`piezodob.control.margins`: a built-in piezo controller, the true linear plant
``(m, c, k)`` and the bench's computation delay ``d`` (0 or 1 sample).  Its methods
return `python-control <https://python-control.readthedocs.io>`_ discrete systems
(sampling time ``Ts``, the controller's) built from the very pieces the margins are
computed from (:func:`~piezodob.control.margins.linearize`, the controller's compiled
kernel; :func:`~piezodob.control.margins.plant_zoh`, the ZOH actuator), so that no
equation is copied:

* :meth:`~LoopPoint.controller_system` ``C(z)``: measurement ``y`` [m] to voltage
  ``v`` [V] (the sign of the law included: a negative-feedback design has ``C(1) < 0``
  or a pole at 1 with negative residue);
* :meth:`~LoopPoint.plant` ``G(z)``: held voltage [V] to position [m];
* :meth:`~LoopPoint.loop` ``L(z) = -C(z) G(z) z^{-d}`` (broken at the plant input,
  negative-feedback convention: the loop is stable with margins when the Nyquist
  curve of ``L`` keeps ``-1`` on its left);
* :meth:`~LoopPoint.sensitivity` ``S = 1 / (1 + L)``,
  :meth:`~LoopPoint.complementary_sensitivity` ``T = L / (1 + L)``;
* :meth:`~LoopPoint.disturbance_to_error` ``-G_w S``: a disturbance at the plant
  input (a force [N], or a voltage [V]) to the position error ``e = r - x`` [m].

All systems are python-control ``StateSpace`` objects; :meth:`~LoopPoint.to_statesp`
and :meth:`~LoopPoint.to_tf` return any of them by name (``"controller"``,
``"plant"``, ``"loop"``, ``"sensitivity"``, ``"complementary"``,
``"disturbance"``), the latter as a ``TransferFunction`` (high-order loops carry
near-cancelling pole-zero pairs there: call ``.minreal()`` for a compact form).
The derivation is in ``docs/theory.md`` ("The sampled loop as transfer functions").

The linearisation uses the linear hysteresis model ``H(v) = w v`` with
``w =`` :attr:`LoopPoint.gain` (3 µm/V, about the bench's small-signal gain): ``C``
scales with ``1 / w`` and ``G`` with ``w``, so that ``L``, ``S``, ``T`` and the force
path do not depend on it; the voltage path does (it is ``w`` times the force path's
``k``).

python-control is imported inside the methods (its import takes seconds on a loaded
machine): importing this module costs nothing more than numpy.
"""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from piezodob._validation import check_int, check_positive
from piezodob.control.margins import (
    _W,
    Linear,
    LoopMargins,
    _delay_of,
    _margins,
    frequency_response,
    linearize,
    plant_response,
)
from piezodob.control.margins import plant_zoh as _plant_zoh
from piezodob.errors import ParameterError

if TYPE_CHECKING:
    import control

__all__ = ["PATHS", "LoopPoint"]

#: the systems :meth:`LoopPoint.to_statesp` and :meth:`LoopPoint.to_tf` know, by name
PATHS: tuple[str, ...] = ("controller", "plant", "loop", "sensitivity", "complementary",
                          "disturbance")


@dataclass(frozen=True, eq=False)
class LoopPoint:
    """One operating point of the linearised loop (module docstring).

    Parameters
    ----------
    controller : built-in piezo controller
        ``PIDFeedforward``, ``ADRCFeedforward``, ``ADRC1Feedforward``, ``PiezoSMC``,
        ``PiezoSMC1`` or ``InverseFeedforward`` (no feedback: ``L = 0``); linearised
        once, at construction (:func:`~piezodob.control.margins.linearize`).
    m, c, k : float, default Table 1 (2 kg, 3000 N s/m, 70000 N/m)
        The true linear plant, > 0.
    delay : {0, 1}, optional
        Samples of the bench's computation delay (the command computed at ``t_k``
        acts on ``[t_{k+1}, t_{k+2})`` with 1); default the delay the controller is
        told (``controller.delay``).  A controller told 0 on a bench with 1 is the
        unannounced delay.

    Examples
    --------
    >>> from piezodob.control import PIDFeedforward
    >>> from piezodob.hysteresis import PrandtlIshlinskii
    >>> import numpy as np
    >>> pid = PIDFeedforward.for_bandwidth(PrandtlIshlinskii(np.array([0.0]),
    ...                                                      np.array([3e-6])))
    >>> p = LoopPoint(pid)
    >>> L = p.loop()                          # a python-control StateSpace, dt = 1 ms
    >>> round(float(p.margins().phase_margin_deg), 1)
    62.7
    """

    controller: Any
    m: float = 2.0
    c: float = 3000.0
    k: float = 70000.0
    delay: int | None = None
    _lin: Linear = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("m", "c", "k"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name)))
        object.__setattr__(self, "delay", _delay_of(self.controller, self.delay))
        object.__setattr__(self, "_lin", linearize(self.controller))

    # ---- the operating point ------------------------------------------------------------
    @property
    def Ts(self) -> float:  # noqa: N802 (the sampling period's usual name)
        """The sampling period [s] (the controller's)."""
        return float(self.controller.Ts)

    @property
    def gain(self) -> float:
        """``w`` [m/V] of the analysis model ``H(v) = w v`` (module docstring)."""
        return _W

    @property
    def d(self) -> int:
        """The bench's delay in samples (``delay`` resolved)."""
        return int(self.delay)  # type: ignore[arg-type]

    def with_plant(self, m: float, c: float, k: float) -> LoopPoint:
        """The same controller and delay on the plant ``(m, c, k)``."""
        return dataclasses.replace(self, m=m, c=c, k=k)

    def with_delay(self, delay: int) -> LoopPoint:
        """The same controller and plant with ``delay`` samples on the bench (the
        controller keeps what it is told: ``with_delay(1)`` of a controller told 0 is
        the unannounced delay)."""
        return dataclasses.replace(self, delay=check_int("delay", delay, 0, 1))

    def corners(self, spread: float = 0.2) -> list[LoopPoint]:
        """The ``2^3`` plants ``(m, c, k) (1 +/- spread)``, in the order of
        :func:`~piezodob.control.margins.corner_margins` (``m`` slowest)."""
        spread = check_positive("spread", spread)
        if not spread < 1.0:
            raise ParameterError(f"spread must be < 1 (a relative change), got {spread!r}")
        return [self.with_plant(self.m * fm, self.c * fc, self.k * fk)
                for fm, fc, fk in itertools.product((1 - spread, 1 + spread), repeat=3)]

    def margins(self, n_freq: int = 4000) -> LoopMargins:
        """:func:`~piezodob.control.margins.loop_margins` of this point (phase, gain and
        delay margin, crossover, spectral radius of the closed loop)."""
        n_freq = check_int("n_freq", n_freq, minimum=100)
        return _margins(self._lin, self.Ts, self.d, self.m, self.c, self.k, n_freq)

    # ---- python-control systems ---------------------------------------------------------
    def controller_system(self) -> control.StateSpace:
        """``C(z)``: measurement ``y`` [m] to voltage ``v`` [V] (about rest, reference 0;
        the analysis model's gain :attr:`gain`).

        Returns
        -------
        control.StateSpace
            ``s_{k+1} = A s_k + B y_k``, ``v_k = C s_k + D y_k`` of
            :func:`~piezodob.control.margins.linearize` (``dt = Ts``).
        """
        import control as ct

        A, B, C, D = self._lin
        n = A.shape[0]
        return ct.ss(A.reshape(n, n), B.reshape(n, 1), C.reshape(1, n),
                     np.asarray(D, dtype=float).reshape(1, 1), dt=self.Ts)

    def plant(self, input: str = "voltage") -> control.StateSpace:
        """``G(z)``: the ZOH actuator ``m x'' + c x' + k x = k w v + F``, state ``[x, x']``.

        Parameters
        ----------
        input : {"voltage", "force"}, default "voltage"
            The held input: the voltage ``v`` [V] (through :attr:`gain`) or a force
            ``F`` [N] at the same point (``G_F = G / (k w)``).

        Returns
        -------
        control.StateSpace
            Held input to position ``x`` [m] (``dt = Ts``).
        """
        import control as ct

        scale = self._input_scale(input)
        Ad, Bd = _plant_zoh(self.m, self.c, self.k, self.Ts)
        return ct.ss(Ad, (Bd * scale).reshape(2, 1), np.array([[1.0, 0.0]]),
                     np.zeros((1, 1)), dt=self.Ts)

    def _input_scale(self, input: str) -> float:
        if input == "voltage":
            return 1.0
        if input == "force":
            return 1.0 / (self.k * _W)
        raise ParameterError(f"input must be 'voltage' or 'force', got {input!r}")

    def _delay_system(self) -> control.StateSpace:
        import control as ct

        if self.d == 0:
            return ct.ss(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)),
                         np.ones((1, 1)), dt=self.Ts)
        return ct.ss([[0.0]], [[1.0]], [[1.0]], [[0.0]], dt=self.Ts)

    def loop(self) -> control.StateSpace:
        """``L(z) = -C(z) G(z) z^{-d}``, broken at the plant input (dimensionless).

        Returns
        -------
        control.StateSpace
            Its phase and gain margins are those of :meth:`margins` (python-control's
            ``stability_margins`` agrees; tested).
        """
        return -(self.controller_system() * self._delay_system() * self.plant())

    def sensitivity(self) -> control.StateSpace:
        """``S(z) = 1 / (1 + L(z))``: output disturbance to output, reference to error
        of a unity-feedback loop.

        Returns
        -------
        control.StateSpace
        """
        import control as ct

        one = ct.ss(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.ones((1, 1)),
                    dt=self.Ts)
        return ct.feedback(one, self.loop())

    def complementary_sensitivity(self) -> control.StateSpace:
        """``T(z) = L(z) / (1 + L(z))`` (``S + T = 1``): the closed loop seen by a
        signal entering where the measurement is compared (a unity-feedback reference,
        minus a sensor error).  The controllers' reference path (their feedforward,
        the inverse of the model) is not in the linearisation.

        Returns
        -------
        control.StateSpace
        """
        import control as ct

        return ct.feedback(self.loop(), 1)

    def disturbance_to_error(self, input: str = "force") -> control.StateSpace:
        """A disturbance at the plant input to the position error ``e = r - x``:
        ``-G_in(z) S(z) = -G_in / (1 + L)``.

        Parameters
        ----------
        input : {"force", "voltage"}, default "force"
            A force [N] on the stage (the scenarios' ``[force]``; independent of the
            analysis gain) or a voltage [V] added to the command (through
            :attr:`gain`).

        Returns
        -------
        control.StateSpace
            [m/N] or [m/V].  Its DC gain is 0 for a controller with integral action or
            a disturbance observer that rejects a constant disturbance.
        """
        import control as ct

        scale = self._input_scale(input)  # G_in = scale G: the loop closes through G
        return -scale * ct.feedback(self.plant(), -(self._delay_system()
                                                    * self.controller_system()))

    def responses(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``L``, ``S`` and the force-to-error path at the frequencies ``w`` [rad/s]
        (numpy, without python-control: what the figures draw; equal to the responses
        of :meth:`loop`, :meth:`sensitivity` and :meth:`disturbance_to_error` to
        rounding, tested).

        Returns
        -------
        L, S, E : ndarray of complex
            ``E`` in [m/N].
        """
        L = frequency_response(self._lin, self.Ts, self.d, self.m, self.c, self.k, w)
        S = 1.0 / (1.0 + L)
        G = plant_response(self.m, self.c, self.k, self.Ts, w)
        return L, S, -self._input_scale("force") * G * S

    def to_statesp(self, path: str = "loop") -> control.StateSpace:
        """One of the systems, by name, as a python-control ``StateSpace``.

        Parameters
        ----------
        path : str, default "loop"
            ``"controller"`` (:meth:`controller_system`), ``"plant"`` (:meth:`plant`,
            voltage input), ``"loop"`` (:meth:`loop`), ``"sensitivity"``,
            ``"complementary"`` (:meth:`complementary_sensitivity`), ``"disturbance"``
            (:meth:`disturbance_to_error`, force input).

        Returns
        -------
        control.StateSpace
            Discrete, ``dt = Ts``.
        """
        build = {"controller": self.controller_system, "plant": self.plant,
                 "loop": self.loop, "sensitivity": self.sensitivity,
                 "complementary": self.complementary_sensitivity,
                 "disturbance": self.disturbance_to_error}
        if path not in build:
            raise ParameterError(f"path must be one of {', '.join(PATHS)}, got {path!r}")
        return build[path]()

    def to_tf(self, path: str = "loop") -> control.TransferFunction:
        """:meth:`to_statesp` of ``path`` as a python-control ``TransferFunction`` (in
        ``z``; not reduced: ``.minreal()`` cancels the pole-zero pairs of modes that
        the path does not see).

        Parameters
        ----------
        path : str, default "loop"
            As :meth:`to_statesp`.

        Returns
        -------
        control.TransferFunction
        """
        import control as ct

        return ct.ss2tf(self.to_statesp(path))

    def step_response(self, n: int = 200) -> tuple[np.ndarray, np.ndarray]:
        """The linear closed loop's step response ``T`` over ``n`` samples (a unit step
        where the measurement is compared; :meth:`complementary_sensitivity`).

        Parameters
        ----------
        n : int, default 200
            Samples (``t = 0, Ts, ..., (n - 1) Ts``), >= 2.

        Returns
        -------
        t, y : numpy.ndarray
            Time [s] and output (1 = the step's height); ``y`` tends to ``T(1)`` (the
            DC gain) when the loop is stable.
        """
        import control as ct

        n = check_int("n", n, minimum=2)
        t = np.arange(n) * self.Ts
        r = ct.step_response(self.complementary_sensitivity(), T=t)
        return np.asarray(r.time, dtype=float), np.asarray(r.outputs, dtype=float).reshape(-1)
