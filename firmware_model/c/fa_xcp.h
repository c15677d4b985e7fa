/* fa_xcp.h: the controller node's XCP-on-CAN slave (ASAM MCD-1 XCP, classic CAN: MAX_CTO = MAX_DTO = 8), the
 * twin of firmware_model/xcp.py; docs/reference/xcp.md has the command set, the address map, the page scheme and the
 * switch rule.
 *
 * Addresses (extension 0, bytes, Intel order) are logical, the same on every node:
 *   FA_XCP_CAL_ADDR  + [0, table size): segment 0, the gain table as flashed (the .bin layout), three pages:
 *                    0 the reference (read-only), 1 and 2 working pages (copies of page 0 at power-on);
 *   FA_XCP_MEAS_ADDR + [0, sizeof(fa_xcp_meas_t)): the measurement block, read-only.
 * A master reads and writes the page it selected for XCP access; the loop runs the ECU page. A page becomes the
 * ECU page only if it holds a table the firmware can run (the reference's header, format and period, a shift
 * its scaling takes, finite values, its CRC-32); the switch happens at the next tick that runs the controller.
 * One DAQ event, the control tick: after a tick the running DAQ lists send their ODTs (absolute ODT numbers as
 * PIDs), after the command and status frames; ODT entries lie in the measurement block. The slave keeps no
 * clock and sends nothing while disconnected (it answers CONNECT only).
 * Resource protection (fa_node_xcp_protect): with a secret, CAL/PAG and DAQ are locked at every CONNECT until
 * GET_SEED (12 bytes, two frames) and UNLOCK (8 bytes, two frames) with the key fa_xcp_compute_key gives
 * (fa_xcp_key.c); a wrong key ends the session with ERR_ACCESS_LOCKED.
 */
#ifndef FA_XCP_H
#define FA_XCP_H

#include <stdint.h>

/* FA_XCP 0 builds the node without its slave (a production image, `make firmware-arm-noxcp`): XCP frames are
 * foreign frames to it, fa_node_xcp_* are stubs, and fa_xcp_key.c is empty. */
#ifndef FA_XCP
#define FA_XCP 1
#endif

#define FA_XCP_RX_ID 0x7F0u /* master -> slave */
#define FA_XCP_TX_ID 0x7F1u /* slave -> master */
#define FA_XCP_CAL_ADDR 0x00010000u
#define FA_XCP_MEAS_ADDR 0x00020000u
#define FA_XCP_PAGES 3
#define FA_XCP_PAGE_MAX 104u /* the largest table: 20 header bytes, 2 x 10 values of 4 bytes, the CRC */
#define FA_XCP_MAX_DAQ 4
#define FA_XCP_MAX_ODT 8
#define FA_XCP_MAX_ENTRIES 32
#define FA_XCP_ODT_BYTES 7
#define FA_XCP_TIMESTAMP_BYTES 4 /* unit 1 us (GET_DAQ_RESOLUTION_INFO, the A2L's TIMESTAMP_SUPPORTED) */
#define FA_XCP_CAL_PAG 0x01u /* the standard's resource bits */
#define FA_XCP_DAQ 0x04u
#define FA_XCP_SECRET_BYTES 16
#define FA_XCP_NONCE_BYTES 8
#define FA_XCP_SEED_BYTES 12
#define FA_XCP_KEY_BYTES 8

/* the measurement block (firmware_model/xcp.py MEAS_FIELDS): little-endian, no padding */
typedef struct {
    uint32_t fw_tick;
    uint8_t mode, ecu_page, xcp_page, format;
    int32_t code[2];
    int32_t counts[4];
    uint32_t state[10]; /* the last tick's state: q31 fractions, or float32 bits */
    uint32_t rx_errors, safe_entries;
    uint32_t switch_tick; /* fw_tick of the first tick that ran the ECU page; 0: the page it started with */
} fa_xcp_meas_t;

typedef struct {
    uint32_t address;
    uint8_t size; /* 0: not written */
} fa_xcp_entry_t;

typedef struct {
    uint8_t first_odt, n_odt; /* into the ODT pool */
    uint8_t prescaler, selected, running, timestamp; /* timestamp: the first DTO carries the slave's time */
} fa_xcp_daq_t;

typedef struct {
    uint8_t first_entry, n_entries; /* into the entry pool */
} fa_xcp_odt_t;

typedef struct {
    uint32_t rx_id, tx_id;
    uint8_t pages[FA_XCP_PAGES][FA_XCP_PAGE_MAX];
    uint32_t page_size; /* 0: no calibration segment */
    uint8_t connected, ecu_page, xcp_page;
    int8_t pending; /* a page to run from the next tick, -1: none */
    uint32_t switch_tick;
    uint32_t period_us; /* the DTO timestamp is fw_tick x period_us, in us: the slave's clock at the tick */
    uint32_t mta;
    uint8_t daq_state, n_daq, n_odt, n_entries;
    int16_t ptr_daq; /* SET_DAQ_PTR: list, ODT, entry; -1: not set */
    uint8_t ptr_odt, ptr_entry;
    fa_xcp_daq_t daq[FA_XCP_MAX_DAQ];
    fa_xcp_odt_t odt[FA_XCP_MAX_ODT];
    fa_xcp_entry_t entry[FA_XCP_MAX_ENTRIES];
    /* resource protection: protect 1 once a secret is set; locked, the session's locked resources */
    uint8_t protect, locked;
    uint8_t seed_resource, seed_sent, key_got; /* the last GET_SEED's resource (0: none), its bytes sent, UNLOCK's */
    uint32_t seeds_given; /* since the secret was set: a seed never repeats */
    uint8_t secret[FA_XCP_SECRET_BYTES], nonce[FA_XCP_NONCE_BYTES];
    uint8_t seed[FA_XCP_SEED_BYTES], key[FA_XCP_KEY_BYTES];
} fa_xcp_t;

/* fa_xcp_key.c: SipHash-2-4, the n-th seed of a slave, and the key of a seed (weak: a board may replace it) */
void fa_siphash24(const uint8_t key[16], const uint8_t *msg, uint32_t len, uint8_t out[8]);
void fa_xcp_compute_seed(const uint8_t secret[16], const uint8_t nonce[8], uint32_t n, uint8_t seed[12]);
void fa_xcp_compute_key(const uint8_t secret[16], uint8_t resource, const uint8_t seed[12], uint8_t key[8]);

/* fa_xcp_layout: magic, the calibration and measurement addresses, the block's size, then each field's offset
 * (firmware_model/xcp.py MEAS_FIELDS order) */
#define FA_XCP_LAYOUT_MAGIC 0x4C504358u /* "XCPL" */
#define FA_XCP_LAYOUT_WORDS 28
extern const uint32_t fa_xcp_layout[FA_XCP_LAYOUT_WORDS];

#endif
