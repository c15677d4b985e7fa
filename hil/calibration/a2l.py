"""The A2L (ASAM MCD-2 MC 1.7) of the controller's XCP slave, for a gain
table: the calibration segment with its pages and checksum, the gains as
CHARACTERISTICs in the table's own layout (Q31, Q15 or float32) with the
COMPU_METHOD that gives their applied value, the measurement block as
MEASUREMENTs, the tick as the one DAQ event, and XCP on CAN with the IDs
(``docs/reference/xcp.md``). The addresses are the slave's logical map
(:mod:`firmware_model.xcp`), the same on every node, so one file serves the
emulator, the C node, the Cortex-M4 image and a board."""

from __future__ import annotations

from firmware_model import gains as G
from firmware_model import xcp as X

STATE_NAMES = ("theta1_err", "omega1", "theta2_err", "omega2", "theta3_err", "omega3", "theta4_err", "omega4",
               "z1", "z2")
STATE_UNITS = ("rad", "rad/s", "rad", "rad/s", "rad", "rad/s", "rad", "rad/s", "rad*s", "rad*s")
_TYPES = {"I": ("ULONG", 0, 4294967295), "i": ("SLONG", -2147483648, 2147483647), "B": ("UBYTE", 0, 255)}


def _ident(text: str) -> str:
    return "".join(c if c.isalnum() or c == "_" else "_" for c in text)


def elf_addresses(path) -> tuple[dict[str, int], str]:
    """The measurement addresses a Cortex-M4 image serves: its fa_xcp_layout
    table, found through the ELF's symbol table and read from its flash
    (``fa_xcp.c``); and where it was. ValueError names what is wrong."""
    import struct

    from firmware_model.pil import ArmImage, PilError

    try:
        image = ArmImage.load(path, check_fresh=False)
        at = image.symbols["fa_xcp_layout"]
        words = list(struct.unpack(f"<{4 + len(X.MEAS_FIELDS)}I", image.code_at(at, 4 * (4 + len(X.MEAS_FIELDS)))))
    except PilError as e:
        raise ValueError(str(e)) from None
    except KeyError:
        raise ValueError(f"{path}: no symbol fa_xcp_layout (an image without fa_xcp.c?)") from None
    try:
        return X.read_layout(words), f"{path}: fa_xcp_layout at 0x{at:08X}"
    except ValueError as e:
        raise ValueError(f"{path}: fa_xcp_layout at 0x{at:08X}: {e}") from None


def a2l_text(table: G.GainTable, xcp_ids: tuple[int, int] = (X.RX_ID, X.TX_ID), bitrate: int = 1_000_000,
             state_full_scale_log2: int | None = None, addresses: dict[str, int] | None = None,
             source: str = "") -> str:
    """``addresses``: the measurements' (from :func:`elf_addresses`), else
    firmware_model/xcp.py's map; ``state_full_scale_log2``: the firmware's
    state full scale (2^N rad, rad/s, rad s of a q31 state word), default the
    firmware's own default."""
    from firmware_model.firmware import FirmwareConfig

    if state_full_scale_log2 is None:
        state_full_scale_log2 = FirmwareConfig.state_full_scale_log2
    addresses = addresses or {f[0]: X.MEAS_ADDR + f[2] for f in X.MEAS_FIELDS}
    size = len(G.to_binary(table))
    value = {"q31": ("SLONG", 4), "q15": ("SWORD", 2), "float32": ("FLOAT32_IEEE", 4)}[table.fmt]
    lines = [
        "ASAP2_VERSION 1 71",
        '/begin PROJECT flexarm "flexarm-hil: the LQR-KI controller of the 2-DOF flexible-joint arm"',
        '  /begin HEADER "written by hil xcp a2l"',
        f'    VERSION "{table.fmt} table, CRC-32 0x{table.crc32:08X}"',
        *([f"    /* measurement addresses from {source} */"] if source else []),
        "  /end HEADER",
        '  /begin MODULE controller "the controller node: fa_node.c with fa_xcp.c"',
        '    /begin MOD_COMMON ""',
        "      BYTE_ORDER MSB_LAST",
        "      ALIGNMENT_BYTE 1",
        "      ALIGNMENT_WORD 1",
        "      ALIGNMENT_LONG 1",
        "      ALIGNMENT_FLOAT32_IEEE 1",
        "      ALIGNMENT_FLOAT64_IEEE 1",
        "      ALIGNMENT_INT64 1",
        "    /end MOD_COMMON",
        '    /begin MOD_PAR "flexarm controller"',
        # the identifier an MC tool checks in the ECU's memory: the gain table's magic, at its start
        f'      ADDR_EPK 0x{X.CAL_ADDR:08X}',
        f'      EPK "{G.MAGIC.decode()}"',
        f'      /begin MEMORY_SEGMENT gain_table "segment 0: the gain table as flashed (.bin layout); pages 0 '
        f'(reference, read-only), 1, 2" DATA FLASH INTERN 0x{X.CAL_ADDR:08X} {size} -1 -1 -1 -1 -1',
        "      /end MEMORY_SEGMENT",
        f'      /begin MEMORY_SEGMENT measurement "what the last tick computed, read-only" VARIABLES RAM INTERN '
        f"0x{X.MEAS_ADDR:08X} {X.MEAS.size} -1 -1 -1 -1 -1",
        "      /end MEMORY_SEGMENT",
        "    /end MOD_PAR",
        '    /begin COMPU_METHOD CM_gain "applied gain: raw * 2^(shift - F)" LINEAR "%.9g" ""',
        f"      COEFFS_LINEAR {_gain_lsb(table)!r} 0",
        "    /end COMPU_METHOD",
        f'    /begin COMPU_METHOD CM_state_q31 "a q31 fraction of the state full scale 2^{state_full_scale_log2}" '
        f'LINEAR "%.9g" ""',
        f"      COEFFS_LINEAR {2.0 ** (state_full_scale_log2 - 31)!r} 0",
        "    /end COMPU_METHOD",
        '    /begin COMPU_METHOD CM_mode "FA_STATUS mode" TAB_VERB "%d" ""',
        "      COMPU_TAB_REF VT_mode",
        "    /end COMPU_METHOD",
        '    /begin COMPU_VTAB VT_mode "" TAB_VERB 4',
        '      0 "init" 1 "run" 2 "safe" 3 "fault"',
        "    /end COMPU_VTAB",
        "    /begin RECORD_LAYOUT RL_value",
        f"      FNC_VALUES 1 {value[0]} ROW_DIR DIRECT",
        "    /end RECORD_LAYOUT",
    ]
    lo, hi = _range(table)
    for i in range(2):
        for j in range(10):
            address = X.CAL_ADDR + G.HEADER.size + (10 * i + j) * value[1]
            lines += [f'    /begin CHARACTERISTIC K_u{i + 1}_{STATE_NAMES[j]} "gain of {STATE_NAMES[j]} in the '
                      f'command of motor {i + 1} ([K_LQR | K_I] row {i + 1}, column {j + 1})"',
                      f"      VALUE 0x{address:08X} RL_value 0 {'NO_COMPU_METHOD' if table.fmt == 'float32' else 'CM_gain'} "
                      f"{lo!r} {hi!r}",
                      "    /end CHARACTERISTIC"]
    fixed = table.fmt != "float32"
    for name, code, offset, what in X.MEAS_FIELDS:
        dtype, lo_m, hi_m = _TYPES[code]
        compu = "NO_COMPU_METHOD"
        if name.startswith("state"):
            k = int(name[5:])
            what = f"{STATE_NAMES[k]} ({STATE_UNITS[k]}) of the last tick"
            if fixed:
                # the limits are physical values (ASAM MCD-2 MC): the raw word's range after CM_state_q31
                scale = 2.0 ** (state_full_scale_log2 - 31)
                dtype, lo_m, hi_m, compu = "SLONG", -2147483648 * scale, 2147483647 * scale, "CM_state_q31"
            else:
                dtype, lo_m, hi_m = "FLOAT32_IEEE", -3.4e38, 3.4e38
        elif name == "mode":
            compu = "CM_mode"
        lines += [f'    /begin MEASUREMENT {_ident(name)} "{what}"',
                  f"      {dtype} {compu} 0 0 {lo_m!r} {hi_m!r}",
                  f"      ECU_ADDRESS 0x{addresses[name]:08X}",
                  "    /end MEASUREMENT"]
    lines += [
        '    /begin IF_DATA XCP',
        "      /begin PROTOCOL_LAYER 0x0100 500 500 0 0 0 0 0 8 8 BYTE_ORDER_MSB_LAST ADDRESS_GRANULARITY_BYTE",
        *[f"        OPTIONAL_CMD {c}" for c in ("GET_COMM_MODE_INFO", "SET_MTA", "UPLOAD", "SHORT_UPLOAD",
                                                   "BUILD_CHECKSUM", "DOWNLOAD", "SET_CAL_PAGE", "GET_CAL_PAGE",
                                                   "COPY_CAL_PAGE", "GET_DAQ_PROCESSOR_INFO",
                                                   "GET_DAQ_RESOLUTION_INFO", "FREE_DAQ", "ALLOC_DAQ", "ALLOC_ODT",
                                                   "ALLOC_ODT_ENTRY")],
        "      /end PROTOCOL_LAYER",
        f"      /begin DAQ DYNAMIC {X.MAX_DAQ} 1 0 OPTIMISATION_TYPE_DEFAULT ADDRESS_EXTENSION_FREE "
        f"IDENTIFICATION_FIELD_TYPE_ABSOLUTE GRANULARITY_ODT_ENTRY_SIZE_DAQ_BYTE {X.ODT_BYTES} NO_OVERLOAD_INDICATION",
        "        /begin TIMESTAMP_SUPPORTED 0x1 SIZE_DWORD UNIT_1US",  # the slave's clock in us (fa_xcp.h)
        "        /end TIMESTAMP_SUPPORTED",
        '        /begin EVENT "tick" "tick" 0 DAQ 255 1 6 0',
        "        /end EVENT",
        "      /end DAQ",
        f"      /begin XCP_ON_CAN 0x0100 CAN_ID_MASTER 0x{xcp_ids[0]:X} CAN_ID_SLAVE 0x{xcp_ids[1]:X} "
        f"BAUDRATE {bitrate}",
        "      /end XCP_ON_CAN",
        "    /end IF_DATA",
        "  /end MODULE",
        "/end PROJECT",
        "",
    ]
    return "\n".join(lines)


def _gain_lsb(table: G.GainTable) -> float:
    if table.fmt == "float32":
        return 1.0
    return 2.0 ** (table.shift - G.FRACTION_BITS[table.fmt])


def _range(table: G.GainTable) -> tuple[float, float]:
    if table.fmt == "float32":
        return -3.4e38, 3.4e38
    f = G.FRACTION_BITS[table.fmt]
    lsb = _gain_lsb(table)
    return -(2 ** f) * lsb, (2 ** f - 1) * lsb
