"""Environments stepped in worker processes (fdp_lite.vecenv): the evaluator gives the same results
with workers=2 as in one process (the same observation batches reach the policy; VecEnv and the
in-process LocalVecEnv answer alike), the suite is resolved once and passed down, the workers import
no torch and need no main guard, worker errors and deaths are raised in the main process instead of
hanging, and bad `workers` are usage errors."""
import os
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch

from fdp_lite import evaluate as ev
from fdp_lite import vecenv
from fdp_lite.envs import OBS_LAYOUT, suite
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


def test_the_in_process_and_worker_vec_envs_answer_alike(no_hang):
    """LocalVecEnv and VecEnv: the same reset / step_chunks answers, and `_run` gives the same results
    (and the same observation batches to the policy) on either."""
    with vecenv.VecEnv("reach", 3, "ee", workers=2) as far:
        near = vecenv.LocalVecEnv(ev.env_pool("reach", 3, "ee"))
        assert (near.task, near.n, near.obs_dim, near.action_dim) == (far.task, far.n, far.obs_dim, far.action_dim)
        seeds = {0: 4, 2: 6, 1: 5}
        a, b = near.reset(seeds), far.reset(seeds)
        assert set(a) == set(b) == {0, 1, 2} and all(np.array_equal(a[i], b[i]) for i in a)
        chunks = {i: np.tile(np.r_[a[i][OBS_LAYOUT["marker"]][1:], 0.0, -1.0], (4, 1)) for i in (2, 0)}
        a, b = near.step_chunks(chunks), far.step_chunks(chunks)
        assert list(a) == [2, 0]  # in the order given
        for i in chunks:
            assert a[i][1:] == b[i][1:] and len(a[i][0]) == len(b[i][0]) == 4
            assert all(np.array_equal(x, y) and x.dtype == y.dtype == np.float32 for x, y in zip(a[i][0], b[i][0]))
        runs = []
        for vec in (near, far):
            rec = Recording(ReachMarker())
            plan = ev._Plan(seed=11, n=3, at_once=3)
            runs.append((ev._run(ev.PolicyAgent(rec, seed=0, suite=suite("arm")), vec, plan), rec))
        (one, rec1), (two, rec2) = runs
        assert one["workers"] == 1 and two["workers"] == 2 and one["success"] == [True] * 3
        timing = ("seconds", "agent_seconds", "workers")
        assert {k: v for k, v in one.items() if k not in timing} == {k: v for k, v in two.items() if k not in timing}
        assert len(rec1.obs) == len(rec2.obs) and all(torch.equal(x, y) for x, y in zip(rec1.obs, rec2.obs))


def test_a_local_vec_env_may_share_one_environment_between_ids_played_in_turn():
    env = ev.env_pool("reach", 1)[0]
    vec = vecenv.LocalVecEnv(dict.fromkeys(range(3), env))
    assert vec.n == 3 and vec.envs[2] is env and set(vec.reset({1: 0})) == {1}
    with pytest.raises(ValueError, match=r"environment ids: got \[0, 2\], ids that share one environment"):
        vec.reset({0: 0, 2: 1})
    with pytest.raises(ValueError, match=r"environment id: got 3, expected an integer in \[0, 3\)"):
        vec.step_chunks({3: np.zeros((1, 7))})
    frames = []
    vec = vecenv.LocalVecEnv([env], hooks=[lambda i, e: frames.append((i, e.t))])
    vec.reset({0: 0})
    vec.step_chunks({0: np.zeros((3, 7), np.float32)})
    assert frames == [(0, 0), (0, 1), (0, 2), (0, 3)]  # after the reset and after each executed action
    vec.close()
    with pytest.raises(RuntimeError, match="used after close"):
        vec.reset({0: 0})


def test_the_suite_is_resolved_once_and_passed_down(monkeypatch, no_hang):
    arm = suite("arm")

    def no(task, given=None):  # the caller's suite passes through; a lookup of the task fails
        if given is None:
            raise AssertionError(f"the suite of {task!r} derived again below evaluate")
        return suite(given)

    monkeypatch.setattr(ev, "suite_of_task", no)
    monkeypatch.setattr(vecenv, "suite_of_task", no)
    for workers in (1, 2):
        r = ev.evaluate(ReachMarker(), "reach", episodes=2, seed=11, progress=False, workers=workers, suite=arm)
        assert r["workers"] == workers and r["success"] == [True, True]
    assert ev.evaluate_sequential("expert", "reach", 1, seed=0, progress=False, suite="arm")["successes"] == 1
    with vecenv.VecEnv("reach", 1, workers=1, suite=arm) as vec:
        assert vec.suite is arm and vec.reset({0: 3})[0].shape == (55,)
    with pytest.raises(ValueError, match=r"task: got 'reach', expected a MetaWorld task: door-open"):
        ev.evaluate("expert", "reach", 1, progress=False, suite="metaworld")


def test_workers_import_no_torch_and_scripts_need_no_main_guard(tmp_path):
    """A fresh process imports fdp_lite.vecenv and fdp_lite.envs without torch; a script that starts
    workers at top level (no `if __name__ == "__main__":`) runs once, and its workers import no torch."""
    check = "import sys, fdp_lite.vecenv, fdp_lite.envs; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", check], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False"]
    script = tmp_path / "no_guard.py"
    script.write_text(textwrap.dedent("""
        import torch
        from fdp_lite.vecenv import VecEnv
        print("script ran")
        with VecEnv("reach", 2, workers=2) as vec:
            print([w["torch_imported"] for w in vec.info()])
    """))
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120,
                         cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    assert out.returncode == 0, out.stderr
    assert out.stdout.split("\n")[:2] == ["script ran", "[False, False]"]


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
