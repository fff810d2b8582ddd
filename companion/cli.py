"""`companion run | teach | doctor | latency | tune | analyze | replay | keygen`: parse
the command line and call one library function."""

from __future__ import annotations

import os

# Small matrices only: BLAS worker threads would spin against the control loop (a 3x3
# dot took ~0.2 ms on a loaded 2-core board). Set before numpy is first imported.
for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
from typing import Any  # noqa: E402

from companion.configtools import ConfigError, parse_overrides  # noqa: E402


def _overrides(pairs: list[str]) -> dict[str, Any]:
    try:
        return parse_overrides(pairs)
    except ValueError as exc:
        raise SystemExit(f"companion: error: --set wants key=value, got {str(exc)!r}") \
            from None


def _config_args(p: argparse.ArgumentParser) -> None:
    """The daemon's config and its overrides, for the commands that read it as
    `companion run` does (doctor, latency)."""
    p.add_argument("config", help="the daemon's YAML (as for companion run)")
    p.add_argument("--mavlink", metavar="URL", help="override link.url")
    p.add_argument("--camera", metavar="SOURCE", help="override camera.source")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key, as for companion run")


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="companion", description="Vision-based IBVS offboard "
                                 "controller for PX4 / ArduPilot companion computers.")
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run the daemon: camera + MAVLink in, rate/thrust "
                       "setpoints out")
    r.add_argument("config", help="YAML with controller/link/camera/vision/daemon sections")
    r.add_argument("--mavlink", metavar="URL", help="override link.url (udpin:, udpout:, "
                   "tcp:, serial device)")
    r.add_argument("--camera", metavar="SOURCE", help="override camera.source (index, "
                   "path, file or URL)")
    r.add_argument("--engage", action="store_true", help="engage as soon as the "
                   "pre-conditions hold (else wait for the configured engage signal)")
    r.add_argument("--tlog", metavar="FILE", help="override daemon.tlog")
    r.add_argument("--out", metavar="DIR", help="directory of relative daemon.tlog / "
                   "daemon.session_file paths (created; default: the config file's)")
    r.add_argument("--takeover", action="store_true", help="an engage may take over the "
                   "control mode (OFFBOARD / GUIDED_NOGPS) from another controller "
                   "(daemon.takeover)")
    r.add_argument("--desired", metavar="FILE", help="desired image from `companion teach`")
    r.add_argument("--duration", type=float, default=0.0, metavar="S",
                   help="stop (hand over to the safe mode) after S s of servoing, "
                   "autopilot clock")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key, e.g. gains.k1=0.3, link.connect_timeout_s=3")
    r.add_argument("--lockstep", action="store_true", help="simulation only: share "
                   "simulated time with `sim-bridge serve --lockstep` (the simulator waits "
                   "for each answer); refused without a lockstep simulator")
    t = sub.add_parser("teach", help="record the desired image b* at the current pose")
    t.add_argument("config")
    t.add_argument("--out", required=True, metavar="FILE")
    t.add_argument("--mavlink", metavar="URL")
    t.add_argument("--camera", metavar="SOURCE")
    t.add_argument("--frames", type=int, default=30, help="frames to average (default 30)")
    tu = sub.add_parser("tune", help="design the scene-normalised gains for CONFIG's "
                        "desired image, check them in simulation (latency, jitter, drag, "
                        "thrust error, noise, wind), print the margins, write a config")
    tu.add_argument("config")
    tu.add_argument("--out", required=True, metavar="FILE")
    tu.add_argument("--duration", type=float, default=120.0, metavar="S",
                    help="seconds flown per check (default 120: the bounds at 60 and 120 s)")
    tu.add_argument("--jobs", type=int, default=1, help="checks flown in parallel")
    d = sub.add_parser("doctor", help="read-only preflight: link, streams, parameters, "
                       "hover, camera, calibration, target, clock, CPU, disk; a PASS / WARN "
                       "/ FAIL table, exit 1 on a FAIL")
    _config_args(d)
    d.add_argument("--timeout", type=float, default=10.0, metavar="S",
                   help="the most the measurements take, after the link and the camera "
                   "are open (default 10; it ends early once every check has its answer)")
    d.add_argument("--json", default="", metavar="FILE", help="write the checks and the "
                   "measured facts as JSON")
    d.add_argument("--out", metavar="DIR", help="the DIR companion run --out is given (where a "
                   "relative daemon.tlog goes, for the disk check); not created")
    la = sub.add_parser("latency", help="measure the camera's latency on the bench: turn "
                        "the vehicle by hand (props off) with the target in view; prints "
                        "camera.latency_s (read-only)")
    _config_args(la)
    la.add_argument("--duration", type=float, default=20.0, metavar="S",
                    help="seconds recorded (default 20)")
    k = sub.add_parser("keygen", help="create a MAVLink 2 signing key file (32 random "
                       "bytes as hex, mode 0600) for link.signing_key_file / --signing-key")
    k.add_argument("file")
    k.add_argument("--force", action="store_true", help="replace an existing key file")
    from companion.logs import analyze_cli

    analyze_cli.add_parser(sub)
    from companion.logs import replay_cli

    replay_cli.add_parser(sub)
    return ap


def _keygen(path: str, force: bool) -> int:
    from companion.link.signing import key_fingerprint, write_key

    try:
        key = write_key(path, force=force)
    except ConfigError as exc:
        print(f"companion: error: {exc}", file=sys.stderr)
        return 2
    print(f"companion: wrote a {len(key)}-byte MAVLink signing key to {path} (mode 0600, "
          f"fingerprint {key_fingerprint(key)})")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.cmd == "analyze":
        from companion.logs import analyze_cli

        return analyze_cli.run(args)
    if args.cmd == "replay":
        from companion.logs import replay_cli

        return replay_cli.run(args, _overrides(args.set))
    if args.cmd == "keygen":
        return _keygen(args.file, args.force)
    if args.cmd == "tune":
        from sim_bridge.tune import main_tune

        try:
            return main_tune(args.config, args.out, args.duration, args.jobs)
        except ConfigError as exc:
            print(f"companion: error: {exc}", file=sys.stderr)
            return 2
    from dataclasses import replace

    from companion.daemon.config import check_sources, load_run_config

    try:
        ov = _overrides(args.set) if args.cmd in ("run", "doctor", "latency") else {}
        if args.cmd == "run" and args.desired:
            from companion.daemon.teach import load_desired

            ov.update(load_desired(args.desired))
        out_dir = getattr(args, "out", None) if args.cmd in ("run", "doctor") else None
        if out_dir and args.cmd == "run":
            try:
                os.makedirs(out_dir, exist_ok=True)
            except OSError as exc:
                raise ConfigError(args.config, "--out", f"cannot create {out_dir!r}: "
                                  f"{exc.strerror}") from None
        if args.cmd == "run" and args.takeover:
            ov["daemon.takeover"] = True
        rc = load_run_config(args.config, mavlink=args.mavlink, camera=args.camera,
                             overrides=ov, out_dir=out_dir)
        check_sources(rc, mavlink=bool(args.mavlink), camera=bool(args.camera))
        if args.cmd == "doctor" and not (0.0 < args.timeout <= 3600.0):
            raise ConfigError(args.config, "--timeout", f"must be in (0, 3600] s, got "
                              f"{args.timeout:g}")
        if args.cmd == "latency" and not (5.0 <= args.duration <= 600.0):
            raise ConfigError(args.config, "--duration", f"must be in [5, 600] s, got "
                              f"{args.duration:g}")
    except ConfigError as exc:
        print(f"companion: error: {exc}", file=sys.stderr)
        return 2
    if args.cmd == "run":
        from companion.daemon.runner import run_daemon

        if args.tlog is not None:
            rc = replace(rc, daemon=replace(rc.daemon, tlog=args.tlog))
        return run_daemon(rc, engage=args.engage, duration_s=args.duration,
                          lockstep=args.lockstep)
    if args.cmd == "doctor":
        from companion.doctor.report import run_doctor

        return run_doctor(rc, args.timeout, args.json)
    if args.cmd == "latency":
        from companion.daemon.latency_run import run_latency

        return run_latency(rc, args.duration)
    from companion.daemon.teach import teach

    return teach(rc, args.out, args.frames)


if __name__ == "__main__":
    sys.exit(main())
