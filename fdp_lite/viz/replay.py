"""Meshcat replays of arm-task rollouts, exported as offline HTML.

    rec = replay.record_episode("cube-red", seed=0)     # the scripted expert, one episode
    replay.replay_html(rec, "build/cube-red.html")      # scene + animation + end-effector path
    replay.replay_html([rec0, rec1], "build/two.html", paths={"mode 0": p0, "mode 1": p1})

A `Recording` holds the rollout's qpos (and mocap poses) per control step, so the replay
re-runs forward kinematics and poses every geom exactly as the simulation had it. The page draws
every visible geom of the MuJoCo model (boxes, spheres, capsules, cylinders, planes, the arm's
meshes), plays the rollout as a meshcat animation (play/pause and a time slider in the page's
controls), and overlays end-effector paths as coloured polylines, one colour per source.

`python -m fdp_lite render --task NAME --seed S --out build/NAME.html` writes one expert episode;
with `--checkpoint PATH --components`, each FDP component's plan and rollout (viz/components.py).
"""
import copy
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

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

# Where the page's camera starts (world frame, z up; it looks at the origin, near the bricks).
CAMERA_POSITION = (0.75, -0.85, 0.6)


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

    @property
    def steps(self):
        return len(self.qpos) - 1

    @property
    def label(self):
        return f"{self.task} seed {self.seed}"


def record_rollout(env, act, task="rollout", seed=0, mode=0, max_steps=None):
    """Run `act(env) -> action` in an already reset `env` until done; return a Recording.

    `env` follows fdp_lite.envs.arm.ArmEnv (physics, ee_pos(), step(), control_dt).
    """
    physics = env.physics
    model, data = physics.model.ptr, physics.data.ptr
    qpos, ee, mpos, mquat = [], [], [], []

    def snap():
        qpos.append(np.array(data.qpos, dtype=float))
        ee.append(np.array(env.ee_pos(), dtype=float).reshape(3))
        mpos.append(np.array(data.mocap_pos, dtype=float))
        mquat.append(np.array(data.mocap_quat, dtype=float))

    snap()
    success, done, limit = False, False, max_steps if max_steps is not None else getattr(env, "max_steps", 10_000)
    while not done and len(qpos) <= limit:
        _, success, done, _ = env.step(act(env))
        snap()
    return Recording(task=task, seed=int(seed), model=copy.deepcopy(model), qpos=np.stack(qpos),
                     ee_path=np.stack(ee), success=bool(success), control_dt=float(env.control_dt),
                     mode=int(mode), mocap_pos=np.stack(mpos) if model.nmocap else None,
                     mocap_quat=np.stack(mquat) if model.nmocap else None)


def record_episode(task, seed=0):
    """One episode of `task`'s scripted expert in make_env(task, seed); returns a Recording
    (qpos per control step, pinch-site path, success, the expert's mode)."""
    from ..envs.arm import make_env
    from ..envs.experts import make_expert
    from ..envs.registry import check_task

    check_task(task)
    seed = _seed(seed)
    env = make_env(task, seed=seed)
    env.reset(seed=seed)
    expert = make_expert(task, seed=seed)
    expert.reset(env)
    rec = record_rollout(env, expert.act, task=task, seed=seed)
    rec.mode = int(getattr(expert, "mode", 0))
    return rec


def pose_frames(rec, moving_only=True):
    """Animation frames of a Recording: one dict meshcat path -> 4x4 geom transform per step.

    Forward kinematics from the recorded qpos and mocap poses in a scratch MjData; with
    moving_only, geoms welded to the world (drawn once, where they are) are left out.
    """
    from . import scene3d

    model = rec.model
    data = _scratch_data(rec, 0)
    ids = scene3d.visible_geoms(model)
    if moving_only:
        ids = [i for i in ids if _moves(model, i)]
    names = [scene3d.geom_name(model, i, SCENE_PREFIX) for i in ids]
    frames = []
    for k in range(len(rec.qpos)):
        data = _scratch_data(rec, k, data)
        frames.append({name: scene3d.geom_pose(data, i) for name, i in zip(names, ids)})
    return frames


def replay_html(recordings, out, paths=None, fps=None, play=True, camera=CAMERA_POSITION):
    """Draw the scene, animate the recording(s), overlay paths and write offline HTML to `out`.

    recordings: a Recording or a list of them (same scene, e.g. seeds of one task): the
      animation plays them one after the other; the scene is drawn from the first.
    out: the .html file to write; it must lie under build/ (or under $FDP_BUILD_DIR).
    paths: dict label -> (N, 3) points, one polyline and colour per label (PATH_COLORS in order);
      default: each recording's end-effector path, labelled "<task> seed <seed>".
    fps: animation frame rate (default: real time, 1 / control_dt).
    camera: where the page's camera starts (world frame; it looks at the origin).
    Returns the path written. `replay_html.last` holds what was drawn (frames, paths, colours).
    """
    from . import scene3d

    recs = _as_recordings(recordings)
    out = check_out(out)
    if paths is None:
        paths = {r.label: r.ee_path for r in recs}
    paths = _check_paths(paths)
    fps = int(round(1.0 / recs[0].control_dt)) if fps is None else int(fps)
    if fps < 1:
        raise ValueError(f"fps: got {fps}, expected >= 1")

    vis = scene3d.viewer(reset=True)
    scene3d.mujoco_scene(vis, recs[0].model, _scratch_data(recs[0], 0), prefix=SCENE_PREFIX)
    colors = {}
    for n, (label, pts) in enumerate(paths.items()):
        colors[label] = PATH_COLORS[n % len(PATH_COLORS)]
        scene3d.polyline(vis, f"{PATHS_PREFIX}/{_node_name(label)}", pts, colors[label], linewidth=3.0)
    frames = [f for r in recs for f in pose_frames(r)]
    scene3d.animate(vis, frames, fps=fps, play=play)
    set_camera(vis, camera)
    out.write_text(vis.static_html(), encoding="utf-8")
    replay_html.last = {"frames": len(frames), "paths": list(paths), "colors": colors, "fps": fps}
    return out


replay_html.last = None


def set_camera(vis, position=CAMERA_POSITION):
    """Put meshcat's default camera at `position` (world frame, z up), looking at the origin
    (the page's orbit controls turn about the origin)."""
    x, y, z = (float(v) for v in position)
    # the camera object sits in a y-up frame ("rotated"): world (x, y, z) -> (x, z, -y)
    vis["/Cameras/default/rotated/<object>"].set_property("position", [x, z, -y])


def render_command(args):
    """`python -m fdp_lite render --task NAME --seed S --out build/NAME.html` (one expert episode);
    with `--checkpoint PATH --components`, each FDP component's chunk and rollout (viz.components)."""
    from ..envs.registry import check_task

    checkpoint, components = getattr(args, "checkpoint", None), getattr(args, "components", False)
    if components and checkpoint is None:
        raise ValueError("--components: got no --checkpoint, expected --checkpoint PATH (an FDP checkpoint) "
                         "with --components")
    if checkpoint is not None and not components:
        raise ValueError(f"--checkpoint: got {checkpoint!r} without --components, expected --components with it "
                         "(render without --checkpoint replays the scripted expert)")
    if components:
        from .components import components_command

        return components_command(args)
    check_task(args.task)
    seed = _seed(args.seed, "--seed")
    out = check_out(args.out, "--out")
    rec = record_episode(args.task, seed)
    path = replay_html(rec, out)
    info = replay_html.last
    legend = ", ".join(f"{k}: rgb{tuple(round(c, 2) for c in v)}" for k, v in info["colors"].items())
    print(f"{path}: {info['frames']} frames at {info['fps']} fps, {path.stat().st_size / 1e6:.1f} MB "
          f"(task {args.task}, seed {seed}, success {rec.success}, expert mode {rec.mode}; paths {legend})")
    return 0


# ---------------------------------------------------------------- helpers


def build_root():
    """The build folder outputs must go under: $FDP_BUILD_DIR, else the repo's build/."""
    from ..paths import REPO

    return Path(os.environ.get("FDP_BUILD_DIR", REPO / "build")).resolve()


def check_out(out, name="out"):
    """`out` as a resolved Path ending in .html inside a build/ folder (its parent is created)."""
    if not isinstance(out, (str, os.PathLike)) or not str(out):
        raise ValueError(f"{name}: got {out!r}, expected a path to an .html file under build/")
    path = Path(out).expanduser().resolve()
    if path.suffix.lower() not in (".html", ".htm"):
        raise ValueError(f"{name}: got {str(out)!r}, expected a path ending in .html")
    root = build_root()
    if not (path.is_relative_to(root) or "build" in path.parent.parts):
        raise ValueError(f"{name}: got {str(out)!r}, expected a path under build/ (e.g. build/replay.html) "
                         f"or under {root}")
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def _seed(seed, name="seed"):
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"{name}: got {seed!r}, expected an integer >= 0")
    return int(seed)


def _as_recordings(recordings):
    recs = [recordings] if isinstance(recordings, Recording) else list(recordings) \
        if isinstance(recordings, (list, tuple)) else None
    if not recs or not all(isinstance(r, Recording) for r in recs):
        raise ValueError(f"recordings: got {type(recordings).__name__}, expected a Recording or a non-empty "
                         "list of them (from record_episode or record_rollout)")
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


def _moves(model, i):
    body = model.geom_bodyid[i]
    return int(model.body_weldid[body]) != 0 or int(model.body_mocapid[body]) >= 0 \
        or int(model.body_mocapid[model.body_weldid[body]]) >= 0


def _scratch_data(rec, k, data=None):
    """An MjData posed at step k of `rec` (qpos and mocap poses, then kinematics)."""
    import mujoco

    data = mujoco.MjData(rec.model) if data is None else data
    data.qpos[:] = rec.qpos[k]
    if rec.mocap_pos is not None:
        data.mocap_pos[:] = rec.mocap_pos[k]
        data.mocap_quat[:] = rec.mocap_quat[k]
    mujoco.mj_kinematics(rec.model, data)
    return data
