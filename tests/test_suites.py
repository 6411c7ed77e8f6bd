"""The suites as objects (fdp_lite.envs.Suite, the registry) and the typed settings
(fdp_lite.settings): what a suite knows, how it is resolved from task names, and the errors."""
import pickle

import pytest

from fdp_lite import envs
from fdp_lite.envs import REGISTRY, resolve, suite, suite_of_task, suites
from fdp_lite.settings import Recipe, TrainSettings, split_change


def test_the_registry_holds_both_suites_and_each_knows_its_facts():
    arm, mw = suite("arm"), suite("metaworld")
    assert list(REGISTRY) == ["arm", "metaworld"] and [s.name for s in suites()] == ["arm", "metaworld"]
    assert arm.task_names("pretrain") == ["cube-red", "place-low", "reach", "stack"]
    assert arm.task_names("adapt") == ["cube-blue", "place-high"] and len(mw.task_names("pretrain")) == 6
    assert (arm.obs_dim, mw.obs_dim) == (55, 39) and list(arm.action_spaces) == ["joint", "ee"]
    assert mw.check_action_space() == "delta" and mw.split_of("disassemble") == "adapt"
    for s in (arm, mw):
        assert isinstance(s.recipe, Recipe) and s.recipe_reason
        assert set(s.budget) >= {"fast", "course", "full"} and set(s.adapt_budget) == {"fast", "course", "full"}
        assert set(s.adaptation) == {"fast", "course", "full"} and len(s.camera) == 2
        assert pickle.loads(pickle.dumps(s)) is s  # worker processes look a suite up by name
    assert suite(arm) is arm


def test_a_suite_is_resolved_once_from_task_names():
    assert resolve("cube-red, reach") == (suite("arm"), ["cube-red", "reach"])
    assert resolve(["hammer"])[0] is suite("metaworld") and suite_of_task("stack") is suite("arm")
    with pytest.raises(ValueError, match=r"tasks: got \['reach', 'door-open'\], tasks of the arm and MetaWorld "
                                         r"suites, expected tasks of one suite"):
        resolve("reach,door-open")
    with pytest.raises(ValueError, match=r"tasks: got ' , ', expected one or more task names"):
        resolve(" , ")
    with pytest.raises(ValueError, match=r"suite: got 'rlbench', expected one of arm, metaworld"):
        suite("rlbench")


def test_the_unknown_task_message_names_every_suites_tasks():
    """Made once, by the suites: every command that takes a task name passes it on."""
    with pytest.raises(ValueError, match=r"task: got 'lift', expected an arm task \(cube-red, place-low, reach, "
                                         r"stack, cube-blue, place-high\) or a MetaWorld task \(door-open, "
                                         r".*window-open\)"):
        suite_of_task("lift")
    with pytest.raises(ValueError, match=r"task: got 'door-opn', expected a MetaWorld task: door-open, drawer-open"):
        suite("metaworld").check_task("door-opn")
    with pytest.raises(ValueError, match=r"task: got 'lift', expected an arm task: cube-red"):
        suite("arm").make_env("lift")


def test_envs_imports_the_arm_modules_only_when_asked():
    assert callable(envs.make_env) and callable(envs.make_expert) and envs.PHASES[0] == "approach"
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        envs.nothing


def test_recipes_set_the_policy_fields():
    arm, mw = suite("arm"), suite("metaworld")
    ee = arm.policy_fields(arm.recipe.replace(action="ee_rel"), 55)
    assert ee["action_space"] == "ee" and ee["action_relative_to"] == (9, 10, 11, 12, -1)
    joint = arm.policy_fields(Recipe(action="joint_rel", gripper="binary", obs="absolute"), 55)
    assert joint["action_relative_to"] == (0, 1, 2, 3, 4, 5, -1) and joint["binary_action_dims"] == (6,)
    assert max(joint["obs_indices"]) < envs.OBS_LAYOUT["rel_red"].start
    assert arm.policy_fields(Recipe(action="joint_abs"), 55)["action_relative_to"] == ()
    assert mw.policy_fields(mw.recipe, 39) == dict(prediction="sample", action_space="delta", action_relative_to=(),
                                                   binary_action_dims=(), obs_indices=())
    with pytest.raises(ValueError, match=r"recipe action: got 'joint_rel' for the MetaWorld suite, expected one of "
                                         r"delta"):
        mw.policy_fields(Recipe(action="joint_rel"), 39)
    with pytest.raises(ValueError, match=r"recipe action: got 'delta' for the arm suite"):
        arm.policy_fields(mw.recipe, 55)
    # MetaWorld without the goal position: the first 36 numbers (hand, gripper, objects, now and a step before)
    assert mw.policy_fields(mw.recipe.replace(obs="no_goal"), 39)["obs_indices"] == tuple(range(36))
    with pytest.raises(ValueError, match=r"recipe obs: got 'no_goal' for the arm suite, expected one of all, absolute"):
        arm.policy_fields(arm.recipe.replace(obs="no_goal"), 55)
    with pytest.raises(ValueError, match=r"recipe obs: got 'absolute' for the MetaWorld suite, expected one of all, "
                                         r"no_goal"):
        mw.policy_fields(mw.recipe.replace(obs="absolute"), 39)


def test_settings_are_validated_where_they_are_built():
    with pytest.raises(ValueError, match=r"recipe action: got 'torque', expected one of joint_abs"):
        Recipe(action="torque")
    with pytest.raises(ValueError, match=r"recipe settle: got -1, expected an integer >= 0"):
        Recipe(settle=-1)
    with pytest.raises(ValueError, match=r"recipe balance: got 1"):
        Recipe(balance=1)
    with pytest.raises(ValueError, match=r"settings steps: got 0, expected an integer >= 1"):
        TrainSettings(demos=1, steps=0, batch=8)
    with pytest.raises(ValueError, match=r"settings mode: got 'fp8', expected one of fp32"):
        suite("arm").train_settings("fast", mode="fp8")
    with pytest.raises(ValueError, match=r"settings lr: got 0"):
        suite("arm").adapt_settings("fast", 3, lr=0)
    s = suite("arm").train_settings("course", steps=8000)
    assert (s.demos, s.steps, s.batch, s.lr, s.mode) == (200, 8000, 128, 1e-3, "auto")
    assert suite("metaworld").adapt_settings("course", 10) == TrainSettings(10, 3000, 128, 1e-3, 10)
    with pytest.raises(ValueError, match=r"budget: got 'huge', expected one of fast, course, full$"):
        suite("arm").adapt_settings("huge", 10, "fdp", "new_module_gated")
    # a strategy's own setting (chosen by the adapt tuning) at the course budget, the shared row elsewhere
    arm = suite("arm")
    assert arm.adapt_settings("course", 10, "dp", "full_distill").steps == 2000
    assert arm.adapt_settings("course", 10, "sdp", "full_distill").steps == arm.adapt_budget["course"]["steps"]
    assert arm.adapt_settings("fast", 3, "dp", "full_distill").steps == arm.adapt_budget["fast"]["steps"]
    assert arm.retention_of("new_module_gated") == 0.1 and arm.retention_of("full_replay", 1.0) == 1.0
    assert split_change(dict(action="joint_rel", steps=8000, width=192)) == (
        {"action": "joint_rel"}, {"steps": 8000, "width": 192})
    with pytest.raises(ValueError, match=r"change: got keys \['sampler'\], expected recipe fields"):
        split_change(dict(sampler="ddpm"))
    with pytest.raises(ValueError, match=r"budget: got 'huge', expected one of fast, course, full, course-live"):
        suite("arm").train_settings("huge")


def test_the_command_lines_lists_are_the_librarys():
    from fdp_lite import cli, train

    assert tuple(cli.SUITES) == tuple(REGISTRY) and cli.TRAIN_MODES == train.TRAIN_MODES
