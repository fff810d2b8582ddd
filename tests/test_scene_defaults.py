"""The shipped defaults in the scenes that needed the fix-noise heading gains and the
sped-up observer (issue 11; docs/derivation.md section 10), flown through the daemon's
own tick with the monitors on (:func:`sim_bridge.scenes.fly`) for 60 s. The bound is the
issue's "done when" at 60 s (0.10 m, no failsafe), written before measuring; what the
table measured at 60 s (docs/figures/bench_scenes.txt, seed 0) is 0.008 m for the pad
rows and 0.058 m at 8 m. Each row failed before its fix: the pad rows tripped ``delta1`` /
``q_low`` at 1.5 / 1.8 s with a 1 rad/s observer, the 8 m row was 0.13 m at 60 s with the
heading gain of a 3 m scene.

The -20 % pad row flies twice: with every default (the in-flight hover estimate,
companion/daemon/hover_adapt.py, absorbs the thrust error), and with the estimate and the
sink monitor off, where it is about the law and its own monitors (``delta1``,
``q_low``), which must ride out the sinking start (the sink monitor alone would hand
that case over 0.15 s after the engage: tests/test_sim_one_controller.py)."""

from __future__ import annotations

import pytest

from sim_bridge.scenes import BOUND_60_M, Scene, fly, scenario_dict

PAD_MINUS_20 = Scene("downward 1 m pad, 2 m above, hover -20%", camera="downward",
                     distance_m=2.0, hover_thrust_error=-0.2)
NO_ESTIMATE = {"hover_adapt": {"enabled": False}, "sink": {"enabled": False}}
ROWS = [
    (Scene("downward 1 m pad, 2 m above, hover +20%", camera="downward", distance_m=2.0,
           hover_thrust_error=0.2), {}),
    (PAD_MINUS_20, {}),
    (PAD_MINUS_20, NO_ESTIMATE),
    (Scene("forward 1 m square, set point 8 m", distance_m=8.0), {}),
]


@pytest.mark.parametrize("scene,daemon", ROWS,
                         ids=lambda x: x.name if isinstance(x, Scene) else
                         ("no hover estimate, no sink monitor" if x else "defaults"))
def test_the_shipped_defaults_hold_the_scene_at_60_s(scene: Scene, daemon: dict) -> None:
    d = scenario_dict(scene)
    d["simulation"]["duration_s"] = 60.0
    d.setdefault("daemon", {}).update(daemon)
    r = fly(scene.name, d)
    assert r.failsafe_monitor is None and r.fault is None, (r.failsafe_monitor, r.fault)
    assert r.error_at_m[60.0] is not None and r.error_at_m[60.0] < BOUND_60_M, r.error_at_m
