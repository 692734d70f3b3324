"""Reference shaping: feedforward tables and the wrappers that give a built-in controller
a shaped reference.

Feedforward and learning in piezodob act on the loop's *input*: every built-in controller
takes the reference and its two derivatives ``(r, r', r'')`` each tick, and a wrapper
gives the controller it wraps (the *inner* controller) the shaped reference

.. math::

    \\tilde r_k = r_k + \\delta_k, \\quad \\tilde r'_k = r'_k + \\delta'_k, \\quad
    \\tilde r''_k = r''_k + \\delta''_k

while the loop keeps the target ``r`` for its error and metrics (the loop itself is
unchanged: it passes the target, the wrapper shapes it).  Two wrappers:

:class:`Shaped`
    ``delta`` from a :class:`FeedforwardTable` (data: learned by ILC, computed by a
    stable inversion, ...), row ``k`` at tick ``k`` (:meth:`FeedforwardTable.row`).
:class:`Repetitive`
    plug-in repetitive control: ``delta = u``, an internal model of the period ``N``
    with a zero-phase FIR ``Q`` and a phase lead (``docs/theory.md``, "Repetitive
    control"), learned from the error while it runs.

Both are compiled kinds of the C engine (``pzd_law_shaping.h``: a pre-step that computes
the shaped reference, then the inner controller's own law), which ``export-c`` ships; the
Python engine calls the same C (:mod:`piezodob._c._control`).  Their vectors:

parameters
    the wrapper's head (:data:`SHAPED_PARAMS` / :data:`REPETITIVE_PARAMS`, which say
    where the rest lies), then (Repetitive) the ``Q`` coefficients, then the inner
    controller's own parameters (its stored offsets stay relative to their start), then
    (Shaped) the table, row-major ``(n, 3)``;
state
    the wrapper's (:data:`SHAPED_STATE`: the row of the tick; :data:`REPETITIVE_STATE`
    and its two ring buffers), then the inner controller's state;
signals
    the inner controller's, then ``r_shaped`` (the shaped reference ``r~_k``).

The wrappers count their own ticks (the table's row, the ring buffers' positions are in
the state, reset with it), so the row of tick ``k`` is the row of the ``k``-th step after
``initial_state()`` -- the simulator's tick -- whatever counter the caller keeps.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from piezodob._c._control import step as _c_step
from piezodob._io import atomic_write, read_text_file
from piezodob._validation import check_finite, check_int, check_positive, describe
from piezodob.control.base import KIND_REPETITIVE, KIND_SHAPED, KernelStep
from piezodob.errors import DataError, ParameterError, PiezodobTypeError
from piezodob.layout import Layout

__all__ = ["FEEDFORWARD_FORMAT", "FEEDFORWARD_VERSION", "MAX_PERIOD", "MAX_ROWS",
           "REPETITIVE_PARAMS", "REPETITIVE_STATE", "SHAPED_PARAMS", "SHAPED_STATE",
           "SHAPING_INNER", "FeedforwardTable", "Repetitive", "Shaped", "load_table",
           "save_table"]

#: the ``format`` key of a feedforward table file
FEEDFORWARD_FORMAT = "piezodob-feedforward"
#: the file version :func:`save_table` writes and :func:`load_table` reads
FEEDFORWARD_VERSION = 1
#: largest number of rows of a table (and of a repetitive controller's period): every
#: index stays an exact integer in the single-precision export's state (2**24)
MAX_ROWS = 2**24
#: largest table file :func:`load_table` reads [bytes]
MAX_TABLE_BYTES = 1024 * 1024 * 1024
#: the columns of a table: the shaping offset and its first two derivatives
COLUMNS = ("delta", "delta_d", "delta_dd")
#: largest ``|delta|`` [m], ``|delta'|`` [m/s], ``|delta''|`` [m/s^2] of a table: the piezo
#: loop's reference limits (``piezodob.sim.loop.PIEZO_REFERENCE_LIMITS``)
TABLE_LIMITS = (1.0, 1e6, 1e12)
#: magnitudes below this (the smallest normal single-precision number) are stored as 0:
#: no stage resolves them, and the single-precision export could not hold them
TABLE_TINY = 2.0**-126

#: where a wrapper's inner controller lies in the wrapper's vectors (the first block of
#: every wrapper's parameter head): its kind, the offset and size of its parameters, the
#: offset and size of its state, its number of signals
SHAPING_INNER = Layout("shaping_inner", ["kind", "p0", "n_p", "s0", "n_s", "n_sig"])
#: :class:`Shaped` parameter head: the inner block, the table's offset and rows, periodic
SHAPED_PARAMS = Layout("shaped_params", [("inner", SHAPING_INNER), "table0", "n_rows",
                                         "periodic"])
#: :class:`Shaped` state head: the table row of the next tick (``n_rows`` once a
#: non-periodic table is done)
SHAPED_STATE = Layout("shaped_state", ["row"])
#: the signal every wrapper adds after its inner controller's
R_SHAPED = "r_shaped"


def _ts_ok(Ts: object, where: str) -> float:
    x = check_positive(where, Ts)
    if x > 1.0:
        raise ParameterError(f"{where} must be a sampling period in (0, 1] s, got {x!r}")
    return x


@dataclass(frozen=True, eq=False)
class FeedforwardTable:
    """A reference-shaping table: one row ``(delta, delta', delta'')`` per tick.

    Parameters
    ----------
    delta : array_like, shape (n, 3)
        The shaping offset and its first two derivatives at each tick [m, m/s,
        m/s^2], finite, within :data:`TABLE_LIMITS`, ``1 <= n <=`` :data:`MAX_ROWS`;
        magnitudes below :data:`TABLE_TINY` (1.2e-38) are stored as +0.0.
    Ts : float
        The sampling period of the rows [s], in (0, 1].
    periodic : bool
        Whether the table repeats: the row of tick ``k`` is ``delta[k % n]``; else
        ``delta[k]`` for ``k < n`` and zeros after (:meth:`row`).
    meta : mapping, optional
        What the table was made from (scenario, controller, method, ...): JSON-able
        (strings as keys), stored in the file as it is.

    Raises
    ------
    DataError
        A ``delta`` of another shape, empty, too long, not finite or beyond
        :data:`TABLE_LIMITS`.
    ParameterError
        A bad ``Ts``.
    PiezodobTypeError
        ``periodic`` not a bool, ``meta`` not a mapping.
    """

    delta: np.ndarray
    Ts: float
    periodic: bool
    meta: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        try:
            a = np.array(self.delta, dtype=np.float64, order="C", copy=True)
        except (TypeError, ValueError, OverflowError) as exc:
            raise PiezodobTypeError(f"FeedforwardTable.delta must be an (n, 3) array of "
                                    f"real numbers ({exc})") from None
        if a.ndim != 2 or a.shape[1] != 3 or not 1 <= a.shape[0] <= MAX_ROWS:
            raise DataError(f"FeedforwardTable.delta must have shape (n, 3) with 1 <= n <= "
                            f"{MAX_ROWS} (rows: delta, delta', delta''), got shape {a.shape}")
        bad = ~np.isfinite(a)
        if bad.any():
            i, j = (int(v) for v in np.argwhere(bad)[0])
            raise DataError(f"FeedforwardTable.delta[{i}, {j}] ({COLUMNS[j]}) is "
                            f"{float(a[i, j])!r}; every value must be finite")
        big = np.abs(a) > np.array(TABLE_LIMITS)
        if big.any():
            i, j = (int(v) for v in np.argwhere(big)[0])
            raise DataError(f"FeedforwardTable.delta[{i}, {j}] ({COLUMNS[j]}) is "
                            f"{float(a[i, j])!r}; at most {TABLE_LIMITS[j]:g} in magnitude "
                            "(m, m/s, m/s^2: check the units)")
        a[np.abs(a) < TABLE_TINY] = 0.0  # signed zeros and subnormals too: +0.0
        a.setflags(write=False)
        object.__setattr__(self, "delta", a)
        object.__setattr__(self, "Ts", _ts_ok(self.Ts, "FeedforwardTable.Ts"))
        if not isinstance(self.periodic, bool | np.bool_):
            raise PiezodobTypeError(f"FeedforwardTable.periodic must be True or False, got "
                                    f"{describe(self.periodic, 40)}")
        object.__setattr__(self, "periodic", bool(self.periodic))
        if not isinstance(self.meta, Mapping) or not all(isinstance(k, str)
                                                         for k in self.meta):
            raise PiezodobTypeError(f"FeedforwardTable.meta must be a mapping with string "
                                    f"keys, got {describe(self.meta, 60)}")
        object.__setattr__(self, "meta", dict(self.meta))  # a copy (picklable)

    @property
    def n_rows(self) -> int:
        """The number of rows ``n``."""
        return int(self.delta.shape[0])

    def row(self, k: int) -> np.ndarray:
        """The row ``(delta, delta', delta'')`` of tick ``k`` (a copy).

        ``delta[k % n]`` for a periodic table; ``delta[k]`` for ``k < n`` and zeros
        after, otherwise.

        Raises
        ------
        PiezodobTypeError, ParameterError
            ``k`` not an integer >= 0.
        """
        k = check_int("k", k, minimum=0)
        n = self.n_rows
        if self.periodic:
            return self.delta[k % n].copy()
        return self.delta[k].copy() if k < n else np.zeros(3)

    @classmethod
    def zeros(cls, n: int, Ts: float, periodic: bool = True,
              meta: Mapping[str, Any] | None = None) -> FeedforwardTable:
        """A table of ``n`` zero rows (shaping that changes nothing)."""
        n = check_int("n", n, minimum=1, maximum=MAX_ROWS)
        return cls(np.zeros((n, 3)), Ts, periodic, meta or {})


def save_table(table: FeedforwardTable, path: str | os.PathLike[str]) -> None:
    """Write ``table`` as JSON (format :data:`FEEDFORWARD_FORMAT`, version
    :data:`FEEDFORWARD_VERSION`), atomically.

    Every float is written with ``repr`` precision, so :func:`load_table` gives the
    same table bit for bit.  The object's keys: ``format``, ``version``, ``Ts``,
    ``periodic``, ``columns`` (``["delta", "delta_d", "delta_dd"]``), ``n_rows``,
    ``meta`` and ``delta`` (a list of ``[delta, delta', delta'']`` rows).

    Parameters
    ----------
    table : FeedforwardTable
        The table.
    path : str or path-like
        The file to write (its folder must exist).

    Raises
    ------
    PiezodobTypeError
        ``table`` is not a FeedforwardTable.
    ParameterError
        ``meta`` that is not JSON-able (or holds a NaN or an infinity).
    OutputPathError
        The destination exists and is not a regular file.
    """
    if not isinstance(table, FeedforwardTable):
        raise PiezodobTypeError(f"save_table: table must be a FeedforwardTable, got "
                                f"{type(table).__name__}")
    try:
        meta = json.dumps(dict(table.meta), allow_nan=False, sort_keys=True)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"save_table: the table's meta is not JSON-able ({exc})") from None
    head = json.dumps({"format": FEEDFORWARD_FORMAT, "version": FEEDFORWARD_VERSION,
                       "Ts": table.Ts, "periodic": table.periodic, "columns": list(COLUMNS),
                       "n_rows": table.n_rows}, allow_nan=False)
    rows = ",\n".join(f"[{r[0]!r}, {r[1]!r}, {r[2]!r}]" for r in table.delta.tolist())
    text = f"{head[:-1]}, \"meta\": {meta},\n\"delta\": [\n{rows}\n]}}\n"

    def write(tmp: str) -> None:
        Path(tmp).write_text(text, encoding="utf-8")

    atomic_write(path, write)


def _reject_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a number JSON allows")


def _is_real(x: object) -> bool:
    return type(x) in (int, float) and math.isfinite(x)  # type: ignore[arg-type]


def load_table(path: str | os.PathLike[str]) -> FeedforwardTable:
    """Read a table written by :func:`save_table` (validated; one-line errors).

    Parameters
    ----------
    path : str or path-like
        The file (JSON, at most :data:`MAX_TABLE_BYTES`).

    Returns
    -------
    FeedforwardTable

    Raises
    ------
    DataError
        Naming the file and the key (and the row and column index) of anything wrong:
        unreadable, not JSON, another format or version, a missing key, a row that is
        not three finite numbers, a bad ``Ts``.
    """
    p = Path(path)
    text = read_text_file(p, DataError, max_bytes=MAX_TABLE_BYTES)
    if not text.strip():
        raise DataError(f"{p}: empty feedforward table file")
    try:
        data = json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as exc:
        raise DataError(f"{p}: line {exc.lineno}: invalid JSON: {exc.msg}") from None
    except ValueError as exc:  # NaN/Infinity, an integer with too many digits
        raise DataError(f"{p}: invalid JSON value: {exc}") from None
    except RecursionError:
        raise DataError(f"{p}: invalid JSON: arrays or objects nested too deeply") from None
    if not isinstance(data, dict):
        raise DataError(f"{p}: expected a JSON object, got a {type(data).__name__}")
    if data.get("format") != FEEDFORWARD_FORMAT:
        raise DataError(f"{p}: key 'format': expected {FEEDFORWARD_FORMAT!r}, got "
                        f"{describe(data.get('format'), 60)}")
    version = data.get("version")
    if type(version) is not int or version != FEEDFORWARD_VERSION:
        raise DataError(f"{p}: key 'version': this piezodob reads version "
                        f"{FEEDFORWARD_VERSION}, got {describe(version, 40)}")
    for key in ("Ts", "periodic", "delta"):
        if key not in data:
            raise DataError(f"{p}: key {key!r} is missing")
    Ts = data["Ts"]
    if not _is_real(Ts) or not 0.0 < float(Ts) <= 1.0:
        raise DataError(f"{p}: key 'Ts': expected a sampling period in (0, 1] s, got "
                        f"{describe(Ts, 40)}")
    periodic = data["periodic"]
    if not isinstance(periodic, bool):
        raise DataError(f"{p}: key 'periodic': expected true or false, got "
                        f"{describe(periodic, 40)}")
    if "columns" in data and data["columns"] != list(COLUMNS):
        raise DataError(f"{p}: key 'columns': expected {list(COLUMNS)}, got "
                        f"{describe(data['columns'], 80)}")
    meta = data.get("meta", {})
    if not isinstance(meta, dict):
        raise DataError(f"{p}: key 'meta': expected an object, got a {type(meta).__name__}")
    rows = data["delta"]
    if not isinstance(rows, list) or not 1 <= len(rows) <= MAX_ROWS:
        raise DataError(f"{p}: key 'delta': expected a list of 1 to {MAX_ROWS} rows, got "
                        f"{describe(rows, 60) if not isinstance(rows, list) else len(rows)}")
    for i, r in enumerate(rows):
        if not isinstance(r, list) or len(r) != 3:
            raise DataError(f"{p}: key 'delta', row {i}: expected [delta, delta_d, "
                            f"delta_dd], got {describe(r, 60)}")
        for j, x in enumerate(r):
            if not _is_real(x):
                raise DataError(f"{p}: key 'delta', row {i}, column {j} ({COLUMNS[j]}): "
                                f"expected a finite number, got {describe(x, 40)}")
    n = data.get("n_rows", len(rows))
    if type(n) is not int or n != len(rows):
        raise DataError(f"{p}: key 'n_rows': {describe(n, 40)} but key 'delta' has "
                        f"{len(rows)} rows")
    try:
        return FeedforwardTable(np.array(rows, dtype=np.float64), float(Ts), periodic, meta)
    except (ParameterError, DataError) as exc:  # e.g. a value beyond the float range
        raise DataError(f"{p}: {exc}") from None


def _check_inner(inner: object, who: str) -> Any:
    """The inner controller of a wrapper: a built-in compiled controller of the piezo
    loop (one coordinate, three reference rows), not itself a wrapper."""
    from piezodob.control.basic import LinearFeedback
    from piezodob.control.compiled import COMPILED_KINDS, builtin_classes

    kind = getattr(inner, "kind", None)
    if isinstance(inner, _Wrapper):
        raise ParameterError(f"{who}: the inner controller is itself a reference-shaping "
                             f"wrapper ({type(inner).__name__}); wrap a built-in controller "
                             "once (a table and repetitive control: add their shaping into "
                             "one table)")
    if (isinstance(kind, bool) or not isinstance(kind, int) or kind not in COMPILED_KINDS
            or type(inner) not in builtin_classes(kind)):
        raise PiezodobTypeError(
            f"{who}: the inner controller must be a built-in controller (InverseFeedforward, "
            f"PIDFeedforward, PiezoSMC, PiezoSMC1, ADRCFeedforward, ADRC1Feedforward, "
            f"LinearFeedback, OpenLoop), got {type(inner).__name__}")
    if isinstance(inner, LinearFeedback) and inner.n_coords != 1:
        raise ParameterError(f"{who}: a LinearFeedback inner controller must have one "
                             f"coordinate (the piezo loop's), got n_coords={inner.n_coords}")
    return inner


class _Wrapper(KernelStep):
    """What the two wrappers share: the inner controller's members, the signals, the C
    step on the packed vectors (``_packed``, built once: the wrappers are immutable)."""

    inner: Any
    kind: ClassVar[int]
    if TYPE_CHECKING:
        _packed: np.ndarray
        _state0: np.ndarray

    @property
    def uses_oracle(self) -> bool:
        """The inner controller's."""
        return bool(self.inner.uses_oracle)

    @property
    def signal_names(self) -> tuple[str, ...]:
        """The inner controller's signals, then ``r_shaped``."""
        return (*tuple(self.inner.signal_names), R_SHAPED)

    def _inner_block(self, p0: int, s0: int) -> np.ndarray:
        inner = self.inner
        return SHAPING_INNER.pack(kind=float(inner.kind), p0=float(p0),
                                  n_p=float(inner.params().size), s0=float(s0),
                                  n_s=float(inner.initial_state().size),
                                  n_sig=float(len(inner.signal_names)))

    def params(self) -> np.ndarray:
        """The packed parameter vector (module docstring)."""
        return self._packed.copy()

    def initial_state(self) -> np.ndarray:
        """The wrapper's reset state, then the inner controller's initial state."""
        return self._state0.copy()

    def _kernel_step(self, state: np.ndarray, k: int, y: np.ndarray, ref: np.ndarray,
                     oracle: np.ndarray, u_out: np.ndarray, sig: np.ndarray) -> None:
        """The C step of :meth:`step` (:mod:`piezodob._c._control`; C-contiguous arrays:
        the simulator's own)."""
        _c_step(self.kind, self._packed, state, k, y, ref, oracle, u_out, sig)


@dataclass(frozen=True, eq=False)
class Shaped(_Wrapper):
    """A built-in controller given the reference shaped by a feedforward table.

    At tick ``k`` the inner controller receives ``(r + delta, r' + delta', r'' +
    delta'')`` with ``(delta, delta', delta'') = table.row(k)``; the loop's error and
    metrics stay against ``r``.  With a table of zeros it is the inner controller,
    bit for bit.

    Parameters
    ----------
    inner : Controller
        A built-in controller (its class exactly: ``InverseFeedforward``,
        ``PIDFeedforward``, ``PiezoSMC``, ``PiezoSMC1``, ``ADRCFeedforward``,
        ``ADRC1Feedforward``, a one-coordinate ``LinearFeedback`` or ``OpenLoop``).
    table : FeedforwardTable
        The shaping, at the inner controller's period.

    Raises
    ------
    PiezodobTypeError
        An inner controller that is not a built-in one, a table that is not a
        FeedforwardTable.
    ParameterError
        A wrapper as the inner controller, a table of another period.

    Notes
    -----
    The pre-step is C: ``pzd_shape_table`` in ``pzd_law_shaping.h`` (kind
    :data:`~piezodob.control.base.KIND_SHAPED`), then the inner controller's law.
    Signals: the inner controller's, then ``r_shaped`` (``r + delta``).  State: the
    table row of the next tick (:data:`SHAPED_STATE`), then the inner controller's.
    """

    inner: Any
    table: FeedforwardTable

    kind: ClassVar[int] = KIND_SHAPED

    def __post_init__(self) -> None:
        inner = _check_inner(self.inner, "Shaped")
        if not isinstance(self.table, FeedforwardTable):
            raise PiezodobTypeError(f"Shaped: table must be a FeedforwardTable, got "
                                    f"{type(self.table).__name__}")
        its = inner.Ts
        if its is not None and abs(float(its) - self.table.Ts) > 1e-9 * float(its):
            raise ParameterError(f"Shaped: the table's period Ts = {self.table.Ts:g} s is not "
                                 f"the inner controller's ({float(its):g} s)")
        ip = np.asarray(inner.params(), dtype=np.float64)
        p0 = SHAPED_PARAMS.size
        head = SHAPED_PARAMS.pack(inner=self._inner_block(p0, SHAPED_STATE.size),
                                  table0=float(p0 + ip.size), n_rows=float(self.table.n_rows),
                                  periodic=1.0 if self.table.periodic else 0.0)
        packed = np.concatenate([head, ip, self.table.delta.ravel()])
        packed.setflags(write=False)
        state0 = np.concatenate([SHAPED_STATE.pack(row=0.0), inner.initial_state()])
        object.__setattr__(self, "_packed", packed)
        object.__setattr__(self, "_state0", state0)

    @property
    def Ts(self) -> float:  # noqa: N802 - the sampling period's usual name
        """The inner controller's period (the table's for an open loop)."""
        its = self.inner.Ts
        return float(its) if its is not None else self.table.Ts


#: :class:`Repetitive` parameter head: the inner block; the period ``N`` [ticks], the
#: learning gain, the lead [ticks], ``Q``'s half-length ``m`` and its coefficients'
#: offset ``q0``, the limit of ``|u|`` [m], ``Ts``; the rings of ``u`` and ``e``: their
#: lengths ``lu``, ``le`` and offsets ``u0``, ``e0`` in the state
REPETITIVE_PARAMS = Layout("repetitive_params", [
    ("inner", SHAPING_INNER), "period", "gain", "lead", "m", "q0", "limit", "Ts", "lu", "u0",
    "le", "e0", "start_tick"])
#: :class:`Repetitive` state head: the ring slots of ``u_k`` and of ``e_k``, the ticks
#: counted until ``start_tick`` (the rings follow, then the inner controller's state)
REPETITIVE_STATE = Layout("repetitive_state", ["iu", "ie", "n"])
#: the longest period of a repetitive controller [ticks] (its rings: 16 bytes a tick)
MAX_PERIOD = 1_000_000
#: the longest ``Q`` filter (``2 m + 1`` coefficients)
MAX_Q = 129


def _check_q(q: object) -> np.ndarray:
    a: np.ndarray | None = None
    if not isinstance(q, str | bytes):
        try:
            a = np.array(q, dtype=np.float64)
        except (TypeError, ValueError, OverflowError):
            a = None
    if a is None or a.ndim != 1:
        raise PiezodobTypeError(f"Repetitive: q must be a sequence of real numbers, got "
                                f"{describe(q, 60)}")
    if a.size % 2 != 1 or a.size > MAX_Q or not np.isfinite(a).all():
        raise ParameterError(f"Repetitive: q must be an odd number (1 to {MAX_Q}) of finite "
                             f"coefficients q_-m..q_m, got {describe(q, 60)}")
    if not np.array_equal(a, a[::-1]):
        raise ParameterError(f"Repetitive: q must be symmetric (q_-j == q_j: a zero-phase "
                             f"filter), got {describe(q, 60)}")
    if not float(np.abs(a).sum()) <= 1.0 + 1e-12:
        raise ParameterError(f"Repetitive: the |coefficients| of q must sum to at most 1 "
                             f"(|Q| <= 1 at every frequency), got {float(np.abs(a).sum())!r}")
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Repetitive(_Wrapper):
    """Plug-in repetitive control around a built-in controller: the reference shaped
    by an internal model of the period ``N``, learned from the error as it runs.

    With ``e_k = r_k - y_k`` (0 for a NaN or invalid sample, and before ``start_tick``),

    .. math::

        u_k = \\sum_{j=-m}^{m} q_j \\left(u_{k-N+j} + g\\, e_{k-N+j+\\ell}\\right),
        \\quad |u_k| \\le u_{max},

    and the inner controller is given ``r~ = r + u_k``, ``r~' = r' + (u_{k+1} -
    u_{k-1}) / (2 Ts)``, ``r~'' = r'' + (u_{k+1} - 2 u_k + u_{k-1}) / Ts^2`` (``u_{k+1}``
    needs errors up to ``k`` only: ``N >= m + lead + 1``); ``u`` and ``e`` are zero
    before tick 0.  Derivation and the stability condition ``|Q (1 - g z^lead T)| < 1``
    (``T`` the loop's dynamics from the reference it is given to the measurement):
    ``docs/theory.md``, "Repetitive control".

    Parameters
    ----------
    inner : Controller
        A built-in controller (as for :class:`Shaped`) with a period ``Ts``.
    period_ticks : int
        The reference's period ``N`` [ticks], ``m + lead + 1 <= N <=``
        :data:`MAX_PERIOD`.
    gain : float, default 0.3
        The learning gain ``g``, in [0, 2] (0.3 with ``lead = 1`` converges around every
        built-in controller on the default bench).
    lead : int, default 1
        The phase lead ``l`` [ticks] >= 0 (the loop's lag to compensate: about its delay
        plus its group delay).
    q : sequence of float, default (0.25, 0.5, 0.25)
        The zero-phase FIR ``Q``: ``q_-m..q_m``, symmetric, ``sum |q_j| <= 1``
        (``(1,)``: the pure internal model).
    limit : float, default 10e-6
        The largest ``|u|`` [m], > 0.
    start_tick : int, default 0
        The first tick whose error is learned (``e_k = 0`` before it: a start from rest
        that is not part of the periodic motion is not learned), 0 to
        :data:`MAX_ROWS`.

    Raises
    ------
    PiezodobTypeError, ParameterError
        Naming the bad argument and what is allowed.

    Notes
    -----
    The pre-step is C: ``pzd_shape_repetitive`` in ``pzd_law_shaping.h`` (kind
    :data:`~piezodob.control.base.KIND_REPETITIVE`), then the inner controller's law.
    Signals: the inner controller's, then ``r_shaped`` (``r + u_k``).  State:
    :data:`REPETITIVE_STATE`, the ring of ``u`` (``N + m + 2`` slots) and of ``e``
    (``N + m + 1``), then the inner controller's state.
    """

    inner: Any
    period_ticks: int
    gain: float = 0.3
    lead: int = 1
    q: tuple[float, ...] = (0.25, 0.5, 0.25)
    limit: float = 10e-6
    start_tick: int = 0

    kind: ClassVar[int] = KIND_REPETITIVE

    def __post_init__(self) -> None:
        inner = _check_inner(self.inner, "Repetitive")
        if inner.Ts is None:
            raise ParameterError(f"Repetitive: the inner controller must have a period Ts "
                                 f"({type(inner).__name__} has none)")
        qa = _check_q(self.q)
        m = (qa.size - 1) // 2
        object.__setattr__(self, "q", tuple(qa.tolist()))
        lead = check_int("Repetitive: lead", self.lead, minimum=0, maximum=MAX_PERIOD)
        N = check_int("Repetitive: period_ticks", self.period_ticks, minimum=1,
                      maximum=MAX_PERIOD)
        if N < m + lead + 1:
            raise ParameterError(
                f"Repetitive: period_ticks = {N} is shorter than m + lead + 1 = "
                f"{m + lead + 1} (m = {m} the half-length of q): u_(k+1) must need past "
                "errors only")
        gain = check_finite("Repetitive: gain", self.gain)
        if not 0.0 <= gain <= 2.0:
            raise ParameterError(f"Repetitive: gain must be in [0, 2], got {gain!r}")
        limit = check_positive("Repetitive: limit", self.limit)
        if limit > 1.0:
            raise ParameterError(f"Repetitive: limit must be at most 1 m, got {limit!r}")
        start = check_int("Repetitive: start_tick", self.start_tick, minimum=0,
                          maximum=MAX_ROWS)
        object.__setattr__(self, "start_tick", start)
        object.__setattr__(self, "period_ticks", N)
        object.__setattr__(self, "lead", lead)
        object.__setattr__(self, "gain", gain)
        object.__setattr__(self, "limit", limit)
        lu, le = N + m + 2, N + m + 1
        u0 = REPETITIVE_STATE.size
        e0 = u0 + lu
        s0 = e0 + le
        q0 = REPETITIVE_PARAMS.size
        p0 = q0 + qa.size
        head = REPETITIVE_PARAMS.pack(
            inner=self._inner_block(p0, s0), period=float(N), gain=gain, lead=float(lead),
            m=float(m), q0=float(q0), limit=limit, Ts=float(inner.Ts), lu=float(lu),
            u0=float(u0), le=float(le), e0=float(e0), start_tick=float(start))
        packed = np.concatenate([head, qa, np.asarray(inner.params(), dtype=np.float64)])
        packed.setflags(write=False)
        state0 = np.concatenate([np.zeros(s0), inner.initial_state()])
        object.__setattr__(self, "_packed", packed)
        object.__setattr__(self, "_state0", state0)

    @property
    def Ts(self) -> float:  # noqa: N802 - the sampling period's usual name
        """The inner controller's period."""
        return float(self.inner.Ts)

    def learned(self, state: np.ndarray) -> np.ndarray:
        """The last ``N`` values ``u_{k-N+1}..u_k`` (oldest first) of a run's state after
        tick ``k - 1`` (``u_k`` computed): one period of the learned shaping, as the
        ``delta`` column of a periodic :class:`FeedforwardTable` starting at tick
        ``k - N + 1``.

        Raises
        ------
        DataError
            A state of another size.
        """
        st = np.asarray(state, dtype=np.float64)
        if st.shape != self._state0.shape:
            raise DataError(f"Repetitive.learned: state has shape {st.shape}, this "
                            f"controller's is {self._state0.shape}")
        h = REPETITIVE_PARAMS
        lu, u0 = int(self._packed[h.index("lu")]), int(self._packed[h.index("u0")])
        iu = int(st[REPETITIVE_STATE.index("iu")])
        ring = st[u0:u0 + lu]
        N = self.period_ticks
        return np.array([ring[(iu - N + 1 + i) % lu] for i in range(N)])
