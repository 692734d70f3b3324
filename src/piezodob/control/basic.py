"""Simple controllers: an open-loop voltage sequence, a linear PI feedback, and
inverse-hysteresis feedforward with optional PI feedback.

They exist to exercise the simulator; the paper's controllers build on the
same interface (:mod:`piezodob.control.base`).  Each law is C, written once
(``src/piezodob/_c/include/pzd_law_basic.h``: ``pzd_law_open_loop``,
``pzd_law_linear_feedback``; ``pzd_law_ff.h``: ``pzd_law_ff``), the code the simulator
runs and ``export-c`` ships; the classes here validate the settings, pack the parameter
and state vectors, and call that C from :meth:`step` (:mod:`piezodob._c._control`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from piezodob._c._control import step as _c_step
from piezodob._validation import as_finite_1d, check_finite, check_int, check_nonnegative
from piezodob.control.base import KernelStep, check_pi_model
from piezodob.errors import ParameterError
from piezodob.hysteresis.play import pack_chain
from piezodob.layout import Layout

__all__ = [
    "KIND_INVERSE_FEEDFORWARD",
    "KIND_LINEAR_FEEDBACK",
    "KIND_OPEN_LOOP",
    "InverseFeedforward",
    "LinearFeedback",
    "OpenLoop",
]

KIND_OPEN_LOOP = 0
KIND_LINEAR_FEEDBACK = 1


@dataclass(frozen=True, eq=False)
class OpenLoop(KernelStep):
    """Apply a given command sequence, one value per tick (the last one is held).

    Parameters
    ----------
    commands : array_like, shape (N,)
        Commands (volts for the piezo actuator), finite.

    Notes
    -----
    The law, ``u_k = commands[min(k, N - 1)]``, is C: ``pzd_law_open_loop`` in
    ``pzd_law_basic.h``; :meth:`step` calls it.
    """

    commands: np.ndarray

    kind: ClassVar[int] = KIND_OPEN_LOOP
    signal_names: ClassVar[tuple[str, ...]] = ()
    uses_oracle: ClassVar[bool] = False
    #: one command per tick, whatever the period
    Ts: ClassVar[None] = None

    def __post_init__(self) -> None:
        a = as_finite_1d("commands", self.commands, error=ParameterError)
        a.setflags(write=False)
        object.__setattr__(self, "commands", a)

    def params(self) -> np.ndarray:
        """The command sequence."""
        return np.array(self.commands)

    def initial_state(self) -> np.ndarray:
        """No state."""
        return np.zeros(0)

    def _kernel_step(
        self, state: np.ndarray, k: int, y: np.ndarray, ref: np.ndarray,
        oracle: np.ndarray, u_out: np.ndarray, sig: np.ndarray,
    ) -> None:
        """The C step of :meth:`step` (:mod:`piezodob._c._control`; C-contiguous arrays:
        the simulator's own)."""
        _c_step(KIND_OPEN_LOOP, self.commands, state, k, y, ref, oracle, u_out, sig)


#: :class:`LinearFeedback` parameters.
LF_PARAMS = Layout("linear_feedback_params", ["u0", "g_ff", "kp", "ki", "Ts"])


@dataclass(frozen=True)
class LinearFeedback(KernelStep):
    """Linear PI feedback with a static feedforward, for tests of the loop.

    ``u_k = u0 + g_ff r_k + kp e_k + ki Ts sum_{j<=k} e_j``, ``e = r - y``, applied to
    each of the first ``n_coords`` coordinates independently (same gains; command ``i``
    from measurement ``i`` and reference ``i``).

    Parameters
    ----------
    kp : float
        Proportional gain (command unit per measurement unit), >= 0.
    ki : float, default 0
        Integral gain (per second), >= 0.
    Ts : float, default 1e-3
        Sampling period the integral uses [s].
    u0, g_ff : float, default 0
        Constant and reference feedforward.
    n_coords : int, default 1
        Number of coordinates controlled.  Signals: ``"error"`` for one coordinate,
        ``"error_0"``, ``"error_1"``, ... for several.

    Notes
    -----
    The law is C: ``pzd_law_linear_feedback`` in ``pzd_law_basic.h`` (the state is the
    integral ``sum Ts e`` per coordinate, updated before the command); :meth:`step`
    calls it.
    """

    kp: float
    ki: float = 0.0
    Ts: float = 1e-3
    u0: float = 0.0
    g_ff: float = 0.0
    n_coords: int = 1

    kind: ClassVar[int] = KIND_LINEAR_FEEDBACK
    uses_oracle: ClassVar[bool] = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "kp", check_nonnegative("kp", self.kp))
        object.__setattr__(self, "ki", check_nonnegative("ki", self.ki))
        object.__setattr__(self, "Ts", check_finite("Ts", self.Ts))
        if self.Ts <= 0:
            raise ParameterError(f"Ts must be > 0, got {self.Ts!r}")
        object.__setattr__(self, "u0", check_finite("u0", self.u0))
        object.__setattr__(self, "g_ff", check_finite("g_ff", self.g_ff))
        object.__setattr__(self, "n_coords",
                           check_int("n_coords", self.n_coords, minimum=1, maximum=1000))

    @property
    def signal_names(self) -> tuple[str, ...]:
        """``("error",)`` for one coordinate, else ``("error_0", "error_1", ...)``."""
        if self.n_coords == 1:
            return ("error",)
        return tuple(f"error_{i}" for i in range(self.n_coords))

    def params(self) -> np.ndarray:
        """``[u0, g_ff, kp, ki, Ts]``."""
        return LF_PARAMS.pack(u0=self.u0, g_ff=self.g_ff, kp=self.kp, ki=self.ki, Ts=self.Ts)

    def initial_state(self) -> np.ndarray:
        """``[sum of Ts * e]`` per coordinate, zero."""
        return np.zeros(self.n_coords)

    def _step_sizes(self) -> dict[str, int]:
        """Its coordinates; one reference row; no oracle."""
        return {"n_coords": self.n_coords, "ref_rows": 1, "n_oracle": 0}

    def _kernel_step(
        self, state: np.ndarray, k: int, y: np.ndarray, ref: np.ndarray,
        oracle: np.ndarray, u_out: np.ndarray, sig: np.ndarray,
    ) -> None:
        """The C step of :meth:`step` (:mod:`piezodob._c._control`; C-contiguous arrays:
        the simulator's own)."""
        _c_step(KIND_LINEAR_FEEDBACK, self.params(), state, k, y, ref, oracle, u_out, sig)


KIND_INVERSE_FEEDFORWARD = 2
#: :class:`InverseFeedforward` parameter head (the packed inverse chain follows it).
IFF_PARAMS = Layout("inverse_feedforward_params", ["kp", "ki", "Ts", "delay"])
#: Its state head (the inverse play states follow it): the integral and the last
#: voltage (held on a fault).
IFF_STATE = Layout("inverse_feedforward_state", ["integral", "v_last"])
#: Recorded signals (``fault``: 7 for a non-finite reference, 6 for a non-finite
#: command, the codes of :mod:`piezodob.control.guard`).
IFF_SIGNALS = Layout("inverse_feedforward_signals", ["error", "x_cmd", "fault"])


@dataclass(frozen=True, eq=False)
class InverseFeedforward(KernelStep):
    """Inverse-hysteresis compensation of the reference, with optional PI feedback.

    ``v_k = H^{-1}(x_d,k + kp e_k + ki Ts sum_{j<=k} e_j)``, ``e = x_d - y``: the
    feedback acts on the linearised actuator (in metres), and the exact inverse of
    the identified model turns the commanded position into a voltage.  With
    ``kp = ki = 0`` it is open-loop inverse feedforward (the ``ff`` baseline).

    Parameters
    ----------
    model : PlayHysteresis
        The identified model ``x = H(v)`` (classical or modified PI); its exact
        inverse is used, started from the state matching ``model.initial_state()``.
    kp : float, default 0
        Proportional gain [m/m], >= 0.
    ki : float, default 0
        Integral gain [1/s], >= 0.
    Ts : float, default 1e-3
        Sampling period [s].
    delay : {0, 1}, default 0
        Samples of computation delay: with 1 the command computed at ``t_k`` acts from
        ``t_{k+1}``, so the reference is taken there (``x_d + Ts x_d' + Ts^2 x_d'' / 2``).

    Notes
    -----
    The law is C: ``pzd_law_ff`` in ``pzd_law_ff.h``; :meth:`step` calls it.  A NaN
    sample or a dropout (``valid == 0``) counts as zero error (the integral holds).  A
    non-finite reference or command is a fault (signal ``fault``: 7 or 6): the last
    voltage is held and the state is not updated (no NaN stays in the integral or the
    play states).
    """

    model: object
    kp: float = 0.0
    ki: float = 0.0
    Ts: float = 1e-3
    delay: int = 0

    kind: ClassVar[int] = KIND_INVERSE_FEEDFORWARD
    signal_names: ClassVar[tuple[str, ...]] = IFF_SIGNALS.names()
    uses_oracle: ClassVar[bool] = False

    if TYPE_CHECKING:  # derived in __post_init__ (for the type checker only)
        _packed: np.ndarray = field(init=False)
        _z0: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        model = check_pi_model(self.model)
        object.__setattr__(self, "kp", check_nonnegative("kp", self.kp))
        object.__setattr__(self, "ki", check_nonnegative("ki", self.ki))
        object.__setattr__(self, "delay", check_int("delay", self.delay, 0, 1))
        if check_finite("Ts", self.Ts) <= 0:
            raise ParameterError(f"Ts must be > 0, got {self.Ts!r}")
        inv = model.inverse()  # raises if the model is not invertible
        object.__setattr__(self, "_packed", np.concatenate(
            [IFF_PARAMS.pack(kp=self.kp, ki=self.ki, Ts=self.Ts, delay=float(self.delay)),
             pack_chain(inv.chain_arrays())]))
        object.__setattr__(self, "_z0", model.inverse_state(model.initial_state()))

    def params(self) -> np.ndarray:
        """``[kp, ki, Ts, packed inverse chain...]``."""
        return self._packed.copy()

    def initial_state(self) -> np.ndarray:
        """``[0, 0, inverse play states]``."""
        return np.concatenate([IFF_STATE.pack(integral=0.0, v_last=0.0), self._z0])

    def _kernel_step(
        self, state: np.ndarray, k: int, y: np.ndarray, ref: np.ndarray,
        oracle: np.ndarray, u_out: np.ndarray, sig: np.ndarray,
    ) -> None:
        """The C step of :meth:`step` (:mod:`piezodob._c._control`; C-contiguous arrays:
        the simulator's own)."""
        _c_step(KIND_INVERSE_FEEDFORWARD, self._packed, state, k, y, ref, oracle, u_out,
                sig)
