"""What the autopilot's own hold loses to a sudden thrust loss, with no daemon: the floor
under the fault matrix's "thrust step -20 % (after convergence)" row (tests/
fault_matrix_rows.py), whose height bound (0.3 m) counts the hold's braking after the
sink monitor's hand-over as well as the daemon's part.

The emulator (configs/emulator/<flavour>_sitl.yaml, in-process, no MAVLink) holds the
vehicle at the row's goal (-3, 0, -3) in its safe mode from boot; the true thrust drops
to ``--scale`` x at ``--at`` s; the figure is the height lost below the onset's height
until ``--at`` + 10 s.

    .venv/bin/python benchmarks/hold_floor.py [--scale 0.8] [--at 26]
"""

from __future__ import annotations

import argparse
import os

from companion.configtools import load_yaml
from sim_bridge.emulator import Emulator
from sim_bridge.emulator_config import load_emulator
from sim_bridge.world_config import load_world

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def hold_height_lost_m(flavour: str, scale: float, at_s: float) -> tuple[str, float]:
    """(the safe mode held in, height lost [m]) after the thrust step."""
    doc = load_yaml(os.path.join(ROOT, "configs", "emulator", f"{flavour}_sitl.yaml"))
    doc["camera"]["calibration"] = os.path.join(ROOT, "configs", "cameras", "sim_640x480.yaml")
    doc["initial"] = {**doc.get("initial", {}), "p_W_m": [-3.0, 0.0, -3.0]}
    doc["faults"] = [{"kind": "thrust_scale", "scale": scale, "start_s": at_s}]
    cfg, whole = load_emulator(doc)
    em = Emulator(load_world(whole), cfg)
    z0, lowest = None, -1e9
    while em.t_s < at_s + 10.0:
        em.step()
        if z0 is None and em.t_s >= at_s:
            z0 = float(em.state.p_W_m[2])
        if z0 is not None:
            lowest = max(lowest, float(em.state.p_W_m[2]))  # NED: down is +z
    assert z0 is not None
    return str(em.personality.mode_name), lowest - z0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", type=float, default=0.8)
    ap.add_argument("--at", type=float, default=26.0)
    a = ap.parse_args()
    for flavour in ("px4", "ardupilot"):
        mode, lost = hold_height_lost_m(flavour, a.scale, a.at)
        print(f"{flavour}: thrust x{a.scale:g} at t={a.at:g} s while in {mode}, no daemon: "
              f"{lost:.3f} m of height lost")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
