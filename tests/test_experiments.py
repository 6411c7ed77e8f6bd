"""The arm-suite train command: what it writes, and its bad input."""
import json

import pytest
import torch

from fdp_lite.__main__ import main
from fdp_lite.checkpoint import load_checkpoint, save_checkpoint
from fdp_lite.data import collect
from fdp_lite.evaluate import evaluate
from fdp_lite.experiments import train_arm
from fdp_lite.policies import PolicyConfig, make_policy


@pytest.fixture(scope="module")
def demos_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("demos")
    for task in ("reach", "cube-blue"):
        collect(task, 3, seed=0, out=d / f"{task}.npz", progress=False)
    return d


def test_train_writes_checkpoint_and_log(demos_dir, tmp_path):
    out = tmp_path / "fdp.pt"
    log = train_arm("reach", "fdp", "fast", seed=0, out=out, demos_dir=demos_dir, progress=False)
    saved = json.loads((tmp_path / "fdp.pt.log.json").read_text())
    assert saved["steps"] == len(saved["loss"]) == 20 and saved["val_episodes"] == 1
    assert [v["step"] for v in saved["val_mse"]] == [10, 20]
    policy = load_checkpoint(out, kind="fdp")
    assert policy.num_params() == log["params"] and policy.extra["tasks"] == ["reach"]
    assert not torch.allclose(policy.normalizer.obs_scale, torch.ones(55))  # fitted to the demonstrations


def test_held_out_tasks_for_pretraining_warn(demos_dir, tmp_path):
    with pytest.warns(UserWarning, match=r"tasks: \['cube-blue'\] are held out for adaptation"):
        train_arm("reach,cube-blue", "dp", "fast", out=tmp_path / "dp.pt", demos_dir=demos_dir, progress=False)


def test_no_demonstrations_found(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"demos: no demonstrations found for task 'stack'"):
        train_arm("stack", "dp", "fast", out=tmp_path / "dp.pt", demos_dir=tmp_path, progress=False)
    with pytest.raises(SystemExit) as e:  # the CLI turns it into a usage error
        main(["train", "--tasks", "stack", "--policy", "dp", "--budget", "fast", "--demos", str(tmp_path)])
    assert e.value.code == 2


def test_unknown_task_and_policy(tmp_path):
    with pytest.raises(ValueError, match="task: got 'lift'"):
        train_arm("lift", "dp", "fast", out=tmp_path / "x.pt", progress=False)
    with pytest.raises(ValueError, match=r"policy: got 'gpt', expected one of"):
        train_arm("reach", "gpt", "fast", out=tmp_path / "x.pt", progress=False)


def test_checkpoint_of_another_policy_type(tmp_path):
    path = save_checkpoint(tmp_path / "sdp.pt", make_policy("sdp", PolicyConfig(obs_dim=55, action_dim=7, width=16)))
    with pytest.raises(ValueError, match=r"kind: got a 'sdp' checkpoint .* expected 'fdp'"):
        load_checkpoint(path, kind="fdp")


def test_checkpoint_with_mismatched_observation_size():
    policy = make_policy("dp", PolicyConfig(obs_dim=30, action_dim=7, width=16))
    with pytest.raises(ValueError, match=r"got a policy with obs_dim 30, action_dim 7, expected obs_dim 55"):
        evaluate(policy, "reach", 1, progress=False)


def test_recipe_configs():
    from fdp_lite.envs.arm import OBS_LAYOUT
    from fdp_lite.experiments import recipe_config

    ee = recipe_config({"action": "ee_rel"}, 55)
    assert ee["action_space"] == "ee" and ee["action_relative_to"] == (9, 10, 11, 12, -1)
    joint = recipe_config({"action": "joint_rel", "gripper": "binary", "obs": "absolute"}, 55)
    assert joint["action_relative_to"] == (0, 1, 2, 3, 4, 5, -1) and joint["binary_action_dims"] == (6,)
    assert max(joint["obs_indices"]) < OBS_LAYOUT["rel_red"].start
    assert recipe_config({"action": "joint_abs"}, 55)["action_relative_to"] == ()
    with pytest.raises(ValueError, match="recipe action: got 'torque'"):
        recipe_config({"action": "torque"}, 55)


def test_reproduce_resumes_after_being_killed(tmp_path, capsys, monkeypatch):
    """A run killed after its first (policy, seed) pair loses nothing: the rerun skips that pair
    (and says so), keeps its numbers, and runs the rest."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from fdp_lite.experiments import reproduce_multitask

    out = tmp_path / "results" / "table.json"
    env = {**os.environ, "FDP_BUILD_DIR": str(tmp_path / "build")}
    code = (f"from fdp_lite.experiments import reproduce_multitask as r; "
            f"r('fast', 1, {str(out)!r}, policies=('dp', 'fdp'), jobs_at_once=1, progress=False)")
    proc = subprocess.Popen([sys.executable, "-c", code], env=env, start_new_session=True)
    first = None
    try:
        deadline = time.time() + 240
        while time.time() < deadline and proc.poll() is None:
            if out.exists():
                table = json.loads(out.read_text())
                rows = [r for p in table["policies"].values() for r in p["per_seed"]]
                if rows:
                    first = rows[0]
                    break
            time.sleep(0.2)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert first is not None, "the run wrote no (policy, seed) pair before the deadline"
    table = json.loads(out.read_text())   # the file is whole (written atomically) after the kill
    assert sum(len(p["per_seed"]) for p in table["policies"].values()) < 2

    monkeypatch.setenv("FDP_BUILD_DIR", str(tmp_path / "build"))
    done = reproduce_multitask("fast", 1, out, policies=("dp", "fdp"), jobs_at_once=1)
    printed = capsys.readouterr().out
    kind = [k for k, p in table["policies"].items() if p["per_seed"]][0]
    assert f"{kind} seed {first['seed']}" in printed.splitlines()[0] and "skipping" in printed
    again = [r for r in done["policies"][kind]["per_seed"] if r["seed"] == first["seed"]][0]
    assert again == first                                  # kept, not retrained
    assert done["seeds_run"] == [0] and all(len(p["per_seed"]) == 1 for p in done["policies"].values())
    # a corrupted checkpoint is not trusted: that pair runs again
    other = "fdp" if kind == "dp" else "dp"
    ckpt = tmp_path / "checkpoints" / "arm_multitask" / f"{other}_s0.pt"
    ckpt.write_bytes(ckpt.read_bytes()[:100])
    reproduce_multitask("fast", 1, out, policies=("dp", "fdp"), jobs_at_once=1)
    assert f"skipping 1 (policy, seed) pairs already done: {kind} seed 0; 1 to run" in capsys.readouterr().out


def test_recipe_study_resumes_with_its_eval_only_rows(tmp_path, capsys, monkeypatch):
    """A rerun of the recipe study skips a row already done, and keeps the rows evaluated from its model."""
    from fdp_lite import experiments

    monkeypatch.setenv("FDP_BUILD_DIR", str(tmp_path / "build"))
    monkeypatch.setitem(experiments.RECIPE_STUDIES, "arm", {
        "policy": "dp", "base": dict(experiments.RECIPE_STUDY["base"]), "rows": {"base": {}},
        "eval_only": {"DDPM-100 sampler": dict(sampler="ddpm")}, "episodes": 2})
    out = tmp_path / "recipe.json"
    first = experiments.reproduce_recipe("fast", out, jobs_at_once=1, progress=False)
    assert set(first["rows"]) == {"base", "DDPM-100 sampler"}
    assert first["rows"]["DDPM-100 sampler"]["eval_only_of"] == "base"
    again = experiments.reproduce_recipe("fast", out, jobs_at_once=1)
    assert "skipping 1 rows already done: base; 0 to run" in capsys.readouterr().out
    assert again["rows"] == first["rows"]
