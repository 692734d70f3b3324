"""piezodob: precision motion control of piezoelectric micropositioners.

Layers (a lower layer never imports a higher one):

``hysteresis``
    Play operator, Prandtl–Ishlinskii models and their exact inverses,
    identification, the "true" actuator hysteresis used in simulation, creep.
"""

from importlib.metadata import PackageNotFoundError, version

from piezodob._numba_cache import install as _install_numba_cache

# Before any kernel module is imported (importing any submodule runs this file
# first): stamp the numba cache of every package kernel with a hash of all the
# package's sources, so no kernel compiled against old constants is ever loaded.
_install_numba_cache()

try:
    __version__ = version("piezodob")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
