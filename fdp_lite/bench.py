"""Performance figures, measured side by side in one run (these machines are noisy).

FDP's K components run as one K-member network. This compares that with the same K
components evaluated as a Python loop of K separate denoisers (same weights, same outputs),
and FDP K=4 with DP made of one component of the same width.

With `arm=True` (the default) it also evaluates one policy (an untrained FDP with the arm task's
sizes, so every episode runs to the time limit and both runs do the same work) on 40 episodes of
an arm task, batched (`fdp_lite.evaluate.evaluate`: one policy call per chunk for all live
episodes) and one episode at a time (`evaluate_sequential`), and reports both wall times and the
ratio, with how much of each was spent in the policy (the rest is physics, equal in both).
"""
import platform
import statistics
import time

import torch
from torch import nn

from .nets import take_member
from .policies import FactorizedDiffusionPolicy, PolicyConfig, make_policy

# an arm-task-sized policy: joints + object poses, 7-dim actions, the paper's windows
BENCH_CONFIG = dict(obs_dim=55, action_dim=7, n_obs_steps=2, horizon=16, n_action_steps=8, width=256, depth=3,
                    num_components=4, sampler="ddim", num_inference_steps=10)


class LoopFDP(FactorizedDiffusionPolicy):
    """FDP whose components are K separate networks called one after another."""

    def __init__(self, fdp):
        super().__init__(fdp.config)
        self.load_state_dict(fdp.state_dict())
        self.singles = nn.ModuleList(take_member(fdp.components, i) for i in range(fdp.num_components))
        del self.components

    @property
    def num_components(self):
        return len(self.singles)

    def component_eps(self, x, t, cond):
        return torch.stack([self.run_denoiser(net, x, t, cond) for net in self.singles])


def _timer(fn):
    def once():
        start = time.perf_counter()
        fn()
        return time.perf_counter() - start
    return once


def _side_by_side(fns, repeats):
    """Median seconds of each function, calls interleaved so drift hits all alike."""
    for f in fns.values():
        f()  # warm-up
    times = {k: [] for k in fns}
    for _ in range(repeats):
        for k, f in fns.items():
            times[k].append(_timer(f)())
    return {k: statistics.median(v) for k, v in times.items()}


def _train_step(policy, params, batch):
    opt = torch.optim.AdamW(params, lr=1e-4)

    def step():
        loss = policy.compute_loss(batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return step


def arm_eval(episodes=40, task="cube-red", seed=0, width=None, progress=False):
    """Batched vs sequential evaluation of one policy on `episodes` episodes of an arm task."""
    from . import evaluate as ev  # lazy: the arm tasks (dm_control), only for this entry

    torch.manual_seed(seed)
    cfg = PolicyConfig(**{**BENCH_CONFIG, **({"width": width} if width else {})})
    policy = make_policy("fdp", cfg).eval()
    start = time.perf_counter()
    ev.env_pool(task, episodes)  # the environments, built once (later evaluations reuse them)
    runs = {"env_build_seconds_once": round(time.perf_counter() - start, 2)}
    for name, fn in (("batched", ev.evaluate), ("sequential", ev.evaluate_sequential)):
        r = fn(policy, task, episodes, seed=seed, progress=progress)
        runs[name] = {"seconds": round(r["seconds"], 2), "policy_seconds": round(r["agent_seconds"], 2),
                      "other_seconds": round(r["seconds"] - r["agent_seconds"], 2), "policy_calls": r["policy_calls"],
                      "env_steps": sum(r["episode_lengths"]), "successes": r["successes"]}
    b, q = runs["batched"], runs["sequential"]
    return {"task": task, "episodes": episodes, "policy": f"fdp K={cfg.num_components} width {cfg.width}, untrained",
            **runs, "equal_work": b["env_steps"] == q["env_steps"],
            "sequential_over_batched": round(q["seconds"] / b["seconds"], 2),
            "sequential_over_batched_policy_time": round(q["policy_seconds"] / max(b["policy_seconds"], 1e-9), 2)}


def run(repeats=30, train_repeats=8, seed=0, width=None, arm=True):
    torch.manual_seed(seed)
    cfg = PolicyConfig(**{**BENCH_CONFIG, **({"width": width} if width else {})})
    fdp = make_policy("fdp", cfg).eval()
    loop = LoopFDP(fdp).eval()
    dp = make_policy("dp", cfg).eval()
    out = {"machine": {"python": platform.python_version(), "torch": torch.__version__,
                       "threads": torch.get_num_threads(), "cpu": platform.processor() or platform.machine()},
           "config": {**BENCH_CONFIG, "width": cfg.width},
           "params": {"fdp": fdp.num_params(), "dp_one_component": dp.num_params()}}

    # the two FDP implementations agree
    obs = torch.randn(40, cfg.n_obs_steps, cfg.obs_dim)
    a = fdp.sample(obs, generator=torch.Generator().manual_seed(1))
    b = loop.sample(obs, generator=torch.Generator().manual_seed(1))
    out["batched_vs_loop_max_abs_diff"] = (a - b).abs().max().item()

    infer = {}
    for batch in (1, 40):
        o = obs[:batch]
        fns = {"fdp_batched": lambda: fdp.predict_action(o), "fdp_loop": lambda: loop.predict_action(o)}
        if batch == 1:
            fns["dp_one_component"] = lambda: dp.predict_action(o)
        infer[batch] = {k: v * 1e3 for k, v in _side_by_side(fns, repeats).items()}
    out["inference_ms_per_chunk"] = {f"batch_{b}": {k: round(v, 3) for k, v in r.items()} for b, r in infer.items()}

    # one ε evaluation (no sampler around it): where the time of a denoising step goes
    x, cond = torch.randn(1, cfg.horizon, cfg.action_dim), fdp.features(obs[:1])
    with torch.no_grad():
        calls = _side_by_side({"fdp_batched": lambda: fdp.component_eps(x, 50, cond),
                               "fdp_loop": lambda: loop.component_eps(x, 50, cond),
                               "dp_one_component": lambda: dp.run_denoiser(dp.denoiser, x, 50, cond)}, repeats * 10)
    out["denoiser_call_us_batch_1"] = {k: round(v * 1e6, 1) for k, v in calls.items()}

    batch = {"obs": torch.randn(256, cfg.n_obs_steps, cfg.obs_dim),
             "action": torch.rand(256, cfg.horizon, cfg.action_dim) * 2 - 1}
    fdp.train(), loop.train()
    train = _side_by_side({"fdp_batched": _train_step(fdp, list(fdp.parameters()), batch),
                           "fdp_loop": _train_step(loop, list(loop.parameters()), batch)}, train_repeats)
    out["train_step_ms_batch_256"] = {k: round(v * 1e3, 2) for k, v in train.items()}

    i1, i40 = infer[1], infer[40]
    out["ratios"] = {
        "loop_over_batched_inference_batch_1": round(i1["fdp_loop"] / i1["fdp_batched"], 2),
        "loop_over_batched_inference_batch_40": round(i40["fdp_loop"] / i40["fdp_batched"], 2),
        "loop_over_batched_train_batch_256": round(train["fdp_loop"] / train["fdp_batched"], 2),
        "fdp_k4_over_dp_inference_batch_1": round(i1["fdp_batched"] / i1["dp_one_component"], 2),
        "loop_over_batched_denoiser_call_batch_1": round(calls["fdp_loop"] / calls["fdp_batched"], 2),
        "fdp_k4_over_dp_denoiser_call_batch_1": round(calls["fdp_batched"] / calls["dp_one_component"], 2),
    }
    r = out["ratios"]
    out["targets"] = {
        "batched >= 2.5x faster than loop at batch 1": r["loop_over_batched_inference_batch_1"] >= 2.5,
        "FDP K=4 inference <= 1.5x one component at batch 1": r["fdp_k4_over_dp_inference_batch_1"] <= 1.5,
    }
    if arm:  # evaluation on an arm task, batched vs one episode at a time (about 20 s)
        out["arm_eval_40_episodes"] = arm_eval(40, seed=seed, width=width)
        r["sequential_over_batched_arm_eval_40"] = out["arm_eval_40_episodes"]["sequential_over_batched"]
        out["targets"]["arm eval: 40 episodes batched >= 5x faster than one at a time"] = (
            r["sequential_over_batched_arm_eval_40"] >= 5)
    return out
