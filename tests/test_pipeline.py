"""One run, for either suite (fdp_lite.pipeline and the train / adapt commands): what training and
adapting write, the suite resolved from the tasks, and their bad input."""
import json

import pytest
import torch

from fdp_lite import adapt
from fdp_lite.__main__ import main
from fdp_lite.checkpoint import load_checkpoint, save_checkpoint
from fdp_lite.data import collect
from fdp_lite.envs import suite
from fdp_lite.evaluate import evaluate
from fdp_lite.paths import REPO
from fdp_lite.pipeline import POLICY, VAL_SEED, adapt_policy, policy_config, train_policy
from fdp_lite.policies import PolicyConfig, make_policy

SMALL = PolicyConfig(obs_dim=5, action_dim=3, width=16, depth=1, num_components=3)


@pytest.fixture(scope="module")
def demos_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("demos")
    for task in ("reach", "cube-blue"):
        collect(task, 3, seed=0, out=d / f"{task}.npz", progress=False)
    return d


# -- training ------------------------------------------------------------------------------------
def test_train_writes_checkpoint_and_log(demos_dir, tmp_path):
    out = tmp_path / "fdp.pt"
    log = train_policy("reach", "fdp", "fast", seed=0, out=out, demos_dir=demos_dir, progress=False)
    saved = json.loads((tmp_path / "fdp.pt.log.json").read_text())
    assert saved["steps"] == len(saved["loss"]) == 20 and saved["val_episodes"] == 1
    assert [v["step"] for v in saved["val_mse"]] == [10, 20]
    policy = load_checkpoint(out, kind="fdp")
    assert policy.num_params() == log["params"] and policy.extra["tasks"] == ["reach"]
    assert policy.extra["recipe"] == suite("arm").recipe.to_dict() and policy.extra["suite"] == "arm"
    assert not torch.allclose(policy.normalizer.obs_scale, torch.ones(55))  # fitted to the demonstrations


def test_train_takes_typed_recipe_and_settings(demos_dir, tmp_path):
    arm = suite("arm")
    log = train_policy("reach", "dp", "fast", out=tmp_path / "dp.pt", demos_dir=demos_dir, progress=False,
                       recipe=arm.recipe.replace(action="joint_abs"),
                       settings=arm.train_settings("fast", steps=6, val_points=3, width=64))
    policy = load_checkpoint(tmp_path / "dp.pt", kind="dp")
    assert log["steps"] == len(log["loss"]) == 6 and policy.extra["recipe"]["action"] == "joint_abs"
    default = policy_config("dp", dict(obs_dim=55, action_dim=7), arm).width  # DP matched to a width-128 FDP
    assert policy.config.action_relative_to == () and 64 < policy.config.width < default  # ... to a width-64 one
    with pytest.raises(ValueError, match=r"recipe, settings: got dict, TrainSettings"):
        train_policy("reach", "dp", "fast", recipe={"action": "joint_abs"}, demos_dir=demos_dir, progress=False)


def test_train_with_fdps_router_frozen_at_uniform(demos_dir, tmp_path):
    """TrainSettings(router="uniform"): FDP's weights are 1/K on every observation, nothing routes."""
    from fdp_lite.studies.jobs import TrainJob

    arm = suite("arm")
    settings = arm.train_settings("fast", steps=4, val_points=2, router="uniform")
    train_policy("reach", "fdp", "fast", out=tmp_path / "u.pt", demos_dir=demos_dir, progress=False, settings=settings)
    policy = load_checkpoint(tmp_path / "u.pt", kind="fdp")
    assert policy.config.router_mode == "uniform" and not list(policy.router.parameters())
    assert settings.to_dict()["router"] == "uniform" and "router" not in arm.train_settings("fast").to_dict()
    assert torch.equal(policy.weights(torch.randn(3, policy.config.n_obs_steps, 55)), torch.full((3, 4), 0.25))
    job = TrainJob("fdp", ("reach",), 0, "fast", tmp_path / "u.pt", arm.recipe, settings, VAL_SEED, 1)
    assert job.done() and not TrainJob("fdp", ("reach",), 0, "fast", tmp_path / "u.pt", arm.recipe,
                                       settings.replace(router=None), VAL_SEED, 1).done()  # a learned router's job
    assert not TrainJob("fdp", ("reach",), 0, "fast", tmp_path / "u.pt", arm.recipe, settings.replace(expert_mode=0),
                        VAL_SEED, 1).done()  # trained on every mode's demonstrations, not on mode 0's
    assert policy.extra["demos_version"] == arm.demos_version
    save_checkpoint(tmp_path / "old.pt", policy, extra={**policy.extra, "demos_version": arm.demos_version - 1})
    assert not TrainJob("fdp", ("reach",), 0, "fast", tmp_path / "old.pt", arm.recipe, settings, VAL_SEED,
                        1).done()  # trained on the demonstrations of an older version
    with pytest.raises(ValueError, match=r"mode: got 0 with demos_dir="):
        train_policy("reach", "fdp", "fast", demos_dir=demos_dir, progress=False,
                     settings=settings.replace(expert_mode=0))
    with pytest.raises(ValueError, match=r"router: got 'uniform' for a 'dp' policy, expected None"):
        train_policy("reach", "dp", "fast", demos_dir=demos_dir, progress=False, settings=settings)
    with pytest.raises(ValueError, match=r"settings router: got 'argmax', expected None or one of softmax, uniform"):
        settings.replace(router="argmax")


def test_held_out_tasks_for_pretraining_warn(demos_dir, tmp_path):
    with pytest.warns(UserWarning, match=r"tasks: \['cube-blue'\] are held out for adaptation"):
        train_policy("reach,cube-blue", "dp", "fast", out=tmp_path / "dp.pt", demos_dir=demos_dir, progress=False)


def test_no_demonstrations_found(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"demos: no demonstrations found for task 'stack'"):
        train_policy("stack", "dp", "fast", out=tmp_path / "dp.pt", demos_dir=tmp_path, progress=False)
    with pytest.raises(SystemExit) as e:  # the CLI turns it into a usage error
        main(["train", "--tasks", "stack", "--policy", "dp", "--budget", "fast", "--demos", str(tmp_path)])
    assert e.value.code == 2


def test_unknown_policy_and_tasks_of_two_suites(tmp_path):
    with pytest.raises(ValueError, match=r"policy: got 'gpt', expected one of"):
        train_policy("reach", "gpt", "fast", out=tmp_path / "x.pt", progress=False)
    with pytest.raises(ValueError, match=r"tasks of the arm and MetaWorld suites, expected tasks of one suite"):
        train_policy(["reach", "door-open"], "dp", "fast", progress=False)


def test_checkpoint_of_another_policy_type(tmp_path):
    path = save_checkpoint(tmp_path / "sdp.pt", make_policy("sdp", PolicyConfig(obs_dim=55, action_dim=7, width=16)))
    with pytest.raises(ValueError, match=r"kind: got a 'sdp' checkpoint .* expected 'fdp'"):
        load_checkpoint(path, kind="fdp")


def test_checkpoint_with_mismatched_observation_size():
    policy = make_policy("dp", PolicyConfig(obs_dim=30, action_dim=7, width=16))
    with pytest.raises(ValueError, match=r"got a policy with obs_dim 30, action_dim 7, expected obs_dim 55"):
        evaluate(policy, "reach", 1, progress=False)


def test_train_on_metaworld_records_the_suite_and_its_action_space(trained):
    policy = load_checkpoint(trained["metaworld_fdp"], kind="fdp")
    c = policy.config
    assert policy.extra["suite"] == "metaworld" and policy.extra["tasks"] == ["door-open", "drawer-open"]
    assert (c.obs_dim, c.action_dim, c.action_space, c.action_relative_to) == (39, 4, "delta", ())
    assert policy.extra["recipe"] == suite("metaworld").recipe.to_dict()
    r = evaluate(policy, "door-open", 2, seed=VAL_SEED, progress=False)
    assert r["episodes"] == 2 and len(r["ci95"]) == 2


def test_train_tasks_must_be_of_the_suite(capsys):
    with pytest.raises(SystemExit) as e:
        main(["train", "--tasks", "door-open", "--policy", "dp", "--budget", "fast"])  # --suite arm by default
    assert e.value.code == 2 and "not tasks of the --suite 'arm' (pass --suite metaworld" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["train", "--suite", "metaworld", "--tasks", "door-opne", "--policy", "dp", "--budget", "fast"])
    assert e.value.code == 2 and "door-open, drawer-open, assembly" in capsys.readouterr().err


# -- adapting ------------------------------------------------------------------------------------
def test_adapt_new_module_keeps_the_pretrained_components(trained, tmp_path):
    log = adapt_policy(trained["fdp"], "new_module", ["cube-blue"], budget="fast", out=tmp_path / "a.pt",
                       progress=False, demos=3)
    old, new = load_checkpoint(trained["fdp"]), load_checkpoint(tmp_path / "a.pt", kind="fdp")
    assert new.num_components == old.num_components + 1 and new.extra["strategy"] == "new_module"
    assert new.extra["tasks"] == ["cube-blue"] and new.extra["pretrain_tasks"] == ["reach", "stack"]
    for name, value in old.components.state_dict().items():
        assert torch.equal(new.components.state_dict()[name], value), name
    for name, value in old.normalizer.state_dict().items():  # the pretrained normalizer is kept
        assert torch.equal(new.normalizer.state_dict()[name], value), name
    assert log["trainable_params"] == sum(p.numel() for p in [*new.added.parameters(), *new.router.parameters()])
    assert 0 <= log["copied_component"] < old.num_components and len(log["loss"]) == log["steps"]


def test_anchored_adaptation_reads_old_observations_and_says_so(trained, tmp_path):
    log = adapt_policy(trained["fdp"], "new_module_anchored", ["cube-blue"], budget="fast", out=tmp_path / "a.pt",
                       progress=False, demos=3, old_demos=2, retention=2.0)
    adapted = load_checkpoint(tmp_path / "a.pt", kind="fdp")
    assert adapted.extra["old_data"] == log["old_data"]
    assert log["old_data"] | {"windows": 0} == {"tasks": ["reach", "stack"], "demos_per_task": 2,
                                                "reads": "observations", "windows": 0, "retention": 2.0}
    assert log["old_data"]["windows"] > 0
    assert adapted.num_components == load_checkpoint(trained["fdp"]).num_components + 1
    for bad, message in ((dict(retention=-1.0), r"retention: got -1.0, expected a finite number >= 0"),
                         (dict(retention=float("nan")), r"retention: got nan"),
                         (dict(old_demos=0), r"old_demos: got 0, expected an integer >= 1")):
        with pytest.raises(ValueError, match=message):
            adapt_policy(trained["fdp"], "new_module_anchored", ["cube-blue"], budget="fast", out=tmp_path / "b.pt",
                         progress=False, demos=3, **bad)
    with pytest.raises(ValueError, match=r"strategy: got 'new_module_anchored' for a 'dp' checkpoint"):
        adapt_policy(trained["dp"], "new_module_anchored", ["cube-blue"], budget="fast", out=tmp_path / "b.pt",
                     progress=False, demos=3)
    with pytest.raises(ValueError, match=r"budget: got 'huge'"):
        adapt_policy(trained["fdp"], "new_module_anchored", ["cube-blue"], budget="huge", out=tmp_path / "b.pt")
    assert not (tmp_path / "b.pt").exists()


def test_gated_and_paper_adaptation_through_the_pipeline(trained, tmp_path):
    old = load_checkpoint(trained["fdp"], kind="fdp")
    log = adapt_policy(trained["fdp"], "new_module_gated", ["cube-blue"], budget="fast", out=tmp_path / "g.pt",
                       progress=False, demos=3, old_demos=2)
    gated = load_checkpoint(tmp_path / "g.pt", kind="fdp")
    assert gated.config.gated and log["old_data"]["retention"] == suite("arm").retention_of("new_module_gated")
    for name, value in old.router.state_dict().items():  # the pretrained router and components stay as they were
        assert torch.equal(gated.router.old.state_dict()[name], value), name
    assert all(torch.equal(gated.components.state_dict()[n], v) for n, v in old.components.state_dict().items())
    log = adapt_policy(trained["fdp"], "new_module_gated", ["cube-blue"], budget="fast", out=tmp_path / "all.pt",
                       progress=False, demos=3, old_demos=2, copy="all")
    every = load_checkpoint(tmp_path / "all.pt", kind="fdp")
    assert log["copied_component"] == "all" and every.num_components == 2 * old.num_components
    assert log["trainable_params"] > sum(p.numel() for p in old.components.parameters())
    log = adapt_policy(trained["fdp"], "new_module_paper", ["cube-blue"], budget="fast", out=tmp_path / "p.pt",
                       progress=False, demos=3, seed=5)
    assert log["copied_component"] == adapt.random_source(old, 5) and log["old_data"] is None
    assert log["copy"] == "random"
    with pytest.raises(ValueError, match=r"copy: got 'best', expected one of most_used, least_used"):
        adapt_policy(trained["fdp"], "new_module", ["cube-blue"], budget="fast", out=tmp_path / "x.pt", copy="best")
    with pytest.raises(ValueError, match=r"copy: got 'all' for 'new_module_anchored', expected 'most_used' or"):
        adapt_policy(trained["fdp"], "new_module_anchored", ["cube-blue"], budget="fast", out=tmp_path / "x.pt",
                     copy="all")
    with pytest.raises(ValueError, match=r"new_width: got 64 for 'full' on a 'fdp' checkpoint, expected None"):
        adapt_policy(trained["fdp"], "full", ["cube-blue"], budget="fast", out=tmp_path / "x.pt", new_width=64)


@pytest.mark.parametrize("strategy, reads", [("full_replay", "observations and actions"),
                                             ("full_distill", "observations")])
def test_rehearsal_strategies_say_what_old_data_they_read(trained, tmp_path, strategy, reads):
    log = adapt_policy(trained["dp"], strategy, ["cube-blue"], budget="fast", out=tmp_path / "r.pt", progress=False,
                       demos=3, old_demos=2)
    assert log["old_data"]["reads"] == reads and log["old_data"]["demos_per_task"] == 2
    assert log["trainable_params"] == log["params"] and load_checkpoint(tmp_path / "r.pt").extra["strategy"] == strategy


def test_adapt_on_metaworld_adds_a_component(trained, tmp_path):
    log = adapt_policy(trained["metaworld_fdp"], "new_module", ["door-close"], budget="fast", out=tmp_path / "n.pt",
                       progress=False, demos=3)
    adapted = load_checkpoint(tmp_path / "n.pt", kind="fdp")
    assert log["suite"] == "metaworld" and log["pretrain_tasks"] == ["door-open", "drawer-open"]
    assert adapted.config.num_components == POLICY["num_components"] + 1


def test_adapt_command_prints_its_summary(trained, tmp_path, capsys):
    out = tmp_path / "r.pt"
    assert main(["adapt", "--checkpoint", str(trained["fdp"]), "--strategy", "router", "--tasks", "cube-blue",
                 "--demos", "3", "--budget", "fast", "--out", str(out)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["strategy"] == "router" and summary["checkpoint"] == str(out) and out.exists()
    assert summary["trainable_params"] < summary["params"] / 10


def test_bad_adaptation_commands_are_usage_errors(trained, tmp_path, capsys):
    from fdp_lite import cli
    from fdp_lite.adapt import STRATEGIES
    from fdp_lite.pipeline import COPIES

    assert cli.STRATEGIES == STRATEGIES and cli.COPIES == COPIES
    small = save_checkpoint(tmp_path / "small.pt", make_policy("fdp", SMALL), extra={"tasks": ["reach", "stack"]})
    common = ["--tasks", "cube-blue", "--demos", "3", "--budget", "fast", "--out", str(tmp_path / "x.pt")]
    for argv, words in (
            (["--checkpoint", str(trained["dp"]), "--strategy", "new_module"], ["new_module", "'dp'", "FDP"]),
            (["--checkpoint", str(trained["fdp"]), "--strategy", "lora"], ["--strategy", "lora"]),
            (["--checkpoint", str(trained["single"]), "--strategy", "full"], ["['reach']", "pretrained multitask"]),
            (["--checkpoint", str(small), "--strategy", "full"], ["obs_dim 5", "obs_dim 55"]),
            (["--checkpoint", str(tmp_path / "none.pt"), "--strategy", "full"], ["none.pt"])):
        with pytest.raises(SystemExit) as err:
            main(["adapt", *argv, *common])
        msg = capsys.readouterr().err
        assert err.value.code == 2 and all(w in msg for w in words), msg
    assert not (tmp_path / "x.pt").exists()


def test_adapting_across_suites_is_refused(trained, tmp_path):
    with pytest.raises(ValueError, match=r"got a policy trained on the MetaWorld suite \(door-open, drawer-open\), "
                                         r"expected one trained on the arm suite"):
        adapt_policy(trained["metaworld_fdp"], "router", ["cube-blue"], budget="fast", out=tmp_path / "a.pt",
                     progress=False, demos=3)
    arm = REPO / "data/checkpoints/arm_multitask/fdp_s0.pt"
    with pytest.raises(ValueError, match=r"got a policy trained on the arm suite .*, expected one trained on the "
                                         r"MetaWorld suite"):
        adapt_policy(arm, "router", ["door-close"], budget="fast", out=tmp_path / "b.pt", progress=False, demos=3)
    with pytest.raises(SystemExit) as e:  # the CLI's default tasks are the --suite's held-out ones
        main(["adapt", "--suite", "metaworld", "--checkpoint", str(arm), "--strategy", "router", "--budget", "fast",
              "--out", str(tmp_path / "c.pt")])
    assert e.value.code == 2
