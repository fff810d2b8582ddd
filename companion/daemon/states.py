"""The daemon's engage and failsafe state machine (pure: state + inputs -> decision).

Sequence::

    WAIT_LINK -> WAIT_TARGET -> READY -> PRESTREAM -> ENGAGING -> SERVO
                                                              \\-> FAILSAFE / PASSIVE / DONE

- WAIT_LINK: no autopilot heartbeat or no attitude stream at the checked rate yet.
- WAIT_TARGET: the link is fine; waiting for the whole target in view, the hover-throttle
  measurement, the parameters (GUID_OPTIONS on ArduPilot) and the law's own monitors
  (features valid, Q > sigma I, |delta1| inside the failsafe limit), with the vehicle
  armed in a mode that holds it (ModeKind SAFE / HOLD, or CONTROL with a take-over).
  While an engage waits, every change of the reason is a notice; after
  ``engage_timeout_s`` the engage is given up and the vehicle handed to the safe mode.
- READY: everything holds; waiting for an engage *event* (``--engage``, a MAVLink
  command or an RC-switch edge). The machine starts passive and an engage is only ever
  an event that happened after start, so a restarted daemon never re-engages by itself.
  An engage with the autopilot already in the control mode takes over at once (SERVO)
  if the take-over is allowed, else it is refused and the vehicle handed to the safe
  mode (whoever flew it is about to let go).
- PRESTREAM: safe setpoints (zero rates, hover throttle) stream for ``prestream_s``.
- ENGAGING: the control mode (OFFBOARD / GUIDED_NOGPS) is requested every
  ``mode_retry_s`` until COMMAND_ACK or the heartbeat shows it, for at most
  ``mode_timeout_s``.
- SERVO: the law flies the vehicle.
- FAILSAFE (latched): target lost longer than ``target_lost_max_s``, attitude stream
  stale, link lost, a law fault (NaN), a law monitor (Q > sigma I lost, saturation) or a
  refused mode. No setpoints; the safe mode is requested until the heartbeat shows it.
- PASSIVE: the pilot (or the autopilot) left the control mode while we servoed: stop
  commanding at once, request nothing.
- DONE: a stop was requested (SIGTERM, end of the configured servo time): as FAILSAFE,
  stop commanding and hand over to the safe mode.

From FAILSAFE, PASSIVE and READY-like waits only a *new* engage event starts again.
All times are the autopilot's clock (seconds since its boot).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from enum import Enum

from companion.link.autopilot import ModeKind


class Phase(Enum):
    WAIT_LINK = 0
    WAIT_TARGET = 1
    READY = 2
    PRESTREAM = 3
    ENGAGING = 4
    SERVO = 5
    FAILSAFE = 6
    PASSIVE = 7
    DONE = 8


@dataclass(frozen=True)
class MachineParams:
    prestream_s: float = 1.2  # setpoints before OFFBOARD is asked for
    mode_retry_s: float = 0.5
    mode_timeout_s: float = 5.0
    target_lost_max_s: float = 0.5
    safe_retry_s: float = 0.5
    engage_timeout_s: float = 10.0  # an engage not started by then: hand to the safe mode
    mode_ack_timeout_s: float = 1.0  # no DO_SET_MODE resent while its ACK is awaited

    def __post_init__(self) -> None:
        for k in ("prestream_s", "mode_retry_s", "mode_timeout_s", "target_lost_max_s",
                  "safe_retry_s", "engage_timeout_s", "mode_ack_timeout_s"):
            if not getattr(self, k) > 0.0:
                raise ValueError(f"{k} = {getattr(self, k)} must be > 0")
        if self.prestream_s < 1.0:
            raise ValueError("prestream_s must be >= 1 s (PX4 refuses OFFBOARD before)")


@dataclass(frozen=True)
class Inputs:
    """One evaluation's view of the world (the edge fills it)."""

    t_s: float  # autopilot clock
    link_ok: bool  # heartbeat fresh
    attitude_ok: bool  # attitude stream fresh and at rate
    armed: bool
    mode: ModeKind
    target_age_s: float | None  # age of the last frame with the whole target; None: never
    prereq_ok: bool = True  # hover throttle measured, parameters verified
    prereq_detail: str = ""
    engage_event: bool = False  # an engage signal arrived since the last evaluation
    law_fault: str | None = None  # NaN / law error of this tick
    monitor_trip: str | None = None  # Q > sigma I lost, saturation (failsafe.py)
    stop_request: str | None = None
    takeover: bool = False  # that engage may take over the control mode (config/command)
    mode_name: str = ""  # the autopilot's mode, for messages
    mode_by_ack: bool = False  # the mode was confirmed by COMMAND_ACK (not a heartbeat)
    hold_modes: str = ""  # the modes an engage starts from, for messages
    safe_mode: str = "the safe mode"  # its name, for messages
    unattended: str = ""  # why the mode descends with nobody on the sticks (safemode)


@dataclass(frozen=True)
class Transition:
    t_s: float
    src: Phase
    dst: Phase
    reason: str


@dataclass(frozen=True)
class MachineState:
    phase: Phase = Phase.WAIT_LINK
    since_s: float = 0.0
    engage_pending: bool = False  # an engage event waits for the preconditions
    engage_since_s: float = 0.0  # when the pending engage arrived
    takeover: bool = False  # the pending engage may take over the control mode
    blocked: str = ""  # why the pending engage waits (last notice)
    last_request_s: float | None = None  # last mode request (control or safe)
    cause: str = ""  # why the last FAILSAFE / PASSIVE / DONE
    from_mode: str = ""  # the mode a FAILSAFE hands over from (retried while shown)


@dataclass(frozen=True)
class Decision:
    state: MachineState
    send_setpoint: bool  # stream a setpoint this tick
    run_law: bool  # the setpoint comes from the law (else the safe setpoint)
    init_law: bool  # (re)initialise the law at this tick (first SERVO tick)
    request: str | None  # "control" | "safe" | None: send a mode request now
    transition: Transition | None
    notice: str | None = None  # why a pending engage still waits (when that changes)


def _go(s: MachineState, t: float, dst: Phase, reason: str, **kw: object) -> tuple[
        MachineState, Transition]:
    ns = replace(s, phase=dst, since_s=t, last_request_s=None, **kw)  # type: ignore[arg-type]
    return ns, Transition(t, s.phase, dst, reason)


def _servo_fault(i: Inputs, p: MachineParams) -> str | None:
    if not i.link_ok:
        return "link lost (no autopilot heartbeat)"
    if not i.attitude_ok:
        return "attitude stream stale"
    if i.target_age_s is None or i.target_age_s > p.target_lost_max_s:
        age = "never seen" if i.target_age_s is None else f"{i.target_age_s:.2f} s"
        return f"target lost ({age} > {p.target_lost_max_s} s)"
    if i.law_fault is not None:
        return f"law fault: {i.law_fault}"
    if i.monitor_trip is not None:
        return i.monitor_trip
    return None


def _ready_problem(i: Inputs, p: MachineParams) -> str | None:
    if i.target_age_s is None or i.target_age_s > p.target_lost_max_s:
        age = "never seen" if i.target_age_s is None else f"last seen {i.target_age_s:.1f} s ago"
        return (f"target not in view: {age} (the whole target must be in the image; "
                "bring the vehicle near the desired pose)")
    if not i.armed:
        return "vehicle not armed (arm it and let the autopilot or a controller hold it)"
    if i.mode is ModeKind.OTHER:
        return (f"vehicle in {i.mode_name or 'a mode that does not hold it'}: an engage "
                f"starts only from a mode that holds it ({i.hold_modes or 'safe modes'}, "
                "or the control mode with a take-over)")
    if not i.prereq_ok:
        return i.prereq_detail or "preconditions not met"
    return None


def _head(problem: str) -> str:
    """A problem's kind (its text before the first colon): a notice is repeated when the
    kind changes, not with every figure in its detail."""
    return problem.partition(":")[0]


def _hand_over(s: MachineState, t: float, i: Inputs, why: str) -> Decision:
    """FAILSAFE from a passive phase (engage refused or timed out): the safe mode is
    requested when the vehicle is armed in a mode someone holds it in (not a pilot's)."""
    req = "safe" if i.link_ok and i.armed and i.mode in (ModeKind.CONTROL, ModeKind.HOLD) \
        else None
    s, tr = _go(s, t, Phase.FAILSAFE, why + (f"; handing the vehicle to {i.safe_mode}"
                                            if req else ""),
                engage_pending=False, takeover=False, cause=why, from_mode=i.mode_name)
    return Decision(replace(s, last_request_s=t if req else None), False, False, False, req,
                    tr)


def advance(s: MachineState, i: Inputs, p: MachineParams) -> Decision:
    """One evaluation (call at every setpoint tick)."""
    t = i.t_s
    tr: Transition | None = None
    ph = s.phase
    if i.stop_request is not None and ph not in (Phase.DONE,):
        commanding = ph in (Phase.PRESTREAM, Phase.ENGAGING, Phase.SERVO)
        s, tr = _go(s, t, Phase.DONE, i.stop_request, engage_pending=False,
                    cause=i.stop_request)
        req = "safe" if commanding and i.mode is ModeKind.CONTROL else None
        return Decision(replace(s, last_request_s=t if req else None), False, False, False,
                        req, tr)
    if ph is Phase.DONE:
        # retry the handover only if we started one (we were commanding): a daemon that
        # never commanded leaves the autopilot's mode alone
        req = None
        if i.mode is ModeKind.CONTROL and s.last_request_s is not None and \
                t - s.last_request_s >= p.safe_retry_s:
            req, s = "safe", replace(s, last_request_s=t)
        return Decision(s, False, False, False, req, None)

    # --- the commanding phases: any doubt hands over -------------------------------
    if ph in (Phase.PRESTREAM, Phase.ENGAGING, Phase.SERVO):
        fault = _servo_fault(i, p)
        if ph is Phase.SERVO and i.mode is not ModeKind.CONTROL:
            s, tr = _go(s, t, Phase.PASSIVE, "autopilot left the control mode (pilot "
                        "took over)", engage_pending=False, cause="mode change")
            return Decision(s, False, False, False, None, tr)
        if ph is not Phase.SERVO and not i.armed:
            fault = "vehicle disarmed"
        if fault is not None:
            s, tr = _go(s, t, Phase.FAILSAFE, fault, engage_pending=False, cause=fault)
            return Decision(replace(s, last_request_s=t), False, False, False, "safe", tr)
        if ph is Phase.PRESTREAM:
            if t - s.since_s >= p.prestream_s:
                s, tr = _go(s, t, Phase.ENGAGING, f"pre-streamed {t - s.since_s:.2f} s")
                return Decision(replace(s, last_request_s=t), True, False, False, "control",
                                tr)
            return Decision(s, True, False, False, None, None)
        if ph is Phase.ENGAGING:
            if i.mode is ModeKind.CONTROL:
                by = "COMMAND_ACK" if i.mode_by_ack else "heartbeat"
                s, tr = _go(s, t, Phase.SERVO, f"control mode confirmed by {by}")
                return Decision(s, True, True, True, None, tr)
            if t - s.since_s >= p.mode_timeout_s:
                why = f"control mode refused for {t - s.since_s:.1f} s"
                s, tr = _go(s, t, Phase.FAILSAFE, why, engage_pending=False, cause=why)
                return Decision(replace(s, last_request_s=t), False, False, False, "safe",
                                tr)
            req = None
            if s.last_request_s is None or t - s.last_request_s >= p.mode_retry_s:
                req, s = "control", replace(s, last_request_s=t)
            return Decision(s, True, False, False, req, None)
        return Decision(s, True, True, False, None, None)  # SERVO, all well

    # --- the passive phases -----------------------------------------------------
    if ph is Phase.FAILSAFE:
        req = None
        # the vehicle is still ours to hand over: in the control mode, in the mode we took
        # it from, or in a mode that descends with nobody on the sticks (PX4's own
        # offboard-loss action Position without RC, entered while our link was down)
        held = i.mode is ModeKind.CONTROL or bool(i.unattended) or (
            i.mode is ModeKind.HOLD and bool(s.from_mode) and i.mode_name == s.from_mode)
        if i.link_ok and held and (
                s.last_request_s is None or t - s.last_request_s >= p.safe_retry_s):
            req, s = "safe", replace(s, last_request_s=t)
        if i.engage_event:
            s, tr = _go(s, t, Phase.WAIT_LINK, "new engage after failsafe",
                        engage_pending=True, engage_since_s=t, takeover=i.takeover,
                        blocked="")
        return Decision(s, False, False, False, req, tr)
    if ph is Phase.PASSIVE:
        if i.engage_event:
            s, tr = _go(s, t, Phase.WAIT_LINK, "new engage after the pilot took over",
                        engage_pending=True, engage_since_s=t, takeover=i.takeover,
                        blocked="")
        return Decision(s, False, False, False, None, tr)

    if i.engage_event and not s.engage_pending:
        s = replace(s, engage_pending=True, engage_since_s=t, takeover=i.takeover, blocked="")
    elif i.engage_event:
        s = replace(s, takeover=s.takeover or i.takeover)
    engage = s.engage_pending
    if not (i.link_ok and i.attitude_ok):
        problem: str | None = "no autopilot heartbeat" if not i.link_ok else \
            "attitude stream stale or below its rate"
    else:
        problem = _ready_problem(i, p)
    if engage and problem is not None and t - s.engage_since_s >= p.engage_timeout_s:
        return _hand_over(s, t, i, f"engage timed out after {t - s.engage_since_s:.1f} s "
                          f"(daemon.machine.engage_timeout_s {p.engage_timeout_s:g}): "
                          f"{problem}")
    notice = None
    if engage and problem is not None and _head(problem) != _head(s.blocked):
        s, notice = replace(s, blocked=problem), f"engage waits: {problem}"
    if problem is not None:
        dst = Phase.WAIT_LINK if not (i.link_ok and i.attitude_ok) else Phase.WAIT_TARGET
        if ph is not dst:
            s, tr = _go(s, t, dst, problem)
            notice = None
        return Decision(s, False, False, False, None, tr, notice)
    if ph is not Phase.READY and not engage:
        s, tr = _go(s, t, Phase.READY, "link, target and preconditions hold; waiting for "
                    "an engage")
        return Decision(s, False, False, False, None, tr)
    if engage:
        if i.mode is ModeKind.CONTROL:
            if not s.takeover:  # someone else flies it, and is about to let go
                return _hand_over(s, t, i, f"engage refused: the autopilot is already in "
                                  f"{i.mode_name or 'the control mode'} (another controller "
                                  "or an earlier run flies it) and a take-over is not "
                                  "allowed: set daemon.takeover: true (--takeover) or send "
                                  "the engage command with param1 = 1")
            held_in = i.mode_name or "the control mode"
            s, tr = _go(s, t, Phase.SERVO, f"engage: taking over {held_in} from the "
                        "controller holding it", engage_pending=False,
                        takeover=False, blocked="")
            return Decision(s, True, True, True, None, tr)
        s, tr = _go(s, t, Phase.PRESTREAM, f"engage from {i.mode_name or 'a holding mode'}",
                    engage_pending=False, takeover=False, blocked="")
        return Decision(s, True, False, False, None, tr)
    return Decision(s, False, False, False, None, None)


@dataclass(frozen=True)
class RcSwitch:
    """Engage on an RC switch: an event only on a low -> high edge seen after start (a
    switch already high when the daemon starts never engages it)."""

    threshold_us: int = 1700
    low_seen: bool = False

    def update(self, pwm_us: int) -> tuple[RcSwitch, bool]:
        """``(new state, engage event)`` for one RC_CHANNELS value (0 = no signal)."""
        if pwm_us <= 0:
            return self, False
        if pwm_us < self.threshold_us:
            return replace(self, low_seen=True), False
        if self.low_seen:
            return replace(self, low_seen=False), True
        return self, False
