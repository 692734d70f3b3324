"""Common interface of the play-based hysteresis models.

Every model here is a chain ``c_out + S_post[P[S_pre[x - c_in]]]`` (see
:mod:`piezodob.hysteresis.play`); its memory is the vector of play-operator
states, one per threshold.  The interface is the same for every model:

``apply(x, state=None, return_state=False)``
    Evaluate a whole signal from ``state`` (default :meth:`initial_state`).
    With ``return_state=True`` the final state is returned as well, so that a
    long signal split into pieces and evaluated piece by piece, each piece
    continued from the state the previous one returned, gives exactly the
    same output as one call.
``step(x, state)``
    One sample, for controllers: returns ``(y, new_state)`` and never mutates
    ``state``.
``chain_arrays()``
    The arrays a compiled loop needs to evaluate the model itself with
    :func:`~piezodob.hysteresis.play.chain_step` (its state updated in place).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from piezodob._c._play import chain_apply, chain_step
from piezodob._validation import as_finite_1d, check_finite
from piezodob.errors import DataError

__all__ = ["ChainArrays", "PlayHysteresis"]

_EMPTY = np.zeros(0)
_EMPTY.setflags(write=False)


class ChainArrays(NamedTuple):
    """The compiled representation of a play-based model (see module docstring)."""

    c_in: float
    pre_d: np.ndarray
    pre_g: np.ndarray
    r: np.ndarray
    w: np.ndarray
    post_d: np.ndarray
    post_g: np.ndarray
    c_out: float


def frozen_array(values: np.ndarray) -> np.ndarray:
    """A read-only float64 copy (parameters of a frozen dataclass stay frozen)."""
    a = np.array(values, dtype=np.float64, copy=True)
    a.setflags(write=False)
    return a


def empty() -> np.ndarray:
    """A shared read-only empty array (an identity dead-zone operator)."""
    return _EMPTY


class PlayHysteresis:
    """Mixin giving ``apply``/``step``/``initial_state`` to a play-chain model.

    Subclasses implement :meth:`chain_arrays` and the ``thresholds`` attribute.
    """

    thresholds: np.ndarray
    weights: np.ndarray
    offset: float

    def chain_arrays(self) -> ChainArrays:  # pragma: no cover - abstract
        """Arrays of the compiled chain; see :class:`ChainArrays`."""
        raise NotImplementedError

    def inverse(self) -> PlayHysteresis:  # pragma: no cover - abstract
        """The exact inverse model, from output to input (itself a play-chain model)."""
        raise NotImplementedError

    def inverse_state(self, state: np.ndarray | None = None) -> np.ndarray:  # pragma: no cover
        """The state of :meth:`inverse` that matches ``state`` of this model."""
        raise NotImplementedError

    @property
    def n_operators(self) -> int:
        """Number of play operators (the length of the state vector)."""
        return int(self.thresholds.shape[0])

    def initial_state(self) -> np.ndarray:
        """The relaxed state: every play operator at zero.

        This is eq. 27 with ``y_0 = 0``: evaluated from it, the first sample
        ``x_0`` sets each play to ``max(u_0 - r_i, min(u_0 + r_i, 0))``, the
        initial consistency condition of the paper.
        """
        return np.zeros(self.n_operators)

    def _check_state(self, state: np.ndarray | None) -> np.ndarray:
        if state is None:
            return self.initial_state()
        z = np.array(state, dtype=np.float64, copy=True)
        if z.shape != (self.n_operators,):
            raise DataError(
                f"state must have shape ({self.n_operators},), one value per play "
                f"operator; got shape {z.shape}"
            )
        bad = ~np.isfinite(z)
        if bad.any():
            i = int(np.argmax(bad))
            raise DataError(f"state[{i}] is {float(z[i])!r}; the state must be finite")
        return z

    def apply(
        self, x: np.ndarray, state: np.ndarray | None = None, *, return_state: bool = False
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """Evaluate the model along a whole input signal.

        Parameters
        ----------
        x : array_like, shape (N,)
            Input samples (finite).
        state : array_like, shape (n_operators,), optional
            Play states before the first sample; default :meth:`initial_state`.
            Not modified.
        return_state : bool, default False
            Also return the state after the last sample.

        Returns
        -------
        y : numpy.ndarray, shape (N,)
            Output samples.
        final_state : numpy.ndarray, shape (n_operators,)
            Only with ``return_state=True``.
        """
        xa = as_finite_1d("x", x)
        z = self._check_state(state)
        out = np.empty_like(xa)
        chain_apply(xa, z, *self.chain_arrays(), out)
        return (out, z) if return_state else out

    def step(self, x: float, state: np.ndarray) -> tuple[float, np.ndarray]:
        """Advance one sample.

        Parameters
        ----------
        x : float
            The input sample.
        state : array_like, shape (n_operators,)
            The state before the sample (not modified).

        Returns
        -------
        y : float
            The output sample.
        new_state : numpy.ndarray
            The state after the sample.
        """
        xv = check_finite("x", x)
        z = self._check_state(state)
        y = chain_step(xv, z, *self.chain_arrays())
        return float(y), z
