"""MetaWorld through the arm tasks' pipeline: train / adapt --suite metaworld, reproduce
metaworld-multitask and metaworld-adaptation, and their bad input."""
import json

import pytest

from fdp_lite import adapt_study, experiments
from fdp_lite.__main__ import main
from fdp_lite.checkpoint import load_checkpoint
from fdp_lite.evaluate import evaluate

TASKS = ["door-open", "drawer-open"]


@pytest.fixture(scope="module")
def metaworld_fdp(tmp_path_factory):
    out = tmp_path_factory.mktemp("mw") / "fdp.pt"
    experiments.train_arm(TASKS, "fdp", "fast", seed=0, out=out, progress=False)
    return out


def test_train_on_metaworld_records_the_suite_and_its_action_space(metaworld_fdp):
    policy = load_checkpoint(metaworld_fdp, kind="fdp")
    c = policy.config
    assert policy.extra["suite"] == "metaworld" and policy.extra["tasks"] == TASKS
    assert (c.obs_dim, c.action_dim, c.action_space, c.action_relative_to) == (39, 4, "delta", ())
    assert policy.extra["recipe"] == experiments.METAWORLD_RECIPE
    r = evaluate(policy, "door-open", 2, seed=experiments.VAL_SEED, progress=False)
    assert r["episodes"] == 2 and len(r["ci95"]) == 2


def test_adapting_across_suites_is_refused(metaworld_fdp, tmp_path):
    with pytest.raises(ValueError, match=r"got a policy trained on the metaworld suite \(door-open, drawer-open\), "
                                         r"expected one trained on the arm suite"):
        experiments.adapt_arm(metaworld_fdp, "router", ["cube-blue"], demos=3, budget="fast",
                              out=tmp_path / "a.pt", progress=False)
    arm = experiments.REPO / "data/checkpoints/arm_multitask/fdp_s0.pt"
    with pytest.raises(ValueError, match=r"got a policy trained on the arm suite .*, expected one trained on the "
                                         r"metaworld suite"):
        experiments.adapt_arm(arm, "router", ["door-close"], demos=3, budget="fast", out=tmp_path / "b.pt",
                              progress=False)
    with pytest.raises(SystemExit) as e:  # the CLI's default tasks are the --suite's held-out ones
        main(["adapt", "--suite", "metaworld", "--checkpoint", str(arm), "--strategy", "router", "--budget", "fast",
              "--out", str(tmp_path / "c.pt")])
    assert e.value.code == 2


def test_adapt_on_metaworld_adds_a_component(metaworld_fdp, tmp_path):
    log = experiments.adapt_arm(metaworld_fdp, "new_module", ["door-close"], demos=3, budget="fast",
                                out=tmp_path / "new.pt", progress=False)
    adapted = load_checkpoint(tmp_path / "new.pt", kind="fdp")
    assert log["suite"] == "metaworld" and log["pretrain_tasks"] == TASKS
    assert adapted.config.num_components == experiments.ARM_POLICY["num_components"] + 1


def test_train_tasks_must_be_of_the_suite(capsys):
    with pytest.raises(SystemExit) as e:
        main(["train", "--tasks", "door-open", "--policy", "dp", "--budget", "fast"])  # --suite arm by default
    assert e.value.code == 2 and "not tasks of the --suite 'arm' (pass --suite metaworld" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["train", "--suite", "metaworld", "--tasks", "door-opne", "--policy", "dp", "--budget", "fast"])
    assert e.value.code == 2 and "door-open, drawer-open, assembly" in capsys.readouterr().err
    with pytest.raises(ValueError, match=r"tasks of the arm and metaworld suites, expected tasks of one suite"):
        experiments.train_arm(["reach", "door-open"], "dp", "fast", progress=False)
    with pytest.raises(ValueError, match=r"recipe action: got 'joint_rel' for MetaWorld, expected 'delta'"):
        experiments.recipe_config({"action": "joint_rel"}, 39, "metaworld")


def test_reproduce_metaworld_multitask_writes_per_task_intervals(tmp_path, monkeypatch):
    monkeypatch.setenv("FDP_BUILD_DIR", str(tmp_path / "build"))
    two = ["window-close", "drawer-open"]  # two of the six tasks: the same code, a third of the time
    suite_tasks = experiments.suite_tasks
    monkeypatch.setattr(experiments, "suite_tasks", lambda suite, split: two if suite == "metaworld" else
                        suite_tasks(suite, split))
    out = tmp_path / "results" / "metaworld_multitask.json"
    table = experiments.reproduce_multitask("fast", 1, out, policies=("fdp",), jobs_at_once=1, progress=False,
                                            suite="metaworld")
    saved = json.loads(out.read_text())
    assert saved["experiment_id"] == "metaworld-multitask" and saved["tasks"] == two
    row = table["policies"]["fdp"]
    assert set(row["tasks"]) == set(saved["tasks"]) and all(len(v["ci95_pooled"]) == 2 for v in row["tasks"].values())
    home = tmp_path / "checkpoints" / "metaworld_multitask" / "fdp_s0.pt"
    assert home.exists() and experiments.results_checkpoint(out, "fdp", 0) == home


def test_reproduce_metaworld_adaptation_plans_every_strategy(tmp_path, monkeypatch):
    """The jobs it would run: every strategy each kind can take, on the paper's 10 demonstrations,
    60 episodes per new task and 20 per old task, from the multitask table's checkpoints."""
    pretrained = tmp_path / "results" / "metaworld_multitask.json"
    pretrained.parent.mkdir()
    ckpt = tmp_path / "ck.pt"
    ckpt.write_bytes(b"")
    rows = {k: {"per_seed": [{"seed": s, "checkpoint": str(ckpt)} for s in range(2)]} for k in ("dp", "sdp", "mode",
                                                                                              "fdp")}
    pretrained.write_text(json.dumps({"experiment_id": "metaworld-multitask", "policies": rows}))
    planned = {}
    monkeypatch.setattr(adapt_study, "run_jobs", lambda jobs, *a, **k: planned.update(jobs))
    adapt_study.reproduce_adaptation("course", 2, tmp_path / "results" / "metaworld_adaptation.json", pretrained,
                                     progress=False, suite="metaworld")
    adapted = [j for j in planned.values() if j["strategy"]]
    assert len(adapted) == 2 * 13 and len(planned) == 2 * (13 + 4)
    assert {j["demos"] for j in adapted} == {10} and {j["episodes"] for j in planned.values()} == {60}
    assert {j["old_episodes"] for j in planned.values()} == {20}
    assert {tuple(j["new_tasks"]) for j in planned.values()} == {("door-close", "drawer-close", "disassemble",
                                                                 "window-open")}
    with pytest.raises(FileNotFoundError, match=r"reproduce metaworld-multitask --seeds 3"):
        adapt_study.reproduce_adaptation("course", 3, tmp_path / "results" / "x.json", pretrained, progress=False,
                                         suite="metaworld")


def test_each_components_hand_path_in_a_metaworld_replay(metaworld_fdp, tmp_path):
    import numpy as np

    from fdp_lite.viz.components import component_labels, components_html

    policy = load_checkpoint(metaworld_fdp, kind="fdp")
    info = components_html(policy, "door-open", seed=0, out=tmp_path / "c.html", max_steps=16)
    assert info["labels"] == component_labels(policy) and len(info["labels"]) == 5
    for label, path in info["paths"].items():  # the hand, then one 1-cm step per unit of each action's move
        chunk = info["chunks"][label]
        assert path.shape == (policy.config.horizon + 1, 3)
        assert np.allclose(np.diff(path, axis=0), np.clip(chunk[:, :3], -1, 1) * 0.01, atol=1e-6)
    assert len({tuple(np.round(p[-1], 4)) for p in info["paths"].values()}) > 1  # the components plan apart
    assert all(r.suite == "metaworld" and r.steps == 16 for r in info["recordings"].values())
    assert all(f.stat().st_size > 100_000 for f in info["files"])


def test_render_and_collect_take_metaworld_tasks(tmp_path, capsys):
    assert main(["render", "--task", "window-close", "--seed", "3", "--out", str(tmp_path / "w.html")]) == 0
    assert "success True" in capsys.readouterr().out and (tmp_path / "w.html").exists()
    assert main(["collect", "--task", "window-close", "--episodes", "1", "--out", str(tmp_path / "w.npz"),
                 "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["successes"] == 1


def test_the_command_lines_suites_are_the_librarys():
    from fdp_lite import cli, envs

    assert cli.SUITES == envs.SUITES == tuple(experiments.SUITES)
    with pytest.raises(ValueError, match=r"suite: got 'rlbench', expected one of arm, metaworld"):
        experiments.reproduce_multitask("fast", 1, suite="rlbench")
