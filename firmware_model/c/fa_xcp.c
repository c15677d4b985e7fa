/* fa_xcp.c: the controller node's XCP slave (see fa_xcp.h, firmware_model/xcp.py, docs/reference/xcp.md). */
#include "fa_node.h"

#include <stddef.h>

/* CRC-32 (zlib: reflected 0xEDB88320, init and final XOR 0xFFFFFFFF) */
uint32_t fa_crc32(const uint8_t *data, uint32_t n) {
    uint32_t crc = 0xFFFFFFFFu;
    for (uint32_t i = 0; i < n; i++) {
        crc ^= data[i];
        for (int b = 0; b < 8; b++) crc = (crc & 1u) ? (crc >> 1) ^ 0xEDB88320u : crc >> 1;
    }
    return crc ^ 0xFFFFFFFFu;
}

#if FA_XCP
#define OFF(field) ((uint32_t)offsetof(fa_xcp_meas_t, field))
/* The address map and the measurement block as this build lays them out: `hil xcp a2l` reads this table from
 * the image's symbol table and data (the A2L's addresses are the ones the flashed image serves), and the host
 * tests hold it against firmware_model/xcp.py. The order is MEAS_FIELDS'. */
const uint32_t fa_xcp_layout[FA_XCP_LAYOUT_WORDS] = {
    FA_XCP_LAYOUT_MAGIC, FA_XCP_CAL_ADDR, FA_XCP_MEAS_ADDR, (uint32_t)sizeof(fa_xcp_meas_t),
    OFF(fw_tick), OFF(mode), OFF(ecu_page), OFF(xcp_page), OFF(format), OFF(code), OFF(code) + 4u,
    OFF(counts), OFF(counts) + 4u, OFF(counts) + 8u, OFF(counts) + 12u,
    OFF(state), OFF(state) + 4u, OFF(state) + 8u, OFF(state) + 12u, OFF(state) + 16u, OFF(state) + 20u,
    OFF(state) + 24u, OFF(state) + 28u, OFF(state) + 32u, OFF(state) + 36u,
    OFF(rx_errors), OFF(safe_entries), OFF(switch_tick),
};

/* commands */
#define CMD_CONNECT 0xFFu
#define CMD_DISCONNECT 0xFEu
#define CMD_GET_STATUS 0xFDu
#define CMD_SYNCH 0xFCu
#define CMD_GET_COMM_MODE_INFO 0xFBu
#define CMD_SET_MTA 0xF6u
#define CMD_UPLOAD 0xF5u
#define CMD_SHORT_UPLOAD 0xF4u
#define CMD_BUILD_CHECKSUM 0xF3u
#define CMD_DOWNLOAD 0xF0u
#define CMD_SET_CAL_PAGE 0xEBu
#define CMD_GET_CAL_PAGE 0xEAu
#define CMD_COPY_CAL_PAGE 0xE4u
#define CMD_SET_DAQ_PTR 0xE2u
#define CMD_WRITE_DAQ 0xE1u
#define CMD_SET_DAQ_LIST_MODE 0xE0u
#define CMD_START_STOP_DAQ_LIST 0xDEu
#define CMD_START_STOP_SYNCH 0xDDu
#define CMD_GET_DAQ_PROCESSOR_INFO 0xDAu
#define CMD_GET_DAQ_RESOLUTION_INFO 0xD9u
#define CMD_FREE_DAQ 0xD6u
#define CMD_ALLOC_DAQ 0xD5u
#define CMD_ALLOC_ODT 0xD4u
#define CMD_ALLOC_ODT_ENTRY 0xD3u
#define CMD_GET_SEED 0xF8u
#define CMD_UNLOCK 0xF7u
/* error codes */
#define ERR_CMD_SYNCH 0x00u
#define ERR_DAQ_ACTIVE 0x11u
#define ERR_CMD_UNKNOWN 0x20u
#define ERR_CMD_SYNTAX 0x21u
#define ERR_OUT_OF_RANGE 0x22u
#define ERR_WRITE_PROTECTED 0x23u
#define ERR_ACCESS_LOCKED 0x25u
#define ERR_PAGE_NOT_VALID 0x26u
#define ERR_MODE_NOT_VALID 0x27u
#define ERR_SEGMENT_NOT_VALID 0x28u
#define ERR_SEQUENCE 0x29u
#define ERR_DAQ_CONFIG 0x2Au
#define ERR_MEMORY_OVERFLOW 0x30u
#define ERR_VERIFY 0x32u
#define OK 0x100 /* not an error: a positive response */
#define WRONG_KEY 0x200 /* ERR_ACCESS_LOCKED, and the session ends */

/* the DAQ configuration sequence */
#define DAQ_FREED 0u
#define DAQ_LISTS 1u
#define DAQ_ODTS 2u
#define DAQ_ENTRIES 3u

/* the gain table's .bin layout (firmware_model/gains.py, docs/reference/gain-table.md) */
#define TABLE_HEADER 20u
#define TABLE_VERSION 1u

static uint16_t get16(const uint8_t *p) { return (uint16_t)(p[0] | (uint16_t)p[1] << 8); }
static uint32_t get32(const uint8_t *p) {
    return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}
static void put16(uint8_t *p, uint32_t v) {
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
}
static void put32(uint8_t *p, uint32_t v) {
    for (int i = 0; i < 4; i++) p[i] = (uint8_t)(v >> (8 * i));
}

/* the bytes of one value in a table of this format byte (q15: 2; q31, float32: 4) */
static int table_values(uint8_t table_format) { return table_format == 2u ? 2 : 4; } /* bytes a value */

static int32_t value_at(const uint8_t *page, uint8_t table_format, int k) {
    const uint8_t *p = page + TABLE_HEADER + (uint32_t)(k * table_values(table_format));
    return table_format == 2u ? (int32_t)(int16_t)get16(p) : (int32_t)get32(p);
}

static float float_of(uint32_t bits) {
    union {
        uint32_t u;
        float f;
    } b;
    b.u = bits;
    return b.f;
}

/* 1 if the node can run the table a page holds (see fa_xcp.h), filling the gains and the output shift */
static int page_ok(const fa_node_t *n, const uint8_t *page, q31_t k_fixed[FA_N_OUT][FA_N_STATE],
                   double k_float[FA_N_OUT][FA_N_STATE], int32_t *out_shift, int32_t *shift) {
    const fa_xcp_t *x = &n->xcp;
    const uint8_t *ref = x->pages[0];
    const uint32_t size = x->page_size;
    const uint8_t fmt = page[6];
    if (page[0] != 'F' || page[1] != 'X' || page[2] != 'G' || page[3] != 'T') return 0;
    if (get16(page + 4) != TABLE_VERSION || fmt != ref[6]) return 0;
    if (get16(page + 8) != FA_N_OUT || get16(page + 10) != FA_N_STATE) return 0;
    if (get32(page + 16) != get32(ref + 16)) return 0; /* the period */
    const int32_t sh = (int16_t)get16(page + 12);
    const int32_t top = fmt == 1u ? 31 : fmt == 2u ? 15 : 0;
    if (sh < 0 || sh > top) return 0;
    if (fa_crc32(page, size - 4u) != get32(page + size - 4u)) return 0;
    const int32_t fraction = fmt == 1u ? 31 : 15;
    for (int i = 0; i < FA_N_OUT; i++)
        for (int j = 0; j < FA_N_STATE; j++) {
            const int32_t v = value_at(page, fmt, i * FA_N_STATE + j);
            k_fixed[i][j] = v;
            if (fmt == 0u) {
                const float f = float_of((uint32_t)v);
                if (!(f - f == 0.0f)) return 0; /* nan or inf */
                k_float[i][j] = (double)f;
            } else {
                k_float[i][j] = (double)v * fa_power_of_two(sh - fraction);
            }
        }
    *shift = sh;
    *out_shift = n->fw.cfg.out_shift;
    if (n->fw.cfg.format == FA_FORMAT_Q31 || n->fw.cfg.format == FA_FORMAT_Q15) {
        const int32_t s = n->fw.cfg.out_shift + (sh - n->gain_shift);
        if (s < -128 || s > 127 || (n->fw.cfg.format == FA_FORMAT_Q15 && s > 15)) return 0;
        *out_shift = s;
    }
    return 1;
}

void fa_xcp_init(fa_node_t *n) {
    fa_xcp_t *x = &n->xcp;
    x->rx_id = FA_XCP_RX_ID;
    x->tx_id = FA_XCP_TX_ID;
    x->page_size = 0;
    x->ecu_page = 0;
    x->pending = -1;
    x->switch_tick = 0;
    x->period_us = (uint32_t)(n->fw.cfg.period_s * 1e6 + 0.5);
    x->protect = 0;
    x->seeds_given = 0;
    fa_xcp_power_on(n);
}

void fa_node_xcp_protect(fa_node_t *n, const uint8_t *secret, const uint8_t *nonce) {
    fa_xcp_t *x = &n->xcp;
    x->protect = secret != 0;
    x->seeds_given = 0;
    for (int i = 0; i < FA_XCP_SECRET_BYTES; i++) x->secret[i] = secret ? secret[i] : 0u;
    for (int i = 0; i < FA_XCP_NONCE_BYTES; i++) x->nonce[i] = secret && nonce ? nonce[i] : 0u;
    fa_xcp_power_on(n);
}

/* the resources a command needs unlocked (the standard's lists, of the commands this slave has) */
static uint8_t protected_by(uint8_t pid) {
    switch (pid) {
    case CMD_DOWNLOAD:
    case CMD_SET_CAL_PAGE:
    case CMD_GET_CAL_PAGE:
    case CMD_COPY_CAL_PAGE: return FA_XCP_CAL_PAG;
    case CMD_SET_DAQ_PTR:
    case CMD_WRITE_DAQ:
    case CMD_SET_DAQ_LIST_MODE:
    case CMD_START_STOP_DAQ_LIST:
    case CMD_START_STOP_SYNCH:
    case CMD_GET_DAQ_PROCESSOR_INFO:
    case CMD_GET_DAQ_RESOLUTION_INFO:
    case CMD_FREE_DAQ:
    case CMD_ALLOC_DAQ:
    case CMD_ALLOC_ODT:
    case CMD_ALLOC_ODT_ENTRY: return FA_XCP_DAQ;
    default: return 0u;
    }
}

static void free_daq(fa_xcp_t *x) {
    x->daq_state = DAQ_FREED;
    x->n_daq = x->n_odt = x->n_entries = 0;
    x->ptr_daq = -1;
    x->ptr_odt = x->ptr_entry = 0;
}

void fa_xcp_power_on(fa_node_t *n) {
    fa_xcp_t *x = &n->xcp;
    x->connected = 0;
    x->xcp_page = 0;
    x->mta = 0;
    x->locked = 0;
    x->seed_resource = x->seed_sent = x->key_got = 0;
    free_daq(x);
}

int fa_node_xcp_setup(fa_node_t *n, uint32_t rx_id, uint32_t tx_id, const uint8_t *table, uint32_t len) {
    fa_xcp_t *x = &n->xcp;
    fa_xcp_init(n);
    x->rx_id = rx_id;
    x->tx_id = tx_id;
    if (len == 0u) return 0;
    const uint32_t want = TABLE_HEADER + (uint32_t)(FA_N_OUT * FA_N_STATE * (len >= 7u ? table_values(table[6]) : 4)) + 4u;
    if (len != want || len > FA_XCP_PAGE_MAX) return -1;
    for (int p = 0; p < FA_XCP_PAGES; p++)
        for (uint32_t i = 0; i < len; i++) x->pages[p][i] = table[i];
    x->page_size = len;
    n->gain_shift = (int16_t)get16(table + 12);
    q31_t kq[FA_N_OUT][FA_N_STATE];
    double kf[FA_N_OUT][FA_N_STATE];
    int32_t out_shift, shift;
    if (!page_ok(n, x->pages[0], kq, kf, &out_shift, &shift)) {
        x->page_size = 0;
        return -1;
    }
    return 0;
}

/* ------------------------------------------------------------------------------------------------- */
/* the bytes at [address, address + len) of a region, or 0 (*err set) */
/* noclone: one function in the image, as the stack analysis (firmware_model/pil.py) names it */
__attribute__((noclone)) static const uint8_t *region(fa_node_t *n, uint32_t address, uint32_t len, int write,
                                                      uint32_t *err) {
    fa_xcp_t *x = &n->xcp;
    if (x->page_size && address >= FA_XCP_CAL_ADDR && len <= x->page_size &&
        address - FA_XCP_CAL_ADDR <= x->page_size - len) {
        if (write && (x->xcp_page == 0 || x->xcp_page == x->ecu_page || (int32_t)x->xcp_page == x->pending)) {
            *err = ERR_WRITE_PROTECTED;
            return 0;
        }
        return x->pages[x->xcp_page] + (address - FA_XCP_CAL_ADDR);
    }
    if (address >= FA_XCP_MEAS_ADDR && len <= sizeof(fa_xcp_meas_t) &&
        address - FA_XCP_MEAS_ADDR <= sizeof(fa_xcp_meas_t) - len) {
        if (write) {
            *err = ERR_WRITE_PROTECTED;
            return 0;
        }
        fa_xcp_measure(n);
        return (const uint8_t *)&n->meas + (address - FA_XCP_MEAS_ADDR);
    }
    *err = ERR_OUT_OF_RANGE;
    return 0;
}

void fa_xcp_measure(fa_node_t *n) {
    fa_xcp_meas_t *m = &n->meas;
    m->fw_tick = n->fw_tick;
    m->mode = n->mode;
    m->ecu_page = n->xcp.ecu_page;
    m->xcp_page = n->xcp.xcp_page;
    m->format = (uint8_t)n->fw.cfg.format;
    m->code[0] = n->history[n->history_pos][0];
    m->code[1] = n->history[n->history_pos][1];
    for (int j = 0; j < 4; j++) m->counts[j] = n->counts[j];
    fa_fw_state_words(&n->fw, m->state);
    m->rx_errors = n->rx_errors;
    m->safe_entries = n->safe_entries;
    m->switch_tick = n->xcp.switch_tick;
}

static int is_protected(const fa_xcp_t *x, uint32_t page) {
    return page == 0u || page == x->ecu_page || (int32_t)page == x->pending;
}

/* a command's reply into r (r[0] the PID), its length; or an error code */
static int command(fa_node_t *n, const uint8_t *d, uint8_t len, uint8_t *r, int *rlen) {
    fa_xcp_t *x = &n->xcp;
    uint32_t err = 0;
    *rlen = 1;
    switch (d[0]) {
    case CMD_CONNECT:
        if (len < 2u) return ERR_CMD_SYNTAX;
        if (d[1] > 1u) return ERR_OUT_OF_RANGE;
        x->connected = 1;
        x->locked = x->protect ? (uint8_t)(FA_XCP_CAL_PAG | FA_XCP_DAQ) : 0u;
        x->seed_resource = x->seed_sent = x->key_got = 0;
        r[1] = 0x05u; /* CAL/PAG, DAQ */
        r[2] = 0x80u; /* Intel, byte granularity, GET_COMM_MODE_INFO */
        r[3] = 8u;
        put16(r + 4, 8u);
        r[6] = 1u;
        r[7] = 1u;
        *rlen = 8;
        return OK;
    case CMD_DISCONNECT: fa_xcp_power_on(n); return OK;
    case CMD_GET_STATUS: {
        int running = 0;
        for (int q = 0; q < x->n_daq; q++) running |= x->daq[q].running;
        r[1] = running ? 0x40u : 0u;
        r[2] = x->locked; /* the resource protection status */
        r[3] = 0u;
        put16(r + 4, 0u);
        *rlen = 6;
        return OK;
    }
    case CMD_SYNCH: return ERR_CMD_SYNCH;
    case CMD_GET_SEED: {
        if (len < 3u) return ERR_CMD_SYNTAX;
        if (d[1] == 0u) {
            if (d[2] != FA_XCP_CAL_PAG && d[2] != FA_XCP_DAQ) return ERR_OUT_OF_RANGE;
            x->key_got = 0;
            if (!(x->locked & d[2])) { /* unprotected: a seed of length 0 */
                x->seed_resource = x->seed_sent = 0;
                r[1] = 0u;
                *rlen = 2;
                return OK;
            }
            fa_xcp_compute_seed(x->secret, x->nonce, x->seeds_given++, x->seed);
            x->seed_resource = d[2];
            x->seed_sent = 0;
        } else if (d[1] == 1u) {
            if (!x->seed_resource || x->seed_sent == 0u || x->seed_sent == FA_XCP_SEED_BYTES) return ERR_SEQUENCE;
        } else {
            return ERR_OUT_OF_RANGE;
        }
        const uint8_t left = (uint8_t)(FA_XCP_SEED_BYTES - x->seed_sent), k = left < 6u ? left : 6u;
        r[1] = left;
        for (int i = 0; i < k; i++) r[2 + i] = x->seed[x->seed_sent + i];
        x->seed_sent = (uint8_t)(x->seed_sent + k);
        *rlen = 2 + k;
        return OK;
    }
    case CMD_UNLOCK: {
        if (len < 2u) return ERR_CMD_SYNTAX;
        if (!x->seed_resource || x->seed_sent != FA_XCP_SEED_BYTES) return ERR_SEQUENCE;
        const uint8_t left = d[1];
        if (x->key_got && left != FA_XCP_KEY_BYTES - x->key_got) return ERR_SEQUENCE;
        if (!x->key_got && left != FA_XCP_KEY_BYTES) return WRONG_KEY;
        const uint8_t k = left < 6u ? left : 6u;
        if (len < 2u + k) return ERR_CMD_SYNTAX;
        for (int i = 0; i < k; i++) x->key[x->key_got + i] = d[2 + i];
        x->key_got = (uint8_t)(x->key_got + k);
        if (x->key_got == FA_XCP_KEY_BYTES) {
            uint8_t want[FA_XCP_KEY_BYTES], diff = 0;
            fa_xcp_compute_key(x->secret, x->seed_resource, x->seed, want);
            for (int i = 0; i < FA_XCP_KEY_BYTES; i++) diff |= (uint8_t)(want[i] ^ x->key[i]); /* constant time */
            const uint8_t resource = x->seed_resource;
            x->seed_resource = x->seed_sent = x->key_got = 0;
            if (diff) return WRONG_KEY;
            x->locked = (uint8_t)(x->locked & ~resource);
        }
        r[1] = x->locked;
        *rlen = 2;
        return OK;
    }
    case CMD_GET_COMM_MODE_INFO:
        for (int i = 1; i < 7; i++) r[i] = 0u;
        r[7] = 0x10u;
        *rlen = 8;
        return OK;
    case CMD_SET_MTA:
        if (len < 8u) return ERR_CMD_SYNTAX;
        if (d[3] != 0u) return ERR_OUT_OF_RANGE;
        x->mta = get32(d + 4);
        return OK;
    case CMD_UPLOAD:
    case CMD_SHORT_UPLOAD: {
        const uint8_t need = d[0] == CMD_UPLOAD ? 2u : 8u;
        if (len < need) return ERR_CMD_SYNTAX;
        const uint8_t k = d[1];
        if (d[0] == CMD_SHORT_UPLOAD) {
            if (d[3] != 0u) return ERR_OUT_OF_RANGE;
            if (k < 1u || k > 7u) return ERR_OUT_OF_RANGE;
            x->mta = get32(d + 4);
        }
        if (k < 1u || k > 7u) return ERR_OUT_OF_RANGE;
        const uint8_t *p = region(n, x->mta, k, 0, &err);
        if (!p) return (int)err;
        for (int i = 0; i < k; i++) r[1 + i] = p[i];
        x->mta += k;
        *rlen = 1 + k;
        return OK;
    }
    case CMD_BUILD_CHECKSUM: {
        if (len < 8u) return ERR_CMD_SYNTAX;
        const uint32_t size = get32(d + 4);
        if (size == 0u || size > 0xFFFFFFFFu - x->mta) return ERR_OUT_OF_RANGE;
        const uint8_t *p = region(n, x->mta, size, 0, &err);
        if (!p) return (int)err;
        r[1] = 0x09u; /* XCP_CRC_32 */
        r[2] = r[3] = 0u;
        put32(r + 4, fa_crc32(p, size));
        x->mta += size;
        *rlen = 8;
        return OK;
    }
    case CMD_DOWNLOAD: {
        if (len < 2u) return ERR_CMD_SYNTAX;
        const uint8_t k = d[1];
        if (k < 1u || k > 6u) return ERR_OUT_OF_RANGE;
        if (len < 2u + k) return ERR_CMD_SYNTAX;
        uint8_t *p = (uint8_t *)region(n, x->mta, k, 1, &err);
        if (!p) return (int)err;
        for (int i = 0; i < k; i++) p[i] = d[2 + i];
        x->mta += k;
        return OK;
    }
    case CMD_SET_CAL_PAGE: {
        if (len < 4u) return ERR_CMD_SYNTAX;
        const uint8_t mode = d[1], seg = d[2], page = d[3];
        if ((mode & ~0x83u) || !(mode & 0x03u)) return ERR_MODE_NOT_VALID;
        if (!(mode & 0x80u) && seg != 0u) return ERR_SEGMENT_NOT_VALID;
        if (!x->page_size) return ERR_SEGMENT_NOT_VALID;
        if (page >= FA_XCP_PAGES) return ERR_PAGE_NOT_VALID;
        const int32_t target = x->pending < 0 ? (int32_t)x->ecu_page : x->pending;
        if ((mode & 0x01u) && (int32_t)page != target) {
            q31_t kq[FA_N_OUT][FA_N_STATE];
            double kf[FA_N_OUT][FA_N_STATE];
            int32_t out_shift, shift;
            if (!page_ok(n, x->pages[page], kq, kf, &out_shift, &shift)) return ERR_VERIFY;
            x->pending = page == x->ecu_page ? -1 : (int8_t)page;
        }
        if (mode & 0x02u) x->xcp_page = page;
        return OK;
    }
    case CMD_GET_CAL_PAGE:
        if (len < 3u) return ERR_CMD_SYNTAX;
        if (d[1] != 0x01u && d[1] != 0x02u) return ERR_MODE_NOT_VALID;
        if (d[2] != 0u || !x->page_size) return ERR_SEGMENT_NOT_VALID;
        r[1] = r[2] = 0u;
        r[3] = d[1] == 0x01u ? x->ecu_page : x->xcp_page;
        *rlen = 4;
        return OK;
    case CMD_COPY_CAL_PAGE:
        if (len < 5u) return ERR_CMD_SYNTAX;
        if (d[1] != 0u || !x->page_size || d[3] != 0u) return ERR_SEGMENT_NOT_VALID;
        if (d[2] >= FA_XCP_PAGES || d[4] >= FA_XCP_PAGES) return ERR_PAGE_NOT_VALID;
        if (is_protected(x, d[4])) return ERR_WRITE_PROTECTED;
        for (uint32_t i = 0; i < x->page_size; i++) x->pages[d[4]][i] = x->pages[d[2]][i];
        return OK;
    case CMD_GET_DAQ_PROCESSOR_INFO:
        r[1] = 0x13u; /* dynamic, prescaler, timestamps */
        put16(r + 2, FA_XCP_MAX_DAQ);
        put16(r + 4, 1u);
        r[6] = r[7] = 0u;
        *rlen = 8;
        return OK;
    case CMD_GET_DAQ_RESOLUTION_INFO:
        r[1] = 1u;
        r[2] = FA_XCP_ODT_BYTES;
        r[3] = 1u;
        r[4] = 0u;
        r[5] = 0x30u | FA_XCP_TIMESTAMP_BYTES; /* unit 1 us, 4 bytes, not fixed */
        put16(r + 6, 1u);
        *rlen = 8;
        return OK;
    case CMD_FREE_DAQ: free_daq(x); return OK;
    case CMD_ALLOC_DAQ: {
        if (len < 4u) return ERR_CMD_SYNTAX;
        const uint16_t k = get16(d + 2);
        if (x->daq_state != DAQ_FREED) return ERR_SEQUENCE;
        if (k > FA_XCP_MAX_DAQ) return ERR_MEMORY_OVERFLOW;
        for (int q = 0; q < k; q++) {
            x->daq[q].first_odt = x->daq[q].n_odt = 0;
            x->daq[q].prescaler = 1;
            x->daq[q].selected = x->daq[q].running = x->daq[q].timestamp = 0;
        }
        x->n_daq = (uint8_t)k;
        x->daq_state = DAQ_LISTS;
        return OK;
    }
    case CMD_ALLOC_ODT: {
        if (len < 5u) return ERR_CMD_SYNTAX;
        const uint16_t q = get16(d + 2);
        const uint8_t k = d[4];
        if (x->daq_state != DAQ_LISTS && x->daq_state != DAQ_ODTS) return ERR_SEQUENCE;
        if (q >= x->n_daq) return ERR_OUT_OF_RANGE;
        if (x->daq[q].n_odt) return ERR_SEQUENCE;
        if ((uint32_t)x->n_odt + k > FA_XCP_MAX_ODT) return ERR_MEMORY_OVERFLOW;
        x->daq[q].first_odt = x->n_odt;
        x->daq[q].n_odt = k;
        for (int i = 0; i < k; i++) x->odt[x->n_odt + i].first_entry = x->odt[x->n_odt + i].n_entries = 0;
        x->n_odt = (uint8_t)(x->n_odt + k);
        x->daq_state = DAQ_ODTS;
        return OK;
    }
    case CMD_ALLOC_ODT_ENTRY: {
        if (len < 6u) return ERR_CMD_SYNTAX;
        const uint16_t q = get16(d + 2);
        const uint8_t o = d[4], k = d[5];
        if (x->daq_state != DAQ_ODTS && x->daq_state != DAQ_ENTRIES) return ERR_SEQUENCE;
        if (q >= x->n_daq || o >= x->daq[q].n_odt) return ERR_OUT_OF_RANGE;
        fa_xcp_odt_t *odt = &x->odt[x->daq[q].first_odt + o];
        if (odt->n_entries) return ERR_SEQUENCE;
        if ((uint32_t)x->n_entries + k > FA_XCP_MAX_ENTRIES) return ERR_MEMORY_OVERFLOW;
        odt->first_entry = x->n_entries;
        odt->n_entries = k;
        for (int i = 0; i < k; i++) {
            x->entry[x->n_entries + i].address = 0;
            x->entry[x->n_entries + i].size = 0;
        }
        x->n_entries = (uint8_t)(x->n_entries + k);
        x->daq_state = DAQ_ENTRIES;
        return OK;
    }
    case CMD_SET_DAQ_PTR: {
        if (len < 6u) return ERR_CMD_SYNTAX;
        const uint16_t q = get16(d + 2);
        const uint8_t o = d[4], e = d[5];
        if (q >= x->n_daq || o >= x->daq[q].n_odt || e >= x->odt[x->daq[q].first_odt + o].n_entries)
            return ERR_OUT_OF_RANGE;
        if (x->daq[q].running) return ERR_DAQ_ACTIVE;
        x->ptr_daq = (int16_t)q;
        x->ptr_odt = o;
        x->ptr_entry = e;
        return OK;
    }
    case CMD_WRITE_DAQ: {
        if (len < 8u) return ERR_CMD_SYNTAX;
        if (x->ptr_daq < 0) return ERR_SEQUENCE;
        const fa_xcp_daq_t *q = &x->daq[x->ptr_daq];
        const fa_xcp_odt_t *odt = &x->odt[q->first_odt + x->ptr_odt];
        if (x->ptr_entry >= odt->n_entries) return ERR_OUT_OF_RANGE;
        const uint8_t size = d[2];
        const uint32_t address = get32(d + 4);
        if (d[1] != 0xFFu || d[3] != 0u || size < 1u || size > FA_XCP_ODT_BYTES) return ERR_OUT_OF_RANGE;
        if (q->running) return ERR_DAQ_ACTIVE;
        uint32_t used = size;
        for (int i = 0; i < odt->n_entries; i++)
            if (i != x->ptr_entry) used += x->entry[odt->first_entry + i].size;
        if (used > FA_XCP_ODT_BYTES) return ERR_DAQ_CONFIG;
        if (address < FA_XCP_MEAS_ADDR || address - FA_XCP_MEAS_ADDR > sizeof(fa_xcp_meas_t) - size)
            return ERR_OUT_OF_RANGE;
        x->entry[odt->first_entry + x->ptr_entry].address = address;
        x->entry[odt->first_entry + x->ptr_entry].size = size;
        x->ptr_entry++;
        return OK;
    }
    case CMD_SET_DAQ_LIST_MODE: {
        if (len < 8u) return ERR_CMD_SYNTAX;
        const uint16_t q = get16(d + 2), event = get16(d + 4);
        if (q >= x->n_daq) return ERR_OUT_OF_RANGE;
        if (d[1] & ~0x10u) return ERR_MODE_NOT_VALID; /* the timestamp bit alone */
        if (event != 0u || d[6] == 0u) return ERR_OUT_OF_RANGE;
        if (x->daq[q].running) return ERR_DAQ_ACTIVE;
        x->daq[q].prescaler = d[6];
        x->daq[q].timestamp = (d[1] & 0x10u) != 0u;
        return OK;
    }
    case CMD_START_STOP_DAQ_LIST: {
        if (len < 4u) return ERR_CMD_SYNTAX;
        const uint8_t mode = d[1];
        const uint16_t q = get16(d + 2);
        if (mode > 2u) return ERR_MODE_NOT_VALID;
        if (q >= x->n_daq) return ERR_OUT_OF_RANGE;
        fa_xcp_daq_t *lst = &x->daq[q];
        if (mode) {
            int ok = lst->n_odt > 0;
            for (int o = 0; ok && o < lst->n_odt; o++) {
                const fa_xcp_odt_t *odt = &x->odt[lst->first_odt + o];
                ok = odt->n_entries > 0;
                for (int e = 0; ok && e < odt->n_entries; e++) ok = x->entry[odt->first_entry + e].size > 0;
            }
            if (ok && lst->timestamp) { /* the first DTO has the timestamp's 4 bytes fewer */
                const fa_xcp_odt_t *first = &x->odt[lst->first_odt];
                uint32_t used = 0;
                for (int e = 0; e < first->n_entries; e++) used += x->entry[first->first_entry + e].size;
                ok = used <= FA_XCP_ODT_BYTES - FA_XCP_TIMESTAMP_BYTES;
            }
            if (!ok) return ERR_DAQ_CONFIG;
        }
        if (mode == 0u) lst->running = lst->selected = 0;
        else if (mode == 1u) lst->running = 1;
        else lst->selected = 1;
        uint32_t pid = 0;
        for (int i = 0; i < q; i++) pid += x->daq[i].n_odt;
        r[1] = (uint8_t)pid;
        *rlen = 2;
        return OK;
    }
    case CMD_START_STOP_SYNCH:
        if (len < 2u) return ERR_CMD_SYNTAX;
        if (d[1] > 2u) return ERR_MODE_NOT_VALID;
        for (int q = 0; q < x->n_daq; q++) {
            fa_xcp_daq_t *lst = &x->daq[q];
            if (d[1] == 0u) lst->running = lst->selected = 0;
            else if (lst->selected) {
                lst->running = d[1] == 1u;
                lst->selected = 0;
            }
        }
        return OK;
    default: return ERR_CMD_UNKNOWN;
    }
}

int fa_xcp_command(fa_node_t *n, const uint8_t *data, uint8_t len, fa_frame_t *out) {
    if (len == 0u || len > 8u) return 0;
    if (!n->xcp.connected && data[0] != CMD_CONNECT) return 0;
    int rlen = 1;
    out->data[0] = 0xFFu;
    const int rc = n->xcp.locked & protected_by(data[0]) ? (int)ERR_ACCESS_LOCKED : command(n, data, len, out->data, &rlen);
    if (rc != OK) {
        out->data[0] = 0xFEu;
        out->data[1] = rc == WRONG_KEY ? ERR_ACCESS_LOCKED : (uint8_t)rc;
        rlen = 2;
        if (rc == WRONG_KEY) fa_xcp_power_on(n); /* the standard: a wrong key ends the session */
    }
    out->id = n->xcp.tx_id;
    out->len = (uint8_t)rlen;
    return 1;
}

void fa_node_xcp_state(const fa_node_t *n, uint32_t state[2]) {
    state[0] = n->xcp.ecu_page;
    state[1] = n->xcp.switch_tick;
}

int fa_xcp_take_pending(fa_node_t *n) {
    fa_xcp_t *x = &n->xcp;
    if (x->pending < 0) return 0;
    const uint8_t page = (uint8_t)x->pending;
    x->pending = -1;
    q31_t kq[FA_N_OUT][FA_N_STATE];
    double kf[FA_N_OUT][FA_N_STATE];
    int32_t out_shift, shift;
    x->ecu_page = page;
    if (!page_ok(n, x->pages[page], kq, kf, &out_shift, &shift)) return 0; /* checked at SET_CAL_PAGE */
    fa_fw_set_gains(&n->fw, (const q31_t(*)[FA_N_STATE])kq, (const double(*)[FA_N_STATE])kf, out_shift,
                    n->gain_shift - shift);
    n->gain_shift = shift;
    x->switch_tick = n->fw_tick + 1u;
    return 1;
}

int fa_xcp_daq(fa_node_t *n, fa_frame_t *out, int room) {
    fa_xcp_t *x = &n->xcp;
    int k = 0, measured = 0;
    uint32_t pid = 0;
    for (int q = 0; q < x->n_daq; q++) {
        const fa_xcp_daq_t *lst = &x->daq[q];
        if (lst->running && n->fw_tick % lst->prescaler == 0u) {
            if (!measured) {
                fa_xcp_measure(n);
                measured = 1;
            }
            for (int o = 0; o < lst->n_odt && k < room; o++) {
                const fa_xcp_odt_t *odt = &x->odt[lst->first_odt + o];
                fa_frame_t *f = &out[k++];
                uint8_t at = 1;
                f->data[0] = (uint8_t)(pid + (uint32_t)o);
                if (o == 0 && lst->timestamp) {
                    put32(f->data + 1, n->fw_tick * x->period_us);
                    at = 1u + FA_XCP_TIMESTAMP_BYTES;
                }
                for (int e = 0; e < odt->n_entries; e++) {
                    const fa_xcp_entry_t *en = &x->entry[odt->first_entry + e];
                    const uint8_t *p = (const uint8_t *)&n->meas + (en->address - FA_XCP_MEAS_ADDR);
                    for (int i = 0; i < en->size; i++) f->data[at++] = p[i];
                }
                f->id = x->tx_id;
                f->len = at;
            }
        }
        pid += lst->n_odt;
    }
    return k;
}

#else /* FA_XCP == 0: no slave; the node's calls find these */

void fa_xcp_init(fa_node_t *n) {
    n->xcp.rx_id = 0xFFFFFFFFu; /* no 11-bit ID: every XCP frame is foreign */
    n->xcp.tx_id = 0xFFFFFFFFu;
    n->xcp.n_daq = 0;
}
void fa_xcp_power_on(fa_node_t *n) { (void)n; }
int fa_node_xcp_setup(fa_node_t *n, uint32_t rx_id, uint32_t tx_id, const uint8_t *table, uint32_t len) {
    (void)rx_id, (void)tx_id, (void)table, (void)len;
    fa_xcp_init(n);
    return 0;
}
void fa_node_xcp_protect(fa_node_t *n, const uint8_t *secret, const uint8_t *nonce) { (void)n, (void)secret, (void)nonce; }
void fa_xcp_measure(fa_node_t *n) { (void)n; }
int fa_xcp_command(fa_node_t *n, const uint8_t *data, uint8_t len, fa_frame_t *out) {
    (void)n, (void)data, (void)len, (void)out;
    return 0;
}
void fa_node_xcp_state(const fa_node_t *n, uint32_t state[2]) {
    (void)n;
    state[0] = state[1] = 0u;
}
int fa_xcp_take_pending(fa_node_t *n) {
    (void)n;
    return 0;
}
int fa_xcp_daq(fa_node_t *n, fa_frame_t *out, int room) {
    (void)n, (void)out, (void)room;
    return 0;
}

#endif
