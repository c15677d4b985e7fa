"""The number formats a firmware build can use: one registry that the gain
tables, the emulator and the C reference all read their codes from.

=========  ===========================  =====================  =============
name       ``fa_format_t`` (C, 0..3)    gain-table code        fraction bits
=========  ===========================  =====================  =============
float64    0 (the reference)            none: applies any table's decoded gains
float32    1 (Cortex-M4F FPU)           0                      -
q31        2 (integers only)            1                      31
q15        3 (integers only)            2                      15
=========  ===========================  =====================  =============
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class NumberFormat:
    name: str
    c_code: int  # fa_format_t in firmware_model/c/flexarm_fw.h
    table_code: int | None  # the gain table's format field; None: no table of its own
    fraction_bits: int | None  # q formats: value = raw * 2^-fraction_bits

    @property
    def fixed_point(self) -> bool:
        return self.fraction_bits is not None


REGISTRY: dict[str, NumberFormat] = {f.name: f for f in (
    NumberFormat("float64", 0, None, None),
    NumberFormat("float32", 1, 0, None),
    NumberFormat("q31", 2, 1, 31),
    NumberFormat("q15", 3, 2, 15),
)}

#: every format a firmware can run, reference first
NAMES: tuple[str, ...] = tuple(REGISTRY)
#: the formats a gain table can be stored in
TABLE_NAMES: tuple[str, ...] = tuple(n for n, f in REGISTRY.items() if f.table_code is not None)


def get(name: str) -> NumberFormat:
    try:
        return REGISTRY[name]
    except KeyError:
        raise ValueError(f"format: expected one of {', '.join(NAMES)}, got {name!r}") from None
