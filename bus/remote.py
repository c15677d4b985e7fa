"""The python-can-remote server for the rig: the nodes connect to it with
python-can's ``remote`` interface (``channel="ws://HOST:PORT/"``) and it
relays every frame between them (each client gets a bus on one python-can
``virtual`` channel inside the server). It is the way across hosts.

It binds the address the channel names, 127.0.0.1 by default; the server's
own default (0.0.0.0, every interface) is never used unless named.

    python -m bus.remote --host 127.0.0.1 --port 54701
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import urllib.parse

DEFAULT_CHANNEL = "ws://127.0.0.1:54701/"


def address(channel: str | None) -> tuple[str, int]:
    """(host, port) of a ``ws://HOST:PORT/`` channel."""
    u = urllib.parse.urlparse(channel or DEFAULT_CHANNEL)
    if u.scheme not in ("ws", "wss") or not u.hostname:
        raise ValueError(f"remote channel: expected ws://HOST:PORT/, got {channel!r}")
    return u.hostname, u.port or 54701


def serve(host: str = "127.0.0.1", port: int = 54701, ready=None, stop: threading.Event | None = None) -> None:
    from can_remote.server import RemoteServer

    server = RemoteServer(host, port, interface="virtual", channel="flexarm-remote")
    t = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.1}, daemon=True)
    t.start()
    if ready:
        ready()
    try:
        (stop or threading.Event()).wait()
    finally:
        server.shutdown()
        server.server_close()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bus.remote", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    ap.add_argument("--port", type=int, default=54701)
    ap.add_argument("--ready", action="store_true", help="print READY once listening")
    args = ap.parse_args(argv)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *a: stop.set())
    try:
        serve(args.host, args.port, (lambda: print("READY", flush=True)) if args.ready else None, stop)
    except OSError as e:
        print(f"bus.remote: cannot listen on {args.host}:{args.port}: {e.strerror}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
