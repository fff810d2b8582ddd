"""Simulated time and its pacing against the wall clock (``--speed N``).

The emulator advances simulated time ``t_s`` (seconds since the emulated autopilot
booted) in fixed physics steps. Everything it sends — MAVLink ``time_boot_ms`` /
``time_usec``, camera capture stamps, stream schedules, timeouts — is derived from
``t_s``, never from the wall clock. :class:`Pacer` only decides how long the process
waits before computing the next step so that ``t_s`` tracks ``speed`` times the wall
time elapsed since start:

- ``speed == 1``: real time (the default);
- ``speed == N``: N times faster than real time (tests);
- ``speed == 0``: no pacing at all, as fast as the CPU allows (benchmarks).

:func:`wall_deadline_s` and :func:`lag_s` are the pure arithmetic; :class:`Pacer` is the
thin stateful wrapper the loop uses (the caller passes in the wall time, so it stays
testable without sleeping).
"""

from __future__ import annotations

from dataclasses import dataclass


def wall_deadline_s(t_sim_s: float, wall_start_s: float, sim_start_s: float,
                    speed: float) -> float:
    """Wall time at which simulated time ``t_sim_s`` is due (``-inf`` when unpaced)."""
    if speed <= 0.0:
        return float("-inf")
    return wall_start_s + (t_sim_s - sim_start_s) / speed


def lag_s(t_sim_s: float, wall_now_s: float, wall_start_s: float, sim_start_s: float,
          speed: float) -> float:
    """How far simulated time is behind its schedule, in simulated seconds (> 0: late)."""
    if speed <= 0.0:
        return 0.0
    return (wall_now_s - wall_start_s) * speed - (t_sim_s - sim_start_s)


def check_speed(speed: float) -> float:
    """Validate a ``--speed`` value: finite and >= 0 (0 means unpaced)."""
    s = float(speed)
    if not (s >= 0.0 and s < float("inf")):
        raise ValueError(f"--speed {speed!r} must be a finite number >= 0 (0 = unpaced)")
    return s


@dataclass
class Pacer:
    """Keeps simulated time on schedule; re-anchors when it falls far behind.

    ``max_lag_s`` bounds the catch-up: if the process was stalled (suspended, or the CPU
    is too slow for ``speed``) by more than that, the schedule is shifted instead of
    running a burst of steps at full speed. ``late_total_s`` counts the shifted time
    (reported in the status output as lost real-time).
    """

    speed: float
    wall_start_s: float
    sim_start_s: float = 0.0
    max_lag_s: float = 0.05  # sim s: a stalled emulator slips rather than bursts
    late_total_s: float = 0.0

    def __post_init__(self) -> None:
        self.speed = check_speed(self.speed)
        self._wall_origin_s = self.wall_start_s

    def wait_s(self, t_sim_s: float, wall_now_s: float) -> float:
        """Wall seconds to wait before simulating ``t_sim_s`` (0 when due or late)."""
        if self.speed <= 0.0:
            return 0.0
        late = lag_s(t_sim_s, wall_now_s, self.wall_start_s, self.sim_start_s, self.speed)
        if late > self.max_lag_s:
            # re-anchor: forget the lost time instead of bursting to catch up
            shift = late - self.max_lag_s
            self.wall_start_s += shift / self.speed
            self.late_total_s += shift
            late = self.max_lag_s
        return max(0.0, -late / self.speed)

    def real_time_factor(self, t_sim_s: float, wall_now_s: float) -> float:
        """Achieved simulated/wall ratio since start (inf before any wall time passed)."""
        wall = wall_now_s - self._wall_origin_s
        sim = t_sim_s - self.sim_start_s
        if wall <= 0.0:
            return float("inf")
        return sim / wall
