/* fa_selftest.c: replay recorded sensor words through fa_fw_tick and compare
 * every DAC code with the one the emulator produced. The same file runs on the
 * host and on the target, to check that the MCU's compiler and the C
 * reference agree with the emulator bit for bit.
 *
 * Needs two headers written by `hil firmware export --out-dir DIR`:
 * fa_fw_config.h (the constants) and fa_vectors.h (the words and codes).
 *   host:   gcc -std=c99 -O2 -ffp-contract=off -DFA_SELFTEST_MAIN -I firmware_model/c -I DIR \
 *               firmware_model/c/fa_selftest.c firmware_model/c/flexarm_fw.c -o selftest && ./selftest
 *   target: call fa_selftest() from the firmware; it returns -1 when every code matched.
 */
#include "flexarm_fw.h"

#include "fa_fw_config.h"
#include "fa_vectors.h"

/* -1 if every tick gives the recorded codes, else the first tick that does not */
long fa_selftest(int32_t got[FA_N_OUT]) {
    static fa_fw_t fw;
    if (fa_fw_init(&fw, &FA_FW_CONFIG) != 0) return 0;
    for (long k = 0; k < FA_VEC_TICKS; k++) {
        fa_fw_tick(&fw, FA_VEC_COUNTS[k], FA_VEC_RATES[k], got);
        if (got[0] != FA_VEC_CODES[k][0] || got[1] != FA_VEC_CODES[k][1]) return k;
    }
    return -1;
}

#ifdef FA_SELFTEST_MAIN
#include <stdio.h>

int main(void) {
    int32_t got[FA_N_OUT];
    long bad = fa_selftest(got);
    if (bad >= 0) {
        printf("FAIL: tick %ld gives codes (%ld, %ld), the emulator (%ld, %ld)\n", bad, (long)got[0], (long)got[1],
               (long)FA_VEC_CODES[bad][0], (long)FA_VEC_CODES[bad][1]);
        return 1;
    }
    printf("PASS: %ld ticks, every DAC code equal to the emulator's\n", (long)FA_VEC_TICKS);
    return 0;
}
#endif
