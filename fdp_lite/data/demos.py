"""Demonstrations in memory (`Demos`) and on disk.

The demonstration file (`.npz`, written by `collect` / `save_demos`, read by `load_demos`)
---------------------------------------------------------------------------------------------
All episodes of one file are concatenated along time; `episode_ends` marks the boundaries.

    format          str      "fdp_lite.demos"
    format_version  int      FORMAT_VERSION (1)
    obs             (T, Do)  float32  the state observation *before* each action
    action          (T, Da)  float32  the expert's action at that step, in the suite's default action
                                      space (arm: 6 absolute joint targets + 1 gripper command in
                                      [-1, 1]; MetaWorld: hand move (3) + gripper)
    ee_pos          (T, 3)   float32  the pinch site's position at that step (for drawing paths)
    ee_action       (T, 5)   float32  the same action as an end-effector target ("ee" action space):
                                      pinch position and hand yaw that the joint targets put the
                                      hand at (forward kinematics) + the gripper command (optional)
    episode_ends    (E,)     int64    cumulative: episode i is rows [ends[i-1], ends[i]) (ends[-1] = T)
    task            (E,)     str      the task of each episode
    mode            (E,)     int64    which mode the expert took in each episode (0 for unimodal tasks)
    seed            (E,)     int64    the environment seed of each episode (replay it with the same seed)
    metadata        str      JSON: suite (the Suite's name; absent in older files: arm), obs_dim,
                             action_dim, control_dt, max_steps, settle_steps, what the suite records
                             (arm: obs_layout, name -> [start, stop) of the state vector; MetaWorld:
                             variations_per_seed_block), and how it was collected (episodes tried,
                             successes, first seed, seconds)

Only successful episodes are stored. Strings are stored as numpy unicode arrays, so the file
loads with `allow_pickle=False`.
"""
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..envs import suite
from ..paths import replace_atomically

FORMAT = "fdp_lite.demos"
FORMAT_VERSION = 1
REQUIRED = ("format", "format_version", "obs", "action", "episode_ends", "task", "mode", "seed", "metadata")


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

    def actions(self, action_space=None):
        """The actions (T, Da) in one of the suite's action spaces (None: its default): arm "joint"
        (`action`) or "ee" (`ee_action`), or MetaWorld's "delta" (`action`: hand move + gripper)."""
        s = suite(self.metadata.get("suite", "arm"))  # files from before the suite was recorded: arm
        if action_space is not None and action_space not in s.action_spaces:
            raise ValueError(f"action_space: got {action_space!r} for {self.path or 'these demos'}, of the {s.title} "
                             f"suite: expected one of {', '.join(s.action_spaces)}")
        action_space = s.check_action_space(action_space)
        if action_space == next(iter(s.action_spaces)):
            return self.action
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
                "ee_action": self.ee_action[a:b], "task": str(self.tasks[i]), "mode": int(self.modes[i]),
                "seed": int(self.seeds[i])}

    def subset(self, episodes):
        """A Demos of only these episodes (indices, in the given order)."""
        eps = [self.episode(i) for i in episodes]
        if not eps:
            raise ValueError(f"episodes: got none, expected at least one episode of {self!r}")
        return Demos(obs=np.concatenate([e["obs"] for e in eps]), action=np.concatenate([e["action"] for e in eps]),
                     episode_ends=np.cumsum([len(e["obs"]) for e in eps]), tasks=[e["task"] for e in eps],
                     modes=[e["mode"] for e in eps], seeds=[e["seed"] for e in eps],
                     ee_pos=np.concatenate([e["ee_pos"] for e in eps]),
                     ee_action=np.concatenate([e["ee_action"] for e in eps]), metadata=dict(self.metadata))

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


def save_demos(demos, path):
    """Write `demos` to `path` (.npz, the format in this module's docstring); return the path."""
    path = Path(path)
    if path.suffix != ".npz":
        raise ValueError(f"out: got {str(path)!r}, expected a path ending in .npz")
    meta = {**demos.metadata, "obs_dim": demos.obs_dim, "action_dim": demos.action_dim}

    def write(tmp):
        with open(tmp, "wb") as f:  # a file object: numpy would otherwise append .npz to the temp name
            np.savez_compressed(f, format=np.array(FORMAT), format_version=np.array(FORMAT_VERSION, np.int64),
                                obs=demos.obs, action=demos.action, ee_pos=demos.ee_pos,
                                ee_action=demos.ee_action, episode_ends=demos.episode_ends, task=demos.tasks,
                                mode=demos.modes, seed=demos.seeds, metadata=np.array(json.dumps(meta)))
    return replace_atomically(path, write)


def load_demos(path):
    """The Demos stored at `path`; a file of another format or version, or a damaged one, is a
    ValueError naming the file and saying what is wrong."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"path: got {str(path)!r}, expected an existing demonstration file (.npz)")
    again = f"collect it again with `python -m fdp_lite collect --task TASK --episodes N --out {path}`"
    with open(path, "rb") as file:
        is_zip = file.read(4) == b"PK\x03\x04"
    if not is_zip:  # np.load would try it as a pickle and advise loading it unsafely
        raise ValueError(f"demonstration file {path}: got an unreadable file (not a zip/npz archive), expected a "
                         f"{FORMAT!r} .npz file: {again}")
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = dict(npz)  # every array read now: a damaged one (bad CRC, cut short) fails here
    except Exception as e:
        raise ValueError(f"demonstration file {path}: got an unreadable file ({_first_line(e)}), expected a "
                         f"{FORMAT!r} .npz file: it may be truncated or corrupted; {again}") from None
    missing = [k for k in REQUIRED if k not in arrays]
    if "format" in arrays and str(arrays["format"]) != FORMAT:
        raise ValueError(f"demonstration file {path}: got format {str(arrays['format'])!r}, expected {FORMAT!r}")
    if missing:
        raise ValueError(f"demonstration file {path}: got keys {sorted(arrays)}, expected a {FORMAT!r} file with "
                         f"{', '.join(REQUIRED)} (missing {', '.join(missing)}): {again}")
    version = int(arrays["format_version"])
    if version != FORMAT_VERSION:
        raise ValueError(f"demonstration file {path}: got format_version {version}, expected {FORMAT_VERSION}")
    try:
        meta = json.loads(str(arrays["metadata"]))
    except json.JSONDecodeError as e:
        raise ValueError(f"demonstration file {path}: got metadata that is not JSON, expected a JSON object") from e
    return Demos(obs=arrays["obs"], action=arrays["action"], episode_ends=arrays["episode_ends"],
                 tasks=arrays["task"], modes=arrays["mode"], seeds=arrays["seed"], ee_pos=arrays.get("ee_pos"),
                 ee_action=arrays.get("ee_action"), metadata=meta, path=str(path))


def _first_line(e):
    """An exception as one short line: its type and its message's first line."""
    lines = str(e).strip().splitlines()
    return f"{type(e).__name__}: {lines[0]}" if lines else type(e).__name__


def as_demos(demos):
    """A Demos from a Demos, a path, or a list of either (concatenated)."""
    if isinstance(demos, Demos):
        return demos
    if isinstance(demos, (str, Path)):
        return load_demos(demos)
    if isinstance(demos, (list, tuple)):
        return concat([as_demos(d) for d in demos])
    raise ValueError(f"demos: got {type(demos).__name__}, expected a Demos, a path to a .npz file, or a list of them")
