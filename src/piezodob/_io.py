"""File input and output at the package's edges.

Output is atomic: :func:`atomic_write` writes a temporary file beside the target and
renames it, so an interrupted write leaves either the previous complete file or the
new complete file, never a partial one.  Only regular files (or new paths) are written:
a device, FIFO, socket or directory at the destination is refused; a symbolic link is
followed (the file it points to is replaced, the link stays); an existing file keeps its
permission bits.

Input files are read with :func:`read_text_file`: regular files only (a FIFO, device or
directory is refused at once instead of blocking or reading forever) and at most a
stated size.

A run that writes a *set* of files into a directory uses :func:`output_set`: it locks
the directory (a second run into it is refused while the first lives; the lock dies
with its process, its file is opened without following links and removed when the run
ends), writes everything into a private staging directory inside it, and
only when the run has finished moves the files into place, with SIGINT and SIGTERM
held off for those few renames, then writes ``manifest.json`` (every file of the set
with its size and SHA-256) last.  An interrupted run leaves the previous complete set;
staging directories and temporary files of dead runs are removed by the next run that
holds the lock, never those of a live one.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import os
import shutil
import signal
import stat
import tempfile
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

from piezodob.errors import OutputBusyError, OutputPathError

__all__ = ["LOCK_NAME", "MANIFEST_NAME", "MAX_INPUT_BYTES", "OutputBusyError",
           "OutputPathError", "atomic_write", "directory_lock", "output_set",
           "read_text_file", "write_output"]

#: the lock file of an output directory, and the manifest written last
LOCK_NAME = ".piezodob.lock"
MANIFEST_NAME = "manifest.json"
#: the ``format`` tag of an output set's manifest
MANIFEST_FORMAT = "piezodob-outputs/1"
_STAGING_PREFIX = ".staging-"

#: largest input file read by default [bytes]
MAX_INPUT_BYTES = 512 * 1024 * 1024


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISFIFO, "a FIFO"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def atomic_write(path: str | os.PathLike[str], write: Callable[[str], object]) -> Path:
    """Call ``write(tmp_path)`` then atomically rename ``tmp_path`` to ``path``.

    Parameters
    ----------
    path : path-like
        Final destination (its directory must exist): a new path or a regular file (a
        symbolic link is followed).
    write : callable
        Writes the complete content to the temporary path it is given.

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    OutputPathError
        If the destination exists and is not a regular file.
    """
    target = Path(os.path.realpath(path))
    mode = 0o644  # mkstemp creates 0600; new outputs are ordinary files
    try:
        st = os.stat(target)
    except FileNotFoundError:
        pass
    else:
        if not stat.S_ISREG(st.st_mode):
            raise OutputPathError(f"{path}: is {_kind(st.st_mode)}; outputs are written only "
                                  "to regular files or new paths")
        mode = stat.S_IMODE(st.st_mode)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    try:
        os.chmod(tmp, mode)
        write(tmp)
        os.replace(tmp, target)
    except OSError as exc:  # name the output, not the hidden temporary file
        Path(tmp).unlink(missing_ok=True)
        raise OSError(exc.errno, f"{path}: cannot write: {exc.strerror or exc}") from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return Path(path)


def write_output(path: str | os.PathLike[str], data: bytes | str) -> Path:
    """Write ``data`` (bytes, or text as UTF-8) to ``path`` atomically
    (:func:`atomic_write`); returns ``path``."""
    raw = data.encode("utf-8") if isinstance(data, str) else data
    return atomic_write(path, lambda tmp: Path(tmp).write_bytes(raw))


def read_text_file(path: str | os.PathLike[str], error: type[Exception],
                   max_bytes: int = MAX_INPUT_BYTES) -> str:
    """The text of a regular file of at most ``max_bytes`` bytes (UTF-8; a leading
    byte-order mark is dropped).

    Parameters
    ----------
    path : path-like
        The file.
    error : exception class
        Raised (with a one-line message naming the file) for anything unusable.
    max_bytes : int
        Size cap.
    """
    p = Path(path)
    try:
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError as exc:
        raise error(f"{p}: cannot read: {exc.strerror or exc}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise error(f"{p}: cannot read: is {_kind(st.st_mode)}; a regular file is needed")
        if st.st_size > max_bytes:
            raise error(f"{p}: cannot read: {st.st_size} bytes, more than the {max_bytes} "
                        "allowed")
        with os.fdopen(fd, "rb", closefd=False) as fh:
            data = fh.read(max_bytes + 1)
    except OSError as exc:
        raise error(f"{p}: cannot read: {exc.strerror or exc}") from None
    finally:
        os.close(fd)
    if len(data) > max_bytes:
        raise error(f"{p}: cannot read: more than the {max_bytes} bytes allowed")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise error(f"{p}: not UTF-8 text (byte {exc.start})") from None


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@contextlib.contextmanager
def signals_held() -> Iterator[None]:
    """SIGINT and SIGTERM wait until the block ends: their Python handlers are replaced
    by ones that only record the signal, and a recorded signal is raised again, with
    the original handlers back, when the block ends.  (Masking the signals would not
    do: the kernel delivers a process signal to any thread that leaves it unblocked,
    and BLAS and worker threads do.)  Main thread only; elsewhere a no-op."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []

    def record(signum: int, frame: object) -> None:
        caught.append(int(signum))

    held = (signal.SIGINT, signal.SIGTERM)
    old = {sig: signal.signal(sig, record) for sig in held}
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
        for signum in dict.fromkeys(caught):
            signal.raise_signal(signum)


def _open_lock(path: Path) -> int:
    """Open (creating it if needed) the lock file ``path`` without following a link:
    a symbolic link, a hard link (a second name of another file) or anything but a
    regular file there is refused, so the pid written into it can never land in a
    file the lock does not own."""
    flags = (os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0)
             | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_NONBLOCK", 0))
    try:
        fd = os.open(path, flags, 0o644)
    except OSError as exc:
        if exc.errno == errno.ELOOP or path.is_symlink():
            raise OutputPathError(f"{path}: is a symbolic link; the lock file of an output "
                                  "directory is never followed: remove the link") from None
        raise
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode) or st.st_nlink != 1:
        os.close(fd)
        what = (_kind(st.st_mode) if not stat.S_ISREG(st.st_mode)
                else f"a file with {st.st_nlink} hard links")
        raise OutputPathError(f"{path}: is {what}; the lock file of an output directory "
                              "must be a plain file of its own: remove it")
    return fd


def _same_file(fd: int, path: Path) -> bool:
    """Whether ``path`` (not followed) is still the file open as ``fd``."""
    try:
        st = os.stat(path, follow_symlinks=False)
    except FileNotFoundError:
        return False
    own = os.fstat(fd)
    return (st.st_dev, st.st_ino) == (own.st_dev, own.st_ino)


@contextlib.contextmanager
def directory_lock(out_dir: str | os.PathLike[str]) -> Iterator[Path]:
    """Hold the exclusive lock of a run's output directory (created if needed) for the
    block.

    The lock is ``flock`` on :data:`LOCK_NAME` in the directory, opened without
    following links (a symbolic or hard link there is refused).  It dies with the
    process, so no stale lock remains, and the file is removed when the block ends
    (while still locked; a run that finds the file replaced after it locked it starts
    over), so the directory keeps no stray file.

    Raises
    ------
    OutputBusyError
        If another live process holds it (the message names its pid).
    OutputPathError
        If the lock file is a link or not a regular file.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / LOCK_NAME
    for _ in range(100):  # another run removing its lock between our open and flock
        fd = _open_lock(path)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                os.close(fd)
                raise
            owner = os.pread(fd, 64, 0).decode("ascii", "replace").strip() or "?"
            os.close(fd)
            raise OutputBusyError(f"{out}: another piezodob run (pid {owner}) is writing "
                                  "here; wait for it to finish or choose another "
                                  "output directory") from None
        if _same_file(fd, path):
            break
        os.close(fd)  # we locked a file its holder has just removed: take the new one
    else:  # pragma: no cover - 100 lost races in a row
        raise OutputBusyError(f"{out}: the lock file keeps being replaced; another "
                              "program is working in this directory")
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode("ascii"), 0)
        yield out
    finally:
        try:
            if _same_file(fd, path):
                path.unlink()  # still locked: nobody can hold this file now
        except OSError:
            pass
        os.close(fd)  # releases the lock


def _check_foreign_manifest(out: Path) -> None:
    """Refuse a directory whose ``manifest.json`` is not an output set's (e.g. a Monte
    Carlo store): replacing it would destroy that."""
    m = out / MANIFEST_NAME
    if not m.is_file():
        return
    try:
        fmt = json.loads(m.read_text(encoding="utf-8")).get("format")
    except (OSError, ValueError, AttributeError):
        fmt = None
    if fmt != MANIFEST_FORMAT:
        raise OutputPathError(f"{out}: holds a {MANIFEST_NAME} that is not a piezodob "
                              "output set's (a Monte Carlo store?); choose another "
                              "output directory")


def _prunable(out: Path, command: object) -> list[str]:
    """The files of the previous set in ``out`` that may be removed: listed by its
    manifest, written by the same ``command``, unchanged since (their SHA-256 is the
    manifest's), and inside ``out`` (no symbolic link on the way)."""
    try:
        manifest = json.loads((out / MANIFEST_NAME).read_text(encoding="utf-8"))
        files = manifest["files"]
    except (OSError, ValueError, KeyError, TypeError):
        return []
    if not isinstance(files, dict) or manifest.get("command") != command:
        return []
    root = out.resolve()
    keep = []
    for name, entry in files.items():
        rel = Path(str(name))
        path = out / rel
        try:
            if (rel.is_absolute() or ".." in rel.parts
                    or any((out / q).is_symlink() for q in rel.parents if q != Path("."))
                    or path.is_symlink() or not path.is_file()
                    or not path.resolve().is_relative_to(root)):
                continue
            if isinstance(entry, dict) and _sha256(path) == entry.get("sha256"):
                keep.append(str(rel))
        except (OSError, ValueError):
            continue
    return keep


@contextlib.contextmanager
def output_set(out_dir: str | os.PathLike[str], info: dict[str, object] | None = None,
               *, prune: bool = False) -> Iterator[Path]:
    """Write a consistent set of outputs into ``out_dir`` (module docstring).

    Yields the staging directory: write every output there, with the layout it should
    have in ``out_dir``.  On a normal exit the staged files replace their namesakes in
    ``out_dir`` and ``manifest.json`` (with ``info``) is written last; on an exception
    (including KeyboardInterrupt) the staging directory is removed and ``out_dir`` keeps
    its previous set.  With ``prune``, the files of the previous set that the new one
    does not write are removed, so that nothing of an earlier run passes for part of
    this one (a model a rerun did not write, say): only a set of the same
    ``info["command"]``, only files unchanged since it wrote them, inside ``out``.

    Raises
    ------
    OutputPathError
        If ``out_dir`` exists and is not a directory.
    OutputBusyError
        If another live process holds the directory's lock.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise OutputPathError(f"{out}: exists and is not a directory")
    _check_foreign_manifest(out)
    with directory_lock(out):
        # we hold the lock: staging directories and temporary files are of dead runs
        for stale in out.glob(f"{_STAGING_PREFIX}*"):
            shutil.rmtree(stale, ignore_errors=True)
        for stale in [*out.glob(".*.tmp"), *out.glob("*/.*.tmp")]:
            stale.unlink(missing_ok=True)
        stage = Path(tempfile.mkdtemp(prefix=_STAGING_PREFIX, dir=out))
        try:
            yield stage
            files = sorted(p for p in stage.rglob("*") if p.is_file())
            entries = {str(p.relative_to(stage)): {"bytes": p.stat().st_size,
                                                    "sha256": _sha256(p)} for p in files}
            for p in files:  # every destination first: nothing is replaced unless all can be
                dest = out / p.relative_to(stage)
                if dest.is_symlink() or (dest.exists() and not dest.is_file()):
                    raise OutputPathError(f"{dest}: exists and is not a regular file; "
                                          "nothing was replaced")
                for parent in dest.relative_to(out).parents:
                    d = out / parent
                    if d.exists() and not d.is_dir():
                        raise OutputPathError(f"{d}: exists and is not a directory; "
                                              "nothing was replaced")
            previous = _prunable(out, (info or {}).get("command")) if prune else []
            with signals_held():
                # no manifest while the set is being replaced: a run killed in these
                # few renames leaves a directory without one, never a wrong one
                (out / MANIFEST_NAME).unlink(missing_ok=True)
                for name in previous:
                    old = out / name
                    if name not in entries and old.is_file() and not old.is_symlink():
                        old.unlink()
                for p in files:
                    dest = out / p.relative_to(stage)
                    dest.parent.mkdir(parents=True, exist_ok=True)
                    os.replace(p, dest)
                text = json.dumps({"format": MANIFEST_FORMAT, "files": entries,
                                   **(info or {})}, indent=2) + "\n"
                atomic_write(out / MANIFEST_NAME,
                             lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))
        finally:
            shutil.rmtree(stage, ignore_errors=True)
