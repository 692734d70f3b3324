"""piezodob: precision motion control of piezoelectric micropositioners.

Layers (a lower layer never imports a higher one):

``hysteresis``
    Play operator, Prandtl–Ishlinskii models and their exact inverses,
    identification, the "true" actuator hysteresis used in simulation, creep.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("piezodob")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
