"""The engine's C sources and their hash (standard library only: ``setup.py`` runs this
file by path at build time, and :mod:`piezodob` at import, so both hash the same files
the same way).

The build compiles the hash into ``piezodob._c._core`` (``_core.source_hash()``); an
import whose installed sources hash otherwise means the extension modules were built
from other sources (a header edited without a rebuild) and refuses to run them, as
numba's source-stamped cache once refused stale kernels.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

__all__ = ["c_sources", "source_hash"]


def c_sources(c_dir: Path) -> list[Path]:
    """Every C source of the engine under ``c_dir`` (``src/piezodob/_c``), sorted: the
    headers of ``include/``, the ``mod_*.c`` files and the C files of their
    directories."""
    files = [*c_dir.glob("include/*.h"), *c_dir.glob("mod_*.c"), *c_dir.glob("*/*.c")]
    return sorted(set(files), key=lambda p: p.relative_to(c_dir).as_posix())


def source_hash(c_dir: Path) -> str:
    """SHA-256 over the names and bytes of :func:`c_sources` (hex, 16 digits)."""
    h = hashlib.sha256()
    for path in c_sources(c_dir):
        h.update(path.relative_to(c_dir).as_posix().encode())
        h.update(b"\0")
        h.update(path.read_bytes())
        h.update(b"\0")
    return h.hexdigest()[:16]
