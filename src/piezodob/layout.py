"""Declared layouts of the flat float64 blocks the compiled kernels exchange.

Every parameter, state and signal vector of a kernel is declared once, here-style,
with names::

    GUARD_PARAMS = Layout("guard_params", ["on", "lo", "hi", ...])
    SMC_PARAMS = Layout("smc_params", ["mode", "m", ..., ("guard", GUARD_PARAMS),
                                       ("cb", COMPENSATOR_PARAMS)])

and everything else is derived from the declaration: the C kernels' index macros
(``PZD_PIEZO_SMC_PARAMS_M``, generated into ``src/piezodob/_c/include/pzd_layouts.h``
by :mod:`piezodob._c.gen`), the block sizes, the recorded signal names
(``SMC_SIGNALS.names()``), the packing of a parameter vector from named values
(:meth:`Layout.pack`), the exported C's macros and the batch tables.  A field is a name
(one slot), ``(name, size)`` (an array of ``size`` slots) or ``(name, Layout)`` (a
sub-block, addressed as ``"name.field"``).

A block may be followed by a variable-length tail (the packed hysteresis chains of a
compensator, for instance); the layout declares the fixed head, and the head holds
the tail's offsets.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from piezodob.errors import ParameterError, PiezodobTypeError

__all__ = ["Field", "Layout"]

# what pack stores into a one-slot field as it is (a tuple: isinstance checks a tuple
# about twice as fast as a union type)
_NUMBER = (int, float)


@dataclass(frozen=True)
class Field:
    """One field of a :class:`Layout`.

    Parameters
    ----------
    name : str
        Field name (an identifier).
    offset : int
        First slot of the field in its layout.
    size : int
        Number of slots.
    sub : Layout or None
        The sub-block's layout, for a nested block.
    """

    name: str
    offset: int
    size: int
    sub: Layout | None = None


class Layout:
    """Names to slots of a flat block (see the module docstring).

    Parameters
    ----------
    name : str
        Name of the block (for messages and generated code).
    fields : sequence
        Each a field name, ``(name, size)`` or ``(name, Layout)``.

    Examples
    --------
    >>> inner = Layout("inner", ["a", "b"])
    >>> lay = Layout("outer", ["x", ("v", 3), ("sub", inner)])
    >>> lay.size, lay.index("sub.b"), lay.slice("v")
    (6, 5, slice(1, 4, None))
    >>> lay.names()
    ('x', 'v[0]', 'v[1]', 'v[2]', 'sub.a', 'sub.b')
    >>> lay.pack(x=1.0, v=[2, 3, 4]).tolist()
    [1.0, 2.0, 3.0, 4.0, 0.0, 0.0]
    """

    def __init__(self, name: str, fields: Sequence[str | tuple[str, int] | tuple[str, Layout]]
                 ) -> None:
        self.name = name
        out: list[Field] = []
        seen: set[str] = set()
        offset = 0
        for spec in fields:
            if isinstance(spec, str):
                fname, size, sub = spec, 1, None
            elif isinstance(spec, tuple) and len(spec) == 2 and isinstance(spec[1], Layout):
                fname, sub = spec[0], spec[1]
                size = sub.size
            elif isinstance(spec, tuple) and len(spec) == 2 and isinstance(spec[1], int):
                fname, size, sub = spec[0], spec[1], None
            else:
                raise PiezodobTypeError(
                    f"layout {name}: a field is a name, (name, size) or (name, Layout), "
                    f"got {spec!r}")
            if not (isinstance(fname, str) and fname.isidentifier()):
                raise ParameterError(f"layout {name}: field name {fname!r} is not an "
                                     "identifier")
            if fname in seen:
                raise ParameterError(f"layout {name}: field {fname!r} declared twice")
            if size < 0:
                raise ParameterError(f"layout {name}: field {fname!r} has size {size} < 0")
            seen.add(fname)
            out.append(Field(fname, offset, size, sub))
            offset += size
        self.fields: tuple[Field, ...] = tuple(out)
        self.size: int = offset
        self._by_name = {f.name: f for f in out}
        # the offset of each one-slot top-level field: pack's common case
        self._scalar = {f.name: f.offset for f in out if f.size == 1 and f.sub is None}
        self._paths: dict[str, tuple[int, Field]] = {}
        self._names: tuple[str, ...] | None = None  # names(), once asked

    def __repr__(self) -> str:
        return f"Layout({self.name!r}, size={self.size})"

    def field(self, path: str) -> tuple[int, Field]:
        """The absolute offset and :class:`Field` of a dotted ``path``."""
        hit = self._paths.get(path)
        if hit is None:
            hit = self._paths[path] = self._find(path)
        return hit

    def _find(self, path: str) -> tuple[int, Field]:
        head, _, rest = path.partition(".")
        f = self._by_name.get(head)
        if f is None:
            raise ParameterError(
                f"layout {self.name} has no field {head!r}; fields: "
                f"{', '.join(self._by_name)}")
        if not rest:
            return f.offset, f
        if f.sub is None:
            raise ParameterError(f"layout {self.name}: field {head!r} is not a sub-block, "
                                 f"so {path!r} does not exist")
        off, g = f.sub.field(rest)
        return f.offset + off, g

    def index(self, path: str) -> int:
        """Slot of a one-slot field (or the first slot of a block)."""
        return self.field(path)[0]

    def indices(self, *paths: str) -> tuple[int, ...]:
        """:meth:`index` of each path, for ``A, B = LAYOUT.indices("a", "b")``."""
        return tuple(self.index(p) for p in paths)

    def slice(self, path: str) -> slice:
        """Slots of a field or sub-block."""
        off, f = self.field(path)
        return slice(off, off + f.size)

    def names(self) -> tuple[str, ...]:
        """One name per slot: ``field``, ``field[i]`` for arrays, ``sub.field`` inside
        sub-blocks."""
        if self._names is not None:  # a layout never changes: computed once
            return self._names
        out: list[str] = []
        for f in self.fields:
            if f.sub is not None:
                out.extend(f"{f.name}.{n}" for n in f.sub.names())
            elif f.size == 1:
                out.append(f.name)
            else:
                out.extend(f"{f.name}[{i}]" for i in range(f.size))
        self._names = tuple(out)
        return self._names

    def pack(self, values: Mapping[str, object] | None = None, **kw: object) -> np.ndarray:
        """A new block with the named values filled in (the rest 0).

        Names are field names or dotted sub-block paths; arrays fill their field and
        sub-blocks may be given as a whole array of their size.
        """
        items = kw if values is None else {**values, **kw}
        out = np.zeros(self.size)
        scalar = self._scalar
        for path, value in items.items():
            off = scalar.get(path)
            if off is not None and isinstance(value, _NUMBER):  # the common case, fast
                out[off] = value
                continue
            off, f = self.field(path)
            if f.size == 1 and isinstance(value, _NUMBER):
                out[off] = value
                continue
            a = np.asarray(value, dtype=np.float64)
            if a.size != f.size:
                raise ParameterError(
                    f"layout {self.name}: {path!r} has {f.size} slot(s), got a value of "
                    f"size {a.size}")
            out[off : off + f.size] = a.ravel()
        return out

    def unpack(self, block: Iterable[float]) -> dict[str, float | np.ndarray]:
        """The top-level fields of ``block`` by name (arrays and sub-blocks as arrays)."""
        a = np.asarray(block, dtype=np.float64)
        if a.shape[0] < self.size:
            raise ParameterError(f"layout {self.name} needs {self.size} values, got "
                                 f"{a.shape[0]}")
        return {f.name: (float(a[f.offset]) if f.size == 1 and f.sub is None
                         else a[f.offset : f.offset + f.size].copy()) for f in self.fields}
