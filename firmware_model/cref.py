"""The C reference (``firmware_model/c/flexarm_fw.c``) through ctypes.

``CFirmware`` has the interface of :class:`firmware_model.firmware.Firmware`
(``set_reference``, ``reset``, ``tick``); its constants are computed by the
same Python code, so the two back-ends run the same numbers and must give the
same codes (``tests/test_firmware_c.py``). The shared library is
``build/libflexarm_fw.so`` (``make firmware``).
"""

from __future__ import annotations

import ctypes
import pathlib

from bus import formats as number_formats
from firmware_model.backends import Backend, EmulatorConstants, FaNodeCounters
from firmware_model.errors import FirmwareError
from firmware_model.firmware import Firmware, FirmwareConfig, TickStats

ROOT = pathlib.Path(__file__).resolve().parent.parent
LIBRARY = ROOT / "build" / "libflexarm_fw.so"
C_DIR = pathlib.Path(__file__).resolve().parent / "c"
# what the library is built from (the frame codecs are generated from the DBC)
SOURCES = [C_DIR / "flexarm_fw.c", C_DIR / "flexarm_fw.h", C_DIR / "fa_dsp.h", C_DIR / "fa_node.c", C_DIR / "fa_node.h",
           C_DIR / "fa_xcp.c", C_DIR / "fa_xcp.h", C_DIR / "fa_xcp_key.c", ROOT / "bus" / "flexarm.dbc",
           ROOT / "bus" / "flexarm_fd.dbc", ROOT / "bus" / "c_glue.py"]
FORMAT_CODE = {name: f.c_code for name, f in number_formats.REGISTRY.items()}  # fa_format_t

_I32_4 = ctypes.c_int32 * 4
_D4 = ctypes.c_double * 4


class CReferenceError(FirmwareError, RuntimeError):
    """The shared library is missing, stale or does not match this binding."""

    exit_code = 1
    label = "C reference"


class FwConfig(ctypes.Structure):
    _fields_ = [
        ("format", ctypes.c_int32),
        ("velocity_from_counts", ctypes.c_int32),
        ("dac_bits", ctypes.c_int32),
        ("hold_ticks", ctypes.c_int32), ("rearm_ticks", ctypes.c_int32), ("max_count_step", _I32_4),
        ("joint_limit", ctypes.c_int32 * 2), ("joint_decay_q24", ctypes.c_int32),
        ("joint_input_q24", ctypes.c_int32 * 2), ("joint_gain_q24", ctypes.c_int32),
        ("joint_delay_ticks", ctypes.c_int32), ("joint_delay_frac_q8", ctypes.c_int32),
        ("joint_divisor", _I32_4),
        ("drive_tolerance", ctypes.c_int32), ("drive_ticks", ctypes.c_int32),
        ("k_fixed", (ctypes.c_int32 * 10) * 2),
        ("angle_mul", _I32_4), ("angle_shift", _I32_4),
        ("diff_mul", _I32_4), ("diff_shift", _I32_4),
        ("rate_mul", ctypes.c_int32), ("rate_shift", ctypes.c_int32),
        ("ref_q31", _I32_4),
        ("alpha_q31", ctypes.c_int32), ("period_q31", ctypes.c_int32), ("z_limit_q31", ctypes.c_int32),
        ("out_scale", ctypes.c_int32), ("out_shift", ctypes.c_int32),
        ("k_float", (ctypes.c_double * 10) * 2),
        ("angle_lsb_rad", _D4), ("diff_lsb_rad_s", _D4), ("rate_lsb_rad_s", ctypes.c_double),
        ("ref_rad", _D4),
        ("alpha", ctypes.c_double), ("period_s", ctypes.c_double), ("z_limit_rad_s", ctypes.c_double),
        ("i_max_a", ctypes.c_double), ("dac_codes_per_a", ctypes.c_double),
    ]


class FwStats(ctypes.Structure):
    """fa_fw_stats_t: what the host build (FA_FW_STATS) counts as the emulator's TickStats do."""

    _fields_ = [("ticks", ctypes.c_uint32), ("state_saturations", ctypes.c_uint32),
                ("product_overflows", ctypes.c_uint32), ("peak_state", ctypes.c_uint32),
                ("peak_acc", ctypes.c_uint32 * 3)]


_lib = None


def open_built_library(path: pathlib.Path, sources, make: str, error=None) -> ctypes.CDLL:
    """A shared library the Makefile builds, refused (``error``, default
    CReferenceError) when it is missing or older than any of its sources."""
    error = error or CReferenceError
    if not path.exists():
        raise error(f"{path} does not exist: run `{make}` first")
    if path.stat().st_mtime < max(p.stat().st_mtime for p in sources):
        raise error(f"{path} is older than its sources: run `{make}`")
    return ctypes.CDLL(str(path))


def load_library(path: pathlib.Path | None = None):
    global _lib
    if _lib is not None:
        return _lib
    path = LIBRARY if path is None else path  # looked up at the call: the coverage build may stand in
    lib = open_built_library(path, SOURCES, "make firmware")
    lib.fa_fw_config_size.restype = ctypes.c_uint32
    lib.fa_fw_state_size.restype = ctypes.c_uint32
    if lib.fa_fw_config_size() != ctypes.sizeof(FwConfig):
        raise CReferenceError(f"{path}: fa_fw_config_t is {lib.fa_fw_config_size()} bytes, the binding "
                              f"{ctypes.sizeof(FwConfig)}: rebuild with `make firmware`")
    lib.fa_fw_init.argtypes = [ctypes.c_void_p, ctypes.POINTER(FwConfig)]
    lib.fa_fw_init.restype = ctypes.c_int
    lib.fa_fw_reset.argtypes = [ctypes.c_void_p]
    lib.fa_fw_reset.restype = None
    lib.fa_fw_rearm.argtypes = [ctypes.c_void_p]
    lib.fa_fw_rearm.restype = None
    lib.fa_fw_tick.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
    lib.fa_fw_tick.restype = None
    lib.fa_fw_events.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
    lib.fa_fw_events.restype = None
    lib.fa_fw_stats.argtypes = [ctypes.c_void_p, ctypes.POINTER(FwStats)]
    lib.fa_fw_stats.restype = ctypes.c_int
    lib.fa_node_size.restype = ctypes.c_uint32
    lib.fa_node_mode.argtypes = [ctypes.c_void_p]
    lib.fa_node_mode.restype = ctypes.c_uint8
    lib.fa_node_init.argtypes = [ctypes.c_void_p, ctypes.POINTER(FwConfig)]
    lib.fa_node_init.restype = ctypes.c_int
    lib.fa_node_rx.argtypes = [ctypes.c_void_p, ctypes.c_uint32, ctypes.c_char_p, ctypes.c_uint8, ctypes.c_void_p]
    lib.fa_node_rx.restype = ctypes.c_int
    lib.fa_node_counters.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
    lib.fa_node_counters.restype = None
    lib.fa_node_overrun.argtypes = [ctypes.c_void_p]
    lib.fa_node_overrun.restype = None
    lib.fa_node_reset.argtypes = [ctypes.c_void_p]
    lib.fa_node_reset.restype = None
    lib.fa_node_status.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
    lib.fa_node_heartbeat.argtypes = [ctypes.c_void_p, ctypes.c_uint8, ctypes.c_void_p]
    lib.fa_fw_set_gains.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int32, ctypes.c_int32]
    lib.fa_fw_set_gains.restype = None
    lib.fa_fw_state_words.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
    lib.fa_fw_state_words.restype = None
    lib.fa_node_xcp_setup.argtypes = [ctypes.c_void_p, ctypes.c_uint32, ctypes.c_uint32, ctypes.c_char_p,
                                      ctypes.c_uint32]
    lib.fa_node_xcp_setup.restype = ctypes.c_int
    lib.fa_node_xcp_state.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
    lib.fa_node_xcp_state.restype = None
    lib.fa_node_xcp_protect.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_char_p]
    lib.fa_node_xcp_protect.restype = None
    lib.fa_frame_crc.argtypes = [ctypes.c_uint32, ctypes.c_char_p, ctypes.c_uint8]
    lib.fa_frame_crc.restype = ctypes.c_uint8
    lib.fa_frame_unpack_values.argtypes = [ctypes.c_uint32, ctypes.c_char_p, ctypes.c_uint8, ctypes.c_void_p]
    lib.fa_frame_pack_values.argtypes = [ctypes.c_uint32, ctypes.c_void_p, ctypes.c_void_p]
    _lib = lib
    return lib


def config_struct(py: Firmware) -> FwConfig:
    """The C configuration (``fa_fw_config_t``) with the emulator's constants."""
    c, cfg = py.config, FwConfig()
    cfg.format = FORMAT_CODE[c.fmt]
    cfg.velocity_from_counts = 1 if c.velocity_source == "estimate" else 0
    cfg.dac_bits = c.io.dac_bits
    cfg.hold_ticks, cfg.rearm_ticks = c.hold_ticks, c.rearm_ticks
    for j, step in enumerate(c.max_count_steps):
        cfg.max_count_step[j] = step
    jc = c.joint_check
    for j in range(2):
        cfg.joint_limit[j], cfg.joint_input_q24[j] = jc.limit_counts[j], jc.input_q24[j]
    cfg.joint_decay_q24, cfg.joint_gain_q24 = jc.decay_q24, jc.gain_q24
    cfg.joint_delay_ticks, cfg.joint_delay_frac_q8 = jc.delay_ticks, jc.delay_frac_q8
    for j in range(4):
        cfg.joint_divisor[j] = jc.divisor[j]
    cfg.drive_tolerance, cfg.drive_ticks = c.drive_tolerance_codes, c.drive_check_ticks
    cfg.period_s = c.period_s  # every format: the XCP slave's clock (DTO timestamps) counts in it
    if c.fmt in ("q31", "q15"):
        for i in range(2):
            for j in range(10):
                cfg.k_fixed[i][j] = py._k_rows[i][j]
        for j in range(4):
            cfg.angle_mul[j], cfg.angle_shift[j] = py._angle_mul[j]
            cfg.diff_mul[j], cfg.diff_shift[j] = py._diff_mul[j]
            cfg.ref_q31[j] = py._ref[j]
        cfg.rate_mul, cfg.rate_shift = py._rate_mul
        cfg.alpha_q31, cfg.period_q31, cfg.z_limit_q31 = py._alpha, py._period, py._z_limit
        cfg.out_scale, cfg.out_shift = py._out_scale
    else:
        for i in range(2):
            for j in range(10):
                cfg.k_float[i][j] = float(py._k_rows[i][j])
        lsb = c.io.angle_lsb_rad
        for j in range(4):
            # the doubles the emulator rounded; the C side rounds them the same way
            cfg.angle_lsb_rad[j] = lsb[j]
            cfg.diff_lsb_rad_s[j] = lsb[j] / c.period_s
            cfg.ref_rad[j] = py._ref_rad[j]
        cfg.rate_lsb_rad_s = c.io.rate_lsb_rad_s
        cfg.alpha = c.filter_alpha
        cfg.z_limit_rad_s, cfg.i_max_a = c.integrator_limit_rad_s, c.io.i_max_a
        cfg.dac_codes_per_a = 2.0 ** (c.io.dac_bits - 1) / c.io.i_max_a
    return cfg


K_FIXED = (ctypes.c_int32 * 10) * 2
K_FLOAT = (ctypes.c_double * 10) * 2


def gain_switch(py: Firmware, table) -> tuple[bytes, bytes, int, int]:
    """``fa_fw_set_gains``'s arguments (the integers and the doubles of K, the
    output shift, the shift change) for a switch from the table ``py`` holds
    the constants of to ``table``; ``py`` holds the new table's from then on."""
    problem = py.check_gains(table)
    if problem is not None:
        raise CReferenceError(problem)
    rows, out_scale, shift = py._gain_constants(table)
    fixed = py.config.fmt in ("q31", "q15")
    kq, kf = K_FIXED(), K_FLOAT()
    for i in range(2):
        for j in range(10):
            if fixed:
                kq[i][j] = rows[i][j]
            else:
                kf[i][j] = float(rows[i][j])
    change = py._shift - shift
    py._k_rows, py._shift = rows, shift
    if fixed:
        py._out_scale = out_scale
    return bytes(kq), bytes(kf), out_scale[1] if fixed else 0, change


def _c_value(v) -> str:
    if isinstance(v, float):
        if v != v or abs(v) == float("inf"):
            raise ValueError(f"a firmware constant is not finite ({v}): nothing to write in C")
        return repr(v)
    if isinstance(v, int):
        return str(v) if v != -(1 << 31) else "(-2147483647 - 1)"
    return "{" + ", ".join(_c_value(x) for x in v) + "}"


def config_header(py: Firmware, name: str = "FA_FW_CONFIG", note: str = "") -> str:
    """A C header with ``static const fa_fw_config_t NAME``: the constants the MCU
    build needs, exactly the emulator's (designated initialisers, C99)."""
    cfg = config_struct(py)
    lines = []
    for field, ctype in FwConfig._fields_:
        v = getattr(cfg, field)
        if hasattr(v, "__len__"):
            v = [list(row) if hasattr(row, "__len__") else row for row in v]
        lines.append(f"    .{field} = {_c_value(v)},")
    c = py.config
    guard = f"{name}_H"
    return "\n".join([
        f"/* {name}: flexarm firmware configuration, generated by `hil firmware config`. Do not edit. */",
        f"/* format {c.fmt}, period {c.period_s * 1e6:g} us, velocity {c.velocity_source}"
        f" ({c.velocity_cutoff_hz:g} Hz), encoders {list(c.io.counts_per_rev)} counts/rev, DAC {c.io.dac_bits} bit"
        f" over +/-{c.io.i_max_a:g} A, set points {py.theta_d_rad[0]!r}, {py.theta_d_rad[1]!r} rad */",
        *([f"/* {note} */"] if note else []),
        f"#ifndef {guard}", f"#define {guard}", "", '#include "flexarm_fw.h"', "",
        f"static const fa_fw_config_t {name} = {{", *lines, "};", "", f"#endif /* {guard} */", ""])


def tick_stats(lib, state, fmt: str, events) -> TickStats:
    """The emulator's TickStats of an fa_fw_t (``state``, or a node whose first
    member it is) in the host library: the same numbers as the emulator's
    (tests/test_firmware.py). ``events``: its (clips, clamps, ...)."""
    raw = FwStats()
    if not lib.fa_fw_stats(state, ctypes.byref(raw)):
        raise CReferenceError(f"{LIBRARY} was built without FA_FW_STATS: rebuild with `make firmware`")
    peak_acc = raw.peak_acc[0] | raw.peak_acc[1] << 32 | raw.peak_acc[2] << 64
    fixed = fmt in ("q31", "q15")
    return TickStats(ticks=raw.ticks,
                     peak_acc_frac=peak_acc / 2.0 ** (62 if fmt == "q31" else 30) if fixed else 0.0,
                     peak_state_frac=raw.peak_state / 2.0 ** 31 if fixed else 0.0,
                     product_overflows=raw.product_overflows, state_saturations=raw.state_saturations,
                     integrator_clamps=events[1], output_saturations=events[0])


class CFirmware(EmulatorConstants, Backend):
    """The C reference tick, same interface as the emulator, with its
    statistics (``stats``, from the host build's FA_FW_STATS counters)."""

    name = "c"
    has_stats = True

    def __init__(self, config: FirmwareConfig, gains, theta1_rad: float = 0.0, theta2_rad: float = 0.0):
        self._lib = load_library()
        self._py = Firmware(config, gains, theta1_rad, theta2_rad)  # the constants, computed once, shared
        self.config = config
        self._state = ctypes.create_string_buffer(self._lib.fa_fw_state_size())
        self._counts, self._rates, self._codes = _I32_4(), _I32_4(), (ctypes.c_int32 * 2)()
        self._tick_c = self._lib.fa_fw_tick
        self._args = (self._state, self._counts, self._rates, self._codes)
        self.set_reference(theta1_rad, theta2_rad)

    def _fill(self) -> None:
        self._cfg = config_struct(self._py)
        if self._lib.fa_fw_init(self._state, ctypes.byref(self._cfg)) != 0:
            raise CReferenceError(f"fa_fw_init rejected format {self.config.fmt}")

    def set_reference(self, theta1_rad: float, theta2_rad: float) -> None:
        """New set points (also resets the tick's state, as fa_fw_init does)."""
        self._py.set_reference(theta1_rad, theta2_rad)
        self.theta_d_rad = self._py.theta_d_rad
        self._fill()

    def reset(self) -> None:
        self._lib.fa_fw_reset(self._state)

    def rearm(self) -> None:
        self._lib.fa_fw_rearm(self._state)

    def tick(self, counts, rates=None) -> tuple[int, int]:
        c = self._counts
        c[0], c[1], c[2], c[3] = counts
        if rates is not None:
            r = self._rates
            r[0], r[1], r[2], r[3] = rates
        self._tick_c(*self._args)
        return self._codes[0], self._codes[1]

    def set_gains(self, table) -> None:
        kq, kf, out_shift, change = gain_switch(self._py, table)
        self._lib.fa_fw_set_gains(self._state, kq, kf, out_shift, change)

    def state_words(self) -> list[int]:
        w = (ctypes.c_uint32 * 10)()
        self._lib.fa_fw_state_words(self._state, w)
        return list(w)

    def events(self) -> tuple[int, int, int, int]:
        """What the status frame's flags report on the MCU: clipped commands and
        integrator clamps; the state saturations and overflows it does not count
        (0 here, as in fa_node.c). The host build counts them too: ``stats``."""
        return _events(self._lib, self._state)

    @property
    def stats(self) -> TickStats:
        return tick_stats(self._lib, self._state, self.config.fmt, self.events())


def _events(lib, state) -> tuple[int, int, int, int]:
    ev = (ctypes.c_uint32 * 2)()
    lib.fa_fw_events(state, ev)
    return ev[0], ev[1], 0, 0


class Frame(ctypes.Structure):
    _fields_ = [("id", ctypes.c_uint32), ("len", ctypes.c_uint8), ("data", ctypes.c_uint8 * 8)]


MAX_OUT = 10  # fa_node.h FA_NODE_MAX_OUT: FA_CMD, FA_STATUS and up to FA_XCP_MAX_ODT DTOs


def table_bytes(table) -> bytes:
    """The .bin of the table a node starts with: its XCP calibration segment (b"": none)."""
    from firmware_model.gains import to_binary

    return to_binary(table) if table is not None else b""


class CNode(FaNodeCounters):
    """The C controller node (``fa_node.c``): ``on_frame(id, data)`` returns the
    frames to send, as :class:`firmware_model.node.ControllerNode` does, with
    the same counters (``fw_tick``, ``rx_errors``, ...) and ``to_json``."""

    node_kind = "c"

    name = "c"
    has_stats = True

    def __init__(self, config: FirmwareConfig, gains, theta1_rad: float = 0.0, theta2_rad: float = 0.0,
                 xcp_ids: tuple[int, int] = (0x7F0, 0x7F1)):
        self._lib = load_library()
        self._py = Firmware(config, gains, theta1_rad, theta2_rad)
        self.config = config
        self._node = ctypes.create_string_buffer(self._lib.fa_node_size())
        self._out = (Frame * MAX_OUT)()
        self._rx = self._lib.fa_node_rx
        self._xcp_ids = xcp_ids
        self._xcp_key: tuple[bytes, bytes] | None = None
        self.set_reference(theta1_rad, theta2_rad)

    def xcp_protect(self, secret: bytes | None, nonce: bytes | None = None) -> None:
        """Lock CAL/PAG and DAQ at every CONNECT behind seed and key (fa_node_xcp_protect); None: open."""
        import os

        self._xcp_key = None if secret is None else (bytes(secret), os.urandom(8) if nonce is None else bytes(nonce))
        self._lib.fa_node_xcp_protect(self._node, *(self._xcp_key or (None, None)))

    def set_reference(self, theta1_rad: float, theta2_rad: float) -> None:
        """New set points (also resets the node, as fa_node_init does, and its XCP slave)."""
        self._py.set_reference(theta1_rad, theta2_rad)
        self._cfg = config_struct(self._py)
        if self._lib.fa_node_init(self._node, ctypes.byref(self._cfg)) != 0:
            raise CReferenceError(f"fa_node_init rejected format {self.config.fmt}")
        table = table_bytes(self._py.table)
        if self._lib.fa_node_xcp_setup(self._node, *self._xcp_ids, table, len(table)) != 0:
            raise CReferenceError("fa_node_xcp_setup rejected the gain table")
        if getattr(self, "_xcp_key", None):
            self._lib.fa_node_xcp_protect(self._node, *self._xcp_key)

    def reset(self) -> None:
        self._lib.fa_node_reset(self._node)

    def on_frame(self, frame_id: int, data: bytes) -> list[tuple[int, bytes]]:
        n = self._rx(self._node, frame_id, bytes(data), len(data), self._out)
        return [(f.id, bytes(f.data[:f.len])) for f in self._out[:n]]

    def events(self) -> tuple[int, int, int, int]:
        """As CFirmware.events (the node's fa_fw_t is its first member)."""
        return _events(self._lib, self._node)

    @property
    def stats(self) -> TickStats:
        return tick_stats(self._lib, self._node, self.config.fmt, self.events())

    def _counters(self) -> list[int]:
        c = (ctypes.c_uint32 * 11)()
        self._lib.fa_node_counters(self._node, c)
        return list(c)

    @property
    def fw_tick(self) -> int:
        return self._counters()[0]

    def note_overrun(self) -> None:
        self._lib.fa_node_overrun(self._node)

    @property
    def mode(self) -> int:
        """The node's mode (bus.frames.MODES), as FA_STATUS says it."""
        return int(self._lib.fa_node_mode(self._node))

    def xcp_state(self) -> dict:
        s = (ctypes.c_uint32 * 2)()
        self._lib.fa_node_xcp_state(self._node, s)
        return {"ecu_page": s[0], "switch_tick": s[1]}

    def status_frame(self) -> tuple[int, bytes]:
        f = Frame()
        self._lib.fa_node_status(self._node, ctypes.byref(f))
        return f.id, bytes(f.data[:f.len])

    def heartbeat_frame(self, state: int) -> tuple[int, bytes]:
        f = Frame()
        self._lib.fa_node_heartbeat(self._node, state, ctypes.byref(f))
        return f.id, bytes(f.data[:f.len])


def c_unpack(frame_id: int, data: bytes) -> list[int] | None:
    """The generated C codec's signal values of a frame (DBC order), or None."""
    lib = load_library()
    values = (ctypes.c_int64 * 16)()
    n = lib.fa_frame_unpack_values(frame_id, bytes(data), len(data), values)
    return None if n < 0 else list(values[:n])


def c_pack(frame_id: int, values) -> bytes | None:
    """The generated C codec's bytes for signal values (DBC order), or None."""
    lib = load_library()
    v = (ctypes.c_int64 * 16)(*values)
    out = (ctypes.c_uint8 * 8)()
    n = lib.fa_frame_pack_values(frame_id, v, out)
    return None if n < 0 else bytes(out[:n])


class CTickCodec:
    """The encoder :func:`bus.frames.tick_frames` calls (``contract.encode``), through the generated C codec
    of the same DBC (``fa_frame_pack_values`` and ``fa_frame_crc``) rather than cantools': the same bytes
    (tests/test_board.py holds them to the contract's), for the lock-step loop that feeds the board image its
    tick frames, where cantools' Python codec cost more than the emulated core. Classic contracts only."""

    fd = False

    def __init__(self, contract):
        if contract.fd:
            raise FirmwareError(f"{contract.path.name}: the C tick codec packs the classic contract only")
        lib = load_library()
        self._pack, self._crc = lib.fa_frame_pack_values, lib.fa_frame_crc
        self._out = (ctypes.c_uint8 * 8)()
        self._specs = {}
        for m in contract.db.messages:
            names = [s.name for s in m.signals]
            self._specs[m.name] = (m.frame_id, names, (ctypes.c_int64 * len(names))())

    def encode(self, name: str, values: dict, alive: int) -> tuple[int, bytes]:
        frame_id, names, arr = self._specs[name]
        values = dict(values, crc=0, alive=alive & 0xF)
        for i, signal in enumerate(names):
            arr[i] = values[signal]
        n = self._pack(frame_id, arr, self._out)
        data = bytearray(self._out[:n])
        data[0] = self._crc(frame_id, bytes(data), n)
        return frame_id, bytes(data)
