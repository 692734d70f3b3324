"""A content-addressed disk cache of identified hysteresis models.

Identifying the model a tracking scenario's controllers are built around (the
identification experiment on the scenario's bench, :func:`~piezodob.experiments.
identification.run_identification`) takes seconds and gives the same model for the same
inputs, bit for bit.  :func:`cached_model` keeps it on disk under the *fingerprint* of
everything it depends on:

- the bench (true plant with its Bouc–Wen and creep truth, sensor, DAC, ``Ts``,
  sub-steps, noise seed; its computation delay is not used by the open-loop
  experiment, :func:`run_identification` drops it, and so does the key),
- the excitation and fit settings (the identification scenario's ``[input]``,
  ``[validation]`` (with its seed) and ``[model]`` tables),
- the code: the package version, the compiled engine's source hash and the text of the
  Python modules that run the experiment and the fit (an edited module is a new key).

The fingerprint (:func:`fingerprint`) is the SHA-256 of a canonical encoding of those
frozen objects (dataclasses field by field, arrays by dtype, shape and bytes, floats
exactly); two equal inputs give one key, any changed field another.

Where: ``$PIEZODOB_CACHE_DIR`` if set (empty: the cache is off), else
``$XDG_CACHE_HOME/piezodob``, else ``~/.cache/piezodob``; models live in its
``models/`` folder, one ``<key>.json`` file each (the ``piezodob identify`` model format,
:func:`~piezodob.experiments.modelio.save_model`).  Writes are atomic
(:func:`piezodob._io.atomic_write`); an entry that cannot be read back as a valid model
(truncated, corrupt, foreign) is ignored and rewritten; a cache folder that cannot be
created or written only costs the identification (never an error).
"""

from __future__ import annotations

import dataclasses
import hashlib
import inspect
import json
import math
import os
import struct
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from piezodob.errors import PiezodobError, PiezodobTypeError
from piezodob.hysteresis.base import PlayHysteresis

__all__ = ["CACHE_ENV", "CACHE_FORMAT", "cache_dir", "cached_model", "fingerprint", "model_key"]

#: environment variable naming the cache folder (empty: no cache)
CACHE_ENV = "PIEZODOB_CACHE_DIR"
#: version of the key's encoding and of the entries' layout
CACHE_FORMAT = 1
#: modules whose source text is part of every key (they compute the model)
_CODE_MODULES = ("piezodob.experiments.identification", "piezodob.hysteresis.identify",
                 "piezodob.hysteresis.pi", "piezodob.sim.loop", "piezodob.plants.piezo",
                 "piezodob.experiments.cache")


def cache_dir(environ: Mapping[str, str] | None = None) -> Path | None:
    """The cache folder (module docstring), or ``None`` when ``$PIEZODOB_CACHE_DIR`` is
    set empty (the cache switched off)."""
    env = os.environ if environ is None else environ
    if CACHE_ENV in env:
        return Path(env[CACHE_ENV]).expanduser() if env[CACHE_ENV] else None
    xdg = env.get("XDG_CACHE_HOME", "")
    base = Path(xdg) if xdg and Path(xdg).is_absolute() else Path.home() / ".cache"
    return base / "piezodob"


def _encode(obj: Any, out: list[bytes]) -> None:
    """Canonical bytes of ``obj`` (type-tagged, so ``1``, ``1.0`` and ``True`` differ)."""
    if obj is None or isinstance(obj, bool | np.bool_):
        out.append(b"N" if obj is None else (b"T" if obj else b"F"))
    elif isinstance(obj, int | np.integer):
        out.append(b"i" + str(int(obj)).encode() + b";")
    elif isinstance(obj, float | np.floating):
        x = float(obj)
        out.append(b"f" + (struct.pack("<d", x) if not math.isnan(x) else b"nan"))
    elif isinstance(obj, str):
        raw = obj.encode("utf-8")
        out.append(b"s" + str(len(raw)).encode() + b":" + raw)
    elif isinstance(obj, bytes):
        out.append(b"b" + str(len(obj)).encode() + b":" + obj)
    elif isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        out.append(b"a" + a.dtype.str.encode() + repr(a.shape).encode() + a.tobytes())
    elif dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        out.append(b"d" + f"{type(obj).__module__}.{type(obj).__qualname__}".encode() + b"{")
        for f in dataclasses.fields(obj):
            if f.name.startswith("_"):  # private caches of derived data
                continue
            _encode(f.name, out)
            _encode(getattr(obj, f.name), out)
        out.append(b"}")
    elif isinstance(obj, Mapping):
        out.append(b"m{")
        for k in sorted(obj, key=str):
            _encode(str(k), out)
            _encode(obj[k], out)
        out.append(b"}")
    elif isinstance(obj, list | tuple):
        out.append(b"l[")
        for x in obj:
            _encode(x, out)
        out.append(b"]")
    else:
        raise PiezodobTypeError(f"fingerprint: cannot encode a {type(obj).__name__}; "
                                "dataclasses, arrays, numbers, strings, mappings and "
                                "sequences only")


def fingerprint(*objects: Any) -> str:
    """SHA-256 (hex) of the canonical encoding of ``objects`` (module docstring).

    Raises
    ------
    PiezodobTypeError
        An object of a type that has no canonical encoding.
    """
    parts: list[bytes] = []
    for obj in objects:
        _encode(obj, parts)
    h = hashlib.sha256()
    for p in parts:
        h.update(p)
    return h.hexdigest()


def _code_signature() -> tuple[str, str, tuple[str, ...]]:
    """Package version, engine source hash and the source text hashes of the modules
    that compute the model."""
    import importlib

    import piezodob
    from piezodob._c import _core

    texts = []
    for name in _CODE_MODULES:
        try:
            src = inspect.getsourcefile(importlib.import_module(name))
            texts.append(hashlib.sha256(Path(src).read_bytes()).hexdigest() if src else name)
        except (OSError, TypeError):  # no source shipped: the version stands for it
            texts.append(name)
    return piezodob.__version__, str(_core.source_hash()), tuple(texts)


def model_key(bench: Any, settings: Mapping[str, Any]) -> str:
    """The cache key of the model identified on ``bench`` with the identification
    ``settings`` (``input``/``validation``/``model`` tables)."""
    return fingerprint(CACHE_FORMAT, _code_signature(), bench, dict(settings))


def _read(path: Path) -> PlayHysteresis | None:
    from piezodob.experiments.modelio import load_model

    try:
        return load_model(path) if path.is_file() else None
    except (PiezodobError, OSError, ValueError):  # corrupt or foreign: identify again
        return None


def cached_model(bench: Any, settings: Mapping[str, Any],
                 compute: Callable[[], PlayHysteresis], *,
                 directory: Path | bool | None = True,
                 progress: Callable[[str], None] | None = None
                 ) -> tuple[PlayHysteresis, bool]:
    """The model for ``(bench, settings)``: from the cache, else ``compute()`` (then
    stored).

    Parameters
    ----------
    bench : Bench
        The bench the model is identified on (as the experiment uses it).
    settings : mapping
        The identification settings (part of the key).
    compute : callable
        Runs the identification; called only on a miss.
    directory : path, None or True, default True
        The cache folder; ``True``: :func:`cache_dir`; ``None``: no cache.
    progress : callable, optional
        Told, before ``compute()`` runs, that the model is being identified and where
        it will be cached (a first run waits for it; default: quiet).

    Returns
    -------
    model : PlayHysteresis
    hit : bool
        Whether it came from the cache.
    """
    from piezodob._io import atomic_write
    from piezodob.experiments.modelio import model_to_dict

    root = cache_dir() if directory is True else directory
    if root is None or root is False:
        if progress is not None:
            progress(f"identifying the bench's model (no cache: ${CACHE_ENV} is empty)")
        return compute(), False
    try:
        key = model_key(bench, settings)
    except PiezodobTypeError:  # an input without a canonical form: no caching
        return compute(), False
    path = Path(root) / "models" / f"{key}.json"
    hit = _read(path)
    if hit is not None:
        return hit, True
    if progress is not None:
        progress(f"identifying the bench's model (first run; cached in {root})")
    model = compute()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        text = json.dumps(model_to_dict(model))
        atomic_write(path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))
    except (OSError, PiezodobError):  # a read-only or full disk: the model is still good
        pass
    return model, False
