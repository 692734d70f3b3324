"""Identified models as JSON files with a schema version (never pickled).

A model file holds the hysteresis model and, from schema ``/3``, the identified linear
dynamics of loops built around it (``"dynamics"``: a loop's name -- ``"open-loop"``
for the hysteresis compensator alone, or a controller's -- to its
:meth:`~piezodob.control.dynamics.DynamicsModel.to_dict` and ``"identified_from"``,
what it was identified from).  A file without dynamics is written as ``/2``, which
older versions read; ``/1`` and ``/2`` files are read.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from piezodob._io import atomic_write, read_text_file
from piezodob._validation import describe as _show  # one-line, bounded repr
from piezodob.control.dynamics import DynamicsModel
from piezodob.errors import ModelFileError, PiezodobError, PiezodobTypeError
from piezodob.hysteresis import ModifiedPI, PrandtlIshlinskii
from piezodob.hysteresis.base import PlayHysteresis

__all__ = ["MAX_LAG_S", "META_KEYS", "MODEL_SCHEMA", "MODEL_SCHEMA_DYNAMICS", "ModelFileError",
           "add_dynamics", "load_all_dynamics", "load_dynamics", "load_model",
           "load_model_meta", "model_to_dict", "save_model"]

#: schema identifier and version of model files (``/2`` adds the identification's units,
#: ranges, lag and sampling; ``/1`` files are still read)
MODEL_SCHEMA = "piezodob.model/2"
#: the schema of a file with a ``dynamics`` section (``/3``: ``/2`` and the loops'
#: identified dynamics)
MODEL_SCHEMA_DYNAMICS = "piezodob.model/3"
_READABLE = ("piezodob.model/1", MODEL_SCHEMA, MODEL_SCHEMA_DYNAMICS)
#: what a loop's entry of the ``dynamics`` section may hold besides the model
_DYN_EXTRA = "identified_from"
#: a loop's name: "open-loop", a controller's name or an entry point
_LOOP_NAME_MAX = 200
#: the identification metadata of a ``/2`` file (:func:`save_model`'s ``meta``)
META_KEYS = ("units", "input_range", "output_range", "lag", "sampling")
#: The longest lag (and sampling step) a model file may give [s]: a stage's lag behind
#: its drive is milliseconds; ten seconds is no stage's.
MAX_LAG_S = 10.0
#: The most samples a model file's ``sampling`` and ``lag`` may count.
MAX_SAMPLES = 1 << 40


def model_to_dict(model: PlayHysteresis) -> dict[str, Any]:
    """JSON-able description of a classical or modified PI model."""
    d: dict[str, Any] = {"schema": MODEL_SCHEMA, "thresholds": model.thresholds.tolist(),
                         "weights": model.weights.tolist(), "offset": float(model.offset)}
    if isinstance(model, ModifiedPI):
        d["type"] = "modified"
        d["dz_thresholds"] = model.dz_thresholds.tolist()
        d["dz_weights"] = model.dz_weights.tolist()
    elif isinstance(model, PrandtlIshlinskii):
        d["type"] = "classical"
        if model.input_offset:
            d["input_offset"] = float(model.input_offset)
    else:
        raise PiezodobTypeError(f"cannot save a {type(model).__name__}; classical or "
                                "modified PI only")
    return d


def save_model(model: PlayHysteresis, path: str | Path, extra: dict | None = None,
               meta: dict[str, Any] | None = None,
               dynamics: Mapping[str, DynamicsModel | tuple[DynamicsModel, dict[str, Any]]]
               | None = None) -> Path:
    """Write ``model`` (and ``extra`` metadata under ``"fit"``) to ``path`` atomically.

    Parameters
    ----------
    model : PrandtlIshlinskii or ModifiedPI
        The model.
    path : str or path-like
        The file (replaced atomically; a regular file or a new path).
    extra : dict, optional
        JSON-able metadata stored under ``"fit"`` (the fit report).
    meta : dict, optional
        The identification's ``units`` (``{"input": "V", "output": "m"}``),
        ``input_range`` and ``output_range`` (``[lo, hi]``), ``lag`` (``{"samples": ...,
        "seconds": ...}``) and ``sampling`` (``{"n_samples": ..., "dt": ...}``).
    dynamics : mapping, optional
        Loop name (``"open-loop"``, a controller's) to its identified
        :class:`~piezodob.control.dynamics.DynamicsModel`, or to ``(model,
        identified_from)`` with a JSON-able dict of what it was identified from; the file
        is then schema ``/3``.
    """
    d = model_to_dict(model)
    if extra:
        d["fit"] = extra
    for key, value in (meta or {}).items():
        if key not in META_KEYS:
            raise ModelFileError(f"save_model: unknown metadata key {key!r}; allowed: "
                                 f"{', '.join(META_KEYS)}")
        d[key] = value
    if dynamics:
        d["schema"] = MODEL_SCHEMA_DYNAMICS
        d["dynamics"] = {_loop_name("save_model", loop): _dyn_entry(v)
                         for loop, v in dynamics.items()}
    return _write(path, d)


def _write(path: str | Path, d: dict[str, Any]) -> Path:
    def write(tmp: str) -> None:
        Path(tmp).write_text(json.dumps(d, indent=2) + "\n", encoding="utf-8")

    return atomic_write(path, write)


def _loop_name(where: str, loop: object) -> str:
    if not isinstance(loop, str) or not loop or len(loop) > _LOOP_NAME_MAX:
        raise ModelFileError(f"{where}: a loop's name must be a non-empty string of at most "
                             f"{_LOOP_NAME_MAX} characters, got {_show(loop)}")
    return loop


def _dyn_entry(value: DynamicsModel | tuple[DynamicsModel, dict[str, Any]]) -> dict[str, Any]:
    model, info = value if isinstance(value, tuple) else (value, {})
    if not isinstance(model, DynamicsModel):
        raise PiezodobTypeError(f"dynamics must be DynamicsModel values, got "
                                f"{type(model).__name__}")
    return {**model.to_dict(), _DYN_EXTRA: dict(info)}


def add_dynamics(path: str | Path, loop: str, model: DynamicsModel,
                 identified_from: dict[str, Any] | None = None) -> Path:
    """Add (or replace) the dynamics of ``loop`` in the model file ``path`` (atomically;
    the file becomes schema ``/3``, everything else is kept as it was).

    Parameters
    ----------
    path : str or path-like
        The model file (valid: :func:`load_model`'s checks).
    loop : str
        The loop's name.
    model : DynamicsModel
        Its identified dynamics.
    identified_from : dict, optional
        JSON-able: what it was identified from.

    Raises
    ------
    ModelFileError
        The file is not a valid model file (:func:`load_model`'s checks).
    """
    p = Path(path)
    _read(p)  # the whole file validated first
    data = json.loads(read_text_file(p, ModelFileError, max_bytes=_MAX_BYTES))
    dyn = dict(data.get("dynamics", {}))
    dyn[_loop_name(str(p), loop)] = _dyn_entry((model, identified_from or {}))
    data["schema"] = MODEL_SCHEMA_DYNAMICS
    data["dynamics"] = dyn
    return _write(p, data)


def load_all_dynamics(path: str | Path) -> dict[str, tuple[DynamicsModel, dict[str, Any]]]:
    """Every loop's dynamics in a model file: ``{loop: (model, identified_from)}`` (empty
    for a file without a ``dynamics`` section).

    Parameters
    ----------
    path : str or path-like
        The model file.

    Raises
    ------
    ModelFileError
        Naming the file and the key, on any malformed entry.
    """
    return _read(path)[2]


def load_dynamics(path: str | Path, loop: str = "open-loop") -> DynamicsModel:
    """The identified dynamics of ``loop`` in a model file.

    Parameters
    ----------
    path : str or path-like
        The model file.
    loop : str, default "open-loop"
        ``"open-loop"`` (the hysteresis compensator alone), a controller's name, or
        ``"servo"`` (a PI controller's own servo, of ``hw identify --dynamics``).

    Raises
    ------
    ModelFileError
        A file without dynamics or without that loop (the message lists the loops it
        has and says how to identify them), or a malformed entry.
    """
    loops = _read(path)[2]
    if loop not in loops:
        have = ", ".join(sorted(loops)) or "none"
        raise ModelFileError(f"{path}: no dynamics of loop {_show(loop)} (the file has: "
                             f"{have}); identify them with `piezodob identify --dynamics"
                             f"{'' if loop == 'open-loop' else ' --controller ' + loop}`")
    return loops[loop][0]


def _is_finite(x: object) -> bool:
    """A real number that is finite as a float (JSON integers are unbounded)."""
    if not isinstance(x, int | float) or isinstance(x, bool):
        return False
    try:
        return math.isfinite(x)
    except OverflowError:  # an integer beyond the float range
        return False


def _floats(path: Path, data: dict, key: str) -> list[float]:
    v = data.get(key)
    if not isinstance(v, list) or not v or not all(_is_finite(x) for x in v):
        raise ModelFileError(f"{path}: key '{key}': expected a non-empty list of finite "
                             f"numbers, got {_show(v)}")
    return [float(x) for x in v]


def load_model(path: str | Path) -> PlayHysteresis:
    """Read a model file written by :func:`save_model` (validated; one-line errors).

    Parameters
    ----------
    path : str or path-like
        The model file (JSON, at most 64 MiB)."""
    return _read(path)[0]


#: the largest model file read [bytes]
_MAX_BYTES = 64 * 1024 * 1024


def load_model_meta(path: str | Path) -> dict[str, Any]:
    """The identification metadata of a model file (:data:`META_KEYS`; empty for a
    ``/1`` file), the ranges validated as ``[lo, hi]`` pairs.

    Parameters
    ----------
    path : str or path-like
        The model file.
    """
    return _read(path)[1]


_Dyn = dict[str, tuple[DynamicsModel, dict[str, Any]]]


def _read(path: str | Path) -> tuple[PlayHysteresis, dict[str, Any], _Dyn]:
    p = Path(path)
    text = read_text_file(p, ModelFileError, max_bytes=_MAX_BYTES)
    if not text.strip():
        raise ModelFileError(f"{p}: empty model file")
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ModelFileError(f"{p}: line {exc.lineno}: invalid JSON: {exc.msg}") from None
    except ValueError as exc:  # an integer with more than 4300 digits
        raise ModelFileError(f"{p}: invalid JSON value: {str(exc).split(':')[0]}") from None
    except RecursionError:
        raise ModelFileError(f"{p}: invalid JSON: arrays or objects nested too deeply") from None
    if not isinstance(data, dict):
        raise ModelFileError(f"{p}: expected a JSON object, got a {type(data).__name__}")
    if data.get("schema") not in _READABLE:
        raise ModelFileError(f"{p}: key 'schema': expected one of "
                             f"{', '.join(map(repr, _READABLE))}, got "
                             f"{_show(data.get('schema'))}")
    allowed = {"schema", "type", "thresholds", "weights", "offset", "dz_thresholds",
               "dz_weights", "fit", "input_offset", *META_KEYS}
    if data["schema"] == MODEL_SCHEMA_DYNAMICS:
        allowed.add("dynamics")
    for key in data:
        if key not in allowed:
            raise ModelFileError(f"{p}: unknown key {_show(key)}; allowed: "
                                 f"{', '.join(sorted(allowed))}")
    kind = data.get("type")
    r, w = _floats(p, data, "thresholds"), _floats(p, data, "weights")
    off = data.get("offset", 0.0)
    if not _is_finite(off):
        raise ModelFileError(f"{p}: key 'offset': expected a finite number, got {_show(off)}")
    try:
        if kind == "classical":
            c_in = data.get("input_offset", 0.0)
            if not _is_finite(c_in):
                raise ModelFileError(f"{p}: key 'input_offset': expected a finite number, "
                                     f"got {_show(c_in)}")
            model: PlayHysteresis = PrandtlIshlinskii(np.array(r), np.array(w), offset=off,
                                                      input_offset=c_in)
        elif kind == "modified":
            model = ModifiedPI(np.array(r), np.array(w),
                               np.array(_floats(p, data, "dz_thresholds")),
                               np.array(_floats(p, data, "dz_weights")), offset=off)
        else:
            raise ModelFileError(f"{p}: key 'type': expected 'classical' or 'modified', "
                                 f"got {_show(kind)}")
        model.inverse()
    except PiezodobError as exc:
        if isinstance(exc, ModelFileError):
            raise
        raise ModelFileError(f"{p}: {exc}") from None
    meta = {k: data[k] for k in META_KEYS if k in data}
    for key in ("input_range", "output_range"):
        if key in meta:
            pair = meta[key]
            if not (isinstance(pair, list) and len(pair) == 2 and all(map(_is_finite, pair))
                    and pair[0] < pair[1]):
                raise ModelFileError(f"{p}: key {key!r}: expected [lo, hi] with lo < hi, got "
                                     f"{_show(pair)}")
    _check_meta(p, meta)
    return model, meta, _read_dynamics(p, data.get("dynamics", {}))


def _read_dynamics(p: Path, sec: object) -> _Dyn:
    """The ``dynamics`` section, each loop's entry validated (ModelFileError naming the
    file and the key)."""
    if not isinstance(sec, dict):
        raise ModelFileError(f"{p}: key 'dynamics': expected an object of loops, got "
                             f"{_show(sec)}")
    out: _Dyn = {}
    for loop, entry in sec.items():
        where = f"{p}: dynamics.{loop}"
        _loop_name(where, loop)
        if not isinstance(entry, dict):
            raise ModelFileError(f"{where}: expected an object, got {_show(entry)}")
        info = entry.get(_DYN_EXTRA, {})
        if not isinstance(info, dict):
            raise ModelFileError(f"{where}.{_DYN_EXTRA}: expected an object, got "
                                 f"{_show(info)}")
        body = {k: v for k, v in entry.items() if k != _DYN_EXTRA}
        out[loop] = (DynamicsModel.from_dict(body, where), info)
    return out


def _section(path: Path, meta: dict[str, Any], key: str, fields: tuple[str, ...]
             ) -> dict[str, Any] | None:
    """``meta[key]`` as an object with only ``fields`` (``None`` if absent)."""
    sec = meta.get(key)
    if sec is None:
        return None
    if not isinstance(sec, dict):
        raise ModelFileError(f"{path}: key {key!r}: expected an object with "
                             f"{', '.join(fields)}, got {_show(sec)}")
    for k in sec:
        if k not in fields:
            raise ModelFileError(f"{path}: unknown key {key}.{_show(k)}; allowed: "
                                 f"{', '.join(fields)}")
    return sec


def _check_meta(path: Path, meta: dict[str, Any]) -> None:
    """The identification metadata field by field: the units the package writes (a
    model from volts to metres), a lag of whole samples within :data:`MAX_LAG_S`, a
    sampling of at least one sample at a positive step."""
    units = _section(path, meta, "units", ("input", "output"))
    if units is not None:
        for k, unit in (("input", "V"), ("output", "m")):
            if k in units and units[k] != unit:
                raise ModelFileError(f"{path}: key 'units.{k}': expected {unit!r} (a model "
                                     f"from volts to metres), got {_show(units[k])}")
    sampling = _section(path, meta, "sampling", ("n_samples", "dt"))
    dt = None
    if sampling is not None:
        n = sampling.get("n_samples")
        if n is not None and not (_is_int(n) and 1 <= n <= MAX_SAMPLES):
            raise ModelFileError(f"{path}: key 'sampling.n_samples': expected an integer in "
                                 f"[1, {MAX_SAMPLES}], got {_show(n)}")
        dt = sampling.get("dt")
        if dt is not None and not (_is_finite(dt) and 0 < dt <= MAX_LAG_S):
            raise ModelFileError(f"{path}: key 'sampling.dt': expected a number of seconds "
                                 f"in (0, {MAX_LAG_S:g}] or null, got {_show(dt)}")
    lag = _section(path, meta, "lag", ("samples", "seconds"))
    if lag is not None:
        n = lag.get("samples")
        if n is not None and not (_is_int(n) and 0 <= n <= MAX_SAMPLES):
            raise ModelFileError(f"{path}: key 'lag.samples': expected an integer in "
                                 f"[0, {MAX_SAMPLES}], got {_show(n)}")
        sec = lag.get("seconds")
        if sec is not None and not (_is_finite(sec) and 0 <= sec <= MAX_LAG_S):
            raise ModelFileError(f"{path}: key 'lag.seconds': expected a number of seconds "
                                 f"in [0, {MAX_LAG_S:g}] or null, got {_show(sec)}")


def _is_int(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)
