"""Fuzz target: the emulator's receive path, ``sim_bridge.serve.Serve._receive`` (its
``_Link.read``: the socket read, pymavlink ``parse_buffer``, the signature filter; then
``Emulator.handle`` -> the personality), with physics steps between cases.

A real :class:`Serve` on a real UDP socket (``udpin``); cases arrive over that socket
(``socket=True``) or through its connection's ``recv`` (same parser object, same code
after it). The checks after every case: every message the personality got is a valid
packet of the input; the state a command can change (mode, arming, setpoint, stream,
parameters) changed only with a valid message that may change it; counters account for
every BAD_DATA the parser produced; no non-finite value is kept, nor used out of range; the
plant stays finite.
"""

from __future__ import annotations

import dataclasses
import math
import random
import socket
import time
from pathlib import Path
from typing import Any

import numpy as np

from companion.link.signing import SIGNATURE_REJECTED, write_key
from sim_bridge.emulator_config import load_emulator
from sim_bridge.personality.common import quat_usable
from sim_bridge.serve import Serve, ServeOptions
from sim_bridge.world_config import load_world
from tests import fuzz_corpus as fc
from tests.fuzz_daemon import WINDOW, FuzzError, Stats, _Feeder

COMMANDS = {"COMMAND_LONG", "COMMAND_INT", "SET_MODE"}
CAUSES = {"mode": COMMANDS, "setpoint": {"SET_ATTITUDE_TARGET"} | COMMANDS,
          "params": {"PARAM_SET"}, "streams": COMMANDS | {"REQUEST_DATA_STREAM"},
          "gcs": {"HEARTBEAT"}}


class EmulatorTarget:
    def __init__(self, tmp: Path, flavour: str = "px4", signed: bool = False,
                 use_socket: bool = False, seed: int = 0) -> None:
        self.flavour, self.use_socket = flavour, use_socket
        cfg, doc = load_emulator(None, flavour)
        self.key: bytes | None = None
        link = dataclasses.replace(cfg.link, url="udpin:127.0.0.1:0", tlog="")
        if signed:
            kp = tmp / f"fuzz-emu-{flavour}-{seed}.key"
            if kp.exists():
                kp.unlink()
            self.key = write_key(str(kp))
            link = dataclasses.replace(link, signing_key=str(kp))
        cfg = dataclasses.replace(cfg, link=link,
                                  camera=dataclasses.replace(cfg.camera, enabled=False))
        self.serve = Serve(load_world(doc), cfg, ServeOptions(speed=0.0, quiet=True))
        self.emu, self.p = self.serve.emu, self.serve.emu.personality
        conn = self.serve.link.conn
        self.port = conn.port.getsockname()[1]
        self.feeder = _Feeder()
        if use_socket:
            self.tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        else:
            conn.recv = self.feeder.recv
        self.parsed: list[Any] = []
        orig_parse = conn.mav.parse_buffer

        def observe(data: Any) -> Any:
            msgs = orig_parse(data)
            self.parsed.extend(msgs or [])
            return msgs

        conn.mav.parse_buffer = observe
        self.handled: list[Any] = []
        orig_handle = self.emu.handle

        def handle(msg: Any) -> Any:
            self.handled.append(msg)
            return orig_handle(msg)

        self.emu.handle = handle  # type: ignore[method-assign]
        self.templates = fc.daemon_templates(flavour)
        self.gcs = fc.Packer(1, 191, self.key, link_id=4)
        self.others = [fc.Packer(1, 191, None), fc.Packer(7, 191, self.key, link_id=4),
                       fc.Packer(1, 191, bytes(range(32)), link_id=4)]
        self.history = bytearray()
        self.stats = Stats()
        self.steps_per_case = 3

    def close(self) -> None:
        if self.use_socket:
            self.tx.close()
        self.serve.close()

    # --- one case ----------------------------------------------------------------------
    def make_case(self, rng: random.Random) -> fc.Case:
        t = self.emu.t_s
        parts, other = [], b""
        for _ in range(rng.randint(1, 8)):
            m = fc.retime(rng.choice(self.templates), t, 0)
            if rng.random() < 0.2:
                m = fc.nasty_copy(m, rng)
            pk = self.gcs if rng.random() < 0.85 else rng.choice(self.others)
            parts.append(pk.pack(m, v1=rng.random() < 0.12 and m.id < 256))
        for _ in range(2):
            other += self.gcs.pack(rng.choice(self.templates))
        return fc.mutated_case(b"".join(parts), rng, self.key, other)

    def _feed(self, grams: list[bytes]) -> None:
        for g in grams:
            self.history += g
            self.stats.datagrams += 1
            self.stats.bytes += len(g)
            if self.use_socket:
                if g:
                    self.tx.sendto(g, ("127.0.0.1", self.port))
            else:
                self.feeder.q.append(g)
        self.serve._receive()
        if self.use_socket:  # anything the kernel had not handed over yet
            self.serve._receive()
        del self.history[:-WINDOW]

    def run_case(self, case: fc.Case) -> None:
        for _ in range(self.steps_per_case):
            self.serve._send(self.emu.step())
        self.parsed.clear()
        self.handled.clear()
        c0 = self._counts()
        before = self._snapshot()
        self._feed(case.datagrams)
        types = set()
        for m in self.handled:
            typ = m.get_type()
            if typ == "BAD_DATA" or typ.startswith("UNKNOWN_"):
                continue
            buf = bytes(m.get_msgbuf())
            if not fc.packet_valid(buf, self.key) or buf not in self.history:
                raise FuzzError(f"the personality got a packet that is not a valid one of "
                                f"the input: {typ} {buf.hex()}; {case}")
            types.add(typ)
        self.stats.accepted += sum(1 for m in self.handled if m.get_type() != "BAD_DATA")
        after = self._snapshot()
        for k, causes in CAUSES.items():
            if before[k] != after[k] and not types & causes:
                raise FuzzError(f"{k} changed without a valid {sorted(causes)} (got "
                                f"{sorted(types)}): {before[k]} -> {after[k]}; {case}")
        self._check_counts(c0, case)
        self._check_values(case)
        self.stats.cases += 1

    # --- checks ------------------------------------------------------------------------
    def _counts(self) -> tuple[int, int]:
        c = self.p.counters
        sig = self.serve.signing.counts().rejected if self.serve.signing else 0
        return c.bad_packets + c.crc_errors + c.unknown_messages, sig

    def _check_counts(self, c0: tuple[int, int], case: fc.Case) -> None:
        sig = sum(1 for m in self.parsed if m.get_type() == "BAD_DATA"
                  and str(m.reason).lower().startswith(SIGNATURE_REJECTED))
        bad = sum(1 for m in self.parsed if m.get_type().startswith("UNKNOWN_")
                  or m.get_type() == "BAD_DATA") - sig
        c1 = self._counts()
        if (c1[0] - c0[0], c1[1] - c0[1]) != (bad, sig):
            raise FuzzError(f"bad packets not counted: parser {bad} bad, {sig} signature; "
                            f"counters {c0} -> {c1}; {case}")
        self.stats.bad_data += bad
        self.stats.signature_rejects += sig

    def _snapshot(self) -> dict[str, Any]:
        p = self.p
        mode = (p.mode_name, p.armed)
        sp = (repr(getattr(p, "sp", None)), getattr(p, "last_sp_s", None),
              getattr(p, "stream_start_s", None), getattr(p, "timed_out", None),
              p.counters.setpoints_accepted)
        params = tuple((n, p.params[n]) for n in p.params._names)
        return {"mode": mode, "setpoint": sp, "params": params,
                "streams": tuple(sorted(p.streams.interval_s.items())),
                "gcs": p.gcs_seen}

    def _check_values(self, case: fc.Case) -> None:
        p, e = self.p, self.emu
        sp = getattr(p, "sp", None)
        if sp is not None:
            vals = [*sp.omega_B_rad_s, *(x for x in (sp.throttle, sp.climb_rate_m_s)
                                         if x is not None)]
            if not all(math.isfinite(v) for v in vals) or \
                    max(abs(v) for v in sp.omega_B_rad_s) > p.max_rate_rad_s or \
                    (sp.throttle is not None and not 0.0 <= sp.throttle <= 1.0) or \
                    (sp.q_sp_wxyz is not None and not quat_usable(sp.q_sp_wxyz)):
                raise FuzzError(f"unusable setpoint kept: {sp}; {case}")
        for name in p.params._names:
            # any finite value is stored, as the firmware does; the value in use is in range
            prm, used = p.params._p[name], p.params[name]
            in_range = prm.lo <= prm.value <= prm.hi
            if not (math.isfinite(prm.value) and prm.lo <= used <= prm.hi) or \
                    (p.params.strict and not in_range):
                raise FuzzError(f"parameter {name} = {prm.value} kept; {case}")
        for mid, iv in p.streams.interval_s.items():
            if not (math.isfinite(iv) and iv > 0.0):
                raise FuzzError(f"stream {mid} interval {iv} kept; {case}")
        s = e.state
        if not (np.all(np.isfinite(s.p_W_m)) and np.all(np.isfinite(s.v_W_m_s))
                and np.all(np.isfinite(s.R_WB)) and np.all(np.isfinite(s.omega_B_rad_s))
                and math.isfinite(e.throttle) and np.all(np.isfinite(e.omega_sp))):
            raise FuzzError(f"plant state not finite at t={e.t_s}; {case}")


def run(target: EmulatorTarget, n: int, seed: int) -> Stats:
    for i in range(n):
        case = target.make_case(random.Random(f"emulator:{seed}:{i}"))
        try:
            target.run_case(case)
        except FuzzError as exc:
            raise FuzzError(f"case {i}: {exc}") from None
        except Exception as exc:
            raise FuzzError(f"case {i}: {type(exc).__name__}: {exc}; {case}") from exc
    return target.stats


def settle(target: EmulatorTarget, seconds: float = 0.05) -> None:
    """A few physics steps (e.g. before the first case)."""
    t_end = target.emu.t_s + seconds
    while target.emu.t_s < t_end:
        target.serve._send(target.emu.step())
    time.sleep(0)
