"""Mode changes confirmed by COMMAND_ACK first, the heartbeat as the fallback (pure).

- A DO_SET_MODE is not sent again while one for the same mode waits for its ACK (at most
  ``ack_timeout_s``: an autopilot that never acks is retried, and the heartbeat confirms).
- ACCEPTED confirms the mode at once (PX4's 1 Hz heartbeat would confirm it up to 1 s
  later); a heartbeat still showing the mode from before the request within
  ``HEARTBEAT_GRACE_S`` of the ACK is stale (sent before the switch) and ignored.
- TEMPORARILY_REJECTED, DENIED, FAILED, UNSUPPORTED... are reported by name.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

MAV_CMD_DO_SET_MODE = 176
MAV_RESULT_NAMES = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED",
                    4: "FAILED", 5: "IN_PROGRESS", 6: "CANCELLED"}
MAV_RESULT_ACCEPTED, MAV_RESULT_IN_PROGRESS = 0, 5
HEARTBEAT_GRACE_S = 1.5  # > one PX4 / ArduPilot heartbeat period (1 Hz)


def result_name(result: int) -> str:
    return MAV_RESULT_NAMES.get(int(result), f"result {result}")


@dataclass(frozen=True)
class ModeRequests:
    pending: str | None = None  # mode requested, no ACK yet
    sent_s: float = -math.inf
    before: str = ""  # the mode shown when it was requested
    acked: str | None = None  # accepted by ACK, not yet shown by a heartbeat
    acked_s: float = -math.inf
    acks: int = 0  # ACKs received for DO_SET_MODE (a sign the autopilot acks at all)

    def may_send(self, name: str, t_s: float, ack_timeout_s: float) -> bool:
        """False while a request for ``name`` waits for its ACK."""
        return not (self.pending == name and t_s - self.sent_s < ack_timeout_s)

    def sent(self, name: str, t_s: float, current_mode: str) -> ModeRequests:
        before = self.before if self.pending == name else current_mode
        return replace(self, pending=name, sent_s=t_s, before=before)

    def on_ack(self, result: int, t_s: float) -> tuple[ModeRequests, str | None, str | None]:
        """``(state, mode accepted, refusal text)`` for a DO_SET_MODE COMMAND_ACK."""
        if self.pending is None:
            return replace(self, acks=self.acks + 1), None, None
        name = self.pending
        if result == MAV_RESULT_IN_PROGRESS:
            return self, None, None
        if result == MAV_RESULT_ACCEPTED:
            return replace(self, pending=None, acked=name, acked_s=t_s,
                           acks=self.acks + 1), name, None
        return replace(self, pending=None, acks=self.acks + 1), None, \
            f"autopilot refused {name}: {result_name(result)}"

    def heartbeat(self, mode_name: str, t_s: float) -> tuple[ModeRequests, bool]:
        """``(state, use)``: ``use`` False for a stale heartbeat after an ACK."""
        if self.acked is None:
            return self, True
        if mode_name == self.acked:
            return replace(self, acked=None), True
        if mode_name == self.before and t_s - self.acked_s < HEARTBEAT_GRACE_S:
            return self, False
        return replace(self, acked=None), True
