"""Performance figures, measured side by side in one run (these machines are noisy).

FDP's K components run as one K-member network. This compares that with the same K
components evaluated as a Python loop of K separate denoisers (same weights, same outputs),
and FDP K=4 with DP made of one component of the same width (BENCH_CONFIG, width 256).

The arm recipe's policies (`arm_recipe`): FDP as the arm commands train it (K=4 FiLM-MLP
components of width 128, DDIM-10, x0 prediction) against the DP it is compared with, matched in
parameters (`fdp_lite.pipeline.policy_config`): the latency of one action chunk at batch 1 and 40
(FDP batched, FDP as a loop of K, DP), where a batch-1 FDP chunk spends its time (torch.profiler),
and the training step at batch 256 in each training mode (`fdp_lite.train.TRAIN_MODES`; the
compiled one only with `train_modes=True`: it compiles for ~30 s per policy).

With `arm=True` (the default) it also evaluates one policy (an untrained FDP with the arm task's
sizes, so every episode runs to the time limit and all runs do the same work) on 40 episodes of
an arm task: batched in one process (`evaluate(..., workers=1)`: one policy call per chunk for all
live episodes), batched with the environments stepped in worker processes (`workers=None`: one
per core), and one episode at a time (`evaluate_sequential`); it reports the wall times, their
ratios and how much of each was spent in the policy (the rest is physics and its plumbing).
"""
import platform
import statistics
import time

import torch
from torch import nn

from .envs import suite
from .nets import take_member
from .policies import FactorizedDiffusionPolicy, PolicyConfig, make_policy
from .train import Trainer, auto_mode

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

    def component_outputs(self, x, t, cond):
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


def _chunk_latency(fdp, loop, policies, repeats):
    """How far the loop of K's chunks are from the batched FDP's (max abs), and the ms per chunk of
    each of `policies` ({name: policy}) at batch 1 and 40, side by side."""
    c = fdp.config
    obs = torch.randn(40, c.n_obs_steps, c.obs_dim)
    a = fdp.sample(obs, generator=torch.Generator().manual_seed(1))
    b = loop.sample(obs, generator=torch.Generator().manual_seed(1))
    infer = {}
    for batch in (1, 40):
        o = obs[:batch]
        fns = {k: (lambda p=p: p.predict_action(o)) for k, p in policies.items()}
        infer[batch] = {k: v * 1e3 for k, v in _side_by_side(fns, repeats).items()}
    return (a - b).abs().max().item(), infer


def _train_step(policy, params, batch):
    opt = torch.optim.AdamW(params, lr=1e-4)

    def step():
        loss = policy.compute_loss(batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return step


ARM_SIZES = dict(obs_dim=55, action_dim=7)  # the arm tasks' observation and joint-action sizes


def arm_recipe_policies(seed=0):
    """FDP as the arm commands train it, the same FDP as a loop of K denoisers, and DP matched to
    FDP's parameter count (fdp_lite.pipeline.policy_config), all untrained, in eval mode."""
    from .pipeline import policy_config

    torch.manual_seed(seed)
    fdp = make_policy("fdp", policy_config("fdp", ARM_SIZES, suite("arm"))).eval()
    return {"fdp_batched": fdp, "fdp_loop": LoopFDP(fdp).eval(),
            "dp_matched": make_policy("dp", policy_config("dp", ARM_SIZES, suite("arm"))).eval()}


def chunk_profile(policy, chunks=20, top=6):
    """Where a batch-1 action chunk of `policy` spends its time, from torch.profiler: per chunk,
    the wall time, the time inside torch operators, and the operators with the most self time."""
    from torch.profiler import profile

    obs = torch.randn(1, policy.config.n_obs_steps, policy.config.obs_dim)
    for _ in range(5):
        policy.predict_action(obs)
    start = time.perf_counter()
    with profile() as prof:
        for _ in range(chunks):
            policy.predict_action(obs)
    wall = (time.perf_counter() - start) / chunks
    ops = sorted((e for e in prof.key_averages() if e.self_cpu_time_total > 0), key=lambda e: -e.self_cpu_time_total)
    total = sum(e.self_cpu_time_total for e in ops) / chunks / 1e3
    return {"wall_ms_per_chunk_profiled": round(wall * 1e3, 3), "operators_ms_per_chunk": round(total, 3),
            "operator_calls_per_chunk": round(sum(e.count for e in ops) / chunks, 1),
            "top": [{"op": e.key, "ms_per_chunk": round(e.self_cpu_time_total / chunks / 1e3, 3),
                     "calls_per_chunk": round(e.count / chunks, 1),
                     "us_per_call": round(e.self_cpu_time_total / e.count, 2)}
                    for e in ops[:top]]}


def _trainers(policies, modes, batch_size=256):
    """(kind, mode) -> a training step on one fixed batch, for each policy (a fresh copy per mode),
    scheduled for the course budget's steps."""
    import copy

    steps = suite("arm").budget["course"]["steps"]
    c, gen = next(iter(policies.values())).config, torch.Generator().manual_seed(0)
    batch = {"obs": torch.randn(batch_size, c.n_obs_steps, c.obs_dim, generator=gen),
             "action": torch.rand(batch_size, c.horizon, c.action_dim, generator=gen) * 2 - 1}
    fns = {}
    for kind, policy in policies.items():
        for mode in modes:
            trainer = Trainer(copy.deepcopy(policy).train(), steps, mode=mode)
            fns[f"{kind}_{mode}"] = lambda t=trainer: t.step(batch, gen)
    return fns


def arm_recipe(repeats=30, train_repeats=8, seed=0, train_modes=False):
    """The arm recipe's FDP against the matched DP: inference, its profile, training steps."""
    pol = arm_recipe_policies(seed)
    fdp, loop, dp = pol["fdp_batched"], pol["fdp_loop"], pol["dp_matched"]
    c = fdp.config
    out = {"config": {"fdp": f"K={c.num_components} x width {c.width}, depth {c.depth}",
                      "dp": f"width {dp.config.width}, depth {dp.config.depth}",
                      "sampler": f"{c.sampler}-{c.num_inference_steps}", "prediction": c.prediction,
                      "horizon": c.horizon, "obs": f"{c.n_obs_steps} x {c.obs_dim}", "action_dim": c.action_dim},
           "params": {"fdp": fdp.num_params(), "dp_matched": dp.num_params()}}
    out["batched_vs_loop_max_abs_diff"], infer = _chunk_latency(fdp, loop, pol, repeats)
    out["inference_ms_per_chunk"] = {f"batch_{b}": {k: round(v, 3) for k, v in r.items()} for b, r in infer.items()}
    out["fdp_chunk_profile_batch_1"] = chunk_profile(fdp)
    # a matrix product of the chunk's shape repeated alone (its weights stay in cache) vs in the chain
    w = fdp.components.fc1[0]
    h = torch.randn(c.num_components, 1, c.width)
    alone = _side_by_side({"baddbmm": lambda: torch.baddbmm(w.bias, h, w.weight)}, repeats * 20)["baddbmm"]
    out["baddbmm_us_alone_hot_cache"] = round(alone * 1e6, 2)

    auto = auto_mode(suite("arm").budget["course"]["steps"])
    modes = ["fp32", "fused", "bf16"] + (["compile-bf16"] if train_modes else [])
    fns = _trainers({"fdp": fdp, "dp": dp}, modes)
    if train_modes:
        for k, f in fns.items():  # compile before timing: the first step of "compile-bf16" takes ~30 s
            start = time.perf_counter()
            f()
            out.setdefault("train_first_step_seconds", {})[k] = round(time.perf_counter() - start, 1)
    train = {k: v * 1e3 for k, v in _side_by_side(fns, train_repeats).items()}
    out["train_step_ms_batch_256"] = {k: round(v, 2) for k, v in train.items()}
    out["train_auto_mode"] = {"mode": auto, "steps": suite("arm").budget["course"]["steps"],
                              "why": "fdp_lite.train.auto_mode on this machine"}
    best = auto if auto in modes else "bf16"
    r = {"fdp_over_dp_inference_batch_1": infer[1]["fdp_batched"] / infer[1]["dp_matched"],
         "fdp_over_dp_inference_batch_40": infer[40]["fdp_batched"] / infer[40]["dp_matched"],
         "loop_over_batched_inference_batch_1": infer[1]["fdp_loop"] / infer[1]["fdp_batched"],
         "loop_over_batched_inference_batch_40": infer[40]["fdp_loop"] / infer[40]["fdp_batched"],
         "fdp_over_dp_train_fp32": train["fdp_fp32"] / train["dp_fp32"],
         f"fdp_over_dp_train_{best}": train[f"fdp_{best}"] / train[f"dp_{best}"],
         f"fdp_train_fp32_over_{best}": train["fdp_fp32"] / train[f"fdp_{best}"],
         f"dp_train_fp32_over_{best}": train["dp_fp32"] / train[f"dp_{best}"],
         "baddbmm_in_chunk_over_alone": next((t["us_per_call"] for t in out["fdp_chunk_profile_batch_1"]["top"]
                                              if t["op"] == "aten::baddbmm"), float("nan")) / (alone * 1e6)}
    out["ratios"] = {k: round(v, 2) for k, v in r.items()}
    out["targets"] = {
        "FDP chunk at batch 1 <= 3 ms": infer[1]["fdp_batched"] <= 3.0,
        "FDP <= 1.25x DP (matched) at batch 1": r["fdp_over_dp_inference_batch_1"] <= 1.25,
        "FDP <= 1.1x DP (matched) at batch 40": r["fdp_over_dp_inference_batch_40"] <= 1.1,
        "batched FDP >= 2.5x the loop of K at batch 1": r["loop_over_batched_inference_batch_1"] >= 2.5,
        f"train step FDP <= 1.2x DP ({best})": r[f"fdp_over_dp_train_{best}"] <= 1.2,
        f"train throughput >= 1.5x fp32, FDP ({best})": r[f"fdp_train_fp32_over_{best}"] >= 1.5,
        f"train throughput >= 1.5x fp32, DP ({best})": r[f"dp_train_fp32_over_{best}"] >= 1.5,
    }
    return out


def arm_eval(episodes=40, task="cube-red", seed=0, width=None, progress=False):
    """40 episodes of an arm task, batched in one process, batched with the environments in worker
    processes (one per core), and one at a time; the same untrained policy in all three."""
    from . import evaluate as ev  # lazy: the arm tasks (dm_control), only for this entry
    from .vecenv import vector_env

    torch.manual_seed(seed)
    cfg = PolicyConfig(**{**BENCH_CONFIG, **({"width": width} if width else {})})
    policy = make_policy("fdp", cfg).eval()
    start = time.perf_counter()
    ev.env_pool(task, episodes)  # the environments, built once (later evaluations reuse them)
    runs = {"env_build_seconds_once": round(time.perf_counter() - start, 2)}
    start = time.perf_counter()
    vector_env(task, episodes)  # the worker processes and their environments, started once (reused after)
    runs["worker_pool_start_seconds_once"] = round(time.perf_counter() - start, 2)
    for name, fn, kw in (("batched", ev.evaluate, {"workers": 1}), ("parallel", ev.evaluate, {"workers": None}),
                         ("sequential", ev.evaluate_sequential, {})):
        r = fn(policy, task, episodes, seed=seed, progress=progress, **kw)
        runs[name] = {"seconds": round(r["seconds"], 2), "policy_seconds": round(r["agent_seconds"], 2),
                      "other_seconds": round(r["seconds"] - r["agent_seconds"], 2), "policy_calls": r["policy_calls"],
                      "env_steps": sum(r["episode_lengths"]), "successes": r["successes"],
                      **({"workers": r["workers"]} if "workers" in r else {})}
    b, q, w = runs["batched"], runs["sequential"], runs["parallel"]
    return {"task": task, "episodes": episodes, "policy": f"fdp K={cfg.num_components} width {cfg.width}, untrained",
            **runs, "equal_work": b["env_steps"] == q["env_steps"] == w["env_steps"],
            "sequential_over_batched": round(q["seconds"] / b["seconds"], 2),
            "sequential_over_parallel": round(q["seconds"] / w["seconds"], 2),
            "batched_over_parallel": round(b["seconds"] / w["seconds"], 2),
            "sequential_over_batched_policy_time": round(q["policy_seconds"] / max(b["policy_seconds"], 1e-9), 2)}


def run(repeats=30, train_repeats=8, seed=0, width=None, arm=True, train_modes=False):
    torch.manual_seed(seed)
    cfg = PolicyConfig(**{**BENCH_CONFIG, **({"width": width} if width else {})})
    fdp = make_policy("fdp", cfg).eval()
    loop = LoopFDP(fdp).eval()
    dp = make_policy("dp", cfg).eval()
    out = {"machine": {"python": platform.python_version(), "torch": torch.__version__,
                       "threads": torch.get_num_threads(), "cpu": platform.processor() or platform.machine()},
           "config": {**BENCH_CONFIG, "width": cfg.width},
           "params": {"fdp": fdp.num_params(), "dp_one_component": dp.num_params()}}

    # the two FDP implementations agree; then the latency of a chunk
    out["batched_vs_loop_max_abs_diff"], infer = _chunk_latency(
        fdp, loop, {"fdp_batched": fdp, "fdp_loop": loop, "dp_one_component": dp}, repeats)
    out["inference_ms_per_chunk"] = {f"batch_{b}": {k: round(v, 3) for k, v in r.items()} for b, r in infer.items()}

    # one ε evaluation (no sampler around it): where the time of a denoising step goes
    x, cond = torch.randn(1, cfg.horizon, cfg.action_dim), fdp.features(torch.randn(1, cfg.n_obs_steps, cfg.obs_dim))
    with torch.no_grad():
        calls = _side_by_side({"fdp_batched": lambda: fdp.component_outputs(x, 50, cond),
                               "fdp_loop": lambda: loop.component_outputs(x, 50, cond),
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
    out["arm_recipe"] = arm_recipe(repeats, train_repeats, seed, train_modes)
    out["targets"].update({f"arm recipe: {k}": v for k, v in out["arm_recipe"]["targets"].items()})
    if arm:  # evaluation on an arm task, batched vs one episode at a time (about 40 s)
        e = out["arm_eval_40_episodes"] = arm_eval(40, seed=seed, width=width)
        r["sequential_over_batched_arm_eval_40"] = e["sequential_over_batched"]
        r["sequential_over_parallel_arm_eval_40"] = e["sequential_over_parallel"]
        out["targets"]["arm eval: 40 episodes batched >= 5x faster than one at a time"] = (
            r["sequential_over_batched_arm_eval_40"] >= 5)
        out["targets"]["arm eval: 40 episodes batched, environments in workers, >= 5x one at a time"] = (
            r["sequential_over_parallel_arm_eval_40"] >= 5)
    return out
