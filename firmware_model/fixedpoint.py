"""Fixed-point primitives with CMSIS-DSP semantics, on Python ints.

Each function takes and returns plain ``int`` values that stand for
``q31_t`` (range [-2^31, 2^31 - 1], value q * 2^-31) or ``q15_t`` (range
[-2^15, 2^15 - 1], value q * 2^-15), and gives, bit for bit, what the CMSIS-DSP
function of the same name gives for one element (``tests/test_fixedpoint.py``
checks this against the ``cmsisdsp`` package, random and saturating inputs).
Python's ``>>`` on negative ints is an arithmetic shift (floor), as on a
Cortex-M.

Scaling and overflow behaviour, per function:

========================  ===========================================================
``add_q31(a, b)``         a + b, saturated to q31 (``__QADD``)
``sub_q31(a, b)``         a - b, saturated (``__QSUB``)
``negate_q31(a)``         -a, saturated: -(-2^31) gives 2^31 - 1
``mult_q31(a, b)``        (a * b) >> 32 in 64 bits (truncation), saturated to 2.30,
                          then << 1: the result has its LSB clear; (-1)(-1) gives
                          0x7FFFFFFE
``scale_q31(a, f, s)``    ((a * f) >> 32) << (s + 1), saturated on the left shift;
                          for s + 1 < 0 an arithmetic right shift. Effective
                          factor f * 2^(s - 31).
``clip_q31(a, lo, hi)``   min(max(a, lo), hi)
``mat_vec_mult_q31``      each row: a 64-bit accumulator of the exact products
                          (2.62 format, one guard bit, no saturation: it wraps),
                          then ``(q31_t)(acc >> 31)``, which truncates and wraps
                          to 32 bits. Overflow is silent: keep
                          sum_j |A_ij| |x_j| < 1 (``hil validate-gains`` check 3).
``q31_to_q15(a)``         a >> 16 (truncation)
``add_q15``/``sub_q15``   saturated to q15
``negate_q15``            saturated: -(-2^15) gives 2^15 - 1
``mult_q15(a, b)``        (a * b) >> 15 (truncation), saturated to q15
``scale_q15(a, f, s)``    (a * f) >> (15 - s) (truncation), saturated to q15
``mat_vec_mult_q15``      each row: a 64-bit accumulator of the products (34.30),
                          then ``(acc >> 15)`` saturated to q15
``q15_to_q31(a)``         a << 16 (exact)
========================  ===========================================================

Two helpers are not CMSIS-DSP functions but the usual firmware idioms around
it, with the same conventions (``clip_q63_to_q31`` and a 64-bit product):

``mul_shift_sat_q31(n, c, s)``  sat_q31((n * c) >> s): an integer (encoder
                                counts, a rate word) times a constant c * 2^-s,
                                floored, saturated.
``wrap_q63(a)``                  two's-complement wrap to 64 bits.
"""

from __future__ import annotations

Q31_MAX = (1 << 31) - 1
Q31_MIN = -(1 << 31)
Q15_MAX = (1 << 15) - 1
Q15_MIN = -(1 << 15)
_Q63_SPAN = 1 << 64
_Q63_HALF = 1 << 63


def sat_q31(a: int) -> int:
    return Q31_MAX if a > Q31_MAX else Q31_MIN if a < Q31_MIN else a


def sat_q15(a: int) -> int:
    return Q15_MAX if a > Q15_MAX else Q15_MIN if a < Q15_MIN else a


def wrap_q63(a: int) -> int:
    return ((a + _Q63_HALF) % _Q63_SPAN) - _Q63_HALF


def wrap_q31(a: int) -> int:
    return ((a + (1 << 31)) & 0xFFFFFFFF) - (1 << 31)


# -- q31 --------------------------------------------------------------------------------------------------
def add_q31(a: int, b: int) -> int:
    return sat_q31(a + b)


def sub_q31(a: int, b: int) -> int:
    return sat_q31(a - b)


def negate_q31(a: int) -> int:
    return Q31_MAX if a == Q31_MIN else -a


def mult_q31(a: int, b: int) -> int:
    p = (a * b) >> 32
    p = (1 << 30) - 1 if p > (1 << 30) - 1 else -(1 << 30) if p < -(1 << 30) else p
    return p << 1


def scale_q31(a: int, scale_fract: int, shift: int) -> int:
    k = shift + 1
    p = (a * scale_fract) >> 32
    if k >= 0:
        return sat_q31(p << k)
    return p >> -k


def clip_q31(a: int, low: int, high: int) -> int:
    return low if a < low else high if a > high else a


def mat_vec_mult_q31(rows, x) -> list[int]:
    """``arm_mat_vec_mult_q31`` for a matrix given as a sequence of rows."""
    return mat_vec_q31_exact(rows, x)[0]


def mat_vec_q31_exact(rows, x) -> tuple[list[int], list[int]]:
    """(``arm_mat_vec_mult_q31`` output, the exact sums before any wrap): the
    emulator's view of what the MCU computes and of what it should have."""
    out, exact = [], []
    for row in rows:
        acc = 0
        for a, b in zip(row, x):
            acc += a * b
        exact.append(acc)
        out.append(wrap_q31(wrap_q63(acc) >> 31))
    return out, exact


def q31_to_q15(a: int) -> int:
    return a >> 16


def mul_shift_sat_q31(n: int, c: int, s: int) -> int:
    return sat_q31((n * c) >> s)


# -- q15 --------------------------------------------------------------------------------------------------
def add_q15(a: int, b: int) -> int:
    return sat_q15(a + b)


def sub_q15(a: int, b: int) -> int:
    return sat_q15(a - b)


def negate_q15(a: int) -> int:
    return Q15_MAX if a == Q15_MIN else -a


def mult_q15(a: int, b: int) -> int:
    return sat_q15((a * b) >> 15)


def scale_q15(a: int, scale_fract: int, shift: int) -> int:
    return sat_q15((a * scale_fract) >> (15 - shift))


def clip_q15(a: int, low: int, high: int) -> int:
    return low if a < low else high if a > high else a


def mat_vec_mult_q15(rows, x) -> list[int]:
    """``arm_mat_vec_mult_q15`` for a matrix given as a sequence of rows."""
    return mat_vec_q15_exact(rows, x)[0]


def mat_vec_q15_exact(rows, x) -> tuple[list[int], list[int]]:
    """(``arm_mat_vec_mult_q15`` output, the exact sums)."""
    out, exact = [], []
    for row in rows:
        acc = 0
        for a, b in zip(row, x):
            acc += a * b
        exact.append(acc)
        out.append(sat_q15(wrap_q63(acc) >> 15))
    return out, exact


def q15_to_q31(a: int) -> int:
    return a << 16


# -- constants --------------------------------------------------------------------------------------------
def to_q31(value: float) -> int:
    """round(value * 2^31), ties to even, saturated: how the tick's constants are made (not
    ``arm_float_to_q31``, which truncates in the cmsisdsp build: tests/test_fixedpoint.py)."""
    return sat_q31(int(round(value * 2.0 ** 31)))


def to_q15(value: float) -> int:
    """round(value * 2^15), ties to even, saturated (as :func:`to_q31`)."""
    return sat_q15(int(round(value * 2.0 ** 15)))


def multiplier(factor: float, bits: int = 30) -> tuple[int, int]:
    """(c, s) with c * 2^-s == factor to ``bits`` significant bits, c < 2^31, s >= 0:
    the constant of :func:`mul_shift_sat_q31`."""
    if not factor > 0:
        raise ValueError(f"multiplier: factor must be > 0, got {factor}")
    s = 0
    while factor * 2.0 ** (s + 1) < 2.0 ** bits and s < 62:
        s += 1
    c = int(round(factor * 2.0 ** s))
    if c >= 1 << 31:
        raise ValueError(f"multiplier: factor {factor} too large for a 31-bit constant")
    return c, s


def scale_constant_q31(factor: float) -> tuple[int, int]:
    """(scale_fract, shift) for :func:`scale_q31` giving ``factor`` (>0):
    factor = scale_fract * 2^(shift - 31), 0.5 <= scale_fract * 2^-31 < 1."""
    if not factor > 0:
        raise ValueError(f"scale factor must be > 0, got {factor}")
    shift = 0
    while factor / 2.0 ** shift >= 1.0:
        shift += 1
    while factor / 2.0 ** shift < 0.5:
        shift -= 1
    if not -128 <= shift <= 127:
        raise ValueError(f"scale factor {factor:g} needs a shift of {shift}, outside arm_scale's int8 range")
    return min(Q31_MAX, int(round(factor / 2.0 ** shift * 2.0 ** 31))), shift


def scale_constant_q15(factor: float) -> tuple[int, int]:
    """(scale_fract, shift) for :func:`scale_q15`: factor = scale_fract * 2^(shift - 15)."""
    if not factor > 0:
        raise ValueError(f"scale factor must be > 0, got {factor}")
    shift = 0
    while factor / 2.0 ** shift >= 1.0:
        shift += 1
    while factor / 2.0 ** shift < 0.5:
        shift -= 1
    if not -128 <= shift <= 127:
        raise ValueError(f"scale factor {factor:g} needs a shift of {shift}, outside arm_scale's int8 range")
    if shift > 15:
        raise ValueError(f"scale factor {factor} needs a shift > 15, beyond scale_q15")
    return min(Q15_MAX, int(round(factor / 2.0 ** shift * 2.0 ** 15))), shift
