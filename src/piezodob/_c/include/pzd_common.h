/* pzd_common.h: what every piezodob C source shares (C99).
 * The engine builds it with PZD_REAL double; a single-precision export sets
 * -DPZD_REAL=float, and every literal (PZD_K) and math function (PZD_FABS, PZD_SQRT,
 * PZD_EXP, ...) follows. */
#ifndef PZD_COMMON_H
#define PZD_COMMON_H

#include <math.h>
#include <stdint.h>

#ifndef PZD_REAL
#define PZD_REAL double
#endif
#define PZD_CAT_(a, b) a##b
#define PZD_CAT(a, b) PZD_CAT_(a, b)
#define PZD_IS_float 1
#define PZD_IS_double 0
#define PZD_SINGLE PZD_CAT(PZD_IS_, PZD_REAL)
#if PZD_SINGLE
#define PZD_K(x) x##f
#define PZD_FABS fabsf
#define PZD_SQRT sqrtf
#define PZD_EXP expf
#define PZD_EXPM1 expm1f
#define PZD_FLOOR floorf
#else
#define PZD_K(x) x
#define PZD_FABS fabs
#define PZD_SQRT sqrt
#define PZD_EXP exp
#define PZD_EXPM1 expm1
#define PZD_FLOOR floor
#endif

/* PZD_HOT: static inline, and always inlined where PZD_ENGINE_INLINE is defined, with gcc
 * or clang: the simulator's compiled loops (mod_piezo.c), where the controllers' kernels
 * and the Bouc-Wen step are inlined into the tick as numba did (an out-of-line call
 * spills every live floating-point register).  Elsewhere, the exported code included,
 * the compiler decides. */
#if defined(PZD_ENGINE_INLINE) && defined(__GNUC__)
#define PZD_HOT static inline __attribute__((always_inline))
#else
#define PZD_HOT static inline
#endif

/* min and max with Python's semantics (the first argument when they compare equal or
 * the second is NaN) */
static inline PZD_REAL pzd_max(PZD_REAL a, PZD_REAL b) { return b > a ? b : a; }
static inline PZD_REAL pzd_min(PZD_REAL a, PZD_REAL b) { return b < a ? b : a; }

#endif
