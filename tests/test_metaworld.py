"""The MetaWorld suite's environments, experts and demonstrations (fdp_lite.envs.metaworld_suite,
collected by fdp_lite.data.collect)."""
import numpy as np
import pytest

from fdp_lite.data import collect, load_demos
from fdp_lite.envs import metaworld_suite as mw


def test_an_environment_of_an_unknown_task_is_refused():
    with pytest.raises(ValueError, match=r"task: got 'door-opn', expected a MetaWorld task"):
        mw.MetaWorldEnv("door-opn")


def test_metaworlds_experts_have_no_modes_to_fix():
    with pytest.raises(ValueError, match=r"mode: got 0, expected None \(MetaWorld's experts have one way"):
        mw.METAWORLD.make_expert("door-open", mode=0)


def test_a_demonstration_records_the_observations_a_policy_sees_on_the_door_tasks():
    """MetaWorld's door-close policy shifts the handle position inside the observation it is given:
    the recorded observations are the environment's own (replaying the actions gives them again), and
    the environment's observation is left as it was."""
    demos = collect("door-close", 1, seed=0, progress=False)["demos"]
    env, expert = mw.MetaWorldEnv("door-close"), mw.METAWORLD.make_expert("door-close")
    seen = [env.reset(seed=0).copy()]
    before = env.observation()
    expert.act(env)
    assert np.array_equal(env.obs, before)
    for action in demos.action[:-1]:
        seen.append(env.step(action)[0].copy())
    assert np.array_equal(demos.obs, np.stack(seen))
    assert mw.METAWORLD.demos_version == 3


def test_a_seed_is_one_episode_and_seed_blocks_are_other_variations():
    env = mw.MetaWorldEnv("drawer-open")
    a, b = env.reset(seed=3), env.reset(seed=3)
    assert a.shape == (mw.OBS_DIM,) and a.dtype == np.float32 and np.array_equal(a, b)
    assert env.variation == (0, 3)
    other = env.reset(seed=3 + mw.VARIATIONS)  # variation 3 of the next block: other positions
    assert env.variation == (1, 3) and not np.allclose(other[-3:], a[-3:])
    obs, ok, done, info = env.step(np.zeros(4))
    assert env.t == 1 and not done and info["task"] == "drawer-open"
    with pytest.raises(ValueError, match=r"action: got shape \(7,\), expected \(4,\)"):
        env.step(np.zeros(7))
    with pytest.raises(ValueError, match=r"seed: got -1"):
        env.reset(seed=-1)


def test_variations_kept_on_disk_are_metaworlds_own(tmp_path, monkeypatch):
    """A block of variations read back from build/cache/ is the Task list MetaWorld's MT1 makes; a
    file that does not unpickle is made again."""
    import metaworld

    monkeypatch.setenv("FDP_BUILD_DIR", str(tmp_path))
    monkeypatch.setattr(mw, "_VARIATIONS", {})
    made = mw.variations("door-close", 7)
    [path] = (tmp_path / "cache").glob("metaworld-*/door-close_7.pkl")
    monkeypatch.setattr(mw, "_VARIATIONS", {})
    assert mw.variations("door-close", 7) == made == metaworld.MT1("door-close-v3", seed=7).train_tasks
    path.write_bytes(b"cut off")
    monkeypatch.setattr(mw, "_VARIATIONS", {})
    assert mw.variations("door-close", 7) == made and path.read_bytes() != b"cut off"


def test_demonstrations_keep_only_successes_and_record_the_expert_rate(tmp_path):
    s = collect("window-close", 2, seed=0, out=tmp_path / "w.npz", progress=False)
    assert s["successes"] == 2 and 0 < s["expert_success_rate"] <= 1 and s["episodes_tried"] >= 2
    demos = load_demos(tmp_path / "w.npz")
    assert demos.n_episodes == 2 and demos.obs.shape[1] == mw.OBS_DIM and demos.action.shape[1] == mw.ACTION_DIM
    assert list(demos.tasks) == ["window-close"] * 2 and demos.metadata["suite"] == "metaworld"
    # replaying the recorded actions from the same seed reaches success again
    env = mw.MetaWorldEnv("window-close")
    first = demos.episode(0)
    env.reset(seed=int(demos.seeds[0]))
    for action in first["action"]:
        _, ok, done, _ = env.step(action)
    assert ok and done


def test_an_expert_that_cannot_produce_the_demonstrations_is_a_clear_error(monkeypatch):
    monkeypatch.setattr(mw.MetaWorldExpert, "act", lambda self, env: np.zeros(4, np.float32))  # never succeeds
    monkeypatch.setattr(mw, "MAX_STEPS", 20)
    with pytest.raises(ValueError, match=r"collect door-open: the expert succeeded in 0 of 2 episodes .*expected 1"):
        collect("door-open", 1, max_tries=2, progress=False)


@pytest.mark.background  # long: run beside the session (tests/conftest.py)
def test_the_batched_evaluator_runs_metaworld_tasks_in_and_out_of_process():
    import torch

    from fdp_lite.evaluate import evaluate
    from fdp_lite.policies import PolicyConfig, make_policy

    expert = evaluate("expert", "door-close", 3, seed=0, progress=False)
    assert expert["successes"] == 3 and expert["ci95"][1] == 1.0
    torch.manual_seed(0)
    policy = make_policy("dp", PolicyConfig(obs_dim=mw.OBS_DIM, action_dim=mw.ACTION_DIM, width=32, depth=1,
                                            num_inference_steps=2, action_space="delta"))
    one, two = (evaluate(policy, "door-close", 2, seed=0, progress=False, workers=w) for w in (1, 2))
    assert two["workers"] == 2 and one["episode_lengths"] == two["episode_lengths"]
    assert one["success"] == two["success"]


def test_a_policy_of_the_other_suite_is_refused():
    from fdp_lite.evaluate import evaluate
    from fdp_lite.policies import PolicyConfig, make_policy

    arm_sized = make_policy("dp", PolicyConfig(obs_dim=55, action_dim=7, width=16, depth=1))
    for workers in (1, 2):
        with pytest.raises(ValueError, match=r"'joint' action space, expected one of delta for task 'hammer' \(of "
                                             r"the metaworld suite; a policy trained on another suite cannot run it"):
            evaluate(arm_sized, "hammer", 2, progress=False, workers=workers)
    metaworld_sized = make_policy("dp", PolicyConfig(obs_dim=39, action_dim=4, width=16, depth=1,
                                                     action_space="delta"))
    with pytest.raises(ValueError, match=r"'delta' action space, expected one of joint, ee for task 'cube-red' "
                                         r"\(of the arm suite"):
        evaluate(metaworld_sized, "cube-red", 1, progress=False)
    mislabelled = make_policy("dp", PolicyConfig(obs_dim=55, action_dim=7, width=16, depth=1, action_space="delta"))
    with pytest.raises(ValueError, match=r"expected obs_dim 39, action_dim 4 for task 'hammer' \(of the metaworld"):
        evaluate(mislabelled, "hammer", 1, progress=False, workers=1)
    with pytest.raises(ValueError, match=r"task: got 'hamer'"):
        evaluate("expert", "hamer", 1, progress=False)


def test_videos_of_metaworld_episodes_are_refused_clearly(tmp_path):
    from fdp_lite.evaluate import evaluate

    with pytest.raises(ValueError, match=r"video_dir: got .* for the MetaWorld task 'hammer', expected None"):
        evaluate("expert", "hammer", 1, video_dir=tmp_path, progress=False)


def test_render_and_collect_take_metaworld_tasks(tmp_path, capsys):
    import json

    from fdp_lite.__main__ import main

    assert main(["render", "--task", "window-close", "--seed", "3", "--out", str(tmp_path / "w.html")]) == 0
    assert "success True" in capsys.readouterr().out and (tmp_path / "w.html").exists()
    assert main(["collect", "--task", "window-close", "--episodes", "1", "--out", str(tmp_path / "w.npz"),
                 "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["successes"] == 1
