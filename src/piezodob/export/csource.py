"""The C99 source of an exported controller: the engine's own C, verbatim.

The laws, the guard, the compensator, the velocity estimators and the play chain are the
engine's headers (``src/piezodob/_c/include``: ``pzd_law_*.h``, ``pzd_guard.h``, ...,
read through :func:`piezodob._c.include_dir`), the very code the simulator runs: they
are embedded into ``piezodob_ctrl.h`` / ``piezodob_ctrl.c`` (:func:`amalgamate`) byte for
byte, except that a line ``#include "pzd_....h"`` of a header embedded above becomes a
comment (the export is two files).  Their index macros are the generated layouts'
(``pzd_layouts.h``: ``PZD_PID_FF_PARAMS_KP``...); the public header also names the
exported vectors' slots ``PZD_P_*`` and ``PZD_S_*`` (:func:`macros`).  ``PZD_REAL``
selects ``double`` (default, bit-identical to the engine) or ``float``: a real
single-precision build, every literal a ``float`` one (``PZD_K``) and every math function
the ``float`` one (``PZD_FABS``, ``PZD_SQRT``), clean under ``-Wdouble-promotion
-Wconversion -Wfloat-equal -Wshadow``.  Where an exact equality of reals is meant (a flag
stored as 0/1, a repeated sample) it is spelled ``pzd_eq``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence

import numpy as np

from piezodob.errors import ParameterError
from piezodob.layout import Layout

__all__ = ["INCLUDE_RE", "amalgamate", "embedded", "engine_source", "header", "macros",
           "real_array", "real_literal"]

#: a line of an engine header that includes another engine header
INCLUDE_RE = re.compile(r'^#include "(pzd_[A-Za-z0-9_]+\.h)"$', re.MULTILINE)


def engine_source(name: str) -> str:
    """The text of the engine header ``name`` (package data: :func:`piezodob._c.include_dir`)."""
    from piezodob._c import include_dir

    return (include_dir() / name).read_text(encoding="utf-8")


def embedded(name: str) -> str:
    """Header ``name`` as the export embeds it: between two marker comments, verbatim but
    for its ``#include "pzd_....h"`` lines, which become comments (those headers are
    embedded above it)."""
    body = INCLUDE_RE.sub(lambda m: f"/* #include \"{m.group(1)}\": embedded above */",
                          engine_source(name))
    return (f"/* ==== {name}: piezodob's engine source, verbatim ==== */\n{body}"
            f"{'' if body.endswith(chr(10)) else chr(10)}/* ==== end of {name} ==== */\n")


def amalgamate(roots: Sequence[str], done: set[str]) -> tuple[str, list[str]]:
    """The engine headers ``roots`` and every engine header they include, each once, each
    after the ones it includes (:func:`embedded`); ``done`` (updated) holds those embedded
    already.  Returns the text and the names in order."""
    out: list[str] = []
    names: list[str] = []

    def visit(name: str, path: tuple[str, ...]) -> None:
        if name in done:
            return
        if name in path:
            raise ParameterError(f"export-c: the engine headers include each other: "
                                 f"{' -> '.join((*path, name))}")
        for dep in INCLUDE_RE.findall(engine_source(name)):
            visit(dep, (*path, name))
        done.add(name)
        out.append(embedded(name))
        names.append(name)

    for root in roots:
        visit(root, ())
    return "".join(out), names


def _macro(prefix: str, name: str) -> str:
    return f"{prefix}_{re.sub(r'[^A-Za-z0-9]+', '_', name).upper()}"


def macros(prefix: str, layout: Layout, offset: int = 0) -> list[str]:
    """``#define`` lines for every field of ``layout`` (the first slot of an array or a
    sub-block; a sub-block's fields too, their names joined by ``_``), at ``offset``
    plus the field's slot."""
    out = []
    for f in layout.fields:
        name = _macro(prefix, f.name)
        out.append(f"#define {name} {offset + f.offset}")
        if f.sub is not None:
            out.extend(macros(name, f.sub, offset + f.offset))
    return out


def real_literal(value: float) -> str:
    """A ``PZD_REAL`` literal of ``value``: ``PZD_K(...)`` (a ``float`` literal in the
    single-precision build, a ``double`` one else), every digit of the double
    (``%.17g``), the sign outside.

    Raises
    ------
    ParameterError
        A value that is not finite (no C literal; the export refuses it).
    """
    v = float(value)
    if not math.isfinite(v):
        raise ParameterError(f"export-c: a parameter is not finite ({v!r})")
    digits = f"{abs(v):.17g}"
    if not any(ch in digits for ch in ".e"):
        digits += ".0"  # a floating literal (the f suffix needs one)
    return f"-PZD_K({digits})" if math.copysign(1.0, v) < 0 else f"PZD_K({digits})"


def real_array(name: str, values: np.ndarray) -> str:
    """A ``PZD_REAL`` array initialiser, every value exact (:func:`real_literal`)."""
    body = ",\n    ".join(", ".join(real_literal(v) for v in values[i:i + 4])
                          for i in range(0, values.size, 4))
    return f"{name}[{max(values.size, 1)}] = {{\n    {body or 'PZD_K(0.0)'}\n}};"


def header(name: str, n_params: int, n_state: int, signals: Sequence[str],
           param_macros: Sequence[str], state_macros: Sequence[str],
           real: str = "double") -> str:
    """``piezodob_ctrl.h`` (the C API of the issue: ``pzd_init``, ``pzd_reset``,
    ``pzd_step``, the parameter and state structs, the signals)."""
    common = embedded("pzd_common.h")
    sig = "\n".join(f"#define PZD_SIG_{re.sub(r'[^A-Za-z0-9]+', '_', s).upper()} {i}"
                    for i, s in enumerate(signals))
    return f"""/* piezodob_ctrl.h: the {name} controller, exported by piezodob (C99).
 * Generated; do not edit.  Units: SI (m, s, V).  No malloc, no global mutable state. */
#ifndef PIEZODOB_CTRL_H
#define PIEZODOB_CTRL_H

#include <stdint.h>

#ifndef PZD_REAL
#define PZD_REAL {real}
#endif
/* PZD_SINGLE is 1 when PZD_REAL is float: literals (PZD_K) and math functions in
 * single precision, no double arithmetic anywhere (no soft-double on an FPU-less-double
 * MCU such as a Cortex-M4F) */
{common}/* the tick counter's value at pzd_init (-DPZD_K0=... to test a counter near its wrap) */
#ifndef PZD_K0
#define PZD_K0 0u
#endif

#define PZD_CONTROLLER "{name}"
#define PZD_N_PARAMS {n_params}
#define PZD_N_STATE {max(n_state, 1)}
#define PZD_N_SIGNALS {max(len(signals), 1)}

/* parameter vector: the kernel's declared layout */
{chr(10).join(param_macros)}
/* state vector */
{chr(10).join(state_macros)}
/* signals (pzd_state_t.sig) */
{sig}

typedef struct {{ PZD_REAL v[PZD_N_PARAMS]; }} pzd_params_t;
/* the kernel's state, the signals, the tick counter k (unsigned 32 bit: it wraps after
 * 2^32 ticks, 49.7 days at 1 kHz) and its value k0 at pzd_init; every time comparison
 * uses the wrap-safe difference k - k0, which saturates at 2^31 ticks */
typedef struct {{
    PZD_REAL x[PZD_N_STATE];
    PZD_REAL sig[PZD_N_SIGNALS];
    uint32_t k;
    uint32_t k0;
}} pzd_state_t;

/* the exported parameters (model, gains, limits, guard) */
extern const pzd_params_t PZD_PARAMS;
extern const char *const PZD_SIGNAL_NAMES[PZD_N_SIGNALS];

/* the state before the first tick (and after a reset) */
void pzd_init(pzd_state_t *s, const pzd_params_t *p);
void pzd_reset(pzd_state_t *s, const pzd_params_t *p);
/* one tick: the sample y [m] (y_valid 0 on a dropout), the reference and its first two
 * derivatives at this tick; returns the voltage to send to the DAC [V] */
PZD_REAL pzd_step(pzd_state_t *s, const pzd_params_t *p, PZD_REAL y, int y_valid,
                  PZD_REAL ref, PZD_REAL ref_d, PZD_REAL ref_dd);

#endif
"""


