"""Batched evaluation on the arm tasks: Wilson intervals, experts through the evaluator, batched ==
sequential for a deterministic agent, an image policy's image history, videos, and bad checkpoints."""
import json
from collections import deque

import numpy as np
import pytest
import torch

from fdp_lite import evaluate as ev
from fdp_lite.__main__ import main
from fdp_lite.checkpoint import save_checkpoint
from fdp_lite.envs import OBS_LAYOUT, arm
from fdp_lite.policies import PolicyConfig, make_policy


def test_wilson_interval_known_values():
    # reference values: statsmodels.stats.proportion.proportion_confint(k, n, method="wilson")
    for k, n, lo, hi in ((0, 10, 0.0, 0.27753), (5, 10, 0.23659, 0.76341), (10, 10, 0.72247, 1.0),
                         (45, 50, 0.78640, 0.95653), (1, 40, 0.00443, 0.12882)):
        got = ev.wilson_interval(k, n)
        assert got == pytest.approx((lo, hi), abs=1e-4), (k, n)
    with pytest.raises(ValueError, match="n: got 0"):
        ev.wilson_interval(0, 0)
    with pytest.raises(ValueError, match="successes: got 11"):
        ev.wilson_interval(11, 10)


class TowardTarget(torch.nn.Module):
    """A deterministic stand-in policy: joint targets from the last two observations (so the
    history matters), gripper open. Shaped like a fdp_lite policy."""

    def __init__(self, To=2, Ta=8):
        super().__init__()
        self.config = PolicyConfig(obs_dim=55, action_dim=7, n_obs_steps=To, horizon=16, n_action_steps=Ta)
        self.w = torch.nn.Parameter(torch.zeros(1))
        self.calls = []

    @property
    def device(self):
        return self.w.device

    def predict_action(self, obs, generator=None):
        self.calls.append(obs.shape[0])
        q = obs[:, -1, OBS_LAYOUT["arm_qpos"]]
        dq = obs[:, -1, OBS_LAYOUT["arm_qpos"]] - obs[:, 0, OBS_LAYOUT["arm_qpos"]]
        drift = 0.05 * torch.sin(obs[:, -1, OBS_LAYOUT["marker"]].sum(-1, keepdim=True) * 10)
        steps = torch.arange(1, self.config.n_action_steps + 1)[None, :, None]
        arm = q[:, None] + 0.5 * dq[:, None] + drift[:, None] * steps
        return torch.cat([arm, -torch.ones(obs.shape[0], self.config.n_action_steps, 1)], -1)


def test_expert_through_the_evaluator_succeeds():
    r = ev.evaluate("expert", "cube-red", episodes=5, seed=1000, progress=False)
    assert r["success_rate"] >= 0.8, r
    assert r["episodes"] == 5 and len(r["episode_lengths"]) == 5
    lo, hi = r["ci95"]
    assert lo <= r["success_rate"] <= hi
    assert r["seeds"] == list(range(1000, 1005))
    assert r["policy_calls"] == max(r["episode_lengths"])  # experts: one call per step for all live episodes


@pytest.mark.parametrize("agent", ["expert", "policy"])
def test_batched_and_sequential_agree_for_a_deterministic_agent(agent):
    make = (lambda: "expert") if agent == "expert" else TowardTarget
    keys = ("successes", "episode_lengths", "success", "seeds")
    a, b = make(), make()
    batched = ev.evaluate(a, "reach", episodes=4, seed=7, progress=False)
    seq = ev.evaluate_sequential(b, "reach", episodes=4, seed=7, progress=False)
    assert {k: batched[k] for k in keys} == {k: seq[k] for k in keys}
    if agent == "policy":
        # one policy call per chunk for all live episodes: batch 4 at the first call, 1 per call sequentially
        assert a.calls[0] == 4 and max(a.calls) == 4 and set(b.calls) == {1}
        assert batched["policy_calls"] < seq["policy_calls"]
        assert batched["episode_lengths"] == [arm.MAX_STEPS] * 4  # this stand-in never reaches: every episode runs out


def test_a_real_policy_runs_batched_with_its_history(tmp_path):
    cfg = PolicyConfig(obs_dim=55, action_dim=7, width=32, depth=1, num_components=2, num_inference_steps=2)
    torch.manual_seed(0)
    policy = make_policy("fdp", cfg)
    r1 = ev.evaluate(policy, "reach", episodes=3, seed=0, progress=False)
    r2 = ev.evaluate(policy, "reach", episodes=3, seed=0, progress=False)
    assert r1["episode_lengths"] == r2["episode_lengths"]  # seeded sampling noise: reproducible
    assert r1["policy_calls"] == -(-max(r1["episode_lengths"]) // cfg.n_action_steps)


class ImageTowardTarget(TowardTarget):
    """TowardTarget with a camera: it keeps every image history it is given."""

    def __init__(self):
        super().__init__(To=2, Ta=8)
        self.config = self.config.replace(image_shape=(3, 84, 84))
        self.images = []

    def predict_action(self, obs, generator=None, image=None):
        self.images.append(image.clone())
        return super().predict_action(obs, generator)


def test_an_image_policy_sees_the_image_after_each_executed_action(monkeypatch):
    """The in-process environments step a whole chunk before the agent observes it: the images of
    the history are still the ones after each action (taken by PolicyAgent.watch, a LocalVecEnv hook).
    The camera is a stand-in (rendering takes ~0.2 s here): an image that encodes the step and the joints."""
    def image_obs(self):
        img = np.zeros((3, 84, 84), np.uint8)
        state = np.concatenate([[self.t], self.physics.data.qpos]).astype(np.float32)
        img.flat[:4 * len(state)] = np.frombuffer(state.tobytes(), np.uint8)
        return img

    monkeypatch.setattr(arm.ArmEnv, "image_obs", image_obs)
    env = arm.make_env("reach")
    reference = ImageTowardTarget()
    expected = []  # per seed, per call: the (To, 3, 84, 84) image history, by hand, one step at a time
    for seed in (7, 8):
        obs = env.reset(seed=seed)
        history, images, calls, done = deque([obs] * 2, maxlen=2), deque([env.image_obs()] * 2, maxlen=2), [], False
        while not done:
            image = torch.as_tensor(np.stack(images))[None]
            chunk = reference.predict_action(torch.as_tensor(np.stack(history))[None], image=image)[0].numpy()
            calls.append(image[0])
            for a in chunk:
                obs, _, done, _ = env.step(a)
                history.append(obs)
                images.append(env.image_obs())
                if done:
                    break
        expected.append(calls)
    batched, seq = ImageTowardTarget(), ImageTowardTarget()
    rb = ev.evaluate(batched, "reach", episodes=2, seed=7, progress=False, workers=2)
    rs = ev.evaluate_sequential(seq, "reach", episodes=2, seed=7, progress=False)
    assert rb["workers"] == 1 and rb["episode_lengths"] == rs["episode_lengths"] == [arm.MAX_STEPS] * 2
    assert len(seq.images) == len(expected[0]) + len(expected[1])
    assert all(torch.equal(a[0], b) for a, b in zip(seq.images, expected[0] + expected[1]))
    assert all(torch.equal(a, torch.stack(b)) for a, b in zip(batched.images, zip(*expected)))
    assert not torch.equal(expected[0][1][0], expected[0][1][1])  # the images do follow the steps


def test_metaworld_videos_are_refused_naming_video_dir(tmp_path):
    for fn in (ev.evaluate, ev.evaluate_sequential):
        with pytest.raises(ValueError, match=r"video_dir: got .* for the MetaWorld task 'door-open', expected None"):
            fn("expert", "door-open", 1, video_dir=tmp_path, progress=False)


def test_video_of_the_first_episode(tmp_path):
    r = ev.evaluate("expert", "reach", episodes=2, seed=1000, video_dir=tmp_path, video_episodes=1, progress=False)
    assert len(r["videos"]) == 1
    import cv2

    cap = cv2.VideoCapture(r["videos"][0])
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    ok, frame = cap.read()
    cap.release()
    assert ok and frame.shape == (240, 320, 3) and frame.std() > 5
    assert n == r["episode_lengths"][0] + 1  # the first observation and one frame per step


def test_eval_command_json(capsys):
    assert main(["eval", "--checkpoint", "expert", "--tasks", "reach", "--episodes", "3", "--seed", "5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    (r,) = out["results"]
    assert r["task"] == "reach" and r["episodes"] == 3 and len(r["ci95"]) == 2


def test_checkpoint_of_the_wrong_size_is_a_clear_error(tmp_path, capsys):
    path = save_checkpoint(tmp_path / "small.pt", make_policy("dp", PolicyConfig(obs_dim=10, action_dim=7, width=16,
                                                                                 depth=1)))
    with pytest.raises(ValueError,
                       match=r"checkpoint: got a policy with obs_dim 10, action_dim 7, expected obs_dim 55"):
        ev.evaluate(ev.load_agent(str(path)), "reach", episodes=1, seed=0, progress=False)
    with pytest.raises(SystemExit) as e:
        main(["eval", "--checkpoint", str(path), "--tasks", "reach", "--episodes", "1"])
    assert e.value.code == 2 and "obs_dim 10" in capsys.readouterr().err


def test_bad_eval_arguments_are_usage_errors(tmp_path, capsys):
    for argv, message in ((["--checkpoint", "expert", "--tasks", "reach", "--episodes", "0"], "--episodes: got 0"),
                          (["--checkpoint", "expert", "--tasks", "reach,nope"], "task: got 'nope', expected an arm"),
                          (["--checkpoint", str(tmp_path / "none.pt"), "--tasks", "reach"], "--checkpoint: got"),
                          (["--checkpoint", "expert", "--tasks", "reach", "--episodes", "100000000"],
                           "--episodes: got 100000000, expected at most 1000"),
                          (["--checkpoint", "expert", "--tasks", "reach,door-open", "--episodes", "1"],  # before reach
                           "tasks of the arm and MetaWorld suites, expected tasks of one suite")):
        with pytest.raises(SystemExit) as e:
            main(["eval", *argv])
        assert e.value.code == 2
        assert message in capsys.readouterr().err
    with pytest.raises(ValueError, match="agent: got 'random'"):
        ev.evaluate("random", "reach", episodes=1, seed=0, progress=False)
    with pytest.raises(ValueError, match="episodes: got 1001, expected an integer from 1 to 1000"):
        ev.evaluate("expert", "reach", episodes=1001, seed=0, progress=False)


def test_truncated_checkpoint_is_a_usage_error_naming_the_file(tmp_path, capsys):
    path = save_checkpoint(tmp_path / "cut.pt", make_policy("dp", PolicyConfig(obs_dim=55, action_dim=7, width=16,
                                                                               depth=1)))
    path.write_bytes(path.read_bytes()[:300])
    with pytest.raises(SystemExit) as e:
        main(["eval", "--checkpoint", str(path), "--tasks", "reach", "--episodes", "1"])
    err = capsys.readouterr().err
    assert e.value.code == 2 and f"checkpoint {path}" in err and "truncated or corrupted" in err
    assert "Traceback" not in err


def test_building_many_environments_shows_a_bar(monkeypatch, capsys):
    monkeypatch.setattr(ev, "_POOL", {})
    assert len(ev.env_pool("reach", 21, progress=True)) == 21
    assert "build reach environments" in capsys.readouterr().err
    assert len(ev.env_pool("reach", 21, progress=True)) == 21 and not capsys.readouterr().err  # built once


def test_the_pool_drops_other_tasks_environments_beyond_its_limit(monkeypatch):
    monkeypatch.setattr(ev, "_POOL", {})
    monkeypatch.setattr(ev, "POOL_LIMIT", 5)
    reach = ev.env_pool("reach", 3)
    assert ev.env_pool("reach", 3) == reach and len(ev._POOL) == 1  # reused
    ev.env_pool("stack", 2)  # 3 + 2 <= 5: both kept
    assert {k[0] for k in ev._POOL} == {"reach", "stack"}
    ev.env_pool("cube-red", 3)  # 5 + 3 > 5: the others are dropped first
    assert {k[0] for k in ev._POOL} == {"cube-red"} and ev.env_pool("reach", 1)[0] is not reach[0]


def test_a_noisy_agent_sees_noisy_observations_and_no_noise_changes_nothing():
    """NoisyAgent: what the policy sees is perturbed by the given σ, the environment is not; σ = 0
    gives the plain agent's episodes exactly."""
    seen = []

    class Recording(ev.PolicyAgent):
        def observe(self, i, obs):
            seen.append(np.array(obs))
            super().observe(i, obs)

    policy = TowardTarget()
    plain = ev.evaluate(policy, "reach", 2, seed=5, progress=False, workers=1)
    quiet = ev.evaluate(ev.NoisyAgent(ev.PolicyAgent(policy, 5), 0.0), "reach", 2, seed=5, progress=False, workers=1)
    assert quiet["episode_lengths"] == plain["episode_lengths"] and quiet["success"] == plain["success"]
    noisy = ev.NoisyAgent(Recording(policy, 5), 0.05, seed=1)
    env = arm.ArmEnv("reach")
    obs = env.reset(5)
    noisy.reset(0, env, obs, 5)
    noisy.observe(0, obs)
    assert 0.02 < float(np.std(seen[0] - obs)) < 0.08 and noisy.config is policy.config
    for bad in (-0.1, float("nan"), True):
        with pytest.raises(ValueError, match=r"sigma: got .*, expected a finite number >= 0"):
            ev.NoisyAgent(ev.PolicyAgent(policy, 0), bad)
