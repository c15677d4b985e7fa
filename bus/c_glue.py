"""Generate ``fa_frames.c``: every frame of the DBC packed from and unpacked
to an array of its signal values (in the DBC's order), through the C code
``cantools generate_c_source`` made from the same DBC. A board can use it to
log or forward frames generically; the tests use it to check the Python and
the generated C codecs against each other, bit for bit.

    python -m bus.c_glue bus/flexarm.dbc build/bus_c/fa_frames.c
"""

from __future__ import annotations

import pathlib
import re
import sys


def _c_name(name: str) -> str:
    # cantools' snake case of a message name (FA_ENC_LINK -> fa_enc_link)
    return re.sub(r"(?<=[a-z0-9])(?=[A-Z])", "_", name).lower()


def generate(dbc: pathlib.Path, database_name: str = "flexarm") -> str:
    import cantools

    db = cantools.database.load_file(str(dbc))
    out = [f"/* fa_frames.c: generated from {dbc.name} by bus/c_glue.py. Do not edit. */",
           "#include <stdint.h>", "", f'#include "{database_name}.h"', "",
           "/* the number of signals of frame id, or -1 for an unknown id */",
           "int fa_frame_signal_count(uint32_t id) {", "    switch (id) {"]
    for m in db.messages:
        out.append(f"    case {m.frame_id}u: return {len(m.signals)};")
    out += ["    default: return -1;", "    }", "}", "",
            "/* unpack frame id into values (DBC order); returns the signal count, or -1 */",
            "int fa_frame_unpack_values(uint32_t id, const uint8_t *data, uint8_t len, int64_t *values) {",
            "    switch (id) {"]
    for m in db.messages:
        c = f"{database_name}_{_c_name(m.name)}"
        out += [f"    case {m.frame_id}u: {{", f"        struct {c}_t msg;",
                f"        if ({c}_unpack(&msg, data, len) != 0) return -1;"]
        out += [f"        values[{i}] = (int64_t)msg.{s.name};" for i, s in enumerate(m.signals)]
        out += [f"        return {len(m.signals)};", "    }"]
    out += ["    default: return -1;", "    }", "}", "",
            "/* pack values (DBC order) into frame id; returns the frame's length, or -1 */",
            "int fa_frame_pack_values(uint32_t id, const int64_t *values, uint8_t *data) {", "    switch (id) {"]
    for m in db.messages:
        c = f"{database_name}_{_c_name(m.name)}"
        out += [f"    case {m.frame_id}u: {{", f"        struct {c}_t msg;", f"        {c}_init(&msg);"]
        for i, s in enumerate(m.signals):
            ctype = ("int" if s.is_signed else "uint") + str(8 if s.length <= 8 else 16 if s.length <= 16 else
                                                             32 if s.length <= 32 else 64) + "_t"
            out.append(f"        msg.{s.name} = ({ctype})values[{i}];")
        out += [f"        return {c}_pack(data, &msg, 8u);", "    }"]
    out += ["    default: return -1;", "    }", "}", ""]
    return "\n".join(out)


if __name__ == "__main__":
    dbc, target = pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2])
    target.write_text(generate(dbc))
