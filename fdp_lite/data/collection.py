"""Collecting demonstrations from a suite's scripted experts (`collect`, one episode: `record_episode`),
for every suite: the arm tasks' and MetaWorld's experts go through the same loop."""
import time
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from ..envs import resolve
from ..paths import check_writable
from .demos import Demos, save_demos


def record_episode(env, expert, seed, settle_steps=0):
    """Run the expert for one episode from env.reset(seed); the episode's arrays and outcome.
    With `settle_steps`, a successful episode goes on for that many more expert steps past the
    success (the env's episode has ended; the demonstration has not), so a policy also sees the
    goal reached and held, not only approached."""
    obs = env.reset(seed=seed)
    expert.reset(env)
    o, a, ee, ea, phases = [], [], [], [], []
    done, success, extra = False, False, 0
    while not done or (success and extra < settle_steps):
        extra += int(done)
        phases.append(expert.phase)
        o.append(np.array(obs, np.float32))  # a copy, kept before the expert reads it (it may write to it)
        action = np.asarray(expert.act(env), np.float32)
        a.append(action)
        ee.append(np.asarray(env.ee_pos(), np.float32))
        ea.append(env.ee_action(action))  # the same action as an end-effector target (arm tasks)
        obs, ok, done_now, _ = env.step(action)
        if not done:
            success, done = ok, done_now
    return {"obs": np.stack(o), "action": np.stack(a), "ee_pos": np.stack(ee), "ee_action": np.stack(ea),
            "phases": phases, "success": bool(success),
            "mode": int(getattr(expert, "mode", 0)), "seed": int(seed), "length": len(o)}


def collect(task, episodes, seed=0, out=None, progress=True, settle_steps=0, max_tries=None, mode=None):
    """Record expert episodes of `task` (an arm or a MetaWorld task) from env seeds seed, seed+1, ...
    and keep the successful ones; write them to `out` (.npz) if given. Returns a summary dict (the
    Demos under the key "demos", not part of the printed summary). `settle_steps`: see `record_episode`.

    How many tries: the arm tasks try exactly `episodes` seeds (an expert that never succeeds is a
    RuntimeError when `out` is given: nothing to write); MetaWorld's suite (`collect_until`) tries
    until `episodes` episodes succeeded, at most `max_tries` (default 2 x episodes), else a ValueError.
    `mode`: the expert does every episode its way `mode` (Suite.make_expert), from the same env seeds."""
    suite, _ = resolve([task])
    for name, value, low in (("episodes", episodes, 1), ("seed", seed, 0)):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ValueError(f"{name}: got {value!r}, expected an integer >= {low}")
    if out is not None and Path(out).suffix != ".npz":
        raise ValueError(f"out: got {str(out)!r}, expected a path ending in .npz")
    if out is not None:
        check_writable(out, "out")  # before the episodes, not after
    max_tries = (2 * episodes if max_tries is None else max_tries) if suite.collect_until else episodes
    start = time.perf_counter()
    env = suite.make_env(task, seed=seed)
    kept, tried = [], 0
    bar = tqdm(total=episodes, desc=f"collect {task}", disable=not progress, mininterval=1.0)
    while tried < max_tries and (len(kept) < episodes or not suite.collect_until):
        s = seed + tried
        tried += 1
        ep = record_episode(env, suite.make_expert(task, seed=s, mode=mode), s, settle_steps)
        if ep["success"]:
            kept.append(ep)
        bar.update(1 if ep["success"] or not suite.collect_until else 0)
        bar.set_postfix(success=f"{len(kept)}/{tried}", refresh=False)
    bar.close()
    if suite.collect_until and len(kept) < episodes:
        raise ValueError(f"collect {task}: the expert succeeded in {len(kept)} of {tried} episodes (seeds {seed}.."
                         f"{seed + tried - 1}), expected {episodes} successful ones within max_tries={max_tries}")
    summary = {"task": task, "episodes_tried": tried, "successes": len(kept), "expert_success_rate": len(kept) / tried,
               "transitions": int(sum(e["length"] for e in kept)),
               "mean_length": float(np.mean([e["length"] for e in kept])) if kept else None,
               "modes": {str(m): sum(e["mode"] == m for e in kept) for m in sorted({e["mode"] for e in kept})},
               "seed": seed, "seconds": round(time.perf_counter() - start, 2), "out": None}
    demos = None
    if kept:
        meta = {"suite": suite.name, **suite.demo_metadata(), "control_dt": float(env.control_dt),
                "max_steps": int(env.max_steps), "settle_steps": int(settle_steps), "expert_mode": mode,
                "collected": {k: summary[k] for k in ("task", "episodes_tried", "successes", "seed", "seconds")}}
        demos = Demos(obs=np.concatenate([e["obs"] for e in kept]), action=np.concatenate([e["action"] for e in kept]),
                      ee_pos=np.concatenate([e["ee_pos"] for e in kept]),
                      ee_action=np.concatenate([e["ee_action"] for e in kept]),
                      episode_ends=np.cumsum([e["length"] for e in kept]), tasks=[task] * len(kept),
                      modes=[e["mode"] for e in kept], seeds=[e["seed"] for e in kept], metadata=meta)
        if out is not None:
            demos.path = str(save_demos(demos, out))
            summary["out"] = demos.path
    elif out is not None:
        raise RuntimeError(f"collect {task}: got 0 successful episodes of {episodes}, nothing to write to {out}")
    summary["demos"] = demos
    return summary
