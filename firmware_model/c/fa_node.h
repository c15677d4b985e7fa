/* fa_node.h: the controller node's bus side, in C99 (the twin of
 * firmware_model/node.py): take the plant's frames of bus/flexarm.dbc, check
 * each frame's CRC-8 and alive counter, tick fa_fw_tick when a tick's words
 * are complete (on FA_SYNC), and answer with FA_CMD and, every
 * FA_NODE_STATUS_EVERY ticks, FA_STATUS.
 *
 * The frames are packed and unpacked by flexarm.c/flexarm.h, generated from
 * the DBC by `cantools generate_c_source --no-floating-point-numbers`
 * (`make firmware` does it). The node knows no clock: the board's main loop
 * adds its latency and sends FA_HB_CTRL every 100 ms (fa_node_heartbeat).
 *
 * Faults (docs/reference/faults.md): a frame with a bad CRC, length or a repeated
 * alive counter is rejected. At each FA_SYNC every sensor frame the tick
 * needs is either fresh (received since the last FA_SYNC, with the SYNC's
 * alive counter) or held: its last good words are used again, for at most
 * cfg->hold_ticks ticks (lost FA_SYNCs count as ticks too). Past that the
 * node enters the safe state: it sends FA_CMD with zero codes every tick, its
 * tick does not run (the integrators stay frozen) and FA_STATUS says
 * mode SAFE. It re-arms after cfg->rearm_ticks consecutive ticks whose words
 * were all fresh: fa_fw_rearm (velocity estimator primed again, integrators
 * kept) and the tick runs again from that tick on.
 *
 * Plausibility: an encoder frame whose count moved more than
 * cfg->max_count_step[j] per tick since that frame's last good words, or a
 * rate frame with a word at its rail (-32768 or 32767: the real rate is not
 * known), is refused as implausible (counted, FA_STATUS flag `implausible`)
 * and its words are held. In the safe state encoder frames are taken as they
 * come, so that the counts are in step again before the node re-arms.
 *
 * The joint check: on a tick whose words are all fresh, each joint's
 * deflection (motor count - link count) is compared with a model of the
 * currents the node commanded (cfg->joint_*, firmware_model/firmware.py
 * JointCheck). Further than cfg->joint_limit[j] counts from it, and the node
 * enters the safe state (joint_faults, FA_STATUS flag `joint`); it re-arms as
 * above, counting only ticks whose deflections are within the limit. Ticks
 * whose FA_SYNC was lost are stepped through with the command the drivers
 * held (up to FA_JOINT_CATCH_UP; after a longer gap the model starts again
 * from the next fresh words).
 *
 * Current sense: on a board whose drivers read their output back (FA_SYNC
 * drive = 1, FA_DRIVE with the SYNC's alive counter), the read-back codes must
 * match, within cfg->drive_tolerance, one of the commands the drivers could be
 * outputting: any sent since the one joint_delay_ticks before the last, and
 * up to FA_DRIVE_WINDOW - 1 older. After cfg->drive_ticks ticks in a row that match none, the node
 * enters the safe state with mode FAULT (drive_faults); it re-arms as above,
 * on ticks whose read-back matches.
 *
 * CRC: CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, final XOR 0xFF) over the 11-bit
 * ID as two bytes (low first) and data bytes 1..len-1; stored in byte 0.
 */
#ifndef FA_NODE_H
#define FA_NODE_H

#include <stdint.h>

#include "fa_xcp.h"
#include "flexarm_fw.h"

/* FA_CMD, FA_STATUS and the DTOs of the XCP DAQ lists */
#define FA_NODE_MAX_OUT (2 + FA_XCP_MAX_ODT)
#define FA_NODE_STATUS_EVERY 10
#define FA_JOINT_HISTORY 128 /* commands the joint check remembers: latencies up to 126 ticks */
/* FA_SYNC's cmd_age: the plant does not say which command its drivers output (use the configured latency); they
 * output zero (no command yet, or the plant's command timeout) */
#define FA_CMD_AGE_UNKNOWN 254u
#define FA_CMD_AGE_ZERO 255u
#define FA_JOINT_CATCH_UP 16 /* lost FA_SYNCs the joint model steps through; after more it starts again */
/* ticks a (re)started joint model tracks the words before the check holds it against them: started again in a
 * transient (after commands too late for the history) it needs that long for its pull to hold it */
#define FA_JOINT_SETTLE 64
#define FA_DRIVE_WINDOW 8 /* a driver's read-back may match commands up to this many older than the latency's */

typedef struct {
    uint32_t id;
    uint8_t len;
    uint8_t data[8];
} fa_frame_t;

enum { FA_MODE_INIT = 0, FA_MODE_RUN = 1, FA_MODE_SAFE = 2, FA_MODE_FAULT = 3 };
/* FA_HB_PLANT state "waiting" (for its controller): sent at the start of a plant's run. Received after the node
 * has ticked, it starts a new session: the node resets as at power-on (fa_node_reset), so that a board kept
 * powered between runs starts each one as the first (docs/how-to/real-board.md) */
#define FA_HB_WAITING 1u

/* the plant's tick frames, in this order: ENC_LINK, ENC_MOTOR, RATE_LINK, RATE_MOTOR, DRIVE, SYNC */
#define FA_NODE_N_RX 6
#define FA_NODE_N_WORDS (FA_NODE_N_RX - 1) /* the frames with words: all but FA_SYNC */

typedef struct {
    fa_fw_t fw;
    int32_t last_alive[FA_NODE_N_RX]; /* -1: none yet */
    int32_t word_alive[FA_NODE_N_WORDS]; /* alive counter of the stored words of each sensor frame, -1: none */
    uint8_t fresh[FA_NODE_N_WORDS];      /* received since the last FA_SYNC */
    uint32_t age[4];                  /* ticks since the stored words were fresh */
    int32_t sense[2];                 /* the drivers' read-back codes (FA_DRIVE) */
    uint32_t drive_bad_run;           /* consecutive ticks whose read-back followed no recent command */
    uint32_t good_run;                /* consecutive ticks with all words fresh, in the safe state */
    int32_t rates[4];
    int32_t counts[4];                /* extended to 32 bits, on receipt */
    uint8_t cmd_alive, status_alive, hb_alive, mode, flags;
    uint32_t fw_tick, rx_errors, lost_frames, missed_ticks, overruns;
    uint32_t held_ticks, safe_ticks, safe_entries, implausible;
    uint32_t seen_output_sat, seen_integrator_clamp;
    uint32_t joint_faults, drive_faults;
    int64_t model[2];                 /* the modelled deflections, Q8 counts */
    int32_t model_seeded;
    uint32_t model_age;               /* ticks since the model (re)started, up to FA_JOINT_SETTLE */
    int32_t history_pos;
    int16_t history[FA_JOINT_HISTORY][2]; /* the commands sent, a ring: history[history_pos] the newest */
    /* XCP (fa_xcp.h): the slave, its measurement block, the shift of the table the loop runs */
    fa_xcp_t xcp;
    fa_xcp_meas_t meas;
    int32_t gain_shift;
} fa_node_t;

/* fa_fw_init with cfg, then the node's power-on state (an XCP slave with default IDs and no calibration
 * segment). Returns 0 or -1. */
int fa_node_init(fa_node_t *node, const fa_fw_config_t *cfg);
/* a new session: the control state as at power-on; the XCP pages and the page the loop runs are kept */
void fa_node_reset(fa_node_t *node);
/* the XCP slave's IDs and its calibration segment: the .bin of the table cfg was made from (len 0: none).
 * Returns 0, or -1 for a table the node cannot run (no segment then). */
int fa_node_xcp_setup(fa_node_t *node, uint32_t rx_id, uint32_t tx_id, const uint8_t *table, uint32_t len);
/* state[0]: the page the loop runs, state[1]: the tick that first ran it (0: the page it started with) */
void fa_node_xcp_state(const fa_node_t *node, uint32_t state[2]);
/* lock CAL/PAG and DAQ at every CONNECT behind seed and key (fa_xcp.h) with a 16-byte secret and the 8 bytes of
 * nonce the seeds start from (a board draws them at power-on, e.g. from its RNG); secret 0: open again */
void fa_node_xcp_protect(fa_node_t *node, const uint8_t *secret, const uint8_t *nonce);

/* fa_xcp.c, for fa_node.c */
void fa_xcp_init(fa_node_t *node);
void fa_xcp_power_on(fa_node_t *node);
void fa_xcp_measure(fa_node_t *node);
int fa_xcp_command(fa_node_t *node, const uint8_t *data, uint8_t len, fa_frame_t *out);
int fa_xcp_take_pending(fa_node_t *node);
int fa_xcp_daq(fa_node_t *node, fa_frame_t *out, int room);
uint32_t fa_crc32(const uint8_t *data, uint32_t n);

/* One received frame. Returns how many frames it wrote to out (0..FA_NODE_MAX_OUT). */
int fa_node_rx(fa_node_t *node, uint32_t id, const uint8_t *data, uint8_t len, fa_frame_t out[FA_NODE_MAX_OUT]);

/* FA_STATUS now (clears the sticky flags), and FA_HB_CTRL with a state (0 boot, 1 ready, 2 running, 3 stopping). */
void fa_node_status(fa_node_t *node, fa_frame_t *out);
void fa_node_heartbeat(fa_node_t *node, uint8_t state, fa_frame_t *out);

/* counters[0..10]: fw_tick, rx_errors, lost_frames, missed_ticks, overruns, held_ticks, safe_ticks, safe_entries,
 * implausible, joint_faults, drive_faults */
#define FA_NODE_N_COUNTERS 11
void fa_node_counters(const fa_node_t *node, uint32_t counters[FA_NODE_N_COUNTERS]);
/* the board's main loop counts an overrun (a command sent after the next tick frame arrived) */
void fa_node_overrun(fa_node_t *node);

uint8_t fa_frame_crc(uint32_t id, const uint8_t *data, uint8_t len);
uint32_t fa_node_size(void);
/* FA_MODE_INIT, _RUN, _SAFE or _FAULT */
uint8_t fa_node_mode(const fa_node_t *node);

#endif
