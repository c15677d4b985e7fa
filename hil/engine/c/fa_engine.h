/* fa_engine.h: the native lock-step engine. One call runs ticks of a
 * firmware-in-the-loop point: the board's sensors, a controller tick, the
 * current drivers, the latency (fractional: the plant's step is split at the
 * switching instant) and the plant FMU, called through its own C API, with
 * no Python in the loop. It is hil/loop.py's run() with hil/lockstep.py's
 * stages, operation for operation, so that the two give the same numbers
 * bit for bit (tests/test_engine.py); hil/native.py drives it.
 *
 * The FMU is the instance the caller opened (fmpy loads the binary; its
 * fmi2/fmi3 SetReal|SetFloat64, GetReal|GetFloat64 and DoStep are passed in
 * as function pointers). The controller is a function with the signature of
 * fa_fw_tick (the C reference, called directly) or any other (a Python
 * back-end through a callback).
 */
#ifndef FA_ENGINE_H
#define FA_ENGINE_H

#include <stdint.h>

/* a controller tick: words in, two DAC codes out (fa_fw_tick's signature) */
typedef void (*fa_engine_tick_fn)(void *ctx, const int32_t counts[4], const int32_t rates[4], int32_t codes[2]);

/* a CAN frame, laid out as fa_node.h's fa_frame_t */
typedef struct {
    uint32_t id;
    uint8_t len;
    uint8_t data[8];
} fa_engine_frame_t;

/* a controller node: one received frame in, the frames it answers with out (fa_node_rx's signature) */
typedef int (*fa_engine_node_fn)(void *ctx, uint32_t id, const uint8_t *data, uint8_t len, fa_engine_frame_t out[2]);

/* a frame waiting for the bus (hil/bustime.py BusTimeline) */
typedef struct {
    double ready_s;
    uint64_t seq;
    uint32_t id;
    int32_t bits;                 /* its exact length on the wire, interframe space included */
    int32_t kind;                 /* FA_BUS_PLANT, FA_BUS_CONTROLLER or FA_BUS_HEARTBEAT */
    int32_t tick;                 /* the tick that queued it */
    uint8_t len;
    uint8_t data[8];
} fa_bus_entry_t;

enum { FA_BUS_PLANT = 0, FA_BUS_CONTROLLER = 1, FA_BUS_HEARTBEAT = 2 };
#define FA_BUS_MAX_PENDING 64     /* commands on the bus that end after the tick they were sent in */

/* The timed bus of hil/bustime.py BusTimedLink, in place of the latency: the
 * plant's tick frames (packed by the DBC's generated C code) and heartbeats
 * queued on a non-preemptive, ID-arbitrated bus; the node acting on each
 * frame as its last bit ends, its answers queued delay_s later; the plant's
 * end taking FA_CMD as hil/receiver.py CommandReceiver does (CRC, length, DAC
 * range, alive counter; hold, zero current after timeout_ticks); the plant's
 * step split at each command's end. */
typedef struct {
    /* configuration */
    double bit_s;                 /* 1 / bitrate */
    double delay_s;               /* the modelled latency: latency_ticks * period */
    double period_s;
    double heartbeat_s;           /* the heartbeats' period */
    int32_t with_rates;           /* the plant sends the rate frames */
    int32_t timeout_ticks;        /* the plant's command timeout */
    uint32_t cmd_id;
    fa_engine_node_fn node_rx;
    void *node_ctx;
    fa_engine_frame_t heartbeat[2]; /* FA_HB_PLANT and FA_HB_CTRL, queued by the plant's side every heartbeat_s */
    /* storage the caller provides */
    fa_bus_entry_t *waiting;      /* capacity waiting_cap */
    int32_t waiting_cap;
    int32_t *commands;            /* n x 2: the codes of the node's FA_CMD for tick k */
    uint8_t *has_command;         /* n: 1 where the node answered tick k */
    double *latency_s;            /* up to n: tick start to the end of each valid FA_CMD */
    double *arrival_s;            /* up to n: the end of each valid FA_CMD on the bus */
    int32_t *arrival_codes;       /* up to n x 2: its codes */
    /* state, zero before the first tick (but rx_last_alive = -1) */
    int32_t n_waiting, n_latency, n_arrivals;
    uint64_t seq, frames;
    double free_at_s, busy_s, next_hb_s;
    int32_t codes[2];             /* what the drivers output now */
    int32_t pending_head, pending_n;
    double pending_s[FA_BUS_MAX_PENDING];
    int32_t pending_codes[FA_BUS_MAX_PENDING][2];
    int32_t rx_last_alive, since;
    uint32_t accepted, rejected, zeroed_ticks, timeouts;
} fa_engine_bus_t;

typedef struct {
    /* the plant */
    int32_t fmi_version;          /* 2 or 3 */
    void *instance;               /* fmi2Component or fmi3Instance */
    void *set_real;               /* fmi2SetReal or fmi3SetFloat64 */
    void *get_real;               /* fmi2GetReal or fmi3GetFloat64 */
    void *do_step;                /* fmi2DoStep or fmi3DoStep */
    uint32_t in_vr[4];            /* i1, i2, d_theta1, d_omega1 */
    uint32_t out_vr[8];           /* the 8 states */
    double start_time_s, step_s;  /* t_k = start + k step (never a running sum) */
    /* the board */
    double counts_per_rad[4];     /* encoders: floor(angle * counts_per_rad) */
    double rate_per_lsb;          /* rate words: round-half-even(omega * rate_per_lsb), saturated */
    int32_t rate_min, rate_max;
    int32_t read_rates;           /* 1: the firmware reads rate words (velocity source "sensor") */
    double amps_per_code;         /* current drivers */
    int32_t dac_min, dac_max;
    /* the latency L = m + f ticks, f in [0, 1) */
    int32_t latency_m;
    double latency_f;
    /* the scenario: per tick, the measurement offset (n x 8, or NULL) and the base excitation (n x 2) */
    const double *offset;
    const double *base;
    double x_d[8];                /* the desired state */
    double diverged_rad;          /* an error beyond this (or not finite) ends the run as diverged */
    /* the controller */
    fa_engine_tick_fn tick;
    void *tick_ctx;
    volatile int32_t *abort_flag; /* set by a callback that failed; NULL: none */
    int32_t profile;              /* 1: time the stages (fa_engine_out_t.ns_*) */
    fa_engine_bus_t *bus;         /* NULL: the latency of latency_m and latency_f; else the timed bus (tick unused) */
    /* the float reference in place of the firmware (firmware_model/law.py LqrKiLaw): NULL, or K_LQR (2 x 8) then
     * K_I (2 x 2), row-major; the currents from the true state (plus the scenario's offset), no sensor, no
     * driver, no latency. Its integrator is out->law_z. */
    const double *law;
    int32_t law_integral;         /* 1: K_I acts (the LQR-KI law); 0: the plain LQR */
    double law_period_s;          /* the integrator's step */
} fa_engine_t;

enum {
    FA_ENGINE_RUNNING = 0,        /* ticks left (a chunk ended) */
    FA_ENGINE_DONE = 1,           /* all ticks run */
    FA_ENGINE_DIVERGED = 2,       /* an error passed diverged_rad, or a state was not finite */
    FA_ENGINE_PLANT_FAILED = 3,   /* the FMU refused a call (counted as diverged at that tick) */
    FA_ENGINE_DAC_RANGE = 4,      /* the controller returned a code outside the DAC's range */
    FA_ENGINE_ABORTED = 5,        /* the tick callback set abort_flag */
    FA_ENGINE_BUS_FULL = 6        /* more frames waiting than the storage holds */
};

typedef struct {
    int32_t n_ticks;              /* the run's length */
    double *x;                    /* (n + 1) x 8: x[0] is the initial state, given */
    double *u;                    /* n x 2: the currents commanded at t_k */
    int32_t *codes;               /* n x 2 */
    int32_t *counts;              /* n x 4 */
    int32_t *rates;               /* n x 4: the rate words (0 where the firmware does not read them) */
    /* the state between chunks and the outcome */
    int32_t k;                    /* the next tick */
    int32_t k_end;                /* ticks kept (the run's length unless it ended early) */
    int32_t status;
    int32_t fmi_status;           /* what the FMU returned, with FA_ENGINE_PLANT_FAILED */
    int32_t n_plant_steps;        /* the FMU's communication steps so far (PlantFMU.n_steps) */
    int32_t rate_buffer[4];       /* the rate words last passed to the tick */
    uint64_t fmu_calls;           /* DoStep calls */
    /* with profile: nanoseconds spent in each stage (the loop's own is the rest of the wall time) */
    uint64_t ns_sense, ns_tick, ns_plant;
    double law_z[2];              /* the float reference's integrator (zero before the first tick) */
    /* 0: x, u, codes, counts, rates and the scenario's offset and base hold every tick; R > 0: they are rings
     * of R rows, tick k in row k mod R (x: the state at t_k), so that a run of any length takes R rows: the
     * caller fills the inputs of a chunk before it and reads its rows after it (R > the chunk + the latency
     * + 11). Not with the timed bus, whose storage is per tick. */
    int32_t ring;
} fa_engine_out_t;

/* Run ticks out->k .. min(k_stop, n_ticks) - 1. Returns out->status. */
int32_t fa_engine_run(const fa_engine_t *engine, fa_engine_out_t *out, int32_t k_stop);

/* sizeof the structures, for bindings to check their layout */
uint32_t fa_engine_size(void);
uint32_t fa_engine_out_size(void);
uint32_t fa_engine_bus_size(void);

/* a frame's exact bits on the wire (bus/frames.py frame_bits, interframe space included); -1 for a frame that
 * is not a classic base frame (more than 8 bytes, an ID past 11 bits) */
int32_t fa_engine_frame_bits(uint32_t id, const uint8_t *data, uint8_t len);

#endif
