"""Faults, injected where the field would put them (docs/RELIABILITY.md).

A :class:`FaultPlan` is a seeded list of :class:`Fault` s. It is data (it
pickles, so a sweep sends it to workers) and deterministic: the same plan on
the same run gives the same frames, tick for tick. Three families:

**Frame faults**, on the bus between the nodes. The plan sits on each
sender's transmit path (:meth:`FaultPlan.transmit`): in lock-step between the
plant's frames and the controller node and back (:class:`hil.engine.lockstep.FramedController`,
:class:`hil.engine.bustime.BusTimedLink`), on the rig in the plant process for the
frames it sends. Each applies to the frames named by ``id`` (DBC names or
IDs, or a payload signal for the frame that carries it, e.g. ``count3``;
``+`` between several; default: every frame of the plant's tick and the
command):

==============  =====================================================================
``drop``        each frame lost with probability ``p``
``delay``       each frame delivered ``delay_ms`` late, with probability ``p``
``duplicate``   each frame sent twice (the second repeats its alive counter), prob. ``p``
``corrupt``     one random bit of each frame flipped, prob. ``p`` (its CRC-8 must catch it)
``burst``       the ``n`` frames sent from ``at_s`` on lost
``replay``      each frame replaced by the previous one of its ID (a stale alive
                counter), prob. ``p``
``busoff``      every frame, both ways, lost for ``for_ms`` from ``at_s``
==============  =====================================================================

**Sensor and actuator faults**, at the plant's side of the sense and
actuate stages (:meth:`FaultPlan.sense`, :meth:`FaultPlan.actuate`):
``encoder-stuck`` (encoder ``channel`` 1-4 keeps its count), ``encoder-jump``
(it jumps by ``counts`` and stays off by that much), ``rate-saturated`` (rate
word of ``channel`` at its positive limit), ``driver-stuck`` (``motor`` 1-2
drives ``code`` whatever it is told).

**Node faults**, rig only (``hil run``): ``kill`` and ``pause`` (SIGSTOP for
``for_ms``) of ``node`` = controller, plant or capture, ``heartbeat-stop`` (the
controller stops its heartbeat and keeps commanding), ``restart-transport``
(the python-can-remote server).

Every fault takes ``at_s`` (start, default 0) and ``for_ms`` (how long,
default: to the end). Written as ``KIND:key=value,...`` on the command line
(``--fault drop:id=FA_ENC_LINK,p=0.05``) or as a ``[faults]`` table::

    [faults]
    seed = 7
    drop = {id = "FA_ENC_LINK", p = 0.05}
    busoff = [{at_s = 1.0, for_ms = 50}, {at_s = 2.0, for_ms = 20}]
"""

from __future__ import annotations

import dataclasses
import math
import random

from bus import frames as F
from hil.errors import HilError

FRAME_KINDS = ("drop", "delay", "duplicate", "corrupt", "burst", "replay", "busoff")
SENSOR_KINDS = ("encoder-stuck", "encoder-jump", "rate-saturated", "driver-stuck")
NODE_KINDS = ("kill", "pause", "heartbeat-stop", "restart-transport")
KINDS = FRAME_KINDS + SENSOR_KINDS + NODE_KINDS
NODES = ("controller", "plant", "capture")
#: the keys each kind takes, beyond at_s and for_ms
KEYS = {
    "drop": ("id", "p"), "delay": ("id", "p", "delay_ms"), "duplicate": ("id", "p"), "corrupt": ("id", "p"),
    "burst": ("id", "n"), "replay": ("id", "p"), "busoff": (),
    "encoder-stuck": ("channel",), "encoder-jump": ("channel", "counts"), "rate-saturated": ("channel",),
    "driver-stuck": ("motor", "code"),
    "kill": ("node",), "pause": ("node",), "heartbeat-stop": (), "restart-transport": (),
}
REQUIRED = {"delay": ("delay_ms",), "burst": ("n",), "encoder-stuck": ("channel",),
            "encoder-jump": ("channel", "counts"), "rate-saturated": ("channel",), "driver-stuck": ("motor", "code"),
            "kill": ("node",), "pause": ("node", "for_ms")}
#: the frames a fault without ``id`` acts on: the plant's tick and the command
DEFAULT_FRAMES = (*F.TICK_FRAMES_ALL, F.CMD)
MAX_FAULTS = 64


class FaultError(HilError, ValueError):
    """A fault that cannot be injected: names the fault and the key."""

    exit_code = 2


@dataclasses.dataclass(frozen=True)
class Fault:
    kind: str
    frame_ids: tuple[int, ...] = ()  # frame faults: the IDs it acts on
    p: float = 1.0
    at_s: float = 0.0
    for_s: float = math.inf
    delay_s: float = 0.0
    n: int = 0
    channel: int = 0  # encoder or rate word 1..4
    motor: int = 0  # 1..2
    counts: int = 0
    code: int = 0
    node: str = ""

    def active(self, t_s: float) -> bool:
        return self.at_s <= t_s < self.at_s + self.for_s

    def describe(self) -> str:
        """The fault as ``KIND:key=value,...`` (what :func:`parse` reads)."""
        parts = []
        if self.frame_ids and self.frame_ids != _default_ids():
            c = F.default_contract()
            parts.append("id=" + "+".join(c.name_of(i) or f"0x{i:03X}" for i in self.frame_ids))
        for key in KEYS[self.kind]:
            if key in ("id",):
                continue
            v = {"delay_ms": self.delay_s * 1e3}.get(key, getattr(self, key, None))
            parts.append(f"{key}={v:g}" if isinstance(v, float) else f"{key}={v}")
        if self.at_s:
            parts.append(f"at_s={self.at_s:g}")
        if math.isfinite(self.for_s):
            parts.append(f"for_ms={self.for_s * 1e3:g}")
        return self.kind + (":" + ",".join(parts) if parts else "")


def _default_ids() -> tuple[int, ...]:
    return tuple(F.default_contract().frame_id(n) for n in DEFAULT_FRAMES)


def _frame_ids(value, where: str) -> tuple[int, ...]:
    c = F.default_contract()
    items = value if isinstance(value, list) else str(value).split("+")
    out = []
    for item in items:
        item = str(item).strip()
        try:
            fid = int(item, 0)
        except ValueError:
            if item in c.specs:
                fid = c.specs[item].frame_id
            else:  # a signal names the frame that carries it
                carriers = [sp.frame_id for sp in c.specs.values() if item in sp.signals]
                fid = carriers[0] if len(carriers) == 1 else None
        if fid is None or c.name_of(fid) is None:
            raise FaultError(f"{where}: key 'id': no frame or payload signal {item!r} in bus/flexarm.dbc "
                             f"(frames: {', '.join(c.specs)}; or a signal such as count1, rate3, code2)")
        out.append(fid)
    return tuple(out)


def make(kind: str, values: dict, where: str = "fault") -> Fault:
    """A checked :class:`Fault` from its kind and keys (numbers or text)."""
    if kind not in KINDS:
        raise FaultError(f"{where}: unknown fault {kind!r} (kinds: {', '.join(KINDS)})")
    allowed = set(KEYS[kind]) | {"at_s", "for_ms"}
    for key in values:
        if key not in allowed:
            raise FaultError(f"{where}: unknown key {key!r} (allowed: {', '.join(sorted(allowed))})")
    for key in REQUIRED.get(kind, ()):
        if key not in values:
            raise FaultError(f"{where}: key {key!r} is required")

    def number(key, lo, hi, integer=False, default=None):
        if key not in values:
            return default
        v = values[key]
        if isinstance(v, str):
            try:
                v = int(v, 0) if integer else float(v)
            except ValueError:
                raise FaultError(f"{where}: key {key!r}: expected a {'whole ' if integer else ''}number, "
                                 f"got {v!r}") from None
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise FaultError(f"{where}: key {key!r}: expected a finite number, got {v!r}")
        if integer and v != int(v):
            raise FaultError(f"{where}: key {key!r}: expected a whole number, got {v!r}")
        if not lo <= v <= hi:
            raise FaultError(f"{where}: key {key!r}: must be in [{lo:g}, {hi:g}], got {v!r}")
        return int(v) if integer else float(v)

    kw: dict = {"kind": kind}
    kw["at_s"] = number("at_s", 0.0, 1e5, default=0.0)
    for_ms = number("for_ms", 0.0, 1e8, default=None)
    if kind == "busoff" and for_ms is None:
        raise FaultError(f"{where}: key 'for_ms' is required")
    kw["for_s"] = math.inf if for_ms is None else for_ms * 1e-3
    if kind in FRAME_KINDS and kind != "busoff":
        kw["frame_ids"] = _frame_ids(values["id"], where) if "id" in values else \
            _default_ids()
    if "p" in KEYS[kind]:
        kw["p"] = number("p", 0.0, 1.0, default=1.0)
    if kind == "delay":
        kw["delay_s"] = number("delay_ms", 0.0, 1e4) * 1e-3
    if kind == "burst":
        kw["n"] = number("n", 1, 10 ** 7, integer=True)
    if "channel" in KEYS[kind]:
        kw["channel"] = number("channel", 1, 4, integer=True)
    if kind == "encoder-jump":
        kw["counts"] = number("counts", -(1 << 23), 1 << 23, integer=True)
    if kind == "driver-stuck":
        kw["motor"] = number("motor", 1, 2, integer=True)
        kw["code"] = number("code", -32768, 32767, integer=True)
    if "node" in KEYS[kind]:
        node = values["node"]
        if node not in NODES:
            raise FaultError(f"{where}: key 'node': expected one of {', '.join(NODES)}, got {node!r}")
        kw["node"] = node
    return Fault(**kw)


def parse(text: str) -> Fault:
    """``KIND`` (the kind's defaults) or ``KIND:key=value,key=value`` (the
    ``--fault`` syntax); a colon with no keys after it is refused."""
    kind, colon, rest = text.strip().partition(":")
    if colon and not rest.strip(" ,"):
        raise FaultError(f"fault {text!r}: no key=value after the ':' (write {kind.strip()!r} alone for the "
                         f"kind's defaults)")
    values = {}
    for item in filter(None, (s.strip() for s in rest.split(","))):
        key, eq, value = item.partition("=")
        if not eq or not key.strip():
            raise FaultError(f"fault {text!r}: expected key=value, got {item!r}")
        if key.strip() in values:
            raise FaultError(f"fault {text!r}: key {key.strip()!r} given twice")
        values[key.strip()] = value.strip()
    return make(kind.strip(), values, f"fault {text!r}")


@dataclasses.dataclass(frozen=True)
class FaultPlan:
    faults: tuple[Fault, ...] = ()
    seed: int = 0

    def __bool__(self) -> bool:
        return bool(self.faults)

    def of(self, kinds) -> tuple[Fault, ...]:
        return tuple(f for f in self.faults if f.kind in kinds)

    @property
    def has_frame_faults(self) -> bool:
        return bool(self.of(FRAME_KINDS))

    def plus(self, *faults: Fault) -> "FaultPlan":
        return dataclasses.replace(self, faults=self.faults + tuple(faults))

    def describe(self) -> list[str]:
        return [f.describe() for f in self.faults]

    def to_json(self) -> dict:
        return {"seed": self.seed, "faults": self.describe()}

    def to_spec(self) -> dict:
        """The plan as data, exactly (every field of every fault), for a run spec file."""
        return {"seed": self.seed, "faults": [dataclasses.asdict(f) for f in self.faults]}

    @classmethod
    def from_spec(cls, d: dict) -> "FaultPlan":
        """The plan of :meth:`to_spec`'s output."""
        return cls(tuple(Fault(**{**f, "frame_ids": tuple(f["frame_ids"])}) for f in d["faults"]), int(d["seed"]))

    def injector(self) -> "Injector":
        return Injector(self)


def from_table(table, where: str) -> FaultPlan:
    """The ``[faults]`` table of a scenario or sweep file (``where`` names it)."""
    if not isinstance(table, dict):
        raise FaultError(f"{where}: expected a table [faults]")
    seed = table.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2 ** 63:
        raise FaultError(f"{where}: key 'faults.seed': expected a whole number >= 0, got {seed!r}")
    faults = []
    for kind, v in table.items():
        if kind == "seed":
            continue
        items = v if isinstance(v, list) else [v]
        for item in items:
            if not isinstance(item, dict):
                raise FaultError(f"{where}: key 'faults.{kind}': expected a table of keys, or a list of them, "
                                 f"got {item!r}")
            faults.append(make(kind, item, f"{where}: key 'faults.{kind}'"))
    if len(faults) > MAX_FAULTS:
        raise FaultError(f"{where}: {len(faults)} faults; at most {MAX_FAULTS}")
    return FaultPlan(tuple(faults), seed)


# -- injection --------------------------------------------------------------------------------------------
class Injector:
    """One run's state of a plan: its random stream, the frames it remembers
    for replays, the bursts in progress, and what it injected (``counts``:
    fault description -> times it acted)."""

    def __init__(self, plan: FaultPlan):
        self.plan = plan
        self.rng = random.Random(plan.seed)
        self.frame_faults = plan.of(FRAME_KINDS)
        self.sensor_faults = plan.of(("encoder-stuck", "encoder-jump", "rate-saturated"))
        self.driver_faults = plan.of(("driver-stuck",))
        self.counts = {f.describe(): 0 for f in plan.faults}
        self._last: dict[int, bytes] = {}
        self._burst_left = {i: f.n for i, f in enumerate(self.frame_faults) if f.kind == "burst"}
        self._stuck: dict[int, int] = {}

    def _hit(self, fault: Fault) -> None:
        self.counts[fault.describe()] += 1

    def transmit(self, t_s: float, frames) -> list[tuple[float, int, bytes]]:
        """The frames a sender puts on the bus at ``t_s``, after the faults:
        (when each is delivered, its ID, its bytes)."""
        out = []
        rng = self.rng
        for fid, data in frames:
            sent = [(t_s, fid, data)]
            for i, f in enumerate(self.frame_faults):
                if not f.active(t_s):
                    continue
                if f.kind == "busoff":
                    sent = []
                    self._hit(f)
                    break
                if fid not in f.frame_ids:
                    continue
                if f.kind == "burst":
                    if self._burst_left[i] > 0:
                        self._burst_left[i] -= 1
                        sent = []
                        self._hit(f)
                        break
                    continue
                if f.p < 1.0 and rng.random() >= f.p:
                    continue
                if f.kind == "replay" and fid not in self._last:
                    continue  # nothing sent before to replay
                self._hit(f)
                if f.kind == "drop":
                    sent = []
                    break
                if f.kind == "delay":
                    sent = [(t + f.delay_s, i_, d) for t, i_, d in sent]
                elif f.kind == "duplicate":
                    sent = sent + sent
                elif f.kind == "corrupt":
                    bad = bytearray(sent[0][2])
                    bad[rng.randrange(len(bad))] ^= 1 << rng.randrange(8)
                    sent = [(t, i_, bytes(bad)) for t, i_, _ in sent]
                elif f.kind == "replay":
                    sent = [(t, i_, self._last[fid]) for t, i_, _ in sent]
            if sent:
                self._last[fid] = sent[-1][2]  # what the bus last carried with this ID: a replay repeats it
            out += sent
        return out

    def sense(self, t_s: float, counts, rates):
        """The board's words at ``t_s`` after the sensor faults."""
        if not self.sensor_faults:
            return counts, rates
        counts = list(counts)
        rates = list(rates) if rates is not None else None
        for f in self.sensor_faults:
            j = f.channel - 1
            if not f.active(t_s):
                self._stuck.pop(id(f), None)
                continue
            self._hit(f)
            if f.kind == "encoder-stuck":
                counts[j] = self._stuck.setdefault(id(f), counts[j])
            elif f.kind == "encoder-jump":
                counts[j] += f.counts
            elif rates is not None:  # rate-saturated
                rates[j] = (1 << 15) - 1
        return counts, rates

    def actuate(self, t_s: float, codes):
        """The DAC codes the drivers output at ``t_s`` after the actuator faults."""
        if not self.driver_faults or codes is None:
            return codes
        codes = list(codes)
        for f in self.driver_faults:
            if f.active(t_s):
                self._hit(f)
                codes[f.motor - 1] = f.code
        return tuple(codes)

    def report(self) -> list[dict]:
        return [{"fault": k, "injected": v} for k, v in self.counts.items()]


class Wire:
    """One direction of the bus through an injector's frame faults, for a
    sender that acts once a tick: :meth:`carry` takes the frames sent at
    ``t_s`` and returns those due now, the delayed frames of earlier calls
    first; a delayed frame comes out at the first call at or after its time."""

    def __init__(self, injector: Injector):
        self.injector = injector
        self._queue: list = []  # heap of (due_s, seq, id, data)
        self._seq = 0

    def carry(self, t_s: float, frames) -> list[tuple[int, bytes]]:
        import heapq

        for due, fid, data in self.injector.transmit(t_s, frames):
            heapq.heappush(self._queue, (due, self._seq, fid, data))
            self._seq += 1
        now = []
        while self._queue and self._queue[0][0] <= t_s + 1e-9:
            _, _, fid, data = heapq.heappop(self._queue)
            now.append((fid, data))
        return now
