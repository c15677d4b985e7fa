"""Every firmware and board setting's default, written once, importable
without the numerical stack (the command line builds its parser from it,
and ``hil --help`` loads no numpy). They are the firmware model's own
(``FirmwareConfig``, ``IoSpec``), which a test holds them to; None where
the default is derived from other settings (:mod:`hil.settings.builder`)."""

#: the number format and the sample period without a gain table to take them from (hil.engine.spec.settle)
DEFAULT_FORMAT = "q31"
DEFAULT_PERIOD_S = 0.001
#: setting -> default (None: derived)
DEFAULTS = {
    "format": None,  # the gain table's, else q31
    "period_s": None,  # the gain table's, else 1 ms
    "latency_ticks": 1.0,
    "velocity_source": "estimate",
    "velocity_cutoff_hz": None,  # 200 Hz, or a fifth of the sample rate where that is lower
    "integrator_limit_rad_s": 1.5,
    "state_full_scale_log2": 3,
    "hold_ticks": 5,
    "rearm_ticks": 10,
    "command_timeout_ticks": 20,
    "max_speed_rad_s": 50.0,
    "joint_check_rad": 0.015,
    "drive_check_ticks": 4,
    "encoder_bits": 14,
    "counts_per_rev": None,  # 2^encoder_bits, all four encoders
    "dac_bits": 12,
    "i_max_a": 1500.0,
    "rate_lsb_rad_s": 0.001,
    "current_sense": False,
    "clock_mhz": 168.0,  # an STM32F407's core clock (latency_ticks = "auto")
    "wait_states": None,  # an STM32F4's at the clock (5 at 168 MHz)
}
NAMES = tuple(DEFAULTS)
#: the velocity cut-off where the sample rate allows it (FirmwareConfig's default) ...
CUTOFF_DEFAULT_HZ = 200.0
#: ... else this share of the sample rate (0.4 of Nyquist)
CUTOFF_SAMPLE_RATE_SHARE = 0.2
#: what the help says of each derived default
DERIVED = {
    "format": "the gain table's, else q31",
    "period_s": "the gain table's, else 1 ms",
    "velocity_cutoff_hz": f"{CUTOFF_DEFAULT_HZ:g} Hz, or a fifth of the sample rate where that is lower",
    "counts_per_rev": "2^encoder_bits",
    "wait_states": "an STM32F4's at the clock, 5 at 168 MHz",
}
