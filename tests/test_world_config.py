"""World-section loader: paper defaults, validation errors naming file/key/reason."""

from __future__ import annotations

import copy
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from sim_bridge import world_config
from sim_bridge.plant import VehicleParams
from sim_bridge.wind import WindParams
from sim_bridge.world_config import (
    COPLANAR_TOL_M,
    SensingParams,
    TargetGeometry,
    WorldConfigError,
    load_world,
)

PAPER: dict[str, Any] = {
    "vehicle": {"mass_kg": 5.0, "inertia_kg_m2": [0.1, 0.1, 0.18]},
    "target": {"marks_W_m": [[0, 0.5, -3.5], [0, -0.5, -3.5], [0, -0.5, -2.5], [0, 0.5, -2.5]],
               "normal_W": [1, 0, 0]},
    "initial": {"p_W_m": [-4.5, -2, -4], "euler_deg": [0, 0, 0], "v_W_m_s": [0, 0, 0]},
    "controller": {"k1": 0.1, "anything": "belongs to another loader"},
}


def _with(path: str, value: object) -> dict[str, Any]:
    d = copy.deepcopy(PAPER)
    sec, key = path.split(".")
    d.setdefault(sec, {})[key] = value
    return d


def test_paper_scenario_defaults() -> None:
    w = load_world(PAPER)
    assert w.vehicle == VehicleParams(mass_kg=5.0, inertia_kg_m2=(0.1, 0.1, 0.18))
    assert w.vehicle.rate_loop == "ideal"
    assert w.target.marks_W_m.shape == (4, 3)
    assert np.allclose(w.target.centroid_W_m, [0.0, 0.0, -3.0])
    assert np.allclose(w.target.normal_W, [1.0, 0.0, 0.0])
    assert w.initial.p_W_m == (-4.5, -2.0, -4.0)
    assert np.allclose(w.initial.R_WB, np.eye(3))
    assert w.sensing == SensingParams()
    assert w.wind == WindParams()


def test_docstring_example_is_the_paper_scenario() -> None:
    text = world_config.__doc__.split("::", 1)[1].split("``load_world", 1)[0]
    w = load_world(yaml.safe_load(text))
    assert w == load_world(PAPER)  # the controller section is not ours: ignored


def test_full_yaml_file_round_trip(tmp_path: Path) -> None:
    doc = copy.deepcopy(PAPER)
    doc["vehicle"].update(drag_1_s=0.1, rate_loop="pid", motor_tau_s=0.03, thrust_expo=0.65,
                          thrust_scale=0.95, rate_kp=[0.2, 0.2, 0.3])
    doc["sensing"] = {"camera_rate_hz": 60, "camera_latency_s": 0.03, "feature_noise_rad": 1e-3,
                      "gyro_noise_rad_s": 0.01, "gyro_bias_rad_s": [0.01, 0, 0],
                      "attitude_bias_deg": [1, -1, 0], "physics_rate_hz": 500}
    doc["wind"] = {"mean_W_m_s": [1, 0, 0], "gust_amplitude_m_s": 2, "gust_period_s": 8,
                   "turbulence_std_m_s": 0.3, "seed": 7}
    f = tmp_path / "scen.yaml"
    f.write_text(yaml.safe_dump(doc))
    w = load_world(f)
    assert w.source == str(f)
    assert w.vehicle.rate_loop == "pid" and w.vehicle.rate_kp == (0.2, 0.2, 0.3)
    assert w.sensing.camera_rate_hz == 60.0 and w.sensing.physics_dt_s == pytest.approx(2e-3)
    assert w.wind.seed == 7 and w.wind.mean_W_m_s == (1.0, 0.0, 0.0)
    # an eight-mark coplanar target on a tilted plane
    th = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    n = np.array([1.0, 0.2, -0.1]) / np.linalg.norm([1.0, 0.2, -0.1])
    u = np.cross(n, [0, 0, 1.0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    marks = np.array([0, 0, -3.0]) + 0.5 * (np.outer(np.cos(th), u) + np.outer(np.sin(th), v))
    w = load_world(_with("target.marks_W_m", marks.tolist()) | {
        "target": {"marks_W_m": marks.tolist(), "normal_W": (3.0 * n).tolist()}})
    assert np.allclose(w.target.normal_W, n) and w.target.marks_W_m.shape == (8, 3)


@pytest.mark.parametrize("path, value, needle", [
    ("vehicle.mass_kg", 0.0, r"vehicle: mass_kg must be > 0"),
    ("vehicle.mass_kg", "five", r"vehicle.mass_kg: expected a number"),
    ("vehicle.mass_kg", True, r"vehicle.mass_kg: expected a number"),
    ("vehicle.inertia_kg_m2", [0.1, 0.1], r"vehicle.inertia_kg_m2: expected 3 elements"),
    ("vehicle.inertia_kg_m2", [0.1, -0.1, 0.2], r"inertia_kg_m2 must be > 0"),
    ("vehicle.rate_loop", "magic", r"rate_loop must be one of"),
    ("vehicle.rate_loop", "pid", r"motor_tau_s > 0"),
    ("vehicle.thrust_expo", 1.5, r"thrust_expo must be <= 1.0"),
    ("vehicle.masss_kg", 5.0, r"vehicle.masss_kg: unknown key"),
    ("vehicle._c", 5.0, r"vehicle._c: unknown key"),
    ("initial.p_W_m", [0, 0], r"initial.p_W_m: expected 3 elements"),
    ("initial.euler_deg", [0, 95, 0], r"pitch must be in \(-90, 90\)"),
    ("initial.omega", [0, 0, 0], r"initial.omega: unknown key"),
    ("sensing.camera_rate_hz", 0, r"camera_rate_hz must be > 0"),
    ("sensing.physics_rate_hz", 50, r"physics_rate_hz must be in \[200"),
    ("sensing.camera_latency_s", -0.1, r"camera_latency_s must be in"),
    ("sensing.gyro_bias_rad_s", [0, 0, "x"], r"sensing.gyro_bias_rad_s\[2\]: expected a number"),
    ("wind.seed", 1.5, r"wind.seed: expected an integer"),
    ("wind.gust_period_s", 0, r"gust_period_s must be > 0"),
    ("wind.turbulence_std_m_s", -1, r"turbulence_std_m_s must be >= 0"),
    ("target.normal_W", [0, 1, 0], r"normal_W .* is not perpendicular"),
    ("target.normal_W", [0, 0, 0], r"normal_W must be non-zero"),
    ("target.normal_W", [-1, 0, 0], r"target.normal_W: must point from the camera"),
    ("target.marks_W_m", [[0, 0, -3], [0, 1, -3]], r"at least 3 marks"),
    ("target.marks_W_m", [[0, 0, -3], [0, 1, -3], [0, 2, -3]], r"collinear"),
    ("target.marks_W_m", [[0, 0, -3], [0, 1, -3], [0.01, 1, -4], [0, 0, -4]],
     r"not coplanar: a mark is .* off .* \(tolerance 1e-06 m\)"),
    ("target.marks_W_m", [[0, 0, -3], [0, 1], [0, 1, -4]], r"ragged"),
])
def test_bad_values_refused_naming_file_key_reason(path: str, value: object,
                                                   needle: str) -> None:
    with pytest.raises(WorldConfigError, match=r"^<dict>: " + path.split(".")[0]) as ei:
        load_world(_with(path, value))
    assert ei.match(needle)


def test_missing_and_malformed_sections(tmp_path: Path) -> None:
    d = copy.deepcopy(PAPER)
    del d["target"]
    with pytest.raises(WorldConfigError, match="target: required section missing"):
        load_world(d)
    d = copy.deepcopy(PAPER)
    del d["vehicle"]["mass_kg"]
    with pytest.raises(WorldConfigError, match=r"vehicle.mass_kg: required key missing"):
        load_world(d)
    with pytest.raises(WorldConfigError, match="wind: expected a mapping"):
        load_world(_with("wind.x", 1) | {"wind": [1, 2]})
    f = tmp_path / "bad.yaml"
    f.write_text("vehicle: [unclosed\n")
    with pytest.raises(WorldConfigError,
                       match=re.escape(f"{f}: ") + r"line \d+ column \d+: invalid YAML"):
        load_world(f)
    with pytest.raises(WorldConfigError, match=r"nope\.yaml: cannot read"):
        load_world(tmp_path / "nope.yaml")
    f.write_text("- a\n- b\n")
    with pytest.raises(WorldConfigError, match="top level must be a mapping"):
        load_world(f)
    f.write_text(yaml.safe_dump(_with("vehicle.drag_1_s", -1.0)))
    msg = re.escape(f"{f}: vehicle: drag_1_s must be >= 0")
    with pytest.raises(WorldConfigError, match="^" + msg):
        load_world(f)


def test_cross_section_checks() -> None:
    d = _with("vehicle.rate_loop", "first_order")
    d["vehicle"]["rate_tau_s"] = 0.0002  # 1 kHz physics: dt > 2.5 tau
    with pytest.raises(WorldConfigError, match="physics_rate_hz: too low"):
        load_world(d)


def test_coplanarity_tolerance_is_the_stated_one() -> None:
    base = np.array(PAPER["target"]["marks_W_m"], dtype=float)
    ok = base.copy()
    ok[0, 0] += 0.5 * COPLANAR_TOL_M  # well inside (the fit splits the offset)
    TargetGeometry(ok, np.array([1.0, 0.0, 0.0]))
    bad = base.copy()
    bad[0, 0] += 8.0 * COPLANAR_TOL_M
    with pytest.raises(ValueError, match="not coplanar"):
        TargetGeometry(bad, np.array([1.0, 0.0, 0.0]))


def test_world_config_is_frozen() -> None:
    w = load_world(PAPER)
    with pytest.raises(AttributeError):
        w.vehicle = None  # type: ignore[misc]
    with pytest.raises(ValueError):
        w.target.marks_W_m[0, 0] = 1.0
