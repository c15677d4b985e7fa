"""A live view of the rig in the browser, or of a recording (docs/how-to/watch-a-run.md):

  hil view                                  # join the bus (the rig's default) and serve the view
  hil view runs/rig/capture.log             # a recording (.log, .asc, .blf, .csv, .mf4) with a time slider
  hil run --view                            # the rig with its view, started beside it
  hil view --interface socketcan --channel can0 --http-port 8050

It prints the address to open. The server binds 127.0.0.1 (another address
only with --public) and fetches nothing from anywhere: the plotting library
(uPlot) is part of the package. The view is one more listener on the bus, a
process of its own: it never sits in a node's tick, and closing the page or
the server never disturbs the run. The frames are decoded through the DBC,
the same way for a live bus and a recording; the page gets, per signal, the
min and max of each pixel's worth of samples (a one-tick spike survives), at
most --rate updates a second. Memory is bounded: --window seconds per
signal. A recording's first view reads it once into an index beside it
(CAPTURE.index/) and serves the page meanwhile; later views open at once,
and the figures at the slider's time are those of the frames up to it
(docs/reference/view.md). The plots and their signals come from a layout file
(bus/flexarm.view.toml by default; --layout FILE, --signals lists them).
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

HELP = "a live view of the rig (or a recording) in the browser, served on 127.0.0.1"
#: the libraries it loads, imported by hil.cli with the signals held
IMPORTS = ("numpy",)


def MDF(args) -> bool:  # noqa: N802 - hil.cli's name: asammdf only to read an .mf4 recording (bus.transports.without_mdf)
    return args.capture is not None and pathlib.Path(args.capture).suffix.lower() == ".mf4"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from hil.commands import _bus_options, _values

    p.add_argument("capture", nargs="?", help="a recording to show (default: join the bus, live)")
    _bus_options.add(p)
    w = p.add_argument_group("view")
    w.add_argument("--host", default="127.0.0.1", help="address to serve on")
    w.add_argument("--public", action="store_true", help="allow a --host that is not a loopback address")
    w.add_argument("--http-port", dest="http_port", type=_values.number(0, 65535, whole=True), default=0, metavar="N",
                   help="TCP port (0: a free one, printed)")
    w.add_argument("--layout", metavar="FILE", help="plots and their signals (default bus/flexarm.view.toml)")
    w.add_argument("--signals", action="store_true", help="list the signals and exit")
    w.add_argument("--window", type=_values.number(0.1, 600.0, "s"), default=10.0, metavar="S",
                   help="seconds shown and kept per signal")
    w.add_argument("--rate", type=_values.number(1.0, 60.0, "Hz"), default=30.0, metavar="HZ",
                   help="page updates a second, at most (60 at the most)")
    w.add_argument("--buckets", type=_values.number(10, 4000, whole=True), default=300, metavar="N",
                   help="min/max buckets across the window")
    w.add_argument("--scenario", default="vibration", help="the set points shown")
    w.add_argument("--period", type=_values.number(1e-5, 1.0, "s"), default=0.001, metavar="S",
                   help="the tick period in s, for the lateness")
    w.add_argument("--duration", type=_values.number(0.0, 1e6, "s"), default=0.0, metavar="S",
                   help="serve this long in s, then stop (0: until Ctrl-C)")
    w.add_argument("--ready", action="store_true", help=argparse.SUPPRESS)


def run(args) -> int:
    from hil.commands import _bus_options
    from hil.errors import InputError
    from hil.view.model import SIGNALS, Model
    from hil.view.server import View, ViewError, check_host, load_layout

    if args.signals:
        for name, (unit, what) in SIGNALS.items():
            print(f"{name:<14} {unit:<6} {what}")
        return 0
    # CAN FD (hil run --fd): the frames of bus/flexarm_fd.dbc, their data phase at this rate
    data_bitrate = _bus_options.data_bitrate(args)
    try:
        check_host(args.host, args.public)
        layout = load_layout(args.layout)
    except ViewError as e:
        raise InputError(str(e)) from None
    set_points = _set_points(args.scenario)
    reader = recording = view = None
    try:  # a signal at any point stops the reader or the index's build, and the server
        if args.capture is not None:
            recording = _open_recording(pathlib.Path(args.capture), args, set_points, data_bitrate)
            model = recording
            title = f"flexarm-hil: {args.capture}"
        else:
            model = Model(period_s=args.period, set_points_rad=set_points, window_s=args.window, bitrate=args.bitrate,
                          data_bitrate=data_bitrate)
            reader = _Reader(model, args)
            title = "flexarm-hil: live"
        try:
            view = View(model, layout, args.host, args.http_port, args.rate, args.buckets,
                        live=args.capture is None, title=title).start()
        except OSError as e:
            raise InputError(f"--host {args.host} --http-port {args.http_port}: cannot serve "
                             f"({e.strerror or e})") from None
        if recording is None:
            print(f"hil view: {view.url} (live; Ctrl-C stops the view, not the rig)", flush=True)
        elif recording.done.is_set():
            print(f"hil view: {view.url} ({model.frames} frames, {model.t_last:.2f} s)", flush=True)
        else:
            print(f"hil view: {view.url} (indexing {args.capture} into {recording.folder}: the first view of a "
                  f"capture reads it once; the page shows what is read so far)", flush=True)
        if args.ready:
            print("READY", flush=True)
        announced = recording is None or recording.done.is_set()
        end = time.monotonic() + args.duration if args.duration else None
        while end is None or time.monotonic() < end:
            if reader is not None and reader.error:
                print(f"hil view: {reader.error}", file=sys.stderr)
                return 1
            if not announced and recording.done.is_set():
                announced = True
                if recording.error:
                    print(f"hil view: {recording.error}", file=sys.stderr)
                    return 2
                print(f"hil view: indexed {recording.frames} frames, {recording.t_last:.2f} s", flush=True)
            time.sleep(0.1)
    finally:
        if reader is not None:
            reader.stop()
        if recording is not None:
            recording.stop()
        if view is not None:
            view.ended.set()
            time.sleep(min(0.5, 2.0 / args.rate))  # the pages get the final state and the end
            view.close()
    return 0


def _set_points(scenario: str) -> tuple[float, float]:
    from hil.engine import scenario as S
    from hil.errors import InputError

    try:
        sc = S.load(scenario)
    except (S.ScenarioError, OSError) as e:
        raise InputError(f"--scenario {scenario}: {e}") from None
    return sc.theta1_rad, sc.theta2_rad


def _open_recording(path: pathlib.Path, args, set_points, data_bitrate=None):
    """The recording's index (hil.view.index): opened if it is whole and current, else built in a thread
    of its own while the page is served; returned once the first second of it is read (a file that is
    not a capture fails here, before anything is served)."""
    from bus.capture import CaptureError, iter_frames
    from hil.errors import InputError
    from hil.view.index import Recording

    if not path.exists():
        raise InputError(f"{path}: no such capture")
    if not path.is_file():
        raise InputError(f"{path}: not a regular file (a FIFO, socket, device or folder); a capture is a file")
    rec = Recording(path, {"period_s": args.period, "set_points_rad": set_points, "window_s": args.window,
                           "bitrate": args.bitrate, "data_bitrate": data_bitrate})
    if not rec.fresh():
        rec.start(iter_frames, CaptureError)
        try:
            rec.first_read.wait()
        except BaseException:  # a signal while it waits: the build stopped, its folder removed
            rec.stop()
            raise
        if rec.error and rec.done.wait(5):
            raise InputError(rec.error)
    if rec.done.is_set() and rec.frames == 0:
        rec.discard()
        raise InputError(f"{path}: no frames")
    return rec


class _Reader:
    """The bus, read in a thread of its own into the model."""

    def __init__(self, model, args):
        import threading

        from bus.transports import TransportError, open_bus
        from hil.commands import _bus_options
        from hil.errors import InputError

        try:
            self.bus = open_bus(_bus_options.spec(args))
        except TransportError as e:
            raise InputError(f"--interface {args.interface or 'default'}: {e}") from None
        self.model, self.error = model, None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        from bus.transports import poll

        try:
            while not self._stop.is_set():
                msg = poll(self.bus)  # not woken by each frame (bus.transports.poll)
                if msg is not None and not msg.is_error_frame:
                    self.model.on_message_received(msg)
        except Exception as e:  # noqa: BLE001 - a transport's own failure, named
            self.error = f"the bus failed: {type(e).__name__}: {e}"

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.bus.shutdown()
