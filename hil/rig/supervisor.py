"""``hil run``: the rig's three nodes as separate OS processes, supervised.

Start: a keeper per CPU (``idle_cpus``, :mod:`hil.rig.idle`) and the
transport's server, if any; then the capture, the controller and the plant
at once (``--supervised``, :mod:`hil.rig.process`), so that their imports,
FMU and bus set-up overlap. Each prints READY once set up; once the capture
listens (so that it sees every frame), the controller and then the plant
get GO on their stdin and start sending (the plant waits for the
controller's heartbeat before its first tick). A node whose stdin ends (the
supervisor gone, even by SIGKILL) stops as on SIGTERM. The run ends when the plant
has run its duration; then the controller and the capture get SIGTERM, stop
cleanly (the capture flushes and closes its files) and the supervisor writes
the run folder's summary. Ctrl-C or SIGTERM to the supervisor stops all three
the same way (the keepers last); a child that does not stop within 5 s is
killed. No child outlives the supervisor.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import pathlib
import signal
import subprocess
import sys
import threading
import time

from bus.files import fresh_output
from hil.errors import HilError
from hil.rig.process import pin

STOP_GRACE_S = 5.0
READY_TIMEOUT_S = 30.0  # for each node to be set up (imports, FMU, bus), at the least
#: on a slow host the wait scales: this many times what the supervisor's own start took (its imports are a part of
#: each node's), so that a guest under emulation (10x slower) waits long enough without an option
READY_SCALE = 60.0


def ready_timeout_s(given: float | None = None) -> float:
    """How long each node may take to be ready: ``given`` (hil run --ready-timeout), else the larger of
    READY_TIMEOUT_S and READY_SCALE times this process's age (its start: the interpreter and the imports)."""
    if given is not None:
        return given
    try:
        ticks = int(pathlib.Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()[19])
        boot = float(pathlib.Path("/proc/uptime").read_text().split()[0])
        age_s = boot - ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        age_s = 0.0
    return max(READY_TIMEOUT_S, READY_SCALE * age_s)


class RigFailed(HilError, RuntimeError):
    """A node failed: names it, and what it said."""

    exit_code = 1
    label = "rig"


@dataclasses.dataclass
class Child:
    name: str
    argv: list[str]
    proc: subprocess.Popen | None = None
    ready: threading.Event = dataclasses.field(default_factory=threading.Event)
    stderr: list[str] = dataclasses.field(default_factory=list)
    stdout: list[str] = dataclasses.field(default_factory=list)  # what it printed before READY, and a little after
    log: bool = True  # its stderr also goes to <name>.stderr in the run folder
    supervised: bool = False  # --supervised: it waits for GO on stdin, and stops when stdin ends
    env: dict | None = None
    grace_s: float = STOP_GRACE_S  # from SIGTERM to SIGKILL
    first_tick_s: float | None = None  # the plant's first tick (time.time()), as it printed it (FIRST_TICK)

    def start(self, log_dir: pathlib.Path) -> None:
        self.proc = subprocess.Popen(self.argv, stdin=subprocess.PIPE if self.supervised else subprocess.DEVNULL,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, bufsize=1,
                                     env=self.env)
        threading.Thread(target=self._read_stdout, daemon=True).start()
        threading.Thread(target=self._read_stderr, args=(log_dir / f"{self.name}.stderr" if self.log else None,),
                         daemon=True).start()

    def _read_stdout(self) -> None:
        from hil.rig.process import FIRST_TICK

        for line in self.proc.stdout:
            if line.strip() == "READY":
                self.ready.set()
            elif line.startswith(FIRST_TICK + " "):
                with contextlib.suppress(ValueError):
                    self.first_tick_s = float(line.split()[1])
            elif len(self.stdout) < 100:
                self.stdout.append(line.rstrip())

    def _read_stderr(self, path: pathlib.Path | None) -> None:
        with open(fresh_output(path), "w") if path is not None else contextlib.nullcontext() as f:
            for line in self.proc.stderr:
                self.stderr.append(line.rstrip())
                if f is not None:
                    f.write(line)
                    f.flush()

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def wait_ready(self, timeout_s: float) -> None:
        end = time.time() + timeout_s
        while time.time() < end:
            if self.ready.wait(0.05):
                return
            if not self.alive:
                raise RigFailed(f"{self.name} exited with status {self.proc.returncode} before it was ready"
                                + self.said())
        raise RigFailed(f"{self.name} was not ready within {timeout_s:.3g} s (hil run --ready-timeout S to wait longer)"
                        + self.said())

    def go(self) -> None:
        """The word to start sending (hil.rig.process)."""
        from hil.rig.process import GO

        try:
            self.proc.stdin.write(GO + "\n")
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError):
            pass  # it is gone: the next check names it

    def said(self) -> str:
        return (": " + " | ".join(self.stderr[-3:])) if self.stderr else ""

    def stop(self) -> int | None:
        if self.proc is None:
            return None
        if self.alive:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(self.grace_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self.proc.stdin is not None:
            with contextlib.suppress(OSError):
                self.proc.stdin.close()
        return self.proc.returncode


def child_argv(command: str, *args: str) -> list[str]:
    return [sys.executable, "-m", "hil", command, *args]


def run_rig(out: pathlib.Path, plant_args: list[str], controller_args: list[str] | None, capture_args: list[str],
            duration_s: float, progress=None, remote_server: tuple[str, int] | None = None,
            node_faults=(), idle_cpus=(), ready_timeout: float | None = None, view_args: list[str] | None = None,
            on_view=None, others_cpus: list[int] | None = None) -> dict:
    """Run the three nodes (and, for the ``remote`` interface, the
    python-can-remote server they meet at, first; no controller where
    ``controller_args`` is None: a board on the bus is the controller), each
    with its own arguments (``--spec`` of the run's file, :mod:`hil.rig.runfile`,
    and its scheduling); ``duration_s``: how long the plant's run is;
    returns {"completed", "reason", "exit_codes", "node_faults", "idle"} and
    leaves each node's files in ``out``.

    ``idle_cpus``: the CPUs a keeper (:mod:`hil.rig.idle`) keeps out of
    their idle state for the run; "idle" says, per CPU, what it did. A keeper
    that stops early is reported there; the run goes on without it.

    ``others_cpus`` (``hil run --cpu-layout shared``): the CPUs of every
    process of the run but the plant and the controller, which pin
    themselves; the supervisor moves the others there once started, and
    itself (its threads too) once the nodes are started, until the run ends.

    ``node_faults`` (:class:`hil.engine.faults.Fault` of kind kill, pause or
    restart-transport) are done to the children at their ``at_s`` after the
    plant's first tick (about: the supervisor polls every 10 ms), each logged
    with the time it was done."""
    out.mkdir(parents=True, exist_ok=True)
    import shutil
    import tempfile

    from hil.rig import idle

    # the nodes' temporary files (the plant's extracted FMU) go into a folder of the run's own, removed at its
    # end: a node that has to be killed cannot clean up after itself
    from hil.rig.process import SCRATCH_PREFIX

    scratch = tempfile.mkdtemp(prefix=SCRATCH_PREFIX)
    env = {**os.environ, "TMPDIR": scratch}

    keepers = [Child(f"idle{cpu}", idle.argv(cpu, os.getpid(), out), log=False) for cpu in idle_cpus]
    # the live view (hil view): one more listener, started first; its end (the page or the server closed)
    # never ends the run
    bystanders = list(keepers) + ([Child("view", child_argv("view", "--ready", *view_args))] if view_args else [])
    children = list(bystanders)
    children += [] if remote_server is None else [
        Child("remote", [sys.executable, "-m", "bus.remote", "--host", remote_server[0], "--port",
                         str(remote_server[1]), "--ready"])]
    from hil.rig.capture import DRAIN_MAX_S

    # the capture writes what is still queued for it when it stops (seconds of frames on a slow host): its grace
    nodes = [Child("capture", child_argv("capture", "--out", str(out), "--supervised", *capture_args),
                   supervised=True, grace_s=STOP_GRACE_S + DRAIN_MAX_S)]
    if controller_args is not None:
        nodes.append(Child("controller", child_argv("controller", "--supervised", "--out",
                                                    str(out / "controller.json"), *controller_args), supervised=True))
    nodes.append(Child("plant", child_argv("plant", "--supervised", "--out", str(out), *plant_args), supervised=True))
    children += nodes
    for c in children:
        c.env = env
    by = {c.name: c for c in children}
    interrupted = []

    def on_signal(signum, frame):
        interrupted.append(signum)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    reason, completed = None, False
    done: list[dict] = []
    rss: dict = {}
    from hil.rig import host

    ready_s = ready_timeout_s(ready_timeout)
    own_cpus = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    steal = host.StealMonitor().start()
    own_before = _system_s()
    try:
        for c in children:
            if c not in nodes:  # the keepers, the view and the transport's server come first, one by one
                c.start(out)
                if others_cpus:
                    pin(c.proc.pid, others_cpus)
                c.wait_ready(ready_s)
                if c.name == "view" and on_view is not None:
                    on_view(next((line.split(": ", 1)[1].split(" ")[0] for line in c.stdout
                                  if line.startswith("hil view: ")), "?"))
        for c in nodes:  # then the nodes at once: their set-up overlaps
            c.start(out)
        if others_cpus:  # the nodes have started with every CPU to pick theirs from; the rest leave theirs
            pin(by["capture"].proc.pid, others_cpus)
            pin(0, others_cpus)
        for c in nodes:  # the capture first: it listens before anything is sent
            c.wait_ready(ready_s)
        for c in nodes[1:]:
            c.go()
        rss = {c.name: {"start_kb": _rss_kb(c.proc.pid), "end_kb": None} for c in nodes}
        next_rss = time.time() + 1.0
        plant = by["plant"]
        t_go, end = time.time(), time.time() + duration_s + 30.0
        todo = sorted(((f.at_s, i, f) for i, f in enumerate(node_faults)), key=lambda e: e[:2])
        resume: list = []  # (time, child, its fault's log entry) to SIGCONT
        while plant.alive and time.time() < end:
            # the run's time: from the plant's first tick (it waits for the controller's heartbeat after GO)
            t0 = plant.first_tick_s
            now = time.time() - (t0 if t0 is not None else t_go)
            while t0 is not None and todo and todo[0][0] <= now:
                _, _, f = todo.pop(0)
                done.append(_do_fault(f, by, now, resume, out))
            for item in list(resume):
                when, c, entry = item
                if when <= now:
                    if c.alive:
                        c.proc.send_signal(signal.SIGCONT)
                        entry["resumed_at_s"] = round(time.time() - t0, 3)  # what the pause really lasted
                    resume.remove(item)
            if interrupted:
                reason = f"interrupted (signal {interrupted[0]})"
                plant.stop()
                break
            for c in children:
                if c is not plant and c not in bystanders and not c.alive:
                    reason = f"{c.name} died (status {c.proc.returncode}) {now:.2f} s into the run" \
                             + c.said()
                    break
            if reason:
                plant.stop()
                break
            if time.time() >= next_rss:  # each node's resident memory, last seen alive (a leak shows at the end)
                for c in nodes:
                    kb = _rss_kb(c.proc.pid) if c.alive else None
                    if kb is not None:
                        rss[c.name]["end_kb"] = kb
                next_rss = time.time() + 1.0
            if progress:
                progress(min(1.0, max(0.0, now) / max(duration_s, 1e-9)))
            time.sleep(0.01 if todo or resume else 0.05)
        if plant.alive:
            reason = reason or "the plant did not finish in time"
            plant.stop()
        if reason is None:
            code = plant.proc.returncode
            completed = code == 0
            reason = None if completed else f"plant exited with status {code}" + plant.said()
    except RigFailed as e:
        reason = str(e)
    finally:
        codes = {}
        for c in reversed(children):
            if c.alive:
                c.proc.send_signal(signal.SIGCONT)  # a paused child must be able to stop
                if c in keepers:  # at SCHED_IDLE a busy host can starve it past the grace: it must run to stop
                    with contextlib.suppress(OSError):
                        os.sched_setscheduler(c.proc.pid, os.SCHED_OTHER, os.sched_param(0))
            codes[c.name] = c.stop()
        for s, h in old.items():
            signal.signal(s, h)
        if others_cpus and own_cpus:
            pin(0, own_cpus)  # the summary and the MF4's writer after the run have every CPU again
        shutil.rmtree(scratch, ignore_errors=True)
        steal.stop()
        own_system_s = _system_s() - own_before
    idle = [{"cpu": cpu, "exit_code": codes.pop(c.name, None), "said": " | ".join(c.stderr)}
            for cpu, c in zip(idle_cpus, keepers)]
    return {"completed": completed, "reason": reason, "exit_codes": codes, "interrupted": bool(interrupted),
            "signal": interrupted[0] if interrupted else None,
            "node_faults": done, "idle": idle, "steal": steal, "rss": rss,
            "rig_system_s": own_system_s}


def _system_s() -> float:
    """Kernel time of this process and of its children that ended (all the rig's processes once stopped)."""
    import resource

    return sum(resource.getrusage(who).ru_stime for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN))


def _rss_kb(pid: int) -> int | None:
    """A process's resident memory (VmRSS, kB), or None where it is gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except (OSError, ValueError):
        return None
    return None


def _do_fault(fault, by: dict, now_s: float, resume: list, out: pathlib.Path) -> dict:
    """One node fault, now; returns what was done and when."""
    entry = {"fault": fault.describe(), "done_at_s": round(now_s, 3)}
    if fault.kind == "restart-transport":
        server = by.get("remote")
        if server is None:
            entry["result"] = "no transport server to restart"
            return entry
        server.stop()
        server.ready.clear()
        server.start(out)
        try:
            server.wait_ready(10.0)
            entry["result"] = "restarted"
        except RigFailed as e:
            entry["result"] = str(e)
        return entry
    c = by.get(fault.node)
    if c is None or not c.alive:
        entry["result"] = f"no live {fault.node} process"
        return entry
    if fault.kind == "kill":
        c.proc.kill()
        entry["result"] = f"SIGKILL to {fault.node} (pid {c.proc.pid})"
    else:  # pause
        c.proc.send_signal(signal.SIGSTOP)
        resume.append((now_s + fault.for_s, c, entry))
        entry["result"] = f"SIGSTOP to {fault.node} (pid {c.proc.pid}) for {fault.for_s * 1e3:g} ms"
    return entry

