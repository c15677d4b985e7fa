"""The board's data sheet: what each raw word a controller board reads or
writes means. Both nodes are built against these numbers (the plant node
turns the arm's state into these words, the firmware turns them back).

* Encoders (four: links 1, 2 and motors 1, 2): multi-turn position counters,
  ``counts = floor(theta_rad / (2 pi) * counts_per_rev)`` (an incremental
  encoder changes count on an edge, so the count is the floor).
* Rate sensors (four, optional: the firmware may estimate velocity instead):
  a signed ``rate_bits`` word, ``round(omega_rad_s / rate_lsb_rad_s)``,
  saturated.
* Current drivers (two): a two's-complement DAC code of ``dac_bits`` bits over
  +/- ``i_max_a``: ``current_a = code * i_max_a / 2^(dac_bits - 1)``, code in
  [-2^(dac_bits-1), 2^(dac_bits-1) - 1]. With ``current_sense`` the drivers
  read their output back, in the same codes (FA_DRIVE).
"""

from __future__ import annotations

import dataclasses
import math

from bus.errors import BusError

#: the state indices of the four angles and four velocities, in encoder order
ANGLE_INDEX = (0, 2, 4, 6)
VELOCITY_INDEX = (1, 3, 5, 7)


class IoSpecError(BusError, ValueError):
    """An impossible sensor or actuator setting (names the field)."""

    exit_code = 2


@dataclasses.dataclass(frozen=True)
class IoSpec:
    counts_per_rev: tuple[int, int, int, int] = (16384, 16384, 16384, 16384)  # 14-bit encoders
    rate_lsb_rad_s: float = 0.001
    rate_bits: int = 16
    dac_bits: int = 12
    i_max_a: float = 1500.0  # MODEL.md: the paper's runs are unsaturated at 1500 A
    current_sense: bool = False  # the drivers read their output back (FA_DRIVE each tick)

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
        if not isinstance(self.current_sense, bool):
            raise IoSpecError(f"current_sense: expected true or false, got {self.current_sense!r}")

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
