"""Build of piezodob's C engine (everything else is in pyproject.toml).

Plain setuptools extensions over the CPython C API, arrays through the buffer protocol
(``src/piezodob/_c/include/pzd_py.h``): setuptools is already the build backend, so
the engine adds no dependency (cffi would be one at run time, meson-python a second
build backend with ninja), and a call costs what a C function call from Python costs.

Each ``src/piezodob/_c/mod_<name>.c`` is one extension module ``piezodob._c._<name>``;
the C files of ``src/piezodob/_c/<name>/`` (if the directory exists) are linked into it.
``PZD_ONLY=name1,name2`` builds only those modules (for working on one of them).

A machine without a working C compiler gets one clear error at install, not a
traceback from deep inside setuptools.
"""

from __future__ import annotations

import os
import runpy
import sys
from glob import glob
from pathlib import Path

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

C_DIR = Path("src/piezodob/_c")
#: C99, optimised, no contraction of a*b+c into a fused multiply-add (the same rounding
#: on every machine and in the exported code), no errno from libm (C's sqrt is then the
#: instruction, as numpy's)
CFLAGS = ["-std=c99", "-O2", "-ffp-contract=off", "-fno-math-errno", "-Wall", "-Wextra",
          "-Wno-unused-parameter", "-Wno-missing-field-initializers"]
_NO_COMPILER = (
    "piezodob: building its C engine failed: {err}\n"
    "piezodob needs a C99 compiler (gcc or clang) at install time. Install one "
    "(Debian/Ubuntu: `apt install gcc`, Fedora: `dnf install gcc`, macOS: "
    "`xcode-select --install`, Windows: the Microsoft C++ Build Tools) and the Python "
    "headers (Debian/Ubuntu: `apt install python3-dev`), then run the install again."
)


def _extensions() -> list[Extension]:
    only = {n for n in os.environ.get("PZD_ONLY", "").split(",") if n}
    # the sources' hash, compiled into every module (_core reports it; the import
    # checks it against the installed sources: src/piezodob/_c/_sources.py); every
    # module depends on every source, so that an edit rebuilds them all with the new hash
    sources_mod = runpy.run_path(str(C_DIR / "_sources.py"))
    digest = sources_mod["source_hash"](C_DIR)
    all_sources = [str(p) for p in sources_mod["c_sources"](C_DIR)]
    exts = []
    for mod in sorted(C_DIR.glob("mod_*.c")):
        name = mod.stem[len("mod_"):]
        if only and name not in only:
            continue
        sources = [str(mod), *sorted(glob(str(C_DIR / name / "*.c")))]
        exts.append(Extension(f"piezodob._c._{name}", sources=sources,
                              include_dirs=[str(C_DIR / "include"), str(C_DIR)],
                              define_macros=[("PZD_SOURCE_HASH", f'"{digest}"')],
                              extra_compile_args=CFLAGS if os.name != "nt" else ["/O2"],
                              depends=all_sources))
    return exts


class BuildExt(build_ext):
    """``build_ext`` with one clear message when there is no working C compiler."""

    def run(self) -> None:
        try:
            super().run()
        except Exception as err:  # setuptools' compiler errors have no common base
            if "PZD_DEBUG_BUILD" in os.environ:
                raise
            lines = str(err).strip().splitlines()
            sys.exit(_NO_COMPILER.format(err=lines[-1] if lines else repr(err)))

    def build_extension(self, ext: Extension) -> None:
        try:
            super().build_extension(ext)
        except Exception as err:
            if "PZD_DEBUG_BUILD" in os.environ:
                raise
            sys.exit(_NO_COMPILER.format(err=f"{ext.name}: {str(err).strip()}"))


setup(ext_modules=_extensions(), cmdclass={"build_ext": BuildExt})
