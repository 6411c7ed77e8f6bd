"""Meshcat replays of arm-task episodes (fdp_lite.viz.replay, `python -m fdp_lite render`):
the offline page, the animation's poses against the simulation, and a headless-Chromium look."""
import base64
import copy
import os
import re
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from browser_helpers import chromium_binary

TASK, SEED = "cube-red", 0
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
                  "--use-angle=swiftshader", "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--window-size=800,600",
                  "--virtual-time-budget=5000"]


@pytest.fixture(autouse=True)
def build_in_tmp(tmp_path, monkeypatch):
    monkeypatch.setenv("FDP_BUILD_DIR", str(tmp_path / "build"))
    return tmp_path / "build"


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """`python -m fdp_lite render` run once, as a user would: (completed process, html path)."""
    root = tmp_path_factory.mktemp("render") / "build"
    out = root / f"{TASK}.html"
    env = dict(os.environ, FDP_BUILD_DIR=str(root), MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    proc = subprocess.run([sys.executable, "-m", "fdp_lite", "render", "--task", TASK, "--seed", str(SEED),
                           "--out", str(out)], capture_output=True, text=True, timeout=300, env=env)
    return proc, out


def decode_commands(html):
    """The meshcat commands a static page replays: one dict per embedded msgpack blob."""
    import umsgpack

    blobs = re.findall(r'data:application/octet-binary;base64,([A-Za-z0-9+/=]+)', html)
    return [umsgpack.unpackb(base64.b64decode(b)) for b in blobs]


def animation_tracks(commands):
    """meshcat path -> {'position': (F, 3), 'quaternion': (F, 4) as w, x, y, z, 'time': (F,)}."""
    anims = [c for c in commands if c.get("type") == "set_animation"]
    assert len(anims) == 1, f"expected one set_animation command, found {len(anims)}"
    tracks = {}
    for a in anims[0]["animations"]:
        out = {}
        for t in a["clip"]["tracks"]:
            keys = t["keys"]
            out["time"] = np.array([k["time"] for k in keys], dtype=float)
            out[t["name"].lstrip(".")] = np.array([k["value"] for k in keys], dtype=float)
        out["quaternion"] = out["quaternion"][:, [3, 0, 1, 2]]  # three.js x, y, z, w -> w, x, y, z
        tracks[a["path"]] = out
    return tracks, anims[0]


def quat_to_mat(q):
    import mujoco

    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(q, dtype=float) / np.linalg.norm(q))
    return m.reshape(3, 3)


# ------------------------------------------------------------------ the command and its page


def test_render_command_writes_a_self_contained_animated_page(rendered):
    proc, out = rendered
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert str(out) in proc.stdout and re.search(r"\b\d+ frames\b", proc.stdout), proc.stdout
    html = out.read_text(encoding="utf-8")
    assert len(html.encode()) > 100_000
    assert not re.search(r"<script[^>]*\bsrc\s*=", html, re.I)  # nothing fetched: viewer JS inlined
    assert not re.search(r"""(src|href)\s*=\s*["']?https?:""", html, re.I)
    assert "MeshCat.Viewer" in html
    commands = decode_commands(html)
    objects = [c["path"] for c in commands if c.get("type") == "set_object"]
    assert any("/meshcat/mujoco/" in p for p in objects) and any("/meshcat/paths/" in p for p in objects)
    assert any(c["object"]["geometries"][0]["type"] == "BufferGeometry" for c in commands
               if c.get("type") == "set_object" and "jaco_arm_link_1" in c["path"])  # the arm's meshes
    tracks, anim = animation_tracks(commands)
    frames = int(re.search(r"\b(\d+) frames\b", proc.stdout).group(1))
    finger = "/meshcat/mujoco/jaco_arm_jaco_hand_finger_tip_1"
    assert finger in tracks and len(tracks[finger]["time"]) == frames > 10
    assert np.ptp(tracks[finger]["position"], axis=0).max() > 0.05  # the hand moves
    assert anim["options"]["play"] is True


def test_render_rejects_bad_arguments(tmp_path, capsys):
    from fdp_lite.__main__ import main

    for argv, words in ((["--task", "nope", "--seed", "0", "--out", "build/x.html"], ["nope", "cube-red"]),
                        (["--task", TASK, "--seed", "-1", "--out", "build/x.html"], ["--seed", "-1"]),
                        (["--task", TASK, "--seed", "0", "--out", str(tmp_path / "x.txt")], ["--out", ".html"]),
                        (["--task", TASK, "--seed", "0", "--out", "build/x.png"], ["--out", ".html"])):
        with pytest.raises(SystemExit) as err:
            main(["render", *argv])
        assert err.value.code == 2
        msg = capsys.readouterr().err
        assert all(w in msg for w in words), msg
    from fdp_lite import cli
    from fdp_lite.viz import replay

    class Args:
        task, seed, out, checkpoint, components = "nope", 0, "build/x.html", None, False

    with pytest.raises(ValueError, match=r"task: got 'nope'"):
        cli.render_command(Args)
    with pytest.raises(ValueError, match="recordings"):
        replay.replay_html([], "build/x.html")


def test_render_writes_any_html_path_outside_build(tmp_path, capsys, monkeypatch):
    """--out may be any writable .html path (here under pytest's tmp_path, no build/ in it)."""
    from fdp_lite.__main__ import main
    from fdp_lite.viz import replay

    out = tmp_path / "pages" / "reach.html"  # its folder does not exist yet
    assert "build" not in out.parts
    assert main(["render", "--task", "reach", "--seed", "0", "--out", str(out)]) == 0
    assert out.stat().st_size > 100_000 and str(out) in capsys.readouterr().out
    monkeypatch.setenv("HOME", str(tmp_path))  # `~` is expanded
    assert replay.check_out("~/sub/replay.html") == tmp_path / "sub" / "replay.html"
    assert (tmp_path / "sub").is_dir()
    with pytest.raises(ValueError, match=r"out: got '.*replay\.txt', expected a path ending in \.html"):
        replay.check_out(tmp_path / "replay.txt")
    (tmp_path / "folder.html").mkdir()
    with pytest.raises(ValueError, match=r"out: got '.*folder\.html', expected a writable path \(Is a directory\)"):
        replay.check_out(tmp_path / "folder.html")
    (tmp_path / "file").write_text("")
    with pytest.raises(ValueError, match=r"--out: got '.*file/x\.html', expected a path whose folder can be created"):
        replay.check_out(tmp_path / "file" / "x.html", "--out")


# ------------------------------------------------------------------ poses against the simulation


def test_replayed_poses_match_the_simulation(build_in_tmp):
    """meshcat transforms in the exported page == data.geom_xpos / geom_xmat of the live rollout."""
    import mujoco

    from fdp_lite.envs.arm import make_env
    from fdp_lite.envs.experts import make_expert
    from fdp_lite.viz import replay, scene3d

    env = make_env(TASK, seed=SEED)
    env.reset(seed=SEED)
    expert = make_expert(TASK, seed=SEED)
    expert.reset(env)
    model, data = env.physics.model.ptr, env.physics.data.ptr
    live = {0: (data.geom_xpos.copy(), data.geom_xmat.copy())}  # reset ran mj_forward
    qpos, done, k = [data.qpos.copy()], False, 0
    while not done:
        _, _, done, _ = env.step(expert.act(env))
        k += 1
        qpos.append(data.qpos.copy())
        if k in (1, 25, 60, 100) or done:
            # after mj_step the derived fields lag one substep behind qpos: bring a copy of the
            # live data up to date (the rollout itself is left untouched)
            snap = copy.copy(data)
            mujoco.mj_kinematics(model, snap)
            live[k] = (snap.geom_xpos.copy(), snap.geom_xmat.copy())
    rec = replay.record_expert(TASK, SEED)
    np.testing.assert_array_equal(rec.qpos, np.stack(qpos))  # same seed, same episode
    page = replay.replay_html(rec, build_in_tmp / "poses.html")
    assert page.path == build_in_tmp / "poses.html" and page.frames == len(qpos)
    commands = decode_commands(page.path.read_text(encoding="utf-8"))
    tracks, _ = animation_tracks(commands)

    name = {i: "/meshcat/" + scene3d.geom_name(model, i, replay.SCENE_PREFIX) for i in range(model.ngeom)}
    ids = scene3d.visible_geoms(model)
    moving = [i for i in ids if name[i] in tracks]
    picks = [model.geom(n).id for n in ("brick_red_geom", "brick_blue_geom", "jaco_arm/link_3",
                                        "jaco_arm/jaco_hand/finger_tip_2")]
    picks += [i for i in moving if model.body_mocapid[model.geom_bodyid[i]] >= 0]  # the target pad
    assert set(picks) <= set(moving) and len(picks) >= 5
    checked = 0
    for k, (xpos, xmat) in live.items():
        for i in picks:
            t = tracks[name[i]]
            f = int(np.flatnonzero(t["time"] == k)[0])
            np.testing.assert_allclose(t["position"][f], xpos[i], atol=1e-9, err_msg=f"{name[i]} frame {k}")
            np.testing.assert_allclose(quat_to_mat(t["quaternion"][f]), xmat[i].reshape(3, 3), atol=1e-6,
                                       err_msg=f"{name[i]} frame {k}")
            checked += 1
    # geoms welded to the world are not animated: their one transform matches too
    transforms = {c["path"]: np.array(c["matrix"], dtype=float).reshape(4, 4).T
                  for c in commands if c.get("type") == "set_transform"}
    static = [i for i in ids if name[i] not in tracks]
    assert static and len(static) + len(moving) == len(ids)
    for i in static:
        np.testing.assert_allclose(transforms[name[i]], scene3d.geom_pose(data, i), atol=1e-6)
    assert checked == len(live) * len(picks)


# ------------------------------------------------------------------ headless Chromium


def screenshot(browser, html, png):
    with tempfile.TemporaryDirectory() as profile:
        cmd = [browser, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", f"--screenshot={png}",
               Path(html).resolve().as_uri()]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and Path(png).exists(), f"chromium failed ({proc.returncode}): {proc.stderr[-1500:]}"
    import cv2

    img = cv2.imread(str(png))
    assert img is not None and img.shape[:2] == (600, 800), f"could not read the screenshot {png}"
    return img.astype(int)


def colour_pixels(img):
    """Pixel counts of the scene's signature colours (BGR image): red (brick, pad), blue (brick),
    dark grey (the arm's links; meshcat's dark sky is blue-tinted, not grey)."""
    b, g, r = img[..., 0], img[..., 1], img[..., 2]
    return {"red": int(((r > 150) & (g < 90) & (b < 90)).sum()),
            "blue": int(((b > 140) & (r < 50) & (g < 50)).sum()),
            "dark_grey": int(((img.max(-1) < 60) & (np.abs(r - b) < 12)).sum())}


def test_exported_page_renders_in_headless_chromium(rendered, tmp_path):
    browser = chromium_binary()
    if browser is None:
        print("SKIP: no chromium or chromium-browser on PATH (.ci/run installs Debian's chromium with apt)")
        pytest.skip("no chromium or chromium-browser on PATH (.ci/run installs it with apt)")
    proc, out = rendered
    assert proc.returncode == 0, proc.stderr[-2000:]
    from fdp_lite.envs import suite
    from fdp_lite.viz import scene3d

    vis = scene3d.viewer(reset=True)  # the same page with nothing drawn: sky, grid, axes
    scene3d.set_camera(vis, suite("arm").camera[0])
    empty = tmp_path / "build" / "empty.html"
    empty.parent.mkdir(parents=True, exist_ok=True)
    empty.write_text(vis.static_html(), encoding="utf-8")

    with ThreadPoolExecutor(2) as pool:  # two Chromium processes side by side, one per core
        scene, blank = pool.map(lambda page, png: screenshot(browser, page, png),
                                [out, empty], [tmp_path / "scene.png", tmp_path / "empty.png"])
    changed = float((np.abs(scene - blank).max(-1) > 40).mean())
    c_scene, c_blank = colour_pixels(scene), colour_pixels(blank)
    print(f"screenshot: {changed:.1%} of pixels differ from the empty scene; colours {c_scene} vs empty {c_blank}")
    assert np.ptp(blank) > 50  # the empty page drew its sky gradient, so WebGL works at all
    assert changed > 0.05, "the replay looks like an empty meshcat scene"
    assert c_scene["red"] - c_blank["red"] > 30, "no red brick / pad in the screenshot"
    assert c_scene["blue"] - c_blank["blue"] > 30, "no blue brick in the screenshot"
    assert c_scene["dark_grey"] - c_blank["dark_grey"] > 500, "no arm in the screenshot"


def test_several_recordings_play_in_turn_with_one_path_colour_per_source(build_in_tmp):
    from fdp_lite.viz import replay

    recs = [replay.record_expert("reach", s) for s in (0, 1)]
    assert all(r.success and r.ee_path.shape == (r.steps + 1, 3) for r in recs)
    paths = {"seed 0": recs[0].ee_path, "seed 1": recs[1].ee_path, "straight": recs[0].ee_path[[0, -1]]}
    page = replay.replay_html(recs, build_in_tmp / "sub" / "two.html", paths=paths)
    assert isinstance(page, replay.ReplayPage) and page.path == build_in_tmp / "sub" / "two.html"
    assert page.frames == sum(len(r.qpos) for r in recs) and page.paths == list(paths)
    assert page.fps == round(1 / recs[0].control_dt)
    assert list(page.colors.values()) == replay.PATH_COLORS[:3]
    assert not hasattr(replay.replay_html, "last")  # what was drawn is returned, not stored
    text = page.path.read_text(encoding="utf-8")  # the page says which colour is which path
    legend = text[text.index('class="fdp-legend"'):]
    assert all(label in legend for label in paths) and "background:rgb(255,127,12)" in legend  # orange first
    lines = [c for c in decode_commands(page.path.read_text(encoding="utf-8"))
             if c.get("type") == "set_object" and c["path"].startswith("/meshcat/paths/")]
    assert sorted(c["path"] for c in lines) == ["/meshcat/paths/seed_0", "/meshcat/paths/seed_1",
                                                "/meshcat/paths/straight"]
    with pytest.raises(ValueError, match=r"paths\['bad'\]"):
        replay.replay_html(recs, build_in_tmp / "x.html", paths={"bad": np.zeros((5, 2))})
    other = replay.record_expert("place-low", 0)
    with pytest.raises(ValueError, match=r"recordings\[1\]"):
        replay.replay_html([recs[0], other], build_in_tmp / "x.html")
