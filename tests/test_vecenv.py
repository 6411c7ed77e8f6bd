"""Environments stepped in worker processes (fdp_lite.vecenv): the evaluator gives the same results
with workers=2 as in one process (the same observation batches reach the policy), worker errors and
deaths are raised in the main process instead of hanging, and bad `workers` are usage errors."""
import os
import signal

import numpy as np
import pytest
import torch

from fdp_lite import evaluate as ev
from fdp_lite import vecenv
from fdp_lite.envs import OBS_LAYOUT
from fdp_lite.policies import PolicyConfig, make_policy


@pytest.fixture
def no_hang():
    """Fail (instead of hanging the suite) if a test runs over 60 s."""
    def alarm(signum, frame):
        raise TimeoutError("test_vecenv: over 60 s, a worker reply never came")
    old = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(60)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, old)


class Recording:
    """A fdp_lite policy that keeps every observation batch it is given and every chunk it returns."""

    def __init__(self, policy):
        self.policy, self.config = policy, policy.config
        self.obs, self.actions = [], []

    @property
    def device(self):
        return self.policy.device

    def eval(self):
        self.policy.eval()
        return self

    def predict_action(self, obs, generator=None, **options):
        actions = self.policy.predict_action(obs, generator=generator, **options)
        self.obs.append(obs.clone())
        self.actions.append(actions.clone())
        return actions


class ReachMarker(torch.nn.Module):
    """A deterministic policy-shaped stand-in in the "ee" action space: the pinch site to the reach
    marker, so episodes succeed at different steps, mid-chunk, and drop out of the batch."""

    def __init__(self):
        super().__init__()
        self.config = PolicyConfig(obs_dim=55, action_dim=5, n_obs_steps=2, horizon=16, n_action_steps=8,
                                   action_space="ee")
        self.w = torch.nn.Parameter(torch.zeros(1))

    @property
    def device(self):
        return self.w.device

    def predict_action(self, obs, generator=None):
        marker = obs[:, -1, OBS_LAYOUT["marker"]][:, 1:]
        chunk = torch.cat([marker, torch.zeros(len(obs), 1), -torch.ones(len(obs), 1)], -1)
        return chunk[:, None].repeat(1, self.config.n_action_steps, 1)


def small_policy():
    torch.manual_seed(0)
    cfg = PolicyConfig(obs_dim=55, action_dim=7, width=32, depth=1, num_components=2, num_inference_steps=2)
    return make_policy("fdp", cfg)


def test_workers_give_the_in_process_results(no_hang):
    policy = small_policy()
    runs = {}
    for workers in (1, 2):
        rec = Recording(policy)
        runs[workers] = (ev.evaluate(rec, "cube-red", episodes=4, seed=3, progress=False, workers=workers), rec)
    (one, rec1), (two, rec2) = runs[1], runs[2]
    assert one["workers"] == 1 and two["workers"] == 2
    same = ("successes", "success", "episode_lengths", "seeds", "policy_calls", "episodes", "success_rate", "ci95")
    assert {k: two[k] for k in same} == {k: one[k] for k in same}
    assert set(two) == set(one)
    # the same observation batches, in the same order, reached the policy: the same noise, the same chunks
    assert len(rec1.obs) == len(rec2.obs) == one["policy_calls"]
    assert all(torch.equal(a, b) for a, b in zip(rec1.obs, rec2.obs))
    assert all(torch.equal(a, b) for a, b in zip(rec1.actions, rec2.actions))
    assert rec1.obs[0].shape[0] == 4  # one call for all live episodes
    # the pool is built once and reused; its workers never imported torch
    vec = vecenv.vector_env("cube-red", 4, "joint", 2)
    pids = vec.pids
    again = ev.evaluate(policy, "cube-red", episodes=4, seed=3, progress=False, workers=2)
    assert vecenv.vector_env("cube-red", 4, "joint", 2).pids == pids
    assert again["episode_lengths"] == one["episode_lengths"]
    assert [w["torch_imported"] for w in vec.info()] == [False, False]
    assert [w["ids"] for w in vec.info()] == [[0, 2], [1, 3]]  # dealt in turn


def test_episodes_that_end_mid_chunk_drop_out_alike(no_hang):
    runs = {}
    for workers in (1, 2):
        rec = Recording(ReachMarker())
        runs[workers] = (ev.evaluate(rec, "reach", episodes=3, seed=11, progress=False, workers=workers), rec)
    (one, rec1), (two, rec2) = runs[1], runs[2]
    assert two["workers"] == 2 and one["success"] == [True] * 3
    assert len(set(one["episode_lengths"])) > 1 and any(n % 8 for n in one["episode_lengths"])
    for k in ("success", "episode_lengths", "policy_calls"):
        assert two[k] == one[k], k
    assert [len(o) for o in rec2.obs] == [len(o) for o in rec1.obs]  # the batch shrinks as episodes end
    assert all(torch.equal(a, b) for a, b in zip(rec1.obs, rec2.obs))


def test_experts_step_in_process():
    r = ev.evaluate("expert", "reach", episodes=2, seed=1000, progress=False, workers=2)
    assert r["workers"] == 1 and r["successes"] == 2


def test_a_worker_error_is_raised_here_with_its_traceback(no_hang):
    vec = vecenv.vector_env("cube-red", 4, "joint", 2)  # the pool of the test above (or a new one)
    obs = vec.reset({1: 5, 2: 6})
    assert set(obs) == {1, 2} and obs[1].shape == (55,)
    with pytest.raises(vecenv.WorkerError, match=r"ValueError in worker 1 .*action: got shape \(3,\)") as e:
        vec.step_chunks({1: np.zeros((2, 3), np.float32), 2: np.tile(obs[2][:7], (2, 1))})
    assert isinstance(e.value, ValueError)  # as the env's own error would be in process
    assert "Traceback" in e.value.worker_traceback and "_check_action" in e.value.worker_traceback
    # the pool stays usable: every worker replied before the error was raised (worker 0 did step
    # episode 2 through its 2 actions: an error stops the evaluation, not the other workers)
    out = vec.step_chunks({2: np.tile(obs[2][:7], (3, 1))})
    observations, ok, done, t = out[2]
    assert len(observations) == 3 and not ok and not done and t == 2 + 3
    with pytest.raises(ValueError, match=r"environment id: got 9"):
        vec.step_chunks({9: np.zeros((1, 7))})
    # through the evaluator: a policy whose chunks have the wrong width fails as it does in process
    bad = Recording(small_policy())
    bad.predict_action = lambda obs, generator=None: torch.zeros(len(obs), 8, 3)
    for workers in (2, 1):
        with pytest.raises(ValueError, match=r"action: got shape \(3,\), expected \(7,\)"):
            ev.evaluate(bad, "cube-red", episodes=4, seed=0, progress=False, workers=workers)


def test_a_dead_worker_is_an_error_not_a_hang(no_hang):
    with vecenv.VecEnv("reach", 2, workers=2) as vec:
        vec.reset({0: 0, 1: 1})
        os.kill(vec.pids[1], signal.SIGKILL)
        with pytest.raises(vecenv.WorkerError, match=r"worker 1 .* died \(signal 9\)"):
            vec.step_chunks({0: np.zeros((1, 7)), 1: np.zeros((1, 7))})
        assert vec.closed
        with pytest.raises(RuntimeError, match="used after close"):
            vec.reset({0: 0})


@pytest.mark.parametrize("workers", [0, -1, "2", 1.5, True])
def test_bad_workers_are_value_errors(workers):
    with pytest.raises(ValueError, match=r"workers: got"):
        ev.evaluate("expert", "reach", episodes=2, seed=0, progress=False, workers=workers)
    with pytest.raises(ValueError, match=r"workers: got"):
        vecenv.VecEnv("reach", 2, workers=workers)
