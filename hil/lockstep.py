"""Firmware in the loop, in lock-step virtual time: the loop of
:mod:`hil.loop` with the board's sensors as the sense stage, the firmware
back-end behind a :class:`hil.loop.LockstepLink` (the latency, fractions
exact) and the current drivers at its plant end.

No wall clock is involved: the result is the same on any machine.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np

from firmware_model.backends import Backend
from firmware_model.firmware import FirmwareConfig
from hil import loop
from hil.scenario import Run, Scenario
from plant_fmu.reference import Params
from plant_fmu.sensors import CurrentDriver, Sensors


@dataclasses.dataclass
class LoopRun:
    run: Run
    codes: np.ndarray  # (N, 2) DAC codes written at t_k
    counts: np.ndarray  # (N, 4) encoder counts read at t_k
    rates: np.ndarray | None  # (N, 4) rate words, None when the firmware estimates velocities
    diverged_at_s: float | None
    backend: str

    @property
    def completed(self) -> bool:
        return self.diverged_at_s is None


class FramedController(Backend):
    """A controller node behind the rig's frames, in lock-step: each tick's
    words become the plant's tick frames (:func:`bus.frames.tick_frames`),
    the node (:class:`firmware_model.node.ControllerNode`, or the C node)
    answers with FA_CMD, and its codes are decoded as the plant node decodes
    them. What the rig's bus carries, without a clock."""

    def __init__(self, node, contract):
        from bus import frames as F

        self.node, self.contract = node, contract
        self.name = f"{node.name} node"
        self._tick_frames, self._cmd_id = F.tick_frames, contract.frame_id(F.CMD)
        self.k = 0
        self.frames: list[tuple[int, bytes]] = []  # everything the node sent

    def set_reference(self, theta1_rad: float, theta2_rad: float) -> None:
        self.node.set_reference(theta1_rad, theta2_rad)

    def reset(self) -> None:
        self.node.reset()
        self.k = 0
        self.frames.clear()

    def events(self):
        return self.node.events()

    def tick(self, counts, rates=None) -> tuple[int, int]:
        out = []
        for fid, data in self._tick_frames(self.contract, self.k, counts, rates):
            out += self.node.on_frame(fid, data)
        self.k += 1
        self.frames += out
        for fid, data in out:
            if fid == self._cmd_id:
                v = self.contract.decode(fid, data)[1]
                return v["code1"], v["code2"]
        raise RuntimeError(f"tick {self.k - 1}: the node sent no FA_CMD")


def sense_stage(config: FirmwareConfig) -> Callable:
    """The board's sensors as the loop's sense stage: state -> (counts, rates or None)."""
    sensors = Sensors(config.io)
    counts, rates = sensors.counts, sensors.rates
    if config.velocity_source == "sensor":
        return lambda y: (counts(y), rates(y))
    return lambda y: (counts(y), None)


def run_firmware_loop(plant, scenario: Scenario, firmware, config: FirmwareConfig, params: Params | None = None,
                      label: str | None = None, progress: Callable[[float], None] | None = None,
                      n_steps: int | None = None, bitrate: int | None = None) -> LoopRun:
    """Run ``scenario`` with ``firmware`` (a :class:`firmware_model.backends.Backend`,
    or with ``bitrate`` also a controller node) on an open PlantFMU, reset
    here. The loop ticks at the firmware's period (the plant steps at it too)
    for ``n_steps`` ticks, or as many whole ticks as fit in the scenario's
    horizon. Without ``bitrate`` the latency is ``config.latency_ticks``;
    with it, the words and the command cross a CAN bus at that bitrate in
    virtual time (:mod:`hil.bustime`) and the latency is the bus's plus the
    modelled one."""
    params = params or Params(g=scenario.g_mps2)
    firmware.set_reference(scenario.theta1_rad, scenario.theta2_rad)
    firmware.reset()
    driver = CurrentDriver(config.io)
    if bitrate:
        from bus import frames as F
        from firmware_model.node import ControllerNode
        from hil.bustime import BusTimedLink

        contract = F.Contract()
        node = firmware if hasattr(firmware, "on_frame") else ControllerNode(contract, firmware)
        link = BusTimedLink(node, contract, driver.currents, config.period_s, bitrate, config.latency_ticks,
                            config.velocity_source == "sensor")
    else:
        link = loop.LockstepLink(firmware, config.latency_ticks, driver.currents)
    r = loop.run(plant, scenario, sense_stage(config), link, params, period_s=config.period_s, n_steps=n_steps,
                 progress=progress, record_words=True)
    run = Run(label or f"firmware_{config.fmt}", "lqr_ki", "flexible", r.t_s, r.x, r.u_a,
              scenario.desired_state, r.energy, plant.params["kt"])
    n = r.n_ticks
    counts = np.array([w[0] for w in r.words], dtype=np.int64).reshape(-1, 4)
    rates = np.array([w[1] for w in r.words], dtype=np.int64).reshape(-1, 4) \
        if config.velocity_source == "sensor" else None
    codes = np.array(link.commands[:n], dtype=np.int64).reshape(-1, 2)
    lr = LoopRun(run, codes, counts, rates, r.diverged_at_s, getattr(firmware, "name", "?"))
    lr.link = link
    return lr
