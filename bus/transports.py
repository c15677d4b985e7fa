"""Opening the rig's bus: any python-can interface, chosen as python-can
chooses it (``interface``, ``channel``, ``bitrate``), with the rig's safe
defaults (docs/reference/transports.md):

* ``socketcan``: a real Linux host, on ``vcan0`` (``ip link add dev vcan0 type
  vcan && ip link set up vcan0``, or ``hil vcan up``) or a real adapter's
  ``can0``. Needs the kernel's CAN support (AF_CAN).
* ``udp_multicast`` (the default where AF_CAN is missing): python-can's
  multi-process bus over UDP multicast, no broker. With ``hop_limit=0`` (the
  default here) the rig keeps it on this host: the socket joins the group on
  the loopback interface and sends there with a TTL of 0, so neither a frame
  nor a group-membership report reaches a network interface. python-can's own
  set-up joins on every interface (its default hop limit of 1 puts every
  frame on the LAN); the rig uses it only when asked for a hop limit > 0.
* ``remote``: python-can-remote's client (``channel="ws://127.0.0.1:54701/"``);
  its server is started bound to 127.0.0.1 unless another address is named.
* ``slcan``: a USB-CAN adapter of the CANable class on a serial port (pyserial).
* ``virtual``: python-can's in-process bus (one process only; tests).

A team adds its own (an adapter python-can does not know, a test bench's
gateway) with :func:`register_transport` or through the entry-point group
``flexarm_hil.transports`` (docs/how-to/real-board.md): the entry's name is the
``--interface`` name, its object the opener, ``opener(spec, channel,
**kwargs)`` returning a python-can bus, whose ``default_channel`` attribute
(if any) is the channel where none is given and whose docstring's first line
is its help.
"""

from __future__ import annotations

import dataclasses
import errno
import pathlib
import shutil
import socket
import sys
import subprocess

from bus.errors import BusError

DEFAULT_GROUP = "239.74.163.2"  # python-can's IPv4 default group (administratively scoped)
DEFAULT_PORT = 43113
DEFAULT_BITRATE = 1_000_000
#: the fastest CAN FD data phase the options take (ISO 11898-2 transceivers: 5 Mbit/s; SIC ones 8 Mbit/s)
MAX_DATA_BITRATE = 8_000_000
#: the transports that carry classic frames only: --fd is refused on them
CLASSIC_ONLY = ("slcan",)
RECEIVE_BUFFER_BYTES = 8 << 20  # the kernel doubles it and caps it at rmem_max unless the process may force it


def without_mdf() -> None:
    """Mark asammdf absent in this process, before python-can is first
    imported, for a process that writes and reads no MF4. ``import can``
    imports its MF4 reader and writer, and they import asammdf where it is
    installed, and asammdf pandas, canmatrix and (where mdfreader brought
    it) sympy: the controller node alone ready in 0.70 s instead of 0.24 on
    a quiet host (docs/PERFORMANCE.md), 3.7 s of imports with the CPUs
    shared, a minute and more in the TCG guest, for a writer only the MF4
    process uses. python-can takes the missing module as it takes an
    uninstalled one (its MF4 classes then raise where used). Once ``can``
    is imported this changes nothing."""
    if "can" not in sys.modules:
        sys.modules.setdefault("asammdf", None)  # the import system's own mark for "not importable"


@dataclasses.dataclass(frozen=True)
class Transport:
    """A registered transport: how a :class:`BusSpec` of its name opens a
    python-can bus (``open(spec, channel, **kwargs)``), its channel where
    none is given, one line for ``--help``."""

    name: str
    open: object
    default_channel: str = ""
    help: str = ""


#: every transport ``--interface`` takes, by name (:func:`register_transport`, and the entry points once
#: :func:`transports` is asked): the one list the options' choices and help, the bus spec's check and
#: :func:`open_bus` read
TRANSPORTS: dict[str, Transport] = {}
#: the entry-point group where other packages register transports (name = "module:opener")
ENTRY_POINT_GROUP = "flexarm_hil.transports"
_loaded_entry_points = False


def register_transport(name: str, opener, default_channel: str = "", help: str = "") -> Transport:
    """Register a transport under ``name``; a name registered twice is refused."""
    if name in TRANSPORTS:
        raise ValueError(f"transport {name!r} is registered already")
    TRANSPORTS[name] = Transport(name, opener, default_channel, help)
    return TRANSPORTS[name]


def transports() -> dict[str, Transport]:
    """Every registered transport, those of other packages' entry points
    (:data:`ENTRY_POINT_GROUP`) included, by name."""
    global _loaded_entry_points
    if not _loaded_entry_points:
        _loaded_entry_points = True
        from bus.plugins import entry_points

        for ep in entry_points(ENTRY_POINT_GROUP):
            if ep.name not in TRANSPORTS:
                opener = ep.load()
                register_transport(ep.name, opener, getattr(opener, "default_channel", ""),
                                   (opener.__doc__ or "").strip().split("\n")[0])
    return TRANSPORTS


def interfaces() -> tuple[str, ...]:
    """The names of the registered transports."""
    return tuple(transports())


class TransportError(BusError, RuntimeError):
    """The bus cannot be opened here (says why, and what else to use)."""

    exit_code = 2
    label = "bus"


@dataclasses.dataclass(frozen=True)
class BusSpec:
    """Which bus the nodes meet on: what ``--interface``, ``--channel``,
    ``--bitrate``, ``--hop-limit`` and ``--fd`` / ``--data-bitrate`` say.
    ``data_bitrate``: a CAN FD bus (the nodes speak bus/flexarm_fd.dbc),
    its frames' data phase at that rate; None: classic CAN."""

    interface: str = "udp_multicast"
    channel: str | None = None
    bitrate: int = DEFAULT_BITRATE
    hop_limit: int = 0
    port: int = DEFAULT_PORT
    data_bitrate: int | None = None

    def __post_init__(self):
        if self.interface not in TRANSPORTS and self.interface not in transports():  # built-ins: no entry points read
            raise TransportError(f"--interface: expected one of {', '.join(TRANSPORTS)}, got {self.interface!r}")
        if not 10_000 <= self.bitrate <= 1_000_000:
            raise TransportError(f"--bitrate: classic CAN runs 10 kbit/s to 1 Mbit/s, got {self.bitrate}")
        if not 0 <= self.hop_limit <= 255:
            raise TransportError(f"--hop-limit: expected 0..255, got {self.hop_limit}")
        if not 1 <= self.port <= 65535:
            raise TransportError(f"--port: expected 1..65535, got {self.port}")
        if self.data_bitrate is not None:
            if not self.bitrate <= self.data_bitrate <= MAX_DATA_BITRATE:
                raise TransportError(f"--data-bitrate: a CAN FD data phase runs at the nominal bit rate "
                                     f"({self.bitrate}) up to {MAX_DATA_BITRATE}, got {self.data_bitrate}")
            if self.interface in CLASSIC_ONLY:
                raise TransportError(f"--fd: {self.interface} carries classic CAN only; CAN FD runs on "
                                     f"socketcan (vcan0 with mtu 72, an FD adapter) or udp_multicast")

    @property
    def fd(self) -> bool:
        """A CAN FD bus."""
        return self.data_bitrate is not None

    @property
    def resolved_channel(self) -> str:
        if self.channel:
            return self.channel
        return TRANSPORTS[self.interface].default_channel

    def to_args(self) -> list[str]:
        """The command-line options that name this bus (for child processes)."""
        args = ["--interface", self.interface, "--bitrate", str(self.bitrate), "--hop-limit", str(self.hop_limit),
                "--port", str(self.port)]
        if self.channel:
            args += ["--channel", self.channel]
        if self.data_bitrate is not None:
            args += ["--fd", "--data-bitrate", str(self.data_bitrate)]
        return args

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d["channel"] = self.resolved_channel
        return d


def default_interface() -> str:
    """socketcan where the kernel has CAN and vcan0 exists, else udp_multicast."""
    ok, _ = socketcan_available()
    if ok:
        try:
            socket.if_nametoindex("vcan0")
            return "socketcan"
        except OSError:
            pass
    return "udp_multicast"


def socketcan_available() -> tuple[bool, str]:
    """(True, "") where AF_CAN sockets open, else (False, the reason)."""
    family = getattr(socket, "AF_CAN", None)
    if family is None:
        return False, "this Python has no socket.AF_CAN"
    try:
        s = socket.socket(family, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as e:
        why = "the kernel has no CAN support (CONFIG_CAN is off)" if e.errno in (
            errno.EAFNOSUPPORT, errno.EPROTONOSUPPORT) else e.strerror
        return False, f"AF_CAN sockets fail here: {why}"
    s.close()
    return True, ""


def vcan_up(name: str = "vcan0", fd: bool = False) -> str:
    """Create and raise a virtual CAN interface (root, a kernel with vcan);
    ``fd``: with the CAN FD MTU (72), set on one that has the classic one.
    Returns what was done; raises TransportError with the reason."""
    ok, why = socketcan_available()
    if not ok:
        raise TransportError(f"cannot create {name}: {why}. Use --interface udp_multicast instead.")
    ip = shutil.which("ip")
    if ip is None:
        raise TransportError("the 'ip' command (iproute2) is missing")
    try:
        socket.if_nametoindex(name)
        exists = True
    except OSError:
        exists = False
    cmds = [] if exists else [[ip, "link", "add", "dev", name, "type", "vcan"], [ip, "link", "set", "up", name]]
    if fd:
        try:
            mtu = int(pathlib.Path(f"/sys/class/net/{name}/mtu").read_text()) if exists else 0
        except (OSError, ValueError):
            mtu = 0
        if mtu != CANFD_MTU:
            cmds.append([ip, "link", "set", name, "mtu", str(CANFD_MTU)])
    for cmd in cmds:
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode:
            raise TransportError(f"{' '.join(cmd)}: {r.stderr.strip() or 'failed'} (needs root and the vcan module)")
    if not cmds:
        return f"{name} exists"
    return f"{'set up' if exists else 'created'} {name}" + (f" with the CAN FD MTU {CANFD_MTU}" if fd else "")


#: a SocketCAN interface's MTU for CAN FD frames (struct canfd_frame); classic CAN's is 16
CANFD_MTU = 72
SOCKETCAN_RCVBUF_BYTES = 8 << 20  # about 10,000 queued frames (each costs its sk_buff, about 800 bytes)


def _deep_receive_queue(sock) -> None:
    """A receive queue that rides out a reader held up for seconds: the
    kernel's default (rmem_default, about 200 kB: some 250 CAN frames) drops
    frames silently once a slow capture falls behind. As root past
    rmem_max (SO_RCVBUFFORCE), else up to it."""
    import socket

    force = getattr(socket, "SO_RCVBUFFORCE", 33 if sys.platform.startswith("linux") else None)  # not in Python's
    for opt in (force, socket.SO_RCVBUF):
        if opt is None:
            continue
        try:
            sock.setsockopt(socket.SOL_SOCKET, opt, SOCKETCAN_RCVBUF_BYTES)
            return
        except OSError:
            continue


def _open_udp_multicast(spec: BusSpec, channel: str, **kwargs):
    import can

    if spec.hop_limit == 0:  # fd: CAN FD frames pass too (a capture logs all that is on the bus)
        return LoopbackMulticastBus(channel, port=spec.port, **{"fd": True, **kwargs})
    return can.Bus(interface="udp_multicast", channel=channel, port=spec.port, hop_limit=spec.hop_limit, **kwargs)


def _open_socketcan(spec: BusSpec, channel: str, **kwargs):
    import can

    ok, why = socketcan_available()
    if not ok:
        raise TransportError(f"socketcan: {why}; use --interface udp_multicast (multi-process, this host "
                             f"only) or slcan (a USB adapter)")
    # fd: CAN FD frames are received and sent too (CAN_RAW_FD_FRAMES): a capture logs all that is on the bus, the
    # nodes count what is not theirs; the rig sends classic frames, or FD ones with --fd (vcan0 needs mtu 72)
    bus = can.Bus(interface="socketcan", channel=channel, **{"fd": True, **kwargs})
    _deep_receive_queue(bus.socket)
    return bus


def _open_slcan(spec: BusSpec, channel: str, **kwargs):
    import can

    if not channel:
        raise TransportError("slcan: --channel names the serial port (for example /dev/ttyACM0)")
    return can.Bus(interface="slcan", channel=channel, bitrate=spec.bitrate, **kwargs)


def _open_remote(spec: BusSpec, channel: str, **kwargs):
    import can

    return ReconnectingBus(lambda: can.Bus(interface="remote", channel=channel, bitrate=spec.bitrate, **kwargs))


def _open_virtual(spec: BusSpec, channel: str, **kwargs):
    import can

    return can.Bus(interface="virtual", channel=channel, **kwargs)


register_transport("socketcan", _open_socketcan, "vcan0",
                   "Linux SocketCAN (vcan0, can0); CAN FD frames are received and counted too")
register_transport("udp_multicast", _open_udp_multicast, DEFAULT_GROUP,
                   "python-can's UDP multicast, kept on this host with --hop-limit 0")
register_transport("remote", _open_remote, "ws://127.0.0.1:54701/",
                   "python-can-remote over a websocket, reconnecting after an outage")
register_transport("slcan", _open_slcan, "", "a serial-line CAN adapter (--channel names the port)")
register_transport("virtual", _open_virtual, "flexarm", "python-can's in-process virtual bus (one process only)")


def open_bus(spec: BusSpec, **kwargs):
    """A python-can bus for ``spec`` through its registered transport; :class:`TransportError` says why not."""
    import can

    channel = spec.resolved_channel
    try:
        return TRANSPORTS[spec.interface].open(spec, channel, **kwargs)
    except TransportError:
        raise
    except (can.CanError, OSError, ImportError, ValueError) as e:
        hint = ""
        if spec.interface == "udp_multicast":
            hint = ("; this host has no multicast route on the loopback interface? Other transports: "
                    "socketcan (Linux with CAN), remote (python-can-remote), slcan (a USB adapter)")
        raise TransportError(f"{spec.interface} on {channel!r}: {e}{hint}") from e


def _loopback_classes():
    """python-can's UDP multicast bus with its socket bound to the loopback
    interface (created lazily: python-can is imported only when a bus opens)."""
    import struct

    from can import BusABC, CanProtocol
    from can.interfaces.udp_multicast import bus as udp

    class LoopbackGroup(udp.GeneralPurposeUdpMulticastBus):
        def _create_socket(self, address_family):
            if address_family != socket.AF_INET:
                raise OSError(errno.EAFNOSUPPORT, "the loopback multicast bus is IPv4 only")
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                lo = socket.inet_aton("127.0.0.1")
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, struct.pack("@I", 0))
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, lo)
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
                sock.setsockopt(socket.SOL_SOCKET, udp.SO_TIMESTAMPNS, 1)
                # room for about a second of the rig's frames, so that a node the scheduler
                # keeps waiting (the capture, on a busy host) loses none
                try:
                    sock.setsockopt(socket.SOL_SOCKET, getattr(socket, "SO_RCVBUFFORCE", 33), RECEIVE_BUFFER_BYTES)
                except OSError:
                    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
                self.timestamp_nanosecond = True
                sock.bind((self.group, self.port))  # the group's datagrams only, not the port on every address
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, socket.inet_aton(self.group) + lo)
                return sock
            except OSError:
                sock.close()
                raise

    class Bus(udp.UdpMulticastBus):
        def __init__(self, channel: str = DEFAULT_GROUP, port: int = DEFAULT_PORT, fd: bool = False, **kwargs):
            udp.is_msgpack_installed()
            BusABC.__init__(self, channel, **kwargs)
            self._multicast = LoopbackGroup(channel, port, 0)
            self._can_protocol = CanProtocol.CAN_FD if fd else CanProtocol.CAN_20
            self.channel_info = f"udp_multicast {channel}:{port} on 127.0.0.1, TTL 0"

    return Bus


_LOOPBACK = None


def LoopbackMulticastBus(channel: str = DEFAULT_GROUP, port: int = DEFAULT_PORT, **kwargs):
    """python-can's ``udp_multicast`` bus, kept on this host (see the module doc)."""
    global _LOOPBACK
    if _LOOPBACK is None:
        _LOOPBACK = _loopback_classes()
    return _LOOPBACK(channel, port=port, **kwargs)


class ReconnectingBus:
    """A bus that outlives its transport (python-can-remote's server going
    away and coming back): a send or receive that fails on the transport
    drops its frame (``dropped_tx``) and the bus is opened again, at most
    every :attr:`RETRY_S`, on the next call (``reconnects``). In between,
    sends are dropped and receives return nothing, as on a bus that is off;
    the nodes' own watchdogs see the gap. The rest is python-can's ``BusABC``
    interface (``send``, ``recv``, ``shutdown``, ``channel_info``)."""

    RETRY_S = 0.05

    def __init__(self, factory):
        import can

        try:
            from can_remote.websocket import WebsocketClosed
        except ImportError:  # pragma: no cover - the remote interface needs it anyway
            WebsocketClosed = OSError
        self._errors = (OSError, EOFError, can.CanError, WebsocketClosed)
        self._factory = factory
        self._bus = factory()
        self.channel_info = getattr(self._bus, "channel_info", "")
        self.reconnects = 0
        self.dropped_tx = 0
        self.outages = 0
        self._next_try_s = 0.0

    def _live(self):
        import time

        if self._bus is None and time.time() >= self._next_try_s:
            try:
                self._bus = self._factory()
                self.reconnects += 1
            except self._errors:
                self._next_try_s = time.time() + self.RETRY_S
        return self._bus

    def _lost(self) -> None:
        import time

        bus, self._bus = self._bus, None
        self.outages += 1
        self._next_try_s = time.time() + self.RETRY_S
        _close_dead(bus, self._errors)

    def send(self, msg, timeout=None) -> None:
        bus = self._live()
        if bus is None:
            self.dropped_tx += 1
            return
        try:
            bus.send(msg, timeout)
        except self._errors:
            self.dropped_tx += 1
            self._lost()

    def recv(self, timeout=None):
        import time

        bus = self._live()
        if bus is None:
            if timeout:
                time.sleep(min(timeout, self.RETRY_S))
            return None
        try:
            return bus.recv(timeout)
        except self._errors:
            self._lost()
            return None

    def shutdown(self) -> None:
        if self._bus is not None:
            _close_dead(self._bus, self._errors)
            self._bus = None

    def to_json(self) -> dict:
        return {"outages": self.outages, "reconnects": self.reconnects, "frames_dropped": self.dropped_tx}


def _close_dead(bus, errors) -> None:
    """Shut a bus down whose transport may be gone. python-can-remote's
    shutdown fails on a dead socket before it marks the bus shut, and
    python-can's ``BusABC.__del__`` would then try again and print the error;
    so the socket is closed directly and the bus marked shut."""
    import contextlib

    try:
        bus.shutdown()
    except (*errors, Exception):
        with contextlib.suppress(Exception):
            bus.socket.close()
        bus._is_shutdown = True  # BusABC's flag: nothing left to shut


#: how long a listener that must not be woken by each frame (the capture, the live view) sleeps between two looks
#: at its bus
LISTEN_POLL_S = 0.002


def poll(bus, poll_s: float = LISTEN_POLL_S):
    """The next frame queued on ``bus``, or None after a sleep of ``poll_s``
    where none is. A listener that looks at its bus instead of waiting on it
    is not woken by each frame: a sender on another CPU then never has to
    wake this one's, which, halted on a virtual machine, has held up the
    sender's system call for up to a millisecond (docs/PERFORMANCE.md).
    The frames keep the transport's timestamps (on SocketCAN and
    udp_multicast, the kernel's time of arrival), not the time they are
    read."""
    import time

    msg = bus.recv(0.0)
    if msg is None:
        time.sleep(poll_s)
    return msg
