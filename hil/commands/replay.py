"""Decode a capture and plot its signals against time: the link and motor
angles (from the encoder counts, extended to 32 bits as the controller does),
the DAC codes, the alive counters and the sensor-to-command latency; and
print what the bus carried (frames per ID, lost, bad CRC, load).

FILE is any capture python-can reads (.log, .asc, .blf, ...), for example
the capture.log of a `hil run` folder.

  hil replay runs/rig/capture.log                      # writes runs/rig/capture.png
  hil replay capture.blf --plot replay.png --encoder-bits 17
  hil replay capture.log --json | jq .latency_us
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib

from hil.commands import _values

HELP = "decode a capture (.log/.asc/.blf) and plot angles, codes and counters against time"
#: the libraries it loads, imported by hil.cli with the signals held
IMPORTS = ("numpy", "can", "cantools")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="capture file: .log, .asc, .blf")
    p.add_argument("--plot", metavar="PNG", help="where the plot goes (default: FILE with .png)")
    p.add_argument("--no-plot", action="store_true", help="only print the figures")
    p.add_argument("--encoder-bits", type=int, default=14, metavar="N",
                   help="encoder resolution for the angles (default 14)")
    p.add_argument("--bitrate", type=_values.number(10_000, 1_000_000, "bit/s", whole=True), default=1_000_000,
                   help="bitrate for the load figure (default 1000000)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")


def decode(messages, contract) -> dict:
    """Time series of the signals: t, angles (rad), codes, alive counters, latency."""
    from bus import frames as F

    out = {"enc_t": [], "counts": [], "cmd_t": [], "codes": [], "alive_t": {}, "alive": {}, "lat_t": [],
           "lat_us": []}
    prev = [None] * 4
    sync_s = {}
    pending = {}
    t0 = messages[0].timestamp if messages else 0.0
    for m in messages:
        try:
            name, v = contract.decode(m.arbitration_id, bytes(m.data))
        except F.FrameError:
            continue
        t = m.timestamp - t0
        out["alive_t"].setdefault(name, []).append(t)
        out["alive"].setdefault(name, []).append(v["alive"])
        if name == F.ENC_LINK:
            pending["link"] = (v["alive"], v["count1"], v["count2"])
        elif name == F.ENC_MOTOR:
            pending["motor"] = (v["alive"], v["count3"], v["count4"])
        elif name == F.SYNC:
            sync_s[v["tick"]] = m.timestamp
            link, motor = pending.get("link"), pending.get("motor")
            if link and motor and link[0] == motor[0] == v["alive"]:
                counts = [F.extend_count(w, p) for w, p in zip((*link[1:], *motor[1:]), prev)]
                prev = counts
                out["enc_t"].append(t)
                out["counts"].append(counts)
        elif name == F.CMD:
            out["cmd_t"].append(t)
            out["codes"].append((v["code1"], v["code2"]))
            if v["tick"] in sync_s:
                out["lat_t"].append(t)
                out["lat_us"].append((m.timestamp - sync_s.pop(v["tick"])) * 1e6)
    return out


def run(args) -> int:
    from bus import capture as C
    from bus import frames as F
    from hil.errors import InputError

    path = pathlib.Path(args.file)
    if not path.is_file():
        raise InputError(f"{path}: no such capture file")
    try:
        messages = C.read(path)
    except (ValueError, OSError, KeyError) as e:
        raise InputError(f"{path}: not a capture python-can reads ({e})") from None
    if not 2 <= args.encoder_bits <= 24:
        raise InputError(f"--encoder-bits must be in [2, 24], got {args.encoder_bits}")
    contract = F.Contract()
    figures = C.analyse(messages, contract, args.bitrate)
    if args.json:
        print(json.dumps(figures, indent=2))
    else:
        span = figures["span_s"] or 0.0
        lat = figures["latency_us"]
        print(f"{path}: {figures['frames_total']} frames over {span:.3f} s, bus load "
              f"{figures['bus_load_percent'] or 0:.1f} % at {args.bitrate / 1e6:g} Mbit/s")
        if lat["p50"] is not None:
            print(f"sensor-to-command: p50 {lat['p50']:.0f} us, p99 {lat['p99']:.0f} us, max {lat['max']:.0f} us "
                  f"({lat['n']} commands)")
        print(f"{'frame':<14} {'frames':>8} {'lost':>6} {'bad CRC':>8}")
        for name, e in sorted(figures["frames"].items()):
            print(f"{name:<14} {e['frames']:>8} {e['lost']:>6} {e['bad_crc']:>8}")
    if not args.no_plot and messages:
        png = pathlib.Path(args.plot) if args.plot else path.with_suffix(".png")
        plot(decode(messages, contract), args.encoder_bits, png, path.name)
        if not args.json:
            print(f"wrote {png}")
    return 0


def plot(series: dict, encoder_bits: int, png: pathlib.Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from hil.report import _save

    fig, axes = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    per_rad = (1 << encoder_bits) / (2 * math.pi)
    if series["counts"]:
        c = np.array(series["counts"], dtype=float) / per_rad
        for i, label in enumerate(("link 1", "link 2", "motor 1", "motor 2")):
            axes[0].plot(series["enc_t"], c[:, i], lw=0.8, label=label)
    axes[0].set_ylabel(f"angle [rad] ({encoder_bits}-bit)")
    axes[0].legend(fontsize=7, ncol=4)
    if series["codes"]:
        codes = np.array(series["codes"])
        axes[1].plot(series["cmd_t"], codes[:, 0], lw=0.6, label="code1")
        axes[1].plot(series["cmd_t"], codes[:, 1], lw=0.6, label="code2")
        axes[1].legend(fontsize=7)
    axes[1].set_ylabel("DAC code")
    for name in sorted(series["alive"]):
        axes[2].plot(series["alive_t"][name], series["alive"][name], ".", ms=1, label=name)
    axes[2].set_ylabel("alive counter")
    axes[2].legend(fontsize=6, ncol=3, markerscale=6)
    axes[3].plot(series["lat_t"], series["lat_us"], ".", ms=1)
    axes[3].set_ylabel("SYNC to CMD [us]")
    axes[3].set_xlabel("t [s] from the first frame")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(f"replay of {title}")
    _save(fig, png)
