"""piezodob: precision motion control of piezoelectric micropositioners.

Layers (a lower layer never imports a higher one):

``hysteresis``
    Play operator, Prandtl–Ishlinskii models and their exact inverses,
    identification, the "true" actuator hysteresis used in simulation, creep.

The hot kernels of every layer are one C99 engine (:mod:`piezodob._c`), built when the
package is installed.
"""

from importlib.metadata import PackageNotFoundError, version

try:  # the C engine: built by `python -m pip install -e .` (or any install)
    from piezodob._c import _core as _engine
except ImportError as _err:  # pragma: no cover - a source tree without its build
    raise ImportError(
        f"piezodob's C engine is not built in {__path__[0]} ({_err}): install the package "
        "with `python -m pip install -e .` (needs a C compiler), or rebuild it in place "
        "with `python setup.py build_ext --inplace`") from None

from piezodob._c import _sources as _csources

if _engine.source_hash() != _csources.source_hash(_csources.Path(__path__[0]) / "_c"):
    raise ImportError(  # the extension modules were built from other C sources
        f"piezodob's C engine in {__path__[0]} was built from other C sources than the ones "
        "installed beside it (a header or module edited without a rebuild): rebuild it with "
        "`python setup.py build_ext --inplace` (or `python -m pip install -e .`)")

try:
    __version__ = version("piezodob")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
