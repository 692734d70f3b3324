"""Sensor (noise, ADC) and DAC/amplifier models of the sampled-data loop.

Both quantize onto a uniform grid of ``2**bits`` codes spanning ``[lo, hi]``
(``lsb = (hi - lo) / (2**bits - 1)``, code 0 at ``lo`` and the last code at
``hi``) and clip outside it: an ADC saturates at the ends of its range and the
amplifier at its voltage limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from piezodob._c import _piezo as _cpiezo
from piezodob._validation import check_finite, check_in_range, check_int
from piezodob.errors import ParameterError
from piezodob.layout import Layout

__all__ = ["DAC", "MAX_BITS", "MAX_NOISE_RMS", "QUANTIZER", "Q_HI", "Q_LO", "Q_LSB", "Sensor",
           "quantize"]

#: largest ADC/DAC resolution accepted (``2**bits`` must stay a sane float grid)
MAX_BITS = 64
#: largest sensor noise RMS [m] (1 m: far beyond any piezo bench, the scenarios' limit)
MAX_NOISE_RMS = 1.0
#: The array a quantizer (ADC or DAC) is given to the kernels as: its range and its
#: step (0: no rounding); :meth:`Sensor.array`, :meth:`DAC.array`.
QUANTIZER = Layout("quantizer", ["lo", "hi", "lsb"])
Q_LO, Q_HI, Q_LSB = QUANTIZER.indices("lo", "hi", "lsb")


def quantize(x: float, p: np.ndarray) -> float:
    """Clip ``x`` to ``[lo, hi]`` and round it to the grid of step ``lsb`` (no rounding
    when ``lsb == 0``); ``p`` is a :data:`QUANTIZER` block (float64, C-contiguous).

    Runs the C ``pzd_quantize`` (``pzd_sample.h``), the ADC and DAC of the simulation
    loop: ``x = lo + floor((x - lo) / lsb + 0.5) * lsb``, clipped to ``hi`` again.
    """
    return _cpiezo.quantize(x, p)


def _grid(name: str, lo: float, hi: float, bits: int | None) -> np.ndarray:
    if not lo < hi:
        raise ParameterError(f"{name} range must have lo < hi, got lo={lo!r}, hi={hi!r}")
    lsb = 0.0
    if bits is not None:
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ParameterError(f"{name} with bits={bits} needs a finite range, got [{lo}, {hi}]")
        lsb = (hi - lo) / (2**bits - 1)
        if not 0.0 < lsb < math.inf:
            raise ParameterError(
                f"{name} range [{lo!r}, {hi!r}] with bits={bits} gives a quantization step "
                f"of {lsb!r}; it must be finite and > 0"
            )
    out = np.empty(QUANTIZER.size)
    out[Q_LO] = lo
    out[Q_HI] = hi
    out[Q_LSB] = lsb
    return out


@dataclass(frozen=True)
class Sensor:
    """Position sensor: additive Gaussian noise, then an ADC.

    Parameters
    ----------
    noise_rms : float, default 1e-9
        Standard deviation of the white measurement noise [m] (1 nm RMS at 1 kHz,
        a capacitive sensor), at most :data:`MAX_NOISE_RMS` (1 m).
    bits : int or None, default 16
        ADC resolution; ``None`` for no quantization.
    lo, hi : float
        ADC range [m]; default -50…400 µm, covering the whole open-loop travel of
        the default stage (-38…383 µm over -20…120 V), so 16 bits give a 6.9 nm step.
    """

    noise_rms: float = 1e-9
    bits: int | None = 16
    lo: float = -50e-6
    hi: float = 400e-6

    def __post_init__(self) -> None:
        object.__setattr__(self, "noise_rms", check_in_range("noise_rms", self.noise_rms,
                                                             0.0, MAX_NOISE_RMS))
        if self.bits is not None:
            object.__setattr__(self, "bits", check_int("sensor bits", self.bits, minimum=1,
                                                       maximum=MAX_BITS))
        for name in ("lo", "hi"):
            v = getattr(self, name)
            if isinstance(v, float) and math.isinf(v):
                continue
            object.__setattr__(self, name, check_finite(f"sensor {name}", v))
        _grid("sensor", self.lo, self.hi, self.bits)

    @classmethod
    def ideal(cls) -> Sensor:
        """No noise, no quantization, unlimited range."""
        return cls(noise_rms=0.0, bits=None, lo=-math.inf, hi=math.inf)

    @property
    def lsb(self) -> float:
        """Quantization step [m] (0 without quantization)."""
        return float(self.array()[Q_LSB])

    def array(self) -> np.ndarray:
        """``[lo, hi, lsb]`` for :func:`quantize`."""
        return _grid("sensor", self.lo, self.hi, self.bits)


@dataclass(frozen=True)
class DAC:
    """DAC and amplifier: saturation to the amplifier limits, then quantization.

    Parameters
    ----------
    bits : int or None, default 16
        DAC resolution over the amplifier range; ``None`` for none.
    lo, hi : float or None
        Amplifier limits [V]; ``None`` takes the plant's (-20…120 V for the piezo).
    """

    bits: int | None = 16
    lo: float | None = None
    hi: float | None = None

    def __post_init__(self) -> None:
        if self.bits is not None:
            object.__setattr__(self, "bits", check_int("DAC bits", self.bits, minimum=1,
                                                       maximum=MAX_BITS))
        for name in ("lo", "hi"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, float) and math.isinf(v)):
                object.__setattr__(self, name, check_finite(f"DAC {name}", v))
        if self.lo is not None and self.hi is not None:
            _grid("DAC", self.lo, self.hi, self.bits)

    @classmethod
    def ideal(cls) -> DAC:
        """No quantization and no saturation."""
        return cls(bits=None, lo=-math.inf, hi=math.inf)

    def array(self, lo: float, hi: float) -> np.ndarray:
        """``[lo, hi, lsb]`` with the plant limits filling unset ends."""
        return self.grid(lo if self.lo is None else self.lo, hi if self.hi is None else self.hi)

    def grid(self, lo: float, hi: float) -> np.ndarray:
        """The :data:`QUANTIZER` block of this DAC's resolution over exactly ``[lo, hi]``.

        Parameters
        ----------
        lo, hi : float
            The range [V].

        Returns
        -------
        numpy.ndarray
            ``[lo, hi, lsb]`` (``lsb = 0`` without a resolution).

        Raises
        ------
        ParameterError
            For ``lo >= hi``, an infinite end with a resolution, or a step
            ``(hi - lo) / (2**bits - 1)`` that is not finite and > 0.
        """
        return _grid("DAC", lo, hi, self.bits)
