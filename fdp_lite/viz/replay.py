"""Meshcat replays of rollouts on either suite (arm tasks, MetaWorld), exported as offline HTML.

    rec = replay.record_expert("cube-red", seed=0)      # the scripted expert, one episode
    rec = replay.record_policy(policy, "cube-red", 0)   # a policy's closed-loop episode
    page = replay.replay_html(rec, "build/cube-red.html")  # scene + animation + end-effector path
    page = replay.replay_html([rec0, rec1], "two.html", paths={"mode 0": p0, "mode 1": p1})
    page.path, page.frames, page.colors                  # what was written and drawn (a ReplayPage)

A `Recording` holds the rollout's qpos (and mocap poses) per control step, so the replay
re-runs forward kinematics and poses every geom exactly as the simulation had it. The page draws
every visible geom of the MuJoCo model (boxes, spheres, capsules, cylinders, planes, the arm's
meshes), plays the rollout as a meshcat animation (play/pause and a time slider in the page's
controls), and overlays end-effector paths as coloured polylines, one colour per source.

`python -m fdp_lite render --task NAME --seed S --out PATH.html` writes one expert episode
(fdp_lite.cli).
"""
import copy
import html
import os
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import scene3d

# One colour per path source, in order (Tableau 10, without red and blue: the bricks are red and blue).
PATH_COLORS = [
    (1.00, 0.50, 0.05),  # orange
    (0.17, 0.63, 0.17),  # green
    (0.58, 0.40, 0.74),  # purple
    (0.09, 0.75, 0.81),  # cyan
    (0.89, 0.47, 0.76),  # pink
    (0.74, 0.74, 0.13),  # olive
    (0.55, 0.34, 0.29),  # brown
    (0.50, 0.50, 0.50),  # grey
]

SCENE_PREFIX = "mujoco"  # meshcat path of the MuJoCo geoms
PATHS_PREFIX = "paths"   # meshcat path of the end-effector polylines



@dataclass
class Recording:
    """One rollout: qpos per control step (first row: after reset), end-effector path, outcome."""
    task: str
    seed: int
    model: object                 # mujoco.MjModel (a copy, so later resets cannot change it)
    qpos: np.ndarray              # (T + 1, nq)
    ee_path: np.ndarray           # (T + 1, 3) pinch-site positions
    success: bool
    control_dt: float
    mode: int = 0                 # the expert's mode (multimodal tasks), 0 otherwise
    mocap_pos: np.ndarray = field(default=None)   # (T + 1, nmocap, 3) or None
    mocap_quat: np.ndarray = field(default=None)  # (T + 1, nmocap, 4) or None
    suite: str = "arm"            # the env's suite: "arm" or "metaworld"

    @property
    def steps(self):
        return len(self.qpos) - 1

    @property
    def label(self):
        return f"{self.task} seed {self.seed}"


@dataclass(frozen=True)
class ReplayPage:
    """What replay_html wrote and drew: the page's path, its animation frames and frame rate,
    the path labels (in order) and each label's rgb colour."""
    path: Path
    frames: int
    paths: list
    colors: dict
    fps: int


# ---------------------------------------------------------------- recording


def record_rollout(env, act, task="rollout", seed=0, mode=0, max_steps=None, observe=None):
    """Run `act(env) -> action` in an already reset `env` until done; return a Recording.

    `env` is an environment of either suite (model and data: its MuJoCo model and state, ee_pos(),
    step(), control_dt, suite); `observe`, when given, gets each new observation (`observe(obs)`,
    after every step). Stops at done or after `max_steps` control steps (default: env.max_steps; 0:
    the current state alone).
    """
    model, data = env.model, env.data
    qpos, ee, mpos, mquat = [], [], [], []

    def snap():
        qpos.append(np.array(data.qpos, dtype=float))
        ee.append(np.array(env.ee_pos(), dtype=float).reshape(3))
        mpos.append(np.array(data.mocap_pos, dtype=float))
        mquat.append(np.array(data.mocap_quat, dtype=float))

    snap()
    success, done, limit = False, False, max_steps if max_steps is not None else getattr(env, "max_steps", 10_000)
    while not done and len(qpos) <= limit:
        obs, success, done, _ = env.step(act(env))
        if observe is not None:
            observe(obs)
        snap()
    return Recording(task=task, seed=int(seed), model=copy.deepcopy(model), qpos=np.stack(qpos),
                     ee_path=np.stack(ee), success=bool(success), control_dt=float(env.control_dt),
                     mode=int(mode), mocap_pos=np.stack(mpos) if model.nmocap else None,
                     mocap_quat=np.stack(mquat) if model.nmocap else None, suite=env.suite)


def record_expert(task, seed=0, suite=None):
    """One episode of `task`'s scripted expert (an arm or a MetaWorld task) from reset(seed); returns
    a Recording (qpos per control step, hand path, success, the expert's mode)."""
    from ..envs import suite_of_task

    suite = suite_of_task(task, suite)  # a caller that resolved the task's suite passes it
    seed = check_seed(seed)
    env = suite.make_env(task)
    env.reset(seed=seed)
    expert = suite.make_expert(task, seed=seed)
    expert.reset(env)
    return record_rollout(env, expert.act, task=task, seed=seed, mode=int(getattr(expert, "mode", 0)))


def record_policy(policy, task, seed=0, noise_seed=None, options=None, max_steps=None, env=None):
    """One closed-loop episode of `policy` in an environment of `task` (an arm or a MetaWorld task)
    reading the policy's action space, from reset(seed); returns a Recording.

    Receding horizon as the evaluator runs it (evaluate.PolicyAgent): a To-step observation
    history, the Ta executed actions of each chunk, then a new chunk. The policy's noise comes
    from a torch generator seeded with `noise_seed` (default: `seed`); `options` (a dict) go to
    every predict_action call, e.g. {"sampler": "ddpm", "num_steps": 100}, or {"component": 0}
    for one FDP component alone. Stops at done or after `max_steps` control steps (default: the
    env's max_steps). `env`: an environment of `task` in the policy's action space to reuse
    (it is reset here), else one is built.
    """
    from ..envs import suite_of_task
    from ..evaluate import PolicyAgent  # torch: replay_html does not need it

    seed = check_seed(seed)
    noise_seed = seed if noise_seed is None else check_seed(noise_seed, "noise_seed")
    if options is not None and not isinstance(options, dict):
        raise ValueError(f"options: got {type(options).__name__}, expected a dict of predict_action options or None")
    max_steps = _check_max_steps(max_steps)
    if env is None:
        env = suite_of_task(task).make_env(task, policy.config.action_space)
    elif env.name != task or env.action_space != policy.config.action_space:
        raise ValueError(f"env: got a {env.name!r} env reading {env.action_space!r} actions, expected one of task "
                         f"{task!r} reading the policy's {policy.config.action_space!r} actions")
    agent = PolicyAgent(policy, noise_seed, options)
    agent.check(env, task)
    agent.reset(0, env, env.reset(seed=seed), seed)
    queue = deque()

    def act(_):
        if not queue:
            queue.extend(agent.plan([0], {0: env})[0])  # (Ta, Da)
        return queue.popleft()

    return record_rollout(env, act, task=task, seed=seed, max_steps=max_steps,
                          observe=lambda obs: agent.observe(0, obs))


# ---------------------------------------------------------------- the page


def pose_frames(rec, moving_only=True):
    """Animation frames of a Recording: one dict meshcat path -> 4x4 geom transform per step.

    Forward kinematics from the recorded qpos and mocap poses in a scratch MjData; with
    moving_only, geoms welded to the world (drawn once, where they are) are left out.
    """
    return scene3d.mujoco_pose_frames(rec.model, rec.qpos, prefix=SCENE_PREFIX, moving_only=moving_only,
                                      mocap_pos=rec.mocap_pos, mocap_quat=rec.mocap_quat)


def replay_html(recordings, out, paths=None, fps=None, play=True, camera=None, target=None):
    """Draw the scene, animate the recording(s), overlay paths and write offline HTML to `out`.

    recordings: a Recording or a list of them (same scene, e.g. seeds of one task): the
      animation plays them one after the other; the scene is drawn from the first.
    out: the .html file to write (any writable path; `~` is expanded, its folder created).
    paths: dict label -> (N, 3) points, one polyline and colour per label (PATH_COLORS in order);
      default: each recording's end-effector path, labelled "<task> seed <seed>".
    fps: animation frame rate (default: real time, 1 / control_dt).
    play: whether the page starts playing the animation.
    camera, target: where the page's camera starts and the point it looks at (world frame; default
      the recordings' suite's `camera`: fdp_lite.envs.suite(name).camera).
    It draws in the process's meshcat viewer (scene3d.viewer), clearing what was drawn there.
    Returns a ReplayPage: the path written, the frame count, the path labels, their colours, fps.
    """
    recs = _as_recordings(recordings)
    out = check_out(out)
    paths = _check_paths({r.label: r.ee_path for r in recs} if paths is None else paths)
    fps = int(round(1.0 / recs[0].control_dt)) if fps is None else int(fps)
    if fps < 1:
        raise ValueError(f"fps: got {fps}, expected >= 1")

    vis = scene3d.viewer(reset=True)
    first = recs[0]
    scene3d.mujoco_scene(vis, first.model, scene3d.posed_data(first.model, first.qpos[0], *_mocap(first, 0)),
                         prefix=SCENE_PREFIX)
    colors = {label: PATH_COLORS[n % len(PATH_COLORS)] for n, label in enumerate(paths)}
    for label, pts in paths.items():
        scene3d.polyline(vis, f"{PATHS_PREFIX}/{_node_name(label)}", pts, colors[label], linewidth=3.0)
    frames = [f for r in recs for f in pose_frames(r)]
    scene3d.animate(vis, frames, fps=fps, play=play)
    from ..envs import suite

    position, looks_at = suite(first.suite).camera
    scene3d.set_camera(vis, camera or position, target or looks_at)
    out.write_text(with_legend(vis.static_html(), colors), encoding="utf-8")
    return ReplayPage(path=out, frames=len(frames), paths=list(paths), colors=colors, fps=fps)


def with_legend(page, colors):
    """A meshcat page with a legend in its top-left corner: one line per path label, in its colour
    (`colors`: label -> rgb in 0..1), so the page says which path is which."""
    rows = "".join(f'<div><span style="display:inline-block;width:1.6em;height:0.35em;margin-right:0.4em;'
                   f'vertical-align:middle;background:rgb({int(255 * r)},{int(255 * g)},{int(255 * b)})"></span>'
                   f'{html.escape(label)}</div>' for label, (r, g, b) in colors.items())
    legend = (f'<div class="fdp-legend" style="position:fixed;top:8px;left:8px;z-index:10;padding:4px 8px;'
              f'background:rgba(255,255,255,0.85);font:13px sans-serif;border-radius:4px">{rows}</div>')
    return page.replace("</body>", legend + "</body>", 1) if "</body>" in page else page + legend


# ---------------------------------------------------------------- argument checks


def check_out(out, name="out"):
    """`out` as a resolved Path ending in .html (`~` expanded, its parent folder created)."""
    if not isinstance(out, (str, os.PathLike)) or not str(out):
        raise ValueError(f"{name}: got {out!r}, expected a path to an .html file")
    path = Path(out).expanduser().resolve()
    if path.suffix.lower() not in (".html", ".htm"):
        raise ValueError(f"{name}: got {str(out)!r}, expected a path ending in .html")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ValueError(f"{name}: got {str(out)!r}, expected a path whose folder can be created "
                         f"({e.strerror}: {e.filename})") from e
    existed = path.exists()
    try:  # open it for appending (and remove it again if it is new): writable, whoever runs this
        with open(path, "a", encoding="utf-8"):
            pass
    except OSError as e:
        raise ValueError(f"{name}: got {str(out)!r}, expected a writable path ({e.strerror})") from e
    if not existed:
        path.unlink()
    return path


def check_seed(seed, name="seed"):
    """`seed` as an int, if it is an integer >= 0."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"{name}: got {seed!r}, expected an integer >= 0")
    return int(seed)


def _check_max_steps(max_steps):
    if max_steps is not None and (isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer))
                                  or max_steps < 1):
        raise ValueError(f"max_steps: got {max_steps!r}, expected an integer >= 1 or None")
    return max_steps


def _as_recordings(recordings):
    recs = [recordings] if isinstance(recordings, Recording) else list(recordings) \
        if isinstance(recordings, (list, tuple)) else None
    if not recs or not all(isinstance(r, Recording) for r in recs):
        raise ValueError(f"recordings: got {type(recordings).__name__}, expected a Recording or a non-empty "
                         "list of them (from record_expert, record_policy or record_rollout)")
    first = recs[0].model
    names = [first.geom(i).name for i in range(first.ngeom)]
    for k, r in enumerate(recs[1:], 1):
        if r.model.nq != first.nq or [r.model.geom(i).name for i in range(r.model.ngeom)] != names:
            raise ValueError(f"recordings[{k}]: its scene ({r.task}) differs from recordings[0]'s ({recs[0].task}); "
                             "expected recordings of one scene (replay other tasks separately)")
    return recs


def _check_paths(paths):
    if not isinstance(paths, dict):
        raise ValueError(f"paths: got {type(paths).__name__}, expected a dict label -> (N, 3) points")
    checked = {}
    for label, pts in paths.items():
        arr = np.asarray(pts, dtype=float)
        if arr.ndim != 2 or arr.shape[1] != 3 or len(arr) < 2 or not np.isfinite(arr).all():
            raise ValueError(f"paths[{label!r}]: got shape {arr.shape}, expected finite (N, 3) points with N >= 2")
        checked[str(label)] = arr
    return checked


def _node_name(label):
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in label) or "path"


def _mocap(rec, k):
    """(mocap_pos, mocap_quat) of step k of `rec`, (None, None) for a model without mocap bodies."""
    return (None, None) if rec.mocap_pos is None else (rec.mocap_pos[k], rec.mocap_quat[k])
