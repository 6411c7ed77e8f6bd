"""The adaptation, component-count and demonstration-count studies (fast budget), and the expert's phases."""
import itertools
import json

import pytest

from fdp_lite import adapt_study, component_study
from fdp_lite.envs import PHASES, make_env, make_expert


def test_arm_adaptation_table_is_complete_and_resumes(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(adapt_study, "KINDS", {"full": ("dp",), "new_module": ("fdp",)})
    out = tmp_path / "adapt.json"
    table = adapt_study.reproduce_adaptation("fast", seeds=1, out=out)
    assert set(table["rows"]) == {"dp/full/3", "fdp/new_module/3"} and set(table["pretrained"]) == {"dp"}
    full, new = table["rows"]["dp/full/3"], table["rows"]["fdp/new_module/3"]
    assert new["trainable_params"] < new["params"] and full["trainable_params"] == full["params"]
    for r in (full, new, table["pretrained"]["dp"]):
        assert set(r["new_tasks"]) == {"cube-blue", "place-high"} and len(r["old_tasks"]) == 4
        assert all(v["episodes"] == 3 and 0 <= v["ci95_pooled"][0] <= v["success_rate"] <= v["ci95_pooled"][1]
                   for v in [*r["new_tasks"].values(), *r["old_tasks"].values()])
    assert json.loads(out.read_text())["rows"] == table["rows"]
    capsys.readouterr()
    again = adapt_study.reproduce_adaptation("fast", seeds=1, out=out)
    assert "0 jobs to run" in capsys.readouterr().out and again["rows"] == table["rows"]


def test_arm_adapt_tuning_chooses_a_setting_through_the_command(tmp_path, monkeypatch, capsys):
    from fdp_lite.__main__ import main

    monkeypatch.setattr(adapt_study, "TUNING", {**adapt_study.TUNING, "strategies": (("fdp", "router"),)})
    out = tmp_path / "tune.json"
    assert main(["reproduce", "arm-adapt-tuning", "--budget", "fast", "--out", str(out)]) == 0
    table = json.loads(out.read_text())
    assert len(table["rows"]) == 2 and table["choice"] in [{"steps": 10, "lr": lr} for lr in (1e-4, 1e-3)]
    assert "50000" in table["validation"] and table["command"].startswith("python -m fdp_lite reproduce")
    printed = capsys.readouterr().out
    assert "fdp/router/steps 10/lr 0.001" in printed and "choice: {" in printed


def test_matched_width_matches_the_parameter_count():
    from fdp_lite.envs import ACTION_SPACES, OBS_DIM
    from fdp_lite.experiments import ARM_POLICY
    from fdp_lite.policies import PolicyConfig, make_policy

    sizes = dict(obs_dim=OBS_DIM, action_dim=ACTION_SPACES["joint"], n_obs_steps=2, horizon=16, n_action_steps=8)
    target = make_policy("fdp", PolicyConfig(**sizes, **ARM_POLICY)).num_params()
    for k in (2, 7):
        w = component_study.matched_width(k, sizes, target)
        n = make_policy("fdp", PolicyConfig(**sizes, **{**ARM_POLICY, "width": w, "num_components": k})).num_params()
        assert abs(n - target) < 0.01 * target and (w > 128) == (k < 4)


def test_arm_components_rows_and_components_alone(tmp_path, monkeypatch):
    monkeypatch.setattr(component_study, "COMPONENTS", (2, 4))
    table = component_study.reproduce_arm_components("fast", out=tmp_path / "c.json")
    assert set(table["rows"]) == {"K=2", "K=2, matched parameters", "K=4"}
    k2, m2 = table["rows"]["K=2"], table["rows"]["K=2, matched parameters"]
    assert k2["params"] < m2["params"] and k2["recipe_change"] == {"components": 2}
    alone = table["component_alone"]["rows"]
    assert set(alone) == {"component 0", "component 1", "component 2", "component 3", "composed"}
    assert all(alone[k][t]["episodes"] == 3 for k in alone for t in table["tasks"])


def test_expert_phases_come_in_order():
    for task, phases in (("cube-red", ["approach", "grasp", "carry", "place"]), ("reach", ["approach"])):
        env, expert = make_env(task, seed=0), make_expert(task, seed=1)
        env.reset(seed=1)
        expert.reset(env)
        seen = []
        for _ in range(400):
            seen.append(expert.phase)
            _, _, done, _ = env.step(expert.act(env))
            if done:
                break
        assert [k for k, _ in itertools.groupby(seen)] == phases and set(seen) <= set(PHASES)


@pytest.mark.parametrize("experiment", ["arm-adaptation", "arm-adapt-tuning", "arm-components", "arm-demos"])
def test_reproduce_knows_the_new_experiments(experiment, capsys):
    from fdp_lite.__main__ import main

    with pytest.raises(SystemExit) as err:
        main(["reproduce", experiment, "--seeds", "0"])
    assert err.value.code == 2 and "--seeds: got 0" in capsys.readouterr().err
