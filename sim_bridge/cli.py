"""`sim-bridge` command line: thin wrappers over library functions.

Subcommands:
- ``simulate CONFIG --out DIR``: in-process closed loop (no MAVLink), metrics + plots.
- ``basin CONFIG --out DIR``: basin-of-attraction map (the paper's Fig. 2).
- ``sweep CONFIG --out DIR``: hover-thrust offset sweep (convergence, failsafes).
- ``campaign SPEC --out DIR [--scheduler ADDRESS] [--workers N]``: many runs over axes of
  a scenario on dask.distributed, one Parquet row per case (docs/campaign.md).
- ``loopback --out DIR``: the daemon against the emulator, two processes (SITL-style).
- ``serve [CONFIG] [--autopilot px4|ardupilot]``: the MAVLink plant emulator.
- ``sitl-camera [CONFIG] --autopilot ardupilot|px4 --mavlink URL``: the synthetic camera
  rendered from a real SITL's ground truth (docs/sitl.md).
- ``sitl-fly [CONFIG] --autopilot ardupilot|px4 ...``: take off, hand over to the
  daemon, measure by SITL truth, land (docs/sitl.md).
"""

from __future__ import annotations

import argparse
import sys


def _build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sim-bridge", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)

    s = sub.add_parser("simulate", help="in-process closed loop, writes metrics.json and plots")
    s.add_argument("config", help="scenario YAML, e.g. configs/paper.yaml")
    s.add_argument("--out", required=True, help="output directory")
    s.add_argument("--duration", type=float, default=None, help="override duration [s]")
    s.add_argument("--no-plots", action="store_true", help="skip the PNG plots")

    b = sub.add_parser("basin", help="basin-of-attraction map over a grid of initial positions")
    b.add_argument("config", help="scenario YAML, e.g. configs/paper.yaml")
    b.add_argument("--out", required=True, help="output directory")
    b.add_argument("--grid", type=int, default=None,
                   help="grid points per axis (default: the config's basin.grid, else 50)")
    b.add_argument("--duration", type=float, default=None, help="simulated time per run [s]")
    b.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    b.add_argument("--scheduler", default=None, help="a running dask scheduler (campaign)")

    w = sub.add_parser("sweep", help="hover-thrust offset sweep (convergence and failsafes)")
    w.add_argument("config", help="scenario YAML, e.g. configs/realistic.yaml")
    w.add_argument("--out", required=True, help="output directory")
    w.add_argument("--offsets", default="-0.3:0.3:0.05",
                   help="start:stop:step or a comma list of ratios (default %(default)s)")
    w.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    w.add_argument("--scheduler", default=None, help="a running dask scheduler (campaign)")

    c = sub.add_parser("campaign", help="many closed-loop runs over axes of a scenario "
                       "(dask.distributed), one Parquet row per case")
    c.add_argument("spec", help="campaign SPEC YAML (docs/campaign.md)")
    c.add_argument("--out", required=True, help="output directory (resumed if it exists)")
    c.add_argument("--scheduler", default=None,
                   help="a running dask scheduler, e.g. tcp://10.0.0.5:8786 (default: a "
                        "LocalCluster on this machine)")
    c.add_argument("--workers", type=int, default=None,
                   help="LocalCluster worker processes (default: all cores)")

    lb = sub.add_parser("loopback", help="fly `companion run` against `sim-bridge serve` "
                        "(two processes, real MAVLink and MJPEG)")
    lb.add_argument("config", nargs="?", default=None,
                    help="emulator scenario YAML for `sim-bridge serve` (default: built-in)")
    lb.add_argument("--autopilot", choices=["px4", "ardupilot"], default="px4")
    lb.add_argument("--speed", type=float, default=None,
                    help="simulated/real time (default 1; with --lockstep 0 = as fast as "
                         "the CPU allows, N caps it)")
    lb.add_argument("--lockstep", action="store_true",
                    help="the emulator waits for the daemon's answer at each sync point: "
                         "the same flight on an idle or a loaded machine")
    lb.add_argument("--duration", type=float, default=60.0, help="servoing time [s]")
    lb.add_argument("--daemon-config", default=None,
                    help="daemon YAML (default configs/daemon/emulator_<autopilot>.yaml)")
    lb.add_argument("--out", required=True, help="output directory")
    lb.add_argument("--daemon-cpu-quota", type=float, default=None, metavar="CORES",
                    help="hold the daemon to this many cores (a cgroup; needs root), e.g. "
                         "0.25 for a companion board's budget; quota.json says what it used")

    from sim_bridge import serve_cli  # the emulator's own argument section

    serve_cli.add_parser(sub)
    from sim_bridge import sitl_camera

    sitl_camera.add_parser(sub)
    from sim_bridge import sitl_fly

    sitl_fly.add_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    args = _build_parser().parse_args(argv)

    try:
        if args.cmd == "simulate":
            from sim_bridge.simulate import simulate_to_dir

            simulate_to_dir(args.config, args.out, duration_s=args.duration,
                            plots=not args.no_plots)
        elif args.cmd == "basin":
            from sim_bridge.basin import basin_to_dir

            basin_to_dir(args.config, args.out, grid=args.grid, duration_s=args.duration,
                         workers=args.workers, scheduler=args.scheduler)
        elif args.cmd == "sweep":
            from sim_bridge.sweep import sweep_to_dir

            sweep_to_dir(args.config, args.out, args.offsets, workers=args.workers,
                         scheduler=args.scheduler)
        elif args.cmd == "campaign":
            from sim_bridge.campaign import campaign_main

            return campaign_main(args.spec, args.out, args.scheduler, args.workers)
        elif args.cmd == "loopback":
            from sim_bridge.loopback import loopback_main

            speed = args.speed if args.speed is not None else (0.0 if args.lockstep else 1.0)
            return loopback_main(args.out, args.autopilot, speed, args.duration,
                                 args.daemon_config, args.config, lockstep=args.lockstep,
                                 daemon_cpu_quota=args.daemon_cpu_quota)
        elif args.cmd == "serve":
            from sim_bridge import serve_cli

            return serve_cli.run(args)
        elif args.cmd == "sitl-camera":
            from sim_bridge import sitl_camera

            return sitl_camera.run(args)
        elif args.cmd == "sitl-fly":
            from sim_bridge import sitl_fly

            return sitl_fly.run(args)
    except (ValueError, FileNotFoundError) as exc:
        print(f"sim-bridge: error: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:  # a campaign's cluster (campaign, basin, sweep), a quota
        from sim_bridge.campaign import CampaignError
        from sim_bridge.cpu_quota import CpuQuotaError

        if not isinstance(exc, CampaignError | CpuQuotaError):
            raise
        print(f"sim-bridge: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
