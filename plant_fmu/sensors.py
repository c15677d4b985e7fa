"""The arm's sensors and current drivers: where the plant's real numbers become
the raw words a controller board reads and writes.

The same code serves the lock-step runs (``hil.lockstep``) and the bus runs,
where the plant node puts these words into CAN frames. :class:`IoSpec` is the
hardware's data sheet; the firmware is built against the same numbers.

* Encoders (four: links 1, 2 and motors 1, 2): multi-turn position counters,
  ``counts = floor(theta_rad / (2 pi) * counts_per_rev)`` (an incremental
  encoder changes count on an edge, so the count is the floor).
* Rate sensors (four, optional: the firmware may estimate velocity instead):
  a signed ``rate_bits`` word, ``round(omega_rad_s / rate_lsb_rad_s)``,
  saturated.
* Current drivers (two): a two's-complement DAC code of ``dac_bits`` bits over
  +/- ``i_max_a``: ``current_a = code * i_max_a / 2^(dac_bits - 1)``, code in
  [-2^(dac_bits-1), 2^(dac_bits-1) - 1].
"""

from __future__ import annotations

import dataclasses
import math

#: the state indices of the four angles and four velocities, in encoder order
ANGLE_INDEX = (0, 2, 4, 6)
VELOCITY_INDEX = (1, 3, 5, 7)


class IoSpecError(ValueError):
    """An impossible sensor or actuator setting (names the field)."""


@dataclasses.dataclass(frozen=True)
class IoSpec:
    counts_per_rev: tuple[int, int, int, int] = (16384, 16384, 16384, 16384)  # 14-bit encoders
    rate_lsb_rad_s: float = 0.001
    rate_bits: int = 16
    dac_bits: int = 12
    i_max_a: float = 1500.0  # MODEL.md: the paper's runs are unsaturated at 1500 A

    def __post_init__(self):
        cpr = tuple(int(c) for c in self.counts_per_rev)
        if len(cpr) != 4 or any(c < 4 or c > 1 << 24 for c in cpr):
            raise IoSpecError(f"counts_per_rev: expected 4 values in [4, 2^24], got {self.counts_per_rev!r}")
        object.__setattr__(self, "counts_per_rev", cpr)
        if not (self.rate_lsb_rad_s > 0 and math.isfinite(self.rate_lsb_rad_s)):
            raise IoSpecError(f"rate_lsb_rad_s: must be > 0, got {self.rate_lsb_rad_s!r}")
        if not 8 <= self.rate_bits <= 32:
            raise IoSpecError(f"rate_bits: must be in [8, 32], got {self.rate_bits!r}")
        if not 2 <= self.dac_bits <= 16:
            raise IoSpecError(f"dac_bits: must be in [2, 16], got {self.dac_bits!r}")
        if not (self.i_max_a > 0 and math.isfinite(self.i_max_a)):
            raise IoSpecError(f"i_max_a: must be > 0, got {self.i_max_a!r}")

    @classmethod
    def with_encoder_bits(cls, bits: int, **kw) -> "IoSpec":
        if not 2 <= bits <= 24:
            raise IoSpecError(f"encoder bits: must be in [2, 24], got {bits!r}")
        return cls(counts_per_rev=(1 << bits,) * 4, **kw)

    @property
    def angle_lsb_rad(self) -> tuple[float, ...]:
        return tuple(2.0 * math.pi / c for c in self.counts_per_rev)

    @property
    def amps_per_code(self) -> float:
        return self.i_max_a / (1 << (self.dac_bits - 1))

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


class Sensors:
    """Plant state (8,) -> (encoder counts [4], rate words [4])."""

    def __init__(self, spec: IoSpec):
        self.spec = spec
        self._counts_per_rad = [c / (2.0 * math.pi) for c in spec.counts_per_rev]
        self._per_lsb = 1.0 / spec.rate_lsb_rad_s
        self._rate_max = (1 << (spec.rate_bits - 1)) - 1
        self._rate_min = -(1 << (spec.rate_bits - 1))

    def read(self, x) -> tuple[list[int], list[int]]:
        return self.counts(x), self.rates(x)

    def counts(self, x) -> list[int]:
        """The four encoder counts (a board without rate sensors reads only these)."""
        floor, k = math.floor, self._counts_per_rad
        return [floor(x[0] * k[0]), floor(x[2] * k[1]), floor(x[4] * k[2]), floor(x[6] * k[3])]

    def rates(self, x) -> list[int]:
        lo, hi, s = self._rate_min, self._rate_max, self._per_lsb
        rates = []
        for i in VELOCITY_INDEX:
            r = round(x[i] * s)
            rates.append(hi if r > hi else lo if r < lo else r)
        return rates


class CurrentDriver:
    """DAC codes [2] -> motor currents in A (codes outside the DAC's range are an error)."""

    def __init__(self, spec: IoSpec):
        self.spec = spec
        self._a = spec.amps_per_code
        self._lo, self._hi = -(1 << (spec.dac_bits - 1)), (1 << (spec.dac_bits - 1)) - 1

    def currents(self, codes) -> tuple[float, float]:
        c1, c2 = codes
        if not (self._lo <= c1 <= self._hi and self._lo <= c2 <= self._hi):
            raise IoSpecError(f"DAC codes {tuple(codes)} outside [{self._lo}, {self._hi}] "
                              f"of a {self.spec.dac_bits}-bit DAC")
        return c1 * self._a, c2 * self._a
