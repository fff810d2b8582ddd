"""Fuzz target: the daemon's receive path, :meth:`MavlinkLink.recv` (pymavlink parsing,
signing, source filter) followed by :meth:`Daemon._handle` and the setpoint tick.

The link is a real :class:`MavlinkLink` on a real UDP socket; cases arrive either over
that socket (``socket=True``) or, for speed, through its connection's ``recv`` (the
same pymavlink parser object, the same ``recv_msg`` / ``recv_match`` path). After every
case the checks of :meth:`DaemonTarget.check` run; a violation raises
:class:`FuzzError` naming the case.
"""

from __future__ import annotations

import math
import random
import socket
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.daemon.config import load_run_config
from companion.daemon.runner import Daemon
from companion.link.autopilot import AutopilotProfile, Flavour
from companion.link.clock import JUMP_CONFIRM, JUMP_TOL_S
from companion.link.mavlink_io import MavlinkLink, Peer
from companion.link.signing import SIGNATURE_REJECTED, write_key
from tests import fuzz_corpus as fc

ROOT = Path(__file__).resolve().parents[1]
CFG = ROOT / "configs" / "daemon" / "emulator_px4.yaml"
T0_S = 100.0  # autopilot time at the start of a run
HOVER_RANGE = (0.05, 0.9)  # companion.link.autopilot.ThrustMap accepts these
MAX_ANGLE = math.pi + 1e-3
WINDOW = 8192  # bytes of input history a genuine packet must come from


class FuzzError(AssertionError):
    pass


@dataclass
class Stats:
    cases: int = 0
    datagrams: int = 0
    bytes: int = 0
    accepted: int = 0  # messages the product let through
    bad_data: int = 0  # BAD_DATA / unknown ids the parser produced (and we counted)
    signature_rejects: int = 0
    recovery_checks: int = 0  # cases after which the daemon was checked to follow again
    recovery_skipped: int = 0  # ... not checked: the parser was still resynchronising

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


class _Feeder:
    """Stands in for the UDP socket read of pymavlink's ``mavudp.recv``."""

    def __init__(self) -> None:
        self.q: deque[bytes] = deque()

    def recv(self, n: int | None = None) -> bytes | str:
        return self.q.popleft() if self.q else ""


class DaemonTarget:
    def __init__(self, tmp: Path, flavour: str = "px4", signed: bool = False,
                 engage: str = "command", hover: str = "measure", use_socket: bool = False,
                 seed: int = 0) -> None:
        self.flavour, self.use_socket = flavour, use_socket
        self.key: bytes | None = None
        ov: dict[str, Any] = {"daemon.tlog": "", "daemon.session_file": "",
                              "daemon.engage": engage, "link.hover_throttle": hover,
                              "link.autopilot": flavour}
        if engage == "rc":
            ov["daemon.engage_rc_channel"] = 8
        if signed:
            kp = tmp / f"fuzz-{flavour}-{seed}.key"
            if kp.exists():
                kp.unlink()
            self.key = write_key(str(kp))
            ov["link.signing_key_file"] = str(kp)
        self.rc = load_run_config(CFG, overrides=ov)
        d = Daemon(self.rc)
        lk = self.rc.link
        self.link = MavlinkLink("udpin:127.0.0.1:0", component_id=lk.component_id,
                                signing_key_file=lk.signing_key_file, signing_link_id=3)
        self.link.peer = Peer(1, 1, Flavour(flavour))
        self.link.conn.mav.srcSystem = 1
        d.link, d.prof = self.link, AutopilotProfile(Flavour(flavour))
        self.d = d
        self.port = self.link.conn.port.getsockname()[1]
        self.feeder = _Feeder()
        if use_socket:
            self.tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        else:
            self.link.conn.recv = self.feeder.recv
        self.bad_seen = self.sig_seen = 0  # what the parser produced (observed)
        mav = self.link.conn.mav
        orig = mav.parse_char

        def observe(c: Any) -> Any:
            m = orig(c)
            if m is not None:
                typ = m.get_type()
                if typ == "BAD_DATA" and str(m.reason).lower().startswith(SIGNATURE_REJECTED):
                    self.sig_seen += 1
                elif typ == "BAD_DATA" or typ.startswith("UNKNOWN_"):
                    self.bad_seen += 1
            return m

        mav.parse_char = observe
        self.sent: list[str] = []
        self.param_sets: list[tuple[str, bool]] = []  # (name, an engage was pending)
        mav.set_send_callback(self._on_send)
        self.templates = fc.autopilot_templates(flavour)
        self.ap = fc.Packer(1, 1, self.key)
        self.others = [fc.Packer(1, 190, self.key), fc.Packer(2, 1, self.key),
                       fc.Packer(1, 1, None), fc.Packer(1, 1, bytes(range(32)))]
        self.start = time.monotonic()
        self.history = bytearray()
        self.stats = Stats()
        self.hb = next(m for m in self.templates if m.get_type() == "HEARTBEAT")
        self.att = next(m for m in self.templates if m.get_type() == "ATTITUDE")

    def _on_send(self, msg: Any, *_: Any) -> None:
        self.link._on_send(msg)
        self.sent.append(msg.get_type())
        if msg.get_type() == "PARAM_SET":  # allowed only for a pending engage (below)
            d = self.d
            self.param_sets.append((msg.param_id.rstrip("\x00"), bool(
                d.ms.engage_pending or d.engage_event or d.engage_flag)))

    def t_ap(self) -> float:
        return T0_S + (time.monotonic() - self.start)

    def close(self) -> None:
        if self.use_socket:
            self.tx.close()
        self.link.close()

    # --- one case ----------------------------------------------------------------------
    def make_case(self, rng: random.Random) -> fc.Case:
        t, loc = self.t_ap(), time.monotonic_ns()
        parts, other = [], b""
        for _ in range(rng.randint(1, 8)):
            m = fc.retime(rng.choice(self.templates), t - rng.uniform(0.0, 0.02), loc)
            if rng.random() < 0.15:
                m = fc.nasty_copy(m, rng)
            pk = self.ap if rng.random() < 0.85 else rng.choice(self.others)
            v1 = rng.random() < 0.12 and m.id < 256
            parts.append(pk.pack(m, v1=v1))
        for _ in range(2):
            other += self.ap.pack(fc.retime(rng.choice(self.templates), t, loc))
        return fc.mutated_case(b"".join(parts), rng, self.key, other)

    def _feed(self, grams: list[bytes]) -> list[Any]:
        """Deliver datagrams, then drain the link as the daemon's loop does."""
        out: list[Any] = []
        for g in grams:
            self.history += g
            self.stats.datagrams += 1
            self.stats.bytes += len(g)
            if self.use_socket:
                if g:
                    self.tx.sendto(g, ("127.0.0.1", self.port))
            else:
                self.feeder.q.append(g)
            while (msg := self.link.recv()) is not None:
                self._genuine(msg)
                out.append(msg)
                self.d._handle(msg, time.monotonic())
        del self.history[:-WINDOW]
        self.stats.accepted += len(out)
        return out

    def _tick(self) -> None:
        d = self.d
        if d.tick_due is not None:
            t_due, d.tick_due = d.tick_due, None
            d._tick(t_due, time.monotonic())

    def run_case(self, case: fc.Case) -> None:
        before = self._snapshot()
        n_bad, n_sig, n_ctr = self.bad_seen, self.sig_seen, self._counted()
        got = self._feed(case.datagrams)
        types = {m.get_type() for m in got if m.get_type() not in ("COMMAND_LONG",
                                                                    "RC_CHANNELS")}
        types |= {m.get_type() for m in got if self._engaging(m)}  # only these may engage
        self._attribute(before, self._snapshot(), types, case)
        self._tick()
        self._check_values(case)
        t_stamp = time.monotonic()
        trailer = self._trailer()
        got_t = self._feed(trailer)
        lag_s = time.monotonic() - t_stamp  # a stall of this process (a loaded machine)
        self._tick()
        self._check_values(case)
        self._check_recovery(trailer, got_t, case, lag_s)
        bad, sig = self.bad_seen - n_bad, self.sig_seen - n_sig
        ctr = self._counted()
        if (ctr[0] - n_ctr[0], ctr[1] - n_ctr[1]) != (bad, sig):
            raise FuzzError(f"bad packets not counted: parser {bad} bad / {sig} signature, "
                            f"counters {self._counted()} vs {n_ctr}: {case}")
        self.stats.bad_data += bad
        self.stats.signature_rejects += sig
        self.stats.cases += 1

    # --- checks ------------------------------------------------------------------------
    def _genuine(self, msg: Any) -> None:
        buf = bytes(msg.get_msgbuf())
        if not fc.packet_valid(buf, self.key) or buf not in self.history:
            raise FuzzError(f"recv returned a packet that is not a valid one of the input: "
                            f"{msg.get_type()} {buf.hex()}")

    def _counted(self) -> tuple[int, int]:
        lk = self.link
        return lk.bad_packets + lk.unknown_messages, lk.signing_counts().rejected

    def _engaging(self, m: Any) -> bool:
        """An engage request by the book: the command to our system (or all) and
        component; an RC value that is a signal on a channel the receiver has."""
        if m.get_type() == "COMMAND_LONG":
            return m.target_system in (0, 1) and m.target_component == fc.DAEMON_COMPID \
                and m.command == fc.ENGAGE_COMMAND
        if m.get_type() == "RC_CHANNELS":
            v = m.chan8_raw
            return 0 < v <= 3000 and m.chancount >= 8
        return False

    def _snapshot(self) -> dict[str, Any]:
        d = self.d
        return {"HEARTBEAT": (d.mode, d.mode_name, d.armed), "hb_t": d.hb_t,
                "engage": d.engage_event, "rc": d.rc_switch,
                "hover": (d.hover_throttle, d.hover), "params": dict(d.params),
                "ATTITUDE": (d.att_rpy, tuple(d.omega.tolist()), len(d.hist),
                             d.hist.newest_t_s), "grid": (d.next_tick, d.tick_due),
                "clock": d.clock.ref, "acks": self.sent.count("COMMAND_ACK")}

    def _attribute(self, a: dict[str, Any], b: dict[str, Any], types: set[str],
                   case: fc.Case) -> None:
        """State may only change through the valid messages of the case."""
        clock = {"ATTITUDE", "TIMESYNC"}  # a confirmed clock jump restarts grid and hb_t
        why = {"HEARTBEAT": {"HEARTBEAT"}, "hb_t": {"HEARTBEAT"} | clock,
               "engage": {"COMMAND_LONG", "RC_CHANNELS"}, "rc": {"RC_CHANNELS"},
               "hover": {"ATTITUDE_TARGET", "PARAM_VALUE"}, "params": {"PARAM_VALUE"},
               "ATTITUDE": {"ATTITUDE"}, "grid": clock, "clock": clock,
               "acks": {"COMMAND_LONG"}}
        for k, causes in why.items():
            if a[k] != b[k] and not types & causes:
                raise FuzzError(f"{k} changed without a valid {sorted(causes)} "
                                f"(accepted {sorted(types)}): {a[k]} -> {b[k]}; {case}")

    def _check_values(self, case: fc.Case) -> None:
        d = self.d
        vals = [*d.att_rpy, *d.omega.tolist(), *d.params.values()]
        if not all(math.isfinite(v) for v in vals):
            raise FuzzError(f"non-finite value kept: rpy {d.att_rpy} omega {d.omega} "
                            f"params {d.params}; {case}")
        if abs(d.att_rpy[0]) > MAX_ANGLE or abs(d.att_rpy[2]) > MAX_ANGLE or \
                abs(d.att_rpy[1]) > math.pi / 2 + 1e-3 or np.abs(d.omega).max() > 100.0:
            raise FuzzError(f"implausible attitude kept: {d.att_rpy} {d.omega}; {case}")
        if d.hover_throttle is not None and not \
                HOVER_RANGE[0] <= d.hover_throttle <= HOVER_RANGE[1]:
            raise FuzzError(f"hover throttle {d.hover_throttle} kept; {case}")
        if len(d.hist) and not np.all(np.isfinite(d.hist.newest())):
            raise FuzzError(f"non-finite attitude in the history; {case}")
        if d.att_times != sorted(d.att_times):
            raise FuzzError(f"attitude times out of order: {d.att_times[:3]}...; {case}")
        c = d.clock
        if c.ref is not None and not (math.isfinite(c.ref.boot_s) and 0.01 < c.rate < 1000):
            raise FuzzError(f"clock map {c}; {case}")
        for s in self.sent:
            if s in ("SET_ATTITUDE_TARGET", "COMMAND_LONG"):
                raise FuzzError(f"the daemon sent {s} while not engaged; {case}")
        # PARAM_SET: only the parameters the law needs (ArduPilot's GUID_OPTIONS), and
        # only once a valid engage request is pending (handover._ensure_params)
        need = {n for n, _ in d.prof.required_params()}
        for name, pending in self.param_sets:
            if name not in need or not pending:
                raise FuzzError(f"the daemon sent PARAM_SET {name} without a pending "
                                f"engage; {case}")

    def _trailer(self) -> list[bytes]:
        """Clean traffic that continues the autopilot's real timeline."""
        t, loc = self.t_ap(), time.monotonic_ns()
        hb = [self.ap.pack(fc.retime(self.hb, t, loc)) for _ in range(2)]
        att = [self.ap.pack(fc.retime(self.att, t + 1e-3 * i, loc))
               for i in range(JUMP_CONFIRM + 2)]  # enough to confirm a jump back to it
        return hb + att

    def _check_recovery(self, trailer: list[bytes], got: list[Any], case: fc.Case,
                        lag_s: float = 0.0) -> None:
        """Once the genuine stream resumes, the daemon follows it again. ``lag_s``: the
        time from stamping the trailer to having handled it; a stall of the test process
        in between delays the samples as link latency would, and the clock map follows
        the delayed samples (so the clock tolerances grow by it)."""
        bufs = {bytes(m.get_msgbuf()) for m in got}
        if trailer[-1] not in bufs or not bufs & set(trailer[:2]):
            self.stats.recovery_skipped += 1  # the parser was still resynchronising:
            return  # counted, and checked after the next case
        self.stats.recovery_checks += 1
        d, now = self.d, time.monotonic()
        t_last = got[-1].time_boot_ms * 1e-3
        hv = d.prof.heartbeat(self.hb.base_mode, self.hb.custom_mode)
        problems = []
        if (d.mode, d.armed) != (hv.kind, hv.armed):
            problems.append(f"mode {d.mode} armed {d.armed}")
        newest = d.hist.newest_t_s
        if newest is None or not t_last - 1e-9 <= newest <= t_last + JUMP_TOL_S + 1e-3:
            problems.append(f"newest attitude {newest} vs {t_last}")
        if abs(d.clock.boot_at(now) - self.t_ap()) > JUMP_TOL_S + 0.05 + lag_s:
            problems.append(f"clock {d.clock.boot_at(now)} vs {self.t_ap()}")
        if d.hb_t is not None and d.hb_t > self.t_ap() + JUMP_TOL_S + 0.05 + lag_s:
            problems.append(f"heartbeat time {d.hb_t} in the future of {self.t_ap()}")
        if d.next_tick is not None and newest is not None and \
                d.next_tick > newest + 2.0 / d.c.rate_hz + 1e-6:
            problems.append(f"next tick {d.next_tick} far after the newest attitude {newest}")
        if problems:
            c = d.clock
            raise FuzzError("did not follow the genuine stream again: " + "; ".join(problems)
                            + f" (clock ref {c.ref} cand {c.cand} x{c.cand_n}, rejected "
                            f"{c.rejected}, resets {c.resets}; accepted "
                            f"{[(m.get_type(), getattr(m, 'time_boot_ms', None)) for m in got]})"
                            f"; {case}")


def run(target: DaemonTarget, n: int, seed: int) -> Stats:
    for i in range(n):
        case = target.make_case(random.Random(f"daemon:{seed}:{i}"))
        try:
            target.run_case(case)
        except FuzzError as exc:
            raise FuzzError(f"case {i}: {exc}") from None
        except Exception as exc:  # any exception escaping the receive path is a finding
            raise FuzzError(f"case {i}: {type(exc).__name__}: {exc}; {case}") from exc
    s = target.stats
    if n and s.recovery_checks == 0:  # a campaign must not pass with every check skipped
        raise FuzzError(f"no recovery check ran in {n} cases ({s.recovery_skipped} skipped)")
    return s
