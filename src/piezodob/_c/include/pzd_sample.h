/* pzd_sample.h: the sampled loop's converters and measurement faults (C99).
 *
 * pzd_quantize   <- piezodob.sim.components.quantize (ADC and DAC/amplifier)
 * pzd_apply_fault <- piezodob.sim.faults.apply_fault (the delivered sample y)
 *
 * Simulator code (double only; not part of the exported controller code). */
#ifndef PZD_SAMPLE_H
#define PZD_SAMPLE_H

#include <math.h>
#include <stdint.h>

#include "pzd_layouts.h"

/* floor(t) as the int64 numba's math.floor returns, back to double: exact for every
 * value in int64's range; NaN and values outside it give INT64_MIN (x86's cvttsd2si,
 * what the numba kernel computes), so even those edge cases stay bit-identical.
 * Computed from the truncation (one cvttsd2si, not a call of floor: without SSE4.1's
 * roundsd, -O2 has no floor instruction on x86-64), then one down where it rounded up:
 * (double)(int64_t)t is exact for |t| < 2^63, and t itself is an integer from 2^52 on. */
static inline double pzd_floor_i64(double t)
{
    double f;
    if (!(t >= -9223372036854775808.0 && t < 9223372036854775808.0)) {
        return -9223372036854775808.0;
    }
    f = (double)(int64_t)t;
    return f > t ? f - 1.0 : f;
}

/* Clip x to [lo, hi] and round it to the grid of step lsb (none when lsb == 0); p a
 * QUANTIZER block [lo, hi, lsb]. */
static inline double pzd_quantize(double x, const double *p)
{
    const double lo = p[PZD_QUANTIZER_LO];
    const double hi = p[PZD_QUANTIZER_HI];
    const double lsb = p[PZD_QUANTIZER_LSB];
    if (x < lo) {
        x = lo;
    } else if (x > hi) {
        x = hi;
    }
    if (lsb > 0.0) {
        x = lo + pzd_floor_i64((x - lo) / lsb + 0.5) * lsb;
        if (x > hi) {
            x = hi;
        }
    }
    return x;
}

/* Write the delivered y = [value, valid] (a PIEZO_SAMPLE block) for fault code
 * (PZD_FAULT_CODE_*), in place: y holds the previous delivery on entry; x_noisy the
 * true position plus noise; value the spike magnitude; stuck_value the last sample
 * delivered before a stuck episode; sensor_p the ADC's QUANTIZER block. */
static inline void pzd_apply_fault(int64_t code, double value, double x_noisy, double *y,
                                   double stuck_value, const double *sensor_p)
{
    const double x = pzd_quantize(code == PZD_FAULT_CODE_SPIKE ? x_noisy + value : x_noisy,
                                  sensor_p);
    if (code == PZD_FAULT_CODE_NAN) {
        y[PZD_PIEZO_SAMPLE_VALUE] = NAN;
        y[PZD_PIEZO_SAMPLE_VALID] = 1.0;
    } else if (code == PZD_FAULT_CODE_DROPOUT) {
        y[PZD_PIEZO_SAMPLE_VALID] = 0.0; /* y[VALUE] keeps the previous value */
    } else if (code == PZD_FAULT_CODE_STUCK) {
        y[PZD_PIEZO_SAMPLE_VALUE] = stuck_value;
        y[PZD_PIEZO_SAMPLE_VALID] = 1.0;
    } else {
        y[PZD_PIEZO_SAMPLE_VALUE] = x;
        y[PZD_PIEZO_SAMPLE_VALID] = 1.0;
    }
}

#endif
