"""Demonstrations: the file format, collecting them from the scripted experts, and the chunked
sequence dataset (Diffusion Policy's windows) with its normalizer.

The demonstration file (`.npz`, written by `collect` / `save_demos`, read by `load_demos`)
---------------------------------------------------------------------------------------------
All episodes of one file are concatenated along time; `episode_ends` marks the boundaries.

    format          str      "fdp_lite.demos"
    format_version  int      FORMAT_VERSION (1)
    obs             (T, Do)  float32  the state observation *before* each action
    action          (T, Da)  float32  the expert's action at that step (6 absolute arm joint
                                      targets + 1 gripper command in [-1, 1])
    ee_pos          (T, 3)   float32  the pinch site's position at that step (for drawing paths)
    ee_action       (T, 5)   float32  the same action as an end-effector target ("ee" action space):
                                      pinch position and hand yaw that the joint targets put the
                                      hand at (forward kinematics) + the gripper command (optional)
    episode_ends    (E,)     int64    cumulative: episode i is rows [ends[i-1], ends[i]) (ends[-1] = T)
    task            (E,)     str      the task of each episode
    mode            (E,)     int64    which mode the expert took in each episode (0 for unimodal tasks)
    seed            (E,)     int64    the environment seed of each episode (replay it with the same seed)
    metadata        str      JSON: obs_dim, action_dim, obs_layout (name -> [start, stop) of the state
                             vector), control_dt, max_steps, and how it was collected (episodes
                             tried, successes, first seed, seconds)

Only successful episodes are stored. Strings are stored as numpy unicode arrays, so the file
loads with `allow_pickle=False`.

Windows (the paper's, from Diffusion Policy): To = 2 observations, H = 16 actions predicted,
Ta = 8 executed (chunk[To-1 : To-1+Ta]). A window starting at step s (possibly negative) covers
steps s .. s+H-1 of its episode; indices outside the episode are clamped, i.e. the first / last
frame is repeated. Starts run from -(To-1) (the first action is the first executed one, with the
first observation repeated as history) to T-H+(Ta-1) (the last action is the last executed one):
T - H + To + Ta - 1 windows per episode of T steps (at least one: a very short episode gives one
window, padded on both sides).
"""
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

FORMAT = "fdp_lite.demos"
FORMAT_VERSION = 1
REQUIRED = ("format", "format_version", "obs", "action", "episode_ends", "task", "mode", "seed", "metadata")


# -- the demonstrations in memory -------------------------------------------------------------
@dataclass
class Demos:
    """Concatenated episodes: obs (T, Do), action (T, Da), episode_ends (E,) cumulative, and
    per episode its task, expert mode and seed. `episode(i)` gives one episode's arrays."""
    obs: np.ndarray
    action: np.ndarray
    episode_ends: np.ndarray
    tasks: np.ndarray
    modes: np.ndarray
    seeds: np.ndarray
    ee_pos: np.ndarray = None
    ee_action: np.ndarray = None
    metadata: dict = field(default_factory=dict)
    path: str = None

    def __post_init__(self):
        self.obs = np.asarray(self.obs, np.float32)
        self.action = np.asarray(self.action, np.float32)
        self.episode_ends = np.asarray(self.episode_ends, np.int64)
        self.tasks = np.asarray(self.tasks, dtype=str)
        self.modes = np.asarray(self.modes, np.int64)
        self.seeds = np.asarray(self.seeds, np.int64)
        if self.ee_pos is None:
            self.ee_pos = np.full((len(self.obs), 3), np.nan, np.float32)
        self.ee_pos = np.asarray(self.ee_pos, np.float32)
        if self.ee_action is None:
            self.ee_action = np.full((len(self.obs), 5), np.nan, np.float32)
        self.ee_action = np.asarray(self.ee_action, np.float32)
        _validate(self, self.path or "demos")

    @property
    def n_episodes(self):
        return len(self.episode_ends)

    @property
    def n_transitions(self):
        return len(self.obs)

    @property
    def obs_dim(self):
        return self.obs.shape[1]

    @property
    def action_dim(self):
        return self.action.shape[1]

    @property
    def episode_starts(self):
        return np.concatenate([[0], self.episode_ends[:-1]]).astype(np.int64)

    @property
    def episode_lengths(self):
        return self.episode_ends - self.episode_starts

    def actions(self, action_space="joint"):
        """The actions (T, Da) in one action space: "joint" (`action`) or "ee" (`ee_action`)."""
        if action_space == "joint":
            return self.action
        if action_space != "ee":
            raise ValueError(f"action_space: got {action_space!r}, expected 'joint' or 'ee'")
        if not np.isfinite(self.ee_action).all():
            raise ValueError(f"action_space: got 'ee', but {self.path or 'these demos'} hold no end-effector "
                             f"actions (collected before they were recorded): collect them again")
        return self.ee_action

    def episode(self, i):
        """Episode i as a dict: obs (T, Do), action (T, Da), ee_pos (T, 3), ee_action (T, 5), task, mode, seed."""
        if not 0 <= i < self.n_episodes:
            raise IndexError(f"episode: got {i}, expected 0 <= i < {self.n_episodes}")
        a, b = self.episode_starts[i], self.episode_ends[i]
        return {"obs": self.obs[a:b], "action": self.action[a:b], "ee_pos": self.ee_pos[a:b],
                "ee_action": self.ee_action[a:b], "task": str(self.tasks[i]), "mode": int(self.modes[i]), "seed": int(self.seeds[i])}

    def select(self, tasks):
        """Only the episodes of these tasks (a name or a list of names)."""
        tasks = [tasks] if isinstance(tasks, str) else list(tasks)
        keep = [i for i in range(self.n_episodes) if self.tasks[i] in tasks]
        return _from_episodes(self, keep)

    def __repr__(self):
        names = ", ".join(sorted(set(self.tasks.tolist())))
        return (f"Demos({self.n_episodes} episodes of {names}, {self.n_transitions} transitions, "
                f"obs_dim={self.obs_dim}, action_dim={self.action_dim})")


def concat(demos_list):
    """One Demos from several (e.g. the pretraining tasks' files, for a multitask dataset)."""
    demos_list = list(demos_list)
    if not demos_list:
        raise ValueError("demos_list: got an empty list, expected at least one Demos")
    dims = {(d.obs_dim, d.action_dim) for d in demos_list}
    if len(dims) != 1:
        raise ValueError(f"demos_list: got (obs_dim, action_dim) {sorted(dims)}, expected one layout for all")
    offsets = np.cumsum([0] + [d.n_transitions for d in demos_list[:-1]])
    meta = dict(demos_list[0].metadata)
    meta["sources"] = [d.path for d in demos_list]
    return Demos(obs=np.concatenate([d.obs for d in demos_list]),
                 action=np.concatenate([d.action for d in demos_list]),
                 episode_ends=np.concatenate([d.episode_ends + o for d, o in zip(demos_list, offsets)]),
                 tasks=np.concatenate([d.tasks for d in demos_list]),
                 modes=np.concatenate([d.modes for d in demos_list]),
                 seeds=np.concatenate([d.seeds for d in demos_list]),
                 ee_pos=np.concatenate([d.ee_pos for d in demos_list]),
                 ee_action=np.concatenate([d.ee_action for d in demos_list]), metadata=meta)


def _from_episodes(demos, keep):
    eps = [demos.episode(i) for i in keep]
    if not eps:
        raise ValueError(f"tasks: got no episode of them in {demos!r}")
    return Demos(obs=np.concatenate([e["obs"] for e in eps]), action=np.concatenate([e["action"] for e in eps]),
                 episode_ends=np.cumsum([len(e["obs"]) for e in eps]), tasks=[e["task"] for e in eps],
                 modes=[e["mode"] for e in eps], seeds=[e["seed"] for e in eps],
                 ee_pos=np.concatenate([e["ee_pos"] for e in eps]),
                 ee_action=np.concatenate([e["ee_action"] for e in eps]), metadata=dict(demos.metadata))


def _validate(d, where):
    def bad(what, got, expected):
        raise ValueError(f"{where}: {what}: got {got}, expected {expected}")

    if d.obs.ndim != 2:
        bad("obs", f"shape {d.obs.shape}", "(T, obs_dim)")
    if d.action.ndim != 2 or len(d.action) != len(d.obs):
        bad("action", f"shape {d.action.shape}", f"({len(d.obs)}, action_dim)")
    if d.ee_pos.shape != (len(d.obs), 3):
        bad("ee_pos", f"shape {d.ee_pos.shape}", f"({len(d.obs)}, 3)")
    if d.ee_action.shape != (len(d.obs), 5):
        bad("ee_action", f"shape {d.ee_action.shape}", f"({len(d.obs)}, 5)")
    ends = d.episode_ends
    if ends.ndim != 1 or len(ends) == 0:
        bad("episode_ends", f"shape {ends.shape}", "(E,) with E >= 1")
    if ends[-1] != len(d.obs) or np.any(np.diff(np.concatenate([[0], ends])) <= 0):
        bad("episode_ends", f"{ends.tolist()[:5]}{'...' if len(ends) > 5 else ''} (last {ends[-1]})",
            f"strictly increasing cumulative ends, the last = {len(d.obs)} transitions")
    for name, arr in (("task", d.tasks), ("mode", d.modes), ("seed", d.seeds)):
        if arr.shape != ends.shape:
            bad(name, f"shape {arr.shape}", f"one per episode ({len(ends)},)")
    if not (np.isfinite(d.obs).all() and np.isfinite(d.action).all()):
        bad("obs/action", "NaN or inf values", "finite values")


# -- the file ---------------------------------------------------------------------------------
def save_demos(demos, path):
    """Write `demos` to `path` (.npz, the format in this module's docstring); return the path."""
    path = Path(path)
    if path.suffix != ".npz":
        raise ValueError(f"out: got {str(path)!r}, expected a path ending in .npz")
    from .paths import replace_atomically

    meta = {**demos.metadata, "obs_dim": demos.obs_dim, "action_dim": demos.action_dim}

    def write(tmp):
        with open(tmp, "wb") as f:  # a file object: numpy would otherwise append .npz to the temp name
            np.savez_compressed(f, format=np.array(FORMAT), format_version=np.array(FORMAT_VERSION, np.int64),
                                obs=demos.obs, action=demos.action, ee_pos=demos.ee_pos,
                                ee_action=demos.ee_action, episode_ends=demos.episode_ends, task=demos.tasks,
                                mode=demos.modes, seed=demos.seeds, metadata=np.array(json.dumps(meta)))
    return replace_atomically(path, write)


def load_demos(path):
    """The Demos stored at `path`; a file of another format or version is a ValueError saying so."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"path: got {str(path)!r}, expected an existing demonstration file (.npz)")
    try:
        f = np.load(path, allow_pickle=False)
    except Exception as e:
        raise ValueError(f"demonstration file {path}: got an unreadable file ({type(e).__name__}: {e}), "
                         f"expected a {FORMAT!r} .npz file") from e
    if not hasattr(f, "files"):
        raise ValueError(f"demonstration file {path}: got a single array, expected a {FORMAT!r} .npz archive")
    with f:
        missing = [k for k in REQUIRED if k not in f.files]
        if "format" in f.files and str(f["format"]) != FORMAT:
            raise ValueError(f"demonstration file {path}: got format {str(f['format'])!r}, expected {FORMAT!r}")
        if missing:
            raise ValueError(f"demonstration file {path}: got keys {sorted(f.files)}, expected a {FORMAT!r} "
                             f"file with {', '.join(REQUIRED)} (missing {', '.join(missing)})")
        version = int(f["format_version"])
        if version != FORMAT_VERSION:
            raise ValueError(f"demonstration file {path}: got format_version {version}, expected {FORMAT_VERSION}")
        try:
            meta = json.loads(str(f["metadata"]))
        except json.JSONDecodeError as e:
            raise ValueError(f"demonstration file {path}: got metadata that is not JSON, expected a JSON object") from e
        return Demos(obs=f["obs"], action=f["action"], episode_ends=f["episode_ends"], tasks=f["task"],
                     modes=f["mode"], seeds=f["seed"], ee_pos=f["ee_pos"] if "ee_pos" in f.files else None,
                     ee_action=f["ee_action"] if "ee_action" in f.files else None, metadata=meta, path=str(path))


def as_demos(demos):
    """A Demos from a Demos, a path, or a list of either (concatenated)."""
    if isinstance(demos, Demos):
        return demos
    if isinstance(demos, (str, Path)):
        return load_demos(demos)
    if isinstance(demos, (list, tuple)):
        return concat([as_demos(d) for d in demos])
    raise ValueError(f"demos: got {type(demos).__name__}, expected a Demos, a path to a .npz file, or a list of them")


# -- collecting -------------------------------------------------------------------------------
def record_episode(env, expert, seed, settle_steps=0):
    """Run the expert for one episode from env.reset(seed); the episode's arrays and outcome.
    With `settle_steps`, a successful episode goes on for that many more expert steps past the
    success (the env's episode has ended; the demonstration has not), so a policy also sees the
    goal reached and held, not only approached."""
    obs = env.reset(seed=seed)
    expert.reset(env)
    o, a, ee, ea = [], [], [], []
    done, success, extra = False, False, 0
    while not done or (success and extra < settle_steps):
        extra += int(done)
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
            "success": bool(success),
            "mode": int(getattr(expert, "mode", 0)), "seed": int(seed), "length": len(o)}


def collect(task, episodes, seed=0, out=None, progress=True, settle_steps=0):
    """Record `episodes` expert episodes of `task` (env seeds seed .. seed+episodes-1), keep the
    successful ones, write them to `out` (.npz) if given. Returns a summary dict (the Demos under
    the key "demos", not part of the printed summary). `settle_steps`: see `record_episode`."""
    from tqdm.auto import tqdm

    from .envs import arm, experts, registry

    registry.check_task(task)
    if not isinstance(episodes, int) or isinstance(episodes, bool) or episodes < 1:
        raise ValueError(f"episodes: got {episodes!r}, expected an integer >= 1")
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise ValueError(f"seed: got {seed!r}, expected an integer >= 0")
    if out is not None and Path(out).suffix != ".npz":
        raise ValueError(f"out: got {str(out)!r}, expected a path ending in .npz")
    start = time.perf_counter()
    env = arm.make_env(task, seed=seed)
    kept, lengths_all = [], []
    bar = tqdm(range(seed, seed + episodes), desc=f"collect {task}", disable=not progress, mininterval=1.0)
    for s in bar:
        ep = record_episode(env, experts.make_expert(task, seed=s), s, settle_steps)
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
        layout = {k: [v.start, v.stop] for k, v in getattr(arm, "OBS_LAYOUT", {}).items()}
        meta = {"obs_layout": layout, "control_dt": float(getattr(env, "control_dt", 0.0)),
                "max_steps": int(getattr(env, "max_steps", 0)), "settle_steps": int(settle_steps),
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


def collect_command(args):
    """`python -m fdp_lite collect --task NAME --episodes N --seed S --out PATH [--json]`."""
    from .report import table

    if args.episodes < 1:
        raise ValueError(f"--episodes: got {args.episodes}, expected >= 1")
    if args.seed < 0:
        raise ValueError(f"--seed: got {args.seed}, expected >= 0")
    if not str(args.out).endswith(".npz"):
        raise ValueError(f"--out: got {args.out!r}, expected a path ending in .npz")
    try:
        summary = collect(args.task, args.episodes, args.seed, args.out, progress=not args.json)
    except RuntimeError as e:  # the expert never succeeded: nothing written
        print(f"error: {e}", file=sys.stderr)
        return 1
    summary.pop("demos")
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        table([{"task": summary["task"], "tried": summary["episodes_tried"], "successes": summary["successes"],
                "expert success": f"{summary['expert_success_rate']:.1%}", "transitions": summary["transitions"],
                "modes": " ".join(f"{k}:{v}" for k, v in summary["modes"].items()), "seconds": summary["seconds"]}],
              title=f"demonstrations written to {summary['out']}")
    return 0


# -- windows ----------------------------------------------------------------------------------
def window_indices(T, To=2, H=16, Ta=8):
    """(N, H) indices into an episode of T steps, one row per window, clamped to [0, T-1].

    Starts s = -(To-1) .. T-H+Ta-1; row s holds clip(s .. s+H-1). The observation window is the
    first To columns, the action window all H.
    """
    _check_windows(To, H, Ta)
    if T < 1:
        raise ValueError(f"T: got {T}, expected an episode of >= 1 step")
    starts = np.arange(-(To - 1), max(T - H + Ta - 1, -(To - 1)) + 1)
    return np.clip(starts[:, None] + np.arange(H)[None, :], 0, T - 1)


def window_episode(obs, action, To=2, H=16, Ta=8):
    """Every window of one episode: obs (N, To, Do), action (N, H, Da), padded at the edges by
    repeating the first / last frame (Diffusion Policy's windows; see the module docstring)."""
    obs, action = np.asarray(obs), np.asarray(action)
    if obs.ndim != 2 or action.ndim != 2 or len(obs) != len(action):
        raise ValueError(f"obs, action: got shapes {obs.shape} and {action.shape}, expected (T, Do) and (T, Da)")
    idx = window_indices(len(obs), To, H, Ta)
    return obs[idx[:, :To]], action[idx]


def _check_windows(To, H, Ta):
    for name, v in (("n_obs_steps", To), ("horizon", H), ("n_action_steps", Ta)):
        if not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"{name}: got {v!r}, expected an integer >= 1")
    if To - 1 + Ta > H:
        raise ValueError(f"n_action_steps: got {Ta} with n_obs_steps={To}, expected n_obs_steps - 1 + "
                         f"n_action_steps <= horizon={H}")


class SequenceDataset(torch.utils.data.Dataset):
    """The windows of every episode of `demos` (a Demos, a path, or a list of them).

    dataset[i] -> {"obs": (To, Do), "action": (H, Da)} float32 tensors, in data units (the policy's
    normalizer maps them to [-1, 1]); `batch_fn(B)` gives a `batch_fn(generator)` for
    `fdp_lite.train.fit` drawing B windows uniformly at random.
    """

    def __init__(self, demos, n_obs_steps=2, horizon=16, n_action_steps=8, action_space="joint"):
        _check_windows(n_obs_steps, horizon, n_action_steps)
        self.demos = as_demos(demos)
        self.action_space = action_space
        self.n_obs_steps, self.horizon, self.n_action_steps = n_obs_steps, horizon, n_action_steps
        d = self.demos
        rows, episode = [], []
        for i, (a, T) in enumerate(zip(d.episode_starts, d.episode_lengths)):
            idx = window_indices(int(T), n_obs_steps, horizon, n_action_steps) + a
            rows.append(idx)
            episode.append(np.full(len(idx), i))
        self.index = torch.as_tensor(np.concatenate(rows))  # (N, H) rows into the flat arrays
        self.episode_of = torch.as_tensor(np.concatenate(episode))
        self.obs = torch.as_tensor(d.obs)
        self.action = torch.as_tensor(d.actions(action_space))
        self.obs_dim, self.action_dim = d.obs_dim, self.action.shape[1]

    def __len__(self):
        return len(self.index)

    def __getitem__(self, i):
        idx = self.index[i]
        return {"obs": self.obs[idx[: self.n_obs_steps]], "action": self.action[idx]}

    def gather(self, rows):
        """The windows at these rows as a batch {"obs": (B, To, Do), "action": (B, H, Da)}."""
        idx = self.index[rows]
        return {"obs": self.obs[idx[:, : self.n_obs_steps]], "action": self.action[idx]}

    def batch_fn(self, batch_size, balance_tasks=False):
        """A function generator -> batch of `batch_size` random windows (for fdp_lite.train.fit).
        Windows are drawn uniformly, or with `balance_tasks` each task's windows in equal share
        (a task with short episodes, like reach, is otherwise drawn rarely)."""
        if not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"batch_size: got {batch_size!r}, expected an integer >= 1")
        n = len(self)
        if not balance_tasks:
            def draw(generator=None):
                return self.gather(torch.randint(0, n, (batch_size,), generator=generator))
            return draw
        task_of = np.asarray(self.demos.tasks)[self.episode_of.numpy()]
        _, inverse, counts = np.unique(task_of, return_inverse=True, return_counts=True)
        weights = torch.as_tensor(1.0 / counts[inverse], dtype=torch.float64)

        def draw_balanced(generator=None):
            return self.gather(torch.multinomial(weights, batch_size, replacement=True, generator=generator))
        return draw_balanced

    def policy_sizes(self):
        """The PolicyConfig arguments this dataset fixes."""
        return {"obs_dim": self.obs_dim, "action_dim": self.action_dim, "n_obs_steps": self.n_obs_steps,
                "horizon": self.horizon, "n_action_steps": self.n_action_steps}

    def __repr__(self):
        return (f"SequenceDataset({len(self)} windows from {self.demos.n_episodes} episodes; To={self.n_obs_steps}, "
                f"H={self.horizon}, Ta={self.n_action_steps}; obs_dim={self.obs_dim}, action_dim={self.action_dim})")


def fit_normalizer(policy_or_normalizer, demos):
    """Fit the per-dimension min/max normalizer (data -> [-1, 1]) to the demonstrations' obs and
    actions. Given a policy, its own normalizer is fitted (so checkpoints carry it). Returns it.
    A policy with relative actions (`config.action_relative_to`) is fitted on the relative
    chunks of every window of `demos` (a SequenceDataset)."""
    norm = getattr(policy_or_normalizer, "normalizer", policy_or_normalizer)
    if not hasattr(norm, "fit"):
        raise ValueError(f"policy_or_normalizer: got {type(policy_or_normalizer).__name__}, "
                         f"expected a policy or a fdp_lite.normalizer.Normalizer")
    windowed = isinstance(demos, SequenceDataset)
    d = demos.demos if windowed else as_demos(demos)
    action = demos.action if windowed else d.action
    if norm.obs_scale.numel() != d.obs_dim or norm.action_scale.numel() != action.shape[-1]:
        raise ValueError(f"demos: got obs_dim {d.obs_dim}, action_dim {action.shape[-1]}, expected the normalizer's "
                         f"{norm.obs_scale.numel()}, {norm.action_scale.numel()}")
    config = getattr(policy_or_normalizer, "config", None)
    if config is not None and config.action_relative_to:
        if not windowed:
            raise ValueError("demos: got raw demonstrations, expected a SequenceDataset for a policy with "
                             "relative actions (their range depends on the windows)")
        windows = demos.gather(torch.arange(len(demos)))
        action = policy_or_normalizer.relative(windows["obs"], windows["action"])
    return norm.fit(obs=d.obs, action=action)
