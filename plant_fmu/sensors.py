"""The arm's sensors and current drivers: where the plant's real numbers become
the raw words a controller board reads and writes (:class:`bus.board.IoSpec`
is the data sheet both nodes share).

The same code serves the lock-step runs (``hil.engine.loop``) and the rig, where the
plant node puts these words into CAN frames.
"""

from __future__ import annotations

import math

from bus.board import VELOCITY_INDEX, IoSpec, IoSpecError



class Sensors:
    """Plant state (8,) -> (encoder counts [4], rate words [4]). The scalings
    (``counts_per_rad``, ``words_per_rad_s``, ``rate_word_min/max``) are
    public for a compiled loop that must quantize the same way."""

    def __init__(self, spec: IoSpec):
        self.spec = spec
        self.counts_per_rad = [c / (2.0 * math.pi) for c in spec.counts_per_rev]
        self.words_per_rad_s = 1.0 / spec.rate_lsb_rad_s
        self.rate_word_max = (1 << (spec.rate_bits - 1)) - 1
        self.rate_word_min = -(1 << (spec.rate_bits - 1))

    def read(self, x) -> tuple[list[int], list[int]]:
        return self.counts(x), self.rates(x)

    def counts(self, x) -> list[int]:
        """The four encoder counts (a board without rate sensors reads only these)."""
        floor, k = math.floor, self.counts_per_rad
        return [floor(x[0] * k[0]), floor(x[2] * k[1]), floor(x[4] * k[2]), floor(x[6] * k[3])]

    def rates(self, x) -> list[int]:
        lo, hi, s = self.rate_word_min, self.rate_word_max, self.words_per_rad_s
        rates = []
        for i in VELOCITY_INDEX:
            r = round(x[i] * s)
            rates.append(hi if r > hi else lo if r < lo else r)
        return rates


class CurrentDriver:
    """DAC codes [2] -> motor currents in A (codes outside the DAC's range,
    ``code_min..code_max``, are an error; ``amps_per_code`` the scaling)."""

    def __init__(self, spec: IoSpec):
        self.spec = spec
        self.amps_per_code = spec.amps_per_code
        self.code_min, self.code_max = -(1 << (spec.dac_bits - 1)), (1 << (spec.dac_bits - 1)) - 1

    def currents(self, codes) -> tuple[float, float]:
        c1, c2 = codes
        if not (self.code_min <= c1 <= self.code_max and self.code_min <= c2 <= self.code_max):
            raise IoSpecError(f"DAC codes {tuple(codes)} outside [{self.code_min}, {self.code_max}] "
                              f"of a {self.spec.dac_bits}-bit DAC")
        return c1 * self.amps_per_code, c2 * self.amps_per_code

    def read_back(self, currents) -> tuple[int, int]:
        """What a driver with current sense reads of its output: the currents
        in DAC codes again (FA_DRIVE)."""
        a = self.amps_per_code
        return int(round(currents[0] / a)), int(round(currents[1] / a))
