"""Which safe mode the daemon hands the vehicle to (pure): one that holds altitude by
itself, never one that descends because of the throttle stick.

- ArduPilot: BRAKE when the autopilot has a position estimate (it holds position and
  altitude and ignores the sticks). Without one BRAKE is refused, and ALT_HOLD (like
  LOITER) follows the throttle stick: with no RC, or RC3 low (1000 us, as in SITL),
  LOITER descended at 2.4 m/s. ALT_HOLD is used only with the stick in its dead band
  around mid (``THR_DZ``, RC3_MIN..RC3_MAX), with a warning; otherwise no mode is safe
  and the daemon says so loudly at start.
- PX4: Hold (AUTO_LOITER) needs a position estimate; it ignores the sticks. Without one
  no mode is safe. PX4 switches to ``COM_OBL_RC_ACT`` when our setpoints stop before
  Hold is confirmed: 0 = Position (the default), which without RC descends and lands; a
  value other than 5 (Hold) is a warning at start.

A configured ``link.safe_mode`` is used as given, with the same warnings, except that a
mode following the stick (ALT_HOLD, LOITER, POSCTL) that would descend (or climb) now
gives way to BRAKE / Hold when the autopilot has a position estimate.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from companion.link.autopilot import SAFE_MODES, Flavour

#: PX4 COM_OBL_RC_ACT values (commander's offboard-loss actions)
PX4_OBL_ACTIONS = {0: "Position", 1: "Altitude", 2: "Manual", 3: "Return", 4: "Land",
                   5: "Hold", 6: "Terminate", 7: "Disarm"}
STICK_FOLLOWERS = {Flavour.ARDUPILOT: ("ALT_HOLD", "LOITER"), Flavour.PX4: ("POSCTL", "ALTCTL")}


def unattended_descent(fl: Flavour, mode: str, s: Sensors) -> str:
    """Why ``mode`` descends with nobody on the sticks ("" if it does not): a
    stick-following mode with no RC at all, e.g. PX4's offboard-loss action Position
    (COM_OBL_RC_ACT 0), which without RC descends and lands."""
    if mode in STICK_FOLLOWERS[fl] and s.rc_throttle_us is None:
        return f"{mode} follows the throttle stick and there is no RC: it descends"
    return ""


@dataclass(frozen=True)
class Sensors:
    """What the autopilot tells about itself (None: not known yet)."""

    has_position: bool | None = None  # a position estimate (LOCAL_POSITION_NED / EKF)
    rc_throttle_us: int | None = None  # RC_CHANNELS throttle; None: no RC seen
    params: Mapping[str, float] | None = None


@dataclass(frozen=True)
class SafeChoice:
    mode: str  # the mode requested on a hand-over
    reason: str  # why this one
    safe: bool  # False: no mode holds altitude without the pilot here (said loudly)
    warnings: tuple[str, ...] = ()

    def line(self) -> str:
        head = f"safe mode {self.mode}: {self.reason}" if self.safe else \
            f"NO SAFE MODE: {self.reason}; a hand-over requests {self.mode}"
        return "; ".join((head, *self.warnings))


def _stick(fl: Flavour, s: Sensors) -> tuple[bool, str]:
    """(centred, description) of the throttle stick."""
    if s.rc_throttle_us is None:
        return False, "there is no RC"
    p = s.params or {}
    lo, hi = p.get("RC3_MIN", 1000.0), p.get("RC3_MAX", 2000.0)
    dz = p.get("THR_DZ", 100.0) if fl is Flavour.ARDUPILOT else 0.1 * (hi - lo)
    mid = 0.5 * (lo + hi)
    us = s.rc_throttle_us
    where = "low" if us < mid - dz else "high" if us > mid + dz else "centred"
    return where == "centred", f"the stick is {where} ({us} us)"


def _follows(fl: Flavour, mode: str, s: Sensors) -> str | None:
    """Why ``mode`` would climb or descend because of the stick, or None."""
    if mode not in STICK_FOLLOWERS[fl]:
        return None
    centred, stick = _stick(fl, s)
    if centred:
        return None
    return f"{mode} follows the throttle stick, and {stick}: it would " + \
        ("climb" if "high" in stick else "descend")


def choose(fl: Flavour, configured: str, s: Sensors) -> SafeChoice:
    """The safe mode for the autopilot's sensors now (``configured`` "" = automatic)."""
    warn: list[str] = []
    p = s.params or {}
    if fl is Flavour.PX4:
        obl = p.get("COM_OBL_RC_ACT")
        if obl is not None and round(obl) != 5:
            act = PX4_OBL_ACTIONS.get(round(obl), f"action {obl:g}")
            warn.append(f"COM_OBL_RC_ACT = {obl:g} ({act}): if our setpoints stop before "
                        f"Hold is confirmed PX4 switches to {act}, which without RC "
                        "descends and lands; the daemon sets COM_OBL_RC_ACT = 5 (Hold) "
                        "before it engages")
    no_pos = s.has_position is False
    if configured:
        if configured not in SAFE_MODES[fl]:
            raise ValueError(f"safe mode {configured!r} is not one of {list(SAFE_MODES[fl])}")
        why = _follows(fl, configured, s)
        if why is None and configured in ("BRAKE", "HOLD") and no_pos:
            why = f"{configured} needs a position estimate and the autopilot has none"
        if why is not None and configured in STICK_FOLLOWERS[fl] and not no_pos:
            alt = SAFE_MODES[fl][0]  # BRAKE / Hold: the configured mode would descend
            return SafeChoice(alt, f"link.safe_mode {configured} is not used: {why}; {alt} "
                              "holds position and altitude, ignores the sticks", True,
                              tuple(warn))
        if why is not None:
            return SafeChoice(configured, f"link.safe_mode {configured} configured, but "
                              f"{why}", False, tuple(warn))
        return SafeChoice(configured, "link.safe_mode", True, tuple(warn))
    if fl is Flavour.PX4:
        if no_pos:
            return SafeChoice("HOLD", "Hold needs a position estimate and PX4 has none; "
                              "Position and Altitude follow the sticks", False, tuple(warn))
        return SafeChoice("HOLD", "holds position and altitude, ignores the sticks", True,
                          tuple(warn))
    if not no_pos:
        why = "a position estimate" if s.has_position else "no position estimate seen yet"
        return SafeChoice("BRAKE", f"holds position and altitude, ignores the sticks "
                          f"({why})", True, tuple(warn))
    why = _follows(fl, "ALT_HOLD", s)
    if why is None:
        warn.append("ALT_HOLD follows the throttle stick (centred now) and drifts with "
                    "the wind")
        return SafeChoice("ALT_HOLD", "no position estimate for BRAKE", True, tuple(warn))
    return SafeChoice("BRAKE", f"no position estimate for BRAKE, and {why}", False,
                      tuple(warn))
