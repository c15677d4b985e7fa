"""The one builder from settings to a firmware configuration, its gains and
a run spec. Settings are a mapping by name (:data:`NAMES`); what is not
given takes its default, written once (:data:`hil.settings.defaults.DEFAULTS`,
the firmware model's own) or derived from what was given:

* the number format and the sample period: the gain table's, else q31 at
  1 ms (:func:`hil.engine.spec.settle`);
* the velocity estimator's cut-off: 200 Hz, or a fifth of the sample rate
  where that is lower (:func:`cutoff_default_hz`: 40 Hz at 5 ms), so that a
  longer period never meets a cut-off above its Nyquist frequency;
* ``latency_ticks = "auto"``: the worst tick of the Cortex-M4 build at
  ``clock_mhz`` (:func:`hil.analysis.budget.auto_latency_ticks`);
* the gains: the table converted to the format, else the paper's appendix
  gains, quantized unless float64 (:func:`hil.design.paper.firmware_gains`).

The command line, sweep files and suite files all produce settings and call
:func:`firmware_config` (and :func:`run_table` for a run spec's table); an impossible setting is a
``ValueError`` that names its field (``FirmwareConfigError``,
``IoSpecError``), which each caller turns into its option or file key."""

from __future__ import annotations

import dataclasses
from typing import Mapping

from bus.board import IoSpec
from firmware_model.firmware import FirmwareConfig
from hil.engine.spec import settle
from hil.settings.defaults import CUTOFF_DEFAULT_HZ, CUTOFF_SAMPLE_RATE_SHARE, DEFAULTS, NAMES


def cutoff_default_hz(period_s: float) -> float:
    """The velocity estimator's cut-off where none is given: 200 Hz, or a
    fifth of the sample rate (0.4 of Nyquist) where that is lower."""
    return min(CUTOFF_DEFAULT_HZ, CUTOFF_SAMPLE_RATE_SHARE / period_s)


def board(s: Mapping) -> IoSpec:
    """The sensors and actuators of the settings (``counts_per_rev``: one
    number for all four encoders, or four; else ``encoder_bits``)."""
    get = lambda k: s[k] if s.get(k) is not None else DEFAULTS[k]
    kw = dict(dac_bits=get("dac_bits"), i_max_a=get("i_max_a"), rate_lsb_rad_s=get("rate_lsb_rad_s"),
              current_sense=get("current_sense"))
    cpr = s.get("counts_per_rev")
    if cpr is not None:
        return IoSpec(counts_per_rev=(cpr,) * 4 if isinstance(cpr, int) else tuple(cpr), **kw)
    return IoSpec.with_encoder_bits(get("encoder_bits"), **kw)


def firmware_config(s: Mapping, table=None, scenario=None) -> FirmwareConfig:
    """The FirmwareConfig of the settings ``s``, defaults and derived defaults
    applied; ``table`` (or None: the paper's gains) gives the format and
    period where the settings do not, and with ``scenario`` the measured
    latency of ``latency_ticks = "auto"``."""
    unknown = sorted(set(s) - set(NAMES))
    if unknown:
        raise ValueError(f"{unknown[0]}: not a firmware setting (settings: {', '.join(NAMES)})")
    get = lambda k: s[k] if s.get(k) is not None else DEFAULTS[k]
    fmt, period_s = settle(table, s.get("format"), s.get("period_s"))
    if not (isinstance(period_s, (int, float)) and period_s > 0):
        raise ValueError(f"period_s: must be > 0, got {period_s!r}")
    cutoff = s.get("velocity_cutoff_hz")
    latency = get("latency_ticks")
    auto = latency == "auto"
    cfg = FirmwareConfig(fmt=fmt, period_s=period_s, latency_ticks=1.0 if auto else latency,
                         velocity_source=get("velocity_source"),
                         velocity_cutoff_hz=cutoff if cutoff is not None else cutoff_default_hz(period_s),
                         integrator_limit_rad_s=get("integrator_limit_rad_s"),
                         state_full_scale_log2=get("state_full_scale_log2"), hold_ticks=get("hold_ticks"),
                         rearm_ticks=get("rearm_ticks"), command_timeout_ticks=get("command_timeout_ticks"),
                         max_speed_rad_s=get("max_speed_rad_s"), joint_check_rad=get("joint_check_rad"),
                         drive_check_ticks=get("drive_check_ticks"), io=board(s))
    if auto:
        cfg = dataclasses.replace(cfg, latency_ticks=auto_latency_ticks(s, cfg, table, scenario))
    return cfg


def auto_latency_ticks(s: Mapping, cfg: FirmwareConfig, table, scenario) -> float:
    """The worst tick of the Cortex-M4 build at the settings' clock and wait
    states, in ticks of ``cfg.period_s`` (the vibration scenario where none is given)."""
    from firmware_model import cortex_m4 as M
    from hil.analysis import budget
    from hil.engine import scenario as S

    clock_mhz = s.get("clock_mhz") if s.get("clock_mhz") is not None else DEFAULTS["clock_mhz"]
    if isinstance(clock_mhz, bool) or not isinstance(clock_mhz, (int, float)) or not 1 <= clock_mhz <= 1000:
        raise ValueError(f"clock_mhz: expected 1 to 1000 MHz, got {clock_mhz!r}")
    try:
        M.CycleModel(clock_hz=clock_mhz * 1e6, wait_states=s.get("wait_states"))
    except ValueError as e:
        raise ValueError(f"clock_mhz: {e}") from None
    return budget.auto_latency_ticks(table, cfg, scenario or S.load("vibration"), clock_mhz * 1e6,
                                     s.get("wait_states"))


def run_table(table, cfg: FirmwareConfig):
    """The table a run spec holds: the given one at the config's period, or
    the paper's quantized to the format (None for the float64 paper gains)."""
    from hil.design import paper

    if table is None:
        return None if cfg.fmt == "float64" else paper.paper_table(cfg.fmt, cfg.period_s)
    if table.period_s != cfg.period_s:
        return dataclasses.replace(table, period_us=int(round(cfg.period_s * 1e6)))
    return table
