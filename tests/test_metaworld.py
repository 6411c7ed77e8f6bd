"""The MetaWorld suite's environments, experts and demonstrations (fdp_lite.envs.metaworld_suite)."""
import numpy as np
import pytest

from fdp_lite.data.demos import load_demos
from fdp_lite.envs import metaworld_suite as mw


def test_unknown_task_names_list_the_known_ones():
    with pytest.raises(ValueError, match=r"task: got 'door-opn', expected a MetaWorld task: door-open, drawer-open"):
        mw.MetaWorldEnv("door-opn")
    with pytest.raises(ValueError, match=r"window-open"):
        mw.collect_metaworld("cube-red", 1)
    assert mw.split_of("hammer") == "pretrain" and mw.split_of("disassemble") == "adapt"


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


def test_demonstrations_keep_only_successes_and_record_the_expert_rate(tmp_path):
    s = mw.collect_metaworld("window-close", 2, seed=0, out=tmp_path / "w.npz", progress=False)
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
        mw.collect_metaworld("door-open", 1, max_tries=2, progress=False)
