"""Argument section and entry point of `sim-bridge serve` (owned by the emulator).

``sim-bridge serve [CONFIG] [--autopilot px4|ardupilot] [--url URL] [--speed N]
[--duration S] [--mjpeg-port P] [--no-camera] [--status FILE] [--truth-log FILE]
[--frames-log FILE] [--tlog FILE] [--signing-key FILE] [--quiet]
[--lockstep [--lockstep-timeout S]]``

With no CONFIG it runs the built-in paper scenario (PX4 flavour on udpout:127.0.0.1:14540,
camera on http://127.0.0.1:8554/stream.mjpg). Options override the config file.
"""

from __future__ import annotations

import argparse
import dataclasses
import os


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    s = sub.add_parser("serve", help="MAVLink plant emulator (PX4 or ArduPilot flavour)",
                       description="MAVLink plant emulator with a synthetic MJPEG camera. "
                       "Stop with Ctrl-C or SIGTERM.")
    s.add_argument("config", nargs="?", default=None,
                   help="scenario YAML (world + autopilot/link/camera/faults/status sections);"
                        " default: the built-in paper scenario")
    s.add_argument("--autopilot", choices=["px4", "ardupilot"], default=None,
                   help="flavour (overrides autopilot.flavour; default px4)")
    s.add_argument("--url", default=None,
                   help="pymavlink connection URL (default px4: udpout:127.0.0.1:14540, "
                        "ardupilot: tcpin:127.0.0.1:5760)")
    s.add_argument("--speed", type=float, default=1.0,
                   help="simulated/wall time ratio (default 1 = real time; 0 = unpaced)")
    s.add_argument("--duration", type=float, default=None,
                   help="stop after this many simulated seconds (default: run until stopped)")
    s.add_argument("--mjpeg-port", type=int, default=None,
                   help="camera HTTP port (0 = any free port; default 8554)")
    s.add_argument("--no-camera", action="store_true", help="run without the camera")
    s.add_argument("--status", default=None, metavar="FILE",
                   help="JSON status file (counters, mode), rewritten every second")
    s.add_argument("--truth-log", default=None, metavar="FILE", help="ground-truth CSV")
    s.add_argument("--frames-log", default=None, metavar="FILE",
                   help="per-frame CSV (seq, capture time, true pose)")
    s.add_argument("--tlog", default=None, metavar="FILE",
                   help="tlog of every byte sent and received")
    s.add_argument("--signing-key", default=None, metavar="FILE",
                   help="MAVLink 2 signing key file (`companion keygen`): sign everything "
                        "sent, reject and count unsigned / badly signed / replayed input")
    s.add_argument("--quiet", action="store_true", help="no READY / STATUS lines on stdout")
    s.add_argument("--lockstep", action="store_true",
                   help="simulated time advances only when the client (`companion run "
                        "--lockstep`) has answered each sync point; --speed then caps it")
    s.add_argument("--lockstep-timeout", type=float, default=10.0, metavar="S",
                   help="wall seconds without an answer before lockstep ends and the "
                        "emulator runs free (default 10)")


def run(args: argparse.Namespace) -> int:
    from sim_bridge.clock import check_speed
    from sim_bridge.emulator_config import load_emulator
    from sim_bridge.world_config import load_world

    speed = check_speed(args.speed)
    if args.duration is not None and not args.duration > 0.0:
        raise ValueError(f"--duration {args.duration} must be > 0")
    if not args.lockstep_timeout > 0.0:
        raise ValueError(f"--lockstep-timeout {args.lockstep_timeout} must be > 0")
    cfg, doc = load_emulator(args.config, args.autopilot)
    world = load_world(doc, source=cfg.source)
    if world.sensing.physics_rate_hz < 1000.0:
        raise ValueError(f"{cfg.source}: sensing.physics_rate_hz: the emulator runs the "
                         f"physics at >= 1000 Hz, got {world.sensing.physics_rate_hz}")
    link = cfg.link
    if args.url:
        from companion.configtools import ConfigError, mavlink_url_problem

        why = mavlink_url_problem(args.url)
        if why:
            raise ConfigError(cfg.source, "--url", why)
        link = dataclasses.replace(link, url=args.url)
    if args.tlog:
        link = dataclasses.replace(link, tlog=args.tlog)
    if args.signing_key:
        from companion.link.signing import load_key

        load_key(args.signing_key, "--signing-key")  # refused now, with the reason
        link = dataclasses.replace(link, signing_key=os.path.abspath(args.signing_key))
    cam = cfg.camera
    if args.no_camera:
        cam = dataclasses.replace(cam, enabled=False)
    if args.mjpeg_port is not None:
        if not 0 <= args.mjpeg_port <= 65535:
            raise ValueError(f"--mjpeg-port {args.mjpeg_port} not in 0..65535")
        cam = dataclasses.replace(cam, mjpeg_port=args.mjpeg_port)
    st = cfg.status
    for opt, key in ((args.status, "path"), (args.truth_log, "truth_log"),
                     (args.frames_log, "frames_log")):
        if opt:
            st = dataclasses.replace(st, **{key: opt})
    cfg = dataclasses.replace(cfg, link=link, camera=cam, status=st)

    from sim_bridge.serve import ServeOptions, serve

    try:
        return serve(world, cfg, ServeOptions(speed=speed, duration_s=args.duration,
                                              quiet=args.quiet, lockstep=args.lockstep,
                                              lockstep_timeout_s=args.lockstep_timeout))
    except OSError as exc:  # port in use, no such device, unwritable log ...
        raise ValueError(f"{cfg.url}: {exc}") from exc
