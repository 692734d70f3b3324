"""Modified (asymmetric) Prandtl–Ishlinskii model of Kuhnen and its exact inverse.

The model is a classical play sum followed by a static dead-zone superposition
(:class:`~piezodob.hysteresis.deadzone.DeadZone`),

.. math:: y = c + S\\Bigl[\\sum_i w_i F_{r_i}[v]\\Bigr].

The dead-zone part bends the loop differently towards its top and bottom, so
the model reproduces the asymmetric, saturating loops of real piezo stacks,
which the classical PI (odd-symmetric about the loop centre by construction)
cannot.  Because each part is invertible on its own, the inverse is the
reversed chain

.. math:: v = P^{-1}\\bigl[S^{-1}[y - c]\\bigr],

which is :class:`InverseModifiedPI`; the inverse of that is a
:class:`ModifiedPI` again.  Why this model rather than the generalized PI with
envelope functions is argued in ``docs/theory.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from piezodob._validation import check_finite
from piezodob.hysteresis.base import ChainArrays, PlayHysteresis, empty
from piezodob.hysteresis.deadzone import DeadZone
from piezodob.hysteresis.pi import (
    PrandtlIshlinskii,
    check_invertible,
    kuhnen_inverse,
    kuhnen_state_map,
)

__all__ = ["InverseModifiedPI", "ModifiedPI"]


@dataclass(frozen=True, eq=False)
class _PlayDeadZoneParams(PlayHysteresis):
    """Fields and validation shared by the modified PI model and its inverse."""

    thresholds: np.ndarray
    weights: np.ndarray
    dz_thresholds: np.ndarray
    dz_weights: np.ndarray
    offset: float = 0.0
    _play: PrandtlIshlinskii = field(init=False, repr=False)
    _deadzone: DeadZone = field(init=False, repr=False)

    def __post_init__(self) -> None:
        play = PrandtlIshlinskii(self.thresholds, self.weights)
        dz = DeadZone(self.dz_thresholds, self.dz_weights)
        object.__setattr__(self, "thresholds", play.thresholds)
        object.__setattr__(self, "weights", play.weights)
        object.__setattr__(self, "dz_thresholds", dz.thresholds)
        object.__setattr__(self, "dz_weights", dz.weights)
        object.__setattr__(self, "offset", check_finite("offset", self.offset))
        object.__setattr__(self, "_play", play)
        object.__setattr__(self, "_deadzone", dz)

    @property
    def deadzone(self) -> DeadZone:
        """The static dead-zone part."""
        return self._deadzone

    def _inverse_parts(self) -> tuple[np.ndarray, np.ndarray, DeadZone]:
        r_inv, w_inv = kuhnen_inverse(self.thresholds, self.weights)
        return r_inv, w_inv, self._deadzone.inverse()

    def inverse_state(self, state: np.ndarray | None = None) -> np.ndarray:
        """State of :meth:`inverse` that matches ``state`` of this model.

        The dead-zone parts are static, so only the play states map
        (``z'_i = W_i z_i + sum_{j>i} w_j z_j``) and the offset does not shift them.
        """
        z = self._check_state(state)
        check_invertible(self.weights)
        return kuhnen_state_map(self.weights, z)


@dataclass(frozen=True, eq=False)
class ModifiedPI(_PlayDeadZoneParams):
    """Modified PI model ``y = offset + S[sum_i w_i F_{r_i}[v]]``.

    Parameters
    ----------
    thresholds : array_like, shape (n,)
        Play thresholds ``0 = r_0 < r_1 < ...`` (input unit).
    weights : array_like, shape (n,)
        Play weights.
    dz_thresholds, dz_weights : array_like, shape (m,)
        The dead-zone superposition ``S`` (see :class:`DeadZone`); its
        thresholds are in the unit of the play sum ``sum_i w_i F_{r_i}[v]``,
        which is the output unit.
    offset : float, default 0.0
        Output offset.
    """

    def chain_arrays(self) -> ChainArrays:
        """Arrays of the compiled chain: plays, then the dead zone, then the offset."""
        e = empty()
        return ChainArrays(
            0.0, e, e, self.thresholds, self.weights, self.dz_thresholds, self.dz_weights,
            self.offset,
        )

    def inverse(self) -> InverseModifiedPI:
        """The exact inverse ``v = P^{-1}[S^{-1}[y - offset]]``."""
        r_inv, w_inv, dz_inv = self._inverse_parts()
        return InverseModifiedPI(r_inv, w_inv, dz_inv.thresholds, dz_inv.weights, self.offset)


@dataclass(frozen=True, eq=False)
class InverseModifiedPI(_PlayDeadZoneParams):
    """Inverse modified PI ``v = sum_i w_i F_{r_i}[S[y - offset]]``.

    Same fields as :class:`ModifiedPI`; here ``offset`` is subtracted from the
    input, the dead zone acts first and the play sum last.  Usually obtained
    from :meth:`ModifiedPI.inverse`.

    Parameters
    ----------
    thresholds, weights : array_like, shape (n,)
        The play operators' thresholds and weights (output of the dead zone to ``v``).
    dz_thresholds, dz_weights : array_like
        The dead-zone operator's thresholds and weights (one threshold is 0).
    offset : float, default 0.0
        Subtracted from the input ``y`` first.
    """

    def chain_arrays(self) -> ChainArrays:
        """Arrays of the compiled chain: offset, then the dead zone, then plays."""
        e = empty()
        return ChainArrays(
            self.offset, self.dz_thresholds, self.dz_weights, self.thresholds, self.weights,
            e, e, 0.0,
        )

    def inverse(self) -> ModifiedPI:
        """The exact inverse, a :class:`ModifiedPI`."""
        r_inv, w_inv, dz_inv = self._inverse_parts()
        return ModifiedPI(r_inv, w_inv, dz_inv.thresholds, dz_inv.weights, self.offset)
