"""How long the machine kept a process (or thread) under test waiting for a CPU.

A few tests are about the wall clock by nature (a flush budget, the data lost at a
SIGKILL, a connect time-out, start-up). On a loaded machine a runnable task waits on the
run queue while other processes use the cores, so a bound of "requirement" alone fails
for reasons that are the machine's, not the product's. Linux counts that wait per task:
``/proc/PID/task/TID/schedstat`` is ``<ns on a CPU> <ns runnable, waiting for a CPU>
<timeslices>``. A test's bound is then ``requirement + run-queue wait of the tasks on the
critical path during the measured window``: 0 on an idle machine, growing only with the
load actually achieved, never a constant slack.
"""

from __future__ import annotations

import os
import subprocess
import tempfile
from dataclasses import dataclass
from typing import Any


def sched(pid: int, tid: int | None = None) -> tuple[float, float]:
    """(s on a CPU, s waiting on the run queue) of a task so far (``tid`` None: the main
    thread); (0, 0) when it is gone."""
    path = f"/proc/{pid}/schedstat" if tid is None else f"/proc/{pid}/task/{tid}/schedstat"
    try:
        with open(path) as f:
            run_ns, wait_ns, _ = f.read().split()
    except (OSError, ValueError):
        return 0.0, 0.0
    return int(run_ns) * 1e-9, int(wait_ns) * 1e-9


def runq_s(pid: int, tid: int | None = None) -> float:
    """Seconds the task has waited for a CPU so far."""
    return sched(pid, tid)[1]


def threads_runq_s(pid: int) -> float:
    """Run-queue wait summed over a process's live threads."""
    try:
        tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        return 0.0
    return sum(runq_s(pid, t) for t in tids)


def runq_by_thread(pid: int) -> dict[int, float]:
    """Run-queue wait (s) so far of each live thread of ``pid`` (thread id -> s)."""
    try:
        tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        return {}
    return {t: runq_s(pid, t) for t in tids}


def longest_waits_s(before: dict[int, float], after: dict[int, float], n: int) -> float:
    """The run-queue wait between two :func:`runq_by_thread` snapshots of the ``n``
    threads that waited longest, summed."""
    waits = sorted((after[t] - before.get(t, 0.0) for t in after), reverse=True)
    return sum(waits[:n])


@dataclass(frozen=True)
class Timed:
    rc: int
    stdout: str
    wall_s: float  # from spawn to exit
    cpu_s: float  # the main thread's time on a CPU
    runq_s: float  # the main thread's time runnable but not running: the load's share
    # (plus this test thread's own wait while it polled for the exit)


def run_timed(cmd: list[str], timeout_s: float = 60.0, **kw: Any) -> Timed:
    """Run ``cmd`` to its end (stdout+stderr captured) and read its main thread's
    schedstat after it exited, before it is reaped (``waitid(WNOWAIT)``)."""
    import threading
    import time

    with tempfile.TemporaryFile("w+") as out:
        me = threading.get_native_id()
        own0 = runq_s(os.getpid(), me)
        t0 = time.monotonic()
        p = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, text=True, **kw)
        try:
            deadline = t0 + timeout_s
            while True:  # waitid has no time-out: poll without reaping
                r = os.waitid(os.P_PID, p.pid, os.WEXITED | os.WNOHANG | os.WNOWAIT)
                if r is not None and r.si_pid == p.pid:
                    break
                if time.monotonic() > deadline:
                    raise subprocess.TimeoutExpired(cmd, timeout_s)
                time.sleep(0.005)
            wall = time.monotonic() - t0
            cpu, wait = sched(p.pid)
            wait += runq_s(os.getpid(), me) - own0
        finally:
            if p.poll() is None:
                p.kill()
            p.wait()
        out.seek(0)
        return Timed(p.returncode, out.read(), wall, cpu, wait)
