"""The plant's end of the command: the same rules on the rig
(:class:`hil.rig.plant.BusLink`) and in lock-step
(:class:`hil.engine.lockstep.FramedController`, :class:`hil.engine.bustime.BusTimedLink`).

* :meth:`CommandReceiver.take` accepts an FA_CMD only with a good CRC and
  length, a DAC code pair inside the driver's range, and an alive counter
  that is not a repeat of the last one (a stale or replayed frame);
* each tick the drivers output the newest accepted command
  (:meth:`CommandReceiver.fresh`) or hold the last one
  (:meth:`CommandReceiver.idle`) for at most ``timeout_ticks`` ticks; then
  the currents go to zero (``zeroed_ticks``; ``timeouts`` counts the times
  it happened) until a valid command comes again.
"""

from __future__ import annotations

from bus import frames as F
from bus.board import IoSpecError

ZERO_CODES = (0, 0)


class CommandReceiver:
    def __init__(self, contract: F.Contract, driver, timeout_ticks: int):
        self.contract, self.driver, self.timeout_ticks = contract, driver, timeout_ticks
        self.cmd_id = contract.frame_id(F.CMD)
        self.reset()

    def reset(self) -> None:
        """Power-on: no command yet, the counts at zero."""
        self.accepted = 0
        self.rejected = 0
        self.zeroed_ticks = 0
        self.timeouts = 0
        self.codes = ZERO_CODES  # what the drivers output now
        self.echo: int | None = None  # the tick that command answers (given to fresh); None: zero output
        self._since = 0
        self._alive = F.AliveCheck()

    def take(self, data: bytes) -> tuple[tuple[int, int], int] | None:
        """An FA_CMD's (codes, echoed tick) if it is valid, else None (counted)."""
        try:
            _, v = self.contract.decode(self.cmd_id, data)
            codes = (v["code1"], v["code2"])
            self.driver.currents(codes)  # the DAC's range
        except (F.FrameError, IoSpecError):
            self.rejected += 1
            return None
        if self._alive.step(v["alive"]) is None:  # a repeat: stale or replayed
            self.rejected += 1
            return None
        self.accepted += 1
        return codes, v["tick"]

    def fresh(self, codes: tuple[int, int], echo: int | None = None) -> tuple[int, int]:
        """A tick with a new valid command (answering tick ``echo``): the drivers output it."""
        self._since = 0
        self.codes = codes
        self.echo = echo
        return codes

    def idle(self) -> tuple[int, int]:
        """A tick without one: hold, or zero after ``timeout_ticks`` ticks."""
        self._since += 1
        if self._since > self.timeout_ticks:
            if self._since == self.timeout_ticks + 1:
                self.timeouts += 1
            self.codes = ZERO_CODES
            self.echo = None
            self.zeroed_ticks += 1
        return self.codes

    def to_json(self) -> dict:
        return {"commands_received": self.accepted, "commands_rejected": self.rejected,
                "ticks_at_zero_current": self.zeroed_ticks, "command_timeouts": self.timeouts}
