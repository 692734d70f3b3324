"""Numba on-disk cache locator that never serves kernels built from old sources.

Why this exists
---------------
The package's compiled kernels use ``@numba.njit(cache=True)``.  Numba stamps
the cache index of a function with a fingerprint of *the function's own source
file only* (its modification time and size in older releases, a hash of
its contents in numba 0.68).  Numba treats module-level globals as
compile-time constants and inlines or links the machine code of the other
kernels a kernel calls.  So when a kernel in module ``B`` reads a constant such as a layout slot
``P_M = 3`` from module ``A``, or calls a kernel defined in ``A``, and only
``A`` changes, ``B``'s index still matches ``B``'s unchanged source and numba
loads the old machine code, with the old constant baked in, without any
warning.

What this module guarantees
---------------------------
:func:`install` puts :class:`PiezodobCacheLocator` at the front of numba's
list of cache locators.  For every cached function whose source file lies
inside the installed ``piezodob`` package directory the locator stamps the
cache index with a SHA-256 hash over the relative paths and the bytes of
*all* ``*.py`` files of the package (:func:`package_source_hash`).  Numba
compares the stamp stored in an index file with the locator's current stamp
when it loads the index and discards the whole index (every signature of that
function) when they differ.  Therefore, when any source file of the package
changes, every cached kernel of the package is recompiled the next time it is
used; a cached kernel is only loaded if it was compiled from exactly the
current package sources (and the same numba version, which numba checks
itself).  The index *key* inside a fresh index is numba's usual one (the
signature, the target machine and hashes of the function's bytecode and
closure variables), which is stable across processes, so an unchanged
package still gets cache hits in new processes.

Functions defined outside the package directory are not touched:
:meth:`PiezodobCacheLocator.from_function` returns ``None`` for them, and
numba goes on to its own locators.

Where the cache goes, first writable location wins:

1. ``NUMBA_CACHE_DIR`` (``numba.config.CACHE_DIR``) if set, like numba's
   user-provided locator;
2. the ``__pycache__`` directory next to the source file, like numba's
   in-tree locator;
3. a user-wide directory, ``$XDG_CACHE_HOME/piezodob/numba`` or
   ``~/.cache/piezodob/numba`` on Linux (the platform's user cache directory
   elsewhere);
4. ``<tempdir>/piezodob-numba-<uid>``, created with mode ``0o700`` and used
   only if it is a real directory owned by the current user that nobody else
   can write to; otherwise a fresh private ``tempfile.mkdtemp()`` directory
   for this process.

So a read-only install with an unwritable home directory still works.  If not
even the temporary directory is writable, a :class:`RuntimeError` is raised
when a cached kernel is defined -- the same situation in which numba itself
raises "no locator available" -- rather than handing the function to numba's
own locators, whose per-file stamp could serve stale code.

Switches
--------
``PIEZODOB_NUMBA_PLAIN_CACHE=1`` (also ``true``, ``yes``, ``on``), read when
``piezodob`` is first imported, makes :func:`install` do nothing, so numba's
plain caching is used.  It exists for debugging and for the test that shows
the stale-cache problem this module fixes.

If ``NUMBA_CACHE_LOCATOR_CLASSES`` is set, numba ignores its default locator
list (and so this locator) unless the variable names
``piezodob._numba_cache.PiezodobCacheLocator``; :func:`install` warns in that
case.

Fragility
---------
This relies on numba's internal ``numba.core.caching`` module: the class
attribute ``_locator_classes`` of the cache implementation base class
(``CacheImpl`` in numba 0.68, ``_CacheImpl`` in older releases), and the base
classes ``_CacheLocator`` and ``_SourceFileBackedLocatorMixin``.  Both
spellings are looked up; if numba's layout changes beyond that, importing
``piezodob`` raises :class:`RuntimeError` instead of silently leaving the
stale-cache problem in place.  Verified against numba 0.68.1.
"""

from __future__ import annotations

import functools
import hashlib
import os
import stat
import tempfile
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import numba
from numba.core import caching as _caching
from numba.core import config as _numba_config

__all__ = [
    "PLAIN_CACHE_ENV",
    "PiezodobCacheLocator",
    "install",
    "is_installed",
    "is_package_source",
    "package_source_hash",
]

#: Environment variable that disables :func:`install` when set to a true value.
PLAIN_CACHE_ENV = "PIEZODOB_NUMBA_PLAIN_CACHE"

_TRUE_VALUES = frozenset({"1", "true", "yes", "on"})

#: The installed package directory whose ``*.py`` files are hashed.
_PACKAGE_DIR = Path(__file__).resolve().parent

#: Tag stored next to the hash in the index stamp (any picklable object works).
_STAMP_TAG = "piezodob-package-sources-sha256"

_private_tmp_dir: str | None = None


def _numba_attr(module: ModuleType, *names: str) -> Any:
    """Return the first attribute of ``module`` found among ``names``.

    Parameters
    ----------
    module : module
        ``numba.core.caching``.
    *names : str
        Candidate attribute names, newest spelling first.

    Returns
    -------
    object
        The attribute.

    Raises
    ------
    RuntimeError
        If none of the names exists (an unsupported numba version).
    """
    for name in names:
        obj = getattr(module, name, None)
        if obj is not None:
            return obj
    raise RuntimeError(
        f"piezodob cannot install its numba cache locator: numba {numba.__version__} "
        f"has none of {module.__name__}.{'/'.join(names)}"
    )


_SourceFileBackedLocatorMixin: Any = _numba_attr(_caching, "_SourceFileBackedLocatorMixin")
_CacheLocator: Any = _numba_attr(_caching, "_CacheLocator")
_CacheImpl = _numba_attr(_caching, "CacheImpl", "_CacheImpl")


@functools.cache
def package_source_hash() -> str:
    """SHA-256 over the relative paths and contents of the package's ``*.py`` files.

    Computed once per process, on first use.  Files are taken in sorted order
    of their POSIX relative paths; each contributes its path, its length and
    its bytes, so editing, renaming, adding or removing a file changes the
    hash.

    Returns
    -------
    str
        Hexadecimal digest.
    """
    entries = []
    for path in _PACKAGE_DIR.rglob("*.py"):
        rel = path.relative_to(_PACKAGE_DIR)
        if "__pycache__" in rel.parts:
            continue
        entries.append((rel.as_posix(), path))
    digest = hashlib.sha256()
    for rel_name, path in sorted(entries):
        try:
            data = path.read_bytes()
        except OSError:
            # Vanished or unreadable: such a module cannot be imported either.
            data = b"\0<unreadable>"
        name = rel_name.encode("utf-8", "surrogateescape")
        digest.update(len(name).to_bytes(8, "little"))
        digest.update(name)
        digest.update(len(data).to_bytes(8, "little"))
        digest.update(data)
    return digest.hexdigest()


def is_package_source(py_file: str) -> bool:
    """Whether ``py_file`` is an existing file inside the installed package.

    Parameters
    ----------
    py_file : str
        Source file of a function, as reported by :func:`inspect.getfile`.

    Returns
    -------
    bool
        ``True`` if the file exists and lies under the package directory.
    """
    if not py_file or not os.path.isfile(py_file):
        return False
    return Path(os.path.realpath(py_file)).is_relative_to(_PACKAGE_DIR)


def _user_tag() -> str:
    """A per-user name component for the shared temporary directory.

    Returns
    -------
    str
        The effective uid on POSIX, otherwise the login name.
    """
    geteuid = getattr(os, "geteuid", None)
    if geteuid is not None:
        return str(geteuid())
    try:  # pragma: no cover - non-POSIX
        import getpass

        return getpass.getuser()
    except Exception:  # pragma: no cover - exotic platforms
        return "user"


def _is_private_dir(path: str) -> bool:
    """Whether ``path`` is a real directory of ours that nobody else can write.

    Parameters
    ----------
    path : str
        Directory to check.

    Returns
    -------
    bool
        ``True`` if it is safe to load cached machine code from ``path``.
    """
    try:
        st = os.lstat(path)
    except OSError:
        return False
    if not stat.S_ISDIR(st.st_mode):
        return False
    geteuid = getattr(os, "geteuid", None)
    if geteuid is None:  # pragma: no cover - Windows: no POSIX ownership
        return True
    return st.st_uid == geteuid() and not st.st_mode & (stat.S_IWGRP | stat.S_IWOTH)


def _temp_cache_root() -> str:
    """The temporary-directory fallback cache root.

    Returns
    -------
    str
        ``<tempdir>/piezodob-numba-<uid>`` if it is (or can be made) a private
        directory of the current user, else a private per-process
        :func:`tempfile.mkdtemp` directory.

    Raises
    ------
    OSError
        If no directory can be created in the temporary directory.
    """
    global _private_tmp_dir
    shared = os.path.join(tempfile.gettempdir(), f"piezodob-numba-{_user_tag()}")
    try:
        os.makedirs(shared, mode=0o700, exist_ok=True)
    except OSError:
        pass
    if _is_private_dir(shared):
        return shared
    # Someone else's directory, a symlink or a plain file: never load code from it.
    if _private_tmp_dir is None or not os.path.isdir(_private_tmp_dir):
        _private_tmp_dir = tempfile.mkdtemp(prefix="piezodob-numba-")
    return _private_tmp_dir


def _user_wide_cache_root() -> str:
    """The user-wide cache root, ``<user cache dir>/piezodob/numba``.

    Returns
    -------
    str
        Directory path (not created): ``$XDG_CACHE_HOME/piezodob/numba`` or
        ``~/.cache/piezodob/numba`` on Linux, the platform's user cache
        directory elsewhere.
    """
    try:
        from numba.misc.appdirs import AppDirs

        base = AppDirs(appname="piezodob", appauthor=False).user_cache_dir
    except Exception:  # pragma: no cover - numba without its vendored appdirs
        xdg = os.environ.get("XDG_CACHE_HOME", "")
        root = xdg if os.path.isabs(xdg) else os.path.join(os.path.expanduser("~"), ".cache")
        base = os.path.join(root, "piezodob")
    return os.path.join(base, "numba")


class PiezodobCacheLocator(_SourceFileBackedLocatorMixin, _CacheLocator):
    """Cache locator for the package's kernels, stamped with the package hash.

    The disambiguator (the function's first line number) and the cache
    sub-path naming come from numba's base classes; the stamp and the choice
    of directory are this class's.

    Parameters
    ----------
    py_func : callable
        The Python function being compiled.
    py_file : str
        Its source file.
    cache_path : str
        Directory holding the function's index and data files.
    """

    def __init__(self, py_func: Callable[..., Any], py_file: str, cache_path: str) -> None:
        self._py_file = py_file
        self._lineno = py_func.__code__.co_firstlineno
        self._cache_path = cache_path

    def get_cache_path(self) -> str:
        """Directory the function is cached in.

        Returns
        -------
        str
            Cache directory.
        """
        return self._cache_path

    def get_source_stamp(self) -> tuple[str, str]:
        """Stamp stored in, and compared against, the function's cache index.

        Returns
        -------
        tuple of str
            ``(tag, package_source_hash())``.
        """
        return (_STAMP_TAG, package_source_hash())

    @classmethod
    def candidate_dirs(cls, py_file: str) -> Iterator[str]:
        """Candidate cache directories for ``py_file``, most preferred first.

        Later candidates are computed only when asked for, so the temporary
        fallback directory is only created when everything before it failed.

        Parameters
        ----------
        py_file : str
            Source file of the function.

        Yields
        ------
        str
            Cache directory.
        """
        subpath = cls.get_suitable_cache_subpath(py_file)
        if _numba_config.CACHE_DIR:
            yield os.path.join(_numba_config.CACHE_DIR, subpath)
        yield os.path.join(os.path.dirname(os.path.abspath(py_file)), "__pycache__")
        yield os.path.join(_user_wide_cache_root(), subpath)
        try:
            temp_root = _temp_cache_root()
        except OSError:
            return
        yield os.path.join(temp_root, subpath)

    @classmethod
    def from_function(
        cls, py_func: Callable[..., Any], py_file: str
    ) -> PiezodobCacheLocator | None:
        """Locator for ``py_func``, or ``None`` if it is not a package function.

        Parameters
        ----------
        py_func : callable
            The Python function being compiled.
        py_file : str
            Its source file.

        Returns
        -------
        PiezodobCacheLocator or None
            A locator whose cache directory is writable, or ``None`` for a
            function whose source file is not inside the package (numba then
            tries its own locators).

        Raises
        ------
        RuntimeError
            If it is a package function but no candidate directory, not even
            a temporary one, is writable.
        """
        if not is_package_source(py_file):
            return None
        tried = []
        for path in cls.candidate_dirs(py_file):
            locator = cls(py_func, py_file, path)
            try:
                locator.ensure_cache_path()
            except OSError:
                tried.append(path)
                continue
            return locator
        raise RuntimeError(
            f"cannot cache {getattr(py_func, '__qualname__', py_func)!r} from {py_file!r}: "
            f"no writable cache directory (tried {tried}); set NUMBA_CACHE_DIR to a "
            "writable directory"
        )


def _plain_cache_requested() -> bool:
    """Whether :data:`PLAIN_CACHE_ENV` asks for numba's plain caching.

    Returns
    -------
    bool
        ``True`` if the variable is set to a true value.
    """
    return os.environ.get(PLAIN_CACHE_ENV, "").strip().lower() in _TRUE_VALUES


def _locator_list() -> list[type]:
    """The mutable locator list shared by all of numba's cache implementations.

    Returns
    -------
    list of type
        ``CacheImpl._locator_classes``.

    Raises
    ------
    RuntimeError
        If numba's layout is not the expected one.
    """
    classes = getattr(_CacheImpl, "_locator_classes", None)
    if not isinstance(classes, list):
        raise RuntimeError(
            "piezodob cannot install its numba cache locator: "
            f"{_CacheImpl.__qualname__}._locator_classes is not a list "
            f"(numba {numba.__version__})"
        )
    return classes


def _is_our_class(cls: type) -> bool:
    """Whether ``cls`` is this module's locator class, or a copy from a reload.

    Parameters
    ----------
    cls : type
        A class from numba's locator list.

    Returns
    -------
    bool
        ``True`` if it was defined by this module under the same name.
    """
    return cls is PiezodobCacheLocator or (
        getattr(cls, "__module__", None) == __name__
        and getattr(cls, "__qualname__", None) == PiezodobCacheLocator.__qualname__
    )


def is_installed() -> bool:
    """Whether :class:`PiezodobCacheLocator` is first in numba's locator list.

    Returns
    -------
    bool
        ``True`` if installed.
    """
    classes = _locator_list()
    return bool(classes) and classes[0] is PiezodobCacheLocator


def install() -> bool:
    """Put :class:`PiezodobCacheLocator` first in numba's locator list.

    Idempotent: calling it again, or after reloading this module, leaves
    exactly one copy of the locator, at the front.  Does nothing (and returns
    ``False``) when :data:`PLAIN_CACHE_ENV` is set to a true value.

    Returns
    -------
    bool
        ``True`` if the locator is installed on return.

    Raises
    ------
    RuntimeError
        If the installed numba's caching internals are not the expected ones.
    """
    if _plain_cache_requested():
        return False
    classes = _locator_list()
    # In place: CacheImpl's subclasses share this very list object.
    classes[:] = [PiezodobCacheLocator, *(cls for cls in classes if not _is_our_class(cls))]
    override = getattr(_numba_config, "CACHE_LOCATOR_CLASSES", "")
    if override and "PiezodobCacheLocator" not in override:
        warnings.warn(
            "NUMBA_CACHE_LOCATOR_CLASSES is set, so numba ignores piezodob's cache locator "
            "and may serve kernels compiled from older piezodob sources; put "
            f"{__name__}.PiezodobCacheLocator first in it",
            RuntimeWarning,
            stacklevel=2,
        )
    return True
