"""3D scenes with meshcat: primitives, lines, animations, MuJoCo models, offline HTML.

    vis = scene3d.viewer(reset=True)              # one meshcat server per process, reused
    paths = scene3d.mujoco_scene(vis, model, data)  # every visible geom, posed from data
    frames = scene3d.mujoco_pose_frames(model, qpos_list)
    scene3d.animate(vis, frames, fps=30)
    scene3d.set_camera(vis, (0.75, -0.85, 0.6))   # where the page's camera starts
    scene3d.export_html(vis, "drop")              # build/meshcat/drop.html, works offline

meshcat runs a small server in a subprocess; `static_html()` asks it for a self-contained page
(the viewer's JavaScript inlined, ~0.9 MB). Never call `vis.wait()` headless: it blocks until a
browser connects. Colours are (r, g, b) or (r, g, b, a) in [0, 1], or a 0xRRGGBB int.
"""
import atexit
import contextlib
import html
import io
import re
import signal
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import numpy as np

with warnings.catch_warnings():  # meshcat 0.3.2 imports zmq's deprecated ioloop module
    warnings.simplefilter("ignore", DeprecationWarning)
    import meshcat
    import meshcat.geometry as g
    from meshcat.animation import Animation

from ..paths import build_dir
from .plots import in_jupyter

# The process's meshcat viewer and its server subprocess (see `viewer`): one per process, reused.
_VIS = None
_SERVER = None

# MuJoCo geom type ids (mujoco.mjtGeom), spelled out so this module imports without mujoco.
PLANE, HFIELD, SPHERE, CAPSULE, ELLIPSOID, CYLINDER, BOX, MESH = 0, 1, 2, 3, 4, 5, 6, 7
WORLD_PLANE_SIZE = 5.0  # half-size drawn for an infinite MuJoCo plane (size 0), metres


def viewer(reset=False, quiet=True):
    """The process's meshcat Visualizer, started on first use and reused.

    The meshcat server runs in a subprocess that stops when this process exits, even when a
    test harness kills the kernel (on Linux); `vis.url()` is its address for a browser.
    reset=True deletes what earlier cells drew.
    """
    global _VIS
    if _VIS is None or _SERVER is None or _SERVER.poll() is not None:
        url = _start_server()
        with contextlib.redirect_stdout(io.StringIO()) if quiet else contextlib.nullcontext():
            _VIS = meshcat.Visualizer(zmq_url=url)
    elif reset:
        _VIS.delete()
        _VIS.set_animation(Animation(), play=False)
    return _VIS


def _start_server(timeout=30.0):
    """Start `python -m meshcat.servers.zmqserver`; return its zmq URL once it prints it.

    Unlike meshcat's own launcher, the server gets SIGTERM when its parent dies (Linux
    prctl PR_SET_PDEATHSIG), so a killed kernel leaves no server behind; its output is drained
    so that the pipe never fills.
    """
    global _SERVER
    preexec = None
    if sys.platform.startswith("linux"):
        def preexec():
            import ctypes
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # 1 = PR_SET_PDEATHSIG

    cmd = [sys.executable, "-u", "-m", "meshcat.servers.zmqserver"]
    _SERVER = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                               preexec_fn=preexec, text=True)
    atexit.register(_stop_server, _SERVER)
    deadline, seen = time.monotonic() + timeout, []
    for line in _SERVER.stdout:
        seen.append(line)
        found = re.search(r"zmq_url=(tcp://\S+)", line)
        if found:
            threading.Thread(target=lambda out: [None for _ in out], args=(_SERVER.stdout,), daemon=True).start()
            return found.group(1)
        if time.monotonic() > deadline:
            break
    _stop_server(_SERVER)
    raise RuntimeError("the meshcat server did not start; its output was:\n" + "".join(seen[-20:]))


def _stop_server(proc):
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()


def rgba_to_material(color=(0.6, 0.6, 0.6, 1.0), kind=g.MeshLambertMaterial):
    """A meshcat material for a colour (see module docstring for accepted forms)."""
    hexcolor, opacity = _hex_and_alpha(color)
    return kind(color=hexcolor, opacity=opacity)


def box(vis, path, size, color=(0.6, 0.6, 0.6), pose=None):
    """A box with full side lengths `size` = (x, y, z), centred at its frame."""
    size = _floats(size, "size", 3)
    return _place(vis, path, g.Box(size), color, pose)


def sphere(vis, path, radius, color=(0.6, 0.6, 0.6), pose=None):
    return _place(vis, path, g.Sphere(float(radius)), color, pose)


def ellipsoid(vis, path, radii, color=(0.6, 0.6, 0.6), pose=None):
    return _place(vis, path, g.Ellipsoid(_floats(radii, "radii", 3)), color, pose)


def cylinder(vis, path, radius, length, color=(0.6, 0.6, 0.6), pose=None):
    """A cylinder along its frame's z axis (MuJoCo's convention; three.js uses y), centred."""
    return _place(vis, path, _ZCylinder(float(length), float(radius)), color, pose)


def capsule(vis, path, radius, length, color=(0.6, 0.6, 0.6), pose=None):
    """A capsule along z: a cylinder of `length` (between the caps' centres) and two spheres."""
    radius, length = float(radius), float(length)
    node = vis[path]
    _place(node, "body", _ZCylinder(length, radius), color)
    for end, z in (("cap_top", length / 2), ("cap_bottom", -length / 2)):
        _place(node, end, g.Sphere(radius), color, _translation([0, 0, z]))
    node.set_transform(np.eye(4) if pose is None else _pose(pose))
    return node


def mesh(vis, path, vertices, faces, color=(0.6, 0.6, 0.6), pose=None):
    """A triangle mesh: vertices (N, 3), faces (M, 3) vertex indices."""
    vertices = np.asarray(vertices, dtype=np.float32)
    faces = np.asarray(faces, dtype=np.uint32)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise ValueError(f"vertices: got shape {vertices.shape}, expected (N, 3)")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"faces: got shape {faces.shape}, expected (M, 3)")
    return _place(vis, path, g.TriangularMeshGeometry(vertices, faces), color, pose)


def polyline(vis, path, points, color=(0.9, 0.2, 0.2), linewidth=2.0):
    """A line through `points` (N, 3), e.g. an end-effector trajectory.

    (Most browsers draw WebGL lines 1 pixel wide whatever `linewidth` says.)
    """
    pts = np.asarray(points, dtype=np.float32)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 2:
        raise ValueError(f"points: got shape {pts.shape}, expected (N, 3) with N >= 2")
    hexcolor, opacity = _hex_and_alpha(color)
    geometry = g.PointsGeometry(np.ascontiguousarray(pts.T))  # meshcat wants 3 x N float32
    material = g.LineBasicMaterial(color=hexcolor, opacity=opacity, linewidth=float(linewidth))
    node = vis[path]
    node.set_object(g.Line(geometry, material))
    return node


def animate(vis, frames, fps=30, play=True, repetitions=1):
    """Play `frames` (a list of dicts path -> 4x4 transform, one dict per frame) in the viewer.

    Paths are relative to `vis`, as given to the drawing functions. The animation is stored in
    the scene, so export_html afterwards keeps it (the page has play/pause controls).
    """
    if not isinstance(frames, (list, tuple)) or not frames:
        raise ValueError(f"frames: got {type(frames).__name__}, expected a non-empty list of dicts "
                         "path -> 4x4 transform")
    anim = Animation(default_framerate=fps)
    for i, frame in enumerate(frames):
        if not isinstance(frame, dict):
            raise ValueError(f"frames[{i}]: got {type(frame).__name__}, expected a dict path -> 4x4 transform")
        with anim.at_frame(vis, i) as at:
            for path, pose in frame.items():
                at[path].set_transform(_pose(pose))
    vis.set_animation(anim, play=play, repetitions=repetitions)
    return anim


def set_camera(vis, position, target=(0.0, 0.0, 0.0)):
    """Put meshcat's default camera at `position` (world frame, z up), looking at `target` (the
    page's orbit controls turn about it): the camera rig is moved to `target`, the camera placed
    at `position - target` in it."""
    target = np.asarray(_floats(target, "target", 3))
    x, y, z = np.asarray(_floats(position, "position", 3)) - target
    vis["/Cameras/default"].set_transform(_translation(target))
    # the camera object sits in a y-up frame ("rotated"): world (x, y, z) -> (x, z, -y)
    vis["/Cameras/default/rotated/<object>"].set_property("position", [float(x), float(z), float(-y)])


def export_html(vis, name):
    """Write the current scene (and its animation) as build/meshcat/<name>.html; return the path.

    The page is self-contained: open it in a browser with no server and no network.
    """
    path = build_dir("meshcat") / f"{name}.html"
    path.write_text(vis.static_html(), encoding="utf-8")
    return path


def show(vis, height=400):
    """In a notebook, an inline static snapshot of the scene (an IPython HTML object, ~0.9 MB: an
    iframe whose srcdoc holds the page, so it shows wherever the notebook is opened and in the saved
    or exported notebook); elsewhere print the server URL and return None."""
    if in_jupyter():
        return vis.render_static(height=height)
    print(f"meshcat scene: {vis.url()}")
    return None


def show_file(path, height=420):
    """In a notebook, an offline meshcat page (a file written by export_html / replay_html) inline,
    as an iframe whose `srcdoc` holds the whole page, so it shows wherever the notebook is opened
    and in the saved or exported notebook; elsewhere print the file's path."""
    path = Path(path)
    if in_jupyter():
        from IPython.display import HTML  # lazy: only inside a notebook

        page = html.escape(path.read_text(encoding="utf-8"), quote=True)
        return HTML(f'<div><iframe srcdoc="{page}" style="width: 100%; height: {int(height)}px; border: 0">'
                    '</iframe></div>')
    print(f"meshcat page: {path}")
    return None


# ---------------------------------------------------------------- MuJoCo


def geom_name(model, i, prefix="mujoco"):
    """The meshcat path of geom i: <prefix>/<geom name> (or geom<i> when it has none)."""
    name = model.geom(i).name or f"geom{i}"
    return f"{prefix}/{name.replace('/', '_')}"


def geom_rgba(model, i):
    """A geom's colour: its material's rgba when it has a material and its own rgba is the default."""
    rgba = np.array(model.geom_rgba[i], dtype=float)
    matid = int(model.geom_matid[i])
    if matid >= 0 and np.allclose(rgba, [0.5, 0.5, 0.5, 1.0]):
        rgba = np.array(model.mat_rgba[matid], dtype=float)
    return rgba


def visible_geoms(model, groups=(0, 1, 2)):
    """Ids of the geoms MuJoCo's viewer shows by default: in `groups`, not fully transparent,
    of a type meshcat can draw (not height fields or SDFs)."""
    drawable = (PLANE, SPHERE, CAPSULE, ELLIPSOID, CYLINDER, BOX, MESH)
    return [i for i in range(model.ngeom)
            if int(model.geom_group[i]) in groups and geom_rgba(model, i)[3] > 0
            and int(model.geom_type[i]) in drawable]


def geom_pose(data, i):
    """The 4x4 world transform of geom i from data.geom_xpos / data.geom_xmat."""
    pose = np.eye(4)
    pose[:3, :3] = np.asarray(data.geom_xmat[i]).reshape(3, 3)
    pose[:3, 3] = data.geom_xpos[i]
    return pose


def mujoco_scene(vis, model, data, prefix="mujoco", groups=(0, 1, 2)):
    """Draw every visible geom of a MuJoCo model (box, sphere, capsule, cylinder, plane,
    ellipsoid, mesh), posed from `data` (run mj_forward first) and coloured from its rgba.
    Returns the list of meshcat paths drawn, one per geom."""
    paths = []
    for i in visible_geoms(model, groups):
        kind, size, rgba = int(model.geom_type[i]), np.asarray(model.geom_size[i], dtype=float), geom_rgba(model, i)
        path = geom_name(model, i, prefix)
        c = tuple(rgba)
        if kind == BOX:
            box(vis, path, 2 * size, c)
        elif kind == SPHERE:
            sphere(vis, path, size[0], c)
        elif kind == ELLIPSOID:
            ellipsoid(vis, path, size, c)
        elif kind == CYLINDER:
            cylinder(vis, path, size[0], 2 * size[1], c)
        elif kind == CAPSULE:
            capsule(vis, path, size[0], 2 * size[1], c)
        elif kind == PLANE:  # size 0 means infinite in MuJoCo; draw a finite thin slab
            half = [s if s > 0 else WORLD_PLANE_SIZE for s in size[:2]]
            box(vis, path, [2 * half[0], 2 * half[1], 1e-3], c)
        elif kind == MESH:
            m = int(model.geom_dataid[i])
            v0, nv = int(model.mesh_vertadr[m]), int(model.mesh_vertnum[m])
            f0, nf = int(model.mesh_faceadr[m]), int(model.mesh_facenum[m])
            mesh(vis, path, model.mesh_vert[v0:v0 + nv], model.mesh_face[f0:f0 + nf], c)
        vis[path].set_transform(geom_pose(data, i))
        paths.append(path)
    return paths


def moving_geoms(model, ids):
    """The geoms of `ids` that can move: on a body not welded to the world, or on a mocap body."""
    bodies = model.geom_bodyid
    return [i for i in ids if int(model.body_weldid[bodies[i]]) != 0 or int(model.body_mocapid[bodies[i]]) >= 0]


def posed_data(model, qpos, mocap_pos=None, mocap_quat=None, data=None):
    """An MjData (`data`, else a new one) at `qpos` and the mocap poses, after forward kinematics."""
    import mujoco  # lazy: the drawing functions above need no mujoco

    data = mujoco.MjData(model) if data is None else data
    data.qpos[:] = qpos
    if mocap_pos is not None:
        data.mocap_pos[:] = mocap_pos
        data.mocap_quat[:] = mocap_quat
    mujoco.mj_kinematics(model, data)
    return data


def mujoco_pose_frames(model, qpos_list, prefix="mujoco", groups=(0, 1, 2), moving_only=True,
                       mocap_pos=None, mocap_quat=None):
    """Animation frames for a rollout: one dict path -> 4x4 geom transform per qpos in `qpos_list`.

    Each qpos (and, when given, the mocap poses of its step: mocap_pos (T, nmocap, 3) and
    mocap_quat (T, nmocap, 4)) is put into a scratch MjData and run through forward kinematics.
    With moving_only, geoms welded to the world (floors, static props) are left out of the frames.
    """
    if (mocap_pos is None) != (mocap_quat is None):
        given = "mocap_pos" if mocap_quat is None else "mocap_quat"
        raise ValueError(f"mocap_pos, mocap_quat: got only {given}, expected both or neither")
    if mocap_pos is not None and not len(mocap_pos) == len(mocap_quat) == len(qpos_list):
        raise ValueError(f"mocap_pos, mocap_quat: got {len(mocap_pos)} and {len(mocap_quat)} steps, expected "
                         f"{len(qpos_list)} (one per qpos)")
    ids = visible_geoms(model, groups)
    if moving_only:
        ids = moving_geoms(model, ids)
    names = [geom_name(model, i, prefix) for i in ids]
    data = None
    frames = []
    for k, qpos in enumerate(qpos_list):
        qpos = np.asarray(qpos, dtype=float)
        if qpos.shape != (model.nq,):
            raise ValueError(f"qpos_list[{k}]: got shape {qpos.shape}, expected ({model.nq},) = (model.nq,)")
        mocap = (None, None) if mocap_pos is None else (mocap_pos[k], mocap_quat[k])
        data = posed_data(model, qpos, *mocap, data=data)
        frames.append({name: geom_pose(data, i) for name, i in zip(names, ids)})
    return frames


# ---------------------------------------------------------------- helpers


class _ZCylinder(g.Cylinder):
    """meshcat's Cylinder turned so its axis is z (three.js cylinders run along y)."""

    def intrinsic_transform(self):
        return np.array([[1.0, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]])


def _place(vis, path, geometry, color, pose=None):
    node = vis[path]
    node.set_object(geometry, rgba_to_material(color))
    if pose is not None:
        node.set_transform(_pose(pose))
    return node


def _hex_and_alpha(color):
    if isinstance(color, (int, np.integer)):
        return int(color), 1.0
    c = _floats(color, "color", None)
    if len(c) not in (3, 4) or min(c) < 0 or max(c) > 1:
        raise ValueError(f"color: got {color!r}, expected (r, g, b) or (r, g, b, a) in [0, 1], or a 0xRRGGBB int")
    r, gr, b = (int(round(255 * x)) for x in c[:3])
    return (r << 16) | (gr << 8) | b, (c[3] if len(c) == 4 else 1.0)


def _floats(x, name, n):
    vals = [float(v) for v in np.asarray(x, dtype=float).ravel()]
    if n is not None and len(vals) != n:
        raise ValueError(f"{name}: got {len(vals)} numbers, expected {n}")
    return vals


def _translation(xyz):
    pose = np.eye(4)
    pose[:3, 3] = xyz
    return pose


def _pose(pose):
    pose = np.asarray(pose, dtype=float)
    if pose.shape == (3,):
        return _translation(pose)
    if pose.shape != (4, 4):
        raise ValueError(f"pose: got shape {pose.shape}, expected a 4x4 transform or a 3-vector")
    return pose
