"""The controller node's XCP-on-CAN slave (ASAM MCD-1 XCP 1.x, classic CAN:
MAX_CTO = MAX_DTO = 8), as ``firmware_model/c/fa_xcp.c`` does it in C: the
calibration pages of the gain table and the measurement of the tick's
variables, for a master such as pyxcp, INCA or CANape (``docs/reference/xcp.md``).

The address space (address extension 0, byte granularity, Intel order) is
logical, the same in every node (the Python node, the C node, the
Cortex-M4 image and a board that links ``fa_xcp.c``):

* ``CAL_ADDR`` .. + the table's size: segment 0, the gain table exactly as
  flashed (the ``.bin`` layout: header, values, CRC-32). Three pages: 0 is
  the reference (the table the node started with, read-only), 1 and 2 are
  working pages, initialised as copies of page 0. The master reads and
  writes the page it selected for XCP access; the loop runs the ECU page.
* ``MEAS_ADDR`` .. + ``MEAS.size``: the measurement block, read-only
  (:data:`MEAS_FIELDS`), what the last tick computed.

A page becomes the ECU page only if it is a table the firmware can run:
the header of the reference (magic, layout, format, dimensions, period),
a shift its scaling can take, finite values, and its CRC-32. The switch
happens at the next tick that runs the controller
(:meth:`firmware_model.firmware.Firmware.set_gains`: the integrators are
carried over so that the command does not jump). Pages that are the ECU page
(or about to be) and page 0 are write-protected.

One DAQ event, the control tick: after each tick that answered a FA_SYNC,
every running DAQ list whose prescaler divides the tick count sends its ODTs
(PID = absolute ODT number), after the command and status frames. DAQ
entries lie in the measurement block.
"""

from __future__ import annotations

import hmac
import os
import struct
import zlib

from firmware_model import xcp_key as KEY
from firmware_model.errors import FirmwareError

RX_ID = 0x7F0  # master -> slave (CMD)
TX_ID = 0x7F1  # slave -> master (RES, ERR, DAQ)
CAL_ADDR = 0x00010000
MEAS_ADDR = 0x00020000
N_PAGES = 3
MAX_DAQ, MAX_ODT, MAX_ENTRIES = 4, 8, 32  # fa_xcp.h FA_XCP_MAX_*
ODT_BYTES = 7  # data bytes of a DTO after its PID (classic CAN)
BUS_BUDGET = 0.20  # what XCP may take of the bitrate, at worst-case stuffing (docs/reference/xcp.md)
# the measurement block: (name, struct code, offset, what it is)
MEAS_FIELDS = (
    ("fw_tick", "I", 0, "ticks the node answered since power-on or its session's start"),
    ("mode", "B", 4, "FA_STATUS mode: 0 init, 1 run, 2 safe, 3 fault"),
    ("ecu_page", "B", 5, "the calibration page the loop runs"),
    ("xcp_page", "B", 6, "the page the master reads and writes"),
    ("format", "B", 7, "fa_format_t: 0 float64, 1 float32, 2 q31, 3 q15"),
    ("code1", "i", 8, "joint 1 DAC code of the last command"),
    ("code2", "i", 12, "joint 2 DAC code of the last command"),
    *((f"count{j + 1}", "i", 16 + 4 * j, f"encoder {j + 1} count, extended to 32 bits") for j in range(4)),
    *((f"state{j}", "I", 32 + 4 * j, f"state element {j} of the last tick (raw: q31, or float32 bits)")
      for j in range(10)),
    ("rx_errors", "I", 72, "frames rejected"),
    ("safe_entries", "I", 76, "entries into the safe state"),
    ("switch_tick", "I", 80, "fw_tick of the first tick that ran the ECU page (0: the page it started with)"),
)
MEAS = struct.Struct("<IBBBBii4i10IIII")
LAYOUT_MAGIC = 0x4C504358  # fa_xcp.h FA_XCP_LAYOUT_MAGIC: the fa_xcp_layout table of a build


def layout_words() -> list[int]:
    """What fa_xcp_layout holds when a build lays the block out as MEAS_FIELDS says."""
    return [LAYOUT_MAGIC, CAL_ADDR, MEAS_ADDR, MEAS.size, *(f[2] for f in MEAS_FIELDS)]


def read_layout(words: list[int]) -> dict[str, int]:
    """The measurement addresses (name -> address) of a build's fa_xcp_layout; ValueError if it is not one."""
    if len(words) != 4 + len(MEAS_FIELDS) or words[0] != LAYOUT_MAGIC:
        raise ValueError("not an fa_xcp_layout table")
    if words[1] != CAL_ADDR or words[3] != MEAS.size:
        raise ValueError(f"a map this tool does not know (calibration at 0x{words[1]:08X}, a {words[3]}-byte block)")
    return {f[0]: words[2] + off for f, off in zip(MEAS_FIELDS, words[4:])}
assert MEAS.size == 84 and [f[2] for f in MEAS_FIELDS] == sorted(f[2] for f in MEAS_FIELDS)

# commands (PIDs) and error codes of the standard
CMD = dict(CONNECT=0xFF, DISCONNECT=0xFE, GET_STATUS=0xFD, SYNCH=0xFC, GET_COMM_MODE_INFO=0xFB, SET_MTA=0xF6,
           UPLOAD=0xF5, SHORT_UPLOAD=0xF4, BUILD_CHECKSUM=0xF3, DOWNLOAD=0xF0, SET_CAL_PAGE=0xEB,
           GET_CAL_PAGE=0xEA, COPY_CAL_PAGE=0xE4, SET_DAQ_PTR=0xE2, WRITE_DAQ=0xE1, SET_DAQ_LIST_MODE=0xE0,
           START_STOP_DAQ_LIST=0xDE, START_STOP_SYNCH=0xDD, GET_DAQ_PROCESSOR_INFO=0xDA,
           GET_DAQ_RESOLUTION_INFO=0xD9, FREE_DAQ=0xD6, ALLOC_DAQ=0xD5, ALLOC_ODT=0xD4, ALLOC_ODT_ENTRY=0xD3,
           GET_SEED=0xF8, UNLOCK=0xF7)
ERR = dict(CMD_SYNCH=0x00, DAQ_ACTIVE=0x11, CMD_UNKNOWN=0x20, CMD_SYNTAX=0x21, OUT_OF_RANGE=0x22,
           WRITE_PROTECTED=0x23, ACCESS_DENIED=0x24, ACCESS_LOCKED=0x25, PAGE_NOT_VALID=0x26, MODE_NOT_VALID=0x27,
           SEGMENT_NOT_VALID=0x28, SEQUENCE=0x29, DAQ_CONFIG=0x2A, MEMORY_OVERFLOW=0x30, VERIFY=0x32)
ERR_NAMES = {v: f"ERR_{k}" for k, v in ERR.items()}
RESOURCE = KEY.CAL_PAG | KEY.DAQ  # the resources the slave has; with a secret, each locked at CONNECT
# the commands each resource protects (the standard's lists, of the commands this slave has)
PROTECTED = {KEY.CAL_PAG: {0xF0, 0xEB, 0xEA, 0xE4},
             KEY.DAQ: {0xE2, 0xE1, 0xE0, 0xDE, 0xDD, 0xDA, 0xD9, 0xD6, 0xD5, 0xD4, 0xD3}}
COMM_MODE_BASIC = 0x80  # Intel order, byte granularity, no block mode, GET_COMM_MODE_INFO available
DAQ_PROPERTIES = 0x13  # dynamic DAQ configuration, prescaler supported, timestamps supported
TIMESTAMP_BYTES = 4
TIMESTAMP_MODE = 0x30 | TIMESTAMP_BYTES  # GET_DAQ_RESOLUTION_INFO: unit 1 us (3 << 4), 4 bytes, not fixed
DAQ_TIMESTAMP = 0x10  # SET_DAQ_LIST_MODE: the list's first DTO of a sample carries the slave's time
CRC_32 = 0x09  # BUILD_CHECKSUM type XCP_CRC_32: zlib's CRC-32
# the length a command needs (PID included), where it needs more than its PID
_NEED = {0xF8: 3, 0xF7: 2, 0xFF: 2, 0xF6: 8, 0xF5: 2, 0xF4: 8, 0xF3: 8, 0xF0: 2, 0xEB: 4, 0xEA: 3, 0xE4: 5, 0xE2: 6, 0xE1: 8,
         0xE0: 8, 0xDE: 4, 0xDD: 2, 0xD5: 4, 0xD4: 5, 0xD3: 6}
# DAQ configuration sequence: FREE_DAQ, then ALLOC_DAQ, ALLOC_ODT, ALLOC_ODT_ENTRY, in this order
_FREED, _DAQ, _ODT, _ENTRY = 0, 1, 2, 3
_MODE_OK = DAQ_TIMESTAMP  # SET_DAQ_LIST_MODE bits this slave takes: the timestamp (DAQ direction, PID on)


class XcpError(FirmwareError):
    exit_code = 1
    label = "XCP slave"
    def __init__(self, code: int):
        self.code = code


class _DaqList:
    __slots__ = ("odts", "prescaler", "selected", "running", "timestamp")

    def __init__(self):
        self.odts: list[list[list[int]]] = []  # per ODT: entries [address, size]; size 0: not written
        self.prescaler, self.selected, self.running, self.timestamp = 1, False, False, False


class XcpSlave:
    """The slave of one node. ``table``: the reference page's bytes (the
    ``.bin`` of the table the node runs), or b"" (no calibration segment:
    a float64 firmware given bare gains). ``check_page(data)``: None if the
    node can run that table, else why not; ``measure()``: the measurement
    block's bytes now."""

    def __init__(self, table: bytes, check_page, measure, rx_id: int = RX_ID, tx_id: int = TX_ID,
                 secret: bytes | None = None, nonce: bytes | None = None, key_function=KEY.key,
                 period_us: int = 1000):
        self.rx_id, self.tx_id = rx_id, tx_id
        self.period_us = period_us  # the DTO timestamp: fw_tick x period_us, in us (the slave's clock at the tick)
        self.protect(secret, nonce, key_function)
        self.reference = bytes(table)
        self.check_page, self.measure = check_page, measure
        self.pages = [bytearray(self.reference) for _ in range(N_PAGES)]
        self.ecu_page = 0
        self.pending: int | None = None  # a page to run from the next tick
        self.switch_tick = 0
        self.power_on()

    def protect(self, secret: bytes | None, nonce: bytes | None = None, key_function=KEY.key) -> None:
        """Lock CAL/PAG and DAQ at every CONNECT behind seed and key with a 16-byte secret (None: open).
        ``nonce``: the 8 bytes the seeds start from (None: drawn from the OS); ``key_function(secret,
        resource, seed)``: the key (:func:`firmware_model.xcp_key.key`)."""
        if secret is not None and len(secret) != KEY.SECRET_BYTES:
            raise ValueError(f"an XCP secret is {KEY.SECRET_BYTES} bytes")
        self.secret = None if secret is None else bytes(secret)
        self.nonce = os.urandom(KEY.NONCE_BYTES) if nonce is None else bytes(nonce)
        self.key_function = key_function
        self.seeds_given = 0  # since power-on: a seed never repeats
        self.locked = 0
        self._seed = self._key = None

    def power_on(self) -> None:
        """Power-on state of the XCP side (also DISCONNECT's, but pages kept)."""
        self.connected = False
        self.locked = 0
        self._seed = None  # (resource, seed, bytes sent) of the last GET_SEED
        self._key = None  # the UNLOCK bytes so far
        self.xcp_page = 0
        self.mta = 0
        self._free_daq()

    def _free_daq(self) -> None:
        self.daq: list[_DaqList] = []
        self.daq_state = _FREED
        self.ptr: tuple[int, int, int] | None = None
        self.n_odt = self.n_entries = 0

    # -- commands ---------------------------------------------------------------------------------------
    def on_command(self, data: bytes) -> list[tuple[int, bytes]]:
        """One CMD frame; the RES or ERR to send (nothing while disconnected,
        except to CONNECT, as the standard says)."""
        if not data:
            return []
        pid = data[0]
        if not self.connected and pid != CMD["CONNECT"]:
            return []
        try:
            if self.locked and any(pid in cmds for r, cmds in PROTECTED.items() if self.locked & r):
                raise XcpError(ERR["ACCESS_LOCKED"])
            if len(data) < _NEED.get(pid, 1):  # a command of its own (_NEED names only those) cut short
                raise XcpError(ERR["CMD_SYNTAX"])
            handler = _HANDLERS.get(pid)
            if handler is None:
                raise XcpError(ERR["CMD_UNKNOWN"])
            reply = b"\xFF" + handler(self, data)
        except XcpError as e:
            reply = bytes((0xFE, e.code))
            if getattr(e, "disconnect", False):  # a wrong key ends the session
                self.power_on()
        return [(self.tx_id, reply)]

    def _connect(self, d):
        if d[1] > 1:
            raise XcpError(ERR["OUT_OF_RANGE"])
        self.connected = True
        self.locked = RESOURCE if self.secret is not None else 0
        self._seed = self._key = None
        return bytes((RESOURCE, COMM_MODE_BASIC, 8)) + struct.pack("<H", 8) + bytes((1, 1))

    def _disconnect(self, d):
        self.power_on()
        return b""

    def _status(self, d):
        running = any(q.running for q in self.daq)
        return bytes((0x40 if running else 0, self.locked, 0)) + struct.pack("<H", 0)

    # -- resource protection ----------------------------------------------------------------------------
    def _get_seed(self, d):
        mode, resource = d[1], d[2]
        if mode == 0:
            if resource not in (KEY.CAL_PAG, KEY.DAQ):
                raise XcpError(ERR["OUT_OF_RANGE"])  # exactly one resource this slave has
            self._key = None
            if not self.locked & resource:
                self._seed = None
                return b"\x00"  # unprotected: a seed of length 0
            s = KEY.seed(self.secret, self.nonce, self.seeds_given)
            self.seeds_given += 1
            self._seed = [resource, s, 0]
        elif mode == 1:
            if self._seed is None or self._seed[2] in (0, KEY.SEED_BYTES):
                raise XcpError(ERR["SEQUENCE"])
        else:
            raise XcpError(ERR["OUT_OF_RANGE"])
        _, s, at = self._seed
        part = s[at:at + 6]
        self._seed[2] = at + len(part)
        return bytes((KEY.SEED_BYTES - at,)) + part

    def _unlock(self, d):
        n = d[1]
        if self._seed is None or self._seed[2] != KEY.SEED_BYTES:
            raise XcpError(ERR["SEQUENCE"])  # no GET_SEED, or its seed not all fetched
        got = self._key or b""
        if got and n != KEY.KEY_BYTES - len(got):
            raise XcpError(ERR["SEQUENCE"])  # the remaining length is what is left to send
        if not got and n != KEY.KEY_BYTES:
            raise self._wrong_key()
        part = d[2:2 + min(n, 6)]
        if len(part) != min(n, 6):
            raise XcpError(ERR["CMD_SYNTAX"])
        got += part
        if len(got) < KEY.KEY_BYTES:
            self._key = got
            return bytes((self.locked,))
        resource, s, _ = self._seed
        self._seed = self._key = None
        if not hmac.compare_digest(got, self.key_function(self.secret, resource, s)):
            raise self._wrong_key()
        self.locked &= ~resource
        return bytes((self.locked,))

    def _wrong_key(self) -> XcpError:
        e = XcpError(ERR["ACCESS_LOCKED"])
        e.disconnect = True
        return e

    def _synch(self, d):
        raise XcpError(ERR["CMD_SYNCH"])

    def _comm_mode_info(self, d):
        return bytes((0, 0, 0, 0, 0, 0, 0x10))

    def _set_mta(self, d):
        if d[3] != 0:
            raise XcpError(ERR["OUT_OF_RANGE"])
        (self.mta,) = struct.unpack_from("<I", d, 4)
        return b""

    def _region(self, address: int, n: int, write: bool) -> tuple[bytearray | bytes, int]:
        """(the memory, offset) of n bytes at an address, or the error."""
        size = len(self.reference)
        if size and CAL_ADDR <= address and address + n <= CAL_ADDR + size:
            if write and self._protected(self.xcp_page):
                raise XcpError(ERR["WRITE_PROTECTED"])
            return self.pages[self.xcp_page], address - CAL_ADDR
        if MEAS_ADDR <= address and address + n <= MEAS_ADDR + MEAS.size:
            if write:
                raise XcpError(ERR["WRITE_PROTECTED"])
            return self.measure(), address - MEAS_ADDR
        raise XcpError(ERR["OUT_OF_RANGE"])

    def _protected(self, page: int) -> bool:
        return page == 0 or page == self.ecu_page or page == self.pending

    def _read(self, n: int) -> bytes:
        if not 1 <= n <= 7:
            raise XcpError(ERR["OUT_OF_RANGE"])
        mem, at = self._region(self.mta, n, False)
        self.mta = (self.mta + n) & 0xFFFFFFFF
        return bytes(mem[at:at + n])

    def _upload(self, d):
        return self._read(d[1])

    def _short_upload(self, d):
        if d[3] != 0:
            raise XcpError(ERR["OUT_OF_RANGE"])
        n = d[1]
        if not 1 <= n <= 7:
            raise XcpError(ERR["OUT_OF_RANGE"])
        (self.mta,) = struct.unpack_from("<I", d, 4)
        return self._read(n)

    def _checksum(self, d):
        (n,) = struct.unpack_from("<I", d, 4)
        if n == 0 or self.mta + n > 0xFFFFFFFF:
            raise XcpError(ERR["OUT_OF_RANGE"])
        mem, at = self._region(self.mta, n, False)
        crc = zlib.crc32(bytes(mem[at:at + n])) & 0xFFFFFFFF
        self.mta = (self.mta + n) & 0xFFFFFFFF
        return bytes((CRC_32, 0, 0)) + struct.pack("<I", crc)

    def _download(self, d):
        n = d[1]
        if not 1 <= n <= 6:
            raise XcpError(ERR["OUT_OF_RANGE"])
        if len(d) < 2 + n:
            raise XcpError(ERR["CMD_SYNTAX"])
        mem, at = self._region(self.mta, n, True)
        mem[at:at + n] = d[2:2 + n]
        self.mta = (self.mta + n) & 0xFFFFFFFF
        return b""

    def _segment(self, segment: int) -> None:
        if segment != 0 or not self.reference:
            raise XcpError(ERR["SEGMENT_NOT_VALID"])

    def _set_cal_page(self, d):
        mode, segment, page = d[1], d[2], d[3]
        if mode & ~0x83 or not mode & 0x03:
            raise XcpError(ERR["MODE_NOT_VALID"])
        if not mode & 0x80:
            self._segment(segment)
        elif not self.reference:
            raise XcpError(ERR["SEGMENT_NOT_VALID"])
        if page >= N_PAGES:
            raise XcpError(ERR["PAGE_NOT_VALID"])
        if mode & 0x01 and page != (self.ecu_page if self.pending is None else self.pending):
            if self.check_page(bytes(self.pages[page])) is not None:
                raise XcpError(ERR["VERIFY"])
            self.pending = None if page == self.ecu_page else page
        if mode & 0x02:
            self.xcp_page = page
        return b""

    def _get_cal_page(self, d):
        mode, segment = d[1], d[2]
        if mode not in (0x01, 0x02):
            raise XcpError(ERR["MODE_NOT_VALID"])
        self._segment(segment)
        return bytes((0, 0, self.ecu_page if mode == 0x01 else self.xcp_page))

    def _copy_cal_page(self, d):
        ss, sp, ds, dp = d[1], d[2], d[3], d[4]
        self._segment(ss)
        self._segment(ds)
        if sp >= N_PAGES or dp >= N_PAGES:
            raise XcpError(ERR["PAGE_NOT_VALID"])
        if self._protected(dp):
            raise XcpError(ERR["WRITE_PROTECTED"])
        self.pages[dp][:] = self.pages[sp]
        return b""

    # -- DAQ ------------------------------------------------------------------------------------------------
    def _processor_info(self, d):
        return bytes((DAQ_PROPERTIES,)) + struct.pack("<HH", MAX_DAQ, 1) + bytes((0, 0))

    def _resolution_info(self, d):
        return bytes((1, ODT_BYTES, 1, 0, TIMESTAMP_MODE)) + struct.pack("<H", 1)

    def _free(self, d):
        self._free_daq()
        return b""

    def _alloc_daq(self, d):
        (n,) = struct.unpack_from("<H", d, 2)
        if self.daq_state != _FREED:
            raise XcpError(ERR["SEQUENCE"])
        if n > MAX_DAQ:
            raise XcpError(ERR["MEMORY_OVERFLOW"])
        self.daq = [_DaqList() for _ in range(n)]
        self.daq_state = _DAQ
        return b""

    def _alloc_odt(self, d):
        (q,) = struct.unpack_from("<H", d, 2)
        n = d[4]
        if self.daq_state not in (_DAQ, _ODT):
            raise XcpError(ERR["SEQUENCE"])
        if q >= len(self.daq):
            raise XcpError(ERR["OUT_OF_RANGE"])
        if self.daq[q].odts:  # once a list (its ODTs are one block)
            raise XcpError(ERR["SEQUENCE"])
        if self.n_odt + n > MAX_ODT:
            raise XcpError(ERR["MEMORY_OVERFLOW"])
        self.daq[q].odts.extend([] for _ in range(n))
        self.n_odt += n
        self.daq_state = _ODT
        return b""

    def _alloc_entry(self, d):
        (q,) = struct.unpack_from("<H", d, 2)
        odt, n = d[4], d[5]
        if self.daq_state not in (_ODT, _ENTRY):
            raise XcpError(ERR["SEQUENCE"])
        if q >= len(self.daq) or odt >= len(self.daq[q].odts):
            raise XcpError(ERR["OUT_OF_RANGE"])
        if self.daq[q].odts[odt]:  # once an ODT
            raise XcpError(ERR["SEQUENCE"])
        if self.n_entries + n > MAX_ENTRIES:
            raise XcpError(ERR["MEMORY_OVERFLOW"])
        self.daq[q].odts[odt].extend([0, 0] for _ in range(n))
        self.n_entries += n
        self.daq_state = _ENTRY
        return b""

    def _set_ptr(self, d):
        (q,) = struct.unpack_from("<H", d, 2)
        odt, entry = d[4], d[5]
        if q >= len(self.daq) or odt >= len(self.daq[q].odts) or entry >= len(self.daq[q].odts[odt]):
            raise XcpError(ERR["OUT_OF_RANGE"])
        if self.daq[q].running:
            raise XcpError(ERR["DAQ_ACTIVE"])
        self.ptr = (q, odt, entry)
        return b""

    def _write_daq(self, d):
        if self.ptr is None:
            raise XcpError(ERR["SEQUENCE"])
        bit, size, ext = d[1], d[2], d[3]
        (address,) = struct.unpack_from("<I", d, 4)
        q, odt, entry = self.ptr
        entries = self.daq[q].odts[odt]
        if entry >= len(entries):
            raise XcpError(ERR["OUT_OF_RANGE"])
        if bit != 0xFF or ext != 0 or not 1 <= size <= ODT_BYTES:
            raise XcpError(ERR["OUT_OF_RANGE"])
        if self.daq[q].running:
            raise XcpError(ERR["DAQ_ACTIVE"])
        if sum(e[1] for i, e in enumerate(entries) if i != entry) + size > ODT_BYTES:
            raise XcpError(ERR["DAQ_CONFIG"])
        if not MEAS_ADDR <= address <= MEAS_ADDR + MEAS.size - size:
            raise XcpError(ERR["OUT_OF_RANGE"])  # DAQ measures the measurement block only
        entries[entry][0], entries[entry][1] = address, size
        self.ptr = (q, odt, entry + 1)
        return b""

    def _set_mode(self, d):
        mode = d[1]
        q, event = struct.unpack_from("<HH", d, 2)
        prescaler = d[6]
        if q >= len(self.daq):
            raise XcpError(ERR["OUT_OF_RANGE"])
        if mode & ~_MODE_OK:
            raise XcpError(ERR["MODE_NOT_VALID"])
        if event != 0 or prescaler == 0:
            raise XcpError(ERR["OUT_OF_RANGE"])
        if self.daq[q].running:
            raise XcpError(ERR["DAQ_ACTIVE"])
        self.daq[q].prescaler = prescaler
        self.daq[q].timestamp = bool(mode & DAQ_TIMESTAMP)
        return b""

    def _first_pid(self, q: int) -> int:
        return sum(len(x.odts) for x in self.daq[:q])

    def _start_stop(self, d):
        mode = d[1]
        (q,) = struct.unpack_from("<H", d, 2)
        if mode > 2:
            raise XcpError(ERR["MODE_NOT_VALID"])
        if q >= len(self.daq):
            raise XcpError(ERR["OUT_OF_RANGE"])
        lst = self.daq[q]
        if mode and not (lst.odts and all(e[1] for odt in lst.odts for e in odt) and all(lst.odts)):
            raise XcpError(ERR["DAQ_CONFIG"])
        if mode and lst.timestamp and sum(e[1] for e in lst.odts[0]) > ODT_BYTES - TIMESTAMP_BYTES:
            raise XcpError(ERR["DAQ_CONFIG"])  # the first DTO has the timestamp's 4 bytes fewer
        if mode == 0:
            lst.running = lst.selected = False
        elif mode == 1:
            lst.running = True
        else:
            lst.selected = True
        return bytes((self._first_pid(q),))

    def _start_stop_synch(self, d):
        mode = d[1]
        if mode > 2:
            raise XcpError(ERR["MODE_NOT_VALID"])
        for lst in self.daq:
            if mode == 0:
                lst.running = lst.selected = False
            elif lst.selected:
                lst.running = mode == 1
                lst.selected = False
        return b""

    # -- the tick event -------------------------------------------------------------------------------------
    def daq_frames(self, fw_tick: int) -> list[tuple[int, bytes]]:
        """The DTOs of the tick event (the tick the node has just answered)."""
        out = []
        pid = 0
        mem = None
        for lst in self.daq:
            if lst.running and fw_tick % lst.prescaler == 0:
                for k, odt in enumerate(lst.odts):
                    data = bytearray((pid + k,))
                    if k == 0 and lst.timestamp:
                        data += struct.pack("<I", (fw_tick * self.period_us) & 0xFFFFFFFF)
                    if mem is None:
                        mem = self.measure()
                    for address, size in odt:
                        at = address - MEAS_ADDR
                        data += mem[at:at + size]
                    out.append((self.tx_id, bytes(data)))
            pid += len(lst.odts)
        return out

    def take_pending(self) -> bytes | None:
        """At a tick that runs the controller: the table of the page to switch
        to, if one is pending (the page becomes the ECU page)."""
        if self.pending is None:
            return None
        page, self.pending = self.pending, None
        self.ecu_page = page
        return bytes(self.pages[page])


_HANDLERS = {CMD["CONNECT"]: XcpSlave._connect, CMD["DISCONNECT"]: XcpSlave._disconnect,
             CMD["GET_STATUS"]: XcpSlave._status, CMD["SYNCH"]: XcpSlave._synch,
             CMD["GET_COMM_MODE_INFO"]: XcpSlave._comm_mode_info, CMD["SET_MTA"]: XcpSlave._set_mta,
             CMD["UPLOAD"]: XcpSlave._upload, CMD["SHORT_UPLOAD"]: XcpSlave._short_upload,
             CMD["BUILD_CHECKSUM"]: XcpSlave._checksum, CMD["DOWNLOAD"]: XcpSlave._download,
             CMD["SET_CAL_PAGE"]: XcpSlave._set_cal_page, CMD["GET_CAL_PAGE"]: XcpSlave._get_cal_page,
             CMD["COPY_CAL_PAGE"]: XcpSlave._copy_cal_page, CMD["SET_DAQ_PTR"]: XcpSlave._set_ptr,
             CMD["WRITE_DAQ"]: XcpSlave._write_daq, CMD["SET_DAQ_LIST_MODE"]: XcpSlave._set_mode,
             CMD["START_STOP_DAQ_LIST"]: XcpSlave._start_stop, CMD["START_STOP_SYNCH"]: XcpSlave._start_stop_synch,
             CMD["GET_DAQ_PROCESSOR_INFO"]: XcpSlave._processor_info,
             CMD["GET_DAQ_RESOLUTION_INFO"]: XcpSlave._resolution_info, CMD["FREE_DAQ"]: XcpSlave._free,
             CMD["ALLOC_DAQ"]: XcpSlave._alloc_daq, CMD["ALLOC_ODT"]: XcpSlave._alloc_odt,
             CMD["ALLOC_ODT_ENTRY"]: XcpSlave._alloc_entry, CMD["GET_SEED"]: XcpSlave._get_seed,
             CMD["UNLOCK"]: XcpSlave._unlock}
assert set(_NEED) <= set(_HANDLERS)
