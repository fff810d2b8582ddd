"""Argument section and entry point of `sim-bridge serve` (owned by the emulator)."""

from __future__ import annotations

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    s = sub.add_parser("serve", help="MAVLink plant emulator (PX4 or ArduPilot flavour)")
    s.add_argument("config", nargs="?", default=None, help="emulator/scenario YAML")
    s.add_argument("--autopilot", choices=["px4", "ardupilot"], default=None)


def run(args: argparse.Namespace) -> int:
    raise SystemExit("sim-bridge serve: not implemented yet")
