"""The emulated MCU's hot path in C: ``build/board/libmcu_models.so`` (``make
board``, from ``firmware_model/board/mcu_models.c``), loaded through ctypes.

It holds the NVIC and system control space, exception entry and return,
bxCAN1 and the loop that runs the core until it sleeps, on the unicorn engine
:class:`firmware_model.board.mcu.Mcu` made: the same rules as the Python
models (:class:`~firmware_model.board.mcu.Scs`, ``Mcu._enter``,
``Mcu._return``, ``Mcu.run``, :class:`~firmware_model.board.peripherals.BxCan`),
which stay the reference (``Mcu(models="python")``) and which
``tests/test_board.py`` holds the two to, frame for frame and stamp for
stamp. RCC, FLASH, GPIOD and TIM2 stay Python models on unicorn's Python
callbacks: the start-up and the heartbeat timer touch them, the frames do
not.

* :class:`CModels`: the library's calls, and its state through a ctypes view;
* :class:`SharedClock`: the Python models' clock, with its time and its
  sequence numbers in the C core, so that the bxCAN's events and the timer's
  come in one order;
* :class:`CBxCan`: what the Python side asks of the bxCAN (its mode, its
  counters, its filters, a frame received) answered from the C state.
"""

from __future__ import annotations

import ctypes
import pathlib

from firmware_model.board import peripherals as P

ROOT = pathlib.Path(__file__).resolve().parents[2]
LIBRARY = ROOT / "build" / "board" / "libmcu_models.so"
SOURCES = [pathlib.Path(__file__).resolve().parent / "mcu_models.c"]

# what the core's calls return (mcu_models.c RUN_*)
RUN_ASLEEP, RUN_PY_EVENT, RUN_PY_STOP, RUN_UC_ERROR, RUN_OTHER_STOP = 0, 1, 2, 3, 4
RUN_PSP_ENTRY, RUN_STACK_OUT, RUN_RET_OUTSIDE, RUN_RET_PSP, RUN_STACK_OVERFLOW, RUN_NO_VECTOR = 5, 6, 7, 8, 9, 10
COUNT_NAMES = ("received", "filtered_out", "overruns", "sent", "aborted", "not_received_mode", "bit_timing_mismatch")
MODES = (P.SLEEP, P.INIT, P.NORMAL)
SENT_MAX = 256


class _Sent(ctypes.Structure):
    _fields_ = [("t_ns", ctypes.c_int64), ("id", ctypes.c_uint32), ("ext", ctypes.c_uint8), ("len", ctypes.c_uint8),
                ("pad", ctypes.c_uint8 * 2), ("data", ctypes.c_uint8 * 8)]


class _State(ctypes.Structure):
    """The leading fields of mcu_models.c's mcu_t, in its order."""

    _fields_ = [("now_ns", ctypes.c_int64), ("seq", ctypes.c_int64), ("counts", ctypes.c_uint64 * 7),
                ("mode", ctypes.c_int32), ("sending", ctypes.c_int32), ("fifo_n", ctypes.c_int32 * 2),
                ("box_full", ctypes.c_int32 * 3), ("exceptions_taken", ctypes.c_uint32),
                ("sleeping", ctypes.c_uint32), ("n_sent", ctypes.c_uint32), ("err", ctypes.c_uint32),
                ("pc", ctypes.c_uint32), ("info", ctypes.c_uint32), ("sent", _Sent * SENT_MAX)]


_lib = None


def library(error=P.McuError):
    """The core's library, loaded once a process (after unicorn's, whose engine it drives)."""
    global _lib
    if _lib is None:
        from firmware_model.pil import require_built

        require_built(LIBRARY, SOURCES, "board", error)
        # linked to the wheel's libunicorn.so.2 by its path: the dynamic loader gives it the instance unicorn's
        # Python side loaded, whose engines it drives
        lib = ctypes.CDLL(str(LIBRARY))
        vp, i32, i64, u32, f64 = ctypes.c_void_p, ctypes.c_int, ctypes.c_int64, ctypes.c_uint32, ctypes.c_double
        for name, res, args in (
                ("mcu_new", vp, [vp, f64]), ("mcu_free", None, [vp]),
                ("mcu_map", i32, [vp, ctypes.c_uint64, u32, u32, ctypes.c_uint64]),
                ("mcu_can_define", None, [vp, u32, u32]),
                ("mcu_set_idle", None, [vp, ctypes.POINTER(u32), i32, ctypes.POINTER(u32), i32]),
                ("mcu_set_clock", None, [vp, f64, i32]), ("mcu_set_stack_limit", None, [vp, u32]),
                ("mcu_set_line", None, [vp, i32, i32]),
                ("mcu_py_stop", None, [vp]), ("mcu_reset", None, [vp]), ("mcu_run", i32, [vp]),
                ("mcu_settle_run", i32, [vp]),
                ("mcu_receive", i32, [vp, u32, i32, i32, ctypes.c_char_p, i32]),
                ("mcu_deliver", i32, [vp, u32, i32, ctypes.c_char_p, i32, ctypes.POINTER(i32)]),
                ("mcu_advance", i32, [vp, i64, i32, i64, i64]),
                ("mcu_drain", i32, [vp, i64, i32, i64, i64, ctypes.POINTER(i64)]),
                ("mcu_frames", i32, [vp, i32, ctypes.POINTER(u32), ctypes.c_char_p, ctypes.c_char_p, i64, i32, i64,
                                     i64, ctypes.POINTER(i32), ctypes.POINTER(i64), ctypes.POINTER(i64)]),
                ("mcu_can_word", i64, [vp, u32]),
                ("mcu_can_fifo", i32, [vp, i32, i32, ctypes.POINTER(u32), ctypes.c_char_p]),
                ("mcu_next_ns", i64, [vp]), ("mcu_sizeof", ctypes.c_size_t, []),
                ("mcu_can_read", u32, [vp, u32, ctypes.c_uint]), ("mcu_can_write", None, [vp, u32, ctypes.c_uint, u32]),
                ("mcu_can_fire", i32, [vp]), ("mcu_can_window", None, [vp, u32, u32])):
            fn = getattr(lib, name)
            fn.restype, fn.argtypes = res, args
        if lib.mcu_sizeof() < ctypes.sizeof(_State):
            raise error(f"{LIBRARY}: its state is smaller than this module's view of it: run `make board`")
        _lib = lib
    return _lib


def _next_event(py) -> tuple[int, int, int]:
    """The C calls' arguments for the Python side's next event ((time, sequence) or None): has, time, sequence."""
    return (0, 0, 0) if py is None else (1, py[0], py[1])


class CModels:
    """One MCU's C side, on the unicorn engine ``uc`` (its handle)."""

    def __init__(self, uc_handle, bus_bitrate: float, can: P.Registers, can_page: int, scs_base: int,
                 wfi_after, idle_loops):
        lib = self.lib = library()
        self.h = lib.mcu_new(uc_handle, float(bus_bitrate))
        if not self.h:
            raise P.McuError("the emulated MCU's core: out of memory")
        self.state = _State.from_address(self.h)
        for offset, r in can.regs.items():
            lib.mcu_can_define(self.h, offset, r.reset)
        lo = can.svd.base - can_page
        if uc_handle is None:  # the bxCAN alone: loads and stores through mcu_can_read and mcu_can_write
            lib.mcu_can_window(self.h, lo, lo + max(can.svd.size, 0x400))
        else:
            err = lib.mcu_map(self.h, can_page, lo, lo + max(can.svd.size, 0x400), scs_base)
            if err:
                raise P.McuError(f"the emulated MCU's core: unicorn refused its memory map (error {err})")
        wfi, idle = sorted(wfi_after), sorted(idle_loops)
        lib.mcu_set_idle(self.h, (ctypes.c_uint32 * len(wfi))(*wfi), len(wfi),
                         (ctypes.c_uint32 * max(len(idle), 1))(*idle), len(idle))
        lib.mcu_reset(self.h)
        self._taken = ctypes.c_int(0)
        self._target = ctypes.c_int64(0)
        self._at = ctypes.c_int(0)
        self._end = ctypes.c_int64(0)
        self._ids = (ctypes.c_uint32 * 16)()

    def close(self) -> None:
        if self.h:
            self.lib.mcu_free(self.h)
            self.h = None

    def __del__(self):
        try:
            self.close()
        except Exception:  # at interpreter exit the library may be gone
            pass

    def take_sent(self) -> list[tuple[int, int, bytes, bool]]:
        """What the bxCAN completed since the last call: (t_ns, id, data, extended)."""
        s = self.state
        n = s.n_sent
        if not n:
            return []
        out = [(e.t_ns, e.id, bytes(e.data)[:e.len], bool(e.ext)) for e in s.sent[:n]]
        s.n_sent = 0
        return out

    def deliver(self, can_id: int, data: bytes, extended: bool) -> tuple[int, bool]:
        r = self.lib.mcu_deliver(self.h, can_id, int(extended), data, len(data), ctypes.byref(self._taken))
        return r, bool(self._taken.value)

    def frames(self, frames, limit_ns: int, py) -> tuple[int, int, int, int]:
        """Frames (id, data; at most 16, 8 bytes each) one after the other, each delivered and the bus drained
        ``limit_ns`` after it: (stop, the frame it came at, that frame's drain limit, a Python-side advance's
        target for RUN_PY_EVENT)."""
        n = len(frames)
        ids = self._ids
        for i, (fid, _) in enumerate(frames):
            ids[i] = fid
        lens = bytes(len(d) for _, d in frames)
        data = b"".join(d.ljust(8, b"\0") for _, d in frames)
        r = self.lib.mcu_frames(self.h, n, ids, lens, data, limit_ns, *_next_event(py), ctypes.byref(self._at),
                                ctypes.byref(self._end), ctypes.byref(self._target))
        return r, self._at.value, self._end.value, self._target.value

    def advance(self, t_ns: int, py) -> int:
        return self.lib.mcu_advance(self.h, t_ns, *_next_event(py))

    def drain(self, end_ns: int, py) -> tuple[int, int]:
        r = self.lib.mcu_drain(self.h, end_ns, *_next_event(py), ctypes.byref(self._target))
        return r, self._target.value


class SharedClock(P.Clock):
    """:class:`~firmware_model.board.peripherals.Clock` whose time and sequence numbers are the C core's, so
    that the Python models' events (TIM2's updates) and the bxCAN's (a frame's end) come in one order: by
    time, then by the order they were asked for."""

    def __init__(self, state: _State | None = None):
        if state is not None:
            self._state = state
        super().__init__()

    @property
    def now_ns(self) -> int:
        return self._state.now_ns

    @now_ns.setter
    def now_ns(self, value: int) -> None:
        self._state.now_ns = int(value)

    @property
    def _seq(self) -> int:
        return self._state.seq

    @_seq.setter
    def _seq(self, value: int) -> None:
        self._state.seq = int(value)

    def first(self) -> tuple[int, int] | None:
        """(time, sequence number) of the next Python event, None: none."""
        if self.next_ns() is None:
            return None
        return self._due[0][0], self._due[0][1]


class CBxCan:
    """The bxCAN's state in the C core, as the Python side asks for it (``mode``, ``counts``, ``bitrate``,
    ``filters``, ``match``, ``receive``): the filter and bit-rate rules are read through a Python model
    (:class:`~firmware_model.board.peripherals.BxCan`) given the C core's register words."""

    def __init__(self, core: CModels, clock, rcc: P.Rcc, bus_bitrate: int):
        self.core, self.rcc = core, rcc
        self._view = P.BxCan(P.Clock(), rcc, lambda: None, lambda f, t: None, bus_bitrate)
        self.svd, self.name = self._view.svd, self._view.name

    def _sync(self) -> P.BxCan:
        v = self._view
        for off in v.words:
            v.words[off] = self.core.lib.mcu_can_word(self.core.h, off) & 0xFFFFFFFF
        v._filters = None
        return v

    @property
    def mode(self) -> str:
        return MODES[self.core.state.mode]

    @property
    def counts(self) -> dict:
        return dict(zip(COUNT_NAMES, self.core.state.counts))

    @property
    def fifos(self) -> list[list[P.CanFrame]]:
        out = []
        ident, data = ctypes.c_uint32(0), ctypes.create_string_buffer(8)
        for k in (0, 1):
            q = []
            for i in range(self.core.state.fifo_n[k]):
                info = self.core.lib.mcu_can_fifo(self.core.h, k, i, ctypes.byref(ident), data)
                q.append(P.CanFrame(ident.value, data.raw[:info & 0xFF], bool(info >> 8 & 1), bool(info >> 9 & 1),
                                    info >> 16))
            out.append(q)
        return out

    def bitrate(self) -> float:
        return self._sync().bitrate()

    def timing_fits(self) -> bool:
        return self._sync().timing_fits()

    def filters(self) -> list[tuple]:
        return self._sync().filters()

    def match(self, f: P.CanFrame):
        return self._sync().match(f)

    def read(self, offset: int, size: int) -> int:
        """A load at ``offset`` from CAN1's base (the bxCAN alone, or beside a core that is not running)."""
        return self.core.lib.mcu_can_read(self.core.h, offset, size)

    def write(self, offset: int, size: int, value: int) -> None:
        self.core.lib.mcu_can_write(self.core.h, offset, size, value & 0xFFFFFFFF)

    def off(self, register: str) -> int:
        return self._view.off(register)

    def receive(self, f: P.CanFrame) -> bool:
        """A frame on the bus now (the core does not run until the next call that runs it)."""
        return bool(self.core.lib.mcu_receive(self.core.h, f.can_id, int(f.extended), int(f.rtr), bytes(f.data),
                                              len(f.data)))
