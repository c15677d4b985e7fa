"""The fixed-point primitives against the CMSIS-DSP library itself (the
``cmsisdsp`` package), bit for bit, on random and saturating inputs."""

from fractions import Fraction
import math

import numpy as np
import pytest

from firmware_model import fixedpoint as fx

dsp = pytest.importorskip("cmsisdsp", reason="the cmsisdsp package is the oracle (pip install cmsisdsp)")

RNG = np.random.default_rng(20261214)
EDGE31 = [fx.Q31_MIN, fx.Q31_MIN + 1, -(1 << 30), -1, 0, 1, 1 << 30, fx.Q31_MAX - 1, fx.Q31_MAX]
EDGE15 = [fx.Q15_MIN, fx.Q15_MIN + 1, -(1 << 14), -1, 0, 1, 1 << 14, fx.Q15_MAX - 1, fx.Q15_MAX]


def samples31(n=2000):
    """Random q31 values over the whole range, small values, and the edges, paired every way."""
    edge = np.array(EDGE31, dtype=np.int64)
    a = np.concatenate([RNG.integers(fx.Q31_MIN, fx.Q31_MAX, n, endpoint=True),
                        RNG.integers(-5000, 5000, n // 4), np.repeat(edge, edge.size)])
    b = np.concatenate([RNG.integers(fx.Q31_MIN, fx.Q31_MAX, n, endpoint=True),
                        RNG.integers(-5000, 5000, n // 4), np.tile(edge, edge.size)])
    return a.astype(np.int32), b.astype(np.int32)


def samples15(n=2000):
    edge = np.array(EDGE15, dtype=np.int64)
    a = np.concatenate([RNG.integers(fx.Q15_MIN, fx.Q15_MAX, n, endpoint=True), np.repeat(edge, edge.size)])
    b = np.concatenate([RNG.integers(fx.Q15_MIN, fx.Q15_MAX, n, endpoint=True), np.tile(edge, edge.size)])
    return a.astype(np.int16), b.astype(np.int16)


def ours(fn, *arrays):
    return np.array([fn(*(int(v) for v in vals)) for vals in zip(*arrays)], dtype=np.int64)


@pytest.mark.parametrize("name", ["add", "sub", "mult"])
def test_binary_q31(name):
    a, b = samples31()
    expected = getattr(dsp, f"arm_{name}_q31")(a, b).astype(np.int64)
    np.testing.assert_array_equal(ours(getattr(fx, f"{name}_q31"), a, b), expected)


@pytest.mark.parametrize("name", ["add", "sub", "mult"])
def test_binary_q15(name):
    a, b = samples15()
    expected = getattr(dsp, f"arm_{name}_q15")(a, b).astype(np.int64)
    np.testing.assert_array_equal(ours(getattr(fx, f"{name}_q15"), a, b), expected)


def test_unary():
    a, _ = samples31()
    np.testing.assert_array_equal(ours(fx.negate_q31, a), dsp.arm_negate_q31(a))
    np.testing.assert_array_equal(ours(fx.q31_to_q15, a), dsp.arm_q31_to_q15(a))
    a15, _ = samples15()
    np.testing.assert_array_equal(ours(fx.negate_q15, a15), dsp.arm_negate_q15(a15))
    np.testing.assert_array_equal(ours(fx.q15_to_q31, a15), dsp.arm_q15_to_q31(a15))


@pytest.mark.parametrize("shift", [-3, -1, 0, 1, 3, 8])
def test_scale(shift):
    a, _ = samples31(500)
    for fract in (fx.Q31_MAX, 1 << 30, 1466015503, 12345, fx.Q31_MIN):
        expected = dsp.arm_scale_q31(a, fract, shift)
        np.testing.assert_array_equal(ours(lambda v: fx.scale_q31(v, fract, shift), a), expected,
                                      err_msg=f"scale_q31 fract={fract} shift={shift}")
    a15, _ = samples15(500)
    for fract in (fx.Q15_MAX, 1 << 14, 22370, 7, fx.Q15_MIN):
        expected = dsp.arm_scale_q15(a15, fract, shift)
        np.testing.assert_array_equal(ours(lambda v: fx.scale_q15(v, fract, shift), a15), expected,
                                      err_msg=f"scale_q15 fract={fract} shift={shift}")


def test_clip():
    a, _ = samples31()
    np.testing.assert_array_equal(ours(lambda v: fx.clip_q31(v, -(1 << 29), 1 << 28), a),
                                  dsp.arm_clip_q31(a, -(1 << 29), 1 << 28))
    a15, _ = samples15()
    np.testing.assert_array_equal(ours(lambda v: fx.clip_q15(v, -1000, 20000), a15),
                                  dsp.arm_clip_q15(a15, -1000, 20000))


@pytest.mark.parametrize("cols", [3, 10, 11])
def test_mat_vec_q31(cols):
    """Random matrices, and full-scale ones whose accumulator wraps (silent overflow)."""
    for trial in range(60):
        if trial % 3 == 0:
            m = RNG.choice([fx.Q31_MIN, fx.Q31_MAX], size=(2, cols))
            x = RNG.choice([fx.Q31_MIN, fx.Q31_MAX], size=cols)
        else:
            m = RNG.integers(fx.Q31_MIN, fx.Q31_MAX, (2, cols), endpoint=True)
            x = RNG.integers(fx.Q31_MIN, fx.Q31_MAX, cols, endpoint=True)
        m, x = m.astype(np.int32), x.astype(np.int32)
        expected = dsp.arm_mat_vec_mult_q31(m, x)
        got = fx.mat_vec_mult_q31(m.tolist(), x.tolist())
        np.testing.assert_array_equal(got, expected, err_msg=f"trial {trial}")


@pytest.mark.parametrize("cols", [3, 10, 11])
def test_mat_vec_q15(cols):
    for trial in range(60):
        if trial % 3 == 0:
            m = RNG.choice([fx.Q15_MIN, fx.Q15_MAX], size=(2, cols))
            x = RNG.choice([fx.Q15_MIN, fx.Q15_MAX], size=cols)
        else:
            m = RNG.integers(fx.Q15_MIN, fx.Q15_MAX, (2, cols), endpoint=True)
            x = RNG.integers(fx.Q15_MIN, fx.Q15_MAX, cols, endpoint=True)
        m, x = m.astype(np.int16), x.astype(np.int16)
        for row in m:  # see test_mat_vec_q15_host_pair_wrap
            for j in range(0, cols - 1, 2):
                if row[j] == x[j] == row[j + 1] == x[j + 1] == fx.Q15_MIN:
                    row[j + 1] = fx.Q15_MAX
        expected = dsp.arm_mat_vec_mult_q15(m, x)
        got = fx.mat_vec_mult_q15(m.tolist(), x.tolist())
        np.testing.assert_array_equal(got, expected, err_msg=f"trial {trial}")


def test_mat_vec_q15_host_pair_wrap():
    """The one documented difference. CMSIS-DSP sums q15 products in pairs
    (``__SMLALD``). On a Cortex-M4 that instruction accumulates exactly in 64
    bits; the portable C version in CMSIS (used by the host build of the
    ``cmsisdsp`` package) adds the two products in 32 bits first, which wraps
    only when both are (-1) * (-1) = 2^30. We follow the MCU."""
    m = np.array([[fx.Q15_MIN, fx.Q15_MIN, 0, 0]], dtype=np.int16)
    x = np.array([fx.Q15_MIN, fx.Q15_MIN, 0, 0], dtype=np.int16)
    assert dsp.arm_mat_vec_mult_q15(m, x)[0] == fx.Q15_MIN  # 2^31 wrapped to -2^31
    assert fx.mat_vec_mult_q15(m.tolist(), x.tolist()) == [fx.Q15_MAX]  # 2^31 >> 15 saturated


def test_mul_shift_sat_against_exact_fractions():
    """Not a CMSIS function: checked against exact rational arithmetic."""
    for _ in range(3000):
        n = int(RNG.integers(-(1 << 33), 1 << 33))
        c = int(RNG.integers(1, 1 << 31))
        s = int(RNG.integers(0, 40))
        exact = math.floor(Fraction(n * c, 1 << s))
        assert fx.mul_shift_sat_q31(n, c, s) == max(fx.Q31_MIN, min(fx.Q31_MAX, exact))


@pytest.mark.parametrize("factor", [1e-4, 0.3835, 1.0, 5.4613, 12867.96, 1.03e8])
def test_constants(factor):
    c, s = fx.multiplier(factor)
    assert abs(c / 2.0 ** s - factor) <= factor * 2.0 ** -29
    f, sh = fx.scale_constant_q31(factor)
    assert abs(f * 2.0 ** (sh - 31) - factor) <= factor * 2.0 ** -30


def _scale_constant_holds(factor, fract, shift, bits):
    """scale_constant's own definition, in exact arithmetic: factor = fract * 2^(shift - bits) to half an LSB,
    fract normalized to [0.5, 1) of full scale (or the largest code, where rounding would reach 1)."""
    full = 1 << bits
    assert full // 2 <= fract <= full - 1, (factor, fract, shift)
    value = Fraction(fract) * Fraction(2) ** (shift - bits)
    assert abs(value - Fraction(factor)) <= Fraction(2) ** (shift - bits - 1), (factor, fract, shift)


@pytest.mark.parametrize("scale, bits", [(fx.scale_constant_q31, 31), (fx.scale_constant_q15, 15)])
def test_scale_constants_by_their_definition(scale, bits):
    """Exact powers of two (0.5, 1, 2, 2^-20) come out exact, with the shift that puts the fraction at one
    half; random factors over forty decades within half an LSB; bad factors named. A fraction that is
    exact at 2^-1 and off by an LSB at 2^0 is the negative control of the exactness check."""
    for k in (-20, -1, 0, 1, 5, 15) if bits == 15 else (-20, -1, 0, 1, 5, 40):
        if bits == 15 and k >= 15:
            continue
        fract, shift = scale(2.0 ** k)
        assert (fract, shift) == (1 << (bits - 1), k + 1), (k, fract, shift)
    factors = 10.0 ** RNG.uniform(-20, 4 if bits == 15 else 20, 300)
    for f in factors:
        _scale_constant_holds(float(f), *scale(float(f)), bits)
    with pytest.raises(AssertionError):
        _scale_constant_holds(1.0, (1 << bits) - 1, 0, bits)  # 1 - 2^-bits is not 1 within half an LSB
    for bad in (0.0, -1.0, math.nan):
        with pytest.raises(ValueError, match="must be > 0"):
            scale(bad)
    with pytest.raises(ValueError, match="shift"):
        scale(1e-40)
    if bits == 15:
        with pytest.raises(ValueError, match="shift > 15"):
            scale(2.0 ** 15)
    else:
        with pytest.raises(ValueError, match="outside arm_scale's int8 range"):
            scale(1e40)


def test_float_to_q15_by_its_definition():
    """to_q15: the value times 2^15 rounded to nearest (ties to even), saturated, by exact fractions; not
    arm_float_to_q15, which truncates in the cmsisdsp build (the negative control: it differs here)."""
    v = np.concatenate([RNG.uniform(-1.2, 1.2, 3000), (np.arange(-64, 64) + 0.5) / 2.0 ** 15, [0.0, -1.0, 1.0]])
    for x in v:
        exact = round(Fraction(float(x)) * 2 ** 15)
        assert fx.to_q15(float(x)) == max(fx.Q15_MIN, min(fx.Q15_MAX, exact)), x
    inside = v[(v >= -1.0) & (v < 1.0 - 2.0 ** -15)].astype(np.float32)
    assert any(fx.to_q15(float(x)) != int(c) for x, c in zip(inside, dsp.arm_float_to_q15(inside)))


def test_mat_vec_exact_sums_are_the_exact_products():
    """The exact sums beside the q31 and q15 outputs (the accumulator statistic) are the integer dot products."""
    for _ in range(50):
        m = RNG.integers(fx.Q31_MIN, fx.Q31_MAX, (2, 10), endpoint=True).tolist()
        x = RNG.integers(fx.Q31_MIN, fx.Q31_MAX, 10, endpoint=True).tolist()
        assert fx.mat_vec_q31_exact(m, x)[1] == [sum(a * b for a, b in zip(row, x)) for row in m]
        m = RNG.integers(fx.Q15_MIN, fx.Q15_MAX, (2, 10), endpoint=True).tolist()
        x = RNG.integers(fx.Q15_MIN, fx.Q15_MAX, 10, endpoint=True).tolist()
        assert fx.mat_vec_q15_exact(m, x)[1] == [sum(a * b for a, b in zip(row, x)) for row in m]


def test_multiplier_by_its_definition():
    """multiplier(f) = (c, s): c * 2^-s is f rounded to 30 significant bits, c < 2^31, s >= 0: s is the first
    shift at which f * 2^(s+1) reaches 2^30 (c in [2^29, 2^30], exact to half an LSB), stopped at 62 for tiny
    factors and at 0 for large ones; a factor that needs c >= 2^31, or none > 0, is refused by name."""
    factors = [2.0 ** k for k in range(-30, 31)] + [0.75 * 2.0 ** 30, 2.0 ** 31 - 1.0] + \
        [float(f) for f in 10.0 ** RNG.uniform(-9, 9, 300)]
    reached = {"normal": 0, "large": 0}
    for f in factors:
        c, s = fx.multiplier(f)
        assert 0 <= s < 62 and 0 < c < 1 << 31, (f, c, s)
        assert abs(Fraction(c) - Fraction(f) * 2 ** s) <= Fraction(1, 2), (f, c, s)
        assert Fraction(f) * 2 ** (s + 1) >= 2 ** 30, (f, s)  # no shift short of the first that reaches 2^30
        if s > 0:
            assert Fraction(f) * 2 ** s < 2 ** 30 and 1 << 29 <= c <= 1 << 30, (f, c, s)
            reached["normal"] += 1
        else:
            reached["large"] += 1
    assert reached["normal"] > 300 and reached["large"] >= 3, reached
    assert fx.multiplier(1.0) == (1 << 29, 29)
    assert fx.multiplier(0.75 * 2.0 ** 30) == (805306368, 0)
    assert fx.multiplier(2.0 ** -40) == (1 << 22, 62)  # the shift's cap: 22 significant bits, not 30
    assert fx.multiplier(2.0 ** 31 - 1.0) == ((1 << 31) - 1, 0)
    for big in (2.0 ** 31, 2.0 ** 32 - 1.0, 2.0 ** 32):
        with pytest.raises(ValueError, match=r"^multiplier: factor .* too large for a 31-bit constant$"):
            fx.multiplier(big)
    for bad in (0.0, -1.0, math.nan):
        with pytest.raises(ValueError, match=r"^multiplier: factor must be > 0, got "):
            fx.multiplier(bad)


@pytest.mark.parametrize("scale, bits", [(fx.scale_constant_q31, 31), (fx.scale_constant_q15, 15)])
def test_scale_constants_at_the_edges_of_their_shift(scale, bits):
    """arm_scale's shift is an int8: -128 and 127 are taken, -129 and 128 refused as outside it; scale_q15
    takes no shift above 15 (15 is taken), and a shift within int8 but above 15 is refused as that, not as
    outside int8."""
    int8 = "outside arm_scale's int8 range"
    half = 3 << (bits - 2)  # 0.75 of full scale: the fraction of 0.75 * 2^k, exact
    assert scale(0.75 * 2.0 ** -128) == (half, -128)
    with pytest.raises(ValueError, match=int8):
        scale(0.75 * 2.0 ** -129)
    if bits == 31:
        assert scale(0.75 * 2.0 ** 127) == (half, 127)
        with pytest.raises(ValueError, match=int8):
            scale(0.75 * 2.0 ** 128)
    else:
        assert scale(0.75 * 2.0 ** 15) == (half, 15)
        for k in (16, 127):
            with pytest.raises(ValueError, match=r"needs a shift > 15, beyond scale_q15"):
                scale(0.75 * 2.0 ** k)
        with pytest.raises(ValueError, match=int8):
            scale(0.75 * 2.0 ** 128)
