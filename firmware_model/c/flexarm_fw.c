/* flexarm_fw.c: the controller tick (see flexarm_fw.h and docs/explanation/fixed-point.md).
 * Build with -ffp-contract=off: the float paths must round every operation
 * (no fused multiply-add), as the emulator does. */
#include "flexarm_fw.h"

static const int LINK_STATE[2] = {0, 2}; /* integrated errors: theta1, theta2 */

uint32_t fa_fw_config_size(void) { return (uint32_t)sizeof(fa_fw_config_t); }
uint32_t fa_fw_state_size(void) { return (uint32_t)sizeof(fa_fw_t); }

void fa_fw_events(const fa_fw_t *fw, uint32_t events[2]) {
    events[0] = fw->n_output_sat;
    events[1] = fw->n_integrator_clamp;
}

int fa_fw_stats(const fa_fw_t *fw, fa_fw_stats_t *out) {
    *out = fw->stats;
    return FA_FW_STATS;
}

int fa_fw_init(fa_fw_t *fw, const fa_fw_config_t *cfg) {
    if (cfg->format < FA_FORMAT_FLOAT64 || cfg->format > FA_FORMAT_Q15) return -1;
    fw->cfg = *cfg;
    for (int i = 0; i < FA_N_OUT; i++)
        for (int j = 0; j < FA_N_STATE; j++) fw->k_f32[i][j] = (float)cfg->k_float[i][j];
    for (int j = 0; j < FA_N_ENC; j++) {
        fw->angle_lsb_f32[j] = (float)cfg->angle_lsb_rad[j];
        fw->diff_lsb_f32[j] = (float)cfg->diff_lsb_rad_s[j];
        fw->ref_f32[j] = (float)cfg->ref_rad[j];
    }
    fw->rate_lsb_f32 = (float)cfg->rate_lsb_rad_s;
    fw->alpha_f32 = (float)cfg->alpha;
    fw->period_f32 = (float)cfg->period_s;
    fw->z_limit_f32 = (float)cfg->z_limit_rad_s;
    fw->i_max_f32 = (float)cfg->i_max_a;
    fw->dac_per_a_f32 = (float)cfg->dac_codes_per_a;
    fa_fw_reset(fw);
    return 0;
}

void fa_fw_reset(fa_fw_t *fw) {
    for (int i = 0; i < 2; i++) {
        fw->z_q31[i] = 0;
        fw->z_f32[i] = 0.0f;
        fw->z_f64[i] = 0.0;
    }
    for (int j = 0; j < FA_N_ENC; j++) {
        fw->vf_q31[j] = 0;
        fw->vf_f32[j] = 0.0f;
        fw->vf_f64[j] = 0.0;
        fw->prev_counts[j] = 0;
    }
    fw->primed = 0;
    fw->pending = 0;
    for (int j = 0; j < FA_N_STATE; j++) fw->state_raw[j] = 0u;
    fw->n_output_sat = 0;
    fw->n_integrator_clamp = 0;
    fw->stats = (fa_fw_stats_t){0};
}

void fa_fw_rearm(fa_fw_t *fw) {
    for (int j = 0; j < FA_N_ENC; j++) {
        fw->vf_q31[j] = 0;
        fw->vf_f32[j] = 0.0f;
        fw->vf_f64[j] = 0.0;
    }
    fw->primed = 0;
}

void fa_fw_set_gains(fa_fw_t *fw, const q31_t k_fixed[FA_N_OUT][FA_N_STATE],
                     const double k_float[FA_N_OUT][FA_N_STATE], int32_t out_shift, int32_t shift_change) {
    for (int i = 0; i < FA_N_OUT; i++)
        for (int j = 0; j < FA_N_STATE; j++) {
            fw->next_k_fixed[i][j] = k_fixed[i][j];
            fw->next_k_float[i][j] = k_float[i][j];
        }
    fw->next_out_shift = out_shift;
    fw->next_shift_change = shift_change;
    fw->pending = 1;
}

void fa_fw_state_words(const fa_fw_t *fw, uint32_t words[FA_N_STATE]) {
    for (int j = 0; j < FA_N_STATE; j++) words[j] = fw->state_raw[j];
}

double fa_power_of_two(int32_t e) {
    double p = 1.0;
    for (int32_t i = 0; i < e; i++) p = p * 2.0;
    for (int32_t i = 0; i > e; i--) p = p * 0.5;
    return p;
}

/* the integrators that make k_new command what k_old does for the state s (see fa_fw_set_gains); 0 where the
 * new integrator block is singular or the result is not finite. Every operation in double, in this order. */
static int carried(const double k_old[FA_N_OUT][FA_N_STATE], const double k_new[FA_N_OUT][FA_N_STATE],
                   int32_t shift_change, const double s[FA_N_STATE], double lim, double z[2]) {
    const double scale = fa_power_of_two(shift_change);
    double r[2];
    for (int i = 0; i < 2; i++) {
        double acc = 0.0;
        for (int j = 0; j < FA_N_STATE; j++) acc = acc + k_old[i][j] * s[j];
        acc = acc * scale;
        for (int j = 0; j < 8; j++) acc = acc - k_new[i][j] * s[j];
        r[i] = acc;
    }
    const double a = k_new[0][8], b = k_new[0][9], c = k_new[1][8], d = k_new[1][9];
    const double det = a * d - b * c;
    if (det == 0.0) return 0;
    z[0] = (d * r[0] - b * r[1]) / det;
    z[1] = (a * r[1] - c * r[0]) / det;
    for (int i = 0; i < 2; i++) {
        if (!(z[i] - z[i] == 0.0)) return 0; /* nan or inf */
        z[i] = z[i] > lim ? lim : z[i] < -lim ? -lim : z[i];
    }
    return 1;
}

/* half up: floor(v + 0.5), for |v| <= 2^31 */
static q31_t round_half_up(double v) {
    const double y = v + 0.5;
    int64_t t = (int64_t)y;
    if ((double)t > y) t -= 1;
    return t > FA_Q31_MAX ? FA_Q31_MAX : t < FA_Q31_MIN ? FA_Q31_MIN : (q31_t)t;
}

/* noinline: the arrays of a switch stay off the stack of every other tick */
__attribute__((noinline)) static void switch_fixed(fa_fw_t *fw, q31_t s[FA_N_STATE]) {
    double ko[FA_N_OUT][FA_N_STATE], kn[FA_N_OUT][FA_N_STATE], sd[FA_N_STATE], z[2];
    for (int i = 0; i < FA_N_OUT; i++)
        for (int j = 0; j < FA_N_STATE; j++) {
            ko[i][j] = (double)fw->cfg.k_fixed[i][j];
            kn[i][j] = (double)fw->next_k_fixed[i][j];
        }
    for (int j = 0; j < FA_N_STATE; j++) sd[j] = (double)s[j];
    if (carried(ko, kn, fw->next_shift_change, sd, (double)fw->cfg.z_limit_q31, z)) {
        for (int i = 0; i < 2; i++) fw->z_q31[i] = s[8 + i] = round_half_up(z[i]);
    }
    for (int i = 0; i < FA_N_OUT; i++)
        for (int j = 0; j < FA_N_STATE; j++) fw->cfg.k_fixed[i][j] = fw->next_k_fixed[i][j];
    fw->cfg.out_shift = fw->next_out_shift;
    fw->pending = 0;
}

__attribute__((noinline)) static void switch_f32(fa_fw_t *fw, float s[FA_N_STATE]) {
    double ko[FA_N_OUT][FA_N_STATE], kn[FA_N_OUT][FA_N_STATE], sd[FA_N_STATE], z[2];
    for (int i = 0; i < FA_N_OUT; i++)
        for (int j = 0; j < FA_N_STATE; j++) {
            ko[i][j] = (double)fw->k_f32[i][j];
            kn[i][j] = (double)(float)fw->next_k_float[i][j];
        }
    for (int j = 0; j < FA_N_STATE; j++) sd[j] = (double)s[j];
    if (carried(ko, kn, 0, sd, (double)fw->z_limit_f32, z)) {
        for (int i = 0; i < 2; i++) fw->z_f32[i] = s[8 + i] = (float)z[i];
    }
    for (int i = 0; i < FA_N_OUT; i++)
        for (int j = 0; j < FA_N_STATE; j++) {
            fw->cfg.k_float[i][j] = fw->next_k_float[i][j];
            fw->k_f32[i][j] = (float)fw->next_k_float[i][j];
        }
    fw->pending = 0;
}

__attribute__((noinline)) static void switch_f64(fa_fw_t *fw, double s[FA_N_STATE]) {
    double z[2];
    if (carried((const double(*)[FA_N_STATE])fw->cfg.k_float, (const double(*)[FA_N_STATE])fw->next_k_float, 0, s,
                fw->cfg.z_limit_rad_s, z)) {
        for (int i = 0; i < 2; i++) fw->z_f64[i] = s[8 + i] = z[i];
    }
    for (int i = 0; i < FA_N_OUT; i++)
        for (int j = 0; j < FA_N_STATE; j++) fw->cfg.k_float[i][j] = fw->next_k_float[i][j];
    fw->pending = 0;
}

/* a float's bits */
static uint32_t float_bits(float f) {
    union {
        float f;
        uint32_t u;
    } b;
    b.f = f;
    return b.u;
}

/* the count difference of one tick, clamped to 32 bits */
static int32_t count_step(int32_t now, int32_t prev) {
    int64_t d = (int64_t)now - prev;
    return d > INT32_MAX ? INT32_MAX : d < INT32_MIN ? INT32_MIN : (int32_t)d;
}

static void prime(fa_fw_t *fw, const int32_t counts[FA_N_ENC]) {
    if (!fw->primed) {
        for (int j = 0; j < FA_N_ENC; j++) fw->prev_counts[j] = counts[j];
        fw->primed = 1;
    }
}

#if FA_FW_STATS
/* |a| for the peak of the states */
static uint32_t magnitude_q31(q31_t a) { return a < 0 ? (uint32_t)0 - (uint32_t)a : (uint32_t)a; }

/* a value outside q31 (before fa_sat_q31 clips it) */
static int outside_q31(int64_t a) { return a > FA_Q31_MAX || a < FA_Q31_MIN; }

/* The exact sum of a row's products as hi * 2^32 + lo (lo in [0, 2^32)): up to 10 products of 2^62 need 66
 * bits, more than the accumulator fa_dot_q31 wraps in. */
static void exact_dot_q31(const q31_t *a, const q31_t *x, int n, int64_t *hi, uint32_t *lo) {
    int64_t h = 0;
    uint64_t l = 0;
    for (int j = 0; j < n; j++) {
        q63_t p = (q63_t)a[j] * x[j];
        h += p >> 32; /* arithmetic: p = (p >> 32) * 2^32 + its low word */
        l += (uint32_t)((uint64_t)p & 0xFFFFFFFFu);
    }
    *hi = h + (int64_t)(l >> 32);
    *lo = (uint32_t)l;
}

/* the peak of |hi * 2^32 + lo| */
static void note_acc(fa_fw_stats_t *st, int64_t hi, uint32_t lo) {
    uint64_t mhi = (uint64_t)hi;
    uint32_t mlo = lo;
    if (hi < 0) { /* -(hi 2^32 + lo) = (-hi - 1) 2^32 + (2^32 - lo) where lo > 0 */
        mhi = lo ? (uint64_t)(-(hi + 1)) : (uint64_t)0 - (uint64_t)hi;
        mlo = lo ? (uint32_t)(0x100000000ULL - lo) : 0u;
    }
    uint64_t phi = ((uint64_t)st->peak_acc[2] << 32) | st->peak_acc[1];
    if (mhi > phi || (mhi == phi && mlo > st->peak_acc[0])) {
        st->peak_acc[0] = mlo;
        st->peak_acc[1] = (uint32_t)mhi;
        st->peak_acc[2] = (uint32_t)(mhi >> 32);
    }
}
#endif

/* ------------------------------------------------------------------------------------------------- */
static void tick_fixed(fa_fw_t *fw, const int32_t counts[FA_N_ENC], const int32_t rates[FA_N_ENC],
                       int32_t codes[FA_N_OUT]) {
    const fa_fw_config_t *c = &fw->cfg;
    q31_t s[FA_N_STATE];
    for (int j = 0; j < FA_N_ENC; j++) {
        /* angle error, a fraction of the full scale */
        int64_t e = (((int64_t)counts[j] * c->angle_mul[j]) >> c->angle_shift[j]) - c->ref_q31[j];
#if FA_FW_STATS
        fw->stats.state_saturations += (uint32_t)outside_q31(e);
#endif
        s[2 * j] = fa_sat_q31(e);
    }
    if (c->velocity_from_counts) {
        prime(fw, counts);
        for (int j = 0; j < FA_N_ENC; j++) {
            q31_t raw = fa_mul_shift_sat_q31(count_step(counts[j], fw->prev_counts[j]), c->diff_mul[j],
                                             c->diff_shift[j]);
            fw->vf_q31[j] = fa_add_q31(fw->vf_q31[j], fa_mult_q31(c->alpha_q31, fa_sub_q31(raw, fw->vf_q31[j])));
            s[2 * j + 1] = fw->vf_q31[j];
            fw->prev_counts[j] = counts[j];
#if FA_FW_STATS
            fw->stats.state_saturations += (uint32_t)(raw == FA_Q31_MAX || raw == FA_Q31_MIN ||
                                                      fw->vf_q31[j] == FA_Q31_MAX || fw->vf_q31[j] == FA_Q31_MIN);
#endif
        }
    } else {
        for (int j = 0; j < FA_N_ENC; j++) {
            int64_t v = ((int64_t)rates[j] * c->rate_mul) >> c->rate_shift;
#if FA_FW_STATS
            fw->stats.state_saturations += (uint32_t)outside_q31(v);
#endif
            s[2 * j + 1] = fa_sat_q31(v);
        }
    }
    s[8] = fw->z_q31[0];
    s[9] = fw->z_q31[1];
    if (fw->pending) switch_fixed(fw, s);
    for (int j = 0; j < FA_N_STATE; j++) fw->state_raw[j] = (uint32_t)s[j];
#if FA_FW_STATS
    for (int j = 0; j < FA_N_STATE; j++) {
        uint32_t m = magnitude_q31(s[j]);
        if (m > fw->stats.peak_state) fw->stats.peak_state = m;
    }
#endif

    const int dac_shift = (c->format == FA_FORMAT_Q31 ? 32 : 16) - c->dac_bits;
    for (int i = 0; i < FA_N_OUT; i++) {
        if (c->format == FA_FORMAT_Q31) {
            q31_t v = fa_dot_q31(c->k_fixed[i], s, FA_N_STATE);
#if FA_FW_STATS
            int64_t hi;
            uint32_t lo;
            exact_dot_q31(c->k_fixed[i], s, FA_N_STATE, &hi, &lo);
            int64_t out = hi * 2 + (int64_t)(lo >> 31); /* the exact sum >> 31 */
            fw->stats.product_overflows += (uint32_t)outside_q31(out);
            note_acc(&fw->stats, hi, lo);
#endif
            q31_t f = fa_scale_q31(fa_negate_q31(v), c->out_scale, (int8_t)c->out_shift);
            if (f == INT32_MAX || f == INT32_MIN) fw->n_output_sat++;
            codes[i] = f >> dac_shift;
        } else {
            q15_t k15[FA_N_STATE], s15[FA_N_STATE];
            for (int j = 0; j < FA_N_STATE; j++) {
                k15[j] = (q15_t)c->k_fixed[i][j];
                s15[j] = fa_q31_to_q15(s[j]);
            }
            q15_t v = fa_dot_q15(k15, s15, FA_N_STATE);
#if FA_FW_STATS
            q63_t acc = 0;
            for (int j = 0; j < FA_N_STATE; j++) acc += (int32_t)k15[j] * s15[j];
            fw->stats.product_overflows += (uint32_t)((acc >> 15) > FA_Q15_MAX || (acc >> 15) < FA_Q15_MIN);
            note_acc(&fw->stats, acc >> 32, (uint32_t)((uint64_t)acc & 0xFFFFFFFFu));
#endif
            q15_t f = fa_scale_q15(fa_negate_q15(v), (q15_t)c->out_scale, (int8_t)c->out_shift);
            if (f == INT16_MAX || f == INT16_MIN) fw->n_output_sat++;
            codes[i] = (int32_t)f >> dac_shift;
        }
    }
    /* the integrator after the product: this tick's command used this tick's z */
    for (int i = 0; i < 2; i++) {
        q31_t z = fa_add_q31(fw->z_q31[i], fa_mult_q31(s[LINK_STATE[i]], c->period_q31));
        q31_t zc = fa_clip_q31(z, -c->z_limit_q31, c->z_limit_q31);
        if (zc != z) fw->n_integrator_clamp++;
        fw->z_q31[i] = zc;
    }
}

/* ------------------------------------------------------------------------------------------------- */
static int32_t floor_to_i32_f32(float x) {
    int32_t i = (int32_t)x;
    return ((float)i > x) ? i - 1 : i;
}

static int32_t floor_to_i32_f64(double x) {
    int32_t i = (int32_t)x;
    return ((double)i > x) ? i - 1 : i;
}

static int32_t clamp_code(int32_t code, int dac_bits) {
    const int32_t hi = (1 << (dac_bits - 1)) - 1, lo = -(1 << (dac_bits - 1));
    return code > hi ? hi : code < lo ? lo : code;
}

static void tick_f32(fa_fw_t *fw, const int32_t counts[FA_N_ENC], const int32_t rates[FA_N_ENC],
                     int32_t codes[FA_N_OUT]) {
    float s[FA_N_STATE];
    for (int j = 0; j < FA_N_ENC; j++) s[2 * j] = (float)counts[j] * fw->angle_lsb_f32[j] - fw->ref_f32[j];
    if (fw->cfg.velocity_from_counts) {
        prime(fw, counts);
        for (int j = 0; j < FA_N_ENC; j++) {
            float raw = (float)((int64_t)counts[j] - fw->prev_counts[j]) * fw->diff_lsb_f32[j];
            fw->vf_f32[j] = fw->vf_f32[j] + fw->alpha_f32 * (raw - fw->vf_f32[j]);
            s[2 * j + 1] = fw->vf_f32[j];
            fw->prev_counts[j] = counts[j];
        }
    } else {
        for (int j = 0; j < FA_N_ENC; j++) s[2 * j + 1] = (float)rates[j] * fw->rate_lsb_f32;
    }
    s[8] = fw->z_f32[0];
    s[9] = fw->z_f32[1];
    if (fw->pending) switch_f32(fw, s);
    for (int j = 0; j < FA_N_STATE; j++) fw->state_raw[j] = float_bits(s[j]);
    for (int i = 0; i < FA_N_OUT; i++) {
        float acc = 0.0f;
        for (int j = 0; j < FA_N_STATE; j++) acc = acc + fw->k_f32[i][j] * s[j];
        float u = -acc;
        if (u > fw->i_max_f32 || u < -fw->i_max_f32) fw->n_output_sat++;
        if (u > fw->i_max_f32) u = fw->i_max_f32;
        else if (u < -fw->i_max_f32) u = -fw->i_max_f32;
        codes[i] = clamp_code(floor_to_i32_f32(u * fw->dac_per_a_f32), fw->cfg.dac_bits);
    }
    for (int i = 0; i < 2; i++) {
        float z = fw->z_f32[i] + fw->period_f32 * s[LINK_STATE[i]];
        if (z > fw->z_limit_f32 || z < -fw->z_limit_f32) fw->n_integrator_clamp++;
        if (z > fw->z_limit_f32) z = fw->z_limit_f32;
        else if (z < -fw->z_limit_f32) z = -fw->z_limit_f32;
        fw->z_f32[i] = z;
    }
}

static void tick_f64(fa_fw_t *fw, const int32_t counts[FA_N_ENC], const int32_t rates[FA_N_ENC],
                     int32_t codes[FA_N_OUT]) {
    const fa_fw_config_t *c = &fw->cfg;
    double s[FA_N_STATE];
    for (int j = 0; j < FA_N_ENC; j++) s[2 * j] = (double)counts[j] * c->angle_lsb_rad[j] - c->ref_rad[j];
    if (c->velocity_from_counts) {
        prime(fw, counts);
        for (int j = 0; j < FA_N_ENC; j++) {
            double raw = (double)((int64_t)counts[j] - fw->prev_counts[j]) * c->diff_lsb_rad_s[j];
            fw->vf_f64[j] = fw->vf_f64[j] + c->alpha * (raw - fw->vf_f64[j]);
            s[2 * j + 1] = fw->vf_f64[j];
            fw->prev_counts[j] = counts[j];
        }
    } else {
        for (int j = 0; j < FA_N_ENC; j++) s[2 * j + 1] = (double)rates[j] * c->rate_lsb_rad_s;
    }
    s[8] = fw->z_f64[0];
    s[9] = fw->z_f64[1];
    if (fw->pending) switch_f64(fw, s);
    for (int j = 0; j < FA_N_STATE; j++) fw->state_raw[j] = float_bits((float)s[j]);
    for (int i = 0; i < FA_N_OUT; i++) {
        double acc = 0.0;
        for (int j = 0; j < FA_N_STATE; j++) acc = acc + c->k_float[i][j] * s[j];
        double u = -acc;
        if (u > c->i_max_a || u < -c->i_max_a) fw->n_output_sat++;
        if (u > c->i_max_a) u = c->i_max_a;
        else if (u < -c->i_max_a) u = -c->i_max_a;
        codes[i] = clamp_code(floor_to_i32_f64(u * c->dac_codes_per_a), c->dac_bits);
    }
    for (int i = 0; i < 2; i++) {
        double z = fw->z_f64[i] + c->period_s * s[LINK_STATE[i]];
        if (z > c->z_limit_rad_s || z < -c->z_limit_rad_s) fw->n_integrator_clamp++;
        if (z > c->z_limit_rad_s) z = c->z_limit_rad_s;
        else if (z < -c->z_limit_rad_s) z = -c->z_limit_rad_s;
        fw->z_f64[i] = z;
    }
}

void fa_fw_tick(fa_fw_t *fw, const int32_t counts[FA_N_ENC], const int32_t rates[FA_N_ENC],
                int32_t codes[FA_N_OUT]) {
#if FA_FW_STATS
    fw->stats.ticks++;
#endif
    switch (fw->cfg.format) {
    case FA_FORMAT_Q31:
    case FA_FORMAT_Q15: tick_fixed(fw, counts, rates, codes); break;
    case FA_FORMAT_FLOAT32: tick_f32(fw, counts, rates, codes); break;
    default: tick_f64(fw, counts, rates, codes); break;
    }
}
