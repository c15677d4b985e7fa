/* The emulated STM32F407's hot path in C (firmware_model/board/c_models.py loads it): the NVIC and the system
 * control space, exception entry and return as ARMv7-M defines them, bxCAN1 and the loop that runs the core
 * until it sleeps, on the unicorn engine the Python side made. It is the same model as
 * firmware_model/board/mcu.py (Scs, Mcu._enter, Mcu._return, Mcu.run) and peripherals.py (BxCan), rule for
 * rule; tests/test_board.py holds the two to each other and to RM0090. RCC, FLASH, GPIOD and TIM2 stay in
 * Python: the start-up and the heartbeat timer touch them, not the frames.
 *
 * Addresses and fields are those of ST's SVD, through the header firmware_model/board/svd.py writes
 * (build/board/stm32f4_svd.h); the reset values come from the same file at load time (mcu_can_define). */

#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include <unicorn/unicorn.h>

#include "stm32f4_svd.h"

#define CAN_OFF(reg) ((uint32_t)((uintptr_t) & (reg) - (uintptr_t)CAN1_BASE))
#define NVIC_OFF(reg) ((uint32_t)((uintptr_t) & (reg) - (uintptr_t)NVIC_BASE))
#define CAN_WORDS 256u /* the 1 KiB the SVD gives CAN1 */
#define N_EXC (16 + FA_SVD_N_IRQ)
#define FIFO_DEPTH 3
#define ACK_POLLS 2 /* reads of MSR before a mode request is acknowledged (peripherals.py ACK_POLLS) */
#define SENT_MAX 256
#define SRAM_BASE 0x20000000u
#define SRAM_SIZE (128u << 10)
#define FLASH_MEMORY_BASE 0x08000000u
#define FLASH_MEMORY_SIZE (1u << 20)
#define EXC_RETURN_MIN 0xFFFFFFE0u
#define IDLE_MAX 64

enum { MODE_SLEEP, MODE_INIT, MODE_NORMAL, MODE_NONE = -1 };

/* what mcu_run and the calls that run the core return (c_models.py RUN_*) */
enum {
    RUN_ASLEEP = 0,      /* the core sleeps in WFI with nothing to take */
    RUN_PY_EVENT = 1,    /* an event of the Python side's clock is due first: fire it, then call again */
    RUN_PY_STOP = 2,     /* the Python side stopped the core (a clock beyond RM0090's limits) */
    RUN_UC_ERROR = 3,    /* unicorn's error (err) at pc */
    RUN_OTHER_STOP = 4,  /* the core stopped at pc for a reason the Python side knows (a fault handler) or none */
    RUN_PSP_ENTRY = 5,   /* an exception with CONTROL.SPSEL set */
    RUN_STACK_OUT = 6,   /* the exception frame outside SRAM (exc, sp) */
    RUN_RET_OUTSIDE = 7, /* EXC_RETURN with no active exception (exc_return) */
    RUN_RET_PSP = 8,     /* EXC_RETURN to the process stack */
    RUN_STACK_OVERFLOW = 9, /* the exception frame (at pc) below the stack's limit (exc) */
    RUN_NO_VECTOR = 10,     /* the exception's vector (pc) is not a Thumb address in the flash (exc) */
};

typedef struct {
    uint32_t id;
    uint8_t ext, rtr, len, fmi;
    uint8_t data[8];
} mcu_frame_t;

typedef struct {
    int64_t t_ns;
    uint32_t id;
    uint8_t ext, len, pad[2];
    uint8_t data[8];
} mcu_sent_t;

typedef struct {
    int fifo, number, scale32, list, bank;
    uint32_t value, mask;
    int has_mask;
} can_filter_t;

typedef struct {
    /* the Python side reads these through ctypes (c_models.py _Core): keep the order */
    int64_t now_ns, seq;
    uint64_t counts[7]; /* received, filtered_out, overruns, sent, aborted, not_received_mode, bit_timing_mismatch */
    int32_t mode, sending, fifo_n[2], box_full[3];
    uint32_t exceptions_taken, sleeping, n_sent;
    uint32_t err, pc, info; /* of the last stop that was not RUN_ASLEEP */
    mcu_sent_t sent[SENT_MAX];
    /* the rest is the C side's own */
    uc_engine *uc;
    uint32_t words[CAN_WORDS], reset_words[CAN_WORDS];
    uint8_t present[CAN_WORDS], special[CAN_WORDS];
    int want, polls;
    mcu_frame_t fifo[2][FIFO_DEPTH];
    mcu_frame_t box[3];
    int order[3], n_order;
    int has_done;
    int64_t done_ns, done_seq;
    can_filter_t filters[28 * 4];
    int n_filters, filters_valid;
    double pclk1_hz, bus_bitrate;
    int can_clock_on;
    /* NVIC, SCB */
    uint8_t enabled[FA_SVD_N_IRQ], pending[FA_SVD_N_IRQ], line_level[FA_SVD_N_IRQ];
    int priority[N_EXC];
    int active[N_EXC], n_active;
    uint32_t store[1024];
    int irq_tx, irq_rx0, irq_rx1, irq_sce;
    /* the run */
    int running, dirty, stopped_for_irq, py_stop;
    uc_hook stop_hook;
    int has_stop_hook;
    uint32_t wfi_after[IDLE_MAX], idle_loops[IDLE_MAX];
    int n_wfi_after, n_idle_loops;
    uint32_t stack_limit; /* the image's _stack_limit: an exception frame below it is a stack overflow */
    uint32_t can_start, can_end; /* CAN1 within its 4 KiB page (reads 0 and stores lost elsewhere) */
} mcu_t;

static const uint32_t TI[3] = {CAN_OFF(CAN1_TI0R), CAN_OFF(CAN1_TI1R), CAN_OFF(CAN1_TI2R)};
static const uint32_t TDT[3] = {CAN_OFF(CAN1_TDT0R), CAN_OFF(CAN1_TDT1R), CAN_OFF(CAN1_TDT2R)};
static const uint32_t TDL[3] = {CAN_OFF(CAN1_TDL0R), CAN_OFF(CAN1_TDL1R), CAN_OFF(CAN1_TDL2R)};
static const uint32_t TDH[3] = {CAN_OFF(CAN1_TDH0R), CAN_OFF(CAN1_TDH1R), CAN_OFF(CAN1_TDH2R)};
static const uint32_t RI[2] = {CAN_OFF(CAN1_RI0R), CAN_OFF(CAN1_RI1R)};
static const uint32_t RDT[2] = {CAN_OFF(CAN1_RDT0R), CAN_OFF(CAN1_RDT1R)};
static const uint32_t RDL[2] = {CAN_OFF(CAN1_RDL0R), CAN_OFF(CAN1_RDL1R)};
static const uint32_t RDH[2] = {CAN_OFF(CAN1_RDH0R), CAN_OFF(CAN1_RDH1R)};
static const uint32_t RF[2] = {CAN_OFF(CAN1_RF0R), CAN_OFF(CAN1_RF1R)};
static const uint32_t RF_FMP[2] = {CAN1_RF0R_FMP0_Msk, CAN1_RF1R_FMP1_Msk};
static const uint32_t RF_FULL[2] = {CAN1_RF0R_FULL0_Msk, CAN1_RF1R_FULL1_Msk};
static const uint32_t RF_FOVR[2] = {CAN1_RF0R_FOVR0_Msk, CAN1_RF1R_FOVR1_Msk};
static const uint32_t RF_RFOM[2] = {CAN1_RF0R_RFOM0_Msk, CAN1_RF1R_RFOM1_Msk};

static inline uint32_t field(uint32_t w, uint32_t msk) {
    return (w & msk) >> __builtin_ctz(msk);
}

static inline uint32_t can_word(const mcu_t *m, uint32_t off) {
    return m->words[off / 4];
}

static inline void can_set(mcu_t *m, uint32_t off, uint32_t v) {
    m->words[off / 4] = v;
}

/* -- a frame's bits on the wire (bus/frames.py frame_bits): stuffing over SOF..CRC, then the fixed tail ------- */

static int wire_bits(const mcu_frame_t *f) {
    uint8_t bit[1 + 32 + 6 + 64 + 15];
    int n = 0;
    const int len = f->rtr ? 0 : f->len;
#define PUT(value, width)                                                                      \
    do {                                                                                       \
        for (int i_ = (width) - 1; i_ >= 0; i_--) bit[n++] = (uint8_t)(((value) >> i_) & 1u); \
    } while (0)
    PUT(0u, 1); /* SOF */
    if (f->ext) {
        PUT(f->id >> 18, 11);
        PUT(3u, 2); /* SRR, IDE recessive */
        PUT(f->id & 0x3FFFFu, 18);
        PUT(0u, 3); /* RTR, r1, r0 */
    } else {
        PUT(f->id, 11);
        PUT(0u, 3); /* RTR, IDE, r0 */
    }
    PUT((uint32_t)len, 4);
    for (int j = 0; j < len; j++) PUT(f->data[j], 8);
    uint32_t crc = 0; /* CRC-15/CAN */
    for (int i = 0; i < n; i++) {
        const uint32_t top = (crc >> 14) & 1u;
        crc = (crc << 1) & 0x7FFFu;
        if (bit[i] ^ top) crc ^= 0x4599u;
    }
    PUT(crc, 15);
#undef PUT
    int stuff = 0, run = 0, level = -1;
    for (int i = 0; i < n; i++) {
        run = bit[i] == level ? run + 1 : 1;
        level = bit[i];
        if (run == 5) {
            stuff++;
            level = !level;
            run = 1;
        }
    }
    return n + stuff + 1 + 2 + 7 + 3; /* CRC delimiter, ACK slot and delimiter, EOF, interframe space */
}

/* -- NVIC -------------------------------------------------------------------------------------------------- */

static void changed(mcu_t *m);

static int exception_active(const mcu_t *m, int exc) {
    for (int i = 0; i < m->n_active; i++)
        if (m->active[i] == exc) return 1;
    return 0;
}

static void can_lines(mcu_t *m, int line[4]);

static void sample_lines(mcu_t *m) {
    int can[4];
    can_lines(m, can);
    m->line_level[m->irq_tx] = (uint8_t)can[0];
    m->line_level[m->irq_rx0] = (uint8_t)can[1];
    m->line_level[m->irq_rx1] = (uint8_t)can[2];
    m->line_level[m->irq_sce] = (uint8_t)can[3];
    for (int irq = 0; irq < FA_SVD_N_IRQ; irq++)
        if (m->line_level[irq] && !exception_active(m, 16 + irq)) m->pending[irq] = 1;
}

static uint32_t reg(mcu_t *m, int id) {
    uint32_t v = 0;
    uc_reg_read(m->uc, id, &v);
    return v;
}

static void set_reg(mcu_t *m, int id, uint32_t v) {
    uc_reg_write(m->uc, id, &v);
}

static int execution_priority(mcu_t *m) {
    int prio = 256;
    for (int i = 0; i < m->n_active; i++)
        if (m->priority[m->active[i]] < prio) prio = m->priority[m->active[i]];
    const uint32_t basepri = reg(m, UC_ARM_REG_BASEPRI), primask = reg(m, UC_ARM_REG_PRIMASK);
    if ((basepri & 0xF0u) && (int)(basepri & 0xF0u) < prio) prio = (int)(basepri & 0xF0u);
    if ((primask & 1u) && prio > 0) prio = 0;
    return prio;
}

static int next_exception(mcu_t *m) {
    sample_lines(m);
    int best = -1, any = 0;
    for (int irq = 0; irq < FA_SVD_N_IRQ; irq++) {
        if (!m->pending[irq]) continue;
        any = 1;
        if (m->enabled[irq] && (best < 0 || m->priority[16 + irq] < m->priority[best])) best = 16 + irq;
    }
    if (!any || best < 0) return -1;
    return m->priority[best] < execution_priority(m) ? best : -1;
}

static int highest_enabled_priority(const mcu_t *m) {
    int best = 256;
    for (int irq = 0; irq < FA_SVD_N_IRQ; irq++)
        if (m->enabled[irq] && m->priority[16 + irq] < best) best = m->priority[16 + irq];
    return best;
}

static void stop_before_next(uc_engine *uc, uint64_t address, uint32_t size, void *user) {
    mcu_t *m = user;
    (void)address, (void)size;
    uc_emu_stop(uc);
    m->stopped_for_irq = 1;
}

/* a model's state changed during a load or store (Mcu._changed): if that makes an exception takeable, the core
 * stops before its next instruction to take it */
static void changed(mcu_t *m) {
    m->dirty = 1;
    if (!m->running || m->has_stop_hook) return;
    if (m->n_active) {
        int running = 256;
        for (int i = 0; i < m->n_active; i++)
            if (m->priority[m->active[i]] < running) running = m->priority[m->active[i]];
        if (highest_enabled_priority(m) >= running) return;
    }
    if (next_exception(m) < 0) return;
    if (uc_hook_add(m->uc, &m->stop_hook, UC_HOOK_CODE, (void *)stop_before_next, m, 1, 0) == UC_ERR_OK)
        m->has_stop_hook = 1;
}

static void scs_reset(mcu_t *m) {
    memset(m->enabled, 0, sizeof m->enabled);
    memset(m->pending, 0, sizeof m->pending);
    memset(m->line_level, 0, sizeof m->line_level);
    memset(m->priority, 0, sizeof m->priority);
    memset(m->store, 0, sizeof m->store);
    m->n_active = 0;
    m->store[0xD00 / 4] = 0x410FC241u; /* CPUID: Cortex-M4 r0p1 */
    m->store[0xD0C / 4] = 0xFA050000u; /* AIRCR */
    m->store[0xD14 / 4] = 0x200u;      /* CCR: STKALIGN */
    m->store[0xF34 / 4] = 0xC0000000u; /* FPCCR: ASPEN, LSPEN */
    m->priority[3] = -1;               /* HardFault */
    m->priority[2] = -2;               /* NMI */
}

static int bank_of(uint32_t offset, uint32_t start) {
    const uint32_t span = 4u * ((FA_SVD_N_IRQ + 31u) / 32u);
    return offset >= start && offset < start + span ? (int)((offset - start) / 4u) : -1;
}

static uint32_t bits_word(const uint8_t *bits, int n) {
    uint32_t w = 0;
    for (int i = 0; i < 32; i++)
        if (32 * n + i < FA_SVD_N_IRQ && bits[32 * n + i]) w |= 1u << i;
    return w;
}

static uint64_t scs_read(uc_engine *uc, uint64_t offset64, unsigned size, void *user) {
    mcu_t *m = user;
    const uint32_t offset = (uint32_t)offset64, word = offset & ~3u;
    int n;
    (void)uc;
    if ((n = bank_of(word, NVIC_OFF(NVIC_ISER0))) >= 0 || (n = bank_of(word, NVIC_OFF(NVIC_ICER0))) >= 0)
        return bits_word(m->enabled, n);
    if ((n = bank_of(word, NVIC_OFF(NVIC_ISPR0))) >= 0 || (n = bank_of(word, NVIC_OFF(NVIC_ICPR0))) >= 0)
        return bits_word(m->pending, n);
    if ((n = bank_of(word, NVIC_OFF(NVIC_IABR0))) >= 0) {
        uint8_t act[FA_SVD_N_IRQ];
        for (int i = 0; i < FA_SVD_N_IRQ; i++) act[i] = (uint8_t)exception_active(m, 16 + i);
        return bits_word(act, n);
    }
    const uint32_t ipr = NVIC_OFF(NVIC_IPR0);
    if (offset >= ipr && offset < ipr + FA_SVD_N_IRQ) {
        uint32_t v = 0;
        for (unsigned i = 0; i < size; i++)
            if (offset - ipr + i < FA_SVD_N_IRQ) v |= (uint32_t)m->priority[16 + offset - ipr + i] << (8 * i);
        return v;
    }
    if (offset >= 0xD18 && offset < 0xD24) { /* SHPR1-3 */
        uint32_t v = 0;
        for (unsigned i = 0; i < size; i++) v |= ((uint32_t)m->priority[4 + offset - 0xD18 + i] & 0xFFu) << (8 * i);
        return v;
    }
    if (offset == 0xD04) return m->n_active ? (uint32_t)m->active[m->n_active - 1] : 0; /* ICSR: VECTACTIVE */
    const uint32_t w = m->store[(word / 4) & 1023u];
    return (w >> (8 * (offset & 3u))) & (size >= 4 ? 0xFFFFFFFFu : ((1u << (8 * size)) - 1u));
}

static void scs_write(uc_engine *uc, uint64_t offset64, unsigned size, uint64_t value64, void *user) {
    mcu_t *m = user;
    const uint32_t offset = (uint32_t)offset64, word = offset & ~3u, value = (uint32_t)value64;
    const uint32_t banks[4] = {NVIC_OFF(NVIC_ISER0), NVIC_OFF(NVIC_ICER0), NVIC_OFF(NVIC_ISPR0),
                               NVIC_OFF(NVIC_ICPR0)};
    (void)uc;
    for (int b = 0; b < 4; b++) {
        const int n = bank_of(word, banks[b]);
        if (n < 0) continue;
        uint8_t *bits = b < 2 ? m->enabled : m->pending;
        for (int i = 0; i < 32; i++)
            if ((value >> i & 1u) && 32 * n + i < FA_SVD_N_IRQ) bits[32 * n + i] = (uint8_t)(b == 0 || b == 2);
        changed(m);
        return;
    }
    const uint32_t ipr = NVIC_OFF(NVIC_IPR0);
    if (offset >= ipr && offset < ipr + FA_SVD_N_IRQ) {
        for (unsigned i = 0; i < size; i++)
            if (offset - ipr + i < FA_SVD_N_IRQ) m->priority[16 + offset - ipr + i] = (int)((value >> (8 * i)) & 0xF0u);
    } else if (offset >= 0xD18 && offset < 0xD24) {
        for (unsigned i = 0; i < size; i++) m->priority[4 + offset - 0xD18 + i] = (int)((value >> (8 * i)) & 0xF0u);
    } else if (offset == NVIC_OFF(NVIC_STIR)) {
        const uint32_t irq = value & 0x1FFu;
        if (irq < FA_SVD_N_IRQ) m->pending[irq] = 1;
    } else if (size >= 4) {
        m->store[(word / 4) & 1023u] = value;
    } else {
        const uint32_t shift = 8 * (offset & 3u), msk = ((1u << (8 * size)) - 1u) << shift;
        uint32_t *w = &m->store[(word / 4) & 1023u];
        *w = (*w & ~msk) | ((value << shift) & msk);
    }
    changed(m);
}

/* -- bxCAN1 (peripherals.py BxCan; RM0090 32) ------------------------------------------------------------- */

static void can_start_next(mcu_t *m);
static int can_store(mcu_t *m, mcu_frame_t f);

static void can_reset(mcu_t *m) {
    memcpy(m->words, m->reset_words, sizeof m->words);
    m->mode = MODE_SLEEP;
    m->want = MODE_NONE;
    m->polls = 0;
    m->filters_valid = 0;
    m->fifo_n[0] = m->fifo_n[1] = 0;
    m->box_full[0] = m->box_full[1] = m->box_full[2] = 0;
    m->n_order = 0;
    m->sending = -1;
    m->has_done = 0;
    memset(m->counts, 0, sizeof m->counts);
}

static double can_bitrate(const mcu_t *m) {
    const uint32_t btr = can_word(m, CAN_OFF(CAN1_BTR));
    const double brp = field(btr, CAN1_BTR_BRP_Msk) + 1.0, ts1 = field(btr, CAN1_BTR_TS1_Msk) + 1.0,
                 ts2 = field(btr, CAN1_BTR_TS2_Msk) + 1.0;
    return m->pclk1_hz / (brp * (1.0 + ts1 + ts2));
}

static int can_timing_fits(const mcu_t *m) {
    const double d = can_bitrate(m) - m->bus_bitrate;
    return (d < 0 ? -d : d) <= 0.005 * m->bus_bitrate;
}

static int can_loopback(const mcu_t *m) {
    return (can_word(m, CAN_OFF(CAN1_BTR)) & CAN1_BTR_LBKM_Msk) != 0;
}

static int can_silent(const mcu_t *m) {
    return (can_word(m, CAN_OFF(CAN1_BTR)) & CAN1_BTR_SILM_Msk) != 0;
}

static void can_mode_request(mcu_t *m) {
    const uint32_t mcr = can_word(m, CAN_OFF(CAN1_MCR));
    const int sleep = (mcr & CAN1_MCR_SLEEP_Msk) != 0, inrq = (mcr & CAN1_MCR_INRQ_Msk) != 0;
    int want = m->mode;
    if (m->mode == MODE_SLEEP) {
        if (!sleep) want = inrq ? MODE_INIT : MODE_NORMAL;
    } else if (m->mode == MODE_INIT) {
        if (!inrq) want = sleep ? MODE_SLEEP : MODE_NORMAL;
    } else if (inrq && !sleep) {
        want = MODE_INIT;
    } else if (sleep && !inrq) {
        want = MODE_SLEEP;
    }
    m->want = want != m->mode ? want : MODE_NONE;
    m->polls = 0;
}

static void can_acknowledge(mcu_t *m) {
    if (m->want == MODE_NONE) return;
    m->mode = m->want;
    m->want = MODE_NONE;
    uint32_t msr = can_word(m, CAN_OFF(CAN1_MSR)) & ~(CAN1_MSR_INAK_Msk | CAN1_MSR_SLAK_Msk);
    if (m->mode == MODE_INIT) msr |= CAN1_MSR_INAK_Msk;
    if (m->mode == MODE_SLEEP) msr |= CAN1_MSR_SLAK_Msk;
    can_set(m, CAN_OFF(CAN1_MSR), msr);
    if (m->mode == MODE_NORMAL) can_start_next(m);
}

/* every filter of CAN1's banks, numbered per FIFO in bank order whether active or not (RM0090 32.7.4) */
static void can_filters(mcu_t *m) {
    if (m->filters_valid) return;
    const uint32_t fm1r = can_word(m, CAN_OFF(CAN1_FM1R)), fs1r = can_word(m, CAN_OFF(CAN1_FS1R)),
                   ffa1r = can_word(m, CAN_OFF(CAN1_FFA1R)), fa1r = can_word(m, CAN_OFF(CAN1_FA1R));
    uint32_t can2sb = field(can_word(m, CAN_OFF(CAN1_FMR)), CAN1_FMR_CAN2SB_Msk);
    int number[2] = {0, 0};
    m->n_filters = 0;
    if (can2sb > 28) can2sb = 28;
    for (uint32_t bank = 0; bank < can2sb; bank++) {
        const int fifo = (int)(ffa1r >> bank & 1u), scale32 = (int)(fs1r >> bank & 1u), list = (int)(fm1r >> bank & 1u);
        const uint32_t r1 = can_word(m, CAN_OFF(CAN1_F0R1) + 8 * bank);
        const uint32_t r2 = can_word(m, CAN_OFF(CAN1_F0R1) + 8 * bank + 4);
        uint32_t value[4], mask[4];
        int has_mask = !list, n;
        if (scale32) {
            n = list ? 2 : 1;
            value[0] = r1, value[1] = r2, mask[0] = r2;
        } else {
            const uint32_t lo1 = r1 & 0xFFFFu, hi1 = r1 >> 16, lo2 = r2 & 0xFFFFu, hi2 = r2 >> 16;
            if (list) {
                n = 4;
                value[0] = lo1, value[1] = hi1, value[2] = lo2, value[3] = hi2;
            } else {
                n = 2;
                value[0] = lo1, mask[0] = hi1, value[1] = lo2, mask[1] = hi2;
            }
        }
        for (int i = 0; i < n; i++) {
            if (fa1r >> bank & 1u) {
                can_filter_t *f = &m->filters[m->n_filters++];
                f->fifo = fifo, f->number = number[fifo], f->scale32 = scale32, f->list = list, f->bank = (int)bank;
                f->value = value[i], f->mask = has_mask ? mask[i] : 0, f->has_mask = has_mask;
            }
            number[fifo]++;
        }
    }
    m->filters_valid = 1;
}

/* the FIFO and filter match index of the filter that takes the frame (32-bit before 16-bit, list before mask,
 * then the lower number), -1: none */
static int can_match(mcu_t *m, const mcu_frame_t *f, int *fmi) {
    uint32_t w32, w16;
    if (f->ext) {
        w32 = (f->id << 3) | 4u | (f->rtr ? 2u : 0u);
        w16 = ((f->id >> 18) << 5) | (f->rtr ? 16u : 0u) | 8u | ((f->id >> 15) & 7u);
    } else {
        w32 = (f->id << 21) | (f->rtr ? 2u : 0u);
        w16 = (f->id << 5) | (f->rtr ? 16u : 0u);
    }
    can_filters(m);
    int best = -1, best_rank[3] = {0, 0, 0};
    for (int i = 0; i < m->n_filters; i++) {
        const can_filter_t *x = &m->filters[i];
        const uint32_t word = x->scale32 ? w32 : w16;
        const int hit = x->has_mask ? ((word ^ x->value) & x->mask) == 0 : word == x->value;
        if (!hit) continue;
        const int rank[3] = {x->scale32 ? 0 : 1, x->list ? 0 : 1, x->number};
        if (best < 0 || rank[0] < best_rank[0] || (rank[0] == best_rank[0] && (rank[1] < best_rank[1] ||
                                                   (rank[1] == best_rank[1] && rank[2] < best_rank[2])))) {
            best = i;
            memcpy(best_rank, rank, sizeof rank);
        }
    }
    if (best < 0) return -1;
    *fmi = m->filters[best].number;
    return m->filters[best].fifo;
}

static int can_store(mcu_t *m, mcu_frame_t f) {
    int fmi = 0;
    const int k = can_match(m, &f, &fmi);
    if (k < 0) {
        m->counts[1]++;
        return 0;
    }
    f.fmi = (uint8_t)fmi;
    if (m->fifo_n[k] == FIFO_DEPTH) {
        can_set(m, RF[k], can_word(m, RF[k]) | RF_FOVR[k]);
        m->counts[2]++;
        if (!(can_word(m, CAN_OFF(CAN1_MCR)) & CAN1_MCR_RFLM_Msk)) m->fifo[k][FIFO_DEPTH - 1] = f;
        changed(m);
        return 0;
    }
    m->fifo[k][m->fifo_n[k]++] = f;
    m->counts[0]++;
    if (m->fifo_n[k] == FIFO_DEPTH) can_set(m, RF[k], can_word(m, RF[k]) | RF_FULL[k]);
    changed(m);
    return 1;
}

static int can_receive(mcu_t *m, const mcu_frame_t *f) {
    can_acknowledge(m);
    if (m->mode != MODE_NORMAL) {
        m->counts[5]++;
        return 0;
    }
    if (can_loopback(m)) return 0;
    if (!can_timing_fits(m)) {
        m->counts[6]++;
        return 0;
    }
    return can_store(m, *f);
}

static uint32_t can_output_mailbox(const mcu_t *m, int k, uint32_t offset) {
    if (!m->fifo_n[k]) return 0;
    const mcu_frame_t *f = &m->fifo[k][0];
    if (offset == RI[k]) return f->ext ? (f->id << 3) | 4u | (f->rtr ? 2u : 0u) : (f->id << 21) | (f->rtr ? 2u : 0u);
    if (offset == RDT[k]) return ((uint32_t)f->fmi << 8) | f->len;
    uint8_t d[8] = {0};
    memcpy(d, f->data, f->len);
    const uint8_t *p = offset == RDL[k] ? d : d + 4;
    return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}

/* a mailbox's place in the send order: request order (TXFP = 1) or identifier, then mailbox number */
static uint64_t can_rank(const mcu_t *m, int k) {
    if (can_word(m, CAN_OFF(CAN1_MCR)) & CAN1_MCR_TXFP_Msk) {
        for (int i = 0; i < m->n_order; i++)
            if (m->order[i] == k) return (uint64_t)i;
        return 99;
    }
    const mcu_frame_t *f = &m->box[k];
    const uint64_t ident = f->ext ? f->id : (uint64_t)f->id << 18;
    return ident << 2 | (uint64_t)k;
}

static int can_lowest_priority(const mcu_t *m) {
    int out = -1;
    for (int k = 0; k < 3; k++)
        if (m->box_full[k] && (out < 0 || can_rank(m, k) > can_rank(m, out))) out = k;
    return out;
}

static uint32_t can_tsr(const mcu_t *m) {
    uint32_t w = can_word(m, CAN_OFF(CAN1_TSR)) & ~(0x7u << 26 | 0x7u << 29 | 3u << 24);
    int first_empty = -1, n_pending = 0;
    for (int k = 0; k < 3; k++) {
        if (!m->box_full[k]) {
            w |= 1u << (26 + k);
            if (first_empty < 0) first_empty = k;
        } else {
            n_pending++;
        }
    }
    const int code = first_empty >= 0 ? first_empty : can_lowest_priority(m);
    if (n_pending > 1) w |= 1u << (29 + can_lowest_priority(m));
    return w | (uint32_t)code << 24;
}

static void order_remove(mcu_t *m, int k) {
    for (int i = 0; i < m->n_order; i++) {
        if (m->order[i] != k) continue;
        memmove(&m->order[i], &m->order[i + 1], sizeof m->order[0] * (size_t)(m->n_order - i - 1));
        m->n_order--;
        return;
    }
}

static void can_request(mcu_t *m, int k) {
    const uint32_t ti = can_word(m, TI[k]);
    mcu_frame_t *f = &m->box[k];
    f->ext = (ti & CAN1_TI0R_IDE_Msk) != 0;
    const uint32_t stid = field(ti, CAN1_TI0R_STID_Msk);
    f->id = f->ext ? stid << 18 | field(ti, CAN1_TI0R_EXID_Msk) : stid;
    uint32_t dlc = can_word(m, TDT[k]) & 0xFu;
    f->len = (uint8_t)(dlc > 8 ? 8 : dlc);
    const uint32_t lo = can_word(m, TDL[k]), hi = can_word(m, TDH[k]);
    for (int i = 0; i < 4; i++) f->data[i] = (uint8_t)(lo >> (8 * i)), f->data[4 + i] = (uint8_t)(hi >> (8 * i));
    f->rtr = (ti & CAN1_TI0R_RTR_Msk) != 0;
    f->fmi = 0;
    m->box_full[k] = 1;
    can_set(m, TI[k], ti & ~CAN1_TI0R_TXRQ_Msk);
    m->order[m->n_order++] = k;
    can_set(m, CAN_OFF(CAN1_TSR), can_word(m, CAN_OFF(CAN1_TSR)) & ~(0xFu << (8 * k)));
    can_start_next(m);
}

static void can_start_next(mcu_t *m) {
    if (m->sending >= 0 || m->mode != MODE_NORMAL) return;
    int k = -1;
    for (int i = 0; i < 3; i++)
        if (m->box_full[i] && (k < 0 || can_rank(m, i) < can_rank(m, k))) k = i;
    if (k < 0) return;
    m->sending = k;
    const double rate = can_bitrate(m), bit_ns = rate > 0 ? 1e9 / rate : 1e3;
    const double t = (double)m->now_ns + (double)wire_bits(&m->box[k]) * bit_ns;
    const int64_t at = (int64_t)t;
    m->done_ns = at > m->now_ns ? at : m->now_ns;
    m->done_seq = m->seq++;
    m->has_done = 1;
}

static void can_sent(mcu_t *m) {
    const int k = m->sending;
    m->sending = -1;
    m->has_done = 0;
    if (k < 0) return;
    const mcu_frame_t f = m->box[k];
    m->box_full[k] = 0;
    order_remove(m, k);
    const int ok = can_timing_fits(m) || can_loopback(m);
    can_set(m, CAN_OFF(CAN1_TSR), can_word(m, CAN_OFF(CAN1_TSR)) | (1u << (8 * k)) | ((ok ? 2u : 8u) << (8 * k)));
    if (ok) {
        m->counts[3]++;
        if (!(can_silent(m) && can_loopback(m)) && m->n_sent < SENT_MAX) {
            mcu_sent_t *s = &m->sent[m->n_sent++];
            s->t_ns = m->now_ns, s->id = f.id, s->ext = f.ext, s->len = f.len;
            memcpy(s->data, f.data, 8);
        }
        if (can_loopback(m)) can_store(m, f);
    }
    changed(m);
    can_start_next(m);
}

static void can_write_tsr(mcu_t *m, uint32_t value) {
    const uint32_t tsr = CAN_OFF(CAN1_TSR);
    for (int k = 0; k < 3; k++) {
        if (value & (1u << (8 * k))) can_set(m, tsr, can_word(m, tsr) & ~(0xFu << (8 * k)));
        if ((value & (0x80u << (8 * k))) && m->box_full[k] && m->sending != k) {
            m->box_full[k] = 0;
            order_remove(m, k);
            can_set(m, tsr, (can_word(m, tsr) & ~(0xFu << (8 * k))) | (1u << (8 * k)));
            m->counts[4]++;
        }
    }
    changed(m);
}

static void can_write_rfr(mcu_t *m, int k, uint32_t value) {
    can_set(m, RF[k], can_word(m, RF[k]) & ~(value & (RF_FULL[k] | RF_FOVR[k])));
    if ((value & RF_RFOM[k]) && m->fifo_n[k]) {
        memmove(&m->fifo[k][0], &m->fifo[k][1], sizeof m->fifo[k][0] * (size_t)(m->fifo_n[k] - 1));
        m->fifo_n[k]--;
        can_set(m, RF[k], can_word(m, RF[k]) & ~RF_FULL[k]);
    }
    changed(m);
}

static void can_write_filter(mcu_t *m, uint32_t offset, uint32_t value) {
    m->filters_valid = 0;
    const int finit = (can_word(m, CAN_OFF(CAN1_FMR)) & CAN1_FMR_FINIT_Msk) != 0;
    if (offset == CAN_OFF(CAN1_FMR)) {
        can_set(m, offset, value);
    } else if (offset == CAN_OFF(CAN1_FM1R) || offset == CAN_OFF(CAN1_FS1R) || offset == CAN_OFF(CAN1_FFA1R)) {
        if (finit) can_set(m, offset, value & 0x0FFFFFFFu);
    } else if (offset == CAN_OFF(CAN1_FA1R)) {
        can_set(m, offset, value & 0x0FFFFFFFu);
    } else if (offset >= CAN_OFF(CAN1_F0R1)) {
        const uint32_t bank = (offset - CAN_OFF(CAN1_F0R1)) / 8;
        if (bank < 28 && m->present[offset / 4]) {
            const int active = (int)(can_word(m, CAN_OFF(CAN1_FA1R)) >> bank & 1u);
            if (finit || !active) can_set(m, offset, value);
        }
    }
}

static uint32_t can_read_word(mcu_t *m, uint32_t offset) {
    if (offset / 4 >= CAN_WORDS || !m->present[offset / 4]) return 0;
    if (!m->special[offset / 4]) return can_word(m, offset);
    if (offset == CAN_OFF(CAN1_MSR) && m->want != MODE_NONE && ++m->polls > ACK_POLLS) can_acknowledge(m);
    if (offset == CAN_OFF(CAN1_TSR)) return can_tsr(m);
    for (int k = 0; k < 2; k++) {
        if (offset == RF[k]) return (can_word(m, offset) & ~RF_FMP[k]) | (uint32_t)m->fifo_n[k];
        if (offset == RI[k] || offset == RDT[k] || offset == RDL[k] || offset == RDH[k])
            return can_output_mailbox(m, k, offset);
    }
    return can_word(m, offset);
}

static void can_write_word(mcu_t *m, uint32_t offset, uint32_t value) {
    if (offset == CAN_OFF(CAN1_MCR)) {
        if (value & CAN1_MCR_RESET_Msk) {
            can_reset(m);
            return;
        }
        can_set(m, offset, value & ~CAN1_MCR_RESET_Msk);
        can_mode_request(m);
        return;
    }
    if (offset == CAN_OFF(CAN1_MSR)) { /* ERRI, WKUI, SLAKI: rc_w1 */
        const uint32_t rc_w1 = CAN1_MSR_ERRI_Msk | CAN1_MSR_WKUI_Msk | CAN1_MSR_SLAKI_Msk;
        can_set(m, offset, can_word(m, offset) & ~(value & rc_w1));
        changed(m);
        return;
    }
    if (offset == CAN_OFF(CAN1_TSR)) {
        can_write_tsr(m, value);
        return;
    }
    for (int k = 0; k < 2; k++) {
        if (offset == RF[k]) {
            can_write_rfr(m, k, value);
            return;
        }
    }
    if (offset == CAN_OFF(CAN1_IER)) {
        can_set(m, offset, value);
        changed(m);
        return;
    }
    if (offset == CAN_OFF(CAN1_BTR)) {
        if (m->mode == MODE_INIT) can_set(m, offset, value); /* RM0090 32.9.2: in initialisation mode only */
        return;
    }
    if (offset == CAN_OFF(CAN1_ESR)) {
        can_set(m, offset, (can_word(m, offset) & ~CAN1_ESR_LEC_Msk) | (value & CAN1_ESR_LEC_Msk));
        return;
    }
    for (int k = 0; k < 3; k++) {
        if (offset == TI[k] || offset == TDT[k] || offset == TDL[k] || offset == TDH[k]) {
            if (m->box_full[k]) return; /* a pending mailbox is write-protected */
            can_set(m, offset, value);
            if (offset == TI[k] && (value & CAN1_TI0R_TXRQ_Msk)) can_request(m, k);
            return;
        }
    }
    if (offset >= CAN_OFF(CAN1_FMR)) {
        can_write_filter(m, offset, value);
        return;
    }
    if (offset / 4 < CAN_WORDS && m->present[offset / 4]) can_set(m, offset, value);
}

static void can_lines(mcu_t *m, int line[4]) {
    const uint32_t ier = can_word(m, CAN_OFF(CAN1_IER)), rf0 = can_word(m, RF[0]), rf1 = can_word(m, RF[1]);
    line[0] = (ier & CAN1_IER_TMEIE_Msk) && (can_word(m, CAN_OFF(CAN1_TSR)) & 0x010101u);
    line[1] = ((ier & CAN1_IER_FMPIE0_Msk) && m->fifo_n[0]) || ((ier & CAN1_IER_FFIE0_Msk) && (rf0 & RF_FULL[0])) ||
              ((ier & CAN1_IER_FOVIE0_Msk) && (rf0 & RF_FOVR[0]));
    line[2] = ((ier & CAN1_IER_FMPIE1_Msk) && m->fifo_n[1]) || ((ier & CAN1_IER_FFIE1_Msk) && (rf1 & RF_FULL[1])) ||
              ((ier & CAN1_IER_FOVIE1_Msk) && (rf1 & RF_FOVR[1]));
    line[3] = (ier & CAN1_IER_ERRIE_Msk) && (can_word(m, CAN_OFF(CAN1_MSR)) & CAN1_MSR_ERRI_Msk);
}

static uint64_t can_mmio_read(uc_engine *uc, uint64_t offset64, unsigned size, void *user) {
    mcu_t *m = user;
    const uint32_t offset = (uint32_t)offset64;
    (void)uc;
    if (offset < m->can_start || offset >= m->can_end || !m->can_clock_on) return 0;
    const uint32_t off = offset - m->can_start;
    if (size == 4 && !(off & 3u)) return can_read_word(m, off);
    const uint32_t w = can_read_word(m, off & ~3u);
    return (w >> (8 * (off & 3u))) & ((1u << (8 * size)) - 1u);
}

static void can_mmio_write(uc_engine *uc, uint64_t offset64, unsigned size, uint64_t value64, void *user) {
    mcu_t *m = user;
    const uint32_t offset = (uint32_t)offset64;
    uint32_t value = (uint32_t)value64;
    (void)uc;
    if (offset < m->can_start || offset >= m->can_end || !m->can_clock_on) return;
    const uint32_t off = offset - m->can_start, base = off & ~3u;
    if (size < 4) {
        const uint32_t shift = 8 * (off & 3u), msk = ((1u << (8 * size)) - 1u) << shift;
        const uint32_t old = base / 4 < CAN_WORDS ? m->words[base / 4] : 0;
        value = (old & ~msk) | ((value << shift) & msk);
    }
    can_write_word(m, base, value);
}

/* -- exception entry and return (Mcu._enter, Mcu._return; ARMv7-M ARM B1.5.6-B1.5.8) ------------------------ */

static const int FRAME_REGS[7] = {UC_ARM_REG_R0, UC_ARM_REG_R1, UC_ARM_REG_R2, UC_ARM_REG_R3,
                                  UC_ARM_REG_R12, UC_ARM_REG_LR, UC_ARM_REG_PC};

static uint32_t vector_at(mcu_t *m, uint32_t address) {
    uint32_t v = 0;
    if (address < FLASH_MEMORY_SIZE) address += FLASH_MEMORY_BASE; /* BOOT0 = 0: the flash is aliased at 0 */
    uc_mem_read(m->uc, address, &v, 4);
    return v;
}

static int enter(mcu_t *m, int exc) {
    const uint32_t control = reg(m, UC_ARM_REG_CONTROL), sp = reg(m, UC_ARM_REG_SP);
    uint32_t xpsr = reg(m, UC_ARM_REG_XPSR) | 1u << 24;
    if (control & 2u) return RUN_PSP_ENTRY;
    const int fpca = (control & 4u) != 0, words = fpca ? 26 : 8;
    uint32_t frame_sp = sp - 4u * (uint32_t)words;
    if (frame_sp & 4u) { /* CCR.STKALIGN: the frame on an 8-byte boundary, recorded in the stacked xPSR */
        frame_sp -= 4;
        xpsr |= 1u << 9;
    } else {
        xpsr &= ~(1u << 9);
    }
    uint32_t blob[26];
    for (int i = 0; i < 7; i++) blob[i] = reg(m, FRAME_REGS[i]);
    blob[7] = xpsr;
    if (fpca) {
        for (int i = 0; i < 16; i++) blob[8 + i] = reg(m, UC_ARM_REG_S0 + i);
        blob[24] = reg(m, UC_ARM_REG_FPSCR);
        blob[25] = 0;
    }
    if (frame_sp < m->stack_limit) {
        m->info = (uint32_t)exc;
        m->pc = frame_sp;
        return RUN_STACK_OVERFLOW;
    }
    if (frame_sp < SRAM_BASE || frame_sp + 4u * (uint32_t)words > SRAM_BASE + SRAM_SIZE) {
        m->info = (uint32_t)exc;
        m->pc = sp;
        return RUN_STACK_OUT;
    }
    uc_mem_write(m->uc, frame_sp, blob, 4u * (size_t)words);
    uint32_t exc_return = m->n_active ? 0xFFFFFFF1u : 0xFFFFFFF9u;
    if (fpca) exc_return &= ~0x10u;
    const uint32_t vector = vector_at(m, (m->store[0xD08 / 4] & 0xFFFFFF80u) + 4u * (uint32_t)exc);
    const uint32_t entry = vector & ~1u;
    if (!(vector & 1u) || entry < FLASH_MEMORY_BASE || entry >= FLASH_MEMORY_BASE + FLASH_MEMORY_SIZE) {
        m->info = (uint32_t)exc;
        m->pc = vector;
        return RUN_NO_VECTOR;
    }
    set_reg(m, UC_ARM_REG_SP, frame_sp);
    set_reg(m, UC_ARM_REG_LR, exc_return);
    set_reg(m, UC_ARM_REG_CONTROL, control & ~4u);
    set_reg(m, UC_ARM_REG_IPSR, (uint32_t)exc);
    set_reg(m, UC_ARM_REG_PC, vector & ~1u);
    if (exc >= 16) m->pending[exc - 16] = 0;
    m->active[m->n_active++] = exc;
    m->exceptions_taken++;
    return 0;
}

static int is_idle_loop(const mcu_t *m, uint32_t pc) {
    for (int i = 0; i < m->n_idle_loops; i++)
        if (m->idle_loops[i] == pc) return 1;
    return 0;
}

static int after_wfi(const mcu_t *m, uint32_t pc) {
    for (int i = 0; i < m->n_wfi_after; i++)
        if (m->wfi_after[i] == pc) return 1;
    return 0;
}

static int exception_return(mcu_t *m, uint32_t exc_return) {
    if (!m->n_active) {
        m->info = exc_return;
        return RUN_RET_OUTSIDE;
    }
    if (exc_return & 4u) return RUN_RET_PSP;
    const int extended = !(exc_return & 0x10u), words = extended ? 26 : 8;
    uint32_t sp = reg(m, UC_ARM_REG_SP), frame[26];
    uc_mem_read(m->uc, sp, frame, 4u * (size_t)words);
    for (int i = 0; i < 6; i++) set_reg(m, FRAME_REGS[i], frame[i]);
    if (extended) {
        for (int i = 0; i < 16; i++) set_reg(m, UC_ARM_REG_S0 + i, frame[8 + i]);
        set_reg(m, UC_ARM_REG_FPSCR, frame[24]);
    }
    const uint32_t xpsr = frame[7];
    sp += 4u * (uint32_t)words + (xpsr & (1u << 9) ? 4u : 0u);
    m->n_active--;
    const uint32_t control = reg(m, UC_ARM_REG_CONTROL);
    set_reg(m, UC_ARM_REG_SP, sp);
    set_reg(m, UC_ARM_REG_XPSR, xpsr & ~(1u << 9));
    set_reg(m, UC_ARM_REG_IPSR, xpsr & 0x1FFu);
    set_reg(m, UC_ARM_REG_CONTROL, (control & ~4u) | (extended ? 4u : 0u));
    set_reg(m, UC_ARM_REG_PC, frame[6] & ~1u);
    if (!m->n_active && is_idle_loop(m, frame[6] & ~1u)) m->sleeping = 1;
    return 0;
}

/* -- the run (Mcu.run) -------------------------------------------------------------------------------------- */

static int run(mcu_t *m) {
    if (m->sleeping && !m->dirty) return RUN_ASLEEP;
    for (;;) {
        int r;
        m->dirty = 0;
        const int exc = next_exception(m);
        if (exc >= 0) {
            if ((r = enter(m, exc)) != 0) return r;
            m->sleeping = 0;
        } else if (m->sleeping) {
            return RUN_ASLEEP;
        }
        const uint32_t start = reg(m, UC_ARM_REG_PC);
        m->stopped_for_irq = 0;
        m->running = 1;
        const uc_err err = uc_emu_start(m->uc, start | 1u, 0xFFFFFFFFu, 0, 0);
        m->running = 0;
        if (m->has_stop_hook) {
            uc_hook_del(m->uc, m->stop_hook);
            m->has_stop_hook = 0;
        }
        const uint32_t pc = reg(m, UC_ARM_REG_PC);
        m->pc = pc;
        if (m->py_stop) {
            m->py_stop = 0;
            return RUN_PY_STOP;
        }
        if (err == UC_ERR_EXCEPTION && pc >= EXC_RETURN_MIN) {
            if ((r = exception_return(m, pc | 1u)) != 0) return r;
            m->dirty = 1;
            continue;
        }
        if (err != UC_ERR_OK) {
            m->err = (uint32_t)err;
            return RUN_UC_ERROR;
        }
        if (after_wfi(m, pc) && !m->stopped_for_irq) {
            m->sleeping = 1;
            continue;
        }
        if (!m->stopped_for_irq) {
            m->info = m->n_active ? (uint32_t)m->active[m->n_active - 1] : 0;
            return RUN_OTHER_STOP;
        }
    }
}

/* -- the interface (c_models.py) --------------------------------------------------------------------------------- */

mcu_t *mcu_new(uc_engine *uc, double bus_bitrate) {
    mcu_t *m = calloc(1, sizeof *m);
    if (!m) return NULL;
    m->uc = uc;
    m->bus_bitrate = bus_bitrate;
    m->irq_tx = CAN1_TX_IRQn, m->irq_rx0 = CAN1_RX0_IRQn, m->irq_rx1 = CAN1_RX1_IRQn, m->irq_sce = CAN1_SCE_IRQn;
    const uint32_t special[] = {CAN_OFF(CAN1_MSR), CAN_OFF(CAN1_TSR), RF[0], RF[1], RI[0], RDT[0], RDL[0], RDH[0],
                                RI[1], RDT[1], RDL[1], RDH[1]};
    for (size_t i = 0; i < sizeof special / sizeof special[0]; i++) m->special[special[i] / 4] = 1;
    m->sending = -1;
    return m;
}

void mcu_free(mcu_t *m) {
    free(m);
}

/* CAN1 in the 4 KiB page at can_page, from can_start to can_end within it; the system control space */
int mcu_map(mcu_t *m, uint64_t can_page, uint32_t can_start, uint32_t can_end, uint64_t scs_base) {
    m->can_start = can_start, m->can_end = can_end;
    uc_err e = uc_mmio_map(m->uc, can_page, 0x1000, can_mmio_read, m, can_mmio_write, m);
    if (e != UC_ERR_OK) return (int)e;
    return (int)uc_mmio_map(m->uc, scs_base, 0x1000, scs_read, m, scs_write, m);
}

/* a register of CAN1 the SVD has, with its reset value */
void mcu_can_define(mcu_t *m, uint32_t offset, uint32_t reset) {
    if (offset / 4 >= CAN_WORDS) return;
    m->present[offset / 4] = 1;
    m->reset_words[offset / 4] = reset;
}

/* the addresses just after each WFI, and those of them that branch straight back to it */
void mcu_set_idle(mcu_t *m, const uint32_t *wfi_after, int n_wfi_after, const uint32_t *idle_loops, int n_idle_loops) {
    m->n_wfi_after = n_wfi_after < IDLE_MAX ? n_wfi_after : IDLE_MAX;
    m->n_idle_loops = n_idle_loops < IDLE_MAX ? n_idle_loops : IDLE_MAX;
    memcpy(m->wfi_after, wfi_after, sizeof(uint32_t) * (size_t)m->n_wfi_after);
    memcpy(m->idle_loops, idle_loops, sizeof(uint32_t) * (size_t)m->n_idle_loops);
}

/* the image's _stack_limit */
void mcu_set_stack_limit(mcu_t *m, uint32_t stack_limit) {
    m->stack_limit = stack_limit;
}

/* the RCC's APB1 clock and CAN1's clock enable, after each store to the RCC */
void mcu_set_clock(mcu_t *m, double pclk1_hz, int can_clock_on) {
    m->pclk1_hz = pclk1_hz;
    m->can_clock_on = can_clock_on;
}

/* the level of an interrupt line a Python model drives (TIM2), then what its change makes takeable */
void mcu_set_line(mcu_t *m, int irq, int level) {
    if (irq >= 0 && irq < FA_SVD_N_IRQ) m->line_level[irq] = (uint8_t)(level != 0);
    changed(m);
}

/* the Python side stops the core (RUN_PY_STOP) */
void mcu_py_stop(mcu_t *m) {
    m->py_stop = 1;
    uc_emu_stop(m->uc);
}

/* power-on reset of CAN1, the NVIC and the clock (the core's registers are the Python side's) */
void mcu_reset(mcu_t *m) {
    can_reset(m);
    scs_reset(m);
    m->now_ns = 0;
    m->seq = 0;
    m->n_sent = 0;
    m->exceptions_taken = 0;
    m->sleeping = 0;
    m->dirty = 1;
    m->py_stop = 0;
}

int mcu_run(mcu_t *m) {
    return run(m);
}

/* time has passed on the bus (a requested mode is reached), then the core runs */
int mcu_settle_run(mcu_t *m) {
    can_acknowledge(m);
    return run(m);
}

static mcu_frame_t make_frame(uint32_t id, int ext, int rtr, const uint8_t *data, int len) {
    mcu_frame_t f;
    memset(&f, 0, sizeof f);
    f.id = id, f.ext = (uint8_t)(ext != 0), f.rtr = (uint8_t)(rtr != 0);
    f.len = (uint8_t)(len < 0 ? 0 : len > 8 ? 8 : len);
    memcpy(f.data, data, f.len);
    return f;
}

/* a frame whose last bit is on the bus now (BxCan.receive): 1 if a FIFO took it; the core does not run */
int mcu_receive(mcu_t *m, uint32_t id, int ext, int rtr, const uint8_t *data, int len) {
    const mcu_frame_t f = make_frame(id, ext, rtr, data, len);
    return can_receive(m, &f);
}

/* Mcu.deliver: the frame, then the core answers it; *taken as mcu_receive returns it */
int mcu_deliver(mcu_t *m, uint32_t id, int ext, const uint8_t *data, int len, int *taken) {
    const mcu_frame_t f = make_frame(id, ext, 0, data, len);
    *taken = can_receive(m, &f);
    return run(m);
}

static int c_event_first(const mcu_t *m, int has_py, int64_t py_t, int64_t py_seq) {
    return m->has_done && (!has_py || m->done_ns < py_t || (m->done_ns == py_t && m->done_seq < py_seq));
}

/* Mcu.advance to t_ns: the bxCAN's events in order, the core answering each, as long as they come before the
 * Python side's next one (py_t, py_seq); RUN_PY_EVENT when that one is due first */
int mcu_advance(mcu_t *m, int64_t t_ns, int has_py, int64_t py_t, int64_t py_seq) {
    int r;
    for (;;) {
        if (c_event_first(m, has_py, py_t, py_seq) && m->done_ns <= t_ns) {
            if (m->done_ns > m->now_ns) m->now_ns = m->done_ns;
            can_sent(m);
            can_acknowledge(m);
            if ((r = run(m)) != 0) return r;
            continue;
        }
        if (has_py && py_t <= t_ns) return RUN_PY_EVENT;
        break;
    }
    if (t_ns > m->now_ns) m->now_ns = t_ns;
    can_acknowledge(m);
    return run(m);
}

/* Mcu.drain until end_ns: RUN_PY_EVENT with *target_ns when the next step is an advance the Python side makes
 * (its event is due first) */
int mcu_drain(mcu_t *m, int64_t end_ns, int has_py, int64_t py_t, int64_t py_seq, int64_t *target_ns) {
    for (;;) {
        const int busy = m->sending >= 0 || m->box_full[0] || m->box_full[1] || m->box_full[2];
        if (!busy || m->now_ns >= end_ns) return RUN_ASLEEP;
        if (!m->has_done && !has_py) return RUN_ASLEEP;
        const int c_first = c_event_first(m, has_py, py_t, py_seq);
        const int64_t due = c_first ? m->done_ns : py_t, target = due < end_ns ? due : end_ns;
        if (!c_first) {
            *target_ns = target;
            return RUN_PY_EVENT;
        }
        const int r = mcu_advance(m, target, has_py, py_t, py_seq);
        if (r == RUN_PY_EVENT) {
            *target_ns = target;
            return r;
        }
        if (r != 0) return r;
    }
}

/* the bxCAN's state for the Python side's view (c_models.py CBxCan) */
int64_t mcu_can_word(const mcu_t *m, uint32_t offset) {
    return offset / 4 < CAN_WORDS ? (int64_t)m->words[offset / 4] : -1;
}

int mcu_can_fifo(const mcu_t *m, int k, int i, uint32_t *id, uint8_t *data) {
    if (k < 0 || k > 1 || i < 0 || i >= m->fifo_n[k]) return -1;
    const mcu_frame_t *f = &m->fifo[k][i];
    *id = f->id;
    memcpy(data, f->data, 8);
    return f->len | f->ext << 8 | f->rtr << 9 | f->fmi << 16;
}

int64_t mcu_next_ns(const mcu_t *m) {
    return m->has_done ? m->done_ns : -1;
}

size_t mcu_sizeof(void) {
    return sizeof(mcu_t);
}

/* the frames of a tick one after the other, each delivered and the bus drained limit_ns after it
 * (Mcu.deliver_all): data holds 8 bytes a frame. On a stop other than RUN_ASLEEP, *at is the frame it came
 * at and *end_ns that frame's drain limit (RUN_PY_EVENT: the Python side finishes that drain and goes on with
 * the next frame). */
int mcu_frames(mcu_t *m, int n, const uint32_t *ids, const uint8_t *lens, const uint8_t *data, int64_t limit_ns,
               int has_py, int64_t py_t, int64_t py_seq, int *at, int64_t *end_ns, int64_t *target_ns) {
    for (int i = 0; i < n; i++) {
        int taken;
        const int64_t end = m->now_ns + limit_ns;
        int r = mcu_deliver(m, ids[i], 0, data + 8 * i, lens[i], &taken);
        if (r == 0) r = mcu_drain(m, end, has_py, py_t, py_seq, target_ns);
        if (r != 0) {
            *at = i;
            *end_ns = end;
            return r;
        }
    }
    return 0;
}

/* the bxCAN alone, without a core (tests/test_board.py holds it to RM0090 as it holds the Python model): a
 * load or store at an offset from CAN1's base, and its pending frame's end on the bus */
uint32_t mcu_can_read(mcu_t *m, uint32_t offset, unsigned size) {
    return (uint32_t)can_mmio_read(m->uc, (uint64_t)m->can_start + offset, size, m);
}

void mcu_can_write(mcu_t *m, uint32_t offset, unsigned size, uint32_t value) {
    can_mmio_write(m->uc, (uint64_t)m->can_start + offset, size, value, m);
}

/* the frame on the bus ends now (its event popped): 1 if there was one */
int mcu_can_fire(mcu_t *m) {
    if (!m->has_done) return 0;
    if (m->done_ns > m->now_ns) m->now_ns = m->done_ns;
    can_sent(m);
    return 1;
}

/* CAN1's window without unicorn's map (the bxCAN alone) */
void mcu_can_window(mcu_t *m, uint32_t can_start, uint32_t can_end) {
    m->can_start = can_start, m->can_end = can_end;
}
