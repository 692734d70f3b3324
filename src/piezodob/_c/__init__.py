"""The C99 engine: every hot kernel written once, built at install.

The sources live in this package (so that ``export-c`` ships the very files the
simulator runs):

``include/pzd_common.h``
    ``PZD_REAL`` (``double`` here; ``float`` in a single-precision export), literals
    (``PZD_K``), min/max with Python's semantics.
``include/pzd_layouts.h``
    Generated from the declared layouts (:class:`piezodob.layout.Layout`) and the
    package's kind and code constants by :mod:`piezodob._c.gen`; never edited by hand
    (a test checks that it is current).
``include/pzd_py.h``
    The CPython side of the extension modules: array arguments through the buffer
    protocol, checked once per call (type, shape, contiguity, writability).
``mod_<name>.c`` and ``<name>/*.c``
    One extension module ``piezodob._c._<name>`` per ``mod_<name>.c``; the C files of
    the directory ``<name>/`` (if any) are linked into it (setup.py).

Build flags (setup.py): C99, ``-O2`` and ``-ffp-contract=off`` (no fused multiply-add:
the same rounding on every machine, and the same as the exported code compiled
without it).
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["include_dir", "source_dir"]


def source_dir() -> Path:
    """The directory of the engine's C sources (installed with the package)."""
    return Path(__file__).resolve().parent


def include_dir() -> Path:
    """The directory of the engine's C headers."""
    return source_dir() / "include"
