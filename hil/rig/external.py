"""A controller on the bus as a back-end: lock-step against a real board (or
a `hil controller` process) through real frames, without a clock.

``BusBackend.tick(counts, rates)`` sends tick k's frames (encoders, rates,
FA_SYNC) and waits for the FA_CMD that echoes tick k; everything that takes a
back-end (``hil.engine.lockstep.run_firmware_loop``, the validation, the sweeps)
takes a board this way. The board keeps its own set points and state: it is
configured, not set up, from here.
"""

from __future__ import annotations

import time

from bus import frames as F
from firmware_model.backends import Backend
from hil.errors import HilError


class NoAnswer(HilError, RuntimeError):
    """The controller on the bus did not answer a tick in time (names the tick)."""

    exit_code = 1
    label = "board"


class BusBackend(Backend):
    name = "bus"
    in_process = False
    reads_drive = True

    def __init__(self, bus, contract: F.Contract | None = None, with_rates: bool = False, timeout_s: float = 1.0):
        import can

        self.bus, self.contract = bus, contract or F.Contract()
        self.with_rates, self.timeout_s = with_rates, timeout_s
        self._message = can.Message
        self._cmd_id = self.contract.frame_id(F.CMD)
        self.k = 0
        self.round_trip_s: list[float] = []

    def set_reference(self, theta1_rad: float, theta2_rad: float) -> None:
        """The board's set points are its configuration's (``fa_fw_config.h``)."""

    def reset(self) -> None:
        self.k = 0
        self.round_trip_s.clear()

    def tick(self, counts, rates=None, drive=None) -> tuple[int, int]:
        t0 = time.perf_counter()
        for fid, data in F.tick_frames(self.contract, self.k, counts, rates if self.with_rates else None, drive):
            self.bus.send(self._message(arbitration_id=fid, data=data, is_extended_id=False))
        want = self.k & 0xFFFF
        end = time.time() + self.timeout_s
        while (left := end - time.time()) > 0:
            m = self.bus.recv(left)
            if m is None or m.arbitration_id != self._cmd_id:
                continue
            try:
                v = self.contract.decode(m.arbitration_id, bytes(m.data))[1]
            except F.FrameError:
                continue
            if v["tick"] == want:
                self.k += 1
                self.round_trip_s.append(time.perf_counter() - t0)
                return v["code1"], v["code2"]
        raise NoAnswer(f"tick {self.k}: no FA_CMD within {self.timeout_s:g} s")
