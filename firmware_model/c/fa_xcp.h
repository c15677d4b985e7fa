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
 */
#ifndef FA_XCP_H
#define FA_XCP_H

#include <stdint.h>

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
    uint8_t prescaler, selected, running;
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
    uint32_t mta;
    uint8_t daq_state, n_daq, n_odt, n_entries;
    int16_t ptr_daq; /* SET_DAQ_PTR: list, ODT, entry; -1: not set */
    uint8_t ptr_odt, ptr_entry;
    fa_xcp_daq_t daq[FA_XCP_MAX_DAQ];
    fa_xcp_odt_t odt[FA_XCP_MAX_ODT];
    fa_xcp_entry_t entry[FA_XCP_MAX_ENTRIES];
} fa_xcp_t;

/* fa_xcp_layout: magic, the calibration and measurement addresses, the block's size, then each field's offset
 * (firmware_model/xcp.py MEAS_FIELDS order) */
#define FA_XCP_LAYOUT_MAGIC 0x4C504358u /* "XCPL" */
#define FA_XCP_LAYOUT_WORDS 28
extern const uint32_t fa_xcp_layout[FA_XCP_LAYOUT_WORDS];

#endif
