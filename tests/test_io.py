"""Input and output files at the package's edges (issue 11, items 5 and 6)."""

from __future__ import annotations

import os
import stat
import threading
from pathlib import Path

import pytest

from piezodob._io import OutputPathError, atomic_write, read_text_file
from piezodob.experiments.csvdata import DataFileError, read_vx_csv


class _ReadError(ValueError):
    pass


def _write(text: str):
    return lambda tmp: Path(tmp).write_text(text)


def test_outputs_replace_only_regular_files(tmp_path: Path) -> None:
    for special, kind in ((Path("/dev/null"), "a character device"), (tmp_path, "a directory")):
        with pytest.raises(OutputPathError, match=f"is {kind}; outputs are written only"):
            atomic_write(special, _write("x"))
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    with pytest.raises(OutputPathError, match="is a FIFO"):
        atomic_write(fifo, _write("x"))
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)  # untouched


def test_symlinks_are_followed_and_modes_kept(tmp_path: Path) -> None:
    real = tmp_path / "real.json"
    real.write_text("old")
    real.chmod(0o600)
    link = tmp_path / "link.json"
    link.symlink_to(real)
    atomic_write(link, _write("new"))
    assert link.is_symlink() and real.read_text() == "new"
    assert stat.S_IMODE(os.stat(real).st_mode) == 0o600
    fresh = atomic_write(tmp_path / "fresh.txt", _write("a"))
    assert stat.S_IMODE(os.stat(fresh).st_mode) == 0o644
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_inputs_are_regular_files_of_bounded_size(tmp_path: Path) -> None:
    with pytest.raises(_ReadError, match="is a character device; a regular file is needed"):
        read_text_file("/dev/zero", _ReadError)
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    # a FIFO with no writer is refused at once instead of blocking
    done = threading.Event()

    def read() -> None:
        with pytest.raises(_ReadError, match="is a FIFO"):
            read_text_file(fifo, _ReadError)
        done.set()

    th = threading.Thread(target=read, daemon=True)
    th.start()
    th.join(5.0)
    assert done.is_set()
    big = tmp_path / "big.csv"
    big.write_bytes(b"v,x\n" + b"1,2\n" * 100)
    with pytest.raises(_ReadError, match="404 bytes, more than the 100 allowed"):
        read_text_file(big, _ReadError, max_bytes=100)
    assert read_text_file(big, _ReadError).startswith("v,x")


def test_duplicate_csv_columns_are_refused(tmp_path: Path) -> None:
    p = tmp_path / "d.csv"
    p.write_text("v,x,x\n1,2,3\n2,3,4\n1,2,3\n")
    with pytest.raises(DataFileError, match=r"line 1: column 'x' appears 2 times"):
        read_vx_csv(p)
