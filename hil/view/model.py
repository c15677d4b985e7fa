"""What the view shows, from frames: every frame decoded through the DBC
(:class:`bus.frames.Contract`) into signals with units, counters and a
timeline of the controller's mode and faults. One code path for a live bus
and a recorded capture: :class:`Model` is a listener of both (per-ID counts shared with the capture's
analysis, :class:`bus.capture.FrameCounts`).

Memory is bounded by design: each signal keeps a ring of its last
``capacity`` samples (live; ``recorded``: arrays of all of them), or the
store it is given (a recording's index, :mod:`hil.view.index`, keeps them
on disk); the timeline keeps at most ``MAX_EVENTS`` events. The page gets
min/max per pixel bucket (:func:`buckets`): a one-sample spike at 1 kHz
survives any decimation.
"""

from __future__ import annotations

import dataclasses
import math
import threading

import numpy as np

from bus import frames as F
from bus.board import IoSpec
from bus.capture import FrameCounts, Listener

MAX_EVENTS = 2000
LOAD_BIN_US = 100_000  # bus load per ID over bins of this length: [k, k + 1) bins, in whole microseconds
LOAD_BIN_S = LOAD_BIN_US / 1e6
FAULT_FLAGS = ("joint", "held", "implausible", "rx_error", "sat_output")

# name: (unit, what), in the order the page lists them
SIGNALS = {
    "theta1": ("rad", "link 1 angle (FA_ENC_LINK count1)"),
    "theta2": ("rad", "link 2 angle (FA_ENC_LINK count2)"),
    "theta1_ref": ("rad", "link 1 set point (the scenario's)"),
    "theta2_ref": ("rad", "link 2 set point (the scenario's)"),
    "theta3": ("rad", "motor 1 angle (FA_ENC_MOTOR count3)"),
    "theta4": ("rad", "motor 2 angle (FA_ENC_MOTOR count4)"),
    "code1": ("code", "motor 1 DAC code (FA_CMD)"),
    "code2": ("code", "motor 2 DAC code (FA_CMD)"),
    "i1": ("A", "motor 1 current commanded"),
    "i2": ("A", "motor 2 current commanded"),
    "lateness_ms": ("ms", "FA_SYNC arrival after its tick's slot (the earliest seen sets the slots)"),
    "cmd_age": ("ticks", "FA_SYNC cmd_age: ticks since the command the drivers output (none: zero output)"),
    "load_percent": ("%", "bus load, all frames, their exact bit lengths over 100 ms"),
    "mode": ("", "FA_STATUS mode: 0 init, 1 run, 2 safe, 3 fault"),
}


@dataclasses.dataclass
class Ring:
    """The last ``capacity`` samples (t, value), or all of them (capacity 0)."""

    capacity: int
    t: np.ndarray = None
    v: np.ndarray = None
    n: int = 0  # samples written, ever

    def __post_init__(self):
        size = self.capacity or 4096
        self.t, self.v = np.full(size, np.nan), np.full(size, np.nan)

    def add(self, t: float, v: float) -> None:
        size = len(self.t)
        if self.capacity == 0 and self.n == size:  # a recording: grow
            self.t = np.concatenate([self.t, np.full(size, np.nan)])
            self.v = np.concatenate([self.v, np.full(size, np.nan)])
            size *= 2
        i = self.n % size if self.capacity else self.n
        self.t[i], self.v[i] = t, v
        self.n += 1

    def ordered(self) -> tuple[np.ndarray, np.ndarray]:
        size = len(self.t)
        if self.capacity == 0 or self.n <= size:
            k = min(self.n, size)
            return self.t[:k], self.v[:k]
        i = self.n % size
        return np.concatenate([self.t[i:], self.t[:i]]), np.concatenate([self.v[i:], self.v[:i]])


def buckets(t: np.ndarray, v: np.ndarray, t0: float, t1: float, n: int):
    """(bucket start times, min, max, last) of the samples in [t0, t1] in n
    equal buckets; NaN where a bucket has none. ``t`` ascending."""
    edges = np.linspace(t0, t1, n + 1)
    lo, hi = np.searchsorted(t, t0, "left"), np.searchsorted(t, t1, "right")
    t, v = t[lo:hi], v[lo:hi]
    mn, mx, last = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
    if len(t):
        k = np.clip(np.searchsorted(edges, t, "right") - 1, 0, n - 1)
        ok = ~np.isnan(v)
        if ok.any():
            k, vv = k[ok], v[ok]
            starts = np.flatnonzero(np.r_[True, k[1:] != k[:-1]])
            which = k[starts]
            mn[which] = np.minimum.reduceat(vv, starts)
            mx[which] = np.maximum.reduceat(vv, starts)
            ends = np.r_[starts[1:], len(vv)] - 1
            last[which] = vv[ends]
    return edges[:-1], mn, mx, last


class Model(Listener):
    """Frames in (a python-can listener; ``on_frame(t_s, id, data)``, t_s from the bus's clock);
    signals, counters and the timeline out (:meth:`snapshot`). Thread-safe:
    one writer, any number of readers."""

    def __init__(self, contract: F.Contract | None = None, io: IoSpec | None = None, period_s: float = 0.001,
                 set_points_rad: tuple[float, float] = (0.0, 0.0), window_s: float = 10.0, max_rate_hz: float = 2000.0,
                 recorded: bool = False, bitrate: int = 1_000_000, rings: dict | None = None,
                 data_bitrate: int | None = None):
        # data_bitrate: a bus of CAN FD nodes (bus/flexarm_fd.dbc, hil run --fd), its FD frames' data phase at that
        # rate: FA_TICK stands for the classic tick frames, and every frame counts in the load with its length
        self.contract = contract or F.default_contract(data_bitrate is not None)
        self.data_bitrate = data_bitrate if self.contract.fd else None
        self.io = io or IoSpec()
        self.period_s = period_s
        self.set_points = set_points_rad
        self.window_s = window_s
        self.bitrate = bitrate  # for the bus load
        cap = 0 if recorded else int(window_s * max_rate_hz) + 1
        # each signal's samples: add(t, v), ordered() and n (a recording's index gives stores of its own)
        self.rings = rings if rings is not None else {name: Ring(cap) for name in SIGNALS}
        self.lock = threading.Lock()
        self.t0: float | None = None
        self.t_last = 0.0
        self.frames = 0
        self.counts = FrameCounts(self.contract)  # per ID, bounded by the contract (shared with the capture's analysis)
        self.late_commands = self.zero_output_ticks = 0
        self.events: list[dict] = []
        self.events_dropped = 0
        self.first_fault: dict | None = None
        self.mode: int | None = None
        self.flags: dict[str, int] = {}
        self.heartbeat = {F.HB_PLANT: None, F.HB_CTRL: None}  # (t, state)
        self.hb_lost = {F.HB_PLANT: False, F.HB_CTRL: False}
        self._counts = [None] * 4
        self._slot0: float | None = None  # t - tick * period, the earliest
        self._sync_tick: int | None = None
        self._load_bin, self._load_bits = None, 0
        self._id_bits: dict[str, int] = {}
        self.id_load: dict[str, float] = {}  # per ID, over the last whole bin
        self._ids = {s.frame_id: s.name for s in self.contract.specs.values()}  # the load's keys
        self._xcp_ids = set(self.contract.xcp_ids.values())
        self._ran = False
        self._zero = False  # the drivers output zero (FA_SYNC cmd_age 255)
        self.t_sync0: float | None = None  # the first FA_SYNC: the plant's first tick

    # -- in ---------------------------------------------------------------------------------------------
    def on_message_received(self, msg) -> None:
        """A python-can message (a live bus, or a recording read back)."""
        fd = getattr(msg, "is_fd", False)
        self.on_frame(msg.timestamp, msg.arbitration_id, msg.data, bool(msg.is_extended_id),
                      ("FD+BRS" if getattr(msg, "bitrate_switch", False) else "FD") if fd else "")

    def on_frame(self, t_abs: float, frame_id: int, data: bytes, extended: bool = False, kind: str = "") -> None:
        with self.lock:
            self._on_frame(t_abs, frame_id, bytes(data), extended, kind)

    def _on_frame(self, t_abs, frame_id, data, extended, kind="") -> None:
        if self.t0 is None:
            self.t0 = t_abs
        t = t_abs - self.t0
        self.t_last = max(self.t_last, t)
        self.frames += 1
        self._load(t, frame_id, data, extended, kind)
        # an FD frame is foreign to the classic contract; on an FD bus the contract's own
        decoded = self.counts.count(frame_id, data, extended, "FD" if kind and not self.data_bitrate else "")
        if decoded is None:
            return
        name, v = decoded
        getattr(self, "_" + name.lower(), lambda t, v: None)(t, v)
        self._heartbeats(t)

    def _add(self, name: str, t: float, value: float) -> None:
        self.rings[name].add(t, value)

    def _angles(self, t, v, j, a, b, names):
        for k, key in ((j, a), (j + 1, b)):
            self._counts[k] = F.extend_count(v[key], self._counts[k])
        for k, name in zip((j, j + 1), names):
            self._add(name, t, self._counts[k] * 2 * math.pi / self.io.counts_per_rev[k])

    def _fa_enc_link(self, t, v):
        self._angles(t, v, 0, "count1", "count2", ("theta1", "theta2"))
        self._add("theta1_ref", t, self.set_points[0])
        self._add("theta2_ref", t, self.set_points[1])

    def _fa_enc_motor(self, t, v):
        self._angles(t, v, 2, "count3", "count4", ("theta3", "theta4"))

    def _fa_cmd(self, t, v):
        scale = self.io.i_max_a / (1 << (self.io.dac_bits - 1))
        for k in (1, 2):
            self._add(f"code{k}", t, v[f"code{k}"])
            self._add(f"i{k}", t, v[f"code{k}"] * scale)
        if self._sync_tick is not None and ((self._sync_tick - v["tick"]) & 0xFFFF) > 1:
            self.late_commands += 1  # it answers a tick older than the one before the newest FA_SYNC

    def _fa_sync(self, t, v):
        tick = v["tick"]
        if self._sync_tick is not None:
            tick = self._sync_tick + ((tick - self._sync_tick) & 0xFFFF)
        self._sync_tick = tick
        if self.t_sync0 is None:
            self.t_sync0 = t
        slot = t - tick * self.period_s
        self._slot0 = slot if self._slot0 is None else min(self._slot0, slot)
        self._add("lateness_ms", t, (slot - self._slot0) * 1e3)
        age = v["cmd_age"]
        zero = age == F.CMD_AGE_ZERO
        if zero:
            self.zero_output_ticks += 1
            if self._ran and not self._zero:
                self._event(t, "watchdog", "the drivers output zero (the plant's command timeout)", fault=True)
        elif self._zero and self._ran:
            self._event(t, "watchdog", "the drivers follow the commands again")
        self._zero = zero
        self._add("cmd_age", t, float("nan") if age >= F.CMD_AGE_UNKNOWN else age)

    def _fa_tick(self, t, v):  # CAN FD: the tick's words and FA_SYNC's fields in one frame
        self._fa_enc_link(t, v)
        self._fa_enc_motor(t, v)
        self._fa_sync(t, v)

    def _fa_status(self, t, v):
        mode = v["mode"]
        self._add("mode", t, mode)
        if mode != self.mode:
            self._event(t, "mode", F.MODE_NAMES.get(mode, str(mode)), fault=self._ran and mode != F.MODES["run"])
            self.mode = mode
        if mode == F.MODES["run"]:
            self._ran = True
        for flag in FAULT_FLAGS:
            if v.get(flag) and not self.flags.get(flag):
                self._event(t, "flag", flag, fault=flag != "sat_output")
            self.flags[flag] = v.get(flag, 0)

    def _fa_hb_plant(self, t, v):
        self.heartbeat[F.HB_PLANT] = (t, v["state"])
        self.hb_lost[F.HB_PLANT] = False

    def _fa_hb_ctrl(self, t, v):
        self.heartbeat[F.HB_CTRL] = (t, v["state"])
        self.hb_lost[F.HB_CTRL] = False

    def _heartbeats(self, t) -> None:
        for name, hb in self.heartbeat.items():
            if hb is not None and not self.hb_lost[name] and t - hb[0] > F.HEARTBEAT_TIMEOUT_S:
                self.hb_lost[name] = True
                self._event(t, "heartbeat", f"{name} lost ({t - hb[0]:.2f} s since the last)", fault=True)

    def _event(self, t: float, kind: str, text: str, fault: bool = False) -> None:
        e = {"t": round(t, 6), "kind": kind, "text": text, "fault": fault}
        if fault and self.first_fault is None:
            self.first_fault = e
            e["first"] = True
        if len(self.events) >= MAX_EVENTS:
            self.events_dropped += 1
            return
        self.events.append(e)

    def _load(self, t, frame_id, data, extended, kind="") -> None:
        # the bin in whole microseconds since the first frame (a capture's resolution): a frame on a bin's edge
        # opens the bin it starts, where t // 0.1 would put it before or after by the float's rounding
        b = round(t * 1e6) // LOAD_BIN_US
        if self._load_bin is None:
            self._load_bin = b
        if b != self._load_bin:
            self._add("load_percent", (self._load_bin + 1) * LOAD_BIN_S,
                      100.0 * self._load_bits / (LOAD_BIN_S * self.bitrate))
            self.id_load = {k: round(100.0 * bits / (LOAD_BIN_S * self.bitrate), 3) for k, bits in self._id_bits.items()}
            self._load_bin, self._load_bits, self._id_bits = b, 0, {}
        bits = F.load_bits(frame_id, data, self.bitrate, self.data_bitrate, bool(kind), kind == "FD+BRS", extended)
        if bits is None:  # an FD frame whose data phase's rate is not known here: not in the load
            return
        self._load_bits += bits
        key = self._ids.get(frame_id, "XCP" if frame_id in self._xcp_ids else "other") if not extended else "other"
        self._id_bits[key] = self._id_bits.get(key, 0) + bits

    # -- state ---------------------------------------------------------------------------------------------
    #: what :meth:`state` keeps: every field that a frame changes, apart from the signals' samples (their
    #: store is the caller's: :mod:`hil.view.index`) and the timeline events (kept once, by their count)
    STATE = ("t0", "t_last", "frames", "late_commands", "zero_output_ticks", "events_dropped", "first_fault", "mode",
             "flags", "_counts", "_slot0", "_sync_tick", "_load_bin", "_load_bits", "_id_bits", "id_load",
             "_ran", "_zero", "t_sync0")

    def state(self) -> dict:
        """The model after the frames so far, as JSON types: :meth:`restore` of it and the frames after it give
        the same figures as the frames from the start. The events are their count (``n_events``)."""
        with self.lock:
            c = self.counts
            return {**{k: getattr(self, k) for k in self.STATE},
                    "heartbeat": [[k, v] for k, v in self.heartbeat.items()],
                    "hb_lost": [[k, v] for k, v in self.hb_lost.items()], "n_events": len(self.events),
                    "counts": {"per": c.per, "foreign": c.foreign, "xcp": c.xcp,
                               "alive": {k: [a.last, a.errors] for k, a in c._alive.items()}}}

    def restore(self, state: dict, events: list[dict]) -> None:
        """The model as :meth:`state` left it; ``events``: the timeline from the start (its first
        ``n_events`` are taken)."""
        with self.lock:
            for k in self.STATE:
                setattr(self, k, state[k])
            self.heartbeat = {k: (None if v is None else tuple(v)) for k, v in state["heartbeat"]}
            self.hb_lost = dict(state["hb_lost"])
            self.events = list(events[:state["n_events"]])
            c, saved = self.counts, state["counts"]
            c.per = {k: dict(v) for k, v in saved["per"].items()}
            c.foreign, c.xcp = dict(saved["foreign"]), dict(saved["xcp"])
            c._alive = {}
            for k, (last, errors) in saved["alive"].items():
                a = c._alive[k] = F.AliveCheck()
                a.last, a.errors = last, errors

    # -- out ----------------------------------------------------------------------------------------------
    def snapshot(self, t_end: float | None = None, n_buckets: int = 300, since_event: int = 0) -> dict:
        """The window ending at ``t_end`` (default: the newest frame), as the
        page draws it: per signal min/max per bucket, the values at t_end,
        counters, the timeline events from index ``since_event``."""
        with self.lock:
            t1 = self.t_last if t_end is None else float(t_end)
            t0 = t1 - self.window_s
            out, latest = {}, {}
            for name, ring in self.rings.items():
                t, v = ring.ordered()
                start, mn, mx, last = buckets(t, v, t0, t1, n_buckets)
                out[name] = {"min": _clean(mn), "max": _clean(mx)}
                k = np.searchsorted(t, t1, "right") - 1
                latest[name] = None if k < 0 or math.isnan(v[k]) else float(v[k])
            hb = {n: None if h is None else {"age_s": round(t1 - h[0], 3), "state": h[1]}
                  for n, h in self.heartbeat.items()}
            c = self.counts
            return {"t0": t0, "t1": t1, "t_first": 0.0, "t_last": self.t_last, "t_first_tick": self.t_sync0, "bucket_s": self.window_s / n_buckets,
                    "signals": out, "latest": latest, "frames": self.frames,
                    "per_id": {k: dict(v) for k, v in c.per.items()}, "load_per_id": dict(self.id_load),
                    "foreign": c.foreign_total, "xcp": c.xcp_total, "bad_crc": c.bad_crc, "lost": c.lost,
                    "late_commands": self.late_commands,
                    "zero_output_ticks": self.zero_output_ticks, "mode": self.mode,
                    "mode_name": F.MODE_NAMES.get(self.mode, "-") if self.mode is not None else "-",
                    "heartbeats": hb, "first_fault": self.first_fault,
                    "events": self.events[since_event:], "n_events": len(self.events),
                    "events_dropped": self.events_dropped,
                    "samples": sum(r.n for r in self.rings.values())}


def _clean(a: np.ndarray) -> list:
    """JSON-ready: 6 decimals, NaN as null (one pass of numpy, one of Python)."""
    return [None if x != x else x for x in np.round(a, 6).tolist()]
