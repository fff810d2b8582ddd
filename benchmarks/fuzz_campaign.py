"""The full fuzz campaign (docs/reliability.md, "Fuzzing"): ``--cases`` seeded MAVLink
cases into each receive path (the daemon's MavlinkLink.recv + Daemon._handle + tick; the
emulator's Serve._receive + personality), split over PX4 / ArduPilot, signed / unsigned
and in-process / real-UDP configurations, then ``--streams`` scripted MJPEG streams over
real local HTTP and ``--arrays`` bad image arrays into the camera path. Prints one line
per configuration and a JSON summary; exits 1 at the first failed check (the message
names the configuration, seed and case).

    nice -n 19 .venv/bin/python benchmarks/fuzz_campaign.py --cases 100000

``--engaged N`` adds the engaged target (:mod:`tests.fuzz_engaged`): N seeds x one 3 s
burst each of fuzzed ATTITUDE angles/times, gyro rates, frames, and all three (with
plausible wrong values), and all three without them, into the servoing daemon (real
processes, real time: under the loopback lock). It exits 1 if a check failed, or if no
recovery check ran; skipped checks are counted and printed, and so are the known
hazards (no recovery and no failsafe after plausible wrong values).

    flock /tmp/loopback.lock .venv/bin/python benchmarks/fuzz_campaign.py --only engaged \
        --engaged 3 --json docs/fuzz_engaged_campaign.json
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tests import fuzz_daemon, fuzz_emulator, fuzz_engaged, fuzz_frames  # noqa: E402

# (name, share of --cases, target kwargs)
DAEMON = [("daemon px4 unsigned", 0.25, dict(flavour="px4", engage="command",
                                             hover="measure")),
          ("daemon px4 signed", 0.2, dict(flavour="px4", signed=True, engage="command",
                                          hover="param")),
          ("daemon ardupilot unsigned", 0.25, dict(flavour="ardupilot", engage="rc",
                                                   hover="param")),
          ("daemon ardupilot signed", 0.2, dict(flavour="ardupilot", signed=True,
                                                engage="rc", hover="measure")),
          ("daemon px4 signed udp", 0.1, dict(flavour="px4", signed=True, use_socket=True))]
EMULATOR = [("emulator px4 unsigned", 0.25, dict(flavour="px4")),
            ("emulator px4 signed", 0.2, dict(flavour="px4", signed=True)),
            ("emulator ardupilot unsigned", 0.25, dict(flavour="ardupilot")),
            ("emulator ardupilot signed", 0.2, dict(flavour="ardupilot", signed=True)),
            ("emulator px4 unsigned udp", 0.1, dict(flavour="px4", use_socket=True))]


def _daemon(name: str, n: int, seed: int, kw: dict[str, Any], tmp: Path) -> dict[str, Any]:
    t = fuzz_daemon.DaemonTarget(tmp, seed=seed, **kw)
    try:
        s = fuzz_daemon.run(t, n, seed)
        lk = t.link
        return dict(s.as_dict(), values_dropped=t.d.bad_values,
                    clock_jumps_refused=t.d.clock.rejected, link_bad_packets=lk.bad_packets,
                    link_unknown_messages=lk.unknown_messages,
                    link_rejected_source=lk.rejected_source,
                    signing=lk.signing_counts().as_dict())
    finally:
        t.close()


def _emulator(name: str, n: int, seed: int, kw: dict[str, Any], tmp: Path) -> dict[str, Any]:
    t = fuzz_emulator.EmulatorTarget(tmp, seed=seed, **kw)
    try:
        s = fuzz_emulator.run(t, n, seed)
        c = t.p.counters.as_dict()
        keep = ("packets_in", "bad_packets", "crc_errors", "unknown_messages",
                "wrong_target_system", "wrong_target_component", "setpoints_accepted",
                "rejected_setpoints", "nan_setpoints", "commands", "denied_commands",
                "unknown_commands", "bad_params")
        return dict(s.as_dict(), counters={k: c[k] for k in keep}, mode_changes=len(
            t.p.mode_log), signing=t.serve.signing.counts().as_dict() if t.serve.signing
            else None, sim_s=round(t.emu.t_s, 1))
    finally:
        t.close()


#: (burst, with plausible wrong values): without them the daemon must recover or fail
#: safe; with them a burst it does neither after is a known hazard (reported)
ENGAGED_KINDS = (("attitude", True), ("gyro", True), ("frames", True), ("all", True),
                 ("all", False))


def _engaged(n_seeds: int, seed: int, tmp: Path) -> tuple[dict[str, Any], bool]:
    """The engaged flights; (summary, passed)."""
    tot: dict[str, Any] = {"flights": 0, "run": {}, "skipped": {}, "failures": [],
                           "hazards": [],
                           "attitude_fuzzed": {}, "frames": {}, "delivered": {},
                           "law_inputs_in_bursts": 0, "setpoints": 0, "by_kind": {}}
    for s in range(seed, seed + n_seeds):
        for what, plausible in ENGAGED_KINDS:
            kind = what if plausible else f"{what}-invalid"
            t0 = time.perf_counter()
            r = fuzz_engaged.fly(tmp / f"engaged-{kind}-{s}", s, bursts=((what, 0.5),),
                                 plausible=plausible)
            sm = r.summary()
            tot["flights"] += 1
            for k in ("run", "skipped", "attitude_fuzzed", "frames", "delivered"):
                for name, v in sm[k].items():
                    tot[k][name] = tot[k].get(name, 0) + v
            tot["law_inputs_in_bursts"] += r.law_inputs_in_bursts
            tot["setpoints"] += r.setpoints
            tot["failures"] += [f"{kind} seed {s}: {x}" for x in r.failures]
            tot["hazards"] += [f"{kind} seed {s}: {x}" for x in r.hazards]
            bk = tot["by_kind"].setdefault(kind, {"outcomes": [], "max_err_m": []})
            bk["outcomes"] += r.outcomes
            bk["max_err_m"] += sm["burst_max_err_m"]
            print(f"engaged {kind:12s} seed {s}: {sm['checks_run']:5d} checks, "
                  f"{sm['checks_skipped']} skipped, {sm['failures']} failed, "
                  f"{len(r.hazards)} hazards; "
                  f"{'; '.join(r.outcomes)}  {time.perf_counter() - t0:5.1f} s", flush=True)
    tot["checks_run"] = sum(tot["run"].values())
    tot["checks_skipped"] = sum(tot["skipped"].values())
    ok = not tot["failures"] and tot["run"].get("recovery", 0) > 0
    return tot, ok


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=100_000, help="per receive path")
    ap.add_argument("--streams", type=int, default=300, help="MJPEG streams of 12 parts")
    ap.add_argument("--arrays", type=int, default=10_000, help="bad image arrays")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--only", default="", help="run only configurations containing this")
    ap.add_argument("--json", default="", help="also write the summary here")
    ap.add_argument("--engaged", type=int, default=0,
                    help="seeds of the engaged target (4 real-time flights each)")
    a = ap.parse_args()
    out: dict[str, Any] = {"cases_per_path": a.cases, "seed": a.seed, "runs": {}}
    t_all = time.perf_counter()
    with tempfile.TemporaryDirectory() as td:
        jobs = [(n, sh, kw, _daemon) for n, sh, kw in DAEMON] + \
               [(n, sh, kw, _emulator) for n, sh, kw in EMULATOR]
        for name, share, kw, fn in jobs:
            if a.only not in name:
                continue
            n = max(1, round(a.cases * share))
            t0 = time.perf_counter()
            try:
                with contextlib.redirect_stdout(io.StringIO()):  # the daemon's log lines
                    r = fn(name, n, a.seed, kw, Path(td))
            except AssertionError as exc:
                print(f"FAILED {name} (seed {a.seed}): {exc}", flush=True)
                return 1
            r["wall_s"] = round(time.perf_counter() - t0, 1)
            out["runs"][name] = r
            print(f"{name:30s} {r['cases']:7d} cases {r['datagrams']:8d} datagrams "
                  f"{r['accepted']:8d} accepted {r['bad_data']:7d} bad counted "
                  f"{r['signature_rejects']:7d} signature rejects  {r['wall_s']:6.1f} s"
                  + (f"; recovery checked after {r['recovery_checks']} cases, skipped after "
                     f"{r['recovery_skipped']}" if name.startswith("daemon") else ""),
                  flush=True)
        if a.only in "frames":
            t0 = time.perf_counter()
            try:
                st = fuzz_frames.run_streams(a.streams, a.seed)
                sa = fuzz_frames.run_arrays(a.arrays, a.seed)
            except AssertionError as exc:
                print(f"FAILED frames (seed {a.seed}): {exc}", flush=True)
                return 1
            out["frames"] = {"parts": st.pop("parts"), "streams": dict(sorted(st.items())),
                             "arrays": dict(sorted(sa.items())),
                             "wall_s": round(time.perf_counter() - t0, 1)}
            print(f"{'frames':30s} {out['frames']['parts']:7d} parts over HTTP, "
                  f"{a.arrays} arrays  {out['frames']['wall_s']:6.1f} s", flush=True)
        if a.engaged and a.only in "engaged":
            eng, ok = _engaged(a.engaged, a.seed, Path(td))
            out["engaged"] = eng
            print(f"{'engaged':30s} {eng['flights']} flights: {eng['checks_run']} checks run, "
                  f"{eng['checks_skipped']} skipped, {len(eng['failures'])} failed, "
                  f"{len(eng['hazards'])} known hazards; fuzzed "
                  f"{sum(eng['attitude_fuzzed'].values())} ATTITUDE, "
                  f"{sum(v for k, v in eng['frames'].items() if k != 'genuine')} frames",
                  flush=True)
            if not ok:
                print("FAILED engaged: " + ("; ".join(eng["failures"][:5]) or
                                            "no recovery check ran"), flush=True)
                if a.json:
                    Path(a.json).write_text(json.dumps(out, indent=1), encoding="utf-8")
                return 1
    for path in ("daemon", "emulator"):
        runs = [r for k, r in out["runs"].items() if k.startswith(path)]
        out[f"{path}_cases"] = sum(r["cases"] for r in runs)
    out["wall_s"] = round(time.perf_counter() - t_all, 1)
    print("fuzz campaign OK " + json.dumps({k: out[k] for k in (
        "daemon_cases", "emulator_cases", "wall_s")}), flush=True)
    if "engaged" in out:
        print("engaged " + json.dumps({k: out["engaged"][k] for k in (
            "checks_run", "checks_skipped", "run", "skipped", "hazards")}), flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
