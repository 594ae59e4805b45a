"""Watch other processes through /proc: peak memory and CPU time per thread.

Why /proc and not a profiler: the multi-process simulator's processes are
started by ``platoon-sim`` (not by us), and attaching a profiler would change
what it measures. The kernel already keeps what we need per process and per
thread: ``VmHWM`` (the resident-set high-water mark) in ``status``, and user +
system CPU ticks in ``task/<tid>/stat`` next to the thread's name (Zenoh's
runtime threads are named, Python's main thread is the process name), and the
machine-wide busy/idle ticks in ``/proc/stat``, from which the CPU the other
workers took in the same window follows.
"""

from __future__ import annotations

import contextlib
import os
import re
import threading
import time
from dataclasses import dataclass, field

CLK_TCK = os.sysconf("SC_CLK_TCK")
_DIGITS = re.compile(r"\d+$")


def status_kb(pid: int, key: str) -> int | None:
    """A ``VmXxx:`` field of /proc/<pid>/status in kB, None once the process is gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith(key + ":"):
                    return int(line.split()[1])
    except (OSError, ValueError):
        return None
    return None


def thread_cpu(pid: int) -> dict[int, tuple[str, float]]:
    """{tid: (thread name, user + system CPU seconds)} of a live process; {} if gone."""
    out: dict[int, tuple[str, float]] = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tids:
        with contextlib.suppress(OSError, ValueError, IndexError):
            with open(f"/proc/{pid}/task/{tid}/stat") as f:
                raw = f.read()
            name = raw[raw.index("(") + 1 : raw.rindex(")")]
            fields = raw[raw.rindex(")") + 2 :].split()
            # fields[0] is field 3 (state): utime is field 14, stime field 15.
            out[int(tid)] = (name, (int(fields[11]) + int(fields[12])) / CLK_TCK)
    return out


def machine_ticks() -> tuple[float, float]:
    """(busy, total) CPU seconds of the whole machine since boot, all cores."""
    with open("/proc/stat") as f:
        vals = [int(v) for v in f.readline().split()[1:]]
    idle = vals[3] + (vals[4] if len(vals) > 4 else 0)
    total = sum(vals[:8])
    return (total - idle) / CLK_TCK, total / CLK_TCK


def thread_group(name: str) -> str:
    """Group thread names: Zenoh's numbered workers (``rx-0``, ``tx-1``) by prefix."""
    return _DIGITS.sub("", name).rstrip("-_ ") or name


@dataclass
class Snapshot:
    wall: float
    cpu: dict[str, dict[int, tuple[str, float]]]
    """{process label: {tid: (name, cpu s)}}"""
    machine_busy: float
    machine_total: float


@dataclass
class Watcher:
    """Samples the labelled pids every ``period`` s in a thread: keeps each one's
    highest VmHWM / VmRSS seen and the last CPU reading of each of its threads
    (a thread's CPU time only grows, so the last reading before it exits is
    its total to within one period)."""

    pids: dict[str, int]
    period: float = 0.2
    hwm_kb: dict[str, int] = field(default_factory=dict)
    rss_kb: dict[str, int] = field(default_factory=dict)
    last_cpu: dict[str, dict[int, tuple[str, float]]] = field(default_factory=dict)
    _stop: threading.Event = field(default_factory=threading.Event)
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _thread: threading.Thread | None = None

    def sample(self) -> None:
        with self._lock:
            for label, pid in self.pids.items():
                hwm = status_kb(pid, "VmHWM")
                rss = status_kb(pid, "VmRSS")
                if hwm is not None:
                    self.hwm_kb[label] = max(self.hwm_kb.get(label, 0), hwm)
                if rss is not None:
                    self.rss_kb[label] = max(self.rss_kb.get(label, 0), rss)
                cpu = thread_cpu(pid)
                if cpu:
                    merged = self.last_cpu.setdefault(label, {})
                    merged.update(cpu)

    def snapshot(self) -> Snapshot:
        self.sample()
        busy, total = machine_ticks()
        with self._lock:
            cpu = {k: dict(v) for k, v in self.last_cpu.items()}
        return Snapshot(time.monotonic(), cpu, busy, total)

    def start(self) -> Watcher:
        def loop() -> None:
            while not self._stop.wait(self.period):
                self.sample()

        self._thread = threading.Thread(target=loop, name="procwatch", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)


def cpu_between(a: Snapshot, b: Snapshot) -> dict:
    """CPU seconds each process (and each thread group) used from a to b, and the
    machine's busy seconds in the same window (all cores), so that
    ``others = machine - ours``."""
    per_proc: dict[str, float] = {}
    per_group: dict[str, dict[str, float]] = {}
    for label, threads in b.cpu.items():
        before = a.cpu.get(label, {})
        tot = 0.0
        groups: dict[str, float] = {}
        for tid, (name, sec) in threads.items():
            d = sec - before.get(tid, (name, 0.0))[1]
            tot += d
            g = thread_group(name)
            groups[g] = groups.get(g, 0.0) + d
        per_proc[label] = tot
        per_group[label] = groups
    return {
        "wall_s": b.wall - a.wall,
        "per_process_s": per_proc,
        "per_thread_group_s": per_group,
        "machine_busy_s": b.machine_busy - a.machine_busy,
        "machine_capacity_s": b.machine_total - a.machine_total,
    }
