"""The whole board image on an emulated STM32F407: the ``mcu`` back-end.

:class:`Mcu` runs ``build/board/flexarm_board.elf`` (``make board``) from
its reset vector on unicorn's Cortex-M4 with the models of
:mod:`firmware_model.board.peripherals` behind the addresses the SVD gives
them, and an NVIC and exception model as ARMv7-M defines them (ARMv7-M ARM
B1.5): a pending, enabled interrupt of a priority above the execution
priority (PRIMASK, BASEPRI, the active exceptions) is taken between
instructions, lowest exception number first among equals; entry pushes the
basic frame (r0-r3, r12, lr, pc, xPSR), or the extended one with s0-s15 and
FPSCR when CONTROL.FPCA is set, on an 8-byte aligned stack (xPSR bit 9 if
it was realigned), sets IPSR and LR = EXC_RETURN and fetches the vector at
VTOR; a branch to EXC_RETURN pops that frame again. A level interrupt still
asserted at return is taken again.

The core runs in zero virtual time between events: frames that reach the
bxCAN, its transmissions' ends (their bit length at the bit rate the image
set), the timer's updates. :meth:`Mcu.advance` moves the clock,
:meth:`Mcu.deliver` puts a frame on the bus now, :meth:`Mcu.drain` lets the
bus finish what the image queued; ``sent`` holds what went out, with its
time.

:class:`McuNode` is that board as a controller node (the interface of
:class:`firmware_model.cref.CNode`: ``on_frame`` in, frames out), for
``hil controller --backend mcu`` and the lock-step loops; its configuration
is the record (:mod:`firmware_model.board.record`) written into the
image's sector 11 before reset, as a flasher would. :class:`McuFirmware` is
its tick for ``hil firmware run --backend mcu``: the tick's words through
the plant's frames, the codes from FA_CMD.

A debugger's view (``call``: a function of the image run on the halted
core, registers saved and restored) reads the node's counters.

The NVIC (:class:`Scs`), exception entry and return, bxCAN1 and the run are
modelled twice: here and in :mod:`firmware_model.board.peripherals`, the
reference (``models="python"``, which a measured run takes), and in C
(:mod:`firmware_model.board.c_models`, the default), rule for rule. A fault
of the image (an undefined instruction, an access outside the memory map or
to a peripheral not modelled, an exception frame below ``_stack_limit``, an
interrupt without a handler) ends the run with an :class:`McuError` that
names it, with the registers (``registers``).
"""

from __future__ import annotations

import ctypes
import dataclasses
import pathlib
import struct
import sys

from bus import frames as F
from firmware_model.backends import Backend, EmulatorConstants, FaNodeCounters
from firmware_model.board import c_models as N
from firmware_model.board import peripherals as P
from firmware_model.board import record as R
from firmware_model.board import svd
from firmware_model.board.c_models import RUN_ASLEEP, RUN_PY_EVENT
from firmware_model.board.peripherals import McuError
from firmware_model.firmware import FirmwareConfig

ROOT = pathlib.Path(__file__).resolve().parents[2]
IMAGE = ROOT / "build" / "board" / "flexarm_board.elf"
BOARD_DIR = pathlib.Path(__file__).resolve().parent
C_DIR = BOARD_DIR.parent / "c"
SOURCES = [BOARD_DIR / "board.c", BOARD_DIR / "fa_board.h", BOARD_DIR / "stm32f407.ld", C_DIR / "flexarm_fw.c",
           C_DIR / "fa_node.c", C_DIR / "fa_node.h", C_DIR / "fa_xcp.c", C_DIR / "fa_xcp_key.c",
           ROOT / "bus" / "flexarm.dbc"]
FLASH_BASE, FLASH_SIZE = 0x08000000, 1 << 20
SRAM_BASE, SRAM_SIZE = 0x20000000, 128 << 10
CCM_BASE, CCM_SIZE = 0x10000000, 64 << 10
SYSTEM_MEMORY = 0x1FFF0000  # the boot ROM: where a debugger's call returns to (a bkpt, never run)
SCS_BASE = 0xE000E000
EXC_RETURN_MIN = 0xFFFFFFE0
MAX_RUN_S = 5.0  # a debugger's call running this long is a hung function
BASIC_FRAME, EXTENDED_FRAME = 8, 26
#: the interrupt lines the models drive, by the SVD's names
LINES = ("CAN1_TX", "CAN1_RX0", "CAN1_RX1", "CAN1_SCE", "TIM2")
#: who models the NVIC, the exceptions and bxCAN1: the C library (fast) or the Python classes (the reference)
MODELS = ("c", "python")
# what either model's run stops for, in the words of its McuError
PSP_ENTRY = "the image runs on the process stack (CONTROL.SPSEL): the model takes exceptions on the main stack only"
STACK_OUTSIDE = "exception {exc}: the stack (sp 0x{sp:08x}) is outside SRAM"
RETURN_OUTSIDE = "a branch to EXC_RETURN 0x{exc_return:08x} outside any exception"
RETURN_PSP = "EXC_RETURN to the process stack: the model runs the main stack only"
STOPPED = "the core stopped at pc 0x{pc:08x} ({where})"


class Scs:
    """The system control space (ARMv7-M ARM B3.2-B3.4): the NVIC's enable,
    pending, active and priority registers at the SVD's addresses, and the
    SCB's VTOR, AIRCR, CCR, SHPR, CPACR (stored; VTOR read for the vectors)."""

    def __init__(self, n_irq: int):
        self.n_irq = n_irq
        self.nvic = svd.peripheral("NVIC")
        base = self.nvic.base
        self.o = {name: self.nvic.address(name) - base for name in self.nvic.registers}
        self.reset()

    def reset(self) -> None:
        self.enabled = [False] * self.n_irq
        self.pending = [False] * self.n_irq
        self.priority = [0] * (16 + self.n_irq)  # by exception number
        self.active: list[int] = []  # exception numbers, innermost last
        self.store = {0xD00: 0x410FC241, 0xD08: 0, 0xD0C: 0xFA050000, 0xD14: 0x200, 0xF34: 0xC0000000}
        self.priority[3] = -1  # HardFault
        self.priority[2] = -2  # NMI
        self._highest = None

    def _bank(self, offset: int, first: str) -> int | None:
        start = self.o[first]
        if start <= offset < start + 4 * ((self.n_irq + 31) // 32):
            return (offset - start) // 4
        return None

    def read(self, offset: int, size: int) -> int:
        for name, bits in (("ISER0", self.enabled), ("ICER0", self.enabled), ("ISPR0", self.pending),
                           ("ICPR0", self.pending)):
            n = self._bank(offset & ~3, name)
            if n is not None:
                return self._word(bits, n)
        n = self._bank(offset & ~3, "IABR0")
        if n is not None:
            return self._word([16 + i in self.active for i in range(self.n_irq)], n)
        ipr = self.o["IPR0"]
        if ipr <= offset < ipr + self.n_irq:
            return sum(self.priority[16 + offset - ipr + i] << (8 * i) for i in range(size)
                       if offset - ipr + i < self.n_irq)
        if 0xD18 <= offset < 0xD24:  # SHPR1-3: system handler priorities 4..15
            return sum((self.priority[4 + offset - 0xD18 + i] & 0xFF) << (8 * i) for i in range(size))
        if offset == 0xD04:  # ICSR: VECTACTIVE
            return self.active[-1] if self.active else 0
        word = self.store.get(offset & ~3, 0)
        return (word >> (8 * (offset & 3))) & ((1 << (8 * size)) - 1)

    @staticmethod
    def _word(bits, n: int) -> int:
        return sum(1 << i for i in range(32) if 32 * n + i < len(bits) and bits[32 * n + i])

    def write(self, offset: int, size: int, value: int) -> None:
        self._highest = None
        for name, bits, to in (("ISER0", self.enabled, True), ("ICER0", self.enabled, False),
                               ("ISPR0", self.pending, True), ("ICPR0", self.pending, False)):
            n = self._bank(offset & ~3, name)
            if n is not None:
                for i in range(32):
                    if value >> i & 1 and 32 * n + i < self.n_irq:
                        bits[32 * n + i] = to
                return
        ipr = self.o["IPR0"]
        if ipr <= offset < ipr + self.n_irq:
            for i in range(size):
                if offset - ipr + i < self.n_irq:
                    self.priority[16 + offset - ipr + i] = (value >> (8 * i)) & 0xF0  # 4 bits implemented
            return
        if 0xD18 <= offset < 0xD24:
            for i in range(size):
                self.priority[4 + offset - 0xD18 + i] = (value >> (8 * i)) & 0xF0
            return
        if offset == self.o["STIR"]:
            irq = value & 0x1FF
            if irq < self.n_irq:
                self.pending[irq] = True
            return
        base = offset & ~3
        if size == 4:
            self.store[base] = value & 0xFFFFFFFF
        else:
            shift, m = 8 * (offset & 3), ((1 << (8 * size)) - 1) << (8 * (offset & 3))
            self.store[base] = (self.store.get(base, 0) & ~m) | ((value << shift) & m)

    def highest_enabled_priority(self) -> int:
        """The lowest priority value among the enabled interrupts (256: none), kept until the next store."""
        if self._highest is None:
            values = [self.priority[16 + i] for i in range(self.n_irq) if self.enabled[i]]
            self._highest = min(values) if values else 256
        return self._highest

    def vtor(self) -> int:
        return self.store[0xD08] & 0xFFFFFF80


@dataclasses.dataclass
class Episode:
    """One interrupt taken from the idle loop, to the return to it (tail-chained ones included):
    the exception numbers, cycles by the cycle model (:mod:`firmware_model.cortex_m4`) plus the core's
    12-cycle entry (the Cortex-M4 interrupt latency; a tail-chained one 6), cycles to the last TX request
    (TXRQ) it made, instructions, and the stack it used from the thread's SP, the frame included."""

    exceptions: list
    instructions: int = 0
    cycles: int = 0
    cycles_to_last_tx: int | None = None
    stack_bytes: int = 0


ENTRY_CYCLES, TAIL_CHAIN_CYCLES = 12, 6


class _Measure:
    """The block trace of an interrupt episode and what it cost."""

    def __init__(self, mcu, M, model):
        self.mcu, self.M, self.model = mcu, M, model
        self.md = M.disassembler()
        self.decoded: dict = {}
        self.counter = M.CycleCounter(model, (FLASH_BASE, FLASH_BASE + FLASH_SIZE))
        self.trace: list = []
        self.episode: Episode | None = None
        self.extra = 0
        self.thread_sp = 0
        self.low_sp = 0
        self.tx_at: int | None = None

    def on_block(self, uc, address, size, _):
        if self.episode is None:
            return
        key = (address, size)
        b = self.decoded.get(key)
        if b is None:
            b = self.decoded[key] = self.M.decode_block(self.md, bytes(uc.mem_read(address, size)), address)
        self.trace.append(b)

    def entry(self, exc: int, frame_sp: int, thread_sp: int, tail_chained: bool) -> None:
        """An exception entered: from the thread (a new episode; 6 cycles instead of 12 when it chains
        onto the return of the one before) or nested in a handler."""
        if self.episode is None:
            self.episode = Episode([exc])
            self.trace, self.extra, self.tx_at = [], TAIL_CHAIN_CYCLES if tail_chained else ENTRY_CYCLES, None
            self.thread_sp, self.low_sp = thread_sp, frame_sp
            self._paint(frame_sp)
        else:
            self.episode.exceptions.append(exc)
            self.extra += ENTRY_CYCLES
            self.low_sp = min(self.low_sp, frame_sp)

    def _paint(self, below: int) -> None:
        limit = self.mcu.image.symbols["_stack_limit"]
        self._painted = (limit, below)
        self.mcu.write(limit, bytes([0xA5]) * (below - limit))

    def tx_request(self) -> None:
        if self.episode is not None:
            self.tx_at = len(self.trace)

    def exit(self, still_in_handler: bool) -> None:
        if self.episode is None or still_in_handler:
            return
        ep = self.episode
        cut = len(self.trace) if self.tx_at is None else self.tx_at
        n1, c1 = self.counter.count(self.trace[:cut])
        n2, c2 = self.counter.count(self.trace[cut:]) if cut < len(self.trace) else (0, 0)
        ep.instructions, ep.cycles = n1 + n2, c1 + c2 + self.extra
        if self.tx_at is not None:
            ep.cycles_to_last_tx = c1 + self.extra
        limit, below = self._painted
        stack = self.mcu.read(limit, below - limit)
        untouched = len(stack) - len(stack.lstrip(bytes([0xA5])))
        ep.stack_bytes = self.thread_sp - min(self.low_sp, limit + untouched)
        self.mcu.episodes.append(ep)
        self.episode = None


class Mcu:
    """One STM32F407 running the image (see the module's docstring).
    ``record``: the bytes of sector 11 (None: the image's own).
    ``on_transmit(can_id, data, t_ns)``: each frame the bxCAN completes."""

    def __init__(self, path: pathlib.Path = IMAGE, record: bytes | None = None, bus_bitrate: int = 1_000_000,
                 on_transmit=None, measure: bool = False, cycle_model=None, models: str | None = None):
        from firmware_model.pil import ArmImage, require_built
        from unicorn import UC_ARCH_ARM, UC_MODE_MCLASS, UC_MODE_THUMB, UC_PROT_ALL, UC_PROT_EXEC, UC_PROT_READ, Uc
        from unicorn import arm_const as A

        path = pathlib.Path(path)
        require_built(path, SOURCES if path == IMAGE else (), "board", McuError)
        self.image = ArmImage.load(path, check_fresh=False)
        for need in ("fa_board", "node", "_record_origin", "_stack_limit"):
            if need not in self.image.symbols:
                raise McuError(f"{path}: symbol {need} missing: not a board image (make board)")
        self.A = A
        uc = Uc(UC_ARCH_ARM, UC_MODE_THUMB | UC_MODE_MCLASS)
        uc.ctl_set_cpu_model(A.UC_CPU_ARM_CORTEX_M4)
        uc.mem_map(FLASH_BASE, FLASH_SIZE, UC_PROT_READ | UC_PROT_EXEC)
        uc.mem_map(SRAM_BASE, SRAM_SIZE, UC_PROT_ALL)
        uc.mem_map(CCM_BASE, CCM_SIZE, UC_PROT_ALL)
        uc.mem_map(SYSTEM_MEMORY, 0x1000, UC_PROT_READ | UC_PROT_EXEC)
        uc.mem_write(SYSTEM_MEMORY, b"\x00\xbe")
        self.uc = uc
        from unicorn.unicorn_py3 import unicorn as binding

        self._lib, self._h = binding.uclib, uc._uch
        self._batches: dict = {}
        self._frame_ids = (A.UC_ARM_REG_R0, A.UC_ARM_REG_R1, A.UC_ARM_REG_R2, A.UC_ARM_REG_R3, A.UC_ARM_REG_R12,
                           A.UC_ARM_REG_LR, A.UC_ARM_REG_PC)
        self._fp_ids = tuple(getattr(A, f"UC_ARM_REG_S{i}") for i in range(16)) + (A.UC_ARM_REG_FPSCR,)
        self._flash = bytearray(FLASH_SIZE)  # the programmed flash, for the reset vector and the vectors
        for address, blob in self.image.segments:
            self._program(address, blob)
        if record is not None:
            self._program(self.image.symbols["_record_origin"], record)
        # models "c": NVIC, exception entry and return, bxCAN1 and the run in C (firmware_model.board.c_models);
        # "python": the reference, and what a measured run (its episodes block by block) needs
        self.models = models or ("python" if measure else "c")
        if self.models not in MODELS:
            raise McuError(f"models {self.models!r}: one of {', '.join(MODELS)}")
        if self.models == "c" and measure:
            raise McuError("the measured run (interrupt episodes, block by block) needs the Python models")
        self._wfi_after, self._idle_loops = self._find_wfi()
        self._stack_limit = self.image.symbols["_stack_limit"]
        self._bad_access = None
        from unicorn import UC_HOOK_MEM_PROT, UC_HOOK_MEM_UNMAPPED

        uc.hook_add(UC_HOOK_MEM_UNMAPPED | UC_HOOK_MEM_PROT, self._unmapped)
        self._core = None
        irqs = svd.interrupts()
        self.irq_of = {name: irqs[f"{name}_IRQ"] for name in LINES}
        if self.models == "c":
            can_layout = P.Registers("CAN1")
            self._core = N.CModels(uc._uch, bus_bitrate, can_layout, can_layout.svd.base & ~0xFFF, SCS_BASE,
                                self._wfi_after, self._idle_loops)
            self._core.lib.mcu_set_stack_limit(self._core.h, self._stack_limit)
            self.clock = N.SharedClock(self._core.state)
        else:
            self.clock = P.Clock()
        self.sent: list[tuple[int, int, bytes]] = []  # (t_ns, id, data)
        self._on_transmit = on_transmit
        self.rcc = P.Rcc()
        self.flash_if = P.Flash()
        self.gpiod = P.Gpio("GPIOD")
        self.tim2 = P.BasicTimer("TIM2", self.clock, self.rcc, self._changed)
        self._clock_gate = {"CAN1": ("APB1ENR", "CAN1EN"), "TIM2": ("APB1ENR", "TIM2EN"),
                            "GPIOD": ("AHB1ENR", "GPIODEN")}
        if self.models == "c":
            self.can = N.CBxCan(self._core, self.clock, self.rcc, bus_bitrate)
            self.scs = None
            self._map_peripherals((self.rcc, self.flash_if, self.gpiod, self.tim2))
        else:
            self.can = P.BxCan(self.clock, self.rcc, self._changed, self._transmitted, bus_bitrate)
            self.can.on_request = self._tx_requested
            self.scs = Scs(max(irqs.values()) + 1)
            self._map_peripherals((self.rcc, self.flash_if, self.gpiod, self.tim2, self.can))
            uc.mmio_map(SCS_BASE, 0x1000, self._scs_read, None, self._scs_write, None)
        self._fault = None
        self.episodes: list[Episode] = []  # measure=True: one per interrupt taken from the idle loop
        self._measure = None
        if measure:
            from unicorn import UC_HOOK_BLOCK

            from firmware_model import cortex_m4 as M

            self._measure = _Measure(self, M, cycle_model or M.CycleModel())
            uc.hook_add(UC_HOOK_BLOCK, self._measure.on_block)
        from unicorn import UC_HOOK_CODE

        for handler in ("HardFault_Handler", "Default_Handler"):
            if handler in self.image.symbols:
                at = self.image.symbols[handler] & ~1

                def fault(uc, address, size, name):
                    self._fault = name
                    uc.emu_stop()

                uc.hook_add(UC_HOOK_CODE, fault, handler, at, at)
        self._stopped_for_irq = False
        self._running = False
        self._dirty = True
        self._just_returned = False
        self._stop_hook = None
        self.problems: list[str] = []
        self.reset()

    # --- memory
    def _program(self, address: int, blob: bytes) -> None:
        off = address - FLASH_BASE
        if off < 0 or off + len(blob) > FLASH_SIZE:
            raise McuError(f"{self.image.path}: {len(blob)} bytes at 0x{address:08x} are outside the flash")
        self._flash[off:off + len(blob)] = blob
        self.uc.mem_write(address, bytes(blob))

    def _word_at(self, address: int) -> int:
        if address < FLASH_SIZE:  # BOOT0 = 0: the flash is aliased at 0
            address += FLASH_BASE
        return struct.unpack_from("<I", self._flash, address - FLASH_BASE)[0]

    def _map_peripherals(self, models) -> None:
        """The models behind their SVD addresses: unicorn maps whole 4 KiB pages, so each page dispatches
        to the models in it (an address no model owns reads 0 and ignores stores)."""
        pages: dict = {}
        for model in models:
            base, size = model.svd.base, max(model.svd.size, 0x400)
            for page in range(base & ~0xFFF, base + size, 0x1000):
                pages.setdefault(page, []).append((base, base + size, model))
        rcc = self.rcc

        def owner(page, offset):
            address = page + offset
            for lo, hi, model in pages[page]:
                if lo <= address < hi:
                    gate = self._clock_gate.get(model.name)
                    if gate and not rcc.enabled(*gate):
                        return None, 0  # a peripheral without its clock: reads 0, stores are lost
                    return model, address - lo
            return None, 0

        for page, owners in pages.items():
            if len(owners) == 1 and owners[0][2] is not rcc:  # one model in the page: no search
                lo, hi, model = owners[0]
                self._map_one(page, lo, hi, model, self._clock_gate.get(model.name))
                continue

            def read(uc, offset, n, page):
                model, off = owner(page, offset)
                return model.read(off, n) if model is not None else 0

            def write(uc, offset, n, value, page):
                model, off = owner(page, offset)
                if model is None:
                    return
                model.write(off, n, value)
                if model is rcc:
                    self._check_clock()

            self.uc.mmio_map(page, 0x1000, read, page, write, page)

    def _map_one(self, page: int, lo: int, hi: int, model, gate) -> None:
        rcc, start, end = self.rcc, lo - page, hi - page
        if gate is not None:  # the clock enable as a mask of its RCC word, read at each access
            gate_word, gate_mask = rcc.off(gate[0]), rcc.mask(*gate)
            words = rcc.words

        def read(uc, offset, n, _):
            if not start <= offset < end or gate and not words[gate_word] & gate_mask:
                return 0
            return model.read(offset - start, n)

        def write(uc, offset, n, value, _):
            if start <= offset < end and not (gate and not words[gate_word] & gate_mask):
                model.write(offset - start, n, value)

        self.uc.mmio_map(page, 0x1000, read, None, write, None)

    def _scs_read(self, uc, offset, n, _):
        return self.scs.read(offset, n)

    def _scs_write(self, uc, offset, n, value, _):
        self.scs.write(offset, n, value)
        self._changed()

    def _check_clock(self) -> None:
        problem = self.flash_if.check(self.rcc.hclk_hz())
        for p in self.rcc.problems + ([problem] if problem else []):
            if p not in self.problems:
                self.problems.append(p)
        self.rcc.problems.clear()
        if self._core is not None:
            self._push_clock()
            if self.problems:
                self._core.lib.mcu_py_stop(self._core.h)
        elif self.problems:
            self.uc.emu_stop()

    def _push_clock(self) -> None:
        """The C bxCAN's APB1 clock and clock enable, from the RCC model."""
        on = self.rcc.enabled(*self._clock_gate["CAN1"])
        self._core.lib.mcu_set_clock(self._core.h, self.rcc.pclk1_hz(), int(on))

    def _find_wfi(self) -> tuple[set[int], set[int]]:
        """The addresses just after each WFI of the image (the core stops there to sleep), and those of them
        that branch straight back to their WFI (an idle loop)."""
        from firmware_model import cortex_m4 as M

        md = M.disassembler()
        out, idle = set(), set()
        for name, (address, size) in self.image.functions.items():
            insns = list(md.disasm(self.image.code_at(address, size), address))
            for insn, nxt in zip(insns, insns[1:] + [None]):
                if insn.mnemonic == "wfi":
                    out.add(insn.address + insn.size)
                    # `wfi; b <the wfi>`: an exception returning here sleeps again at once
                    if nxt is not None and nxt.mnemonic == "b" and nxt.op_str == f"#{insn.address:#x}":
                        idle.add(nxt.address)
        return out, idle

    def read(self, address: int, n: int) -> bytes:
        return bytes(self.uc.mem_read(address, n))

    def write(self, address: int, data: bytes) -> None:
        self.uc.mem_write(address, bytes(data))

    # --- interrupts
    def _changed(self) -> None:
        """A model's state changed during a load or store: if that makes an exception takeable, the core
        stops before its next instruction to take it (a stop inside the access itself would run the access
        again)."""
        if self._core is not None:  # TIM2's line: its level to the C NVIC, which decides
            self._core.lib.mcu_set_line(self._core.h, self.irq_of["TIM2"], int(self.tim2.line()))
            return
        self._dirty = True
        if not self._running or self._stop_hook is not None:
            return
        active = self.scs.active
        if active:  # in a handler: only an interrupt of a higher priority than the running one could preempt
            running = min(self.scs.priority[e] for e in active)
            if self.scs.highest_enabled_priority() >= running:
                return
        if self._next_exception() is None:
            return
        from unicorn import UC_HOOK_CODE

        def stop(uc, address, size, _):
            uc.emu_stop()
            self._stopped_for_irq = True

        self._stop_hook = self.uc.hook_add(UC_HOOK_CODE, stop)

    def _sample_lines(self) -> None:
        lines = self.can.lines()
        lines["TIM2"] = self.tim2.line()
        active, pending = self.scs.active, self.scs.pending
        for name, irq in self.irq_of.items():
            if lines[name] and 16 + irq not in active:
                pending[irq] = True

    def _reg(self, reg: int) -> int:
        return self.uc.reg_read(reg) & 0xFFFFFFFF

    def _batch(self, ids):
        """The ctypes arrays of one batch of registers, made once per set of IDs."""
        b = self._batches.get(ids)
        if b is None:
            n = len(ids)
            vals = (ctypes.c_uint64 * n)()
            base = ctypes.addressof(vals)
            b = self._batches[ids] = ((ctypes.c_int32 * n)(*ids), (ctypes.c_void_p * n)(
                *[base + 8 * i for i in range(n)]), vals, n)
        return b

    def _regs(self, ids) -> list[int]:
        """Registers read in one batch (libunicorn's uc_reg_read_batch, as firmware_model/pil.py does)."""
        c_ids, ptrs, vals, n = self._batch(ids)
        self._lib.uc_reg_read_batch(self._h, c_ids, ptrs, n)
        return [v & 0xFFFFFFFF for v in vals]

    def _set_regs(self, ids, values) -> None:
        c_ids, ptrs, vals, n = self._batch(ids)
        for i, v in enumerate(values):
            vals[i] = v & 0xFFFFFFFF
        self._lib.uc_reg_write_batch(self._h, c_ids, ptrs, n)

    def _execution_priority(self) -> int:
        A = self.A
        prio = 256
        for exc in self.scs.active:
            prio = min(prio, self.scs.priority[exc])
        basepri, primask = self._regs((A.UC_ARM_REG_BASEPRI, A.UC_ARM_REG_PRIMASK))
        if basepri & 0xF0:
            prio = min(prio, basepri & 0xF0)
        if primask & 1:
            prio = min(prio, 0)
        return prio

    def _next_exception(self) -> int | None:
        self._sample_lines()
        pending, enabled, priority = self.scs.pending, self.scs.enabled, self.scs.priority
        if not any(pending):
            return None
        best = None
        for irq, p in enumerate(pending):
            if p and enabled[irq]:
                exc = 16 + irq
                if best is None or priority[exc] < priority[best]:
                    best = exc
        if best is not None and priority[best] < self._execution_priority():
            return best
        return None

    def _enter(self, exc: int) -> None:
        """Exception entry (ARMv7-M ARM B1.5.6-B1.5.7)."""
        A, uc = self.A, self.uc
        control, sp, xpsr = self._regs((A.UC_ARM_REG_CONTROL, A.UC_ARM_REG_SP, A.UC_ARM_REG_XPSR))
        xpsr |= 1 << 24
        if control & 2:
            raise McuError(PSP_ENTRY)
        fpca = bool(control & 4)
        words = EXTENDED_FRAME if fpca else BASIC_FRAME
        frame_sp = sp - 4 * words
        if frame_sp & 4:  # CCR.STKALIGN: the frame on an 8-byte boundary, recorded in the stacked xPSR
            frame_sp -= 4
            xpsr |= 1 << 9
        else:
            xpsr &= ~(1 << 9)
        regs = self._regs(self._frame_ids)
        blob = struct.pack("<8I", *regs, xpsr)
        if fpca:
            blob += struct.pack("<18I", *self._regs(self._fp_ids), 0)
        if frame_sp < self._stack_limit:
            raise self._stack_overflow(exc, frame_sp)
        if frame_sp < SRAM_BASE + 0 or frame_sp + len(blob) > SRAM_BASE + SRAM_SIZE:
            raise McuError(STACK_OUTSIDE.format(exc=exc, sp=sp))
        uc.mem_write(frame_sp, blob)
        handler_mode = bool(self.scs.active)
        exc_return = 0xFFFFFFF1 if handler_mode else 0xFFFFFFF9
        if fpca:
            exc_return &= ~0x10
        vector = self._word_at(self.scs.vtor() + 4 * exc)
        if not (vector & 1 and FLASH_BASE <= vector & ~1 < FLASH_BASE + FLASH_SIZE):
            raise self._no_vector(exc, vector)
        self._set_regs((A.UC_ARM_REG_SP, A.UC_ARM_REG_LR, A.UC_ARM_REG_CONTROL, A.UC_ARM_REG_IPSR, A.UC_ARM_REG_PC),
                       (frame_sp, exc_return, control & ~4, exc, vector & ~1))
        if exc >= 16:
            self.scs.pending[exc - 16] = False
        if self._measure is not None:
            self._measure.entry(exc, frame_sp, sp, tail_chained=self._just_returned)
        self.scs.active.append(exc)
        self.exceptions_taken += 1

    def _return(self, exc_return: int) -> None:
        """Exception return (ARMv7-M ARM B1.5.8): the frame popped, IPSR and FPCA from it."""
        A, uc = self.A, self.uc
        if not self.scs.active:
            raise McuError(RETURN_OUTSIDE.format(exc_return=exc_return))
        if exc_return & 4:
            raise McuError(RETURN_PSP)
        extended = not exc_return & 0x10
        sp = self._reg(A.UC_ARM_REG_SP)
        words = EXTENDED_FRAME if extended else BASIC_FRAME
        frame = struct.unpack(f"<{words}I", bytes(uc.mem_read(sp, 4 * words)))
        self._set_regs(self._frame_ids[:6], frame[:6])  # a tuple slice: the same batch each time
        if extended:
            self._set_regs(self._fp_ids, frame[8:25])
        xpsr = frame[7]
        sp += 4 * words + (4 if xpsr & (1 << 9) else 0)
        self.scs.active.pop()
        control = self._reg(A.UC_ARM_REG_CONTROL)
        self._set_regs((A.UC_ARM_REG_SP, A.UC_ARM_REG_XPSR, A.UC_ARM_REG_IPSR, A.UC_ARM_REG_CONTROL,
                        A.UC_ARM_REG_PC),
                       (sp, xpsr & ~(1 << 9), xpsr & 0x1FF, (control & ~4) | (4 if extended else 0), frame[6] & ~1))
        if not self.scs.active and frame[6] & ~1 in self._idle_loops:
            self.sleeping = True  # back in the idle loop: the branch to the WFI and the WFI itself, at once
        if self._measure is not None:
            self._measure.exit(bool(self.scs.active))
        self._just_returned = not self.scs.active

    # --- running
    def reset(self) -> None:
        """Power-on reset: the models at their reset values, the core from the vector table at 0 (flash)."""
        A, uc = self.A, self.uc
        if self._core is not None:
            for model in (self.rcc, self.flash_if, self.gpiod, self.tim2):
                model.reset()
            self._core.lib.mcu_reset(self._core.h)
        else:
            for model in (self.rcc, self.flash_if, self.gpiod, self.tim2, self.can):
                model.reset()
            self.scs.reset()
        self.clock.__init__()
        self.problems.clear()
        self._fault = None
        self.exceptions_taken = 0
        self.episodes.clear()  # what was measured before the reset
        for r in range(13):
            uc.reg_write(getattr(A, f"UC_ARM_REG_R{r}"), 0)
        uc.reg_write(A.UC_ARM_REG_CONTROL, 0)
        uc.reg_write(A.UC_ARM_REG_PRIMASK, 0)
        uc.reg_write(A.UC_ARM_REG_BASEPRI, 0)
        uc.reg_write(A.UC_ARM_REG_IPSR, 0)
        uc.reg_write(A.UC_ARM_REG_LR, 0xFFFFFFFF)
        sp, entry = self._word_at(0), self._word_at(4)
        if not (SRAM_BASE < sp <= SRAM_BASE + SRAM_SIZE or CCM_BASE < sp <= CCM_BASE + CCM_SIZE):
            raise McuError(f"{self.image.path}: its vector table's initial stack pointer 0x{sp:08x} is not in the "
                           f"STM32F407's SRAM or CCM: not an image for this board")
        if not (entry & 1 and FLASH_BASE <= entry & ~1 < FLASH_BASE + FLASH_SIZE):
            raise McuError(f"{self.image.path}: its reset vector 0x{entry:08x} is not a Thumb address in the flash: "
                           f"not an image for this board")
        uc.reg_write(A.UC_ARM_REG_SP, sp)
        uc.reg_write(A.UC_ARM_REG_PC, entry & ~1)
        self.sleeping = False
        self._dirty = True
        if self._core is not None:
            self._push_clock()
        self.run()
        if not self.sleeping:
            raise McuError("the image did not reach its idle loop (wfi) after reset")

    @property
    def exceptions_taken(self) -> int:
        return self._core.state.exceptions_taken if self._core is not None else self._exceptions_taken

    @exceptions_taken.setter
    def exceptions_taken(self, value: int) -> None:
        if self._core is not None:
            self._core.state.exceptions_taken = value
        else:
            self._exceptions_taken = value

    def _c_done(self, r: int) -> None:
        """After a call into the C core: what the bxCAN sent, then the stop it reported as the reference's
        errors (:meth:`run`) name it."""
        core = self._core
        st = core.state
        if st.n_sent:
            for t_ns, fid, data, _ext in core.take_sent():
                self.sent.append((t_ns, fid, data))
                if self._on_transmit is not None:
                    self._on_transmit(fid, data, t_ns)
        self.sleeping = bool(st.sleeping)
        hook_error = self.uc._hook_exception
        if hook_error is not None:
            self.uc._hook_exception = None
            raise hook_error
        if r == RUN_ASLEEP:
            return
        pc = st.pc
        if r == N.RUN_PY_STOP and self.problems:
            raise McuError("; ".join(self.problems))
        if r == N.RUN_UC_ERROR:
            from unicorn import UcError

            raise self._core_fault(STOPPED.format(pc=pc, where=self.where(pc)) + f": {UcError(st.err)}")
        if r == N.RUN_PSP_ENTRY:
            raise McuError(PSP_ENTRY)
        if r == N.RUN_STACK_OUT:
            raise McuError(STACK_OUTSIDE.format(exc=st.info, sp=pc))
        if r == N.RUN_NO_VECTOR:
            raise self._no_vector(st.info, pc)
        if r == N.RUN_STACK_OVERFLOW:
            raise self._stack_overflow(st.info, pc)
        if r == N.RUN_RET_OUTSIDE:
            raise McuError(RETURN_OUTSIDE.format(exc_return=st.info))
        if r == N.RUN_RET_PSP:
            raise McuError(RETURN_PSP)
        if self._fault is not None:
            raise self._handler_fault(st.info)
        raise self._core_fault(STOPPED.format(pc=pc, where=self.where(pc)) + " for no reason the model knows")

    def run(self) -> None:
        """Run the core until it sleeps in WFI with nothing to take."""
        from unicorn import UC_ERR_EXCEPTION, UcError

        if self._core is not None:
            return self._c_done(self._core.lib.mcu_run(self._core.h))
        A, uc = self.A, self.uc
        if self.sleeping and not self._dirty:
            return  # asleep, and no model changed since it fell asleep: nothing to take
        while True:
            self._dirty = False
            exc = self._next_exception()
            if exc is not None:
                self._enter(exc)
                self.sleeping = False
            elif self.sleeping:
                self._just_returned = False
                return
            self._just_returned = False
            pc = self._reg(A.UC_ARM_REG_PC)
            self._stopped_for_irq = False
            err = 0
            self._running = True
            try:
                uc.emu_start(pc | 1, 0xFFFFFFFF)
            except UcError as e:
                err, err_text = e.errno, str(e)
            finally:
                self._running = False
                if self._stop_hook is not None:
                    uc.hook_del(self._stop_hook)
                    self._stop_hook = None
            if self.problems:
                raise McuError("; ".join(self.problems))
            pc = self._reg(A.UC_ARM_REG_PC)
            if err == UC_ERR_EXCEPTION and pc >= EXC_RETURN_MIN:
                self._return(pc | 1)
                self._dirty = True
                continue
            if err:
                raise self._core_fault(STOPPED.format(pc=pc, where=self.where(pc)) + f": {err_text}")
            if pc in self._wfi_after and not self._stopped_for_irq:
                self.sleeping = True
                continue
            if self._fault is not None:
                exc = self.scs.active[-1] if self.scs.active else 0
                raise self._handler_fault(exc)
            if not self._stopped_for_irq:
                raise self._core_fault(STOPPED.format(pc=pc, where=self.where(pc)) + " for no reason the model knows")

    REGISTER_NAMES = tuple(f"r{i}" for i in range(13)) + ("sp", "lr", "pc", "xpsr")

    def registers(self) -> dict[str, int]:
        """The core's registers now (r0-r12, sp, lr, pc, xpsr)."""
        A = self.A
        ids = tuple(getattr(A, f"UC_ARM_REG_R{i}") for i in range(13)) + (A.UC_ARM_REG_SP, A.UC_ARM_REG_LR,
                                                                            A.UC_ARM_REG_PC, A.UC_ARM_REG_XPSR)
        return dict(zip(self.REGISTER_NAMES, self._regs(ids)))

    def _core_fault(self, text: str) -> McuError:
        """The error that ends the node for a fault of the image: ``text``, the access that failed (its kind,
        size and address, from the unmapped-access hook) and the registers, also as ``registers``."""
        regs = self.registers()
        if self._bad_access is not None:
            (what, why), address, size = self._bad_access
            peripheral = svd.owner(address)
            if peripheral is not None and why.startswith("outside"):
                why = f"in {peripheral}, a peripheral the emulator does not model"
            text += f"; a {what} of {size} bytes at 0x{address:08x}, {why}"
            self._bad_access = None
        e = McuError(f"{text}; registers " + " ".join(f"{k} 0x{v:08x}" for k, v in regs.items()))
        e.registers = regs
        return e

    def _handler_fault(self, exc: int) -> McuError:
        """The image entered its fault or default handler: where the code it interrupted was (the stacked pc)."""
        sp = self._reg(self.A.UC_ARM_REG_SP)
        try:
            stacked_pc = struct.unpack("<I", self.read(sp + 24, 4))[0]
        except Exception:  # a stack outside the memory map: no frame to read
            stacked_pc = None
        where = "" if stacked_pc is None else f", interrupting pc 0x{stacked_pc:08x} ({self.where(stacked_pc)})"
        return self._core_fault(f"the image entered {self._fault} (exception {exc}{where}): a fault or an "
                                f"interrupt it has no handler for")

    def _no_vector(self, exc: int, vector: int) -> McuError:
        irqs = {16 + v: k for k, v in svd.interrupts().items()}
        name = f" ({irqs[exc]})" if exc in irqs else ""
        return self._core_fault(f"exception {exc}{name} taken, but its vector 0x{vector:08x} is not a Thumb address "
                                f"in the flash: the image has no handler for it")

    def _stack_overflow(self, exc: int, frame_sp: int) -> McuError:
        limit = self._stack_limit
        size = self.image.symbols.get("_estack", limit) - limit
        return self._core_fault(f"stack overflow: exception {exc}'s frame at 0x{frame_sp:08x} is below the stack's "
                                f"limit 0x{limit:08x} (_stack_limit: {size} bytes of stack)")

    def _unmapped(self, uc, access, address, size, value, _):
        from unicorn import unicorn_const as K

        outside = "outside the memory map"
        kinds = {K.UC_MEM_READ_UNMAPPED: ("read", outside), K.UC_MEM_WRITE_UNMAPPED: ("write", outside),
                 K.UC_MEM_FETCH_UNMAPPED: ("fetch", outside), K.UC_MEM_WRITE_PROT: ("write", "read-only memory"),
                 K.UC_MEM_READ_PROT: ("read", "memory that cannot be read"),
                 K.UC_MEM_FETCH_PROT: ("fetch", "memory that cannot be executed")}
        self._bad_access = (kinds.get(access, (f"access ({access})", "refused")), address, size)
        return False  # not handled: the access fails and the core stops

    def where(self, pc: int) -> str:
        for name, (addr, size) in self.image.functions.items():
            if addr <= (pc & ~1) < addr + size:
                return f"in {name}"
        return "outside the image's functions"

    def _tx_requested(self) -> None:
        if self._measure is not None:
            self._measure.tx_request()

    def _transmitted(self, f: P.CanFrame, t_ns: int) -> None:
        self.sent.append((t_ns, f.can_id, bytes(f.data)))
        if self._on_transmit is not None:
            self._on_transmit(f.can_id, bytes(f.data), t_ns)

    def advance(self, t_ns: int) -> None:
        """Let virtual time run to ``t_ns``: what is due happens in order, the core answering each."""
        if self._core is not None:
            core, t_ns = self._core, int(t_ns)
            while True:
                r = core.advance(t_ns, self.clock.first())
                if r != RUN_PY_EVENT:
                    return self._c_done(r)
                self._c_done(0)
                self.clock.pop()()
                self._c_done(core.lib.mcu_settle_run(core.h))
        while True:
            due = self.clock.next_ns()
            if due is None or due > t_ns:
                break
            callback = self.clock.pop()
            callback()
            self.can.settle()
            self.run()
        self.clock.now_ns = max(self.clock.now_ns, int(t_ns))
        self.can.settle()
        self.run()

    def deliver(self, can_id: int, data: bytes, extended: bool = False) -> bool:
        """A frame whose last bit is on the bus now; True if the bxCAN took it into a FIFO."""
        if self._core is not None:
            r, taken = self._core.deliver(can_id, bytes(data)[:8], extended)
            self._c_done(r)
            return taken
        taken = self.can.receive(P.CanFrame(can_id, bytes(data)[:8], extended))
        self.run()
        return taken

    def deliver_all(self, frames, limit_ns: int = 10_000_000) -> None:
        """Each frame (id, data) in turn: :meth:`deliver`, then :meth:`drain` (the frames of the node's answer);
        in one call into the C core while no Python model's event falls in between."""
        if self._core is None:
            for fid, data in frames:
                self.deliver(fid, data)
                self.drain(limit_ns)
            return
        frames = [(fid, bytes(data)[:8]) for fid, data in frames]
        while frames:
            r, at, end, target = self._core.frames(frames, limit_ns, self.clock.first())
            self._c_drained(r, target, end)  # a timer's event inside frame at's drain: that drain finished here
            frames = frames[at + 1:] if r == RUN_PY_EVENT else []

    def _c_drained(self, r: int, target: int, end: int) -> None:
        """A drain in the C core to ``end`` finished: while it stops for a Python model's event, the advance
        to ``target`` runs here, then the drain goes on."""
        while r == RUN_PY_EVENT:
            self._c_done(0)
            self.advance(target)
            r, target = self._core.drain(end, self.clock.first())
        self._c_done(r)

    def drain(self, limit_ns: int = 10_000_000) -> None:
        """Run until the bxCAN has nothing more to send (at most ``limit_ns`` of bus time)."""
        end = self.clock.now_ns + limit_ns
        if self._core is not None:
            return self._c_drained(*self._core.drain(end, self.clock.first()), end)
        while (self.can.sending is not None or any(m is not None for m in self.can.mailboxes)) \
                and self.clock.now_ns < end:
            due = self.clock.next_ns()
            if due is None:
                break
            self.advance(min(due, end))

    # --- a debugger's calls
    def call(self, function: str, *args: int) -> int:
        """``function(args)`` (at most four integer arguments) on the halted core, as a debugger runs it;
        every register is saved and restored."""
        from unicorn import UcError

        A, uc = self.A, self.uc
        try:
            entry = self.image.symbols[function]
        except KeyError:
            raise McuError(f"{self.image.path}: no function {function}") from None
        names = [f"UC_ARM_REG_R{i}" for i in range(13)] + ["UC_ARM_REG_SP", "UC_ARM_REG_LR", "UC_ARM_REG_PC",
                                                             "UC_ARM_REG_XPSR", "UC_ARM_REG_CONTROL"]
        saved = [(getattr(A, n), uc.reg_read(getattr(A, n))) for n in names]
        sp = (self._reg(A.UC_ARM_REG_SP) - 64) & ~7
        for i, v in enumerate(args[:4]):
            uc.reg_write(getattr(A, f"UC_ARM_REG_R{i}"), v & 0xFFFFFFFF)
        uc.reg_write(A.UC_ARM_REG_SP, sp)
        uc.reg_write(A.UC_ARM_REG_LR, SYSTEM_MEMORY | 1)
        try:
            uc.emu_start(entry | 1, SYSTEM_MEMORY, timeout=int(MAX_RUN_S * 1e6))
        except UcError as e:
            raise McuError(f"{function}: {e}") from None
        finally:
            result = self._reg(A.UC_ARM_REG_R0)
            for reg, value in saved:
                uc.reg_write(reg, value)
        return result

    def scratch(self) -> int:
        """64 bytes of SRAM far below the stack's working depth, for a debugger's call's results."""
        return self.image.symbols["_stack_limit"]

    def board_stats(self) -> dict:
        names = ("record_ok", "core_hz", "apb1_hz", "rx_frames", "rx_overruns", "tx_frames", "tx_dropped",
                 "tx_errors", "bus_off", "heartbeats", "init_timeouts")
        words = struct.unpack(f"<{len(names)}I", self.read(self.image.symbols["fa_board"], 4 * len(names)))
        return dict(zip(names, words))


class McuNode(FaNodeCounters):
    """The board as a controller node: ``on_frame(id, data)`` puts the frame
    on the emulated bus at the board's time and returns what the board
    sends until its mailboxes are empty, in the order it sends them (its
    heartbeats included when the clock has passed their time)."""

    node_kind = "mcu"
    name = "mcu"
    own_heartbeat = True  # FA_HB_CTRL comes from the board's timer

    def __init__(self, config: FirmwareConfig, gains, theta1_rad: float = 0.0, theta2_rad: float = 0.0,
                 image: pathlib.Path | None = None, xcp_ids: tuple[int, int] = (0x7F0, 0x7F1),
                 measure: bool = False, cycle_model=None, models: str | None = None):
        from firmware_model.firmware import Firmware

        self.config, self._xcp_ids = config, xcp_ids
        self._measure = (measure, cycle_model)
        self._models = models
        self._py = Firmware(config, gains, theta1_rad, theta2_rad)
        self._image = pathlib.Path(image) if image else IMAGE
        self.mcu: Mcu | None = None
        self.set_reference(theta1_rad, theta2_rad)

    def set_reference(self, theta1_rad: float, theta2_rad: float) -> None:
        """A record with these set points flashed into sector 11, then a power-on reset."""
        self._py.set_reference(theta1_rad, theta2_rad)
        rec = R.from_firmware(self._py, self._xcp_ids)
        if self.mcu is None:
            self.mcu = Mcu(self._image, rec, measure=self._measure[0], cycle_model=self._measure[1],
                           models=self._models)
        else:
            self.mcu._program(self.mcu.image.symbols["_record_origin"], rec)
            self.mcu.reset()
        self.mcu.sent.clear()
        if not self.mcu.board_stats()["record_ok"]:
            raise McuError(f"{self._image}: the board refused its configuration record")

    def reset(self) -> None:
        """A power-on reset (the XCP pages go with the SRAM, as on the board)."""
        self.mcu.reset()
        self.mcu.sent.clear()

    def advance_to(self, t_s: float) -> list[tuple[int, bytes]]:
        """Let the board's clock run to ``t_s``; the frames it sent meanwhile (its heartbeats)."""
        m = self.mcu
        m.advance(int(round(t_s * 1e9)))
        return self._take()

    def _take(self) -> list[tuple[int, bytes]]:
        out = [(fid, data) for _, fid, data in self.mcu.sent]
        self.mcu.sent.clear()
        return out

    def on_frame(self, frame_id: int, data: bytes) -> list[tuple[int, bytes]]:
        """The frame's last bit on the bus at the board's time now (``advance_to`` moves it; the frames of
        a tick arrive one after the other, each answered before the next), then the bus left to send
        what the board queued."""
        self.mcu.deliver_all([(frame_id, data)])
        return self._take()

    def on_frames(self, frames) -> list[tuple[int, bytes]]:
        """:meth:`on_frame` of each frame (id, data) in turn: what the board sent after them all, in order."""
        self.mcu.deliver_all(frames)
        return self._take()

    # what the node reports, through a debugger's calls
    def _counters(self) -> list[int]:
        at = self.mcu.scratch()
        self.mcu.call("fa_node_counters", self.mcu.image.symbols["node"], at)
        return list(struct.unpack("<11I", self.mcu.read(at, 44)))

    @property
    def fw_tick(self) -> int:
        return self._counters()[0]

    @property
    def mode(self) -> int:
        return self.mcu.call("fa_node_mode", self.mcu.image.symbols["node"]) & 0xFF

    def xcp_state(self) -> dict:
        at = self.mcu.scratch()
        self.mcu.call("fa_node_xcp_state", self.mcu.image.symbols["node"], at)
        page, tick = struct.unpack("<2I", self.mcu.read(at, 8))
        return {"ecu_page": page, "switch_tick": tick}

    def events(self) -> tuple[int, int, int, int]:
        at = self.mcu.scratch()
        self.mcu.call("fa_fw_events", self.mcu.image.symbols["node"], at)
        a, b = struct.unpack("<2I", self.mcu.read(at, 8))
        return a, b, 0, 0

    def note_overrun(self) -> None:
        self.mcu.call("fa_node_overrun", self.mcu.image.symbols["node"])

    def status_frame(self) -> tuple[int, bytes]:
        at = self.mcu.scratch()
        self.mcu.call("fa_node_status", self.mcu.image.symbols["node"], at)
        fid, length, data = struct.unpack("<IB8s3x", self.mcu.read(at, 16))
        return fid, data[:length]

    def to_json(self) -> dict:
        out = super().to_json()
        out["board"] = self.mcu.board_stats()
        out["bxcan"] = dict(self.mcu.can.counts)
        return out


class McuFirmware(EmulatorConstants, Backend):
    """The ``mcu`` back-end's tick: the whole board image, its words through
    the plant's tick frames, the codes from its FA_CMD."""

    name = "mcu"

    def __init__(self, config: FirmwareConfig, gains, theta1_rad: float = 0.0, theta2_rad: float = 0.0,
                 measure: bool = False, cycle_model=None, models: str | None = None):
        from bus.frames import default_contract
        from firmware_model.cref import CTickCodec

        self.node = McuNode(config, gains, theta1_rad, theta2_rad, measure=measure, cycle_model=cycle_model,
                            models=models)
        self._py = self.node._py
        self.config = config
        self.contract = default_contract()
        self._codec = CTickCodec(self.contract)
        self._cmd_id = self.contract.frame_id(F.CMD)
        self._k = 0
        self._codes = (0, 0)

    def set_reference(self, theta1_rad: float, theta2_rad: float) -> None:
        self.node.set_reference(theta1_rad, theta2_rad)
        self._k = 0

    def reset(self) -> None:
        self.node.reset()
        self._k = 0

    def tick(self, counts, rates=None) -> tuple[int, int]:
        c = self.contract
        self.node.advance_to(self._k * self.config.period_s)
        frames = F.tick_frames(self._codec, self._k, list(counts), list(rates) if rates is not None else None)
        for out_id, out in self.node.on_frames(frames):
            if out_id == self._cmd_id:
                _, words = c.decode(out_id, out)
                self._codes = (int(words["code1"]), int(words["code2"]))
        self._k += 1
        return self._codes

    def events(self):
        return self.node.events()


def interrupt_budget(mcu: Mcu, clock_hz: float, period_s: float, handlers=None) -> dict:
    """The measured episodes of ``mcu`` per interrupt (by its handler's name): how many, the worst cycles
    of the whole interrupt and to its last TX request, the time at ``clock_hz``, the fraction of the period,
    the deepest stack from the thread's SP with the exception frame."""
    irqs = {16 + v: k for k, v in svd.interrupts().items()}
    out: dict = {}
    for ep in mcu.episodes:
        name = "+".join(irqs.get(e, f"exception {e}").removesuffix("_IRQ") for e in ep.exceptions)
        d = out.setdefault(name, {"count": 0, "cycles_max": 0, "cycles_to_last_tx_max": None, "stack_bytes_max": 0,
                                  "instructions_max": 0})
        d["count"] += 1
        d["cycles_max"] = max(d["cycles_max"], ep.cycles)
        d["instructions_max"] = max(d["instructions_max"], ep.instructions)
        d["stack_bytes_max"] = max(d["stack_bytes_max"], ep.stack_bytes)
        if ep.cycles_to_last_tx is not None:
            d["cycles_to_last_tx_max"] = max(d["cycles_to_last_tx_max"] or 0, ep.cycles_to_last_tx)
    for d in out.values():
        d["time_max_s"] = d["cycles_max"] / clock_hz
        d["period_fraction"] = d["time_max_s"] / period_s
        if d["cycles_to_last_tx_max"] is not None:
            d["time_to_last_tx_max_s"] = d["cycles_to_last_tx_max"] / clock_hz
    return out


def report(path: pathlib.Path = IMAGE) -> str:
    """What `make board` prints: sizes, the clock and bit rate the image set up, its filters, the heartbeat."""
    m = Mcu(path)
    s = m.image.sizes()
    b = m.board_stats()
    lines = [f"{path}: flash {s['flash']} bytes, SRAM {s['sram_static']} bytes static + "
             f"{s['stack_reserved']} bytes of stack",
             f"  after reset: SYSCLK {m.rcc.sysclk_hz() / 1e6:g} MHz, APB1 {m.rcc.pclk1_hz() / 1e6:g} MHz, "
             f"flash {m.flash_if.field('ACR', 'LATENCY')} wait states, bxCAN1 {m.can.bitrate():,.0f} bit/s "
             f"({m.can.mode} mode), record {'valid' if b['record_ok'] else 'REFUSED'}",
             "  filters: " + ", ".join(f"FIFO{f[0]}#{f[1]} {f[3]}{f[2]} 0x{f[5] >> (5 if f[2] == 16 else 21):03X}"
                                       for f in m.can.filters())]
    m.advance(1_000_000_000)
    lines.append(f"  1 s idle: {m.board_stats()['heartbeats']} heartbeats (FA_HB_CTRL), "
                 f"{m.exceptions_taken} exceptions taken")
    return "\n".join(lines)


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    path = IMAGE
    if args and args[0] == "--report":
        args = args[1:]
    if args:
        path = pathlib.Path(args[0])
    try:
        print(report(path))
    except McuError as e:
        print(f"firmware_model.board.mcu: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
