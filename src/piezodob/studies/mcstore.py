"""The columnar store of a Monte Carlo study: one Parquet file per batch and a manifest.

Layout of a store directory::

    DIR/manifest.json                 what the study is, and its finished batches
    DIR/samples/batch-000000.parquet  rows of batch 0 (samples 0 .. B-1), ...

Every file is written atomically (a hidden temporary file beside it, then a rename), so
an interrupted study leaves only complete batch files; the pyarrow and pandas readers
skip the hidden temporaries (``pandas.read_parquet(DIR / "samples")`` or
``dask.dataframe.read_parquet`` read the rows of every finished batch).

A batch counts as finished when its file exists: the manifest is rewritten after each
batch file, and a batch whose file was renamed into place just before an interruption,
but is not yet listed, is recognised on resume (its file is read back and checked).
Re-running a batch writes the same rows to the same file name, so a store never holds
duplicate rows.

On resume the store is checked against its manifest before anything runs, and refused
(:class:`StoreError` naming the file and what is wrong) rather than merged when they
disagree: a manifest whose fields are not of their form (``n_batches`` a positive
integer equal to the study's, ``finished`` a list of distinct batch indices), a
listed batch whose file is missing, or a batch file (listed or not) that is not a
Parquet file of that batch's samples with the store's columns.

The manifest's ``identity`` (scenario fingerprint, controller, gains, spread, seed,
``n``, batch size, quick) must match the study that opens the store; a store of
another study is refused (:class:`StoreError`).
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from piezodob._io import atomic_write
from piezodob.errors import DataError

__all__ = ["FORMAT", "MANIFEST", "SAMPLES_DIR", "ResultStore", "StoreError"]

FORMAT = "piezodob-montecarlo"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"
SAMPLES_DIR = "samples"


class StoreError(DataError):
    """A Monte Carlo store cannot be used (another study's, damaged, not resumable)."""


def _batch_name(b: int) -> str:
    return f"batch-{b:06d}.parquet"


def _json_text(obj: Any) -> str:
    return json.dumps(obj, indent=2, sort_keys=True) + "\n"


class ResultStore:
    """A store directory (see the module docstring); open it with :meth:`open`.

    Parameters
    ----------
    root : path-like
        The store directory.
    manifest : dict
        Its manifest (as written).
    """

    def __init__(self, root: str | os.PathLike[str], manifest: dict[str, Any]) -> None:
        self.root = Path(root)
        self.manifest = manifest

    @property
    def samples_dir(self) -> Path:
        """The directory of the batch files."""
        return self.root / SAMPLES_DIR

    @property
    def identity(self) -> dict[str, Any]:
        """What the rows depend on (compared when a store is reopened)."""
        return self.manifest["identity"]

    @classmethod
    def open(cls, root: str | os.PathLike[str], identity: Mapping[str, Any], *,
             n_batches: int, resume: bool, extra: Mapping[str, Any] | None = None
             ) -> ResultStore:
        """Create the store, or reopen it to resume the same study.

        Parameters
        ----------
        root : path-like
            The store directory (created if absent).
        identity : mapping
            JSON-able description of the study; must equal the stored one on resume.
        n_batches : int
            Number of batches of the study.
        resume : bool
            Continue an existing store of the same study.  Without it, a directory that
            already holds a store is refused.
        extra : mapping, optional
            Informative manifest entries (command, spread source, ...), not compared.

        Returns
        -------
        ResultStore

        Raises
        ------
        StoreError
            The directory holds another study's store, a store while ``resume`` is
            false, or an unreadable manifest.
        """
        root = Path(root)
        ident = json.loads(json.dumps(dict(identity), sort_keys=True))
        path = root / MANIFEST
        if path.exists():
            try:
                old = json.loads(path.read_text(encoding="utf-8"))
            except (OSError, ValueError) as exc:
                raise StoreError(f"{path}: unreadable manifest ({exc}); remove the directory "
                                 "or choose another --out") from None
            if not isinstance(old, dict) or old.get("format") != FORMAT:
                raise StoreError(f"{path}: not a piezodob Monte Carlo manifest")
            if old.get("identity") != ident:
                theirs = old.get("identity")
                theirs = theirs if isinstance(theirs, dict) else {}
                diff = [k for k in sorted(set(theirs) | set(ident))
                        if theirs.get(k) != ident.get(k)]
                shown = ", ".join(f"{k}: {_short(theirs.get(k))} there, {_short(ident.get(k))} "
                                  "here" for k in diff[:3])
                raise StoreError(f"{root}: the store was written by another study ({shown}); "
                                 "choose another --out or remove it")
            _check_manifest(path, old, int(n_batches))
            if not resume:
                raise StoreError(f"{root}: already holds this study's store "
                                 f"({len(old.get('finished', []))} of {old.get('n_batches')} "
                                 "batches finished); pass --resume to continue it, or choose "
                                 "another --out")
            store = cls(root, old)
            store._reconcile()
            return store
        if root.exists() and not root.is_dir():
            raise StoreError(f"{root}: exists and is not a directory")
        root.mkdir(parents=True, exist_ok=True)
        (root / SAMPLES_DIR).mkdir(exist_ok=True)
        manifest = {"format": FORMAT, "format_version": FORMAT_VERSION, "identity": ident,
                    "n_batches": int(n_batches), "finished": [], **dict(extra or {})}
        store = cls(root, manifest)
        store._write_manifest()
        return store

    # ---- batches ---------------------------------------------------------------------
    def finished(self) -> set[int]:
        """Indices of the finished batches."""
        return set(self.manifest["finished"])

    def _reconcile(self) -> None:
        """Check every batch file against the manifest; list the complete files not yet
        listed (an interruption between the rename and the manifest).

        Raises
        ------
        StoreError
            A listed batch without its file, a file name that is no batch of this
            study, a file that is not this batch's rows (see the module docstring).
        """
        if not self.samples_dir.is_dir():
            raise StoreError(f"{self.samples_dir}: missing; the store is damaged (remove "
                             "the directory or choose another --out)")
        n_batches = int(self.manifest["n_batches"])
        on_disk = set()
        for p in self.samples_dir.iterdir():
            if p.name.startswith("."):
                continue  # a temporary of an interrupted write
            m = _BATCH_FILE.fullmatch(p.name)
            if m is None or not int(m[1]) < n_batches:
                raise StoreError(f"{p}: not a batch file of this study (batches "
                                 f"{_batch_name(0)} to {_batch_name(n_batches - 1)}); remove "
                                 "it or choose another --out")
            on_disk.add(int(m[1]))
        listed = self.finished()
        missing = sorted(listed - on_disk)
        if missing:
            raise StoreError(f"{self.samples_dir / _batch_name(missing[0])}: listed as "
                             f"finished in {self.root / MANIFEST} but missing; the store is "
                             "damaged (remove the directory or choose another --out)")
        schema: tuple[str, ...] | None = None
        for b in sorted(on_disk):
            schema = self._check_batch_file(b, schema)
        self.manifest["finished"] = sorted(listed | on_disk)
        self._write_manifest()

    def _check_batch_file(self, b: int, schema: tuple[str, ...] | None) -> tuple[str, ...]:
        """Check that batch ``b``'s file holds its samples, with the columns ``schema``
        (those of the other files; ``None`` for the first); return its columns."""
        path = self.samples_dir / _batch_name(b)
        try:
            meta = pq.read_metadata(path)
            names = tuple(meta.schema.names)
            sample = pq.read_table(path, columns=["sample"]).column("sample").to_numpy()
        except (OSError, pa.ArrowException, KeyError, ValueError) as exc:
            why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise StoreError(f"{path}: not a readable batch file with a 'sample' column "
                             f"({why[:120]}); remove it or choose another --out") from None
        if schema is not None and names != schema:
            raise StoreError(f"{path}: its columns ({', '.join(names)[:120]}) are not those of "
                             "the store's other batch files; remove it or choose another --out")
        ident = self.identity
        size, n = ident.get("batch_size"), ident.get("n")
        if isinstance(size, int) and isinstance(n, int):
            want = np.arange(b * size, min(n, (b + 1) * size))
            if sample.shape != want.shape or not np.array_equal(sample, want):
                raise StoreError(f"{path}: holds samples other than batch {b}'s "
                                 f"({want[0] if want.size else '-'} to "
                                 f"{want[-1] if want.size else '-'}); remove it or choose "
                                 "another --out")
        return names

    def write_batch(self, b: int, columns: Mapping[str, np.ndarray]) -> Path:
        """Write batch ``b``'s rows (atomically), then record it in the manifest.

        Parameters
        ----------
        b : int
            Batch index.
        columns : mapping of str to 1-D array
            The rows, column by column.

        Returns
        -------
        pathlib.Path
            The batch file.
        """
        table = pa.table({k: pa.array(np.asarray(v)) for k, v in columns.items()})
        path = self.samples_dir / _batch_name(b)
        atomic_write(path, lambda tmp: pq.write_table(table, tmp))
        done = self.finished()
        done.add(int(b))
        self.manifest["finished"] = sorted(done)
        self._write_manifest()
        return path

    def _write_manifest(self) -> None:
        text = _json_text(self.manifest)
        atomic_write(self.root / MANIFEST, lambda tmp: Path(tmp).write_text(text,
                                                                            encoding="utf-8"))

    def update(self, **entries: Any) -> None:
        """Set informative manifest entries (not part of the identity) and rewrite it."""
        self.manifest.update(entries)
        self._write_manifest()

    def read(self) -> dict[str, np.ndarray]:
        """Every finished row, sorted by ``sample``, column by column.

        Raises
        ------
        StoreError
            A batch file is unreadable, or a sample appears twice.
        """
        tables = []
        for b in sorted(self.finished()):
            path = self.samples_dir / _batch_name(b)
            try:
                tables.append(pq.read_table(path))
            except (OSError, pa.ArrowException) as exc:
                raise StoreError(f"{path}: unreadable batch file ({exc})") from None
        if not tables:
            return {}
        table = pa.concat_tables(tables)
        cols = {name: table.column(name).to_numpy() for name in table.column_names}
        order = np.argsort(cols["sample"], kind="stable")
        cols = {k: v[order] for k, v in cols.items()}
        if np.any(np.diff(cols["sample"]) == 0):
            raise StoreError(f"{self.root}: a sample appears in two batch files")
        return cols


_BATCH_FILE = re.compile(r"batch-([0-9]{6,})\.parquet")


def _check_manifest(path: Path, manifest: dict[str, Any], n_batches: int) -> None:
    """The manifest's fields a resume relies on, each of its form.

    Raises
    ------
    StoreError
        Naming the manifest, the key and what is allowed.
    """
    version = manifest.get("format_version")
    if version != FORMAT_VERSION or isinstance(version, bool):
        raise StoreError(f"{path}: key 'format_version': expected {FORMAT_VERSION}, got "
                         f"{_short(version)}")
    nb = manifest.get("n_batches")
    if isinstance(nb, bool) or not isinstance(nb, int) or nb != n_batches:
        raise StoreError(f"{path}: key 'n_batches': expected this study's {n_batches}, got "
                         f"{_short(nb)}")
    done = manifest.get("finished")
    if not isinstance(done, list) or not all(
            isinstance(b, int) and not isinstance(b, bool) and 0 <= b < nb for b in done):
        raise StoreError(f"{path}: key 'finished': expected a list of batch indices in "
                         f"[0, {nb - 1}], got {_short(done)}")
    if len(set(done)) != len(done):
        raise StoreError(f"{path}: key 'finished': a batch is listed twice")


def _short(v: Any) -> str:
    text = json.dumps(v, sort_keys=True)
    return text if len(text) <= 40 else text[:37] + "..."
