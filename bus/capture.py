"""Capturing the bus: python-can's own writers (the file suffix picks the
writer: ``.log`` candump format, ``.asc``, ``.blf``) and a CSV decoded
through the DBC, all fed from one receive loop; and reading a capture back
to measure what happened on the bus (frames per ID, lost and rejected frames,
sensor-to-command latency, bus load from each frame's exact bit length).
"""

from __future__ import annotations

import csv
import pathlib

import numpy as np

from bus import frames as F

FORMATS = ("log", "asc", "blf", "csv")


class DecodedCsvWriter:
    """A python-can listener that writes one row per frame: time, ID, name,
    DLC, data, whether its CRC holds, and every signal of the DBC as a column
    ``FRAME.signal`` (empty where the row is another frame)."""

    def __init__(self, path: pathlib.Path, contract: F.Contract):
        self.contract = contract
        self.columns = [f"{s.name}.{sig}" for s in contract.specs.values() for sig in ("alive", *s.signals)]
        self._index = {c: i for i, c in enumerate(self.columns)}
        self.file = open(path, "w", newline="")
        self._w = csv.writer(self.file)
        self._w.writerow(["timestamp_s", "frame_id", "frame", "dlc", "data", "crc_ok", *self.columns])

    def on_message_received(self, msg) -> None:
        data = bytes(msg.data)
        row = [""] * len(self.columns)
        name, ok = self.contract.name_of(msg.arbitration_id) or "", ""
        if name:
            try:
                _, values = self.contract.decode(msg.arbitration_id, data)
                ok = 1
            except F.FrameError:
                ok, values = 0, {}
            for sig, v in values.items():
                i = self._index.get(f"{name}.{sig}")
                if i is not None:
                    row[i] = v
        self._w.writerow([f"{msg.timestamp:.6f}", f"0x{msg.arbitration_id:03X}", name, len(data), data.hex(), ok,
                          *row])

    def stop(self) -> None:
        self.file.close()


class Capture:
    """Every frame into ``folder/capture.{log,asc,blf,csv}``."""

    def __init__(self, folder: pathlib.Path, contract: F.Contract, formats=FORMATS, stem: str = "capture"):
        import can

        folder = pathlib.Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        self.paths = {fmt: folder / f"{stem}.{fmt}" for fmt in formats}
        self.writers = []
        for fmt, path in self.paths.items():
            self.writers.append(DecodedCsvWriter(path, contract) if fmt == "csv" else can.Logger(str(path)))
        self.frames = 0

    def on_message(self, msg) -> None:
        self.frames += 1
        for w in self.writers:
            w.on_message_received(msg)

    def flush(self) -> None:
        """Flush every writer's file (python-can's writers have no flush of their
        own). The BLF writer keeps frames in an open container until it fills
        and writes the file header (object count, size) only at its close: here
        the container is written and the header brought up to date, so a BLF
        file of a capture that is killed reads back up to its last flush."""
        for w in self.writers:
            f = getattr(w, "file", None)
            if f is None or f.closed:
                continue
            if hasattr(w, "_flush") and hasattr(w, "_write_header") and f.seekable():  # can.BLFWriter
                w._flush()
                end = f.tell()
                f.seek(0)
                w._write_header(end)
                f.seek(end)
            f.flush()

    def close(self) -> None:
        for w in self.writers:
            w.stop()


def read(path: pathlib.Path):
    """The frames of a capture file (any suffix python-can reads), in order."""
    import can

    return list(can.LogReader(str(path)))


def analyse(messages, contract: F.Contract, bitrate: int) -> dict:
    """What the bus carried: frames per ID, alive-counter gaps (lost) and CRC
    failures (rejected), the latency from each FA_SYNC to the FA_CMD that
    echoes its tick, and the bus load from the frames' exact bit lengths over
    the ticking span (first to last FA_SYNC, plus one mean tick), or over the
    whole capture where it has no FA_SYNC."""
    per = {}
    alive = {}
    sync_s = {}
    latency = []
    stamped = []  # (timestamp, bits)
    sync_t = []
    for msg in messages:
        if msg.is_error_frame or msg.is_remote_frame:
            continue
        data = bytes(msg.data)
        stamped.append((msg.timestamp, F.frame_bits(msg.arbitration_id, data)))
        name = contract.name_of(msg.arbitration_id) or f"0x{msg.arbitration_id:03X}"
        e = per.setdefault(name, {"frames": 0, "bad_crc": 0, "lost": 0})
        e["frames"] += 1
        try:
            _, v = contract.decode(msg.arbitration_id, data)
        except F.FrameError:
            e["bad_crc"] += 1
            continue
        last = alive.get(name)
        if last is not None:
            e["lost"] += (v["alive"] - last - 1) & 0xF
        alive[name] = v["alive"]
        if name == F.SYNC:
            sync_s[v["tick"]] = msg.timestamp
            sync_t.append(msg.timestamp)
        elif name == F.CMD and v["tick"] in sync_s:
            latency.append(msg.timestamp - sync_s.pop(v["tick"]))
            if len(sync_s) > 1024:
                sync_s.clear()
    if len(sync_t) >= 2:
        tick_s = (sync_t[-1] - sync_t[0]) / (len(sync_t) - 1)
        lo, hi = sync_t[0] - tick_s / 2, sync_t[-1] + tick_s / 2
    elif len(stamped) >= 2:
        lo, hi = stamped[0][0], stamped[-1][0]
    else:
        lo = hi = 0.0
    span = hi - lo
    bits = sum(b for t, b in stamped if lo <= t <= hi)
    lat = np.array(latency) * 1e6
    return {"frames": per, "frames_total": sum(e["frames"] for e in per.values()),
            "bits": sum(b for _, b in stamped), "span_s": span if span > 0 else None,
            "bus_load_percent": (100.0 * bits / span / bitrate) if span > 0 else None,
            "latency_us": percentiles(lat), "commands_matched": int(lat.size)}


def percentiles(values_us: np.ndarray) -> dict:
    if values_us.size == 0:
        return {"p50": None, "p99": None, "p99.9": None, "max": None, "n": 0}
    p = np.percentile(values_us, [50, 99, 99.9])
    return {"p50": float(p[0]), "p99": float(p[1]), "p99.9": float(p[2]), "max": float(values_us.max()),
            "n": int(values_us.size)}
