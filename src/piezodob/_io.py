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
"""

from __future__ import annotations

import os
import stat
import tempfile
from collections.abc import Callable
from pathlib import Path

__all__ = ["MAX_INPUT_BYTES", "OutputPathError", "atomic_write", "read_text_file"]

#: largest input file read by default [bytes]
MAX_INPUT_BYTES = 512 * 1024 * 1024


class OutputPathError(ValueError):
    """An output destination that is not a regular file or a new path."""


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISFIFO, "a FIFO"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def atomic_write(path: str | os.PathLike[str], write: Callable[[str], None]) -> Path:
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
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return Path(path)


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
