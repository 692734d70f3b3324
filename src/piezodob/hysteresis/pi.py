"""Classical Prandtl–Ishlinskii model and its exact inverse (Kuhnen).

The model (the paper's eq. 28, with an offset) is

.. math:: y(k) = c + \\sum_{i=0}^{n} w_i\\, F_{r_i}[v](k),
          \\qquad 0 = r_0 < r_1 < \\dots < r_n,

where ``F_r`` is the play operator of :mod:`piezodob.hysteresis.play`; the
``r_0 = 0`` operator is the identity, the linear term.  The derivation of the
inverse is in ``docs/theory.md`` ("Exact inverse of the PI model").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from piezodob._c._play import state_map
from piezodob._validation import as_finite_1d, check_finite, check_strictly_increasing
from piezodob.errors import ParameterError
from piezodob.hysteresis.base import ChainArrays, PlayHysteresis, empty, frozen_array

__all__ = [
    "PrandtlIshlinskii",
    "check_invertible",
    "kuhnen_inverse",
    "kuhnen_state_map",
]


def check_invertible(weights: np.ndarray, name: str = "weights") -> np.ndarray:
    """Return the partial sums ``W_i = sum_{j<=i} w_j``; raise unless all are > 0.

    Raises
    ------
    ParameterError
        Naming the first index whose weight (``i = 0``) or partial sum is ``<= 0``.
    """
    partial = np.cumsum(weights)
    if weights[0] <= 0.0:
        raise ParameterError(
            f"{name}[0] = {float(weights[0])!r} must be > 0 for the inverse to exist"
        )
    bad = partial <= 0.0
    if bad.any():
        i = int(np.argmax(bad))
        raise ParameterError(
            f"partial sum {name}[0] + ... + {name}[{i}] = {float(partial[i])!r} must be > 0 "
            "for the inverse to exist"
        )
    return partial


def kuhnen_inverse(
    thresholds: np.ndarray, weights: np.ndarray, name: str = "weights"
) -> tuple[np.ndarray, np.ndarray]:
    """Thresholds and weights of the inverse of a play (or one-sided dead-zone) sum.

    ``r'_i = sum_{j<=i} w_j (r_i - r_j)``, ``w'_0 = 1/w_0``,
    ``w'_i = -w_i / (W_i W_{i-1})`` with ``W_i = sum_{j<=i} w_j``.  The same
    algebra inverts the play sum of the PI model and each side of a dead-zone
    superposition (thresholds taken as distances from zero).
    """
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        partial = check_invertible(weights, name)
        r_inv = partial * thresholds - np.cumsum(weights * thresholds)
        w_inv = np.empty_like(weights)
        w_inv[0] = 1.0 / weights[0]
        w_inv[1:] = -weights[1:] / (partial[1:] * partial[:-1])
    if not (np.isfinite(r_inv).all() and np.isfinite(w_inv).all()):
        raise ParameterError(
            f"the inverse is not representable in float64: thresholds up to "
            f"{float(np.max(np.abs(thresholds)))!r} and {name} up to "
            f"{float(np.max(np.abs(weights)))!r} overflow (or the partial sums underflow)"
        )
    return r_inv, w_inv


def kuhnen_state_map(weights: np.ndarray, state: np.ndarray) -> np.ndarray:
    """Map play states of a PI sum to those of its inverse.

    ``z'_i = W_i z_i + sum_{j>i} w_j z_j``: the state of inverse operator
    ``i`` is the value the forward output would have if every operator with a
    larger threshold stayed where it is and the smaller ones moved with ``z_i``.
    (Evaluated by ``pzd_state_map`` of the C engine, ``include/pzd_play.h``, the one
    implementation, which the controllers' compensators use too.)
    """
    w = np.ascontiguousarray(weights, dtype=np.float64)
    z = np.ascontiguousarray(state, dtype=np.float64)
    out = np.empty_like(z)
    state_map(w, z, 0.0, out)
    return out


@dataclass(frozen=True, eq=False)
class PrandtlIshlinskii(PlayHysteresis):
    """Classical Prandtl–Ishlinskii hysteresis model ``y = offset + sum w_i F_{r_i}[v]``.

    Parameters
    ----------
    thresholds : array_like, shape (n,)
        ``0 = r_0 < r_1 < ... < r_{n-1}``, in the input's unit.
    weights : array_like, shape (n,)
        ``w_i``, in output unit per input unit; any finite values (the
        inverse exists only when ``w_0 > 0`` and all partial sums are > 0).
    offset : float, default 0.0
        Output offset ``c``.
    input_offset : float, default 0.0
        Subtracted from the input first: ``y = offset + sum w_i F_{r_i}[v - input_offset]``
        (the inverse of a model with an output offset has it, so that its relaxed state
        matches the model's relaxed state).

    Notes
    -----
    ``state`` vectors are the play outputs ``z_i`` (input unit).  The model's
    :meth:`inverse` is again a :class:`PrandtlIshlinskii`, exact to rounding;
    :meth:`inverse_state` maps a state of this model to the state of the
    inverse that sits at the same point of the same history.

    Examples
    --------
    >>> import numpy as np
    >>> model = PrandtlIshlinskii(np.array([0.0, 20.0]), np.array([1.0, 0.5]))
    >>> v = np.array([0.0, 40.0, 30.0])
    >>> y = model.apply(v)          # up to 40: 40 + 0.5 * 20; back 10 on the linear part
    >>> y.tolist()
    [0.0, 50.0, 40.0]
    >>> inv = model.inverse()
    >>> np.allclose(inv.apply(y, state=model.inverse_state()), v)
    True
    """

    thresholds: np.ndarray
    weights: np.ndarray
    offset: float = 0.0
    input_offset: float = 0.0

    def __post_init__(self) -> None:
        r = as_finite_1d("thresholds", self.thresholds, error=ParameterError)
        w = as_finite_1d("weights", self.weights, min_length=0, error=ParameterError)
        if w.shape != r.shape:
            raise ParameterError(
                f"weights must have the shape of thresholds {r.shape}, got {w.shape}"
            )
        if r[0] != 0.0:
            raise ParameterError(
                f"thresholds[0] must be 0 (the linear term), got {float(r[0])!r}"
            )
        check_strictly_increasing("thresholds", r)
        object.__setattr__(self, "thresholds", frozen_array(r))
        object.__setattr__(self, "weights", frozen_array(w))
        object.__setattr__(self, "offset", check_finite("offset", self.offset))
        object.__setattr__(self, "input_offset", check_finite("input_offset",
                                                              self.input_offset))

    def chain_arrays(self) -> ChainArrays:
        """Arrays of the compiled chain (no dead-zone parts)."""
        e = empty()
        return ChainArrays(self.input_offset, e, e, self.thresholds, self.weights, e, e,
                           self.offset)

    @property
    def slope(self) -> float:
        """Slope of a long monotone branch, ``sum_i w_i`` (output per input unit)."""
        return float(np.sum(self.weights))

    def inverse(self) -> PrandtlIshlinskii:
        """The exact inverse, a :class:`PrandtlIshlinskii` from output to input.

        Raises
        ------
        ParameterError
            If ``w_0 <= 0`` or a partial sum of the weights is ``<= 0``
            (the message names the index).
        """
        r_inv, w_inv = kuhnen_inverse(self.thresholds, self.weights)
        # v - c_in = P^{-1}[y - c]: the inverse takes the output offset off its input and
        # gives the input offset back, so its plays see the same signal as the model's
        # (Kuhnen's state map relates them, with no shift: the relaxed states match)
        return PrandtlIshlinskii(r_inv, w_inv, offset=self.input_offset,
                                 input_offset=self.offset)

    def inverse_state(self, state: np.ndarray | None = None) -> np.ndarray:
        """State of :meth:`inverse` matching ``state`` of this model.

        If this model, from ``state``, maps ``v`` to ``y``, then the inverse
        from ``inverse_state(state)`` maps ``y`` back to ``v`` (and the map
        applied to the inverse gives ``state`` back).
        """
        z = self._check_state(state)
        check_invertible(self.weights)
        return kuhnen_state_map(self.weights, z)

    def __repr__(self) -> str:
        return (
            f"PrandtlIshlinskii(n_operators={self.n_operators}, "
            f"thresholds=[{self.thresholds[0]:.4g} .. {self.thresholds[-1]:.4g}], "
            f"slope={self.slope:.4g}, offset={self.offset:.4g}"
            + (f", input_offset={self.input_offset:.4g})" if self.input_offset else ")")
        )


