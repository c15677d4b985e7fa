/* fa_engine.c: the native lock-step engine (fa_engine.h). Each line follows
 * hil/loop.py run() and the stages of hil/lockstep.py, in the same order and
 * with the same floating-point operations, so that the plant sees the same
 * inputs at the same times and the results are equal bit for bit. */
#define _POSIX_C_SOURCE 199309L /* clock_gettime */

#include "fa_engine.h"

#include <math.h>
#include <stdbool.h>
#include <stddef.h>
#include <time.h>

#include "fmi2FunctionTypes.h"
#include "fmi3FunctionTypes.h"
#include "fa_node.h"  /* fa_frame_crc: the frames' CRC-8, from the C reference's library */
#include "flexarm.h"  /* the frames' pack and unpack code, generated from the DBC (also in that library) */

#define MAX_SEGMENTS (FA_BUS_MAX_PENDING + 1)
#define SWITCH_EPS 1e-6 /* hil/bustime.py SWITCH_EPS: no plant step shorter than this fraction of a period */

static uint64_t now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000000u + (uint64_t)ts.tv_nsec;
}

uint32_t fa_engine_size(void) { return (uint32_t)sizeof(fa_engine_t); }
uint32_t fa_engine_out_size(void) { return (uint32_t)sizeof(fa_engine_out_t); }
uint32_t fa_engine_bus_size(void) { return (uint32_t)sizeof(fa_engine_bus_t); }

/* floor(v) as Python's math.floor, then into an int32 as ctypes stores an int: modulo 2^32 */
static int32_t floor_to_int32(double v) {
    double f = floor(v);
    if (f >= -2147483648.0 && f <= 2147483647.0) return (int32_t)f;
    double r = fmod(f, 4294967296.0); /* exact for an integer-valued double */
    if (r < 0.0) r += 4294967296.0;
    uint32_t u = (uint32_t)r;
    return (int32_t)u;
}

/* plant_fmu/sensors.py CurrentDriver: a code pair the DAC can output */
static bool dac_ok(const fa_engine_t *e, int32_t c1, int32_t c2) {
    return c1 >= e->dac_min && c1 <= e->dac_max && c2 >= e->dac_min && c2 <= e->dac_max;
}

static int set_inputs(const fa_engine_t *e, double i1, double i2, double d1, double d2) {
    const double v[4] = {i1, i2, d1, d2};
    if (e->fmi_version == 2) {
        return ((fmi2SetRealTYPE *)e->set_real)((fmi2Component)e->instance, e->in_vr, 4, v);
    }
    return ((fmi3SetFloat64TYPE *)e->set_real)((fmi3Instance)e->instance, e->in_vr, 4, v, 4);
}

static int do_step(const fa_engine_t *e, fa_engine_out_t *out, double t, double h) {
    out->fmu_calls++;
    if (e->fmi_version == 2) {
        return ((fmi2DoStepTYPE *)e->do_step)((fmi2Component)e->instance, t, h, fmi2True);
    }
    bool event = false, terminate = false, early = false;
    double last = 0.0;
    return ((fmi3DoStepTYPE *)e->do_step)((fmi3Instance)e->instance, t, h, true, &event, &terminate, &early, &last);
}

static int get_outputs(const fa_engine_t *e, double x[8]) {
    if (e->fmi_version == 2) {
        return ((fmi2GetRealTYPE *)e->get_real)((fmi2Component)e->instance, e->out_vr, 8, x);
    }
    return ((fmi3GetFloat64TYPE *)e->get_real)((fmi3Instance)e->instance, e->out_vr, 8, x, 8);
}

/* PlantFMU.step, step_split and step_segments: the currents cur[i] from fraction frac[i] of the step on
 * (frac[0] = 0). Status > 1 (error, fatal; FMI 2 also discard) is a failed plant. */
static int plant_step(const fa_engine_t *e, fa_engine_out_t *out, int n_seg, const double *frac,
                      const double (*cur)[2], double d1, double d2, double x[8]) {
    const double h = e->step_s;
    const double t0 = e->start_time_s + (double)out->n_plant_steps * h;
    const double t_next = e->start_time_s + (double)(out->n_plant_steps + 1) * h;
    int s;
    for (int i = 1; i < n_seg; i++) {
        if (!(frac[i] > frac[i - 1] && frac[i] < 1.0)) return 3; /* the PlantError of a bad schedule */
    }
    double t = t0;
    for (int i = 0; i < n_seg; i++) {
        const double t_end = i + 1 < n_seg ? t0 + frac[i + 1] * h : t_next;
        if ((s = set_inputs(e, cur[i][0], cur[i][1], d1, d2)) > 1) return s;
        if ((s = do_step(e, out, t, n_seg == 1 ? h : t_end - t)) > 1) return s;
        t = t_end;
    }
    out->n_plant_steps++;
    if ((s = get_outputs(e, x)) > 1) return s;
    return 0;
}

/* -- the timed bus (hil/bustime.py) ------------------------------------------------------------------ */

int32_t fa_engine_frame_bits(uint32_t id, const uint8_t *data, uint8_t len) {
    uint8_t bits[19 + 64 + 15];
    int nb = 0;
    if (len > 8 || id > 0x7FFu) return -1; /* not a classic base frame */
    bits[nb++] = 0; /* SOF */
    for (int i = 0; i < 11; i++) bits[nb++] = (uint8_t)((id >> (10 - i)) & 1u);
    bits[nb++] = 0; /* RTR: a data frame */
    bits[nb++] = 0; /* IDE: base format */
    bits[nb++] = 0; /* r0 */
    for (int i = 0; i < 4; i++) bits[nb++] = (uint8_t)((len >> (3 - i)) & 1u);
    for (int j = 0; j < len; j++) {
        for (int i = 0; i < 8; i++) bits[nb++] = (uint8_t)((data[j] >> (7 - i)) & 1u);
    }
    uint32_t crc = 0; /* CRC-15/CAN, polynomial 0x4599 */
    for (int i = 0; i < nb; i++) {
        const uint32_t next = bits[i] ^ ((crc >> 14) & 1u);
        crc = (crc << 1) & 0x7FFFu;
        if (next) crc ^= 0x4599u;
    }
    for (int i = 0; i < 15; i++) bits[nb++] = (uint8_t)((crc >> (14 - i)) & 1u);
    int stuffed = 0, run = 0, last = -1;
    for (int i = 0; i < nb; i++) {
        if (bits[i] == last) {
            run++;
        } else {
            run = 1;
            last = bits[i];
        }
        if (run == 5) { /* a stuff bit of the other level starts the next run */
            stuffed++;
            run = 1;
            last = 1 - bits[i];
        }
    }
    return nb + stuffed + 1 + 2 + 7 + 3; /* CRC delimiter, ACK slot and delimiter, EOF, interframe space */
}

static int bus_queue(fa_engine_bus_t *b, double ready_s, uint32_t id, const uint8_t *data, uint8_t len, int32_t kind,
                     int32_t tick) {
    if (b->n_waiting >= b->waiting_cap) return -1;
    fa_bus_entry_t *w = &b->waiting[b->n_waiting++];
    w->ready_s = ready_s;
    w->seq = b->seq++;
    w->id = id;
    w->len = len;
    for (int i = 0; i < len; i++) w->data[i] = data[i];
    w->bits = fa_engine_frame_bits(id, data, len);
    w->kind = kind;
    w->tick = tick;
    return 0;
}

/* when the next transmission starts; false with nothing queued */
static bool bus_next_start(const fa_engine_bus_t *b, double *start_s) {
    if (b->n_waiting == 0) return false;
    double first = b->waiting[0].ready_s;
    for (int32_t i = 1; i < b->n_waiting; i++) {
        if (b->waiting[i].ready_s < first) first = b->waiting[i].ready_s;
    }
    *start_s = b->free_at_s > first ? b->free_at_s : first;
    return true;
}

/* the frame that wins arbitration at start_s: among those ready, the lowest (ID, ready time, order queued) */
static fa_bus_entry_t bus_transmit(fa_engine_bus_t *b, double start_s, double *end_s) {
    int32_t win = -1;
    for (int32_t i = 0; i < b->n_waiting; i++) {
        const fa_bus_entry_t *w = &b->waiting[i];
        if (w->ready_s > start_s) continue;
        if (win < 0) {
            win = i;
            continue;
        }
        const fa_bus_entry_t *v = &b->waiting[win];
        if (w->id < v->id || (w->id == v->id && (w->ready_s < v->ready_s ||
                                                 (w->ready_s == v->ready_s && w->seq < v->seq)))) {
            win = i;
        }
    }
    const fa_bus_entry_t sent = b->waiting[win];
    b->waiting[win] = b->waiting[--b->n_waiting];
    const double end = start_s + (double)sent.bits * b->bit_s;
    b->free_at_s = end;
    b->busy_s += end - start_s;
    b->frames++;
    *end_s = end;
    return sent;
}

static int32_t echo_tick(int32_t tick_now, uint32_t echo16) {
    return tick_now - (int32_t)(((uint32_t)tick_now - echo16) & 0xFFFFu);
}

/* hil/receiver.py CommandReceiver.take: 1 and the codes for a valid FA_CMD, else 0 (counted) */
static int bus_take(const fa_engine_t *e, fa_engine_bus_t *b, const fa_bus_entry_t *f, int32_t codes[2],
                    uint32_t *echo) {
    struct flexarm_fa_cmd_t cmd;
    if (f->len != FLEXARM_FA_CMD_LENGTH || f->data[0] != fa_frame_crc(f->id, f->data, f->len) ||
        flexarm_fa_cmd_unpack(&cmd, f->data, f->len) != 0 || !dac_ok(e, cmd.code1, cmd.code2)) {
        b->rejected++;
        return 0;
    }
    if ((int32_t)cmd.alive == b->rx_last_alive) { /* a repeat: stale or replayed */
        b->rejected++;
        return 0;
    }
    b->rx_last_alive = cmd.alive;
    b->accepted++;
    codes[0] = cmd.code1;
    codes[1] = cmd.code2;
    *echo = cmd.tick;
    return 1;
}

static void seal(fa_engine_frame_t *f, uint32_t id, int len) {
    f->id = id;
    f->len = (uint8_t)len;
    f->data[0] = fa_frame_crc(id, f->data, f->len);
}

static int32_t wrap_count(int32_t count) {
    return (int32_t)(((uint32_t)count + 0x800000u) & 0xFFFFFFu) - 0x800000;
}

/* bus/frames.py tick_frames: encoders, rate words (with_rates), FA_SYNC last; alive counter tick mod 16 */
static int tick_frames(const fa_engine_bus_t *b, int32_t k, const int32_t counts[4], const int32_t rates[4],
                       fa_engine_frame_t f[5]) {
    const uint8_t alive = (uint8_t)(k & 0xF);
    int n = 0;
    struct flexarm_fa_enc_link_t link = {0, alive, wrap_count(counts[0]), wrap_count(counts[1])};
    seal(&f[n], FLEXARM_FA_ENC_LINK_FRAME_ID, flexarm_fa_enc_link_pack(f[n].data, &link, 8));
    n++;
    struct flexarm_fa_enc_motor_t motor = {0, alive, wrap_count(counts[2]), wrap_count(counts[3])};
    seal(&f[n], FLEXARM_FA_ENC_MOTOR_FRAME_ID, flexarm_fa_enc_motor_pack(f[n].data, &motor, 8));
    n++;
    if (b->with_rates) {
        struct flexarm_fa_rate_link_t rl = {0, alive, (int16_t)rates[0], (int16_t)rates[1]};
        seal(&f[n], FLEXARM_FA_RATE_LINK_FRAME_ID, flexarm_fa_rate_link_pack(f[n].data, &rl, 8));
        n++;
        struct flexarm_fa_rate_motor_t rm = {0, alive, (int16_t)rates[2], (int16_t)rates[3]};
        seal(&f[n], FLEXARM_FA_RATE_MOTOR_FRAME_ID, flexarm_fa_rate_motor_pack(f[n].data, &rm, 8));
        n++;
    }
    /* cmd_age 254: unknown (the loop applies the commands with the configured latency, as the joint check assumes) */
    struct flexarm_fa_sync_t sync = {0, alive, (uint8_t)(b->with_rates ? 1 : 0), 0, (uint16_t)(k & 0xFFFF), 254};
    /* drive 0: the engine's boards have no current sense (run_spec runs those in the Python loop) */
    seal(&f[n], FLEXARM_FA_SYNC_FRAME_ID, flexarm_fa_sync_pack(f[n].data, &sync, 8));
    return n + 1;
}

/* BusTimedLink.exchange: tick k's frames over the bus until the next tick; the schedule of currents the plant
 * sees over the period (n_seg pairs from fractions frac), and the command computed from these words (has_now). */
static int32_t bus_exchange(const fa_engine_t *e, fa_engine_out_t *out, int32_t k, const int32_t counts[4],
                            const int32_t rates[4], int *n_seg, double *frac, double (*cur)[2], double now[2],
                            int *has_now) {
    fa_engine_bus_t *b = e->bus;
    const double t_k = (double)k * b->period_s;
    const double t_next = t_k + b->period_s;
    const double a = e->amps_per_code;
    fa_engine_frame_t f[5], answer[2];
    const int n_frames = tick_frames(b, k, counts, rates, f);
    for (int i = 0; i < n_frames; i++) {
        if (bus_queue(b, t_k, f[i].id, f[i].data, f[i].len, FA_BUS_PLANT, k) != 0) return FA_ENGINE_BUS_FULL;
    }
    if (t_k >= b->next_hb_s) {
        for (int i = 0; i < 2; i++) {
            const fa_engine_frame_t *hb = &b->heartbeat[i];
            if (bus_queue(b, t_k, hb->id, hb->data, hb->len, FA_BUS_HEARTBEAT, k) != 0) return FA_ENGINE_BUS_FULL;
        }
        b->next_hb_s = t_k + b->heartbeat_s;
    }
    double start, end;
    while (bus_next_start(b, &start) && start < t_next) {
        const fa_bus_entry_t sent = bus_transmit(b, start, &end);
        if (sent.kind == FA_BUS_PLANT) {
            const int n = b->node_rx(b->node_ctx, sent.id, sent.data, sent.len, answer);
            if (e->abort_flag != NULL && *e->abort_flag) return FA_ENGINE_ABORTED;
            for (int i = 0; i < n; i++) {
                struct flexarm_fa_cmd_t cmd;
                if (answer[i].id != b->cmd_id || flexarm_fa_cmd_unpack(&cmd, answer[i].data, answer[i].len) != 0) {
                    continue;
                }
                const int32_t tick = echo_tick(k, cmd.tick);
                if (tick >= 0 && tick < out->n_ticks) {
                    b->commands[2 * (size_t)tick] = cmd.code1;
                    b->commands[2 * (size_t)tick + 1] = cmd.code2;
                    b->has_command[tick] = 1;
                }
            }
            for (int i = 0; i < n; i++) {
                if (bus_queue(b, end + b->delay_s, answer[i].id, answer[i].data, answer[i].len, FA_BUS_CONTROLLER,
                              sent.tick) != 0) {
                    return FA_ENGINE_BUS_FULL;
                }
            }
        } else if (sent.kind == FA_BUS_CONTROLLER && sent.id == b->cmd_id) {
            int32_t codes[2];
            uint32_t echo;
            if (bus_take(e, b, &sent, codes, &echo)) {
                if (b->pending_n >= FA_BUS_MAX_PENDING || b->n_arrivals >= out->n_ticks) return FA_ENGINE_BUS_FULL;
                const int32_t slot = (b->pending_head + b->pending_n++) % FA_BUS_MAX_PENDING;
                b->pending_s[slot] = end;
                b->pending_codes[slot][0] = codes[0];
                b->pending_codes[slot][1] = codes[1];
                b->arrival_s[b->n_arrivals] = end;
                b->arrival_codes[2 * (size_t)b->n_arrivals] = codes[0];
                b->arrival_codes[2 * (size_t)b->n_arrivals + 1] = codes[1];
                b->n_arrivals++;
                b->latency_s[b->n_latency++] = end - (double)echo_tick(k, echo) * b->period_s;
            }
        }
    }
    /* the currents over the period: the held codes, then each command from the end of its frame on */
    int n = 1;
    frac[0] = 0.0;
    cur[0][0] = (double)b->codes[0] * a;
    cur[0][1] = (double)b->codes[1] * a;
    bool fresh = false;
    while (b->pending_n > 0 && (b->pending_s[b->pending_head] - t_k) / b->period_s < 1.0 - SWITCH_EPS) {
        const int32_t slot = b->pending_head;
        b->pending_head = (b->pending_head + 1) % FA_BUS_MAX_PENDING;
        b->pending_n--;
        b->since = 0; /* CommandReceiver.fresh */
        b->codes[0] = b->pending_codes[slot][0];
        b->codes[1] = b->pending_codes[slot][1];
        const double i1 = (double)b->codes[0] * a, i2 = (double)b->codes[1] * a;
        fresh = true;
        const double fr = (b->pending_s[slot] - t_k) / b->period_s;
        int at;
        if (fr <= SWITCH_EPS) {
            at = 0;
        } else if (fr > frac[n - 1] + SWITCH_EPS) {
            at = n++;
            frac[at] = fr;
        } else {
            at = n - 1;
        }
        cur[at][0] = i1;
        cur[at][1] = i2;
    }
    if (!fresh) { /* CommandReceiver.idle: hold, zero after timeout_ticks */
        b->since++;
        if (b->since > b->timeout_ticks) {
            if (b->since == b->timeout_ticks + 1) b->timeouts++;
            b->codes[0] = b->codes[1] = 0;
            b->zeroed_ticks++;
        }
        n = 1;
        cur[0][0] = (double)b->codes[0] * a;
        cur[0][1] = (double)b->codes[1] * a;
    }
    *n_seg = n;
    *has_now = b->has_command[k];
    if (*has_now) {
        const int32_t c1 = b->commands[2 * (size_t)k], c2 = b->commands[2 * (size_t)k + 1];
        if (!dac_ok(e, c1, c2)) return FA_ENGINE_DAC_RANGE;
        now[0] = (double)c1 * a;
        now[1] = (double)c2 * a;
    }
    return FA_ENGINE_RUNNING;
}

/* the row of tick k in the output arrays (and the scenario's inputs): k, or k mod the ring */
static size_t row(const fa_engine_out_t *out, int32_t k) {
    return out->ring > 0 ? (size_t)(k % out->ring) : (size_t)k;
}

static bool row_ok(const fa_engine_t *e, const double *x) {
    for (int i = 0; i < 8; i++) {
        if (!(fabs(x[i] - e->x_d[i]) <= e->diverged_rad)) return false; /* false for NaN too */
    }
    return true;
}

int32_t fa_engine_run(const fa_engine_t *e, fa_engine_out_t *out, int32_t k_stop) {
    const int32_t n = out->n_ticks;
    if (k_stop > n) k_stop = n;
    if (out->status != FA_ENGINE_RUNNING) return out->status;
    const int32_t m = e->latency_m;
    static const double zero[2] = {0.0, 0.0};
    const int32_t profile = e->profile;
    uint64_t t0 = 0, t1 = 0;
    for (int32_t k = out->k; k < k_stop; k++) {
        if (profile) t0 = now_ns();
        const size_t rk = row(out, k);
        const double *x = out->x + 8 * rk;
        double y[8];
        if (e->offset != NULL) {
            for (int i = 0; i < 8; i++) y[i] = x[i] + e->offset[8 * rk + (size_t)i];
        } else {
            for (int i = 0; i < 8; i++) y[i] = x[i];
        }
        double *u = out->u + 2 * rk;
        int n_seg = 1;
        double frac[MAX_SEGMENTS], cur[MAX_SEGMENTS][2];
        if (e->law != NULL) {
            /* firmware_model/law.py LqrKiLaw.tick, in its order: u = K e (+ K_I z), z += T (e0, e2), u = -u.
             * K e as numpy's matrix-vector product groups it here (two partial sums, the even and the odd terms,
             * added at the end), so that the two agree bit for bit with the pinned numpy (tests/test_engine.py) */
            const double *K = e->law, *Ki = e->law + 16;
            double err[8];
            for (int i = 0; i < 8; i++) err[i] = y[i] - e->x_d[i];
            for (int j = 0; j < 2; j++) {
                double even = 0.0, odd = 0.0;
                for (int i = 0; i < 8; i += 2) {
                    even += K[8 * j + i] * err[i];
                    odd += K[8 * j + i + 1] * err[i + 1];
                }
                u[j] = even + odd;
            }
            if (e->law_integral) {
                const double z0 = out->law_z[0], z1 = out->law_z[1];
                /* K_I z as numpy's BLAS forms it: the second product, then the first fused onto it */
                for (int j = 0; j < 2; j++) u[j] += fma(Ki[2 * j], z0, Ki[2 * j + 1] * z1);
                out->law_z[0] += e->law_period_s * err[0];
                out->law_z[1] += e->law_period_s * err[2];
            }
            u[0] = -u[0];
            u[1] = -u[1];
            frac[0] = 0.0;
            cur[0][0] = u[0];
            cur[0][1] = u[1];
            if (profile) { t1 = now_ns(); out->ns_tick += t1 - t0; t0 = t1; }
            goto plant;
        }
        /* sense: plant_fmu/sensors.py; a value read that is not finite has no word: diverged */
        for (int i = 0; i < 8; i++) {
            if (!isfinite(y[i]) && (i % 2 == 0 || e->read_rates)) {
                out->status = FA_ENGINE_DIVERGED;
                out->k = out->k_end = k;
                return out->status;
            }
        }
        int32_t *counts = out->counts + 4 * rk;
        for (int j = 0; j < 4; j++) counts[j] = floor_to_int32(y[2 * j] * e->counts_per_rad[j]);
        int32_t *rates = out->rates + 4 * rk;
        if (e->read_rates) {
            for (int j = 0; j < 4; j++) {
                double r = nearbyint(y[2 * j + 1] * e->rate_per_lsb); /* Python's round(): half to even */
                out->rate_buffer[j] = r > e->rate_max ? e->rate_max : r < e->rate_min ? e->rate_min : (int32_t)r;
                rates[j] = out->rate_buffer[j];
            }
        } else {
            for (int j = 0; j < 4; j++) rates[j] = 0;
        }
        /* the link: tick and latency (hil/loop.py LockstepLink), or the timed bus */
        if (profile) { t1 = now_ns(); out->ns_sense += t1 - t0; t0 = t1; }
        int32_t status = FA_ENGINE_RUNNING;
        if (e->bus != NULL) {
            double now[2] = {0.0, 0.0};
            int has_now = 0;
            status = bus_exchange(e, out, k, counts, rates, &n_seg, frac, cur, now, &has_now);
            u[0] = has_now ? now[0] : cur[n_seg - 1][0];
            u[1] = has_now ? now[1] : cur[n_seg - 1][1];
        } else {
            int32_t *codes = out->codes + 2 * rk;
            e->tick(e->tick_ctx, counts, out->rate_buffer, codes);
            if (e->abort_flag != NULL && *e->abort_flag) {
                status = FA_ENGINE_ABORTED;
            } else if (!dac_ok(e, codes[0], codes[1])) {
                status = FA_ENGINE_DAC_RANGE;
            } else {
                u[0] = (double)codes[0] * e->amps_per_code;
                u[1] = (double)codes[1] * e->amps_per_code;
                const double *after = k >= m ? out->u + 2 * row(out, k - m) : zero;
                const double *before = k >= m + 1 ? out->u + 2 * row(out, k - m - 1) : zero;
                n_seg = e->latency_f != 0.0 ? 2 : 1;
                frac[0] = 0.0;
                frac[1] = e->latency_f;
                const double *first = n_seg == 2 ? before : after;
                cur[0][0] = first[0];
                cur[0][1] = first[1];
                cur[1][0] = after[0];
                cur[1][1] = after[1];
            }
        }
        if (profile) { t1 = now_ns(); out->ns_tick += t1 - t0; t0 = t1; }
        if (status != FA_ENGINE_RUNNING) {
            out->status = status;
            out->k = out->k_end = k;
            return out->status;
        }
    plant:;
        /* the plant */
        double *x_next = out->x + 8 * row(out, k + 1);
        int s = plant_step(e, out, n_seg, frac, (const double(*)[2])cur, e->base[2 * rk], e->base[2 * rk + 1],
                           x_next);
        if (profile) out->ns_plant += now_ns() - t0;
        if (s != 0) {
            out->status = FA_ENGINE_PLANT_FAILED;
            out->fmi_status = s;
            out->k = out->k_end = k;
            return out->status;
        }
        /* every 10 ticks is soon enough (hil/loop.py): the first bad row ends the run */
        if (k % 10 == 9 || k == n - 1) {
            int32_t lo = k - 9 > 0 ? k - 9 : 0;
            for (int32_t r = lo; r <= k + 1; r++) {
                if (!row_ok(e, out->x + 8 * row(out, r))) {
                    out->status = FA_ENGINE_DIVERGED;
                    out->k = k + 1;
                    out->k_end = r;
                    return out->status;
                }
            }
        }
    }
    out->k = k_stop;
    out->k_end = k_stop;
    if (k_stop == n) out->status = FA_ENGINE_DONE;
    return out->status;
}
