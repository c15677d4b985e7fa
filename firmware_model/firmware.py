"""The firmware's controller tick, emulated: raw sensor words in, raw DAC
codes out, in the numeric format the MCU uses (``docs/explanation/fixed-point.md``).

``Firmware(config, gains).tick(counts, rates) -> (code1, code2)`` is one
sample of the STM32 control loop:

1. angle errors from the four encoder counts against the set point;
2. velocities from the rate words (``velocity_source = "sensor"``), or
   estimated from the counts (``"estimate"``: backward difference, then a
   first-order low-pass with cut-off ``velocity_cutoff_hz``);
3. u = -K_LQR (x - x_d) - K_I z with the integrator state z of *this* tick,
   then z += period_s * (theta1 - theta1d, theta2 - theta2d), clamped to
   +/- ``integrator_limit_rad_s`` (anti-windup);
4. u saturated to +/- i_max_a and written as DAC codes (floor).

Formats: ``float64`` (the reference), ``float32`` (Cortex-M4F FPU: every
operation rounds to single), ``q31`` and ``q15`` (integer only, CMSIS-DSP
conventions through :mod:`firmware_model.fixedpoint`). In q31/q15 every state
element is a fraction of one full scale ``2^state_full_scale_log2`` (in rad,
rad/s and rad s alike, default 8), the gains are the gain table's integers
(K = raw 2^(shift - F)), the product is ``arm_mat_vec_mult_q31`` (or _q15) and
``arm_negate`` then ``arm_scale`` turn it into a fraction of I_max, whose
saturation is the current limit. Sensor conversions, the velocity filter and
the integrator run in 32 bits in both fixed-point formats (a q15 integrator
of period_s * e would lose every error below 2^-15 / period_s full scales);
the q15 build truncates them to q15 (``arm_q31_to_q15``) for the product.

The latency from sample to actuation is not the tick's business: the loop
that calls it (``hil.engine.lockstep``) holds the codes for ``latency_ticks``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np

from bus import formats as number_formats
from bus.board import IoSpec
from firmware_model import fixedpoint as fx
from firmware_model.backends import Backend
from firmware_model.errors import FirmwareError
from firmware_model.gains import GainTable

FORMATS = number_formats.NAMES
VELOCITY_SOURCES = ("sensor", "estimate")
MAX_LATENCY_S = 1.0  # a cap in time, not in ticks: 50 ms must be reachable at any period
LINK_STATE = (0, 2)  # the integrated errors: theta1, theta2


def split_latency(latency_ticks: float) -> tuple[int, float]:
    """(m, f) with latency = m + f ticks, f in [0, 1) (f below 1e-9 counts as 0)."""
    m = int(math.floor(latency_ticks + 1e-12))
    f = latency_ticks - m
    return m, (0.0 if f < 1e-9 else f)


JOINT_HISTORY = 128  # commands the joint check remembers (fa_node.h FA_JOINT_HISTORY)
JOINT_Q = 8  # fraction bits of the modelled deflection, in counts
JOINT_K_Q = 24  # fraction bits of the joint check's coefficients


@dataclasses.dataclass(frozen=True)
class JointCheck:
    """The joint check as the node runs it, in integers (docs/reference/faults.md).

    The motor side of each joint is ``J thm'' = kt i - bv thm' - kb d - bs d'``
    with the deflection d = thm - theta; with the rotor's inertia and damping
    left out (J = 0.001 kg m^2: the motor follows its spring within
    microseconds) it is the first-order lag ``bs d' + kb d = kt i`` (bs / kb =
    1.3 s). The node runs it in counts on the currents it commanded, delayed
    by its latency, and pulls it toward the measured deflection with the gain
    ``gain_q24`` (a tick's share, period / joint_check_tau_s). A measured
    deflection further than ``limit_counts`` from the model, on a tick with
    fresh words, is a joint fault: an encoder that jumped or stuck, a current
    driver that does not output what was commanded, a joint that broke.

    Where a joint's two encoders differ in resolution, the finer count is
    divided (rounding down) to the coarser one's counts, which the check then
    works in; that needs one resolution to be a whole multiple of the other
    (16384 and 4096 counts/rev), otherwise the joint is not checked and
    ``unchecked`` says why."""

    limit_counts: tuple[int, int]  # per joint, in the coarser encoder's counts; 0: no check
    decay_q24: int  # 1 - exp(-kb / bs * period)
    input_q24: tuple[int, int]  # decay * kt / kb * amps per code * counts per rad: counts per DAC code
    gain_q24: int
    delay_ticks: int  # the latency's whole ticks
    delay_frac_q8: int  # and its fraction, in 1/256 tick
    divisor: tuple[int, int, int, int] = (1, 1, 1, 1)  # per encoder: its count, divided down to its joint's unit
    unchecked: tuple[str, ...] = ()  # why a joint is not checked, where one is not

    @classmethod
    def of(cls, c: "FirmwareConfig") -> "JointCheck":
        one = 1 << JOINT_K_Q
        decay = 1.0 - math.exp(-c.joint_stiffness_nm_rad / c.joint_damping_nm_s_rad * c.period_s)
        m, f = split_latency(c.latency_ticks)
        frac = min(255, int(round(f * 256)))
        limits, inputs, divisor, unchecked = [], [], [1, 1, 1, 1], []
        for j in range(2):
            cpr_link, cpr_motor = c.io.counts_per_rev[j], c.io.counts_per_rev[j + 2]
            cpr = min(cpr_link, cpr_motor)
            counts_per_code = (c.torque_constant_nm_a / c.joint_stiffness_nm_rad * c.io.amps_per_code
                               * cpr / (2.0 * math.pi))
            k_in = int(round(decay * counts_per_code * one))
            why = None
            if max(cpr_link, cpr_motor) % cpr:
                why = (f"joint {j + 1}: encoders of {cpr_link} and {cpr_motor} counts/rev (one must be a whole "
                       "multiple of the other)")
            elif m + 1 >= JOINT_HISTORY:
                why = f"joint {j + 1}: a latency of {m} ticks is more than the {JOINT_HISTORY - 2} it remembers"
            elif not 0 < k_in < 2 ** 31:
                why = f"joint {j + 1}: {counts_per_code:g} counts of deflection per DAC code cannot be scaled"
            on = c.joint_check_rad > 0 and why is None
            if why is not None and c.joint_check_rad > 0:
                unchecked.append(why)
            if on:
                divisor[j], divisor[j + 2] = cpr_link // cpr, cpr_motor // cpr
            limits.append(max(3, math.ceil(c.joint_check_rad * cpr / (2.0 * math.pi))) if on else 0)
            inputs.append(k_in if on else 0)
        return cls((limits[0], limits[1]), max(1, int(round(decay * one))), (inputs[0], inputs[1]),
                   max(1, min(one, int(round(c.period_s / c.joint_check_tau_s * one)))), min(m, JOINT_HISTORY - 2),
                   frac, tuple(divisor), tuple(unchecked))


class FirmwareConfigError(FirmwareError, ValueError):
    """An impossible firmware setting (names the field)."""

    exit_code = 2


@dataclasses.dataclass(frozen=True)
class FirmwareConfig:
    fmt: str = "q31"
    period_s: float = 0.001
    latency_ticks: float = 1.0
    velocity_source: str = "estimate"
    velocity_cutoff_hz: float = 200.0
    integrator_limit_rad_s: float = 1.5
    state_full_scale_log2: int = 3
    # fault rules of the controller node and the plant's drivers (docs/reference/faults.md)
    hold_ticks: int = 5  # a missing sensor frame's last good words are used for at most this many ticks
    rearm_ticks: int = 10  # the safe state ends after this many consecutive ticks of fresh words
    command_timeout_ticks: int = 20  # the plant sets the currents to zero after this many ticks without a command
    max_speed_rad_s: float = 50.0  # an encoder moving faster is implausible (the paper's runs stay below 5 rad/s)
    # the joint check (docs/reference/faults.md): each joint's deflection, motor count - link count, against a model of
    # the currents commanded; 0 turns it off. The joint data are the firmware's copy of MODEL.md's.
    joint_check_rad: float = 0.015
    joint_check_tau_s: float = 0.1  # the model is pulled toward the measured deflection with this time constant
    joint_stiffness_nm_rad: float = 400.0
    joint_damping_nm_s_rad: float = 520.0
    torque_constant_nm_a: float = 0.8
    # current sense (boards with io.current_sense): a read-back within this many codes of a recent command follows
    # it; this many ticks in a row that follow none is a driver fault
    drive_tolerance_codes: int = 2
    drive_check_ticks: int = 4
    io: IoSpec = dataclasses.field(default_factory=IoSpec)

    def __post_init__(self):
        def bad(field, msg):
            raise FirmwareConfigError(f"{field}: {msg}")

        if self.fmt not in FORMATS:
            bad("format", f"expected one of {FORMATS}, got {self.fmt!r}")
        if not (self.period_s > 0 and math.isfinite(self.period_s)) or self.period_s >= 1.0:
            bad("period_s", f"must be in (0, 1) s, got {self.period_s!r}")
        if not (0.0 <= self.latency_ticks and self.latency_ticks * self.period_s <= MAX_LATENCY_S):
            bad("latency_ticks", f"must be >= 0 and at most {MAX_LATENCY_S:g} s ({MAX_LATENCY_S / self.period_s:g} "
                                 f"ticks at {self.period_s:g} s), got {self.latency_ticks!r}")
        if self.velocity_source not in VELOCITY_SOURCES:
            bad("velocity_source", f"expected one of {VELOCITY_SOURCES}, got {self.velocity_source!r}")
        if not (0.0 < self.velocity_cutoff_hz < 0.5 / self.period_s):
            bad("velocity_cutoff_hz", f"must be in (0, Nyquist = {0.5 / self.period_s:g} Hz), "
                                      f"got {self.velocity_cutoff_hz!r}")
        if not (self.integrator_limit_rad_s > 0 and math.isfinite(self.integrator_limit_rad_s)):
            bad("integrator_limit_rad_s", f"must be > 0, got {self.integrator_limit_rad_s!r}")
        if not (0 <= self.state_full_scale_log2 <= 12):
            bad("state_full_scale_log2", f"must be in [0, 12], got {self.state_full_scale_log2!r}")
        for field in ("hold_ticks", "rearm_ticks", "command_timeout_ticks", "drive_tolerance_codes",
                      "drive_check_ticks"):
            v = getattr(self, field)
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 10_000:
                unit = "codes" if field.endswith("_codes") else "ticks"
                bad(field, f"must be an integer number of {unit} in [0, 10000], got {v!r}")
        if not (self.max_speed_rad_s > 0 and math.isfinite(self.max_speed_rad_s)):
            bad("max_speed_rad_s", f"must be a finite number > 0, got {self.max_speed_rad_s!r}")
        if not (0.0 <= self.joint_check_rad <= 10.0):
            bad("joint_check_rad", f"must be in [0, 10] rad (0: no check), got {self.joint_check_rad!r}")
        for field in ("joint_check_tau_s", "joint_stiffness_nm_rad", "joint_damping_nm_s_rad", "torque_constant_nm_a"):
            v = getattr(self, field)
            if not (isinstance(v, (int, float)) and 0 < v < 1e9):
                bad(field, f"must be a number in (0, 1e9), got {v!r}")
        if self.drive_check_ticks < 1:
            bad("drive_check_ticks", f"must be at least 1, got {self.drive_check_ticks!r}")
        if self.rearm_ticks < 1:
            bad("rearm_ticks", f"must be at least 1, got {self.rearm_ticks!r}")
        if self.fmt in ("q31", "q15") and self.integrator_limit_rad_s >= self.state_full_scale:
            bad("integrator_limit_rad_s", f"{self.integrator_limit_rad_s} must be below the state full scale "
                                          f"{self.state_full_scale} in {self.fmt}")

    @property
    def state_full_scale(self) -> float:
        return float(2 ** self.state_full_scale_log2)

    @property
    def filter_alpha(self) -> float:
        """The first-order filter's gain per tick: 1 - exp(-2 pi f_c T)."""
        return 1.0 - math.exp(-2.0 * math.pi * self.velocity_cutoff_hz * self.period_s)

    @property
    def max_count_steps(self) -> tuple[int, ...]:
        """The largest plausible change of each encoder's count in one tick:
        max_speed_rad_s * period_s in counts, rounded up (fa_fw_config_t's
        max_count_step)."""
        return tuple(min(2 ** 31 - 1, math.ceil(self.max_speed_rad_s * self.period_s * c / (2.0 * math.pi)))
                     for c in self.io.counts_per_rev)

    @property
    def joint_check(self) -> "JointCheck":
        """The joint check's integer constants (fa_fw_config_t's joint_*)."""
        return JointCheck.of(self)

    def replace(self, **kw) -> "FirmwareConfig":
        return dataclasses.replace(self, **kw)

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d["format"] = d.pop("fmt")
        return d

    @classmethod
    def from_json(cls, d: dict) -> "FirmwareConfig":
        """The config of :meth:`to_json`'s output, checked as any other."""
        d = dict(d)
        d["fmt"] = d.pop("format")
        return cls(**{**d, "io": IoSpec(**d.get("io", {}))})


@dataclasses.dataclass
class TickStats:
    """What the emulator sees and the MCU would not tell: peaks and saturations."""

    ticks: int = 0
    peak_acc_frac: float = 0.0  # max |accumulator| / (the value at which the product's output overflows)
    peak_state_frac: float = 0.0  # max |state element| / full scale
    product_overflows: int = 0  # products that wrapped (q31: silent) or saturated (q15) at full scale
    state_saturations: int = 0  # sensor conversions clipped to the full scale
    integrator_clamps: int = 0
    output_saturations: int = 0  # commands clipped at +/- I_max

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


class Firmware(Backend):
    """The emulated controller. ``gains``: a :class:`GainTable` in the config's
    format (a float64 firmware takes any table and applies its decoded gains),
    or, for float64, a 2 x 10 float array K = [K_LQR | K_I]."""

    name = "python"
    has_stats = True

    def __init__(self, config: FirmwareConfig, gains: GainTable | np.ndarray, theta1_rad: float = 0.0,
                 theta2_rad: float = 0.0):
        self.config = config
        if isinstance(gains, GainTable):
            if config.fmt not in (gains.fmt, "float64"):
                raise FirmwareConfigError(f"format: the firmware is {config.fmt} but the gain table is {gains.fmt}")
            self.table = gains
            k = gains.gains
        else:
            if config.fmt != "float64":
                raise FirmwareConfigError(f"format: a {config.fmt} firmware needs a gain table, not a float array")
            self.table = None
            k = np.asarray(gains, dtype=float)
            if k.shape != (2, 10) or not np.all(np.isfinite(k)):
                raise FirmwareConfigError(f"gains: expected a finite 2 x 10 array, got shape {k.shape}")
        self.k = k
        self.stats = TickStats()
        self._build_constants()
        self.set_reference(theta1_rad, theta2_rad)
        self.reset()

    # -- set-up ---------------------------------------------------------------------------------------------
    def _build_constants(self) -> None:
        c, io = self.config, self.config.io
        fs = c.state_full_scale
        lsb = io.angle_lsb_rad
        if c.fmt in ("q31", "q15"):
            self._angle_mul = [fx.multiplier(l / fs * 2.0 ** 31) for l in lsb]
            self._rate_mul = fx.multiplier(io.rate_lsb_rad_s / fs * 2.0 ** 31)
            self._diff_mul = [fx.multiplier(l / c.period_s / fs * 2.0 ** 31) for l in lsb]
            self._alpha = fx.to_q31(c.filter_alpha)
            self._period = fx.to_q31(c.period_s)
            self._z_limit = fx.to_q31(c.integrator_limit_rad_s / fs)
            self._k_rows, self._out_scale, self._shift = self._gain_constants(self.table)
            self._dac_shift = (32 if c.fmt == "q31" else 16) - io.dac_bits
        else:
            f = np.float32 if c.fmt == "float32" else float
            self._f = f
            self._k_rows, _, self._shift = self._gain_constants(self.table if self.table is not None else self.k)
            self._angle_lsb = [f(l) for l in lsb]
            self._rate_lsb = f(io.rate_lsb_rad_s)
            self._diff_lsb = [f(l / c.period_s) for l in lsb]
            self._alpha = f(c.filter_alpha)
            self._period = f(c.period_s)
            self._z_limit = f(c.integrator_limit_rad_s)
            self._i_max = f(io.i_max_a)
            self._dac_per_a = f(2.0 ** (io.dac_bits - 1) / io.i_max_a)
            self._dac_lo, self._dac_hi = -(1 << (io.dac_bits - 1)), (1 << (io.dac_bits - 1)) - 1
            self._zero = f(0.0)

    def _gain_constants(self, gains) -> tuple[list, tuple[int, int] | None, int]:
        """(rows of K as the tick multiplies them, the output scaling, the table's
        shift) of a gain table (or, for float64, a 2 x 10 array)."""
        c, io = self.config, self.config.io
        if c.fmt in ("q31", "q15"):
            factor = 2.0 ** (gains.shift + c.state_full_scale_log2) / io.i_max_a
            try:
                out_scale = (fx.scale_constant_q31 if c.fmt == "q31" else fx.scale_constant_q15)(factor)
            except ValueError as e:
                raise FirmwareConfigError(f"i_max_a: {io.i_max_a:g} A with a table shift of {gains.shift} cannot "
                                          f"be scaled in {c.fmt} ({e})") from None
            return [[int(v) for v in row] for row in gains.raw], out_scale, gains.shift
        f = np.float32 if c.fmt == "float32" else float
        if isinstance(gains, GainTable):
            gains = gains.raw if c.fmt == "float32" else gains.gains
        return [[f(v) for v in row] for row in gains], None, 0

    def set_gains(self, table: GainTable) -> None:
        """Another gain table, from the next tick on; that tick carries the
        integrators over so that the command does not jump
        (:func:`carried_integrators`, docs/explanation/xcp-pages.md)."""
        problem = self.check_gains(table)
        if problem is not None:
            raise FirmwareConfigError(problem)
        self._pending = self._gain_constants(table)

    def check_gains(self, table: GainTable) -> str | None:
        """None if this firmware can run the table from the next tick, else why not."""
        if table.fmt != (self.table.fmt if self.table is not None else table.fmt):
            return f"format {table.fmt}, the firmware runs {self.table.fmt}"
        try:
            self._gain_constants(table)
        except FirmwareConfigError as e:
            return str(e)
        return None

    def state_words(self) -> list[int]:
        """The last tick's state vector as 32-bit words: q31 fractions, or the
        float32 bits of the state (rounded to single in float64)."""
        if self.config.fmt in ("q31", "q15"):
            return [v & 0xFFFFFFFF for v in self.state]
        with np.errstate(over="ignore"):
            return np.asarray(self.state, dtype=np.float32).view(np.uint32).tolist()

    def _switch_gains(self, s: list) -> None:
        """At a tick whose state s is formed, before the product: the pending
        gains, with the integrators carried over (s[8], s[9] and z)."""
        rows, out_scale, shift = self._pending
        self._pending = None
        fixed = self.config.fmt in ("q31", "q15")
        z = carried_integrators(self._k_rows, self._shift, rows, shift, s, self._z_limit, fixed)
        if z is not None:
            if not fixed:
                z = [self._f(v) for v in z]
            s[8], s[9] = z
            self.z = list(z)
        self._k_rows, self._shift = rows, shift
        if fixed:
            self._out_scale = out_scale

    def set_reference(self, theta1_rad: float, theta2_rad: float) -> None:
        """The link set points (the motors' are the same angles)."""
        self.theta_d_rad = (float(theta1_rad), float(theta2_rad))
        ref = (theta1_rad, theta2_rad, theta1_rad, theta2_rad)
        self._ref_rad = [float(r) for r in ref]
        if self.config.fmt in ("q31", "q15"):
            fs = self.config.state_full_scale
            self._ref = [round(r / fs * 2.0 ** 31) for r in ref]
        else:
            self._ref = [self._f(r) for r in ref]

    def reset(self) -> None:
        """Power-on state: integrator and velocity filter at zero, estimator unprimed."""
        zero = 0 if self.config.fmt in ("q31", "q15") else self._zero
        self.z = [zero, zero]
        self.v_filt = [zero] * 4
        self.prev_counts: list[int] | None = None
        self.stats = TickStats()
        self.state = [zero] * 10  # the last tick's state vector, as it was multiplied (read over XCP)
        self._pending = None

    def rearm(self) -> None:
        """Leaving a safe state: estimator unprimed, velocity filters at zero,
        integrators kept (``fa_fw_rearm``)."""
        zero = 0 if self.config.fmt in ("q31", "q15") else self._zero
        self.v_filt = [zero] * 4
        self.prev_counts = None

    def events(self) -> tuple[int, int, int, int]:
        st = self.stats
        return st.output_saturations, st.integrator_clamps, st.state_saturations, st.product_overflows

    # -- the tick -------------------------------------------------------------------------------------------
    def tick(self, counts: Sequence[int], rates: Sequence[int] | None = None) -> tuple[int, int]:
        if self.config.velocity_source == "sensor" and rates is None:
            raise FirmwareConfigError("velocity_source: 'sensor' needs the rate words")
        if self.config.fmt in ("q31", "q15"):
            return self._tick_fixed(counts, rates)
        return self._tick_float(counts, rates)

    def _tick_fixed(self, counts, rates) -> tuple[int, int]:
        st = self.stats
        st.ticks += 1
        s = [0] * 10
        sat = 0
        for j in range(4):
            cm, cs = self._angle_mul[j]
            e = ((counts[j] * cm) >> cs) - self._ref[j]
            if e > fx.Q31_MAX or e < fx.Q31_MIN:
                sat += 1
            s[2 * j] = fx.sat_q31(e)
        if self.config.velocity_source == "sensor":
            cm, cs = self._rate_mul
            for j in range(4):
                v = (rates[j] * cm) >> cs
                if v > fx.Q31_MAX or v < fx.Q31_MIN:
                    sat += 1
                s[2 * j + 1] = fx.sat_q31(v)
        else:
            prev = self.prev_counts if self.prev_counts is not None else counts
            vf = self.v_filt
            for j in range(4):
                cm, cs = self._diff_mul[j]
                raw = fx.mul_shift_sat_q31(fx.sat_q31(counts[j] - prev[j]), cm, cs)
                vf[j] = fx.add_q31(vf[j], fx.mult_q31(self._alpha, fx.sub_q31(raw, vf[j])))
                s[2 * j + 1] = vf[j]
                if raw == fx.Q31_MAX or raw == fx.Q31_MIN or vf[j] == fx.Q31_MAX or vf[j] == fx.Q31_MIN:
                    sat += 1
            self.prev_counts = list(counts)
        s[8], s[9] = self.z
        if self._pending is not None:
            self._switch_gains(s)
        self.state = s
        st.state_saturations += sat
        st.peak_state_frac = max(st.peak_state_frac, max(abs(v) for v in s) / 2.0 ** 31)

        if self.config.fmt == "q31":
            v, exact = fx.mat_vec_q31_exact(self._k_rows, s)
            st.product_overflows += sum(1 for a, b in zip(v, exact) if (b >> 31) != a)
            st.peak_acc_frac = max(st.peak_acc_frac, max(abs(b) for b in exact) / 2.0 ** 62)
            negate, scale, top = fx.negate_q31, fx.scale_q31, fx.Q31_MAX
        else:
            s15 = [fx.q31_to_q15(x) for x in s]
            v, exact = fx.mat_vec_q15_exact(self._k_rows, s15)
            st.product_overflows += sum(1 for a, b in zip(v, exact) if (b >> 15) != a)
            st.peak_acc_frac = max(st.peak_acc_frac, max(abs(b) for b in exact) / 2.0 ** 30)
            negate, scale, top = fx.negate_q15, fx.scale_q15, fx.Q15_MAX
        sf, sh = self._out_scale
        out = []
        for vi in v:
            f = scale(negate(vi), sf, sh)
            if f >= top or f < -top:
                st.output_saturations += 1
            out.append(f >> self._dac_shift)

        # integrator after the product: z of this tick drove this tick's command
        lim = self._z_limit
        for i, j in enumerate(LINK_STATE):
            z = fx.add_q31(self.z[i], fx.mult_q31(s[j], self._period))
            zc = fx.clip_q31(z, -lim, lim)
            if zc != z:
                st.integrator_clamps += 1
            self.z[i] = zc
        return out[0], out[1]

    def _tick_float(self, counts, rates) -> tuple[int, int]:
        f = self._f
        st = self.stats
        st.ticks += 1
        s = [self._zero] * 10
        for j in range(4):
            s[2 * j] = f(counts[j]) * self._angle_lsb[j] - self._ref[j]
        if self.config.velocity_source == "sensor":
            for j in range(4):
                s[2 * j + 1] = f(rates[j]) * self._rate_lsb
        else:
            prev = self.prev_counts if self.prev_counts is not None else counts
            vf = self.v_filt
            for j in range(4):
                raw = f(counts[j] - prev[j]) * self._diff_lsb[j]
                vf[j] = vf[j] + self._alpha * (raw - vf[j])
                s[2 * j + 1] = vf[j]
            self.prev_counts = list(counts)
        s[8], s[9] = self.z
        if self._pending is not None:
            self._switch_gains(s)
        self.state = s
        out = []
        i_max = self._i_max
        for row in self._k_rows:
            acc = self._zero
            for a, b in zip(row, s):
                acc = acc + a * b
            u = -acc
            if u > i_max or u < -i_max:
                st.output_saturations += 1
                u = i_max if u > i_max else -i_max
            code = math.floor(u * self._dac_per_a)
            out.append(self._dac_hi if code > self._dac_hi else self._dac_lo if code < self._dac_lo else code)
        lim = self._z_limit
        for i, j in enumerate(LINK_STATE):
            z = self.z[i] + self._period * s[j]
            if z > lim or z < -lim:
                st.integrator_clamps += 1
                z = lim if z > lim else -lim
            self.z[i] = z
        return out[0], out[1]


def carried_integrators(k_old, shift_old: int, k_new, shift_new: int, s, limit, fixed: bool):
    """The integrator states that make the new gains command what the old ones
    do for the state ``s`` of this tick (docs/explanation/xcp-pages.md): with K = raw 2^shift,
    solve K_new[:, 8:] z = 2^(shift_old - shift_new) K_old s - K_new[:, :8] s[:8]
    by Cramer's rule, every operation in IEEE double in this order (fa_fw.c
    does the same, so that the C tick and the Cortex-M4 give the same bits),
    then clamp to the anti-windup limit and, in fixed point, round half up.
    None where K_new's integrator block is singular: the integrators are kept."""
    scale = 2.0 ** (shift_old - shift_new)
    r = []
    for i in range(2):
        acc = 0.0
        for j in range(10):
            acc = acc + float(k_old[i][j]) * float(s[j])
        acc = acc * scale
        for j in range(8):
            acc = acc - float(k_new[i][j]) * float(s[j])
        r.append(acc)
    a, b = float(k_new[0][8]), float(k_new[0][9])
    c, d = float(k_new[1][8]), float(k_new[1][9])
    det = a * d - b * c
    if det == 0.0:
        return None
    z = [(d * r[0] - b * r[1]) / det, (a * r[1] - c * r[0]) / det]
    lim = float(limit)
    out = []
    for v in z:
        if not math.isfinite(v):
            return None
        v = lim if v > lim else -lim if v < -lim else v
        out.append(math.floor(v + 0.5) if fixed else v)
    return out
