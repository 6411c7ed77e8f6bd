"""The arm-suite train command: what it writes, and its bad input."""
import json

import pytest
import torch

from fdp_lite.__main__ import main
from fdp_lite.checkpoint import load_checkpoint, save_checkpoint
from fdp_lite.data import collect
from fdp_lite.evaluate import evaluate
from fdp_lite.experiments import train
from fdp_lite.policies import PolicyConfig, make_policy


@pytest.fixture(scope="module")
def demos_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("demos")
    for task in ("reach", "cube-blue"):
        collect(task, 3, seed=0, out=d / f"{task}.npz", progress=False)
    return d


def test_train_writes_checkpoint_and_log(demos_dir, tmp_path):
    out = tmp_path / "fdp.pt"
    log = train("reach", "fdp", "fast", seed=0, out=out, demos_dir=demos_dir, progress=False)
    saved = json.loads((tmp_path / "fdp.pt.log.json").read_text())
    assert saved["steps"] == len(saved["loss"]) == 20 and saved["val_episodes"] == 1
    assert [v["step"] for v in saved["val_mse"]] == [10, 20]
    policy = load_checkpoint(out, kind="fdp")
    assert policy.num_params() == log["params"] and policy.extra["tasks"] == ["reach"]
    assert not torch.allclose(policy.normalizer.obs_scale, torch.ones(32))  # fitted to the demonstrations


def test_held_out_tasks_for_pretraining_warn(demos_dir, tmp_path):
    with pytest.warns(UserWarning, match=r"tasks: \['cube-blue'\] are held out for adaptation"):
        train("reach,cube-blue", "dp", "fast", out=tmp_path / "dp.pt", demos_dir=demos_dir, progress=False)


def test_no_demonstrations_found(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"demos: no demonstrations found for task 'stack'"):
        train("stack", "dp", "fast", out=tmp_path / "dp.pt", demos_dir=tmp_path, progress=False)
    with pytest.raises(SystemExit) as e:  # the CLI turns it into a usage error
        main(["train", "--tasks", "stack", "--policy", "dp", "--budget", "fast", "--demos", str(tmp_path)])
    assert e.value.code == 2


def test_unknown_task_and_policy(tmp_path):
    with pytest.raises(ValueError, match="task: got 'lift'"):
        train("lift", "dp", "fast", out=tmp_path / "x.pt", progress=False)
    with pytest.raises(ValueError, match=r"policy: got 'gpt', expected one of"):
        train("reach", "gpt", "fast", out=tmp_path / "x.pt", progress=False)


def test_checkpoint_of_another_policy_type(tmp_path):
    path = save_checkpoint(tmp_path / "sdp.pt", make_policy("sdp", PolicyConfig(obs_dim=32, action_dim=7, width=16)))
    with pytest.raises(ValueError, match=r"kind: got a 'sdp' checkpoint .* expected 'fdp'"):
        load_checkpoint(path, kind="fdp")


def test_checkpoint_with_mismatched_observation_size():
    policy = make_policy("dp", PolicyConfig(obs_dim=30, action_dim=7, width=16))
    with pytest.raises(ValueError, match=r"got a policy with obs_dim 30, action_dim 7, expected obs_dim 32"):
        evaluate(policy, "reach", 1, progress=False)
