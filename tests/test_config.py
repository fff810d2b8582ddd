"""Controller configuration: validated once at load; the paper's conditions (12) are
enforced unless explicitly waived; errors name the file, the key and the reason."""

from __future__ import annotations

import os

import pytest
import yaml

from companion.config import load_controller
from companion.configtools import ConfigError

HERE = os.path.dirname(os.path.abspath(__file__))
PAPER = os.path.join(HERE, "..", "configs", "paper.yaml")


def paper_dict() -> dict:
    with open(PAPER, encoding="utf-8") as fh:
        return yaml.safe_load(fh)


def write(tmp_path, data) -> str:
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump(data))
    return str(p)


def test_paper_gains_are_inside_the_proof():
    c = load_controller(PAPER)
    assert c.unproven == ()
    rho0, a0 = c.initial_estimates()
    assert a0 == pytest.approx(0.2) and rho0 == pytest.approx(5.0)


def test_gains_breaking_12_are_refused_with_the_condition(tmp_path):
    d = paper_dict()
    d["controller"]["observer"]["lam"] = 0.15  # lambda < sigma/4 = 0.075 fails
    path = write(tmp_path, d)
    with pytest.raises(ConfigError) as ei:
        load_controller(path)
    msg = str(ei.value)
    assert path in msg and "conditions (12)" in msg
    assert "lambda = 0.15 is not < sigma/4 = 0.075" in msg
    assert "16 lambda - gamma1 gamma2 sigma" in msg
    assert "allow_unproven_gains" in msg


def test_allow_unproven_gains_records_the_violations(tmp_path):
    d = paper_dict()
    d["controller"]["observer"]["lam"] = 0.15
    d["controller"]["allow_unproven_gains"] = True
    c = load_controller(write(tmp_path, d))
    assert len(c.unproven) == 2 and any("sigma/4" in u for u in c.unproven)


def test_pole_placement_needs_the_waiver(tmp_path):
    d = paper_dict()
    d["controller"]["observer"] = {"design": "pole_placement", "bandwidth_rad_s": 1.0}
    with pytest.raises(ConfigError, match="outside the proof"):
        load_controller(write(tmp_path, d))


@pytest.mark.parametrize("mutate,key,reason", [
    (lambda c: c["gains"].update(k1="fast"), "controller.gains.k1", "expected a number"),
    (lambda c: c["gains"].update(k1=-0.1), "controller.gains", "must be > 0"),
    (lambda c: c["gains"].update(k4=1.0), "controller.gains.k4", "unknown key"),
    (lambda c: c.update(sigma=float("nan")), "controller.sigma", "must be finite"),
    (lambda c: c.pop("vehicle_mass_kg"), "controller.vehicle_mass_kg", "required key"),
    (lambda c: c["limits"].update(thrust_max_over_hover=0.9), "controller.limits",
     "thrust_max_over_hover"),
    (lambda c: c["desired"].update(normal_W=[1, 1, 0]), "controller.desired", "unit vector"),
    (lambda c: c.update(allow_unproven_gains="yes"), "controller.allow_unproven_gains",
     "true/false"),
])
def test_bad_values_name_file_key_and_reason(tmp_path, mutate, key, reason):
    d = paper_dict()
    mutate(d["controller"])
    path = write(tmp_path, d)
    with pytest.raises(ConfigError) as ei:
        load_controller(path)
    e = ei.value
    assert e.src == path and e.key == key and reason in e.reason, str(e)


def test_missing_file_bad_yaml_and_missing_section(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_controller(str(tmp_path / "nope.yaml"))
    bad = tmp_path / "bad.yaml"
    bad.write_text("controller: [unclosed\n")
    with pytest.raises(ConfigError, match="invalid YAML"):
        load_controller(str(bad))
    with pytest.raises(ConfigError, match="required section"):
        load_controller(write(tmp_path, {"vehicle": {}}))


def test_overrides_use_dotted_keys():
    c = load_controller(PAPER, {"gains.k1": 0.3, "observer.lam": 0.01})
    assert c.gains.k1 == 0.3 and c.observer.lam == 0.01
