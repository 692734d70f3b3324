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


def test_signals_during_the_commit_wait_for_its_end() -> None:
    """A SIGTERM delivered inside the held block (even with other threads alive) is
    raised again only when the block ends."""
    import signal
    import time

    from piezodob._io import signals_held

    class _StopError(Exception):
        pass

    def stop(signum: int, frame: object) -> None:
        raise _StopError

    old = signal.signal(signal.SIGTERM, stop)
    done = []
    try:
        with pytest.raises(_StopError):
            with signals_held():
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(0.05)
                done.append("renames")
    finally:
        signal.signal(signal.SIGTERM, old)
    assert done == ["renames"]


def test_a_bad_destination_replaces_nothing(tmp_path: Path) -> None:
    from piezodob._io import output_set

    out = tmp_path / "out"
    out.mkdir()
    (out / "a.txt").write_text("old")
    (out / "sub").write_text("a file where a directory is needed")
    with pytest.raises(OutputPathError, match="is not a directory; nothing was replaced"):
        with output_set(out) as stage:
            (stage / "a.txt").write_text("new")
            (stage / "sub").mkdir()
            (stage / "sub" / "b.txt").write_text("new")
    assert (out / "a.txt").read_text() == "old"
    assert not list(out.glob(".staging-*"))


def test_a_foreign_manifest_is_not_replaced(tmp_path: Path) -> None:
    from piezodob._io import output_set

    out = tmp_path / "mc"
    out.mkdir()
    (out / "manifest.json").write_text('{"kind": "montecarlo"}')
    with pytest.raises(OutputPathError, match="not a piezodob output set's"):
        with output_set(out):
            pass
    with output_set(tmp_path / "ok") as stage:
        (stage / "x.txt").write_text("1")
    with output_set(tmp_path / "ok") as stage:  # our own manifest: replaced
        (stage / "x.txt").write_text("2")
    assert (tmp_path / "ok" / "x.txt").read_text() == "2"


def test_write_errors_name_the_output_not_the_temporary(tmp_path: Path) -> None:
    import errno

    def full(tmp: str) -> None:
        raise OSError(errno.ENOSPC, "No space left on device", tmp)

    with pytest.raises(OSError, match=r"out\.json: cannot write: No space left") as info:
        atomic_write(tmp_path / "out.json", full)
    assert ".tmp" not in str(info.value)
    assert not list(tmp_path.iterdir())


def test_directory_lock_refuses_a_second_holder(tmp_path: Path) -> None:
    """The lock tune, reproduce, simulate --out and montecarlo take on their output
    directory: a second holder is refused with the first one's pid."""
    from piezodob._io import OutputBusyError, directory_lock

    with directory_lock(tmp_path / "d"):
        with pytest.raises(OutputBusyError, match=f"another piezodob run \\(pid {os.getpid()}\\)"):
            with directory_lock(tmp_path / "d"):
                pass
    with directory_lock(tmp_path / "d"):  # released
        pass


def test_prune_removes_what_the_previous_set_had_and_this_one_does_not(
        tmp_path: Path) -> None:
    from piezodob._io import output_set

    out = tmp_path / "out"
    with output_set(out) as stage:
        (stage / "model.json").write_text("old")
        (stage / "report.json").write_text("old")
    (out / "mine.txt").write_text("the user's")  # not in any manifest
    with output_set(out) as stage:  # without prune: the old model stays
        (stage / "report.json").write_text("new")
    assert (out / "model.json").read_text() == "old"
    with output_set(out) as stage:
        (stage / "model.json").write_text("old")
        (stage / "report.json").write_text("old")
    with output_set(out, prune=True) as stage:
        (stage / "report.json").write_text("new")
    assert not (out / "model.json").exists()
    assert (out / "report.json").read_text() == "new"
    assert (out / "mine.txt").read_text() == "the user's"


def test_prune_touches_only_its_own_unchanged_files_inside(tmp_path: Path) -> None:
    from piezodob._io import output_set

    out, elsewhere = tmp_path / "out", tmp_path / "elsewhere"
    elsewhere.mkdir()

    def first_set() -> None:
        with output_set(out, {"command": "hw identify"}) as stage:
            (stage / "model.json").write_text("m")
            (stage / "edited.csv").write_text("e")
            (stage / "sub").mkdir()
            (stage / "sub" / "trace.csv").write_text("t")

    first_set()
    with output_set(out, {"command": "simulate"}, prune=True) as stage:  # another command
        (stage / "x.json").write_text("x")
    assert (out / "model.json").exists() and (out / "sub" / "trace.csv").exists()
    first_set()
    (out / "edited.csv").write_text("the user changed it")
    # sub/ becomes a link to another folder with a file of the same name and content
    (out / "sub" / "trace.csv").unlink()
    (out / "sub").rmdir()
    (elsewhere / "trace.csv").write_text("t")
    (out / "sub").symlink_to(elsewhere)
    with output_set(out, {"command": "hw identify"}, prune=True) as stage:
        (stage / "x.json").write_text("x")
    assert not (out / "model.json").exists()  # its own, unchanged: removed
    assert (out / "edited.csv").read_text() == "the user changed it"  # changed: kept
    assert (elsewhere / "trace.csv").read_text() == "t"  # beyond a link: never


def test_a_linked_lock_file_is_refused_and_its_target_kept(tmp_path: Path) -> None:
    """Issue 23: a ``.piezodob.lock`` that is a symbolic link (dangling or not) or a hard
    link is refused; the file it points to is not written (the pid used to land there)."""
    from piezodob._io import LOCK_NAME, directory_lock, output_set

    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    out = tmp_path / "out"
    out.mkdir()
    (out / LOCK_NAME).symlink_to(victim)
    for take in (directory_lock, output_set):
        with pytest.raises(OutputPathError, match=r"\.piezodob\.lock: is a symbolic link"):
            with take(out):
                pass
    assert victim.read_text() == "precious"
    (out / LOCK_NAME).unlink()
    (out / LOCK_NAME).symlink_to(tmp_path / "missing")  # dangling: nothing is created
    with pytest.raises(OutputPathError, match="symbolic link"):
        with directory_lock(out):
            pass
    assert not (tmp_path / "missing").exists()
    (out / LOCK_NAME).unlink()
    os.link(victim, out / LOCK_NAME)
    with pytest.raises(OutputPathError, match="a file with 2 hard links"):
        with directory_lock(out):
            pass
    assert victim.read_text() == "precious"


def test_the_lock_file_is_removed_when_the_run_ends(tmp_path: Path) -> None:
    """Issue 23: no stray ``.piezodob.lock`` in an output folder after the command (also
    after an exception), and a stale one of a killed run is taken over."""
    from piezodob._io import LOCK_NAME, directory_lock, output_set

    out = tmp_path / "out"
    with directory_lock(out):
        assert (out / LOCK_NAME).read_text() == f"{os.getpid()}\n"
    assert not (out / LOCK_NAME).exists()
    with output_set(out) as stage:
        (stage / "a.txt").write_text("a")
    assert sorted(p.name for p in out.iterdir()) == ["a.txt", "manifest.json"]
    with pytest.raises(RuntimeError), directory_lock(out):
        raise RuntimeError
    assert not (out / LOCK_NAME).exists()
    (out / LOCK_NAME).write_text("12345\n")  # left by a killed run: not locked
    with directory_lock(out):
        pass
    assert not (out / LOCK_NAME).exists()
