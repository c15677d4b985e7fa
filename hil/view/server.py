"""The view's web server (the standard library's ThreadingHTTPServer): the
page, the vendored uPlot, the layout, and the data:

* ``/events`` (live): Server-Sent Events, one snapshot of the window every
  1/rate s (at most 60 a second); a client slower than that misses updates
  (counted, ``dropped``), it never queues them;
* ``/window?t=S`` (a recording): the window ending at S s;
* ``/state``: the newest snapshot as JSON, for scripts.

Bound to 127.0.0.1 unless asked otherwise; nothing is fetched from
anywhere else (no CDN, no fonts, no telemetry)."""

from __future__ import annotations

import http.server
import ipaddress
import json
import pathlib
import threading
import time
import urllib.parse

from hil.errors import HilError

STATIC = pathlib.Path(__file__).resolve().parent / "static"
MAX_RATE_HZ = 60.0
_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8", ".css": "text/css",
          ".json": "application/json"}


class ViewError(HilError, ValueError):
    """A view that cannot be served as asked (names the option)."""

    exit_code = 2


def check_host(host: str, public: bool) -> None:
    """Loopback unless ``public``: a bench's view is nobody else's business."""
    try:
        loopback = host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:
        raise ViewError(f"--host {host!r}: not an IP address (127.0.0.1, ::1, or with --public another)") from None
    if not loopback and not public:
        raise ViewError(f"--host {host}: not a loopback address; the view serves 127.0.0.1 unless --public is given "
                        f"(anyone who can reach {host} would see the rig)")


class View:
    """The server around a :class:`hil.view.model.Model`. ``live``: the
    model is fed while it serves (``/events``), else it holds a recording."""

    def __init__(self, model, layout: dict, host: str = "127.0.0.1", port: int = 0, rate_hz: float = 30.0,
                 n_buckets: int = 300, live: bool = True, title: str = "flexarm-hil"):
        self.model, self.layout, self.live, self.title = model, layout, live, title
        self.period_s = 1.0 / min(MAX_RATE_HZ, rate_hz)
        self.n_buckets = n_buckets
        self.ended = threading.Event()  # the run is over: the page keeps its last state
        self.stats = {"updates": 0, "dropped": 0, "clients": 0, "bytes": 0}
        view = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def log_message(self, *a):  # no access log on stderr
                pass

            def do_GET(self):
                view._get(self)

        self.httpd = http.server.ThreadingHTTPServer((host, port), Handler)
        self.httpd.daemon_threads = True
        self.host, self.port = host, self.httpd.server_address[1]
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    def start(self) -> "View":
        self._thread = threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.1}, daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self.ended.set()
        self.httpd.shutdown()
        self.httpd.server_close()

    # -- requests -----------------------------------------------------------------------------------------
    def _get(self, h) -> None:
        url = urllib.parse.urlsplit(h.path)
        path = url.path
        try:
            if path in ("/", "/index.html"):
                return self._file(h, STATIC / "view.html")
            if path.startswith("/static/") and "/" not in path[8:]:
                return self._file(h, STATIC / path[8:])
            if path == "/layout.json":
                return self._json(h, {"layout": self.layout, "live": self.live, "title": self.title,
                                      "window_s": self.model.window_s, "t_last": self.model.t_last,
                                      "rate_hz": 1.0 / self.period_s})
            if path == "/state":
                return self._json(h, self._snapshot(None, 0))
            if path == "/window":
                q = urllib.parse.parse_qs(url.query)
                try:
                    t = float(q.get("t", ["nan"])[0])
                except ValueError:
                    t = float("nan")
                if not t == t:
                    return h.send_error(400, "t: seconds from the recording's start")
                return self._json(h, self._snapshot(t, 0))
            if path == "/events" and self.live:
                return self._events(h)
            h.send_error(404)
        except (BrokenPipeError, ConnectionResetError):
            pass  # the page closed: nothing to do, the run goes on

    def _file(self, h, path: pathlib.Path) -> None:
        if not path.is_file():
            return h.send_error(404)
        body = path.read_bytes()
        h.send_response(200)
        h.send_header("Content-Type", _TYPES.get(path.suffix, "application/octet-stream"))
        h.send_header("Content-Length", str(len(body)))
        h.send_header("Cache-Control", "no-store")
        h.end_headers()
        h.wfile.write(body)

    def _json(self, h, data) -> None:
        body = json.dumps(data, allow_nan=False).encode()
        h.send_response(200)
        h.send_header("Content-Type", "application/json")
        h.send_header("Content-Length", str(len(body)))
        h.send_header("Cache-Control", "no-store")
        h.end_headers()
        h.wfile.write(body)

    def _snapshot(self, t_end, since_event) -> dict:
        s = self.model.snapshot(t_end, self.n_buckets, since_event)
        s["view"] = dict(self.stats, ended=self.ended.is_set(), decimated=max(0, s["samples"] - len(s["signals"]) *
                                                                              self.n_buckets))
        return s

    def _events(self, h) -> None:
        h.send_response(200)
        h.send_header("Content-Type", "text/event-stream")
        h.send_header("Cache-Control", "no-store")
        h.end_headers()
        self.stats["clients"] += 1
        seen, next_t = 0, time.monotonic()
        try:
            while True:
                snap = self._snapshot(None, seen)
                seen = snap["n_events"]
                body = f"data: {json.dumps(snap, allow_nan=False)}\n\n".encode()
                h.wfile.write(body)
                h.wfile.flush()
                self.stats["updates"] += 1
                self.stats["bytes"] += len(body)
                if self.ended.is_set():
                    h.wfile.write(b"event: end\ndata: {}\n\n")
                    h.wfile.flush()
                    return
                next_t += self.period_s
                now = time.monotonic()
                if now > next_t:  # this client (or the machine) was slower than the rate: skip, never queue
                    missed = int((now - next_t) / self.period_s) + 1
                    self.stats["dropped"] += missed
                    next_t += missed * self.period_s
                time.sleep(max(0.0, next_t - time.monotonic()))
        finally:
            self.stats["clients"] -= 1


def load_layout(path: pathlib.Path | None) -> dict:
    """The layout file (TOML: ``[[plot]]`` with ``title`` and ``signals``),
    default ``bus/flexarm.view.toml`` beside the DBC."""
    import tomllib

    from bus.files import UnreadableFile, read_input
    from hil.view.model import SIGNALS

    import bus

    path = pathlib.Path(path) if path else pathlib.Path(bus.__file__).resolve().parent / "flexarm.view.toml"
    try:
        data = tomllib.loads(read_input(path, "layout"))
    except (UnreadableFile, OSError) as e:
        raise ViewError(f"--layout {path}: {e}") from None
    except tomllib.TOMLDecodeError as e:
        raise ViewError(f"--layout {path}: not TOML ({e})") from None
    plots = data.get("plot")
    if not isinstance(plots, list) or not plots:
        raise ViewError(f"{path}: needs [[plot]] tables, each with title and signals")
    for i, p in enumerate(plots):
        if not isinstance(p, dict) or not isinstance(p.get("title"), str) or not isinstance(p.get("signals"), list):
            raise ViewError(f"{path}: plot {i + 1}: needs title = \"...\" and signals = [...]")
        for s in p["signals"]:
            if s not in SIGNALS:
                raise ViewError(f"{path}: plot {i + 1} ({p['title']}): no signal {s!r} (there are: "
                                f"{', '.join(SIGNALS)})")
    return {"plots": [{"title": p["title"], "signals": p["signals"]} for p in plots],
            "units": {k: v[0] for k, v in SIGNALS.items()}, "about": {k: v[1] for k, v in SIGNALS.items()},
            "file": str(path)}
