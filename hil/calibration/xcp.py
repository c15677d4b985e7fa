"""The XCP master side: pyxcp on any python-can bus, against the controller
node's slave (:mod:`firmware_model.xcp`, ``fa_xcp.c``), with a check of its
own on every step (``docs/reference/xcp.md``).

pyxcp's own error handling is off: on CAN a late reply carries no counter,
and pyxcp's retries re-send SET_MTA with the last explicit address, so a
retried DOWNLOAD could land elsewhere. Here every DOWNLOAD follows its own
SET_MTA (each step is idempotent), and what was written is proven twice:
BUILD_CHECKSUM over the page equals the table's CRC-32, and the page read
back equals the file.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import struct
import time

from firmware_model import xcp as X
from hil.errors import HilError

DEFAULT_TIMEOUT_S = 0.5
XCP_BUDGET = X.BUS_BUDGET
SWITCH_WAIT_S = 2.0


class XcpMasterError(HilError, RuntimeError):
    """A step of the master failed: names the command and the slave's answer."""

    exit_code = 1
    label = "XCP"


RESOURCE_NAMES = {"calpag": "CAL/PAG (calibration: the pages, DOWNLOAD)", "daq": "DAQ (recording)"}


def key_function(secret: bytes):
    """pyxcp's ``seed_n_key_function`` for a slave holding ``secret``: (resource, seed) -> key."""
    from firmware_model import xcp_key as KEY

    def flexarm_key(resource: int, seed: bytes) -> bytes:
        return KEY.key(secret, resource, seed)

    return flexarm_key


def _config(rx_id: int, tx_id: int, timeout_s: float, secret: bytes | None = None):
    from pyxcp.config import create_application_from_config

    general = {"disable_error_handling": True}
    if secret is not None:
        general["seed_n_key_function"] = key_function(secret)
    app = create_application_from_config({
        "General": general,
        "Transport": {"CAN": {"can_id_master": rx_id, "can_id_slave": tx_id, "max_dlc_required": False}},
    }, log_level=logging.WARNING)
    # set on the object: of "Transport", pyxcp's dictionary reader takes the layers' sections only, and a
    # "timeout" given there is dropped without a word (every command then waited pyxcp's default, 2 s)
    app.transport.timeout = timeout_s
    return app


#: how long a closed master's listener may take to stop: its last receive on the bus lasts up to 0.1 s
LISTENER_STOP_S = 2.0


def _stop_listener(master) -> None:
    """Wait until a closed master's listener thread has ended. pyxcp's CAN transport, closing, only asks
    it to stop; until its last receive ends it still reads the bus, and the answer to the next master's
    CONNECT on that bus could go to it (seen as a CONNECT answered on the bus and "no answer" here)."""
    listener = getattr(getattr(master, "transport", None), "listener", None)
    if listener is not None and listener.ident is not None:
        listener.join(LISTENER_STOP_S)


class _DaqFrames:
    """A pyxcp acquisition policy keeping the DAQ frames (PID first)."""

    def __new__(cls):
        from pyxcp.transport.transport_ext import FrameAcquisitionPolicy, FrameCategory

        class Policy(FrameAcquisitionPolicy):
            def __init__(self):
                super().__init__(filtered_out=None)
                self.frames: list[bytes] = []
                self.daq = FrameCategory.DAQ

            def feed(self, category, counter, timestamp, payload):
                if category == self.daq:
                    self.frames.append(bytes(payload))

            def finalize(self):
                pass

        return Policy()


@contextlib.contextmanager
def session(bus, rx_id: int = X.RX_ID, tx_id: int = X.TX_ID, timeout_s: float = DEFAULT_TIMEOUT_S,
            wait_s: float = 0.0, secret: bytes | None = None):
    """A connected :class:`Session` on an open python-can bus; where no slave answers CONNECT, tried again
    (a new master each time) until ``wait_s`` seconds have passed. With ``secret`` (a key file's) every
    locked resource is unlocked through pyxcp's seed and key; what stays locked is in ``Session.locked``."""
    from pyxcp.master import Master

    for name in ("pyxcp", "pyxcp.transport", "pyxcp.master"):
        logging.getLogger(name).setLevel(logging.CRITICAL)  # the errors are ours to report, as XcpMasterError
    from hil.signals import held_signals

    deadline = time.monotonic() + wait_s
    while True:
        stack = contextlib.ExitStack()
        err = None
        try:
            # SIGINT and SIGTERM held while pyxcp works, and raised between two attempts: raised inside it, where
            # it catches broadly, an interrupt could be lost and the wait go on to its end (seen in a CI run)
            with held_signals():
                policy = _DaqFrames()
                m = Master("can", config=_config(rx_id, tx_id, timeout_s, secret), policy=policy,
                           transport_layer_interface=bus)
                stack.callback(_stop_listener, m)  # after the master's close (the stack unwinds in reverse)
                try:
                    stack.enter_context(m)
                    s = Session(m, policy)
                    s.connect()
                    s.unlock(secret is not None)
                except Exception as e:
                    with contextlib.suppress(Exception):
                        stack.close()
                    err = e if isinstance(e, XcpMasterError) else XcpMasterError(_why(e))
        except BaseException:  # the held signal, raised as it is let go: the master closed first
            with contextlib.suppress(Exception):
                stack.close()
            raise
        if err is None:
            break
        if time.monotonic() >= deadline or "no answer" not in str(err):
            raise err from None
    try:
        with stack:
            try:
                yield s
            finally:
                with contextlib.suppress(Exception):
                    m.disconnect()
    except XcpMasterError:
        raise
    except Exception as e:  # pyxcp raises its own types, a timeout among them
        raise XcpMasterError(_why(e)) from None


def _why(e: Exception) -> str:
    name = type(e).__name__
    text = str(e) or name
    if "Timeout" in name or "timeout" in text.lower():
        return ("no answer from the XCP slave within --timeout: is a controller on this bus, with XCP at these IDs "
                "(--xcp-ids)?")
    return f"{name}: {text}"


@dataclasses.dataclass
class Segment:
    address: int
    size: int
    fmt: str
    shift: int
    period_us: int


class Session:
    def __init__(self, master, policy):
        self.m = master
        self.policy = policy
        self.sent = 0  # the commands this session sent (each answered, or the session raised)

    def _do(self, what: str, fn, *args):
        self.sent += 1
        try:
            return fn(*args)
        except Exception as e:
            code = e.get_error_code() if hasattr(e, "get_error_code") else None
            code = getattr(code, "value", code)
            detail = X.ERR_NAMES.get(int(code), str(code)) if isinstance(code, int) else ""
            raise XcpMasterError(f"{what}: {detail or _why(e)}") from None

    def connect(self) -> dict:
        r = self._do("CONNECT", self.m.connect)
        if r.maxCto != 8:
            raise XcpMasterError(f"CONNECT: MAX_CTO {r.maxCto}, this master speaks classic CAN (8)")
        self.resources = {k: bool(getattr(r.resource, k)) for k in ("calpag", "daq", "stim", "pgm", "dbg")}
        return self.resources

    def _status_locked(self) -> list[str]:
        st = self._do("GET_STATUS", self.m.getStatus).resourceProtectionStatus
        return [k for k in RESOURCE_NAMES if getattr(st, k)]

    def unlock(self, with_key: bool) -> list[str]:
        """GET_SEED and UNLOCK of every locked resource (pyxcp's cond_unlock, with the key function its
        configuration holds); the resources still locked after."""
        self.locked = self._status_locked()
        if self.locked and with_key:
            try:
                self._do("GET_SEED/UNLOCK", self.m.cond_unlock, ",".join(self.locked))
            except XcpMasterError as e:
                if "ACCESS_LOCKED" in str(e):
                    raise XcpMasterError("UNLOCK: the slave refused the key (ERR_ACCESS_LOCKED, and it ended the "
                                         "session): the key file is not this board's") from None
                raise
            self.locked = self._status_locked()
        return self.locked

    def need(self, resource: str, what: str) -> None:
        """Raise, saying so, if ``resource`` ("calpag", "daq") is locked."""
        if resource in self.locked:
            raise XcpMasterError(f"{what}: the slave's {RESOURCE_NAMES[resource]} is locked (seed and key): give "
                                 "its key file with --key-file FILE")

    # -- memory ------------------------------------------------------------------------------------------
    def read(self, address: int, n: int) -> bytes:
        out = bytearray()
        while len(out) < n:
            k = min(7, n - len(out))
            got = bytes(self._do(f"SHORT_UPLOAD 0x{address + len(out):08X}", self.m.shortUpload, k,
                                 address + len(out)))[:k]
            if len(got) != k:
                raise XcpMasterError(f"SHORT_UPLOAD 0x{address + len(out):08X}: {len(got)} bytes, asked {k}")
            out += got
        return bytes(out)

    def write(self, address: int, data: bytes) -> int:
        """Each chunk after its own SET_MTA; returns the commands sent."""
        n = 0
        for at in range(0, len(data), 6):
            self._do(f"SET_MTA 0x{address + at:08X}", self.m.setMta, address + at)
            self._do(f"DOWNLOAD at 0x{address + at:08X}", self.m.download, data[at:at + 6])
            n += 2
        return n

    def checksum(self, address: int, n: int) -> int:
        self._do(f"SET_MTA 0x{address:08X}", self.m.setMta, address)
        r = self._do("BUILD_CHECKSUM", self.m.buildChecksum, n)
        if int(r.checksumType) != X.CRC_32 and str(r.checksumType) != "XCP_CRC_32":
            raise XcpMasterError(f"BUILD_CHECKSUM: type {r.checksumType}, expected XCP_CRC_32")
        return int(r.checksum)

    def page(self, ecu: bool = True) -> int:
        r = self._do("GET_CAL_PAGE", self.m.getCalPage, 0x01 if ecu else 0x02, 0)
        return int(r)

    def set_page(self, page: int, ecu: bool) -> None:
        self._do(f"SET_CAL_PAGE {'ECU' if ecu else 'XCP'} {page}", self.m.setCalPage, 0x01 if ecu else 0x02, 0, page)

    def measure(self) -> dict:
        raw = self.read(X.MEAS_ADDR, X.MEAS.size)
        return dict(zip([f[0] for f in X.MEAS_FIELDS], X.MEAS.unpack(raw)))

    def segment(self) -> Segment:
        from firmware_model import gains as G

        head = self.read(X.CAL_ADDR, G.HEADER.size)
        magic, version, fmt_code, _, rows, cols, shift, _, period_us = G.HEADER.unpack(head)
        if magic != G.MAGIC or fmt_code not in G.FORMAT_NAMES:
            raise XcpMasterError(f"the calibration segment at 0x{X.CAL_ADDR:08X} does not hold a gain table "
                                 f"(magic {magic!r})")
        fmt = G.FORMAT_NAMES[fmt_code]
        size = G.HEADER.size + struct.calcsize(f"<{rows * cols}{G.VALUE_CODE[fmt]}") + 4
        return Segment(X.CAL_ADDR, size, fmt, shift, period_us)

    # -- uses ---------------------------------------------------------------------------------------------
    def info(self) -> dict:
        """What the slave says of itself; the pages and DAQ only where unlocked (None where locked)."""
        seg = self.segment()
        ecu = xcp = crc = daq = None
        if "calpag" not in self.locked:
            ecu, xcp = self.page(True), self.page(False)
            self.set_page(ecu, ecu=False)
            crc = self.checksum(seg.address, seg.size - 4)
            self.set_page(xcp, ecu=False)
        if "daq" not in self.locked:
            d = self._do("GET_DAQ_PROCESSOR_INFO", self.m.getDaqProcessorInfo)
            daq = {"max_daq": int(d.maxDaq), "events": int(d.maxEventChannel), "max_odt": X.MAX_ODT,
                   "max_entries": X.MAX_ENTRIES}
        meas = self.measure()
        return {"resources": self.resources, "locked": list(self.locked), "max_cto": 8, "max_dto": 8,
                "segment": {"address": seg.address, "size": seg.size, "format": seg.fmt, "shift": seg.shift,
                            "period_us": seg.period_us, "pages": X.N_PAGES},
                "ecu_page": ecu if ecu is not None else meas["ecu_page"], "xcp_page": xcp,
                "ecu_page_crc32": crc, "daq": daq,
                "measurement": {"address": X.MEAS_ADDR, "size": X.MEAS.size},
                "fw_tick": meas["fw_tick"], "switch_tick": meas["switch_tick"]}

    def flash(self, table, wait_s: float = SWITCH_WAIT_S, progress=None) -> dict:
        """The table into the spare working page, proven, then run from the next tick."""
        from firmware_model import gains as G

        self.need("calpag", "flash")
        blob = G.to_binary(table)
        sent_before = self.sent
        seg = self.segment()
        if seg.size != len(blob) or seg.fmt != table.fmt or seg.period_us != table.period_us:
            raise XcpMasterError(f"the controller runs {seg.fmt} tables of {seg.period_us} us ({seg.size} bytes); "
                                 f"this one is {table.fmt}, {table.period_us} us ({len(blob)} bytes)")
        ecu = self.page(True)
        spare = 2 if ecu == 1 else 1
        self.set_page(spare, ecu=False)
        if self.page(False) != spare:
            raise XcpMasterError(f"SET_CAL_PAGE XCP {spare}: GET_CAL_PAGE says page {self.page(False)}")
        self.write(seg.address, blob)
        if progress:
            progress("written")
        crc = self.checksum(seg.address, len(blob) - 4)
        if crc != table.crc32:
            raise XcpMasterError(f"BUILD_CHECKSUM of page {spare}: 0x{crc:08X}, the table's CRC-32 is "
                                 f"0x{table.crc32:08X}")
        back = self.read(seg.address, len(blob))
        if back != blob:
            at = next(i for i, (a, b) in enumerate(zip(back, blob)) if a != b)
            raise XcpMasterError(f"page {spare} read back differs from the table at byte {at}")
        before = self.measure()
        self.set_page(spare, ecu=True)
        deadline = time.monotonic() + wait_s
        meas = self.measure()
        while meas["ecu_page"] != spare and time.monotonic() < deadline:
            time.sleep(0.01)
            meas = self.measure()
        done = meas["ecu_page"] == spare
        return {"page": spare, "previous_page": ecu, "crc32": crc, "bytes": len(blob),
                "commands": self.sent - sent_before, "switched": done,
                "switch_tick": meas["switch_tick"] if done else None, "fw_tick_before": before["fw_tick"]}

    def record(self, signals: list[str], duration_s: float, prescaler: int = 1) -> tuple[list[str], list[tuple]]:
        """DAQ of measurement-block fields at the tick event: (names, rows of values), fw_tick first in every
        row; where the slave timestamps its DTOs (GET_DAQ_PROCESSOR_INFO), ``TIME`` (the slave's clock at the
        tick, in us, unwrapped) before it."""
        self.need("daq", "record")
        m = self.m
        info = self._do("GET_DAQ_PROCESSOR_INFO", m.getDaqProcessorInfo)
        stamped = bool(int(info.daqProperties.timestampSupported)) if hasattr(info, "daqProperties") else False
        names, odts = daq_plan(signals, stamped)
        self._do("FREE_DAQ", m.freeDaq)
        self._do("ALLOC_DAQ", m.allocDaq, 1)
        self._do("ALLOC_ODT", m.allocOdt, 0, len(odts))
        for k, odt in enumerate(odts):
            self._do("ALLOC_ODT_ENTRY", m.allocOdtEntry, 0, k, len(odt))
        for k, odt in enumerate(odts):
            self._do("SET_DAQ_PTR", m.setDaqPtr, 0, k, 0)
            for address, size in odt:
                self._do(f"WRITE_DAQ 0x{address:08X}", m.writeDaq, 0xFF, size, 0, address)
        self._do("SET_DAQ_LIST_MODE", m.setDaqListMode, X.DAQ_TIMESTAMP if stamped else 0, 0, 0, prescaler, 0)
        self.policy.frames.clear()
        self._do("START_STOP_DAQ_LIST", m.startStopDaqList, 1, 0)
        time.sleep(duration_s)
        self._do("START_STOP_DAQ_LIST", m.startStopDaqList, 0, 0)
        time.sleep(0.05)
        frames = list(self.policy.frames)
        self._do("FREE_DAQ", m.freeDaq)
        rows = daq_rows(frames, names, odts, stamped)
        return ([TIME] if stamped else []) + names, rows


_FIELDS = {f[0]: f for f in X.MEAS_FIELDS}


TIME = "slave_time_us"  # the column of the DTO timestamps


def daq_plan(signals: list[str], stamped: bool = False) -> tuple[list[str], list[list[tuple[int, int]]]]:
    """(the variables recorded, fw_tick first; the ODTs: entries (address,
    size)): their bytes packed into ODTs of 7 (the first of 3 where the DTO
    carries the 4-byte timestamp), a variable spanning two where it must
    (byte granularity)."""
    names = ["fw_tick"] + [s for s in signals if s != "fw_tick"]
    for s in names:
        if s not in _FIELDS:
            raise XcpMasterError(f"--signals: no firmware variable {s!r} (there are: {', '.join(_FIELDS)})")
    odts, cur, room = [], [], X.ODT_BYTES - (X.TIMESTAMP_BYTES if stamped else 0)
    for s in names:
        _, code, offset, _ = _FIELDS[s]
        address, size = X.MEAS_ADDR + offset, struct.calcsize(code)
        while size:
            k = min(size, room)
            cur.append((address, k))
            address, size, room = address + k, size - k, room - k
            if room == 0:
                odts.append(cur)
                cur, room = [], X.ODT_BYTES
    if cur:
        odts.append(cur)
    if len(odts) > X.MAX_ODT:
        raise XcpMasterError(f"--signals: {len(names)} variables need {len(odts)} ODTs, the slave has {X.MAX_ODT}")
    return names, odts


def daq_rows(frames, names: list[str], odts, stamped: bool = False) -> list[tuple]:
    """The samples in DTOs (PID first; ODT 0's timestamp after it where ``stamped``): ODT 0, 1, ... in order,
    each whole; a sample with one missing is dropped. Stamped rows start with the timestamp, its 32 bits
    unwrapped."""
    record = struct.Struct("<" + ("I" if stamped else "") + "".join(_FIELDS[s][1] for s in names))
    sizes = [sum(k for _, k in odt) for odt in odts]
    sizes[0] += X.TIMESTAMP_BYTES if stamped else 0
    rows, part = [], None
    wraps, last = 0, None
    for f in frames:
        pid = f[0]
        if pid == 0:
            part = bytearray()
        if part is None or pid >= len(odts) or len(f) < 1 + sizes[pid] or len(part) != sum(sizes[:pid]):
            part = None
            continue
        part += f[1:1 + sizes[pid]]
        if pid == len(odts) - 1:
            row = record.unpack(part)
            part = None
            if stamped:
                if last is not None and row[0] < last:
                    wraps += 1
                last = row[0]
                row = (row[0] + (wraps << 32), *row[1:])
            rows.append(row)
    return rows
