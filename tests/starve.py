"""CPU starvation of a process, as a loaded board imposes it: SIGSTOP for ``stop_s`` of
every ``period_s`` of wall time, SIGCONT between (the fault matrix's loaded-board row).

Why stops and not a busy process pinned to the daemon's core: the Linux scheduler credits
a mostly-sleeping process on wake-up, so beside busy loops the daemon loses only a few ms
per wake-up, how many depends on the kernel's settings and on whatever else the (shared,
2-core) machine runs, and the busy loops would also slow the emulator, which plays the
autopilot and the camera (other hardware on a vehicle). A stop reproduces what a loaded
board does to the daemon at its worst (another process's burst of work, an SD-card write
stall, thermal throttling): the daemon gets no CPU for a set time, the world goes on;
the same stalls on an idle or a loaded test machine, and only the daemon is affected.
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from typing import Any

from tests.fault_matrix_rows import Starve


class Starver:
    """SIGSTOP the daemon for ``stop_s`` of every ``period_s`` (wall) until released;
    counts the stalls and the time stopped. Never leaves the process stopped."""

    def __init__(self, proc: subprocess.Popen[str], s: Starve) -> None:
        self.proc, self.s = proc, s
        self.stalls, self.stopped_s = 0, 0.0
        self.t0 = time.monotonic()
        self.span_s = 0.0
        self._quit = threading.Event()
        self._th = threading.Thread(target=self._run, daemon=True)
        self._th.start()

    def _signal(self, sig: int) -> bool:
        try:
            os.kill(self.proc.pid, sig)
            return True
        except ProcessLookupError:
            return False

    def _run(self) -> None:
        while not self._quit.is_set() and self.proc.poll() is None:
            if self._quit.wait(self.s.period_s - self.s.stop_s):
                break
            t = time.monotonic()
            if not self._signal(signal.SIGSTOP):
                break
            try:
                self._quit.wait(self.s.stop_s)
            finally:
                self._signal(signal.SIGCONT)
            self.stalls += 1
            self.stopped_s += time.monotonic() - t

    def release(self) -> None:
        self._quit.set()
        self._th.join(2.0)
        self._signal(signal.SIGCONT)
        self.span_s = time.monotonic() - self.t0

    def figures(self) -> dict[str, Any]:
        return {"stalls": self.stalls, "stopped_s": round(self.stopped_s, 2),
                "span_s": round(self.span_s, 2)}
