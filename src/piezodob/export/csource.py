"""The C99 source of an exported controller: the same arithmetic as its compiled kernel,
in the same order, on the same flat parameter and state vectors.

The vectors' layouts are the kernels' declared ones (:class:`piezodob.layout.Layout`):
every field becomes an index macro (``PZD_P_KP``, ``PZD_P_CB_V_MAX``, ``PZD_S_GUARD_BAD``),
so the C reads like the Python kernel it mirrors.  One C function per block: the play
chain and Kuhnen's state map (the hysteresis compensator), the measurement guard, the
law.  ``PZD_REAL`` selects ``double`` (default, bit-identical to the kernels) or
``float``: a real single-precision build, every literal a ``float`` one (``PZD_K``) and
every math function the ``float`` one (``PZD_FABS``, ``PZD_SQRT``), clean under
``-Wdouble-promotion -Wconversion -Wfloat-equal -Wshadow``.  Where an exact equality of
reals is meant (a flag stored as 0/1, a repeated sample) it is spelled ``pzd_eq``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence

import numpy as np

from piezodob.errors import ParameterError
from piezodob.layout import Layout

__all__ = ["CHAIN_C", "COMPENSATOR_C", "GUARD_C", "header", "macros", "real_array",
           "real_literal"]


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
#define PZD_CAT_(a, b) a##b
#define PZD_CAT(a, b) PZD_CAT_(a, b)
#define PZD_IS_float 1
#define PZD_IS_double 0
#define PZD_SINGLE PZD_CAT(PZD_IS_, PZD_REAL)
#if PZD_SINGLE
#define PZD_K(x) x##f
#define PZD_FABS fabsf
#define PZD_SQRT sqrtf
#else
#define PZD_K(x) x
#define PZD_FABS fabs
#define PZD_SQRT sqrt
#endif
/* the tick counter's value at pzd_init (-DPZD_K0=... to test a counter near its wrap) */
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


#: min/max with Python's semantics, the wrap-safe tick count, and
#: the packed play chain (:func:`piezodob.hysteresis.play.packed_chain_step_at`)
CHAIN_C = r"""
static PZD_REAL pzd_max(PZD_REAL a, PZD_REAL b) { return b > a ? b : a; }
static PZD_REAL pzd_min(PZD_REAL a, PZD_REAL b) { return b < a ? b : a; }

/* ticks since pzd_init: an unsigned difference, right across the counter's wrap */
static uint32_t pzd_elapsed(const pzd_state_t *s) { return (uint32_t)(s->k - s->k0); }

/* a reference and its derivatives all finite (else a reference fault: 7): guard.ref_finite */
static int pzd_ref_finite(PZD_REAL ref, PZD_REAL ref_d, PZD_REAL ref_dd)
{
    return isfinite(ref) && isfinite(ref_d) && isfinite(ref_dd);
}

/* the end of a tick: the counter wraps modulo 2^32; the difference saturates at 2^31
 * (k0 follows k), so a switch-on, once reached, stays reached */
static void pzd_tick(pzd_state_t *s)
{
    s->k += 1u;
    if (pzd_elapsed(s) > 0x80000000u) {
        s->k0 += 1u;
    }
}

/* dead zones d = q[i .. i+n), gains g = q[i+n .. i+2n) */
static PZD_REAL pzd_deadzone(PZD_REAL x, const PZD_REAL *q, int i, int n)
{
    PZD_REAL y = 0;
    int j;
    if (n == 0) {
        return x;
    }
    for (j = 0; j < n; ++j) {
        PZD_REAL dj = q[i + j];
        if (dj > 0) {
            if (x > dj) {
                y += q[i + n + j] * (x - dj);
            }
        } else if (dj < 0) {
            if (x < dj) {
                y += q[i + n + j] * (x - dj);
            }
        } else {
            y += q[i + n + j] * x;
        }
    }
    return y;
}

/* the packed play chain at q: [c_in, c_out, n_pre, n_play, n_post, pre_d, pre_g, r, w,
 * post_d, post_g]; play states z updated in place */
static PZD_REAL pzd_chain_step(PZD_REAL x, PZD_REAL *z, const PZD_REAL *q)
{
    int n_pre = (int)q[2], n_play = (int)q[3], n_post = (int)q[4];
    int i = 5, j;
    PZD_REAL u = pzd_deadzone(x - q[0], q, i, n_pre);
    PZD_REAL p = 0;
    i += 2 * n_pre;
    for (j = 0; j < n_play; ++j) {
        PZD_REAL r = q[i + j];
        PZD_REAL zi = pzd_max(u - r, pzd_min(u + r, z[j]));
        z[j] = zi;
        p += q[i + n_play + j] * zi;
    }
    i += 2 * n_play;
    return q[1] + pzd_deadzone(p, q, i, n_post);
}
"""

#: Kuhnen's state map (:func:`~piezodob.hysteresis.play.state_map_at`) and the
#: compensator's two halves (:func:`piezodob.control.compensator.inverse_voltage`,
#: ``apply_voltage``)
COMPENSATOR_C = r"""
/* Kuhnen's state map: forward play states z to the inverse model's, out */
static void pzd_state_map(const PZD_REAL *w, int n, const PZD_REAL *z, PZD_REAL shift,
                          PZD_REAL *out)
{
    PZD_REAL tail = 0, partial = 0;
    int i;
    for (i = n - 1; i >= 0; --i) {
        out[i] = tail + shift;
        tail += w[i] * z[i];
    }
    for (i = 0; i < n; ++i) {
        partial += w[i];
        out[i] += partial * z[i];
    }
}

/* compensator block at p[h]: v = H^-1(x_cmd) from the forward memory s[s0 .. s0+n)
 * (memory unchanged; s[s0+n .. s0+2n) scratch) */
static PZD_REAL pzd_inverse_voltage(PZD_REAL x_cmd, const PZD_REAL *p, int h, PZD_REAL *s,
                                    int s0)
{
    int n = (int)p[h + PZD_CB_N_OPS];
    pzd_state_map(p + (int)p[h + PZD_CB_I_W], n, s + s0, p[h + PZD_CB_SHIFT], s + s0 + n);
    return pzd_chain_step(x_cmd, s + s0 + n, p + (int)p[h + PZD_CB_I_INV]);
}

/* advance the forward memory with the voltage applied; returns H(v) */
static PZD_REAL pzd_apply_voltage(PZD_REAL v, const PZD_REAL *p, int h, PZD_REAL *s, int s0)
{
    return pzd_chain_step(v, s + s0, p + (int)p[h + PZD_CB_I_FWD]);
}
"""

#: the measurement guard (:mod:`piezodob.control.guard`)
GUARD_C = r"""
/* exact equality is meant here (flags stored as 0/1, a sample repeated to the bit): the
 * kernels' ==, false for a NaN, spelled without == on reals */
static int pzd_eq(PZD_REAL a, PZD_REAL b) { return a <= b && a >= b; }
/* guard: classify the sample (0 ok, 1 nan, 2 dropout, 3 stuck, 4 spike, 5 range) */
static int pzd_guard_sample(const PZD_REAL *q, int qo, PZD_REAL *g, int go, PZD_REAL y,
                            PZD_REAL valid, PZD_REAL ref_speed, PZD_REAL Ts)
{
    PZD_REAL bad, last, last2, pred;
    int have, code;
    if (pzd_eq(q[qo + PZD_G_ON], 0)) {
        return 0;
    }
    bad = g[go + PZD_GS_BAD];
    last = g[go + PZD_GS_LAST];
    last2 = g[go + PZD_GS_LAST2];
    have = g[go + PZD_GS_HAVE] > 0;
    pred = last + (last - last2) * (bad + 1);
    if (pzd_eq(valid, 0) || !isfinite(y)) {
        code = pzd_eq(valid, 0) ? 2 : 1;
        g[go + PZD_GS_MODEL_START] = g[go + PZD_GS_X_MODEL];
    } else if (y <= q[qo + PZD_G_Y_MIN] || y >= q[qo + PZD_G_Y_MAX]) {
        code = 5;
    } else if (have && bad < 5
               && PZD_FABS(y - pred) > q[qo + PZD_G_SPIKE] + PZD_FABS(last - last2)) {
        code = 4;
    } else {
        if (have && pzd_eq(y, g[go + PZD_GS_SEEN])) {
            g[go + PZD_GS_REPEAT] += 1;
            g[go + PZD_GS_TRAVEL] += PZD_FABS(ref_speed) * Ts;
        } else {
            g[go + PZD_GS_REPEAT] = 0;
            g[go + PZD_GS_TRAVEL] = 0;
            g[go + PZD_GS_MODEL_START] = g[go + PZD_GS_X_MODEL];
        }
        g[go + PZD_GS_SEEN] = y;
        if (g[go + PZD_GS_REPEAT] >= q[qo + PZD_G_STUCK_TICKS]
            && g[go + PZD_GS_TRAVEL] >= q[qo + PZD_G_STUCK_TRAVEL]) {
            code = 3;
        } else if (q[qo + PZD_G_PLAUSIBLE] > 0 && g[go + PZD_GS_REPEAT] >= 3
                   && PZD_FABS(g[go + PZD_GS_X_MODEL] - g[go + PZD_GS_MODEL_START])
                          >= q[qo + PZD_G_PLAUSIBLE]) {
            code = 3; /* the model moved the stage, the sensor did not: implausible */
        } else {
            code = 0;
        }
    }
    if (code == 0) {
        g[go + PZD_GS_LAST2] = have ? y - (y - last) / (bad + 1) : y;
        g[go + PZD_GS_LAST] = y;
        g[go + PZD_GS_HAVE] = 1;
        g[go + PZD_GS_BAD] = 0;
    } else {
        g[go + PZD_GS_BAD] = bad + 1;
        g[go + PZD_GS_RECOVER] = q[qo + PZD_G_RECOVERY_TICKS];
    }
    return code;
}

/* guard: a non-finite command held (a command fault), the slew limit (after a fault
 * the smaller of it and the recovery slew, until the command is within that step),
 * and after the timeout the ramp to the safe voltage */
static PZD_REAL pzd_guard_limit(const PZD_REAL *q, int qo, PZD_REAL *g, int go, PZD_REAL v)
{
    if (isfinite(v)) {
        g[go + PZD_GS_CMD_BAD] = 0;
    } else {
        g[go + PZD_GS_CMD_BAD] += 1;
        g[go + PZD_GS_RECOVER] = q[qo + PZD_G_RECOVERY_TICKS];
    }
    if (g[go + PZD_GS_HAVE_V] > 0) {
        PZD_REAL v_prev = g[go + PZD_GS_V_PREV];
        PZD_REAL slew = q[qo + PZD_G_SLEW], rs = q[qo + PZD_G_RECOVERY_SLEW];
        if (!isfinite(v)) {
            v = v_prev;
        }
        if (g[go + PZD_GS_RECOVER] > 0 && rs > 0) {
            if (!(slew > 0) || rs < slew) {
                slew = rs;
            }
            if (pzd_eq(g[go + PZD_GS_BAD], 0) && pzd_eq(g[go + PZD_GS_CMD_BAD], 0)
                && PZD_FABS(v - v_prev) <= rs) { /* a calm tick: enough end the recovery */
                g[go + PZD_GS_RECOVER] -= 1;
            } else {
                g[go + PZD_GS_RECOVER] = q[qo + PZD_G_RECOVERY_TICKS];
            }
        }
        if (slew > 0) {
            v = pzd_min(v_prev + slew, pzd_max(v_prev - slew, v));
        }
        if (g[go + PZD_GS_BAD] >= q[qo + PZD_G_TIMEOUT_TICKS]
            || g[go + PZD_GS_CMD_BAD] >= q[qo + PZD_G_TIMEOUT_TICKS]) {
            v = v_prev + pzd_min(q[qo + PZD_G_RAMP],
                                 pzd_max(-q[qo + PZD_G_RAMP], q[qo + PZD_G_V_SAFE] - v_prev));
        }
    }
    return v;
}

static void pzd_guard_store(PZD_REAL *g, int go, PZD_REAL v)
{
    if (isfinite(v)) {
        g[go + PZD_GS_V_PREV] = v;
        g[go + PZD_GS_HAVE_V] = 1;
    }
}

/* the model's position of the voltage sent (the implausibility test: its net
 * displacement since the run of equal samples began) */
static void pzd_guard_model(PZD_REAL *g, int go, PZD_REAL x_model)
{
    if (isfinite(x_model)) {
        g[go + PZD_GS_X_MODEL] = x_model;
    }
}

/* the tick's fault code: the sample's, or 6 (command) for a non-finite command */
static int pzd_guard_code(const PZD_REAL *g, int go, int code)
{
    return g[go + PZD_GS_CMD_BAD] > 0 ? 6 : code;
}

/* a non-finite reference (fault 7): the last voltage, the law's state untouched */
static PZD_REAL pzd_guard_hold(const PZD_REAL *q, int qo, PZD_REAL *g, int go)
{
    g[go + PZD_GS_RECOVER] = q[qo + PZD_G_RECOVERY_TICKS];
    return g[go + PZD_GS_HAVE_V] > 0 ? g[go + PZD_GS_V_PREV] : q[qo + PZD_G_V_SAFE];
}
"""
