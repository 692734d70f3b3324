"""One-sided dead-zone superposition: the static part of the modified PI model.

``S[x] = sum_i g_i D_{d_i}(x)`` with thresholds ``d_{-q} < ... < d_{-1} < d_0 = 0
< d_1 < ... < d_p`` and

* ``D_0(x) = x`` (the linear term),
* ``D_d(x) = max(x - d, 0)`` for ``d > 0``,
* ``D_d(x) = min(x - d, 0)`` for ``d < 0``.

``S`` is piecewise linear through the origin; on the segment between
``d_i`` and ``d_{i+1}`` (``i >= 0``) its slope is ``g_0 + ... + g_i``, and
symmetrically on the negative side.  It is strictly increasing, hence
invertible, exactly when ``g_0 > 0`` and every partial sum outward from zero
is ``> 0``; its inverse is a dead-zone superposition of the same kind, given
on each side by the same formulas as the PI inverse
(:func:`~piezodob.hysteresis.pi.kuhnen_inverse`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from piezodob._validation import as_finite_1d, check_strictly_increasing
from piezodob.errors import ParameterError
from piezodob.hysteresis.base import frozen_array
from piezodob.hysteresis.pi import kuhnen_inverse

__all__ = ["DeadZone"]


@dataclass(frozen=True, eq=False)
class DeadZone:
    """Static, strictly increasing dead-zone superposition operator.

    Parameters
    ----------
    thresholds : array_like, shape (m,)
        Strictly increasing, containing exactly one ``0`` (the linear term).
    weights : array_like, shape (m,)
        ``g_i``; the weight of the zero threshold and each partial sum outward
        from it must be ``> 0`` (so that the operator is invertible).
    """

    thresholds: np.ndarray
    weights: np.ndarray

    def __post_init__(self) -> None:
        d = as_finite_1d("dead-zone thresholds", self.thresholds, error=ParameterError)
        g = as_finite_1d("dead-zone weights", self.weights, min_length=0, error=ParameterError)
        if g.shape != d.shape:
            raise ParameterError(
                f"dead-zone weights must have the shape of thresholds {d.shape}, got {g.shape}"
            )
        check_strictly_increasing("dead-zone thresholds", d)
        zeros = np.flatnonzero(d == 0.0)
        if zeros.size != 1:
            raise ParameterError(
                "dead-zone thresholds must contain exactly one 0 (the linear term), "
                f"got {zeros.size}"
            )
        object.__setattr__(self, "thresholds", frozen_array(d))
        object.__setattr__(self, "weights", frozen_array(g))
        self._sides()  # validates invertibility, names the offending index

    @property
    def zero_index(self) -> int:
        """Index of the zero threshold in :attr:`thresholds`."""
        return int(np.flatnonzero(self.thresholds == 0.0)[0])

    def _sides(self) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
        """(distances, weights) outward from zero, positive side then negative side,
        each starting with the zero threshold; validated for invertibility."""
        i0 = self.zero_index
        pos = (self.thresholds[i0:], self.weights[i0:])
        neg = (-self.thresholds[i0::-1], self.weights[i0::-1])
        for side, (_dist, g) in (("positive", pos), ("negative", neg)):
            partial = np.cumsum(g)
            bad = partial <= 0.0
            if bad.any():
                k = int(np.argmax(bad))
                idx = i0 + k if side == "positive" else i0 - k
                raise ParameterError(
                    f"dead-zone weights: the slope on the {side} side up to index {idx} "
                    f"is {float(partial[k])!r}; every slope must be > 0 (strictly increasing)"
                )
        return pos, neg

    def __call__(self, x: np.ndarray | float) -> np.ndarray:
        """Evaluate the operator (vectorised)."""
        xa = np.asarray(x, dtype=np.float64)
        y = np.zeros_like(xa)
        for di, gi in zip(self.thresholds, self.weights, strict=True):
            if di > 0:
                y += gi * np.maximum(xa - di, 0.0)
            elif di < 0:
                y += gi * np.minimum(xa - di, 0.0)
            else:
                y += gi * xa
        return y

    def inverse(self) -> DeadZone:
        """The exact inverse, again a :class:`DeadZone`."""
        (pd, pg), (nd, ng) = self._sides()
        pd_inv, pg_inv = kuhnen_inverse(pd, pg, "dead-zone weights")
        nd_inv, ng_inv = kuhnen_inverse(nd, ng, "dead-zone weights")
        d = np.concatenate([-nd_inv[:0:-1], pd_inv])
        g = np.concatenate([ng_inv[:0:-1], pg_inv])
        return DeadZone(d, g)

    def __repr__(self) -> str:
        return f"DeadZone(thresholds={self.thresholds.tolist()}, weights={self.weights.tolist()})"
