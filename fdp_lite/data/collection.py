"""Collecting demonstrations from the scripted experts (`collect`, one episode: `record_episode`)."""
import time
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from ..envs import OBS_LAYOUT, check_task, make_env, make_expert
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
        action = np.asarray(expert.act(env), np.float32)
        o.append(np.asarray(obs, np.float32))
        a.append(action)
        ee.append(np.asarray(env.ee_pos(), np.float32))
        pos, yaw = env.hand_pose(action[:6])  # the same target as an end-effector pose
        ea.append(np.r_[pos, yaw, action[6]].astype(np.float32))
        obs, ok, done_now, _ = env.step(action)
        if not done:
            success, done = ok, done_now
    return {"obs": np.stack(o), "action": np.stack(a), "ee_pos": np.stack(ee), "ee_action": np.stack(ea),
            "phases": phases, "success": bool(success),
            "mode": int(getattr(expert, "mode", 0)), "seed": int(seed), "length": len(o)}


def collect(task, episodes, seed=0, out=None, progress=True, settle_steps=0):
    """Record `episodes` expert episodes of `task` (env seeds seed .. seed+episodes-1), keep the
    successful ones, write them to `out` (.npz) if given. Returns a summary dict (the Demos under
    the key "demos", not part of the printed summary). `settle_steps`: see `record_episode`."""
    check_task(task)
    if not isinstance(episodes, int) or isinstance(episodes, bool) or episodes < 1:
        raise ValueError(f"episodes: got {episodes!r}, expected an integer >= 1")
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise ValueError(f"seed: got {seed!r}, expected an integer >= 0")
    if out is not None and Path(out).suffix != ".npz":
        raise ValueError(f"out: got {str(out)!r}, expected a path ending in .npz")
    start = time.perf_counter()
    env = make_env(task, seed=seed)
    kept, lengths_all = [], []
    bar = tqdm(range(seed, seed + episodes), desc=f"collect {task}", disable=not progress, mininterval=1.0)
    for s in bar:
        ep = record_episode(env, make_expert(task, seed=s), s, settle_steps)
        lengths_all.append(ep["length"])
        if ep["success"]:
            kept.append(ep)
        bar.set_postfix(success=f"{len(kept)}/{len(lengths_all)}", refresh=False)
    seconds = time.perf_counter() - start
    summary = {"task": task, "episodes_tried": episodes, "successes": len(kept),
               "expert_success_rate": len(kept) / episodes,
               "transitions": int(sum(e["length"] for e in kept)),
               "mean_length": float(np.mean([e["length"] for e in kept])) if kept else None,
               "modes": {str(m): sum(e["mode"] == m for e in kept) for m in sorted({e["mode"] for e in kept})},
               "seed": seed, "seconds": round(seconds, 2), "out": None}
    demos = None
    if kept:
        layout = {k: [v.start, v.stop] for k, v in OBS_LAYOUT.items()}
        meta = {"obs_layout": layout, "control_dt": float(env.control_dt), "max_steps": int(env.max_steps),
                "settle_steps": int(settle_steps),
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
