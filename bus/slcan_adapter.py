"""An slcan (Lawicel ASCII) USB-CAN adapter, emulated on a pseudo-terminal
and bridged to a python-can bus: the serial path a CANable-class adapter
takes (python-can's ``slcan`` interface, pyserial), exercised without
hardware.

    python -m bus.slcan_adapter            # prints the pty, bridges to the rig's default bus
    hil controller --interface slcan --channel /dev/pts/N

What it answers, as CANable's slcan firmware does: ``S0``..``S8`` (bitrate),
``O`` (open), ``L`` (listen only), ``C`` (close), ``F`` (status flags), ``V``
and ``N`` (version, serial number) with ``\\r`` for OK and ``\\a`` for an
error; ``tIIILDD..`` and ``TIIIIIIIILDD..`` frames go onto the bus while the
channel is open (not in listen-only mode), and every frame from the bus comes
back in the same notation.
"""

from __future__ import annotations

import os
import pty
import threading
import tty

BITRATES = {"S0": 10_000, "S1": 20_000, "S2": 50_000, "S3": 100_000, "S4": 125_000, "S5": 250_000,
            "S6": 500_000, "S7": 800_000, "S8": 1_000_000}


class SlcanAdapter:
    def __init__(self, bus):
        self.bus = bus
        self._master, self._slave = pty.openpty()
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        self.bitrate: int | None = None
        self.open = False
        self.listen_only = False
        self.to_bus = self.from_bus = self.errors = 0
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._serial_loop, daemon=True),
                         threading.Thread(target=self._bus_loop, daemon=True)]
        self._write_lock = threading.Lock()

    def start(self) -> "SlcanAdapter":
        for t in self._threads:
            t.start()
        return self

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            if t.is_alive():
                t.join(2.0)
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()

    # -- the host's side: commands and frames on the serial line -------------------------------------------
    def _write(self, text: bytes) -> None:
        with self._write_lock:
            os.write(self._master, text)

    def _serial_loop(self) -> None:
        import select

        buf = bytearray()
        while not self._stop.is_set():
            r, _, _ = select.select([self._master], [], [], 0.05)
            if not r:
                continue
            try:
                chunk = os.read(self._master, 4096)
            except OSError:
                return
            buf += chunk
            while b"\r" in buf:
                line, _, rest = bytes(buf).partition(b"\r")
                buf = bytearray(rest)
                self._write(self.command(line.decode("ascii", "replace")))

    def command(self, line: str) -> bytes:
        """The adapter's answer to one command line (without its \\r)."""
        if not line:
            return b"\r"
        op = line[0]
        if line in BITRATES:
            self.bitrate = BITRATES[line]
            return b"\r"
        if op in "OL":
            self.open, self.listen_only = True, op == "L"
            return b"\r"
        if op == "C":
            self.open = False
            return b"\r"
        if op == "F":
            return b"F00\r"
        if op == "V":
            return b"V1013\r"
        if op == "N":
            return b"NFXHL\r"
        if op in "tT" and self.open and not self.listen_only:
            msg = self._parse(line)
            if msg is not None:
                self.bus.send(msg)
                self.to_bus += 1
                return b"\r"
        self.errors += 1
        return b"\a"

    @staticmethod
    def _parse(line: str):
        import can

        try:
            ext = line[0] == "T"
            n_id = 8 if ext else 3
            fid = int(line[1:1 + n_id], 16)
            dlc = int(line[1 + n_id])
            data = bytes.fromhex(line[2 + n_id:2 + n_id + 2 * dlc])
        except (ValueError, IndexError):
            return None
        if len(data) != dlc or dlc > 8:
            return None
        return can.Message(arbitration_id=fid, data=data, is_extended_id=ext)

    # -- the bus's side ------------------------------------------------------------------------------------
    def _bus_loop(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.05)
            if msg is None or not self.open or msg.is_error_frame:
                continue
            data = bytes(msg.data)
            head = f"T{msg.arbitration_id:08X}" if msg.is_extended_id else f"t{msg.arbitration_id:03X}"
            try:
                self._write(f"{head}{len(data)}{data.hex().upper()}\r".encode())
            except OSError:
                return
            self.from_bus += 1


def main() -> None:
    import time

    from bus.transports import BusSpec, open_bus

    bus = open_bus(BusSpec())
    with SlcanAdapter(bus) as adapter:
        print(f"slcan adapter on {adapter.port}, bridged to udp_multicast on this host; Ctrl-C stops it", flush=True)
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
    bus.shutdown()


if __name__ == "__main__":
    main()
