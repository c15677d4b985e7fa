"""The frames of ``flexarm.dbc``: encode and decode through cantools (each
message's codec built once), with the end-to-end protection every frame
carries, and the frames' exact length on the wire.

End-to-end protection (docs/reference/bus.md):

* byte 0: CRC-8/SAE-J1850 (polynomial 0x1D, initial value 0xFF, final XOR
  0xFF, not reflected; check value 0x4B for "123456789") over the 11-bit
  frame ID as two bytes, low byte first, then data bytes 1 .. DLC-1. The ID
  is covered, so a frame whose ID was corrupted into another valid ID fails;
* low nibble of byte 1: an alive counter, stepping by one (mod 16) each time
  the sender sends that frame. The plant's tick frames all carry
  ``tick mod 16``, which is how the controller matches the words of one tick.

Encoder counts travel as the low 24 bits of the multi-turn count
(:func:`wrap_count`); the receiver extends them to 32 bits against its last
count (:func:`extend_count`), exact while a count moves less than 2^23 per
tick and starts within +/- 2^23.
"""

from __future__ import annotations

import dataclasses
import functools
import pathlib

from bus.errors import BusError

DBC_PATH = pathlib.Path(__file__).resolve().parent / "flexarm.dbc"
#: the same frames for a bus of CAN FD nodes: a tick's words in one FD frame (FA_TICK), the nodes' frames with
#: bit rate switching, XCP classic (docs/reference/bus.md, "CAN FD")
FD_DBC_PATH = DBC_PATH.with_name("flexarm_fd.dbc")
#: the data phase's bit rate of ``--fd`` unless ``--data-bitrate`` says otherwise
FD_DATA_BITRATE = 5_000_000

CMD, ENC_LINK, ENC_MOTOR, RATE_LINK, RATE_MOTOR, DRIVE, SYNC, STATUS, HB_PLANT, HB_CTRL = (
    "FA_CMD", "FA_ENC_LINK", "FA_ENC_MOTOR", "FA_RATE_LINK", "FA_RATE_MOTOR", "FA_DRIVE", "FA_SYNC", "FA_STATUS",
    "FA_HB_PLANT", "FA_HB_CTRL")
#: flexarm_fd.dbc's one frame a tick: the words of the classic tick frames and FA_SYNC's fields
TICK = "FA_TICK"
#: the classic frames whose words FA_TICK carries, with their signals (same names in both DBCs): a node takes an
#: FA_TICK as these frames with its alive counter, then as FA_SYNC
TICK_PARTS = ((ENC_LINK, ("count1", "count2")), (ENC_MOTOR, ("count3", "count4")), (RATE_LINK, ("rate1", "rate2")),
              (RATE_MOTOR, ("rate3", "rate4")), (DRIVE, ("sense1", "sense2")))
#: the plant's frames of one tick, in the order sent (FA_SYNC last: "the words are complete")
TICK_FRAMES = (ENC_LINK, ENC_MOTOR, SYNC)
TICK_FRAMES_WITH_RATES = (ENC_LINK, ENC_MOTOR, RATE_LINK, RATE_MOTOR, SYNC)
#: every frame a plant tick may carry: FA_RATE_* on boards with rate sensors, FA_DRIVE on boards with current sense
TICK_FRAMES_ALL = (ENC_LINK, ENC_MOTOR, RATE_LINK, RATE_MOTOR, DRIVE, SYNC)
COUNT_BITS = 24
RATE_BITS = 16  # the widest rate word the frames carry
#: the controller's status goes out every this many ticks; heartbeats at a fixed period
STATUS_EVERY_TICKS = 10
HEARTBEAT_PERIOD_S = 0.1
#: no heartbeat from a peer for this long is a lost peer (three missed heartbeats): the plant ends the run, the
#: controller and the live view record the loss
HEARTBEAT_TIMEOUT_S = 0.35
MODES = {"init": 0, "run": 1, "safe": 2, "fault": 3}
MODE_NAMES = {v: k for k, v in MODES.items()}
HEARTBEAT_STATES = {"boot": 0, "waiting": 1, "ready": 1, "running": 2, "stopping": 3}


class FrameError(BusError, ValueError):
    """A frame that cannot be taken: unknown ID, wrong length, bad CRC (names the frame)."""

    exit_code = 2


# -- CRC-8/SAE-J1850 --------------------------------------------------------------------------------------
def _crc8_table(poly: int = 0x1D) -> bytes:
    table = bytearray(256)
    for i in range(256):
        c = i
        for _ in range(8):
            c = ((c << 1) ^ poly) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        table[i] = c
    return bytes(table)


@functools.cache
def _crc8_lookup() -> bytes:
    """:func:`_crc8_table`, built at the first use (and again after ``cache_clear``, as the mutation benchmark's
    runs do: tests/conftest.py)."""
    return _crc8_table()


def crc8(data: bytes, crc: int = 0xFF) -> int:
    """CRC-8/SAE-J1850 of ``data`` (continue from ``crc`` before the final XOR)."""
    t = _crc8_lookup()
    for b in data:
        crc = t[crc ^ b]
    return crc ^ 0xFF


def frame_crc(frame_id: int, data) -> int:
    """The CRC byte of a frame: over the ID (two bytes, low first) and data[1:]."""
    return crc8(bytes((frame_id & 0xFF, frame_id >> 8)) + bytes(data[1:]))


# -- 24-bit encoder counts --------------------------------------------------------------------------------
_HALF = 1 << (COUNT_BITS - 1)
_MASK = (1 << COUNT_BITS) - 1


def wrap_count(count: int) -> int:
    """The low 24 bits of a count, as the signed value the frame carries."""
    return ((count + _HALF) & _MASK) - _HALF


def extend_count(wrapped: int, previous: int | None) -> int:
    """The 32-bit count from a frame's 24 bits: the previous count plus the
    24-bit difference (sign-extended); the first count is taken as it is."""
    if previous is None:
        return wrapped
    return previous + wrap_count(wrapped - previous)


# -- the codec --------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class FrameSpec:
    name: str
    frame_id: int
    dlc: int
    cycle_ms: int
    sender: str
    signals: tuple[str, ...]  # payload signals (crc and alive excluded)
    fd: bool = False  # a CAN FD frame (the DBC's VFrameFormat StandardCAN_FD)
    brs: bool = False  # with bit rate switching (CANFD_BRS), an FD frame's data phase at the data bit rate


#: python-can Message arguments of a classic frame of the contract (11-bit ID)
CLASSIC_KWARGS = {"is_extended_id": False}


class Contract:
    """The DBC, loaded once: ``encode(name, values, alive) -> (id, bytes)`` and
    ``decode(id, data) -> (name, values)``, both with the CRC."""

    def __init__(self, path: pathlib.Path | str = DBC_PATH):
        import cantools

        self.path = pathlib.Path(path)
        try:
            self.db = cantools.database.load_file(str(self.path))
        except (OSError, cantools.database.UnsupportedDatabaseFormatError) as e:
            raise FrameError(f"{self.path}: not a readable DBC file ({e})") from None
        self.specs: dict[str, FrameSpec] = {}
        self._by_id: dict[int, tuple] = {}
        self._encoders: dict[str, tuple] = {}
        self.xcp_ids: dict[str, int] = {}  # XCP_CMD, XCP_RES: the XCP slave's default IDs, outside the framing
        #: python-can Message arguments of each FD frame (is_fd, bitrate_switch) by ID; classic frames need none
        self.fd_kwargs: dict[int, dict] = {}
        self._message_kwargs: dict[int, dict] = {}
        brs_def = self.db.dbc.attribute_definitions.get("CANFD_BRS") if self.db.dbc else None
        for m in self.db.messages:
            brs = False
            if m.is_fd:
                a = m.dbc.attributes.get("CANFD_BRS") if m.dbc else None
                brs = str(a.value if a is not None else brs_def.default_value if brs_def else "0") == "1"
                self.fd_kwargs[m.frame_id] = {"is_fd": True, "bitrate_switch": brs}
                self._message_kwargs[m.frame_id] = {**CLASSIC_KWARGS, **self.fd_kwargs[m.frame_id]}
            if m.name.startswith("XCP_"):
                self.xcp_ids[m.name] = m.frame_id
                continue
            names = [s.name for s in m.signals]
            if names[:2] != ["crc", "alive"] or m.signals[0].start != 0 or m.signals[1].start != 8:
                raise FrameError(f"{self.path}: frame {m.name}: byte 0 must be 'crc' and bits 8..11 'alive'")
            spec = FrameSpec(m.name, m.frame_id, m.length, int(m.cycle_time or 0),
                             m.senders[0] if m.senders else "", tuple(names[2:]), bool(m.is_fd), brs)
            self.specs[m.name] = spec
            self._by_id[m.frame_id] = (spec, m.decode)
            self._encoders[m.name] = (m.frame_id, m.encode)
        #: the CAN FD arrangement (flexarm_fd.dbc): a tick is one FA_TICK; else the classic frames and FA_SYNC
        self.fd = TICK in self.specs
        if self.fd and SYNC in self.specs:
            raise FrameError(f"{self.path}: {TICK} and {SYNC} in one contract: a tick is one or the other")
        #: the frame that completes a plant tick (the controller ticks on it; its tick number in bytes 2..3)
        self.sync_name = TICK if self.fd else SYNC

    def spec(self, name: str) -> FrameSpec:
        return self.specs[name]

    def message_kwargs(self, frame_id: int) -> dict:
        """python-can Message arguments for a frame of this contract: is_extended_id, and for an FD frame is_fd
        and bitrate_switch (one dict per ID, built once: the nodes send with it at every tick)."""
        return self._message_kwargs.get(frame_id, CLASSIC_KWARGS)

    def frame_id(self, name: str) -> int:
        return self.specs[name].frame_id

    def name_of(self, frame_id: int) -> str | None:
        hit = self._by_id.get(frame_id)
        return hit[0].name if hit else None

    def encode(self, name: str, values: dict, alive: int) -> tuple[int, bytes]:
        """The frame's ID and bytes, its alive counter and CRC filled in."""
        frame_id, encode = self._encoders[name]
        values = dict(values, crc=0, alive=alive & 0xF)
        data = bytearray(encode(values, scaling=False, strict=False))
        data[0] = frame_crc(frame_id, data)
        return frame_id, bytes(data)

    def decode(self, frame_id: int, data: bytes, check_crc: bool = True) -> tuple[str, dict]:
        """(name, signal values, alive and crc included); :class:`FrameError`
        names the frame for an unknown ID, a wrong length or a CRC mismatch."""
        hit = self._by_id.get(frame_id)
        if hit is None:
            raise FrameError(f"frame 0x{frame_id:03X}: not in {self.path.name}")
        spec, decode = hit
        if len(data) != spec.dlc:
            raise FrameError(f"frame {spec.name} (0x{frame_id:03X}): {len(data)} data bytes, expected {spec.dlc}")
        if check_crc:
            want = frame_crc(frame_id, data)
            if data[0] != want:
                raise FrameError(f"frame {spec.name} (0x{frame_id:03X}): CRC 0x{data[0]:02X}, computed 0x{want:02X}")
        return spec.name, decode(data, scaling=False, decode_choices=False)


@functools.lru_cache(maxsize=2)
def default_contract(fd: bool = False) -> Contract:
    """The project's DBC (``fd``: its CAN FD arrangement, flexarm_fd.dbc), loaded once a process (a Contract is
    read-only once built): for the lock-step runs and sweep points that would otherwise load it again each time."""
    return Contract(FD_DBC_PATH if fd else DBC_PATH)


class AliveCheck:
    """The receiver's side of one sender's alive counter. ``step(alive)``:
    None for a counter equal to the last one (a stale or replayed frame, to be
    rejected: ``errors`` counts them), else how many frames the gap since the
    last one lost (0 when it stepped by one)."""

    def __init__(self):
        self.last: int | None = None
        self.errors = 0

    def step(self, alive: int) -> int | None:
        last = self.last
        if last is not None and alive == last:
            self.errors += 1
            return None
        self.last = alive
        return 0 if last is None else (alive - last - 1) & 0xF


# -- frames on the wire -----------------------------------------------------------------------------------
INTERFRAME_BITS = 3
_CAN_CRC15_POLY = 0x4599


def _crc15_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte << 7
        for _ in range(8):
            crc = ((crc << 1) ^ _CAN_CRC15_POLY) if crc & 0x4000 else (crc << 1)
        table.append(crc & 0x7FFF)
    return table


@functools.cache
def _crc15_lookup() -> list[int]:
    return _crc15_table()


def _can_crc15(value: int, n_bits: int) -> int:
    """CAN's CRC-15 of the ``n_bits`` bits of ``value`` (most significant
    first): the bits above a whole byte one at a time, then a byte at a time."""
    crc = 0
    head = n_bits % 8
    for i in range(head - 1, -1, -1) if head else ():
        bit = ((value >> (n_bits - head + i)) & 1) ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if bit:
            crc ^= _CAN_CRC15_POLY
    t = _crc15_lookup()
    for shift in range(n_bits - head - 8, -1, -8):
        crc = ((crc << 8) & 0x7FFF) ^ t[((crc >> 7) ^ (value >> shift)) & 0xFF]
    return crc


def _stuff_step(last: int, run: int, bit: int) -> tuple[int, int, int]:
    """One bit through the transmitter's stuffing: (stuff bits inserted, last, run) after it. After five equal
    bits (stuff bits count) the other value is inserted, and that stuff bit starts a run of one."""
    last, run = (last, run + 1) if bit == last else (bit, 1)
    if run == 5:
        return 1, 1 - bit, 1
    return 0, last, run


def _stuff_state(last: int, run: int) -> int:
    """The stuffing state as :func:`_stuff_table` indexes it: 0 before any bit, else 1 + 4 * last + (run - 1)
    for the last bit and its run of 1..4."""
    return 0 if last < 0 else 1 + 4 * last + run - 1


def _stuff_table() -> list[int]:
    """For each state (last bit, run of 1..4; state 0: no bit yet) and byte, most significant bit first: the
    stuff bits the byte adds and the state after it (:func:`_stuff_state`), packed as stuffed << 8 | state."""
    table = []
    for state in range(9):
        for byte in range(256):
            last, run = (-1, 0) if state == 0 else ((state - 1) // 4, (state - 1) % 4 + 1)
            stuffed = 0
            for i in range(7, -1, -1):
                k, last, run = _stuff_step(last, run, (byte >> i) & 1)
                stuffed += k
            table.append(stuffed << 8 | _stuff_state(last, run))
    return table


@functools.cache
def _stuff_lookup() -> list[int]:
    return _stuff_table()


def _stuff_bits(value: int, n_bits: int) -> int:
    """How many stuff bits a transmitter inserts into the ``n_bits`` bits of ``value`` (most significant
    first): one after every five equal bits, the stuff bit (the other value) counting towards the next run.
    The bits above a whole byte one at a time, then a byte at a time through :func:`_stuff_table`."""
    head = n_bits % 8
    stuffed, last, run = 0, -1, 0
    for i in range(n_bits - 1, n_bits - 1 - head, -1):
        k, last, run = _stuff_step(last, run, (value >> i) & 1)
        stuffed += k
    state = _stuff_state(last, run)
    t = _stuff_lookup()
    for shift in range(n_bits - head - 8, -1, -8):
        e = t[state << 8 | (value >> shift) & 0xFF]
        stuffed += e >> 8
        state = e & 0xFF
    return stuffed


def frame_bits(frame_id: int, data: bytes, with_interframe: bool = True, extended: bool = False) -> int:
    """Exact bit length of a classic data frame on the wire: SOF, ID, RTR,
    IDE, r0, DLC, data and CRC-15 with their stuff bits (one after every run
    of five equal bits, counting stuff bits), then the unstuffed CRC
    delimiter, ACK slot and delimiter and 7-bit EOF, plus the 3-bit
    interframe space. ``extended``: the 29-bit format (base ID, SRR, IDE,
    18 more ID bits, RTR, r1, r0)."""
    n = len(data)
    if not 0 <= n <= 8 or not 0 <= frame_id < (1 << 29 if extended else 2048):
        raise FrameError(f"frame 0x{frame_id:X}: not a classic {'extended' if extended else 'base'} frame "
                         f"({n} bytes)")
    if extended:  # SOF, base ID (11), SRR and IDE recessive, ID extension (18), RTR, r1, r0 dominant
        head, head_bits = (((frame_id >> 18) << 2 | 0b11) << 18 | (frame_id & 0x3FFFF)) << 3, 1 + 11 + 2 + 18 + 3
    else:  # SOF, ID (11), RTR, IDE, r0 dominant
        head, head_bits = frame_id << 3, 1 + 11 + 3
    value = ((head << 4) | n) << (8 * n) | int.from_bytes(data, "big")
    n_bits = head_bits + 4 + 8 * n
    crc = _can_crc15(value, n_bits)
    stuffed = _stuff_bits((value << 15) | crc, n_bits + 15)
    return n_bits + 15 + stuffed + 1 + 2 + 7 + (INTERFRAME_BITS if with_interframe else 0)


#: the data lengths a CAN FD frame can have (its DLC codes 0..15)
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
#: the FD frame's bits after the CRC, at the nominal bit rate: CRC delimiter, ACK slot, ACK delimiter, EOF
FD_TAIL_BITS = 1 + 1 + 1 + 7


def fd_crc_bits(n_bytes: int) -> int:
    """The CRC's length of an FD frame with ``n_bytes`` data bytes: CRC-17 up to 16 bytes, CRC-21 above."""
    return 17 if n_bytes <= 16 else 21


def fd_fixed_stuff_bits(n_bytes: int) -> int:
    """The fixed stuff bits of an FD frame's stuff count and CRC (ISO 11898-1:2015): one before the stuff count,
    then one after every fourth bit of the stuff count and CRC: 6 with CRC-17, 7 with CRC-21."""
    return 1 + (4 + fd_crc_bits(n_bytes)) // 4


def fd_frame_bits(frame_id: int, data: bytes, brs: bool = True, with_interframe: bool = True) -> tuple[int, int]:
    """Exact bit length of a CAN FD data frame in base format (ISO 11898-1:2015), as (bits at the nominal bit
    rate, bits at the data bit rate). The arbitration phase, SOF, ID (11), RRS, IDE, FDF, res and BRS, runs at
    the nominal rate; with ``brs`` ESI, DLC, data, the stuff count (3-bit Gray code and its parity), the CRC
    (17 or 21 bits) and their fixed stuff bits run at the data rate, the CRC delimiter, ACK, EOF and the
    interframe space at the nominal rate again (the switches happen at the sample points of BRS and of the CRC
    delimiter: each is counted whole to the phase it begins or ends). The dynamic stuff bits (one after every
    five equal bits, SOF to the data's end, stuff bits counting) go to the phase they are sent in: one after
    BRS is the data phase's. The stuff count and CRC are fixed-stuffed, so the CRC's value does not change the
    length. Without ``brs`` every bit is at the nominal rate: (all, 0)."""
    n = len(data)
    if n not in FD_LENGTHS or not 0 <= frame_id < 2048:
        raise FrameError(f"frame 0x{frame_id:X}: not a base-format CAN FD frame ({n} bytes; an FD frame has "
                         f"{', '.join(map(str, FD_LENGTHS))})")
    dlc = FD_LENGTHS.index(n)
    # SOF, ID, RRS, IDE dominant, FDF recessive, res dominant, BRS: 17 bits; then ESI (error active: dominant)
    head = ((frame_id << 3) | 0b001) << 2 | (1 if brs else 0)
    arbitration_stuff = _stuff_bits(head >> 1, 16)  # those inserted after SOF .. res; one after BRS is the data's
    value = ((head << 1) << 4 | dlc) << (8 * n) | int.from_bytes(data, "big")
    dynamic_bits = 17 + 1 + 4 + 8 * n
    data_stuff = _stuff_bits(value, dynamic_bits) - arbitration_stuff
    data_phase = 1 + 4 + 8 * n + data_stuff + 4 + fd_crc_bits(n) + fd_fixed_stuff_bits(n)
    nominal = 17 + arbitration_stuff + FD_TAIL_BITS + (INTERFRAME_BITS if with_interframe else 0)
    return (nominal, data_phase) if brs else (nominal + data_phase, 0)


def fd_worst_case_bits(n_bytes: int, brs: bool = True, with_interframe: bool = True) -> tuple[int, int]:
    """An upper bound of an FD frame's (nominal, data) bits with ``n_bytes`` data bytes: at most
    floor((L - 1) / 4) dynamic stuff bits in the L = 22 + 8n bits from SOF to the data's end, at most 3 of them
    in the 16 bits before BRS; counted 3 at the nominal rate and the rest at the data rate, the costlier split.
    Without ``brs``: (all, 0)."""
    if n_bytes not in FD_LENGTHS:
        raise FrameError(f"{n_bytes} bytes: not a CAN FD frame's length ({', '.join(map(str, FD_LENGTHS))})")
    stuff = (17 + 1 + 4 + 8 * n_bytes - 1) // 4
    nominal = 17 + 3 + FD_TAIL_BITS + (INTERFRAME_BITS if with_interframe else 0)
    data_phase = 1 + 4 + 8 * n_bytes + (stuff - 3) + 4 + fd_crc_bits(n_bytes) + fd_fixed_stuff_bits(n_bytes)
    return (nominal, data_phase) if brs else (nominal + data_phase, 0)


def frame_time_s(frame_id: int, data: bytes, bitrate: int, data_bitrate: int | None = None, fd: bool = False,
                 brs: bool = False, extended: bool = False) -> float:
    """A frame's time on the bus, interframe space included: classic (:func:`frame_bits`) at ``bitrate``, or
    ``fd`` (:func:`fd_frame_bits`) with its data phase at ``data_bitrate`` where ``brs``."""
    if not fd:
        return frame_bits(frame_id, data, extended=extended) / bitrate
    if extended:
        raise FrameError(f"frame 0x{frame_id:X}: extended CAN FD frames are not modelled")
    nominal, fast = fd_frame_bits(frame_id, data, brs)
    return nominal / bitrate + (fast / data_bitrate if fast else 0.0)


def load_bits(frame_id: int, data: bytes, bitrate: int, data_bitrate: int | None = None, fd: bool = False,
              brs: bool = False, extended: bool = False) -> float | None:
    """A frame's time on the bus in bit times of the nominal ``bitrate``, for a bus load: a classic frame's exact
    bits (:func:`frame_bits`: FrameError for a length no classic frame has), an FD frame's length at its two
    rates (:func:`frame_time_s`) where ``data_bitrate`` is known. None for an FD frame without it (the capture
    does not record its data phase's rate), an extended one or one of a length no FD frame has."""
    if not fd:
        return frame_bits(frame_id, data, extended=extended)
    if data_bitrate is None:
        return None
    try:
        return bitrate * frame_time_s(frame_id, data, bitrate, data_bitrate, True, brs, extended)
    except FrameError:
        return None


def spec_worst_case_s(spec: FrameSpec, bitrate: int, data_bitrate: int | None = None) -> float:
    """The worst-case time on the bus of a contract frame, classic or FD (with BRS at ``data_bitrate``)."""
    if not spec.fd:
        return worst_case_bits(spec.dlc) / bitrate
    nominal, fast = fd_worst_case_bits(spec.dlc, spec.brs and data_bitrate is not None)
    return nominal / bitrate + (fast / data_bitrate if fast else 0.0)


def worst_case_bits(dlc: int, with_interframe: bool = True) -> int:
    """The standard worst-case length of a base frame with ``dlc`` bytes:
    8n + 44 + floor((34 + 8n - 1) / 4), plus the interframe space."""
    return 8 * dlc + 44 + (34 + 8 * dlc - 1) // 4 + (INTERFRAME_BITS if with_interframe else 0)


def unstuffed_bits(dlc: int, with_interframe: bool = True) -> int:
    """The shortest a base frame with ``dlc`` bytes can be: 8n + 44 (no stuff bits)."""
    return 8 * dlc + 44 + (INTERFRAME_BITS if with_interframe else 0)


def tick_frame_names(with_rates: bool, with_drive: bool = False, fd: bool = False) -> tuple[str, ...]:
    """The frames a plant tick sends, in order: the rate frames with rate
    sensors, FA_DRIVE with current sense; ``fd``: FA_TICK alone."""
    if fd:
        return (TICK,)
    return tuple(n for n in TICK_FRAMES_ALL if (with_rates or n not in (RATE_LINK, RATE_MOTOR))
                 and (with_drive or n != DRIVE))


def frame_set(contract: Contract, with_rates: bool, with_drive: bool = False) -> list[FrameSpec]:
    """The frames the rig sends (heartbeats included): the tick's
    (:func:`tick_frame_names`) and every frame that is not a tick frame."""
    sent = tick_frame_names(with_rates, with_drive, contract.fd)
    return [s for s in contract.specs.values() if s.name in sent or s.name not in (*TICK_FRAMES_ALL, TICK)]


def frames_per_second(name: str, tick_hz: float) -> float:
    """How often the rig sends a frame at a tick rate: the tick frames and the
    command once a tick, the status every STATUS_EVERY_TICKS ticks, the
    heartbeats every HEARTBEAT_PERIOD_S."""
    if name in (HB_PLANT, HB_CTRL):
        return 1.0 / HEARTBEAT_PERIOD_S
    if name == STATUS:
        return tick_hz / STATUS_EVERY_TICKS
    return tick_hz


def worst_case_load(contract: Contract, tick_hz: float, bitrate: int, with_rates: bool,
                    with_drive: bool = False, data_bitrate: int | None = None) -> dict:
    """Bus load of the rig's frame set at a tick rate, every frame at its
    worst-case length (stuff bits included); an FD contract's frames with
    their data phase at ``data_bitrate``."""
    per_s = {s.name: frames_per_second(s.name, tick_hz) for s in frame_set(contract, with_rates, with_drive)}
    busy_s = {n: spec_worst_case_s(contract.spec(n), bitrate, data_bitrate) for n in per_s}
    per_tick = [n for n in per_s if n not in (STATUS, HB_PLANT, HB_CTRL)]
    load = 100.0 * sum(rate * busy_s[n] for n, rate in per_s.items())
    return {"tick_hz": tick_hz, "bitrate": bitrate, "data_bitrate": data_bitrate if contract.fd else None,
            "fd": contract.fd, "with_rates": with_rates, "with_drive": with_drive,
            "frames_per_s": per_s,
            "bits_per_s": load / 100.0 * bitrate, "load_percent": load,
            "tick_frames_us": 1e6 * sum(busy_s[n] for n in per_tick),
            "fits": load < 100.0}


#: FA_SYNC's cmd_age: the plant does not say which command its drivers output (lock-step: the loop applies them
#: with the configured latency, which the controller's joint check assumes)
CMD_AGE_UNKNOWN = 254
#: FA_SYNC's cmd_age: the drivers output zero (no command yet, or the plant's command timeout)
CMD_AGE_ZERO = 255


def command_age(tick: int, echo_tick_applied: int | None) -> int:
    """FA_SYNC's cmd_age for a plant that output, from ``tick`` on, the
    command answering tick ``echo_tick_applied`` (None: zero output): the
    difference in ticks, 253 at most."""
    if echo_tick_applied is None:
        return CMD_AGE_ZERO
    return max(0, min(CMD_AGE_UNKNOWN - 1, tick - echo_tick_applied))


def tick_frames(contract: Contract, tick: int, counts, rates=None, drive=None,
                cmd_age: int = CMD_AGE_UNKNOWN) -> list[tuple[int, bytes]]:
    """The plant's frames of one tick, in the order sent: encoders, rate words
    (if any), the drivers' read-back codes (if any), FA_SYNC last. Every
    frame's alive counter is ``tick mod 16``; an FD contract's tick is one
    FA_TICK with all of them (rate and sense words 0 where absent). ``cmd_age``
    (:func:`command_age`): which command the drivers output from this tick
    on, for the controller's joint check."""
    a = tick & 0xF
    w = [wrap_count(c) for c in counts]
    if contract.fd:
        r, d = rates if rates is not None else (0, 0, 0, 0), drive if drive is not None else (0, 0)
        return [contract.encode(TICK, {"rates": int(rates is not None), "drive": int(drive is not None),
                                       "tick": tick & 0xFFFF, "cmd_age": cmd_age,
                                       "count1": w[0], "count2": w[1], "count3": w[2], "count4": w[3],
                                       "rate1": r[0], "rate2": r[1], "rate3": r[2], "rate4": r[3],
                                       "sense1": d[0], "sense2": d[1]}, a)]
    out = [contract.encode(ENC_LINK, {"count1": w[0], "count2": w[1]}, a),
           contract.encode(ENC_MOTOR, {"count3": w[2], "count4": w[3]}, a)]
    if rates is not None:
        out.append(contract.encode(RATE_LINK, {"rate1": rates[0], "rate2": rates[1]}, a))
        out.append(contract.encode(RATE_MOTOR, {"rate3": rates[2], "rate4": rates[3]}, a))
    if drive is not None:
        out.append(contract.encode(DRIVE, {"sense1": drive[0], "sense2": drive[1]}, a))
    out.append(contract.encode(SYNC, {"rates": int(rates is not None), "drive": int(drive is not None),
                                      "tick": tick & 0xFFFF, "cmd_age": cmd_age}, a))
    return out


def echo_tick(tick_now: int, echo16: int) -> int:
    """The full tick number of a 16-bit echo, taken as the latest at or before ``tick_now``."""
    return tick_now - ((tick_now - echo16) & 0xFFFF)
