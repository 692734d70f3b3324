"""``piezodob export-c``: a built-in controller as a dependency-free C99 library.

Every built-in controller is exported: ``ff``, ``pid-ff``, the sliding-mode family
(``smc``, ``dob-smc``, ``mdob-smc``, ``smc1``, ``dob-smc1``, ``mdob-smc1``: one kernel,
with its velocity estimator) and the ADRCs (``adrc-ff``, ``adrc1-ff``: one kernel), each
with its compensator (the exact inverse PI), anti-windup, fault guard and safe ramp.  The
output folder holds ``piezodob_ctrl.h`` and ``piezodob_ctrl.c`` (the parameters baked
in as ``PZD_PARAMS``), a Linux real-time harness (``pzd_linux.c``: a
``clock_nanosleep`` loop) and a ``README.md``.  The law, guard, compensator, velocity
estimator and play chain in them are the engine's own C headers, embedded verbatim
(:mod:`piezodob.export.csource`): the code the simulator runs, so the double build gives
its voltages bit for bit; the export adds the parameters and the thin API (the tick
counter, ``pzd_init``, ``pzd_reset``, ``pzd_step``).

Each of them is exported inside a reference-shaping wrapper too
(:class:`~piezodob.control.shaping.Shaped`: the feedforward table baked into
``PZD_PARAMS``; :class:`~piezodob.control.shaping.Repetitive`: its rings in the state):
``pzd_step`` then runs the wrapper's pre-step (``pzd_law_shaping.h``, embedded) and the
inner law on its blocks of the vectors, as the engine does.
"""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from piezodob._io import output_set
from piezodob._validation import describe as _show
from piezodob.control.adrc import ADRC_PARAMS, ADRC_STATE
from piezodob.control.basic import IFF_PARAMS, IFF_STATE
from piezodob.control.guard import Guard
from piezodob.control.pid import PID_PARAMS, PID_STATE
from piezodob.control.piezo_smc import SMC_PARAMS, SMC_STATE
from piezodob.errors import OutputPathError, ParameterError
from piezodob.experiments.gains import PHYSICAL_MARGIN
from piezodob.export.csource import amalgamate, header, macros, real_array

__all__ = ["EXPORTED", "GAIN_MARGIN", "c_sources", "check_export_gains", "export_c"]

#: how far an exported gain may lie beyond the tuner's search range: the physical
#: range every command accepts (one bound: ``GainSpec.physical_range``)
GAIN_MARGIN = PHYSICAL_MARGIN
#: the largest and smallest magnitudes of a parameter (a normal float: the float build
#: stores every parameter in single precision)
_FLOAT_MAX, _FLOAT_TINY = 3.4028234663852886e38, 1.1754943508222875e-38
_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]{0,63}")

#: the controllers :func:`export_c` writes (every built-in one)
EXPORTED = ("ff", "pid-ff", "smc", "dob-smc", "mdob-smc", "adrc-ff", "adrc1-ff", "smc1",
            "dob-smc1", "mdob-smc1")

#: what the exported step calls, per law header: the engine's law with the exported
#: arguments (``q`` the parameters, ``x`` the state, ``k`` the ticks since pzd_init)
_LAWS = {
    "pzd_law_ff.h": "pzd_law_ff(q, s->x, y, valid, ref, ref_d, ref_dd, s->sig)",
    "pzd_law_pid.h": "pzd_law_pid(q, s->x, y, valid, ref, ref_d, ref_dd, s->sig)",
    "pzd_law_adrc.h": ("pzd_law_adrc(q, s->x, y, valid, ref, ref_d, ref_dd, s->sig, "
                       "PZD_N_SIGNALS)"),
    "pzd_law_smc.h": ("pzd_law_smc(q, s->x, (int64_t)pzd_elapsed(s), y, valid, ref, ref_d, "
                      "ref_dd, PZD_K(0.0), s->sig)"),
}
#: a reference-shaping wrapper's exported step: its pre-step (pzd_law_shaping.h) shapes the
#: reference into r3, then the inner law runs on its blocks of the vectors
#: (``PZD_INNER_P0``, ``PZD_INNER_S0``) with r3, and r_shaped follows its signals
_PRE = {
    "shaped": "pzd_shape_table(q, s->x, ref, ref_d, ref_dd, r3);",
    "repetitive": "pzd_shape_repetitive(q, s->x, y, valid, ref, ref_d, ref_dd, r3);",
}


def _wrapped_law(law: str) -> str:
    """The inner law's call of :data:`_LAWS` on the inner blocks and the shaped r3."""
    call = _LAWS[law]
    name, args = call.split("(", 1)
    args = (args.replace("q, s->x", "q + PZD_INNER_P0, s->x + PZD_INNER_S0", 1)
            .replace("ref, ref_d, ref_dd", "r3[0], r3[1], r3[2]", 1)
            .replace("PZD_N_SIGNALS", "PZD_INNER_N_SIG"))
    return f"{name}({args}"

#: the thin wrappers of the exported API around the engine's law: the wrap-safe tick
#: counter, pzd_init / pzd_reset / pzd_step
_WRAPPERS = r"""
/* ticks since pzd_init: an unsigned difference, right across the counter's wrap */
static uint32_t pzd_elapsed(const pzd_state_t *s) { return (uint32_t)(s->k - s->k0); }

/* the end of a tick: the counter wraps modulo 2^32; the difference saturates at 2^31
 * (k0 follows k), so a switch-on, once reached, stays reached */
static void pzd_tick(pzd_state_t *s)
{
    s->k += 1u;
    if (pzd_elapsed(s) > 0x80000000u) {
        s->k0 += 1u;
    }
}

void pzd_init(pzd_state_t *s, const pzd_params_t *p)
{
    int i;
    (void)p;
    for (i = 0; i < PZD_N_STATE; ++i) {
        s->x[i] = PZD_INITIAL_STATE[i];
    }
    for (i = 0; i < PZD_N_SIGNALS; ++i) {
        s->sig[i] = 0;
    }
    s->k = PZD_K0;
    s->k0 = PZD_K0;
}

void pzd_reset(pzd_state_t *s, const pzd_params_t *p)
{
    pzd_init(s, p);
}

PZD_REAL pzd_step(pzd_state_t *s, const pzd_params_t *p, PZD_REAL y, int y_valid,
                  PZD_REAL ref, PZD_REAL ref_d, PZD_REAL ref_dd)
{
    const PZD_REAL *q = p->v;
    PZD_REAL valid = y_valid ? PZD_K(1.0) : PZD_K(0.0);
@PRE@    PZD_REAL v = @LAW@;
@POST@    pzd_tick(s);
    return v;
}
"""

_LINUX = r"""/* pzd_linux.c: a fixed-rate loop around pzd_step on a PREEMPT_RT Linux: the process's
 * memory locked (mlockall: no page fault in the loop), the SCHED_FIFO policy at priority
 * PZD_RT_PRIO (default 80), then a clock_nanosleep loop on absolute deadlines that counts
 * overruns and the worst lateness.  Where that is not permitted (no CAP_SYS_NICE /
 * CAP_IPC_LOCK, no rtprio / memlock limit: `ulimit -r`, `ulimit -l`) it says so on stderr,
 * once each, and runs as an ordinary process: a test, not a real-time loop.
 * Build: cc -std=c99 -O2 -o pzd_loop pzd_linux.c piezodob_ctrl.c -lm
 * Run:   ./pzd_loop [ticks]        (default 1000; prints a JSON line of the timing)
 * Supply the two I/O functions (your ADC and DAC drivers) by defining PZD_USER_IO and
 * linking your own pzd_read / pzd_write; the stubs below only echo the command. */
#define _POSIX_C_SOURCE 200809L
#include <errno.h>
#include <limits.h>
#include <sched.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <time.h>
#include "piezodob_ctrl.h"

#ifndef PZD_RT_PRIO
#define PZD_RT_PRIO 80
#endif

#ifndef PZD_USER_IO
static PZD_REAL last_v = 0;
static int pzd_read(PZD_REAL *y, int *valid) { *y = last_v * PZD_K(1e-6); *valid = 1; return 0; }
static int pzd_write(PZD_REAL v) { last_v = v; return 0; }
#else
int pzd_read(PZD_REAL *y, int *valid);
int pzd_write(PZD_REAL v);
#endif

/* real-time setup: 1 if both took effect, else 0 (and a message per refusal) */
static int pzd_realtime(void)
{
    struct sched_param sp;
    int ok = 1;
    if (mlockall(MCL_CURRENT | MCL_FUTURE) != 0) {
        fprintf(stderr, "pzd_linux: mlockall not permitted (%s): memory not locked; run "
                "with CAP_IPC_LOCK or a larger `ulimit -l`\n", strerror(errno));
        ok = 0;
    }
    memset(&sp, 0, sizeof sp);
    sp.sched_priority = PZD_RT_PRIO;
    if (sched_setscheduler(0, SCHED_FIFO, &sp) != 0) {
        fprintf(stderr, "pzd_linux: SCHED_FIFO not permitted (%s): running without "
                "real-time priority; run with CAP_SYS_NICE or an rtprio limit "
                "(`ulimit -r %d`)\n", strerror(errno), PZD_RT_PRIO);
        ok = 0;
    }
    return ok;
}

int main(int argc, char **argv)
{
    const long period_ns = (long)(PZD_K(1e9) * PZD_PARAMS.v[PZD_P_TS] + PZD_K(0.5));
    struct timespec next, now;
    pzd_state_t s;
    /* the tick counts in long long: 64 bits on 32-bit ARM too (a long is 32 there) */
    long long k, ticks = 1000, overruns = 0;
    long max_late_ns = 0;
    int rt;
    if (argc > 1) {
        char *end = NULL;
        errno = 0;
        ticks = strtoll(argv[1], &end, 10);
        if (end == argv[1] || *end != '\0' || errno == ERANGE || ticks < 0) {
            fprintf(stderr, "pzd_linux: ticks must be an integer in 0..%lld, got %.40s\n",
                    (long long)LLONG_MAX, argv[1]);
            return 2;
        }
    }
    rt = pzd_realtime();
    pzd_init(&s, &PZD_PARAMS);
    clock_gettime(CLOCK_MONOTONIC, &next);
    for (k = 0; k < ticks; ++k) {
        PZD_REAL y, ref = PZD_K(100e-6);
        int valid;
        long late;
        next.tv_nsec += period_ns;
        while (next.tv_nsec >= 1000000000L) { next.tv_nsec -= 1000000000L; next.tv_sec++; }
        clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, NULL);
        clock_gettime(CLOCK_MONOTONIC, &now);
        late = (long)(now.tv_sec - next.tv_sec) * 1000000000L + (now.tv_nsec - next.tv_nsec);
        if (late > max_late_ns) { max_late_ns = late; }
        if (late > period_ns) { overruns++; }
        pzd_read(&y, &valid);
        pzd_write(pzd_step(&s, &PZD_PARAMS, y, valid, ref, 0, 0));
    }
    printf("{\"ticks\": %lld, \"overruns\": %lld, \"max_jitter_ns\": %ld, \"realtime\": %s}\n",
           k, overruns, max_late_ns, rt ? "true" : "false");
    return 0;
}
"""


_ARDUINO = r"""// pzd_teensy.ino: the controller on a Teensy 4 (Arduino), paced by an IntervalTimer.
// Copy piezodob_ctrl.h and piezodob_ctrl.c next to this sketch (rename the .c to .cpp
// or keep it: the Arduino IDE compiles both).  Replace read_sensor() / write_dac()
// with your ADC and DAC code; both must be fast (the whole tick has Ts).
extern "C" {
#include "piezodob_ctrl.h"
}

static pzd_state_t state;
static volatile unsigned long overruns = 0;
static volatile int busy = 0;
IntervalTimer tick_timer;

static PZD_REAL read_sensor(int *valid) {
  *valid = 1;
  return (PZD_REAL)analogRead(A0) * PZD_K(1e-6);
}
static void write_dac(PZD_REAL v) { analogWrite(A14, (int)(v * PZD_K(10.0))); }
static PZD_REAL reference(PZD_REAL *d, PZD_REAL *dd) { *d = 0; *dd = 0; return PZD_K(100e-6); }

static void on_tick() {
  if (busy) { overruns++; return; }
  busy = 1;
  int valid;
  PZD_REAL y = read_sensor(&valid), d, dd;
  PZD_REAL r = reference(&d, &dd);
  write_dac(pzd_step(&state, &PZD_PARAMS, y, valid, r, d, dd));
  busy = 0;
}

void setup() {
  pzd_init(&state, &PZD_PARAMS);
  tick_timer.begin(on_tick, (unsigned long)(PZD_PARAMS.v[PZD_P_TS] * PZD_K(1e6) + PZD_K(0.5)));
}

void loop() {}
"""

_SFUNCTION = r"""/* sfun_pzd.c: the controller as a Level-2 C S-function (Simulink, dSPACE).
 * Build in MATLAB:  mex sfun_pzd.c piezodob_ctrl.c
 * Inputs (one port, width 5): y [m], y_valid (0/1), ref, ref_d, ref_dd; output: v [V].
 * Sample time: the controller's Ts; the state lives in the block's pointer work. */
#define S_FUNCTION_NAME sfun_pzd
#define S_FUNCTION_LEVEL 2
#include "simstruc.h"
#include "piezodob_ctrl.h"

static void mdlInitializeSizes(SimStruct *S)
{
    ssSetNumSFcnParams(S, 0);
    if (!ssSetNumInputPorts(S, 1)) return;
    ssSetInputPortWidth(S, 0, 5);
    ssSetInputPortDirectFeedThrough(S, 0, 1);
    if (!ssSetNumOutputPorts(S, 1)) return;
    ssSetOutputPortWidth(S, 0, 1);
    ssSetNumSampleTimes(S, 1);
    ssSetNumPWork(S, 1);
}

static void mdlInitializeSampleTimes(SimStruct *S)
{
    ssSetSampleTime(S, 0, PZD_PARAMS.v[PZD_P_TS]);
    ssSetOffsetTime(S, 0, 0.0);
}

#define MDL_START
static void mdlStart(SimStruct *S)
{
    static pzd_state_t state; /* one block instance per model */
    pzd_init(&state, &PZD_PARAMS);
    ssGetPWork(S)[0] = &state;
}

static void mdlOutputs(SimStruct *S, int_T tid)
{
    InputRealPtrsType u = ssGetInputPortRealSignalPtrs(S, 0);
    real_T *v = ssGetOutputPortRealSignal(S, 0);
    pzd_state_t *st = (pzd_state_t *)ssGetPWork(S)[0];
    (void)tid;
    v[0] = pzd_step(st, &PZD_PARAMS, *u[0], *u[1] != 0.0, *u[2], *u[3], *u[4]);
}

static void mdlTerminate(SimStruct *S) { (void)S; }

#ifdef MATLAB_MEX_FILE
#include "simulink.c"
#else
#include "cg_sfun.h"
#endif
"""


def check_export_gains(controller_name: str, gains: dict[str, float]) -> None:
    """Refuse gains outside their physical range, the one every command applies
    (:func:`piezodob.experiments.gains.check_gains`: the declared search range widened
    :data:`GAIN_MARGIN` times each way; a gain whose range starts at 0 may be 0).

    Raises
    ------
    ParameterError
        Naming the gain, its value and the range allowed.
    """
    from piezodob.experiments.gains import check_gains

    check_gains(controller_name, gains, f"export-c {controller_name} gains")


def _check_params(name: str, params: np.ndarray, layout: Any) -> None:
    """Every parameter finite and, if not zero, a normal single-precision number
    (``layout`` None: a table, its slots named by index)."""
    names = layout.names() if layout is not None else ()
    for i, v in enumerate(params.tolist()):
        if not (math.isfinite(v) and (v == 0.0 or _FLOAT_TINY <= abs(v) <= _FLOAT_MAX)):
            where = names[i] if i < len(names) else f"tail[{i - len(names)}]"
            raise ParameterError(
                f"export-c: {name}: parameter {where} (index {i}) = {v!r} is not finite or "
                f"not representable in single precision (allowed: 0 or magnitudes "
                f"{_FLOAT_TINY:.3g} to {_FLOAT_MAX:.3g})")


def c_sources(controller: Any, name: str, real: str = "double") -> dict[str, str]:
    """The C files of a built-in controller object (every one of :data:`EXPORTED`).

    Parameters
    ----------
    controller : InverseFeedforward, PIDFeedforward, PiezoSMC(1) or ADRC(1)Feedforward
        The controller, built (gains, model, limits).
    name : str
        Its registry name, for the files' comments (letters, digits, ``_.+-``; at most
        64 characters).
    real : {"double", "float"}, default "double"
        The default ``PZD_REAL`` (``-DPZD_REAL=...`` overrides it when compiling).

    Returns
    -------
    dict
        File name -> text.

    Raises
    ------
    ParameterError
        A controller that is not exported yet, a bad name, a parameter that is not
        finite or not representable in single precision.
    """
    if not isinstance(name, str) or not _NAME_RE.fullmatch(name):
        raise ParameterError(f"export-c: controller name must be 1 to 64 letters, digits or "
                             f"'_.+-' (it is written into C), got "
                             f"{_show(name, 60) if isinstance(name, str) else type(name).__name__}")
    from piezodob.control.shaping import Repetitive, Shaped

    wrapper = controller if isinstance(controller, Shaped | Repetitive) else None
    inner = controller.inner if wrapper is not None else controller
    p_lay, s_lay, law = _law_of(inner, name)
    params = np.asarray(controller.params(), dtype=np.float64)
    state = np.asarray(controller.initial_state(), dtype=np.float64)
    signals = tuple(controller.signal_names)
    p0 = s0 = 0
    pre = post = ""
    if wrapper is not None:
        w_lay, w_state = _wrapper_layouts(wrapper)
        p0 = int(params[w_lay.index("inner.p0")])
        s0 = int(params[w_lay.index("inner.s0")])
        _check_params(name, params[:p0], w_lay)
        _check_params(name, params[p0:p0 + inner.params().size], p_lay)
        _check_params(name, params[p0 + inner.params().size:], None)
        kind = "shaped" if isinstance(wrapper, Shaped) else "repetitive"
        pre = f"    PZD_REAL r3[3];\n    {_PRE[kind]}\n"
        post = "    s->sig[PZD_INNER_N_SIG] = r3[0];\n"
        law_call = _wrapped_law(law)
    else:
        _check_params(name, params, p_lay)
        law_call = _LAWS[law]
    if p_lay is SMC_PARAMS:  # the C's tick difference saturates at 2^31 (wrap-safe)
        from piezodob.control.piezo_smc import NEVER_TICK

        k_on = float(params[p0 + SMC_PARAMS.index("k_on")])
        if 2.0**31 <= k_on < NEVER_TICK:
            raise ParameterError(f"export-c: {name}: the observer's switch-on tick {k_on:.0f} "
                                 "is beyond the C's 2**31-tick horizon (24.8 days at 1 kHz); "
                                 "switch it on sooner")
    pm = [*macros("PZD_P", p_lay, p0), f"#define PZD_P_HEAD {p0 + p_lay.size}"]
    sm = [*macros("PZD_S", s_lay, s0), f"#define PZD_S_HEAD {s0 + s_lay.size}"]
    roots = [law]
    if wrapper is not None:  # the wrapper's head (PZD_PW_*, PZD_SW_*) and the inner blocks
        pm = [*pm, "/* the reference-shaping wrapper's head; the inner controller's block "
              "(PZD_P_* above) at PZD_INNER_P0 */", *macros("PZD_PW", w_lay),
              f"#define PZD_INNER_P0 {p0}"]
        sm = [*sm, *macros("PZD_SW", w_state), f"#define PZD_INNER_S0 {s0}",
              f"#define PZD_INNER_N_SIG {len(inner.signal_names)}"]
        roots.append("pzd_law_shaping.h")
    if real not in ("double", "float"):
        raise ParameterError(f"export-c: real must be 'double' or 'float', got {real!r}")
    h = header(name, params.size, state.size, signals, pm, sm, real)
    engine, _ = amalgamate(roots, {"pzd_common.h"})
    names = ", ".join(f'"{s}"' for s in signals) or '""'
    c = (f"/* piezodob_ctrl.c: the {name} controller, exported by piezodob.  Generated.\n"
         " * The law, guard, compensator and play chain below are piezodob's engine\n"
         " * sources, verbatim: the code its simulator runs. */\n"
         "#include <math.h>\n#include \"piezodob_ctrl.h\"\n\n"
         "/* the engine's headers define more functions than one law uses */\n"
         "#if defined(__clang__)\n#pragma clang diagnostic ignored \"-Wunused-function\"\n"
         "#endif\n\n"
         + engine
         + "\nconst pzd_params_t PZD_PARAMS = {{\n    "
         + real_array("", params).split("= {\n    ", 1)[1].rsplit("\n};", 1)[0]
         + "\n}};\n\n"
         f"const char *const PZD_SIGNAL_NAMES[PZD_N_SIGNALS] = {{{names}}};\n\n"
         + "static const PZD_REAL " + real_array("PZD_INITIAL_STATE", state) + "\n"
         + _WRAPPERS.replace("@LAW@", law_call).replace("@PRE@", pre).replace("@POST@", post))
    return {"piezodob_ctrl.h": h, "piezodob_ctrl.c": c, "pzd_linux.c": _LINUX,
            "pzd_teensy/pzd_teensy.ino": _ARDUINO, "sfun_pzd.c": _SFUNCTION,
            "README.md": _readme(name, inner, params.size, state.size, signals, wrapper)}


def _law_of(controller: Any, name: str) -> tuple[Any, Any, str]:
    """The parameter and state layouts and the law header of a built-in controller."""
    from piezodob.control.adrc import ADRC1Feedforward, ADRCFeedforward
    from piezodob.control.basic import InverseFeedforward
    from piezodob.control.pid import PIDFeedforward
    from piezodob.control.piezo_smc import PiezoSMC, PiezoSMC1
    from piezodob.control.velocity import OracleVelocity

    if isinstance(controller, PIDFeedforward):
        return PID_PARAMS, PID_STATE, "pzd_law_pid.h"
    if isinstance(controller, ADRCFeedforward | ADRC1Feedforward):
        return ADRC_PARAMS, ADRC_STATE, "pzd_law_adrc.h"
    if isinstance(controller, PiezoSMC | PiezoSMC1):
        if isinstance(getattr(controller, "velocity", None), OracleVelocity):
            raise ParameterError(f"export-c: {name} with OracleVelocity cannot be exported: a "
                                 "real controller has no true velocity")
        return SMC_PARAMS, SMC_STATE, "pzd_law_smc.h"
    if isinstance(controller, InverseFeedforward):
        return IFF_PARAMS, IFF_STATE, "pzd_law_ff.h"
    raise ParameterError(f"export-c: {name} is not exported yet; exported: "
                         f"{', '.join(EXPORTED)} (and Shaped / Repetitive around them)")


def _wrapper_layouts(wrapper: Any) -> tuple[Any, Any]:
    from piezodob.control.shaping import (
        REPETITIVE_PARAMS,
        REPETITIVE_STATE,
        SHAPED_PARAMS,
        SHAPED_STATE,
        Shaped,
    )

    if isinstance(wrapper, Shaped):
        return SHAPED_PARAMS, SHAPED_STATE
    return REPETITIVE_PARAMS, REPETITIVE_STATE


def _range_note(controller: Any) -> str:
    if isinstance(getattr(controller, "guard", None), Guard):
        return "already within the amplifier range"
    return "not clamped to the amplifier range (see Faults)"


def _faults_readme(controller: Any) -> str:
    """The README's Faults paragraph, from the exported controller's own guard (``ff``,
    which has none, only its faults 6 and 7)."""
    guard = getattr(controller, "guard", None)
    if not isinstance(guard, Guard):
        return ("Faults (signal `fault`): this controller has no measurement guard and no "
                "clamp: its voltage is the inverse model's, not limited to the amplifier "
                "range (clamp it before the DAC). A NaN sample or a dropout counts as zero "
                "error (the integral holds); 6 a non-finite command (a NaN gain, an "
                "overflow) and 7 a non-finite reference hold the last voltage, the state "
                "untouched. Codes 1-5 never occur.")
    if not guard.enabled:
        return ("Faults (signal `fault`): the measurement guard is off (`enabled = "
                "False`): every sample is used; 6 a non-finite command and 7 a non-finite "
                "reference hold the last voltage.")
    Ts = float(controller.Ts)
    stuck = (f" (also when the model of the applied voltages moved the stage by "
             f"{guard.plausible_travel * 1e6:g} um net over four equal samples: caught "
             f"before the feedback reaches a rail)" if guard.plausible_travel > 0 else "")
    if guard.recovery_slew > 0:
        recovery = (f"After any fault the voltage moves at most "
                    f"{guard.recovery_slew * Ts:g} V per tick (`recovery_slew` = "
                    f"{guard.recovery_slew:g} V/s) until the law's command has stayed "
                    f"within one step of it for {guard.recovery_settle * 1e3:g} ms; after ")
    else:
        recovery = "No slew limit after a fault (`recovery_slew` = 0); after "
    slew = (f" Every command is slew-limited to {guard.max_slew:g} V/s."
            if guard.max_slew > 0 else "")
    return (f"Faults (signal `fault`): 1 NaN sample, 2 dropout, 3 stuck sensor (the same "
            f"value for {guard.stuck_time * 1e3:g} ms while the reference moved "
            f"{guard.stuck_travel * 1e6:g} um){stuck}, 4 spike, 5 out of range, 6 a "
            f"non-finite command (a NaN gain, an overflow: the last voltage is held, never "
            f"clamped to a rail), 7 a non-finite reference (the last voltage held, the "
            f"law's state untouched). {recovery}{guard.timeout:g} s of bad samples or "
            f"commands it ramps to the safe voltage {guard.v_safe:g} V at "
            f"{guard.effective_ramp_rate:g} V/s.{slew}")


def _shaping_readme(wrapper: Any) -> str:
    """The README's paragraph on a reference-shaping wrapper (empty without one)."""
    if wrapper is None:
        return ""
    from piezodob.control.shaping import Shaped

    if isinstance(wrapper, Shaped):
        t = wrapper.table
        rows = "periodic: row k % n" if t.periodic else "then zeros"
        what = (f"a feedforward table of {t.n_rows} rows ({rows}) "
                "baked into `PZD_PARAMS` (from `PZD_PW_TABLE0`, row-major: delta, delta', "
                "delta''); the row is counted in the state (`PZD_SW_ROW`), from 0 at "
                "`pzd_init`/`pzd_reset`")
    else:
        what = (f"repetitive control of period {wrapper.period_ticks} ticks (gain "
                f"{wrapper.gain:g}, lead {wrapper.lead}, Q = {list(wrapper.q)}, |u| <= "
                f"{wrapper.limit:g} m), learning from the error `ref - y` as it runs: its "
                "rings of u and e are in the state (they restart from zero at "
                "`pzd_init`/`pzd_reset`; pass the target reference, not a shaped one)")
    return (f"\nReference shaping: the controller is given `ref + delta` (and its derivatives) "
            f"by {what}. Signal `r_shaped` is the reference it was given; the inner "
            "controller's parameters are at `PZD_INNER_P0` (its `PZD_P_*` include the "
            "offset), its state at `PZD_INNER_S0`.\n")


def _readme(name: str, controller: Any, n_params: int, n_state: int,
            signals: tuple[str, ...], wrapper: Any = None) -> str:
    return f"""# {name}: exported by piezodob

Build the library and the harnesses:

    cc -std=c99 -O2 -c piezodob_ctrl.c            # the controller (double)
    cc -std=c99 -O2 -DPZD_REAL=float -c piezodob_ctrl.c   # or single precision
    cc -std=c99 -O2 -o pzd_loop pzd_linux.c piezodob_ctrl.c -lm   # Linux, clock_nanosleep
    # pzd_teensy/pzd_teensy.ino: Arduino / Teensy 4 with an IntervalTimer (copy the two
    #   controller files next to it); sfun_pzd.c: Simulink S-function, `mex sfun_pzd.c
    #   piezodob_ctrl.c` (dSPACE)

The I/O contract, every tick `k` at the period `Ts = {controller.Ts:g} s`:

    pzd_state_t s; pzd_init(&s, &PZD_PARAMS);        /* once, before the first tick */
    v = pzd_step(&s, &PZD_PARAMS, y, y_valid, ref, ref_d, ref_dd);

`y` is the sampled position [m] (`y_valid = 0` on a dropout), `ref`, `ref_d`, `ref_dd`
the reference and its first two derivatives at the tick [m, m/s, m/s^2]; `v` is the
voltage to write to the DAC [V], {_range_note(controller)}. Call it once per
tick, with the same period; write `v` as soon as it returns (the controller was built
with `delay = {getattr(controller, "delay", 0)}` sample of computation delay).

Timing: the step is a few hundred floating-point operations, no loops beyond the
model's play operators; about 0.1 to 0.2 us on a desktop x86 core
(`python benchmarks/bench_export.py` in piezodob measures it), far inside a 1 kHz tick
on a 600 MHz Cortex-M7.

Parameters: {n_params} values (`PZD_PARAMS`, the kernel's layout: `PZD_P_*`); state:
{n_state} values; signals in `s.sig`: {", ".join(signals) or "none"}. No malloc, no
global mutable state; `libm` for `fabs`, `sqrt` (Levant's differentiator) and the
`isfinite` macro only, their `float` versions (`fabsf`, `sqrtf`) in the single-precision
build, whose literals are all `float` too (`PZD_K`): it compiles clean under
`-Wdouble-promotion -Wconversion -Wfloat-equal -Wshadow`.

{_faults_readme(controller)}
{_shaping_readme(wrapper)}
Tick counter: `s.k` is an unsigned 32-bit count that wraps after 2^32 ticks (49.7 days
at 1 kHz); every time comparison uses `s.k - s.k0`, wrap-safe (`-DPZD_K0=...` starts it
elsewhere, to test the wrap).

`pzd_linux.c` locks its memory (`mlockall`) and runs at `SCHED_FIFO` priority 80
(`-DPZD_RT_PRIO=...`) where permitted (root, `CAP_SYS_NICE` and `CAP_IPC_LOCK`, or
`ulimit -r` / `ulimit -l`); where not, it prints why on stderr and runs unprivileged.
"""


def export_c(controller_name: str, out_dir: str | os.PathLike[str], *, model: Any = None,
             gains: dict[str, float] | None = None, Ts: float = 1e-3, delay: int = 0,
             real: str = "double", force: bool = False, feedforward: Any = None,
             rc_period_ticks: int | None = None, rc_gain: float | None = None,
             rc_lead: int | None = None) -> dict[str, Path]:
    """Write a built-in controller as a C99 library into ``out_dir``.

    Parameters
    ----------
    controller_name : str
        One of :data:`EXPORTED`.
    out_dir : str or path-like
        The output folder: new, empty, or written by a previous export (else refused
        unless ``force``).
    model : PrandtlIshlinskii or ModifiedPI, optional
        The hysteresis model; default the one ``piezodob reproduce`` identifies.
    gains : dict, optional
        The controller's gains (its declared ones); the others keep their defaults.
    Ts : float, default 1e-3
        Sampling period [s].
    delay : {0, 1}, default 0
        Samples of computation delay.
    real : {"double", "float"}, default "double"
        The default ``PZD_REAL`` of the header.
    force : bool, default False
        Write into a folder that holds other files.
    feedforward : FeedforwardTable, optional
        Export the controller given the reference shaped by this table
        (:class:`~piezodob.control.shaping.Shaped`; the table baked into ``PZD_PARAMS``;
        its period must be ``Ts``).
    rc_period_ticks : int, optional
        Export it inside repetitive control of this period
        (:class:`~piezodob.control.shaping.Repetitive`).
    rc_gain, rc_lead : float, int, optional
        The repetitive controller's gain and lead (its defaults when not given).

    Returns
    -------
    dict
        File name -> path.

    Raises
    ------
    ParameterError
        An unknown or not yet exported controller (its name echoed cut short), bad gains
        or gains outside their physical range (:func:`check_export_gains`), a folder
        with other files, a table of another period, bad repetitive settings, a table
        and repetitive control together (one wrapper: fold the table into the learning,
        or learn the table first).
    """
    from piezodob.experiments.registry import CONTROLLERS, build_controller

    if not isinstance(controller_name, str) or controller_name not in CONTROLLERS:
        shown = (_show(controller_name, 60) if isinstance(controller_name, str)
                 else type(controller_name).__name__)
        raise ParameterError(f"export-c: unknown controller {shown}; known: "
                             f"{', '.join(CONTROLLERS)}")
    if controller_name not in EXPORTED:
        raise ParameterError(f"export-c: {controller_name} is not exported yet; exported: "
                             f"{', '.join(EXPORTED)}")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise OutputPathError(f"export-c: {out} exists and is not a directory")
    if out.is_dir() and not force:
        mine = {"piezodob_ctrl.h", "piezodob_ctrl.c", "pzd_linux.c", "pzd_teensy",
                "sfun_pzd.c", "README.md", "export.json", "manifest.json", ".piezodob.lock"}
        others = sorted(p.name for p in out.iterdir() if p.name not in mine
                        and not p.name.startswith(".staging-"))
        if others:
            raise ParameterError(f"export-c: {out} holds other files ({', '.join(others[:3])}"
                                 f"{', ...' if len(others) > 3 else ''}); choose an empty "
                                 "folder or pass --force")
    if gains:
        check_export_gains(controller_name, dict(gains))
    source = "given"
    if model is None:
        from piezodob.experiments.identification import identify_bench

        model, source = identify_bench(), "experiments.identify_bench()"
    from piezodob.experiments.modelio import model_to_dict

    ctrl = build_controller(controller_name, model, Ts=Ts, delay=delay, gains=gains)
    ctrl, shaping = _wrap(ctrl, feedforward, rc_period_ticks, rc_gain, rc_lead)
    files = c_sources(ctrl, controller_name, real)
    files["export.json"] = json.dumps(
        {"controller": controller_name, "Ts": Ts, "delay": delay, "real": real,
         "gains": gains or {}, **({"shaping": shaping} if shaping else {}),
         "model": {"class": type(model).__name__, "source": source,
                   "n_operators": int(model.n_operators), **model_to_dict(model)}},
        indent=2) + "\n"
    with output_set(out, {"command": f"export-c {controller_name}"}) as stage:
        for fname, text in files.items():
            (stage / fname).parent.mkdir(parents=True, exist_ok=True)
            (stage / fname).write_text(text, encoding="utf-8")
    return {fname: out / fname for fname in files}


def _wrap(ctrl: Any, feedforward: Any, rc_period_ticks: int | None, rc_gain: float | None,
          rc_lead: int | None) -> tuple[Any, dict[str, Any] | None]:
    """The exported controller: ``ctrl``, or ``ctrl`` inside a reference-shaping wrapper,
    and the wrapper's description for ``export.json``."""
    from piezodob.control.shaping import FeedforwardTable, Repetitive, Shaped
    from piezodob.errors import PiezodobTypeError

    rc_extra = rc_gain is not None or rc_lead is not None
    if feedforward is not None and (rc_period_ticks is not None or rc_extra):
        raise ParameterError("export-c: a feedforward table and repetitive control cannot "
                             "be exported together (one reference-shaping wrapper: learn "
                             "the periodic shaping into the table, or use one of them)")
    if feedforward is not None:
        if not isinstance(feedforward, FeedforwardTable):
            raise PiezodobTypeError(f"export-c: feedforward must be a FeedforwardTable, got "
                                    f"{type(feedforward).__name__}")
        w = Shaped(ctrl, feedforward)
        return w, {"kind": "shaped", "n_rows": feedforward.n_rows,
                   "periodic": feedforward.periodic, "Ts": feedforward.Ts,
                   "meta": dict(feedforward.meta)}
    if rc_period_ticks is None:
        if rc_extra:
            raise ParameterError("export-c: the repetitive controller's gain and lead need "
                                 "its period (rc_period_ticks / --rc-period-ticks)")
        return ctrl, None
    kw: dict[str, Any] = {}
    if rc_gain is not None:
        kw["gain"] = rc_gain
    if rc_lead is not None:
        kw["lead"] = rc_lead
    rc = Repetitive(ctrl, rc_period_ticks, **kw)
    return rc, {"kind": "repetitive", "period_ticks": rc.period_ticks, "gain": rc.gain,
                "lead": rc.lead, "q": list(rc.q), "limit": rc.limit}
