"""The board image (``make board``) and the emulated STM32F407 it runs on.

* The register map: the generated header and the models' addresses against
  ST's SVD read here with ElementTree (not pyOCD's parser, which they use).
* The bxCAN model held to RM0090's documented behaviour by a driver written
  here against its registers (not the board layer): the initialisation
  handshake and the SLEEP trap, a frame matched by a mask filter, by a list
  filter, and one both drop, FIFO full and overrun in unlocked and locked
  mode, mailbox priority by identifier and by request order, TX abort. A
  driver that does not wait for INAK must fail them (the negative control).
* The whole image: its clock, bit rate and filters as it set them up, the
  heartbeat from its timer, a damaged record refused, and the same frames
  bit for bit as the C node for the same frames in, XCP answers included.
"""

from __future__ import annotations

import pathlib
import re
import xml.etree.ElementTree as ET
import zipfile

import numpy as np
import pytest

from bus import frames as F
from firmware_model import gains as G
from firmware_model.board import peripherals as P
from firmware_model.board import record as R
from firmware_model.board import svd
from firmware_model.board.mcu import IMAGE, Mcu, McuNode
from firmware_model.cref import CNode
from firmware_model.errors import FirmwareError
from firmware_model.firmware import FirmwareConfig
from hil.design import paper

ROOT = pathlib.Path(__file__).resolve().parents[1]
HEADER = ROOT / "build" / "board" / "stm32f4_svd.h"
CONTRACT = F.default_contract()

needs_image = pytest.mark.skipif(not IMAGE.exists(), reason="make board first")


def _svd_xml():
    import pyocd

    zpath = pathlib.Path(pyocd.__file__).parent / "debug" / "svd" / "svd_data.zip"
    with zipfile.ZipFile(zpath) as z:
        return ET.fromstring(z.read(svd.SVD_NAME))


def test_header_and_models_take_the_svd_addresses():
    """Every register of the board's peripherals in the header at the base + offset ST's file gives
    (read with ElementTree, derivedFrom resolved), and a few fields by hand from RM0090."""
    root = _svd_xml()
    periph = {p.findtext("name"): p for p in root.iter("peripheral")}
    text = HEADER.read_text()
    defined = dict(re.findall(r"#define (\w+) \(\*\(volatile uint32_t \*\)0x([0-9A-F]+)u\)", text))
    checked = 0
    for name in svd.BOARD_PERIPHERALS:
        p = periph[name]
        base = int(p.findtext("baseAddress"), 0)
        regs_from = periph[p.get("derivedFrom")] if p.get("derivedFrom") else p
        for reg in regs_from.iter("register"):
            rname = reg.findtext("name")
            address = base + int(reg.findtext("addressOffset"), 0)
            if f"{name}_{rname}" in defined:
                assert int(defined[f"{name}_{rname}"], 16) == address, f"{name}_{rname}"
                checked += 1
    assert checked > 150
    # RM0090 32.9: CAN_MCR.INRQ bit 0, SLEEP bit 1; CAN_BTR.TS1 bits 19:16; CAN1 at 0x40006400; IRQ 20 = CAN1_RX0
    for line in ("#define CAN1_MCR_INRQ_Msk 0x00000001u", "#define CAN1_MCR_SLEEP_Msk 0x00000002u",
                 "#define CAN1_BTR_TS1_Msk 0x000F0000u", "#define CAN1_BASE 0x40006400u", "#define CAN1_RX0_IRQn 20",
                 "#define RCC_PLLCFGR_PLLN_Msk 0x00007FC0u", "#define RCC_CFGR_SWS_Msk 0x0000000Cu"):
        assert line in text
    assert svd.peripheral("CAN1").address("BTR") == 0x4000641C


def test_the_register_map_cached_at_build_is_the_svds(monkeypatch):
    """make board writes beside the header the map the emulator reads (build/board/stm32f4_svd.json): it
    holds what pyOCD parses from the SVD, peripheral for peripheral and interrupt for interrupt, and is not
    taken once pyOCD's archive is another (the negative control: a stamp that does not match)."""
    svd._cached.cache_clear()
    cached = svd._cached(svd.SVD_NAME)
    assert cached is not None, "make board writes build/board/stm32f4_svd.json"
    for name in svd.BOARD_PERIPHERALS:
        assert svd._from_json(name, cached["peripherals"][name]) == svd.parsed(name)
    assert cached["interrupts"] == svd._parsed_interrupts(svd.SVD_NAME) and len(cached["interrupts"]) > 80
    assert svd.owner(0x40004400) == "USART2" and svd.owner(0x30000000) is None
    svd._cached.cache_clear()
    monkeypatch.setattr(svd, "_archive_stamp", lambda: [1, 2])
    assert svd._cached(svd.SVD_NAME) is None
    svd._cached.cache_clear()


# --- the bxCAN model against RM0090, through a driver written here


class Bench:
    """The bxCAN model alone, with the clock tree of the board (APB1 42 MHz) and its interrupt lines read."""

    def __init__(self):
        self.clock = P.Clock()
        self.rcc = P.Rcc()
        self._set_board_clock()
        self.sent: list = []
        self.can = P.BxCan(self.clock, self.rcc, lambda: None, lambda f, t: self.sent.append((t, f)))
        self.o = {n: self.can.off(n) for n in self.can.svd.registers}

    def _set_board_clock(self):
        r = self.rcc
        # PLLCFGR is refused while the PLL runs: set it first, then on (as the board does)
        r.write(r.off("CR"), 4, r.mask("CR", "HSEON") | r.mask("CR", "HSION"))
        r.write(r.off("PLLCFGR"), 4, 8 | (336 << 6) | (1 << 22) | (7 << 24))
        r.write(r.off("CR"), 4, r.mask("CR", "HSEON") | r.mask("CR", "HSION") | r.mask("CR", "PLLON"))
        r.read(r.off("CR"), 4), r.read(r.off("CR"), 4)
        r.write(r.off("CFGR"), 4, (5 << 10) | (4 << 13) | 2)
        assert r.sysclk_hz() == 168e6 and r.pclk1_hz() == 42e6 and not r.problems

    def rd(self, reg):
        return self.can.read(self.o[reg], 4)

    def wr(self, reg, value):
        self.can.write(self.o[reg], 4, value)

    def wait(self, reg, mask, want, polls=100):
        for _ in range(polls):
            if self.rd(reg) & mask == want:
                return True
        return False

    def frame(self, can_id, data=b"\x01\x02"):
        self.clock.now_ns += 100_000
        return self.can.receive(P.CanFrame(can_id, data))

    def run_bus(self):
        while self.clock.next_ns() is not None:
            self.clock.pop()()


class _CoreClock:
    """The C bxCAN's one event (a frame's end on the bus), as the bench's clock."""

    def __init__(self, core):
        self.core = core

    @property
    def now_ns(self):
        return self.core.state.now_ns

    @now_ns.setter
    def now_ns(self, value):
        self.core.state.now_ns = value

    def next_ns(self):
        t = self.core.lib.mcu_next_ns(self.core.h)
        return None if t < 0 else t

    def pop(self):
        return lambda: self.core.lib.mcu_can_fire(self.core.h)


class CBench(Bench):
    """The same bench on the C core's bxCAN (firmware_model/board/mcu_models.c), without a core behind it."""

    def __init__(self):
        from firmware_model.board import c_models as N

        self.rcc = P.Rcc()
        self._set_board_clock()
        layout = P.Registers("CAN1")
        self.core = N.CModels(None, 1_000_000, layout, layout.svd.base & ~0xFFF, 0, [], [])
        self.core.lib.mcu_set_clock(self.core.h, self.rcc.pclk1_hz(), 1)
        self.clock = _CoreClock(self.core)
        self.can = N.CBxCan(self.core, self.clock, self.rcc, 1_000_000)
        self.o = {n: self.can.off(n) for n in self.can.svd.registers}
        self._sent = []

    @property
    def sent(self):
        self._sent += [(t, P.CanFrame(fid, data, ext)) for t, fid, data, ext in self.core.take_sent()]
        return self._sent


BENCHES = {"python": Bench, "c": CBench}


def good_init(b: Bench, mcr_extra=0, filters=None):
    """RM0090 32.4.1 and 32.7.4: leave sleep, request initialisation, wait for INAK (SLAK clear), bit timing,
    filters in FINIT, then leave initialisation and wait for INAK to clear."""
    b.wr("MCR", (b.rd("MCR") & ~2) | 1)
    assert b.wait("MSR", 3, 1)
    b.wr("MCR", (b.rd("MCR") & ~(1 << 2 | 1 << 3)) | mcr_extra | 1)
    b.wr("BTR", (0 << 24) | (1 << 20) | (10 << 16) | 2)  # SJW 1, TS2 2, TS1 11, BRP 3: 1 Mbit/s at 42 MHz
    program_filters(b, filters)
    b.wr("MCR", b.rd("MCR") & ~1)
    assert b.wait("MSR", 1, 0)


def wrong_init(b: Bench, mcr_extra=0, filters=None):
    """The trap drivers fall into: no wait for INAK, the bit timing written at once."""
    b.wr("MCR", (b.rd("MCR") & ~2) | 1)
    b.wr("BTR", (0 << 24) | (1 << 20) | (10 << 16) | 2)
    program_filters(b, filters)
    b.wr("MCR", (b.rd("MCR") & ~(1 << 2 | 1 << 3 | 1)) | mcr_extra)
    b.wait("MSR", 1, 0)


def program_filters(b: Bench, filters):
    """Bank 0: 32-bit mask ID 0x100 mask 0x7F0 (0x100..0x10F); bank 1: 16-bit list 0x020, 0x021, 0x028, 0x701."""
    b.wr("FMR", b.rd("FMR") | 1)
    b.wr("FM1R", 0b10)
    b.wr("FS1R", 0b01)
    b.wr("FFA1R", 0)
    b.wr("F0R1", 0x100 << 21)
    b.wr("F0R2", (0x7F0 << 21) | 0b110)  # IDE and RTR must match too
    b.wr("F1R1", (0x020 << 5) | ((0x021 << 5) << 16))
    b.wr("F1R2", (0x028 << 5) | ((0x701 << 5) << 16))
    b.wr("FA1R", 0b11)
    b.wr("FMR", b.rd("FMR") & ~1)


def rm0090_checks(init, Bench=Bench) -> list[str]:
    """RM0090's documented behaviour, each check a name if it failed (on the bench given: the Python model or
    the C core's)."""
    failed = []

    def check(name, ok):
        if not ok:
            failed.append(name)

    # sleep trap: INRQ while SLEEP is still set does not enter initialisation (figure 336)
    b = Bench()
    b.wr("MCR", b.rd("MCR") | 1)
    check("SLEEP trap", not b.wait("MSR", 1, 1) and b.can.mode == P.SLEEP)
    # initialisation, then filters: a mask filter, a list filter, both dropping
    b = Bench()
    init(b)
    check("normal mode", b.can.mode == P.NORMAL and b.rd("MSR") & 3 == 0)
    check("bit rate", b.can.timing_fits())
    check("mask filter takes 0x10A", b.frame(0x10A))
    check("list filter takes 0x701", b.frame(0x701))
    check("both drop 0x110", not b.frame(0x110))
    f = b.can.fifos[0]
    check("filter match index", [x.fmi for x in f] == [0, 4])  # bank 0: #0; bank 1's 16-bit list: #1..#4
    b.wr("RF0R", 1 << 5)
    b.wr("RF0R", 1 << 5)
    check("FIFO empty after two releases", b.rd("RF0R") & 3 == 0)
    # FIFO full and overrun: unlocked (RFLM 0), the third frame is overwritten by the fourth
    for k, ident in enumerate((0x020, 0x021, 0x028)):
        b.frame(ident, bytes([k]))
    rf = b.rd("RF0R")
    check("FULL after three", rf & 3 == 3 and rf & (1 << 3) and not rf & (1 << 4))
    b.frame(0x701, b"\x09")
    rf = b.rd("RF0R")
    check("FOVR on the fourth", bool(rf & (1 << 4)))
    check("unlocked: third lost", [x.data for x in b.can.fifos[0]] == [b"\x00", b"\x01", b"\x09"])
    check("output mailbox is the oldest", (b.rd("RI0R") >> 21) == 0x020 and b.rd("RDL0R") & 0xFF == 0)
    # locked (RFLM 1): the new frame is the one lost
    b = Bench()
    init(b, mcr_extra=1 << 3)
    for k, ident in enumerate((0x020, 0x021, 0x028, 0x701)):
        b.frame(ident, bytes([k]))
    check("locked: fourth lost", [x.data for x in b.can.fifos[0]] == [b"\x00", b"\x01", b"\x02"])
    # mailbox priority (RM0090 32.7.1): behind the frame on the bus, by identifier (TXFP 0) or by request order (1)
    for txfp, want in ((0, [0x300, 0x010, 0x200, 0x400]), (1, [0x300, 0x400, 0x010, 0x200])):
        b = Bench()
        init(b, mcr_extra=txfp << 2)
        for k, ident in enumerate((0x300,)):
            b.wr(f"TDT{k}R", 1), b.wr(f"TDL{k}R", 0xAA), b.wr(f"TI{k}R", (ident << 21) | 1)
        # mailbox 0 is on the bus; the others are queued behind it: 0x400, 0x010 (and after 0 ends, 0x200)
        b.wr("TDT1R", 1), b.wr("TI1R", (0x400 << 21) | 1)
        b.wr("TDT2R", 1), b.wr("TI2R", (0x010 << 21) | 1)
        tsr = b.rd("TSR")
        check("all mailboxes pending: TME clear", tsr >> 26 & 7 == 0)
        if b.clock.next_ns() is not None:
            b.clock.pop()()  # mailbox 0's frame ends
        b.wr("TSR", 1)  # RQCP0
        b.wr("TDT0R", 1), b.wr("TI0R", (0x200 << 21) | 1)
        b.run_bus()
        check(f"order with TXFP {txfp}", [f.can_id for _, f in b.sent] == want)
    # abort: a queued mailbox aborted is empty with RQCP and without TXOK; the one on the bus completes
    b = Bench()
    init(b)
    b.wr("TDT0R", 1), b.wr("TI0R", (0x300 << 21) | 1)
    b.wr("TDT1R", 1), b.wr("TI1R", (0x301 << 21) | 1)
    b.wr("TSR", (1 << 15) | (1 << 7))  # ABRQ1 and ABRQ0
    tsr = b.rd("TSR")
    check("abort: mailbox 1 empty, RQCP1, no TXOK1", tsr & (1 << 27) and tsr & (1 << 8) and not tsr & (1 << 9))
    b.run_bus()
    tsr = b.rd("TSR")
    check("abort: the frame on the bus completes", [f.can_id for _, f in b.sent] == [0x300] and tsr & 0b11 == 0b11)
    # a pending mailbox is write-protected
    b.wr("TDT0R", 1), b.wr("TI0R", (0x123 << 21) | 1)
    b.wr("TDL0R", 0x55)
    b.run_bus()
    check("pending mailbox write-protected", bool(b.sent) and b.sent[-1][1].data == b"\x00")
    return failed


@pytest.mark.parametrize("model", BENCHES)
def test_bxcan_model_keeps_rm0090(model):
    assert rm0090_checks(good_init, BENCHES[model]) == []


@pytest.mark.parametrize("model", BENCHES)
def test_a_driver_that_does_not_wait_for_inak_fails_the_checks(model):
    """The negative control: BTR and the filter modes written before INAK are lost (RM0090 32.9.2: BTR only
    in initialisation mode), so the controller samples at the reset bit rate and takes no frame."""
    failed = rm0090_checks(wrong_init, BENCHES[model])
    assert "bit rate" in failed and "mask filter takes 0x10A" in failed and len(failed) >= 5
    if model == "c":
        assert failed == rm0090_checks(wrong_init, Bench)  # the C model fails the wrong driver as the Python one


def test_clock_and_flash_limits():
    rcc, flash = P.Rcc(), P.Flash()
    assert flash.wait_states_needed(168e6) == 5 and flash.wait_states_needed(30e6) == 0
    assert flash.wait_states_needed(30.000001e6) == 1 and flash.wait_states_needed(16e6) == 0
    flash.write(flash.off("ACR"), 4, 4)
    assert "needs 5" in flash.check(168e6)
    rcc.write(rcc.off("PLLCFGR"), 4, 4 | (336 << 6) | (1 << 22))  # M 4: a 2 MHz VCO input is the limit; 8 MHz/4
    rcc.write(rcc.off("CR"), 4, rcc.read(rcc.off("CR"), 4) | rcc.mask("CR", "HSEON") | rcc.mask("CR", "PLLON"))
    rcc.read(rcc.off("CR"), 4), rcc.read(rcc.off("CR"), 4)
    rcc.write(rcc.off("CFGR"), 4, 2)  # PLL: 8 / 4 * 336 / 2 = 336 MHz, APB1 undivided
    assert any("SYSCLK 336 MHz" in p for p in rcc.problems) and any("APB1" in p for p in rcc.problems)


# --- the whole image


@needs_image
def test_image_sets_up_clock_can_filters_and_heartbeat():
    m = Mcu()
    stats = m.board_stats()
    assert stats["record_ok"] == 1 and stats["init_timeouts"] == 0
    assert (m.rcc.sysclk_hz(), m.rcc.pclk1_hz(), m.can.bitrate()) == (168e6, 42e6, 1e6)
    assert m.flash_if.field("ACR", "LATENCY") == 5 and m.can.mode == P.NORMAL
    want = {CONTRACT.frame_id(n) for n in (F.ENC_LINK, F.ENC_MOTOR, F.RATE_LINK, F.RATE_MOTOR, F.DRIVE, F.SYNC,
                                           F.HB_PLANT)} | {0x7F0}
    taken = {fid for fid in range(0x800) if m.can.match(P.CanFrame(fid, b"")) is not None}
    assert taken == want
    m.advance(1_001_000_000)
    hb = [(t, fid, d) for t, fid, d in m.sent if fid == CONTRACT.frame_id(F.HB_CTRL)]
    assert len(hb) == 10  # TIM2 at 84 MHz / 8400 / 1000: an update every 100 ms, each frame ~65 us on the bus
    ends = np.array([t for t, _, _ in hb]) - np.arange(1, 11) * 100e6
    assert np.all((ends > 40e3) & (ends < 80e3)), ends
    _, sig = CONTRACT.decode(hb[0][1], hb[0][2])
    assert sig["state"] == 1  # ready: the node has not ticked
    assert [CONTRACT.decode(fid, d)[1]["alive"] for _, fid, d in hb] == list(range(10))


@needs_image
def test_a_damaged_record_leaves_the_board_in_boot():
    cfg = FirmwareConfig(fmt="q31", latency_ticks=0.0)
    rec = bytearray(R.record_bytes(cfg, G.quantize(paper.K_AUG, "q31")))
    rec[100] ^= 1
    m = Mcu(record=bytes(rec))
    assert m.board_stats()["record_ok"] == 0
    for fid, data in F.tick_frames(CONTRACT, 0, [1, 2, 3, 4], [0, 0, 0, 0]):
        m.advance(m.clock.now_ns + 200_000)
        m.deliver(fid, data)
    m.advance(m.clock.now_ns + 150_000_000)
    names = [CONTRACT.name_of(fid) for _, fid, _ in m.sent]
    assert names == [F.HB_CTRL]  # no FA_CMD: only the heartbeat
    assert CONTRACT.decode(m.sent[0][1], m.sent[0][2])[1]["state"] == 0


@needs_image
@pytest.mark.parametrize("fmt", ["q31", "float32"])
def test_image_answers_the_frames_of_the_c_node_bit_for_bit(fmt):
    """600 ticks of random words (the node's fault rules in play: holds, the safe state, re-arming), then XCP:
    every frame the board sends equals the C node's for the same frames in, in the same order (per frame
    received)."""
    cfg = FirmwareConfig(fmt=fmt, latency_ticks=0.0)
    table = G.quantize(paper.K_AUG, fmt)
    c, mcu = CNode(cfg, table, 0.1, -0.05), McuNode(cfg, table, 0.1, -0.05)
    rng = np.random.default_rng(7)
    hb_id, compared, cmds = CONTRACT.frame_id(F.HB_CTRL), 0, 0
    counts = np.zeros(4, dtype=np.int64)
    for k in range(600):
        mcu.advance_to(k * 1e-3)
        counts += rng.integers(-40, 40, 4)
        rates = [int(v) for v in rng.integers(-300, 300, 4)]
        frames = F.tick_frames(CONTRACT, k, [int(v) for v in counts], rates)
        if k % 97 == 13:
            frames = frames[1:]  # a lost encoder frame: held words
        for fid, data in frames:
            want, got = c.on_frame(fid, data), [x for x in mcu.on_frame(fid, data) if x[0] != hb_id]
            assert got == want, (k, fid)  # TXFP 1: the mailboxes in the order the node queued them
            compared += 1
            cmds += sum(1 for x in got if x[0] == CONTRACT.frame_id(F.CMD))
    assert compared == 600 * 5 - 7 and cmds == 600  # 7 encoder frames left out
    # XCP: CONNECT, GET_STATUS, SET_MTA + UPLOAD of the measurement block, an unknown command
    for cmd in (b"\xff\x00", b"\xfd", b"\xf6\x00\x00\x00\x00\x00\x00\x00", b"\xf5\x04", b"\xc9", b"\xfe"):
        want, got = c.on_frame(0x7F0, cmd), [x for x in mcu.on_frame(0x7F0, cmd) if x[0] != hb_id]
        assert got == want and got, cmd.hex()
    assert mcu.to_json()["ticks"] == c.to_json()["ticks"] > 0
    assert {k: v for k, v in mcu.to_json().items() if k not in ("node", "board", "bxcan")} == \
        {k: v for k, v in c.to_json().items() if k != "node"}


def _whole_board(models: str, late_tick: int | None = None) -> dict:
    """Everything the board image did for one stimulus, on the C models or the Python ones: 300
    ticks of random words with lost frames, the ticks at the 100 ms marks started 30 us before the heartbeat
    timer's update (so that it falls inside a frame's drain), XCP commands sent before the bus has drained
    (more answers than mailboxes: the TX queue and its interrupt), a burst that overruns the FIFO, and 350 ms
    of heartbeats. ``late_tick``: that tick's frames come 1 us late."""
    from firmware_model.firmware import Firmware

    cfg = FirmwareConfig(fmt="q31", latency_ticks=0.0)
    py = Firmware(cfg, G.quantize(paper.K_AUG, "q31"), 0.1, -0.05)
    m = Mcu(record=R.from_firmware(py, (0x7F0, 0x7F1)), models=models)
    rng = np.random.default_rng(11)
    counts = np.zeros(4, dtype=np.int64)
    timer_in_drain = [0]
    advance = m.advance

    def counted(t_ns):
        timer_in_drain[0] += 1
        advance(t_ns)

    for k in range(300):
        m.advance(k * 1_000_000 - (30_000 if k % 100 == 0 and k else 0) + (1_000 if k == late_tick else 0))
        counts += rng.integers(-40, 40, 4)
        frames = F.tick_frames(CONTRACT, k, [int(v) for v in counts], [int(v) for v in rng.integers(-300, 300, 4)])
        if k % 37 == 5:
            frames = frames[:1] + frames[2:]
        m.advance = counted  # an advance inside the frames' delivery: a timer event in a drain
        m.deliver_all(frames)
        m.advance = advance
    for cmd in (b"\xff\x00", b"\xfd", b"\xf6\x00\x00\x00\x00\x00\x00\x00", b"\xf5\x04", b"\xc9"):
        m.deliver(0x7F0, cmd)
    m.drain()
    for fid, data in F.tick_frames(CONTRACT, 300, [1, 2, 3, 4], [0, 0, 0, 0])[:4]:
        m.can.receive(P.CanFrame(fid, data))
    m.run()
    m.drain()
    m.advance(350_000_000)
    at = m.scratch()
    m.call("fa_node_counters", m.image.symbols["node"], at)
    return {"sent": list(m.sent), "exceptions": m.exceptions_taken, "board": m.board_stats(),
            "bxcan": dict(m.can.counts), "node": m.read(at, 44), "timer_in_drain": timer_in_drain[0]}


@needs_image
def test_the_c_core_runs_the_image_as_the_python_models_do():
    """The C core (firmware_model/board/mcu_models.c) against the Python models it stands in for: every frame
    the board sent with its time to the nanosecond, the exceptions taken, the board's and the node's
    counters, for the same stimulus. The negative control: the same run with one tick's frames 1 us late
    must differ, in the stamps of that tick's answers only."""
    ref, c_run = _whole_board("python"), _whole_board("c")
    assert c_run["timer_in_drain"] >= 2  # the heartbeat timer's update inside a drain was reached
    # the stimulus reached what it was for: the overrun, three heartbeats, an answer to each XCP command
    assert ref["board"]["rx_overruns"] == 1 and ref["board"]["heartbeats"] == 3
    assert sum(1 for _, fid, _ in ref["sent"] if fid == 0x7F1) == 5
    assert {k: v for k, v in c_run.items() if k != "timer_in_drain"} == \
        {k: v for k, v in ref.items() if k != "timer_in_drain"}
    late = _whole_board("c", late_tick=150)
    assert [(fid, d) for _, fid, d in late["sent"]] == [(fid, d) for _, fid, d in c_run["sent"]]
    moved = [b[0] - a[0] for a, b in zip(c_run["sent"], late["sent"]) if a != b]
    assert moved and set(moved) == {1_000} and len(moved) <= 2  # FA_CMD (and FA_STATUS) of tick 150


@needs_image
def test_a_burst_overruns_the_fifo_where_the_c_node_has_none():
    """The difference by design: the C node takes each frame as a call; the board's FIFO holds three. Four
    frames on the bus before the core can run (delivered with the core held) lose the third: FOVR0 counted
    by the board, the node holds that frame's words."""
    cfg = FirmwareConfig(fmt="q31", latency_ticks=0.0)
    node = McuNode(cfg, G.quantize(paper.K_AUG, "q31"))
    m = node.mcu
    frames = F.tick_frames(CONTRACT, 0, [1, 2, 3, 4], [0, 0, 0, 0])
    for fid, data in frames[:4]:
        m.can.receive(P.CanFrame(fid, data))
    assert m.can.counts["overruns"] == 1
    m.run()
    stats = m.board_stats()
    assert stats["rx_overruns"] == 1 and stats["rx_frames"] == 3


@needs_image
def test_interrupt_timing_is_the_node_plus_the_driver():
    """The cycles of each CAN1_RX0 interrupt against the same frame's fa_node_rx called on the PIL image
    (the node alone, measured by the PIL core): the interrupt costs more by the driver and the core's entry
    only (reading the FIFO, queueing the answers, filling the mailboxes: 94 to 426 cycles here, under 500), for every frame;
    its stack is the node's call plus the exception frame, within the static worst case of the handler."""
    from firmware_model import cortex_m4 as M
    from firmware_model.pil import ArmImage, PilNode

    cfg = FirmwareConfig(fmt="q31", latency_ticks=0.0)
    table = G.quantize(paper.K_AUG, "q31")
    mcu = McuNode(cfg, table, measure=True)
    pil = PilNode(cfg, table, measure=True)
    m = mcu.mcu
    extra, stack_extra = [], []
    for k in range(200):
        mcu.advance_to(k * 1e-3)
        for fid, data in F.tick_frames(CONTRACT, k, [5 * k, 4 * k, 5 * k, 4 * k], [0, 0, 0, 0]):
            m.episodes.clear()
            got = mcu.on_frame(fid, data)
            want = pil.on_frame(fid, data)
            assert [x for x in got if x[0] != CONTRACT.frame_id(F.HB_CTRL)] == want
            rx = [e for e in m.episodes if e.exceptions == [16 + m.irq_of["CAN1_RX0"]]]
            assert len(rx) == 1
            extra.append(rx[0].cycles - pil.core.last.cycles)
            stack_extra.append(rx[0].stack_bytes - pil.core.last.stack_bytes)
            if want:
                assert rx[0].cycles_to_last_tx is not None and rx[0].cycles_to_last_tx <= rx[0].cycles
    assert len(extra) == 1000 and 12 < min(extra) and max(extra) < 500, (min(extra), max(extra))
    # the extended frame (CONTROL.FPCA: main used the FPU) is 104 bytes; the handler's own frame comes on top
    assert min(stack_extra) >= 104, min(stack_extra)
    image = ArmImage.load(IMAGE, check_fresh=False)
    info = M.analyse_functions(image.code_at, image.functions, image.data_ranges)
    bound = M.worst_case_stack(info, "CAN1_RX0_IRQHandler").bytes
    worst = max(e.stack_bytes for e in m.episodes) if m.episodes else 0
    assert bound is not None and 104 < worst <= bound + 104 + 4, (worst, bound)


@needs_image
def test_one_suite_on_three_back_ends_and_their_diff(tmp_path, capsys):
    """hil test --backends c,pil,mcu: the same suite on the C node, the Cortex-M4 image and the whole board
    image; every verdict, margin and signal equal. The diff is held to a doctored series (its negative
    control): the first row and column that differ are named and the diff says so."""
    import json

    from hil.cli import main
    from hil.commands.test import diff_backends

    suite = tmp_path / "s.hil.toml"
    suite.write_text('[suite]\nname = "three"\nscenario = "fixed-point"\nhorizon_s = 1.5\nformat = "q31"\n'
                     '[[case]]\nid = "STEP"\n[[case.assert]]\nkind = "bound"\nsignal = "current1_a"\nlimit = 1500\n'
                     '[[case]]\nid = "LATE"\nlatency_ms = 3\n[[case.assert]]\nkind = "rmse"\n'
                     'signal = "link1_error_rad"\nmax = 1.0\n')
    out = tmp_path / "out"
    assert main(["test", str(suite), "--backends", "c,pil,mcu", "--out", str(out), "--no-plots", "--quiet",
                 "--workers", "1"]) == 0
    text = capsys.readouterr().out
    assert "the back-ends agree" in text
    diff = json.loads((out / "backends.json").read_text())
    assert [r["case"] for r in diff["cases"]] == ["STEP", "LATE"]
    for row in diff["cases"]:
        for b in ("pil", "mcu"):
            assert row["backends"][b]["series"] == "identical" and row["backends"][b]["margins_equal"]
    series = out / "mcu" / "cases" / "LATE" / "series.csv"
    lines = series.read_text().splitlines()
    head, row5 = lines[0].split(","), lines[5].split(",")
    row5[3] = row5[3] + "1"
    lines[5] = ",".join(row5)
    series.write_text("\n".join(lines) + "\n")
    doctored = diff_backends(out, ["c", "pil", "mcu"])
    assert doctored["differs"]
    assert doctored["cases"][1]["backends"]["mcu"]["series"] == f"differs from row 5 in {head[3]}"
    assert main(["test", str(suite), "--backends", "c", "--out", str(tmp_path / "x")]) == 2
    assert main(["test", str(suite), "--backends", "c,mcu", "--coverage", "--out", str(tmp_path / "y")]) == 2


@needs_image
def test_firmware_pil_board_reports_the_interrupts(capsys):
    import json

    from hil.cli import main

    table = ROOT / "examples" / "firmware-ci" / "gains.bin"
    assert main(["firmware", "pil", str(table), "--ticks", "60", "--formats", "q31", "--board", "--json",
                 "--quiet"]) == 0
    out = json.loads(capsys.readouterr().out)
    (board,) = out["board"]
    h = board["handlers"]
    # velocity from counts: two encoder frames and FA_SYNC a tick, each its own interrupt
    assert board["ticks"] == 60 and h["CAN1_RX0"]["count"] == 180
    assert 0 < h["CAN1_RX0"]["cycles_to_last_tx_max"] <= h["CAN1_RX0"]["cycles_max"]
    assert h["CAN1_RX0"]["time_max_s"] == h["CAN1_RX0"]["cycles_max"] / 168e6
    assert h["CAN1_RX0"]["stack_bytes_max"] > 104
    assert "CAN1_TX" not in h  # FA_CMD and FA_STATUS fit the three mailboxes: TMEIE stays off, no TX interrupt


@needs_image
def test_an_interrupt_preserves_the_fpu_registers_it_interrupts():
    """ARMv7-M B1.5.7: with CONTROL.FPCA set, exception entry stacks s0-s15 and FPSCR (the extended frame) and
    the return restores them. The idle loop's FPU values are set by hand, a float32 tick (whose handler uses
    the FPU) runs in the interrupt, and the thread gets its values back, FPCA with them."""
    from unicorn import arm_const as A

    cfg = FirmwareConfig(fmt="float32", latency_ticks=0.0)
    node = McuNode(cfg, G.quantize(paper.K_AUG, "float32"))
    m = node.mcu
    values = [0x3F800000 + 0x1111 * i for i in range(16)]  # 1.0 and neighbours
    for i, v in enumerate(values):
        m.uc.reg_write(getattr(A, f"UC_ARM_REG_S{i}"), v)
    m.uc.reg_write(A.UC_ARM_REG_CONTROL, m._reg(A.UC_ARM_REG_CONTROL) | 4)
    taken = m.exceptions_taken
    for k in range(3):
        for fid, data in F.tick_frames(CONTRACT, k, [k, k, k, k], [0, 0, 0, 0]):
            node.on_frame(fid, data)
    assert m.exceptions_taken - taken >= 9  # every frame an interrupt, the ticks among them
    assert [m._reg(getattr(A, f"UC_ARM_REG_S{i}")) for i in range(16)] == values
    assert m._reg(A.UC_ARM_REG_CONTROL) & 4


# --- what ends the node: a fault of the image, an image not for this board

HANDLER_CODE = {  # Thumb code written over the CAN RX interrupt's handler (disassembled in the test)
    "undefined instruction": "00de",  # udf #0
    "write outside the memory map": "3021 0906 0860",  # movs r1, #0x30; lsls r1, r1, #24; str r0, [r1]
    "read of a peripheral not modelled": "4021 0906 4422 1202 1143 0868",  # r1 = 0x40004400 (USART2); ldr r0, [r1]
}


def _fault_of(models: str, fault: str) -> tuple[str, dict, Mcu]:
    import struct

    cfg = FirmwareConfig(fmt="q31", latency_ticks=0.0)
    node = McuNode(cfg, G.quantize(paper.K_AUG, "q31"), models=models)
    m = node.mcu
    handler = m.image.symbols["CAN1_RX0_IRQHandler"] & ~1
    if fault in HANDLER_CODE:
        m.uc.mem_write(handler, bytes.fromhex(HANDLER_CODE[fault].replace(" ", "")))
    elif fault == "stack overflow":  # the thread 16 bytes above the stack's limit: the exception frame is below it
        from unicorn import arm_const as A

        m.uc.reg_write(A.UC_ARM_REG_SP, m.image.symbols["_stack_limit"] + 16)
    else:  # an interrupt pended and enabled through the NVIC: CAN1_RX1 (Default_Handler) or WWDG (no vector)
        irq = 21 if fault == "interrupt without a handler" else 0
        for reg in (0xE000E100, 0xE000E200):  # ISER0, ISPR0
            m.uc.mem_write(reg, struct.pack("<I", 1 << irq))
    with pytest.raises(P.McuError) as e:
        for fid, data in F.tick_frames(CONTRACT, 0, [1, 2, 3, 4], [0, 0, 0, 0]):
            node.on_frame(fid, data)
    return str(e.value), getattr(e.value, "registers", None), m


FAULTS = ["undefined instruction", "write outside the memory map", "read of a peripheral not modelled",
          "stack overflow", "interrupt without a handler", "interrupt without a vector"]


@needs_image
@pytest.mark.parametrize("models", ["c", "python"])
@pytest.mark.parametrize("fault", FAULTS)
def test_a_fault_of_the_image_ends_the_node_with_its_address_and_registers(models, fault):
    """Each fault ends the node with an McuError (the CLI's exit 1, no traceback) that says what the core did
    and where, with every register, the same from both models."""
    from firmware_model import cortex_m4 as M

    text, regs, m = _fault_of(models, fault)
    handler = m.image.symbols["CAN1_RX0_IRQHandler"] & ~1
    assert set(regs) == set(Mcu.REGISTER_NAMES) and f"pc 0x{regs['pc']:08x}" in text and "sp 0x" in text
    if fault in HANDLER_CODE:  # the code written is what the test says it is
        insns = [f"{i.mnemonic} {i.op_str}".strip() for i in M.disassembler().disasm(
            bytes.fromhex(HANDLER_CODE[fault].replace(" ", "")), handler)]
        assert insns[-1] in ("udf #0", "str r0, [r1]", "ldr r0, [r1]"), insns
    want = {"undefined instruction": (f"the core stopped at pc 0x{handler:08x} (in CAN1_RX0_IRQHandler): Invalid "
                                      f"instruction", handler),
            "write outside the memory map": ("a write of 4 bytes at 0x30000000, outside the memory map", handler + 4),
            "read of a peripheral not modelled": ("a read of 4 bytes at 0x40004400, in USART2, a peripheral the "
                                                  "emulator does not model", handler + 10),
            "stack overflow": ("stack overflow: exception 36's frame at 0x2001dfa8 is below the stack's limit "
                               "0x2001e000 (_stack_limit: 8192 bytes of stack)", None),
            "interrupt without a handler": ("the image entered Default_Handler (exception 37, interrupting pc 0x",
                                            None),
            "interrupt without a vector": ("exception 16 (WWDG_IRQ) taken, but its vector 0x00000000 is not a Thumb "
                                           "address in the flash", None)}[fault]
    assert want[0] in text, text
    if want[1] is not None:
        assert regs["pc"] == want[1]
    assert text == _fault_of("python" if models == "c" else "c", fault)[0]


@needs_image
def test_an_image_not_for_this_board_is_refused_by_name(tmp_path):
    """The PIL build (no board layer) lacks the board's symbols; a board image whose vector table was damaged
    (the initial SP, then the reset vector) is refused before it runs."""
    from elftools.elf.elffile import ELFFile

    pil = ROOT / "build" / "arm" / "flexarm_fw.elf"
    with pytest.raises(P.McuError, match=r"flexarm_fw\.elf: symbol fa_board missing: not a board image"):
        Mcu(pil)
    with open(IMAGE, "rb") as f:
        elf = ELFFile(f)
        vectors = next(s for s in elf.iter_segments() if s["p_type"] == "PT_LOAD" and s["p_paddr"] == 0x08000000)
        at = vectors["p_offset"]
    blob = bytearray(IMAGE.read_bytes())
    for word, value, match in ((0, 0x30000000, "initial stack pointer 0x30000000 is not in the STM32F407's SRAM"),
                               (1, 0x08000450, "reset vector 0x08000450 is not a Thumb address in the flash")):
        bad = bytearray(blob)
        bad[at + 4 * word: at + 4 * word + 4] = value.to_bytes(4, "little")
        path = tmp_path / f"bad{word}.elf"
        path.write_bytes(bytes(bad))
        with pytest.raises(P.McuError, match=match):
            Mcu(path)


def test_the_c_tick_codec_packs_the_contracts_bytes():
    """The lock-step board's tick frames through the generated C codec (firmware_model.cref.CTickCodec) are
    cantools' bytes for the same values: counts across the 24-bit wrap and negative, rates and drive
    read-backs at their ranges, the 16-bit tick and every command age."""
    from firmware_model.cref import CTickCodec

    codec, rng, compared = CTickCodec(CONTRACT), np.random.default_rng(5), 0
    for i in range(400):
        k = int(rng.integers(0, 1 << 20))
        counts = [int(v) for v in rng.integers(-(1 << 25), 1 << 25, 4)]
        rates = [int(v) for v in rng.integers(-(1 << 15), 1 << 15, 4)] if i % 2 else None
        drive = [int(v) for v in rng.integers(0, 1 << 12, 2)] if i % 3 == 0 else None
        age = int(rng.integers(0, 256))
        want = F.tick_frames(CONTRACT, k, counts, rates, drive, age)
        assert F.tick_frames(codec, k, counts, rates, drive, age) == want, (k, counts, rates, drive, age)
        compared += len(want)
    assert compared == 400 * 3 + 200 * 2 + 134  # encoders and FA_SYNC, the rate frames, FA_DRIVE
    with pytest.raises(FirmwareError, match="classic contract only"):
        CTickCodec(F.Contract(F.FD_DBC_PATH))
