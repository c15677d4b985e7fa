"""What the host did to the rig while it ran. A late tick on a host that
took the CPU away is the host's doing, not the rig's; the summary says so
and marks the timing figures taken under it. Three signals:

* the time the hypervisor stole from this VM (``steal`` in ``/proc/stat``);
* the kernel time spent for other processes (system, irq and softirq in
  ``/proc/stat``, less the rig's own system time): a process deep in a
  system call (writing a large file) is not preempted by a real-time one on
  a kernel without full preemption, and the rig waits for it;
* per node, major page faults and involuntary context switches
  (``getrusage``).

The supervisor samples ``/proc/stat`` every :data:`SAMPLE_S` in a thread
(:class:`StealMonitor`); each node reports its own counters over its run
(:func:`counters`, :func:`delta`). Where ``/proc/stat`` has no steal field
(not Linux, or a kernel without it) the figures are None and nothing is
claimed."""

from __future__ import annotations

import os
import threading
import time

SAMPLE_S = 0.1
#: stolen CPU time that marks a run as taken under host interference: 1 % of one CPU over the run, and at least
#: 20 ms (a single 1 kHz tick lost to the host is 1 ms; 20 ms is beyond what a tick's scheduling noise explains)
STEAL_FRACTION_MARK = 0.01
STEAL_S_MARK = 0.020
#: kernel time for other processes that marks a run: 10 % of the CPUs over the run, and at least 0.2 s (the
#: rig's own system time is taken off; a quiet host here spends about 1 %)
KERNEL_FRACTION_MARK = 0.10
KERNEL_S_MARK = 0.2


def _clock_ticks_s() -> float:
    try:
        return 1.0 / os.sysconf("SC_CLK_TCK")
    except (ValueError, OSError, AttributeError):
        return 0.01


def read_cpu_s(path: str = "/proc/stat") -> tuple[float, float] | None:
    """(stolen, kernel) CPU time so far, summed over the host's CPUs
    (seconds): the hypervisor's steal, and the time the kernel ran (system,
    irq, softirq) for anyone; or None where /proc/stat has no steal field."""
    try:
        with open(path) as f:
            fields = f.readline().split()
    except OSError:
        return None
    if len(fields) < 9 or fields[0] != "cpu":
        return None
    try:
        v = [int(x) for x in fields[1:9]]
    except ValueError:
        return None
    tick = _clock_ticks_s()
    return v[7] * tick, (v[2] + v[5] + v[6]) * tick


class StealMonitor:
    """Samples the stolen time every :data:`SAMPLE_S` in a daemon thread
    from :meth:`start` to :meth:`stop`; :meth:`report` gives the total, the
    worst window and the windows themselves (wall-clock start, stolen s)."""

    def __init__(self, sample_s: float = SAMPLE_S, read=read_cpu_s):
        self.sample_s, self._read = sample_s, read
        self.samples: list[tuple[float, float, float]] = []  # (wall-clock s, stolen s, kernel s) so far
        self._stop = threading.Event()
        self._thread = None

    def start(self) -> "StealMonitor":
        first = self._read()
        if first is None:
            return self
        self.samples.append((time.time(), *first))
        self._thread = threading.Thread(target=self._run, name="steal-monitor", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.wait(self.sample_s):
            v = self._read()
            if v is not None:
                self.samples.append((time.time(), *v))

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            v = self._read()
            if v is not None:
                self.samples.append((time.time(), *v))

    def windows(self) -> list[tuple[float, float, float, float]]:
        """(start, end, stolen s, kernel s) of each sampling window."""
        s = self.samples
        return [(a[0], b[0], max(0.0, b[1] - a[1]), max(0.0, b[2] - a[2])) for a, b in zip(s, s[1:])]

    def report(self, cpus: int | None = None, own_kernel_s: float = 0.0) -> dict:
        """The totals; ``own_kernel_s``: the kernel time the rig's own
        processes used (their system time), taken off the host's to give the
        kernel time spent for others."""
        w = self.windows()
        if not w:
            return {"available": False, "steal_s": None, "steal_percent": None, "worst_window_percent": None,
                    "others_kernel_s": None, "sample_s": self.sample_s}
        cpus = cpus or os.cpu_count() or 1
        wall = w[-1][1] - w[0][0]
        stolen = sum(x[2] for x in w)
        worst = max((x[2] / max(x[1] - x[0], 1e-9) / cpus for x in w), default=0.0)
        others = max(0.0, sum(x[3] for x in w) - own_kernel_s)
        return {"available": True, "steal_s": round(stolen, 3), "wall_s": round(wall, 3), "cpus": cpus,
                "steal_percent": round(100.0 * stolen / max(wall, 1e-9) / cpus, 3),
                "worst_window_percent": round(100.0 * worst, 1),
                "kernel_s": round(sum(x[3] for x in w), 3), "own_kernel_s": round(own_kernel_s, 3),
                "others_kernel_s": round(others, 3),
                "others_kernel_percent": round(100.0 * others / max(wall, 1e-9) / cpus, 2),
                "sample_s": self.sample_s}

    def stolen_during(self, t0_s: float, t1_s: float) -> float:
        """Stolen seconds in the windows that overlap [t0_s, t1_s]."""
        return sum(x[2] for x in self.windows() if x[1] >= t0_s and x[0] <= t1_s)


def counters() -> dict:
    """This process's own counters so far (getrusage): page faults that
    waited for the disk, context switches it did not ask for and those it
    did."""
    import resource

    r = resource.getrusage(resource.RUSAGE_SELF)
    return {"major_page_faults": r.ru_majflt, "involuntary_switches": r.ru_nivcsw,
            "voluntary_switches": r.ru_nvcsw, "system_s": round(r.ru_stime, 3)}


def delta(before: dict, after: dict | None = None) -> dict:
    after = after or counters()
    return {k: round(after[k] - before.get(k, 0), 3) for k in after}


def verdict(steal: dict, stalls: list[dict], nodes: dict, stall_count: int | None = None) -> dict:
    """Whether the host took the time: the stolen time over the marks, or a
    node that waited for the disk (major page faults while it ran); and how
    many of the plant's stalls (``stalls``: {"t_s", "late_us"}, the worst
    of ``stall_count``) fell in a window where the host stole CPU time, and
    the worst of them."""
    why = []
    if steal.get("available") and steal["steal_s"] is not None:
        budget = STEAL_FRACTION_MARK * steal["wall_s"] * steal["cpus"]
        if steal["steal_s"] >= max(STEAL_S_MARK, budget):
            why.append(f"the hypervisor took {steal['steal_s']:.2f} s of CPU from this VM during the run "
                       f"({steal['steal_percent']:.1f} % of its CPUs, {steal['worst_window_percent']:.0f} % in the "
                       f"worst {steal['sample_s'] * 1e3:.0f} ms)")
    if steal.get("available") and steal.get("others_kernel_s") is not None:
        busy = KERNEL_FRACTION_MARK * steal["wall_s"] * steal["cpus"]
        if steal["others_kernel_s"] >= max(KERNEL_S_MARK, busy):
            why.append(f"the kernel ran {steal['others_kernel_s']:.2f} s for other processes during the run "
                       f"({steal['others_kernel_percent']:.0f} % of the CPUs: disk or network work; a kernel "
                       f"without full preemption makes a real-time process wait for it)")
    faults = {n: c.get("major_page_faults", 0) for n, c in nodes.items() if c and c.get("major_page_faults")}
    if faults:
        why.append("major page faults (waits for the disk) in " + ", ".join(f"{n} ({v})" for n, v in faults.items()))
    in_steal = sum(1 for s in stalls if s.get("in_steal"))
    worst = max(stalls, key=lambda s: s["late_us"], default=None)
    return {"interfered": bool(why), "why": why, "stall_count": len(stalls) if stall_count is None else stall_count,
            "stalls_listed": len(stalls), "stalls_in_steal_windows": in_steal, "worst_stall": worst}
