/* flexarm_fw.h: the LQR-KI controller tick of the flexarm firmware, in
 * portable C99: the code a real MCU runs, and, built for the host, the
 * reference the Python emulator (firmware_model/firmware.py) must equal.
 *
 * One tick: four encoder counts (and four rate words, if the board has rate
 * sensors) in, two DAC codes out. Formats: FA_FORMAT_Q31 and FA_FORMAT_Q15
 * use integers only; FA_FORMAT_FLOAT32 uses single precision (Cortex-M4F FPU)
 * and FA_FORMAT_FLOAT64 double (the reference). docs/explanation/fixed-point.md describes
 * every step with its scaling.
 *
 * The configuration holds the constants a build tool derives from the gain
 * table and the board's data sheet (firmware_model/cref.py fills it on the
 * host); fa_fw_init copies it, so it may live in flash.
 */
#ifndef FLEXARM_FW_H
#define FLEXARM_FW_H

#include <stdint.h>

#include "fa_dsp.h"

#define FA_N_STATE 10 /* 8 plant states + 2 integrators */
#define FA_N_ENC 4
#define FA_N_OUT 2

typedef enum {
    FA_FORMAT_FLOAT64 = 0,
    FA_FORMAT_FLOAT32 = 1,
    FA_FORMAT_Q31 = 2,
    FA_FORMAT_Q15 = 3
} fa_format_t;

typedef struct {
    int32_t format;               /* fa_format_t */
    int32_t velocity_from_counts; /* 1: backward difference + low-pass; 0: the rate words */
    int32_t dac_bits;             /* DAC width; codes in [-2^(dac_bits-1), 2^(dac_bits-1) - 1] */
    /* the node's fault rules (fa_node.c, docs/reference/faults.md) */
    int32_t hold_ticks;           /* a sensor frame's last good words are used for at most this many ticks */
    int32_t rearm_ticks;          /* the safe state ends after this many ticks of complete, fresh words */
    int32_t max_count_step[FA_N_ENC]; /* the largest plausible count change per tick (0: no check) */
    /* the joint check (fa_node.c): each joint's deflection, motor count - link count, against a first-order model
     * of the commanded currents, bs d' + kb d = kt i; firmware_model/firmware.py JointCheck derives them */
    int32_t joint_limit[2];       /* counts; 0: no check for that joint */
    int32_t joint_decay_q24;      /* 1 - exp(-kb / bs * period) */
    int32_t joint_input_q24[2];   /* the decay times the counts of deflection per DAC code at rest */
    int32_t joint_gain_q24;       /* the pull toward the measured deflection per tick */
    int32_t joint_delay_ticks;    /* the latency from a command to the drivers: whole ticks */
    int32_t joint_delay_frac_q8;  /* and 1/256 ticks */
    int32_t joint_divisor[FA_N_ENC]; /* each count divided (rounding down) to its joint's coarser encoder: 1, 4, ... */
    /* current sense (FA_DRIVE): a read-back within drive_tolerance codes of a recent command follows it; drive_ticks
     * ticks in a row that follow none put the node in the safe state with mode FAULT */
    int32_t drive_tolerance;
    int32_t drive_ticks;
    /* q31 and q15: every state element is a fraction of one full scale */
    q31_t k_fixed[FA_N_OUT][FA_N_STATE]; /* the gain table's integers (q15 values in q15 builds) */
    int32_t angle_mul[FA_N_ENC];         /* counts -> q31: (n * mul) >> shift */
    int32_t angle_shift[FA_N_ENC];
    int32_t diff_mul[FA_N_ENC];          /* count difference per tick -> q31 velocity */
    int32_t diff_shift[FA_N_ENC];
    int32_t rate_mul;                    /* rate word -> q31 velocity */
    int32_t rate_shift;
    q31_t ref_q31[FA_N_ENC];             /* set points: link 1, link 2, motor 1, motor 2 */
    q31_t alpha_q31;                     /* velocity filter gain per tick */
    q31_t period_q31;                    /* period_s / 1 */
    q31_t z_limit_q31;                   /* integrator clamp */
    q31_t out_scale;                     /* product -> fraction of I_max: arm_scale_q31 / _q15 */
    int32_t out_shift;
    /* float32 (rounded once in fa_fw_init) and float64 */
    double k_float[FA_N_OUT][FA_N_STATE];
    double angle_lsb_rad[FA_N_ENC];
    double diff_lsb_rad_s[FA_N_ENC];
    double rate_lsb_rad_s;
    double ref_rad[FA_N_ENC];
    double alpha;
    double period_s;
    double z_limit_rad_s;
    double i_max_a;
    double dac_codes_per_a;
} fa_fw_config_t;

/* FA_FW_STATS (0 by default; the host library is built with 1): the tick also keeps what the emulator's
 * TickStats keep and an MCU has no use for, so that the C tick can stand in for the emulator in the tools.
 * Built without it (the Cortex-M4 image) the fields stay zero and the tick costs what it costs on the MCU. */
#ifndef FA_FW_STATS
#define FA_FW_STATS 0
#endif

typedef struct {
    uint32_t ticks;             /* ticks run since reset */
    uint32_t state_saturations; /* state conversions clipped to the full scale (q31, q15) */
    uint32_t product_overflows; /* rows whose exact sum did not fit the product's output: wrapped (q31) or
                                   saturated (q15) */
    uint32_t peak_state;        /* max |state element| in q31 LSBs (2^-31 of the full scale) */
    uint32_t peak_acc[3];       /* max |exact sum of products|, 96 bits little-endian words, in the products'
                                   LSBs (q31: 2^-62, q15: 2^-30 of the output's range) */
} fa_fw_stats_t;

typedef struct {
    fa_fw_config_t cfg;
    float k_f32[FA_N_OUT][FA_N_STATE];
    float angle_lsb_f32[FA_N_ENC], diff_lsb_f32[FA_N_ENC], ref_f32[FA_N_ENC];
    float rate_lsb_f32, alpha_f32, period_f32, z_limit_f32, i_max_f32, dac_per_a_f32;
    q31_t z_q31[2], vf_q31[FA_N_ENC];
    float z_f32[2], vf_f32[FA_N_ENC];
    double z_f64[2], vf_f64[FA_N_ENC];
    int32_t prev_counts[FA_N_ENC];
    int32_t primed;
    uint32_t state_raw[FA_N_STATE]; /* the last tick's state as it was multiplied: q31, or float32 bits (XCP) */
    /* a gain table to switch to at the next tick (fa_fw_set_gains) */
    int32_t pending;
    q31_t next_k_fixed[FA_N_OUT][FA_N_STATE];
    double next_k_float[FA_N_OUT][FA_N_STATE];
    int32_t next_out_shift, next_shift_change;
    uint32_t n_output_sat;       /* commands clipped at +/- I_max, since reset */
    uint32_t n_integrator_clamp; /* integrator states held by the anti-windup clamp, since reset */
    fa_fw_stats_t stats;         /* with FA_FW_STATS, else zero */
} fa_fw_t;

/* Copy the configuration and reset. Returns 0, or -1 for an unknown format. */
int fa_fw_init(fa_fw_t *fw, const fa_fw_config_t *cfg);

/* Power-on state: integrators and velocity filters at zero, estimator unprimed. */
void fa_fw_reset(fa_fw_t *fw);

/* Leaving a safe state: the velocity estimator is primed again and its
 * filters cleared (the counts jumped while the tick did not run); the
 * integrators keep the values they were frozen at. */
void fa_fw_rearm(fa_fw_t *fw);

/* One control tick. rates may be NULL when velocity_from_counts is 1. */
void fa_fw_tick(fa_fw_t *fw, const int32_t counts[FA_N_ENC], const int32_t rates[FA_N_ENC],
                int32_t codes[FA_N_OUT]);

/* Another gain table from the next tick on (its integers for q31/q15, its applied gains for float32/float64,
 * the output shift that goes with its shift, and the old table's shift minus the new one's). That tick, its
 * state formed, sets the integrators so that the new gains command what the old ones would: Cramer's rule on
 * the integrator block in double, clamped to the anti-windup limit, rounded half up in fixed point (the
 * integrators are kept where that block is singular); docs/explanation/xcp-pages.md, firmware_model/firmware.py
 * carried_integrators. fa_fw_reset drops a pending table. */
void fa_fw_set_gains(fa_fw_t *fw, const q31_t k_fixed[FA_N_OUT][FA_N_STATE],
                     const double k_float[FA_N_OUT][FA_N_STATE], int32_t out_shift, int32_t shift_change);

/* 2^e exactly, for the small e of a table's shift (loops of exact doubling: no libm on the MCU) */
double fa_power_of_two(int32_t e);

/* the last tick's state vector as 32-bit words: q31 fractions, or float32 bits */
void fa_fw_state_words(const fa_fw_t *fw, uint32_t words[FA_N_STATE]);

/* events[0]: commands clipped at +/- I_max, events[1]: integrator clamps, since reset */
void fa_fw_events(const fa_fw_t *fw, uint32_t events[2]);

/* the statistics of FA_FW_STATS (zero in a build without them); returns FA_FW_STATS */
int fa_fw_stats(const fa_fw_t *fw, fa_fw_stats_t *out);

/* sizeof(fa_fw_config_t) and sizeof(fa_fw_t), for bindings to check their layout */
uint32_t fa_fw_config_size(void);
uint32_t fa_fw_state_size(void);

#endif
