/* fa_dsp.h: the fixed-point primitives of the controller tick, with the
 * semantics of the CMSIS-DSP functions of the same name (arm_add_q31 ...),
 * one element at a time, in portable C99.
 *
 * Assumes two's-complement integers with arithmetic right shifts of negative
 * values and modular conversion to narrower signed types (GCC, Clang and the
 * Arm compilers on every Cortex-M). Left shifts of negative values are
 * written as multiplications, so nothing here is undefined behaviour.
 *
 * Scaling and overflow behaviour: the table in firmware_model/fixedpoint.py,
 * which is tested bit for bit against the cmsisdsp package, and this code
 * against that one (tests/test_firmware_c.py).
 */
#ifndef FA_DSP_H
#define FA_DSP_H

#include <stdint.h>

typedef int32_t q31_t;
typedef int16_t q15_t;
typedef int64_t q63_t;

#define FA_Q31_MAX ((q31_t)0x7FFFFFFF)
#define FA_Q31_MIN ((q31_t)(-0x7FFFFFFF - 1))
#define FA_Q15_MAX ((q15_t)0x7FFF)
#define FA_Q15_MIN ((q15_t)(-0x7FFF - 1))

/* saturate a 64-bit value to q31 (CMSIS clip_q63_to_q31) */
static inline q31_t fa_sat_q31(q63_t a) {
    return a > FA_Q31_MAX ? FA_Q31_MAX : a < FA_Q31_MIN ? FA_Q31_MIN : (q31_t)a;
}

static inline q15_t fa_sat_q15(q63_t a) {
    return a > FA_Q15_MAX ? FA_Q15_MAX : a < FA_Q15_MIN ? FA_Q15_MIN : (q15_t)a;
}

/* a + b, saturated (arm_add_q31, __QADD) */
static inline q31_t fa_add_q31(q31_t a, q31_t b) { return fa_sat_q31((q63_t)a + b); }

/* a - b, saturated (arm_sub_q31, __QSUB) */
static inline q31_t fa_sub_q31(q31_t a, q31_t b) { return fa_sat_q31((q63_t)a - b); }

/* -a, saturated: -(-1) is 0x7FFFFFFF (arm_negate_q31) */
static inline q31_t fa_negate_q31(q31_t a) { return a == FA_Q31_MIN ? FA_Q31_MAX : -a; }

/* (a * b) >> 32 (truncation), saturated to 2.30, then << 1 (arm_mult_q31) */
static inline q31_t fa_mult_q31(q31_t a, q31_t b) {
    q63_t p = ((q63_t)a * b) >> 32;
    if (p > 0x3FFFFFFF) p = 0x3FFFFFFF;
    if (p < -0x40000000) p = -0x40000000;
    return (q31_t)(p * 2);
}

/* ((a * f) >> 32) << (shift + 1), saturated; factor f * 2^(shift - 31) (arm_scale_q31) */
static inline q31_t fa_scale_q31(q31_t a, q31_t scale_fract, int8_t shift) {
    int k = shift + 1;
    q63_t p = ((q63_t)a * scale_fract) >> 32;
    if (k >= 0) return fa_sat_q31(p * ((q63_t)1 << k));
    return (q31_t)(p >> -k);
}

static inline q31_t fa_clip_q31(q31_t a, q31_t low, q31_t high) {
    return a < low ? low : a > high ? high : a;
}

/* sat_q31((n * c) >> s): an integer times the constant c * 2^-s, floored */
static inline q31_t fa_mul_shift_sat_q31(int32_t n, int32_t c, int s) {
    return fa_sat_q31(((q63_t)n * c) >> s);
}

/* a >> 16 (arm_q31_to_q15, truncation) */
static inline q15_t fa_q31_to_q15(q31_t a) { return (q15_t)(a >> 16); }

static inline q15_t fa_negate_q15(q15_t a) { return a == FA_Q15_MIN ? FA_Q15_MAX : (q15_t)-a; }

/* (a * f) >> (15 - shift), saturated (arm_scale_q15) */
static inline q15_t fa_scale_q15(q15_t a, q15_t scale_fract, int8_t shift) {
    return fa_sat_q15(((int32_t)a * scale_fract) >> (15 - shift));
}

/* One row of arm_mat_vec_mult_q31: exact 64-bit products summed in a 64-bit
 * accumulator that wraps (no saturation), then (q31_t)(acc >> 31), which
 * truncates and wraps. */
static inline q31_t fa_dot_q31(const q31_t *a, const q31_t *x, int n) {
    uint64_t acc = 0;
    for (int j = 0; j < n; j++) acc += (uint64_t)((q63_t)a[j] * x[j]);
    return (q31_t)((q63_t)acc >> 31);
}

/* One row of arm_mat_vec_mult_q15: products summed exactly in 64 bits (as
 * SMLALD does on a Cortex-M4), then (acc >> 15) saturated to q15. */
static inline q15_t fa_dot_q15(const q15_t *a, const q15_t *x, int n) {
    q63_t acc = 0;
    for (int j = 0; j < n; j++) acc += (int32_t)a[j] * x[j];
    return fa_sat_q15(acc >> 15);
}

#endif
