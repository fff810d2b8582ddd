"""Campaign SPECs (sim_bridge.campaign_spec): the cases, their order and their tasks follow
from the SPEC alone; a bad SPEC is one line naming the key, and exit 2. No cluster here
(tests/test_campaign_cluster.py runs them)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import yaml

from companion.configtools import ConfigError
from sim_bridge.campaign_runners import run_task
from sim_bridge.campaign_spec import Case, Task, load_spec, spec_from_mapping
from sim_bridge.cli import main

REPO = Path(__file__).resolve().parents[1]
PAPER = yaml.safe_load((REPO / "configs" / "paper.yaml").read_text(encoding="utf-8"))


def spec(**raw):
    return spec_from_mapping(raw, PAPER, "test.yaml")


def test_cases_are_the_product_of_the_axes_with_the_seeds_innermost():
    s = spec(seeds=2, axes={"simulation.hover_thrust_error": [-0.1, 0.0, 0.1],
                            "controller.sigma": [0.3, 0.35]})
    cases = s.cases()
    assert s.n_cases == len(cases) == 12
    assert [c.index for c in cases] == list(range(12))
    assert [(c.values, c.seed) for c in cases[:5]] == [
        ((-0.1, 0.3), 0), ((-0.1, 0.3), 1), ((-0.1, 0.35), 0), ((-0.1, 0.35), 1),
        ((0.0, 0.3), 0)]
    ov = s.overrides(cases[3])
    assert ov == {"simulation.hover_thrust_error": -0.1, "controller.sigma": 0.35,
                  "simulation.seed": 1}
    raw = s.scenario_raw(cases[3])
    assert raw["controller"]["sigma"] == 0.35 and raw["simulation"]["seed"] == 1
    assert PAPER["controller"]["sigma"] != 0.35  # the base is not touched


def test_without_seeds_a_case_keeps_the_base_scenarios_seed():
    base = {**PAPER, "simulation": {**PAPER.get("simulation", {}), "seed": 7}}
    s = spec_from_mapping({"axes": {"controller.sigma": [0.3]}}, base, "t.yaml")
    assert s.seeds == (7,) and s.scenario_raw(s.cases()[0])["simulation"]["seed"] == 7
    assert spec(axes={"controller.sigma": [0.3]}).seeds == (0,)


def test_tasks_split_consecutive_cases_and_ideal_tasks_never_mix_other_axes():
    s = spec(seeds=3, batch=4, axes={"simulation.hover_thrust_error": [0.0, 0.1, 0.2]})
    tasks = s.tasks()
    assert [len(t.cases) for t in tasks] == [4, 4, 1]
    assert [c.index for t in tasks for c in t.cases] == list(range(9))
    ideal = spec(runner="ideal_batch", batch=3, axes={
        "controller.sigma": [0.3, 0.35],
        "initial.p_W_m[0]": [-5.0, -4.0, -3.5, -2.0]})
    groups = [{c.values[0] for c in t.cases} for t in ideal.tasks()]
    assert all(len(g) == 1 for g in groups)  # one sigma per task: one batch flies them
    assert [len(t.cases) for t in ideal.tasks()] == [3, 1, 3, 1]


def test_generated_axes_are_reproducible_from_the_seed_and_the_axis_name():
    def draws(seed, order):
        axes = {"controller.sigma": {"uniform": [0.25, 0.35], "n": 5},
                "simulation.hover_thrust_error": {"normal": [0.0, 0.05], "n": 4}}
        if order:
            axes = dict(reversed(list(axes.items())))
        return {a.key: a.values for a in spec(seed=seed, axes=axes).axes}

    a, b = draws(0, False), draws(0, True)
    assert a == b  # the axis order does not change what each axis draws
    assert draws(1, False) != a
    sig = np.array(a["controller.sigma"])
    assert np.all((sig >= 0.25) & (sig < 0.35)) and len(set(sig)) == 5
    r = spec(axes={"simulation.hover_thrust_error": {"range": [-0.1, 0.2, 0.05]},
                   "controller.sigma": {"linspace": [0.3, 0.4, 3]}}).axes
    assert r[0].values == (-0.1, -0.05, 0.0, 0.05, 0.1, 0.15, 0.2)
    assert r[1].values == (0.3, 0.35, 0.4)


def test_the_digest_changes_with_anything_that_changes_a_row():
    base = spec(axes={"controller.sigma": [0.3]})
    assert base.digest() == spec(axes={"controller.sigma": [0.3]}).digest()
    for other in (spec(axes={"controller.sigma": [0.31]}),
                  spec(axes={"controller.sigma": [0.3]}, seeds=2),
                  spec(axes={"controller.sigma": [0.3]}, batch=3),
                  spec(axes={"controller.sigma": [0.3]}, metrics=["converged"]),
                  spec(axes={"controller.sigma": [0.3]}, set={"simulation.duration_s": 5.0})):
        assert other.digest() != base.digest()


@pytest.mark.parametrize("raw, key, words", [
    ({"axes": {"vehicle.mas_kg": [1.0]}}, "axes.vehicle.mas_kg", "unknown key"),
    ({"axes": {"basin.grid": [5]}}, "axes.basin.grid", "no section 'basin'"),
    ({"axes": {"controller.sigma": []}}, "axes.controller.sigma", "empty axis"),
    ({"axes": {"controller.sigma": {"lognormal": [0, 1], "n": 3}}}, "axes.controller.sigma",
     "unknown generator"),
    ({"axes": {"controller.sigma": {"uniform": [0.3, 0.2], "n": 3}}},
     "axes.controller.sigma.uniform", "lo < hi"),
    ({"axes": {"controller.sigma": [0.3, 0.3]}}, "axes.controller.sigma", "repeated"),
    ({"axes": {"controller.sigma": [0.3, "x"]}}, "axes.controller.sigma", "all numbers"),
    ({"axes": {"controller.sigma": [-1.0]}}, "axes.controller.sigma", "sigma"),
    ({"axes": {"simulation.seed": [1, 2]}}, "axes.simulation.seed", "seeds"),
    ({"metrics": ["final_error"]}, "metrics", "unknown metric 'final_error'"),
    ({"runner": "fast"}, "runner", "'fast'"),
    ({"runner": "ideal_batch", "seeds": 2}, "seeds", "no noise"),
    ({"runner": "ideal_batch", "axes": {"sensing.feature_noise_rad": [0.001]}},
     "axes.sensing.feature_noise_rad", "no effect"),
    ({"ideal": {"rate_hz": 10.0}}, "ideal", "only for runner"),
    ({"axis": {}}, "axis", "unknown key"),
    ({"seeds": 0}, "seeds", ">= 1"),
    ({"batch": 0}, "batch", ">= 1"),
    ({"set": {"controller.sigma": 0.3}, "axes": {"controller.sigma": [0.3]}},
     "set.controller.sigma", "also an axis"),
    ({"axes": {"initial.p_W_m[0]": [-3.0, 1.0]}}, "axes.initial.p_W_m[0] = 1.0",
     "wrong side"),
    ({"axes": {"initial.p_W_m[5]": [-3.0]}}, "axes.initial.p_W_m[5]", "out of range"),
])
def test_a_bad_spec_names_its_key(raw, key, words):
    with pytest.raises(ConfigError) as e:
        spec(**raw)
    assert e.value.key.startswith(key), str(e.value)
    assert words in str(e.value)


def test_the_cli_refuses_a_bad_spec_with_one_line_and_exit_2(tmp_path, capsys):
    path = tmp_path / "spec.yaml"
    path.write_text("base: " + str(REPO / "configs" / "paper.yaml") + "\n"
                    "axes:\n  vehicle.mas_kg: [1.0]\n", encoding="utf-8")
    assert main(["campaign", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "vehicle.mas_kg" in err[0] and "unknown key" in err[0]
    assert not (tmp_path / "out").exists()  # nothing written for a refused SPEC
    path.write_text("base: missing.yaml\n", encoding="utf-8")
    assert main(["campaign", str(path), "--out", str(tmp_path / "out")]) == 2
    assert "missing.yaml" in capsys.readouterr().err


def test_an_unreachable_scheduler_is_one_line_and_exit_2(tmp_path, capsys):
    path = tmp_path / "spec.yaml"
    path.write_text(f"base: {REPO / 'configs' / 'paper.yaml'}\nrunner: ideal_batch\n"
                    "set: {simulation.duration_s: 1.0}\n", encoding="utf-8")
    assert main(["campaign", str(path), "--out", str(tmp_path / "o"),
                 "--scheduler", "tcp://127.0.0.1:1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot reach the dask scheduler at tcp://127.0.0.1:1" in err[0]
    assert not (tmp_path / "o" / "cases.parquet").exists()


def test_a_case_that_cannot_be_run_is_a_row_with_its_reason():
    """A case the trial load never saw (a combination, or a value of a long axis) is a row
    with ``error`` and null metrics, beside the cases that ran."""
    s = spec(runner="ideal_batch", set={"simulation.duration_s": 1.0},
             axes={"initial.p_W_m[0]": [-4.0]})
    task = Task(0, (Case(0, 0, (-4.0,)), Case(1, 0, (0.5,))))  # 0.5: past the target
    ok, bad = run_task(s, task).rows
    assert ok.error is None and ok.metrics[s.metrics.index("valid")] is True
    assert bad.metrics == (None,) * len(s.metrics)
    assert "wrong side" in bad.error and "initial.p_W_m" in bad.error
    sim = spec(set={"simulation.duration_s": 0.2}, axes={"controller.sigma": [0.3]})
    row = run_task(sim, Task(0, (Case(0, 0, (-0.3,)),))).rows[0]
    assert row.error is not None and "sigma" in row.error


def test_the_shipped_campaign_specs_load():
    for name in os.listdir(REPO / "configs" / "campaigns"):
        s = load_spec(REPO / "configs" / "campaigns" / name)
        assert s.n_cases >= 2, name


def test_the_outcome_summary_counts_converged_runs_and_failsafes_by_monitor():
    from sim_bridge.campaign import outcome_summary

    cols = {"converged": [True, False, False, None, True],
            "failsafe_monitor": [None, "sink", "q_low", None, None]}
    assert outcome_summary(cols) == "converged 2/5; failsafes: q_low 1, sink 1"
    assert outcome_summary({"failsafe_monitor": [None]}) == "failsafes: none"
    assert outcome_summary({"final_position_error_m": [0.1]}) == ""


def test_the_converged_fraction_per_axis_value_leaves_out_cases_that_did_not_run():
    from sim_bridge.plots_campaign import converged_fraction

    frac = converged_fraction([0.1, 0.2, 0.1, 0.3, [1.0, 2.0]],
                              np.array([1.0, 0.0, 0.0, np.nan, 1.0]),
                              (0.1, 0.2, 0.3, [1.0, 2.0]))
    assert frac[0] == 0.5 and frac[1] == 0.0 and np.isnan(frac[2]) and frac[3] == 1.0
