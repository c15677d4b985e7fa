"""What the Cortex-M4 build costs: a cycle model of executed code and the
worst-case stack depth of the image, both from the machine code (capstone).

Cycle model (:class:`CycleModel`, docs/explanation/pil.md). Each executed instruction
costs its cycles from the Cortex-M4 technical reference manual's instruction
summary (zero wait states), by class; a few rules of the manual are kept,
the rest is stated as not modelled:

* data processing, MUL/MLA/MLS, the long multiplies (SMULL, UMLAL, ...),
  saturation, bit-field and DSP instructions: 1 cycle; SDIV/UDIV: 12 (the
  manual's 2 to 12, taken at its worst);
* load or store of one register: 2, and 1 when it follows a load of one
  register (the manual's pipelining of neighbouring loads and stores); LDRD
  and STRD: 3; LDM, STM, PUSH, POP: 1 + N registers;
* a branch, or anything writing PC: 1 when not taken, 1 + P when taken,
  with the pipeline refill P = ``refill_cycles`` (the manual's 1 to 3,
  default 3); TBB/TBH: 2 + P;
* FPU: VADD, VSUB, VMUL, VNMUL, VABS, VNEG, VCVT, VCMP, VMOV, VMRS: 1 (VMOV of
  two registers: 2); VMLA, VMLS, VNMLA, VNMLS, VFMA, VFMS: 3; VDIV, VSQRT: 14;
  VLDR, VSTR: 2; VLDM, VSTM, VPUSH, VPOP: 1 + N;
* flash: ``wait_states`` W (default from the clock, as an STM32F4 at 2.7 to
  3.6 V needs: one per 30 MHz above the first), fetched in 128-bit lines. With
  the ART accelerator (``art``, default on) a line in its 64-line instruction
  cache costs nothing; a missed line costs W when reached by a branch, and
  max(0, W + 1 - cycles spent in the line before) when reached sequentially
  (the prefetch buffer); a PC-relative load (a literal) that misses the
  8-line data cache costs W. Without ART every line costs W. The caches are
  modelled as fully associative with LRU replacement and persist from tick to
  tick, so the first tick of a run is the cold one.

Not modelled: interrupts and their stacking, bus contention between the
instruction and data sides, register dependencies stalling a load's address,
the FPU's forwarding, the exact refill per branch target, and the true
organisation of the ART caches.

Worst-case stack (:func:`worst_case_stack`): each function's own frame is the
sum of its PUSH, VPUSH, ``sub sp`` and pre-indexed stores to SP; the worst case
of an entry point is the deepest path through the direct calls (BL, and B to
another function: tail calls counted as calls, which can only over-estimate).
An indirect call or recursion makes the depth unknown, and says so.
"""

from __future__ import annotations

import collections
import dataclasses
import math

import capstone
from capstone import arm_const as A

FLASH_LINE_BYTES = 16
ICACHE_LINES = 64
DCACHE_LINES = 8


def disassembler() -> capstone.Cs:
    md = capstone.Cs(capstone.CS_ARCH_ARM, capstone.CS_MODE_THUMB | capstone.CS_MODE_MCLASS)
    md.detail = True
    return md


def stm32f4_wait_states(clock_hz: float) -> int:
    """Flash wait states of an STM32F405/407 at 2.7 to 3.6 V (RM0090 table 10:
    one wait state per 30 MHz of HCLK above the first 30)."""
    return max(0, math.ceil(clock_hz / 30e6) - 1)


_FP3 = {"vmla", "vmls", "vnmla", "vnmls", "vfma", "vfms", "vfnma", "vfnms"}
_FP14 = {"vdiv", "vsqrt"}
_FP_LIST = {"vldmia", "vldmdb", "vstmia", "vstmdb", "vpush", "vpop", "vldm", "vstm"}
_MULTI = {"ldm", "ldmia", "ldmdb", "ldmfd", "stm", "stmia", "stmdb", "stmea", "push", "pop"}
_BRANCH = {"b", "bl", "blx", "bx", "cbz", "cbnz"}


@dataclasses.dataclass(frozen=True)
class Insn:
    """What the model needs of one instruction."""

    address: int
    size: int
    cycles: int        # not counting a taken branch's refill or wait states
    kind: str          # "load1" (single load), "store1", "other"
    branch: bool       # may change the flow (a taken branch pays the refill)
    literal: int | None  # the flash address a PC-relative load reads


def classify(ins) -> Insn:
    """The base cycles of one capstone instruction (see the module's table)."""
    m = ins.mnemonic.split(".")[0]
    base = m[:-1] if m.endswith("s") and m[:-1] in ("mov", "add", "sub", "mul", "lsl", "lsr", "asr") else m
    try:
        writes_pc = A.ARM_REG_PC in ins.regs_access()[1]
    except capstone.CsError:
        writes_pc = False
    flow = any(ins.group(g) for g in (capstone.CS_GRP_JUMP, capstone.CS_GRP_CALL, capstone.CS_GRP_RET))
    kind, literal = "other", None
    if base in _BRANCH or (flow and base not in _MULTI and not base.startswith(("ldr", "tb"))):
        cycles, branch = 1, True
    elif base in ("tbb", "tbh"):
        cycles, branch = 3, True  # 2 + P: the refill is added when taken (always)
    elif base in _MULTI:
        cycles, branch = 1 + _registers_moved(ins, base in ("push", "pop")), writes_pc
    elif base in _FP_LIST:
        cycles, branch = 1 + _registers_moved(ins, base in ("vpush", "vpop")), False
    elif base in ("ldrd", "strd"):
        cycles, branch = 3, False
    elif base.startswith("ldr") or base.startswith("str") or base in ("vldr", "vstr", "ldrex", "strex"):
        cycles, branch = 2, writes_pc
        kind = "load1" if base.startswith(("ldr", "vldr")) else "store1"
        mem = [op for op in ins.operands if op.type == A.ARM_OP_MEM]
        if mem and mem[0].mem.base == A.ARM_REG_PC and mem[0].mem.index == 0:
            literal = ((ins.address + 4) & ~3) + mem[0].mem.disp
    elif base in ("sdiv", "udiv"):
        cycles, branch = 12, False
    elif base in _FP3:
        cycles, branch = 3, False
    elif base in _FP14:
        cycles, branch = 14, False
    elif base == "vmov" and sum(1 for op in ins.operands if op.type == A.ARM_OP_REG) >= 3:
        cycles, branch = 2, False
    else:
        cycles, branch = 1, writes_pc
    return Insn(ins.address, ins.size, cycles, kind, branch, literal)


def _registers_moved(ins, stack_form: bool) -> int:
    """N of a load or store multiple: its register list (the base register,
    an operand of LDM/STM/VLDM, is not moved; PUSH/POP have none)."""
    n = sum(1 for op in ins.operands if op.type == A.ARM_OP_REG)
    return max(n if stack_form else n - 1, 1)


@dataclasses.dataclass
class Block:
    """A translated block of the emulator: its instructions, precomputed."""

    address: int
    end: int
    n_insn: int
    cycles: int                 # base cycles, pipelining inside the block applied
    branch_last: bool
    lines: tuple                # (line address, cycles spent in it), in order
    literals: tuple             # flash addresses read by PC-relative loads


def decode_block(md: capstone.Cs, code: bytes, address: int) -> Block:
    insns = [classify(i) for i in md.disasm(code, address)]
    cycles, lines, literals, prev = 0, [], [], "other"
    for ins in insns:
        c = ins.cycles
        if prev == "load1" and ins.kind in ("load1", "store1"):
            c -= 1
        prev = ins.kind
        cycles += c
        line = ins.address & ~(FLASH_LINE_BYTES - 1)
        last_line = (ins.address + ins.size - 1) & ~(FLASH_LINE_BYTES - 1)
        if not lines or lines[-1][0] != line:
            lines.append([line, 0])
        lines[-1][1] += c
        if last_line != line:
            lines.append([last_line, 0])
        if ins.literal is not None:
            literals.append(ins.literal & ~(FLASH_LINE_BYTES - 1))
    end = insns[-1].address + insns[-1].size if insns else address
    return Block(address, end, len(insns), cycles, bool(insns) and insns[-1].branch,
                 tuple((a, c) for a, c in lines), tuple(literals))


@dataclasses.dataclass(frozen=True)
class CycleModel:
    """The stated model of the module docstring. ``wait_states`` None: from the clock."""

    clock_hz: float = 168e6
    wait_states: int | None = None
    art: bool = True
    refill_cycles: int = 3

    def __post_init__(self):
        if not (1e6 <= self.clock_hz <= 1e9):
            raise ValueError(f"clock_hz: expected 1 MHz to 1 GHz, got {self.clock_hz:g}")
        if self.wait_states is not None and not 0 <= self.wait_states <= 15:
            raise ValueError(f"wait_states: expected 0 to 15, got {self.wait_states}")
        if not 1 <= self.refill_cycles <= 3:
            raise ValueError(f"refill_cycles: the manual's range is 1 to 3, got {self.refill_cycles}")

    @property
    def ws(self) -> int:
        return self.wait_states if self.wait_states is not None else stm32f4_wait_states(self.clock_hz)

    def to_json(self) -> dict:
        return {"clock_hz": self.clock_hz, "wait_states": self.ws, "art": self.art,
                "refill_cycles": self.refill_cycles}


class CycleCounter:
    """Cycles of a trace of executed blocks under a :class:`CycleModel`; the
    flash caches persist between calls of :meth:`count`."""

    def __init__(self, model: CycleModel, flash_range: tuple[int, int]):
        self.model = model
        self._ws = model.ws
        self._flash_lo, self._flash_hi = flash_range
        self._icache: collections.OrderedDict = collections.OrderedDict()
        self._dcache: collections.OrderedDict = collections.OrderedDict()

    def _hit(self, cache, line, size) -> bool:
        if line in cache:
            cache.move_to_end(line)
            return True
        cache[line] = None
        if len(cache) > size:
            cache.popitem(last=False)
        return False

    def count(self, blocks: list[Block]) -> tuple[int, int]:
        """(instructions, cycles) of one call's blocks, in execution order."""
        ws, art, refill = self._ws, self.model.art, self.model.refill_cycles
        lo, hi = self._flash_lo, self._flash_hi
        n = cycles = 0
        prev_line, prev_line_cycles = None, 0
        came_by_branch = True  # the call itself
        for i, b in enumerate(blocks):
            n += b.n_insn
            cycles += b.cycles
            nxt = blocks[i + 1].address if i + 1 < len(blocks) else None
            taken = b.branch_last and nxt != b.end
            if taken:
                cycles += refill
            if ws and lo <= b.address < hi:
                for j, (line, c) in enumerate(b.lines):
                    if line == prev_line and (j > 0 or not came_by_branch):
                        prev_line_cycles += c  # still in the fetched line
                        continue
                    sequential = prev_line is not None and line == prev_line + FLASH_LINE_BYTES and \
                        (j > 0 or not came_by_branch)
                    if not art:
                        cycles += ws
                    elif not self._hit(self._icache, line, ICACHE_LINES):
                        cycles += max(0, ws + 1 - prev_line_cycles) if sequential else ws
                    prev_line, prev_line_cycles = line, c
                for line in b.literals:
                    if lo <= line < hi and (not art or not self._hit(self._dcache, line, DCACHE_LINES)):
                        cycles += ws
            came_by_branch = taken
        return n, cycles


# --- worst-case stack -------------------------------------------------------------------------------------

@dataclasses.dataclass
class FunctionInfo:
    name: str
    address: int
    frame_bytes: int
    calls: set
    indirect: bool


def analyse_functions(code_at, functions: dict[str, tuple[int, int]], data_ranges: list[tuple[int, int]]) -> dict:
    """Own frame and direct callees of each function. ``code_at(addr, n)`` reads
    the image; ``functions``: name -> (address, size); ``data_ranges``: literal
    pools to skip (from the ELF's $d mapping symbols)."""
    md = disassembler()
    by_address = {addr: name for name, (addr, size) in functions.items()}
    out = {}
    for name, (addr, size) in functions.items():
        frame, calls, indirect = 0, set(), False
        pieces = code_pieces(addr, addr + size, data_ranges)
        for lo, hi in pieces:
            for ins in md.disasm(code_at(lo, hi - lo), lo):
                m = ins.mnemonic.split(".")[0]
                ops = ins.operands
                if m in ("push", "vpush"):
                    width = 8 if any(ins.reg_name(op.reg).startswith("d") for op in ops if op.type == A.ARM_OP_REG) else 4
                    frame += width * sum(1 for op in ops if op.type == A.ARM_OP_REG)
                elif m in ("stmdb",) and ops and ops[0].type == A.ARM_OP_REG and ops[0].reg == A.ARM_REG_SP \
                        and ins.writeback:
                    frame += 4 * (len(ops) - 1)
                elif m in ("sub", "subw") and len(ops) >= 2 and ops[0].type == A.ARM_OP_REG \
                        and ops[0].reg == A.ARM_REG_SP and ops[-1].type == A.ARM_OP_IMM:
                    frame += ops[-1].imm
                elif m.startswith("str") and ins.writeback and any(
                        op.type == A.ARM_OP_MEM and op.mem.base == A.ARM_REG_SP for op in ops):
                    mem = [op for op in ops if op.type == A.ARM_OP_MEM][0]
                    frame += max(0, -mem.mem.disp) if mem.mem.disp else 0
                elif m in ("bl", "b", "blx") and ops and ops[0].type == A.ARM_OP_IMM:
                    target = ops[0].imm & ~1
                    callee = by_address.get(target)
                    if callee is not None and callee != name and (m != "b" or not addr <= target < addr + size):
                        calls.add(callee)
                elif m == "blx" or (m == "bx" and ops and ops[0].reg != A.ARM_REG_LR):
                    indirect = True
        out[name] = FunctionInfo(name, addr, frame, calls, indirect)
    return out


def code_pieces(lo: int, hi: int, data_ranges) -> list[tuple[int, int]]:
    pieces, start = [], lo
    for dlo, dhi in sorted(data_ranges):
        if dhi <= start or dlo >= hi:
            continue
        if dlo > start:
            pieces.append((start, dlo))
        start = max(start, dhi)
    if start < hi:
        pieces.append((start, hi))
    return pieces


@dataclasses.dataclass(frozen=True)
class StackDepth:
    entry: str
    bytes: int | None     # None: unknown (an indirect call or recursion on the way)
    path: tuple           # the deepest chain of calls
    reason: str = ""


def worst_case_stack(functions: dict, entry: str) -> StackDepth:
    """The deepest chain of frames from ``entry`` (see :func:`analyse_functions`)."""
    memo: dict = {}

    def depth(name, on_path):
        if name in on_path:
            raise _Unbounded(f"recursion through {name}")
        if name in memo:
            return memo[name]
        f = functions[name]
        if f.indirect:
            raise _Unbounded(f"{name} makes an indirect call")
        best, best_path = 0, ()
        for callee in sorted(f.calls):
            d, p = depth(callee, on_path | {name})
            if d > best:
                best, best_path = d, p
        memo[name] = (f.frame_bytes + best, (name, *best_path))
        return memo[name]

    try:
        d, path = depth(entry, frozenset())
        return StackDepth(entry, d, path)
    except _Unbounded as e:
        return StackDepth(entry, None, (), str(e))


class _Unbounded(Exception):
    pass
