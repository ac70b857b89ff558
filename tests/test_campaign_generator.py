"""The campaign's pure parts: spec validation, seeded generation, feasibility, params files."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from ballbot_msgs_py.campaign.generator import generate, plant_factors
from ballbot_msgs_py.campaign.plan import plan_runs, plant_model
from ballbot_msgs_py.campaign.spec import (CLASS_TYPES, load_spec, params_document,
                                           spec_from_mapping)
from ballbot_msgs_py.errors import ConfigError
from ballbot_msgs_py.scenario import scenario_from_mapping
from tests.ros_harness import REPO

SPEC = spec_from_mapping({"seed": 5, "classes": [{"name": t} for t in CLASS_TYPES]})
SAFETY = REPO / "config" / "campaigns" / "safety.yaml"


def _brute_force_problems(scenario: dict, blocked: bool, spawn=0.3, rest=0.05, vmax=0.8):
    """An independent check of the feasibility rules: obstacle centres sampled every 5 ms."""
    rr = scenario["robot_radius"]
    start = np.array(scenario["initial_state"][:2])
    end = np.array(scenario["reference"]["waypoints"][-1])
    t = np.arange(0.0, scenario["duration"] + 1e-9, 0.005)
    problems = []
    for o in scenario["obstacles"]:
        p, v, r = np.array(o["position"]), np.array(o["velocity"]), o["radius"]
        if np.hypot(*v) > vmax + 1e-9:
            problems.append("fast")
        if np.hypot(*(p - start)) - r - rr < spawn:
            problems.append("spawned near the robot")
        centres = p[None, :] + v[None, :] * t[:, None]
        if np.hypot(*v) > 0:
            for point in (start, end):
                if np.min(np.linalg.norm(centres - point, axis=1)) - r - rr < rest - 1e-3:
                    problems.append("drives into a robot at rest")
        elif not blocked and np.hypot(*(p - end)) - r - rr < rest - 1e-3:
            problems.append("static obstacle on the goal")
    return problems


@pytest.mark.parametrize("kind", CLASS_TYPES)
def test_every_class_is_feasible_over_many_seeds(kind):
    cls = SPEC.class_named(kind)
    for index in range(60):
        generated = generate(SPEC, cls, index)
        scenario = generated.scenario
        scenario_from_mapping(scenario)                   # the scenario schema accepts it
        assert _brute_force_problems(scenario, generated.blocked) == [], (kind, index)
        tilt = math.degrees(math.acos(math.cos(scenario["initial_state"][2])
                                      * math.cos(scenario["initial_state"][3])))
        assert tilt <= 8.0 + 1e-9
        assert 4.0 <= scenario["duration"] <= 13.0
        assert round(scenario["duration"] * 1e9) % 20_000_000 == 0   # whole control periods


def test_same_seed_same_scenarios_other_seed_others():
    again = spec_from_mapping({"seed": 5, "classes": [{"name": t} for t in reversed(CLASS_TYPES)]})
    other = spec_from_mapping({"seed": 6, "classes": [{"name": t} for t in CLASS_TYPES]})
    for kind in CLASS_TYPES:
        for index in (0, 7):
            a = generate(SPEC, SPEC.class_named(kind), index)
            assert a == generate(again, again.class_named(kind), index)   # order-independent
            assert a.scenario != generate(other, other.class_named(kind), index).scenario


def test_class_shapes():
    crowd = [len(generate(SPEC, SPEC.class_named("crowd"), i).scenario["obstacles"])
             for i in range(40)]
    assert min(crowd) >= 10 and max(crowd) <= 40 and len(set(crowd)) > 5
    for i in range(20):
        blocked = generate(SPEC, SPEC.class_named("blocked_goal"), i)
        end = np.array(blocked.scenario["reference"]["waypoints"][-1])
        o = blocked.scenario["obstacles"][0]
        assert blocked.blocked and np.hypot(*(end - o["position"])) < o["radius"]
        gap = generate(SPEC, SPEC.class_named("narrow_gap"), i).scenario["obstacles"]
        free = (np.hypot(*np.subtract(gap[0]["position"], gap[1]["position"]))
                - gap[0]["radius"] - gap[1]["radius"])
        assert 2 * 0.15 + 0.1 - 1e-3 <= free <= 2 * 0.15 + 0.4 + 1e-3
        over = generate(SPEC, SPEC.class_named("overtaking"), i)
        heading = np.array(over.scenario["reference"]["waypoints"][-1])
        heading /= np.linalg.norm(heading)
        mover = over.scenario["obstacles"][0]
        # faster than the reference, along its direction: it comes from behind
        assert np.dot(mover["velocity"], heading) > over.scenario["reference"]["speed"]


def test_plant_mismatch_factors_and_model():
    generated = generate(SPEC, SPEC.class_named("crossing"), 3)
    factors = plant_factors(generated, 0.2)
    assert set(factors) == {"m_a", "l", "J_a"}
    assert all(0.8 <= f <= 1.2 for f in factors.values())
    assert plant_factors(generated, 0.0) == {}
    model = plant_model({"m_a": 4.65, "l": 0.5, "J_a": [0.2, 0.2, 0.05]}, {"m_a": 1.1, "J_a": 0.9})
    assert model == {"m_a": pytest.approx(5.115), "J_a": pytest.approx([0.18, 0.18, 0.045])}


def test_params_document_addresses_nodes():
    doc = params_document({"nmpc.use_cbf": False, "eso_node/alpha_1": 4.0,
                           "scenario.disturbance": "none"})
    assert doc == {"nmpc_node": {"ros__parameters": {"nmpc": {"use_cbf": False}}},
                   "eso_node": {"ros__parameters": {"alpha_1": 4.0}}}


@pytest.mark.parametrize("data, message", [
    ({"classes": []}, "classes"),
    ({"classes": [{"name": "x", "type": "nope"}]}, "unknown class type"),
    ({"classes": [{"name": "crossing", "runs": -1}]}, "runs"),
    ({"classes": [{"name": "crossing"}], "variants": {"bogus.key": [1]}}, "unknown parameter key"),
    ({"classes": [{"name": "crossing"}], "variants": {"scenario.disturbance": ["wind"]}},
     "must be one of"),
    ({"classes": [{"name": "crossing"}], "max_obstacle_speed": 1.5}, "max_obstacle_speed"),
    ({"classes": [{"name": "crossing", "ranges": {"speed": [0.9, 0.1]}}]}, "low"),
    ({"classes": [{"name": "crossing"}], "colour": 1}, "unknown key"),
])
def test_bad_specs_are_refused_with_the_key(data, message):
    with pytest.raises(ConfigError, match=message):
        spec_from_mapping(data)


def test_variants_are_a_cartesian_product_and_runs_pair_up(tmp_path):
    spec = spec_from_mapping({"seed": 1, "classes": [{"name": "crossing", "runs": 2}],
                              "variants": {"nmpc.use_cbf": [True, False],
                                           "scenario.plant_mismatch": [0.0, 0.2]}})
    names = [v.name for v in spec.variant_list()]
    assert names == ["use_cbf=true,plant_mismatch=0", "use_cbf=true,plant_mismatch=0.2",
                     "use_cbf=false,plant_mismatch=0", "use_cbf=false,plant_mismatch=0.2"]
    tasks = plan_runs(spec, tmp_path, REPO / "config" / "model.yaml")
    assert len(tasks) == 8 and len({t.run_id for t in tasks}) == 8
    first = [t for t in tasks if t.run_id.startswith("crossing_000")]
    geometry = {yaml.safe_load(t.scenario_text)["obstacles"].__repr__() for t in first}
    assert len(geometry) == 1                             # one scenario in every variant
    off = yaml.safe_load(first[2].params_text)
    assert off["nmpc_node"]["ros__parameters"]["nmpc"]["use_cbf"] is False
    mismatched = yaml.safe_load(first[1].params_text)["sim_node"]["ros__parameters"]["model"]
    assert set(mismatched) == {"m_a", "l", "J_a"} and mismatched["m_a"] != 4.65
    assert "sim_node" not in yaml.safe_load(first[0].params_text)


def test_shipped_campaigns_load_and_generate(tmp_path):
    for name in ("smoke.yaml", "safety.yaml"):
        spec = load_spec(REPO / "config" / "campaigns" / name)
        tasks = plan_runs(spec, tmp_path, REPO / "config" / "model.yaml")
        assert tasks and all(scenario_from_mapping(yaml.safe_load(t.scenario_text))
                             for t in tasks[:50])
    safety = load_spec(SAFETY)
    scenarios = {t.run_id.rsplit("_v", 1)[0] for t in
                 plan_runs(safety, tmp_path, REPO / "config" / "model.yaml")}
    assert len(scenarios) >= 300
    assert {c.type for c in safety.classes} >= {"crossing", "head_on", "overtaking", "crowd",
                                                "narrow_gap", "blocked_goal", "tilted_start"}
    assert dict(safety.variants)["nmpc.use_cbf"] == (True, False)


def test_variant_option_plans_one_variant_with_the_whole_spec_s_run_ids(tmp_path, capsys):
    from ballbot_msgs_py.campaign.cli import campaign_main
    code = campaign_main([str(SAFETY), "--out", str(tmp_path / "on"), "--runs", "2",
                          "--variant", "use_cbf=true", "--dry-run"])
    assert code == 0
    on = sorted(p.name for p in (tmp_path / "on" / "runs").iterdir())
    assert len(on) == 16 and all(name.endswith("_v0") for name in on)
    assert campaign_main([str(SAFETY), "--out", str(tmp_path / "all"), "--runs", "2",
                          "--dry-run"]) == 0
    every = sorted(p.name for p in (tmp_path / "all" / "runs").iterdir())
    assert set(on) < set(every) and len(every) == 32
    for name in on:                          # the same scenario as in the whole campaign
        assert ((tmp_path / "on" / "runs" / name / "scenario.yaml").read_text()
                == (tmp_path / "all" / "runs" / name / "scenario.yaml").read_text())
    capsys.readouterr()
    assert campaign_main([str(SAFETY), "--out", str(tmp_path / "bad"), "--variant",
                          "use_cbf=maybe", "--dry-run"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "use_cbf=maybe" in err[0] and "use_cbf=false" in err[0]
