"""A CPU quota for one process, the way a companion board's budget is set (edge: cgroup
files). ``CpuQuota.create(0.25)`` makes a cgroup allowed a quarter of one core (CFS
bandwidth: 25 ms per 100 ms period) and ``add(pid)`` moves a process (all its threads)
into it; ``stats()`` reads its CPU time and how often the quota throttled it.

cgroup v2 (``cpu.max``) where the unified hierarchy has the cpu controller, else cgroup v1
(``cpu.cfs_quota_us`` / ``cpu.cfs_period_us``). Needs root (or a
delegated cgroup); anything else is a :class:`CpuQuotaError` naming the file.
"""

from __future__ import annotations

import contextlib
import os
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path("/sys/fs/cgroup")
PERIOD_US = 100_000


class CpuQuotaError(RuntimeError):
    """No cgroup could be made or written: one line naming the file and the reason."""


@dataclass(frozen=True)
class QuotaStats:
    cpu_s: float | None  # CPU time of its processes (None: v1 without cpuacct beside cpu)
    periods: int  # CFS periods in which it ran
    throttled_periods: int  # ... in which the quota stopped it
    throttled_s: float  # time it spent stopped by the quota


@dataclass(frozen=True)
class CpuQuota:
    path: Path
    version: int  # 1 or 2
    fraction: float  # of one core

    @classmethod
    def create(cls, fraction: float, name: str | None = None) -> CpuQuota:
        if not 0.01 <= fraction <= (os.cpu_count() or 1):
            raise ValueError(f"CPU quota {fraction!r}: want 0.01 .. {os.cpu_count()} cores")
        name = name or f"ibvs-quota-{os.getpid()}-{time.monotonic_ns()}"
        quota_us = round(fraction * PERIOD_US)
        v2 = "cpu" in _read(ROOT / "cgroup.controllers", "").split()
        path = ROOT / name if v2 else ROOT / "cpu" / name
        try:
            path.mkdir()
            if v2:
                (path / "cpu.max").write_text(f"{quota_us} {PERIOD_US}")
            else:
                (path / "cpu.cfs_period_us").write_text(str(PERIOD_US))
                (path / "cpu.cfs_quota_us").write_text(str(quota_us))
        except OSError as exc:
            raise CpuQuotaError(f"cannot make the CPU quota cgroup {path}: "
                                f"{exc.strerror or exc} (needs root or a delegated cgroup)"
                                ) from None
        return cls(path, 2 if v2 else 1, fraction)

    def add(self, pid: int) -> None:
        try:
            (self.path / "cgroup.procs").write_text(str(pid))
        except OSError as exc:
            raise CpuQuotaError(f"cannot move process {pid} into {self.path}: "
                                f"{exc.strerror or exc}") from None

    def stats(self) -> QuotaStats:
        stat = dict(line.split() for line in _read(self.path / "cpu.stat", "").splitlines()
                    if len(line.split()) == 2)
        if self.version == 2:
            cpu_s = int(stat.get("usage_usec", 0)) * 1e-6
            thr_s = int(stat.get("throttled_usec", 0)) * 1e-6
        else:
            acct = _read(self.path / "cpuacct.usage", "")  # where cpu,cpuacct are co-mounted
            cpu_s = int(acct) * 1e-9 if acct.isdigit() else None
            thr_s = int(stat.get("throttled_time", 0)) * 1e-9
        return QuotaStats(cpu_s, int(stat.get("nr_periods", 0)),
                          int(stat.get("nr_throttled", 0)), thr_s)

    def close(self) -> None:
        """Move what is left to the parent cgroup and remove this one."""
        procs = _read(self.path / "cgroup.procs", "").split()
        for pid in procs:
            with contextlib.suppress(OSError):
                (self.path.parent / "cgroup.procs").write_text(pid)
        with contextlib.suppress(OSError):
            self.path.rmdir()


def _read(path: Path, default: str) -> str:
    try:
        return path.read_text().strip()
    except OSError:
        return default
