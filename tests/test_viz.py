"""fdp_lite.viz: rerun plots (a training run streaming its loss into one too) and meshcat scenes.
Notebook 00's exercise checks are in tests/test_exercises_tools.py."""
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fdp_lite.viz import plots


@pytest.fixture(autouse=True)
def build_in_tmp(tmp_path, monkeypatch):
    """Every test writes its outputs under a fresh build root, not the repo's build/."""
    monkeypatch.setenv("FDP_BUILD_DIR", str(tmp_path / "build"))
    return tmp_path / "build"


def _rrd_ok(path):
    data = path.read_bytes()
    return len(data) > 100 and data[:4] == b"RRF2"


# ------------------------------------------------------------------ rerun plots


def test_scalars_figure_saves_a_nonempty_rrd(build_in_tmp):
    fig = plots.scalars("loss curve", {"train": np.linspace(1, 0, 50), "val": np.linspace(1, 0.2, 50)})
    path = fig.save()
    assert path == build_in_tmp / "plots" / "loss_curve.rrd"
    assert _rrd_ok(path)
    size = path.stat().st_size
    for step in range(50, 150):  # streamed points are kept and saved again
        plots.log_scalar(fig.rec, "train", 0.01, step)
    assert fig.save().stat().st_size > size


def test_saved_rrd_verifies_with_the_rerun_cli(build_in_tmp):
    venv_cli = Path(sys.executable).parent / "rerun"
    cli = str(venv_cli) if venv_cli.exists() else shutil.which("rerun")
    if cli is None:
        pytest.skip("rerun CLI not on PATH")
    path = plots.scalars("verify", {"x": [0.0, 1.0, 4.0]}, steps=[0, 10, 20]).save()
    out = subprocess.run([cli, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr


def test_show_outside_jupyter_saves_and_prints_the_path(capsys):
    fig = plots.points2d("clouds", {"a": np.zeros((5, 2)), "b": np.ones((3, 2))})
    path = fig.show()
    assert _rrd_ok(path)
    assert str(path) in capsys.readouterr().out


def test_heatmap_and_bars_save(build_in_tmp):
    grid = np.outer(np.arange(4), np.arange(6)).astype(float)
    assert _rrd_ok(plots.heatmap("density", grid, extent=(-1, 1, -1, 1)).save())
    assert _rrd_ok(plots.bars("success", [0.2, 0.9, 0.5], ["dp", "fdp", "moe"]).save())
    assert _rrd_ok(plots.bars("with whiskers", [0.2, 0.9], ["dp", "fdp"], intervals=[(0.1, 0.3), None]).save())
    with pytest.raises(ValueError, match=r"intervals: got 1 intervals, expected one \(low, high\) or None per value"):
        plots.bars("bad", [0.2, 0.9], intervals=[(0.1, 0.3)])
    rgb = plots.colormap(grid)
    assert rgb.shape == (4, 6, 3) and rgb.dtype == np.uint8
    assert tuple(rgb[0, 0]) == (68, 1, 84) and tuple(rgb[-1, -1]) == (253, 231, 37)  # viridis ends


def test_errorbars_save_each_point_and_its_bars(build_in_tmp):
    fig = plots.errorbars("retention", {"pretrained": {"x": 0.0, "y": 1.0},
                                        "FDP anchored": {"x": 0.5, "y": 0.97, "x_interval": (0.4, 0.6),
                                                         "y_interval": (0.9, 1.0), "radius": 0.02}})
    assert _rrd_ok(fig.save())
    with pytest.raises(ValueError, match=r"points\['bad'\]: got x=nan"):
        plots.errorbars("bad", {"bad": {"x": float("nan"), "y": 0.0}})


def test_curves_place_x_on_a_log_scale_and_save(build_in_tmp):
    lines = {"FDP": [{"x": 10, "y": 0.5, "y_interval": (0.4, 0.6)}, {"x": 1000, "y": 0.9}],
             "DP": [{"x": 100, "y": 0.7, "y_interval": (None, None)}]}
    placed = plots.curve_layout(lines, log_x=True)
    assert [p["px"] for p in placed["FDP"]] == [0.0, 1.0] and placed["DP"][0]["px"] == pytest.approx(0.5)
    assert plots.curve_layout({"a": [{"x": 2, "y": 0}, {"x": 4, "y": 1}, {"x": 3, "y": 1}]})["a"][2]["px"] == 0.5
    assert _rrd_ok(plots.curves("success vs demos", lines, log_x=True, x_name="demos").save())
    with pytest.raises(ValueError, match=r"lines\['DP'\]: got x=0, y=0.7, expected finite numbers and x > 0"):
        plots.curves("bad", {"DP": [{"x": 0, "y": 0.7}]}, log_x=True)
    with pytest.raises(ValueError, match="expected a non-empty dict"):
        plots.curves("bad", {"DP": []})


def test_points2d_rejects_a_wrong_shape_naming_argument_given_and_expected():
    with pytest.raises(ValueError) as err:
        plots.points2d("bad", {"good": np.zeros((4, 2)), "oops": np.zeros((5, 3))})
    msg = str(err.value)
    assert "clouds['oops']" in msg and "(5, 3)" in msg and "(N, 2)" in msg


def test_scalars_rejects_mismatched_steps():
    with pytest.raises(ValueError, match=r"steps for 'x'.*3 steps.*\(4\)"):
        plots.scalars("bad", {"x": [1, 2, 3, 4]}, steps=[0, 1, 2])


def test_log_scalar_into_a_bare_stream():
    rec = plots.new_figure("bare")
    assert plots.log_scalar(rec, "loss", 0.5, step=3) is rec


def test_fit_streams_its_loss_into_a_figure():
    import torch

    from fdp_lite.policies import PolicyConfig, make_policy
    from fdp_lite.train import fit

    policy = make_policy("dp", PolicyConfig(obs_dim=2, action_dim=2, n_obs_steps=1, horizon=1, n_action_steps=1,
                                            width=16, depth=1, step_dim=8))
    fig = plots.Figure("fit loss")

    def batch_fn(g):
        return {"obs": torch.randn(8, 1, 2, generator=g), "action": torch.rand(8, 1, 2, generator=g) * 2 - 1}

    fit(policy, batch_fn, 25, figure=fig, progress=False, log_every=10)
    assert len(fig._ops) == 4  # steps 0, 10, 20 and the last (24)
    assert fig.save().stat().st_size > 0


# ------------------------------------------------------------------ meshcat

MJCF = """
<mujoco>
  <asset>
    <mesh name="tetra" vertex="0 0 0  0.1 0 0  0 0.1 0  0 0 0.1"/>
  </asset>
  <worldbody>
    <geom name="floor" type="plane" size="0 0 0.1"/>
    <geom name="wall" type="box" pos="1 0 0.2" size="0.05 0.5 0.2"/>
    <geom name="hidden" type="box" size="0.1 0.1 0.1" group="3"/>
    <geom name="invisible" type="sphere" size="0.1" rgba="1 1 1 0"/>
    <body name="thing" pos="0 0 0.5">
      <freejoint/>
      <geom name="ball" type="sphere" size="0.05" rgba="1 0 0 1"/>
      <geom name="rod" type="capsule" fromto="0 0 0 0.2 0 0" size="0.02"/>
      <geom name="can" type="cylinder" pos="0 0.1 0" size="0.03 0.05"/>
      <geom name="egg" type="ellipsoid" pos="0 -0.1 0" size="0.03 0.04 0.05"/>
      <geom name="tet" type="mesh" mesh="tetra" pos="0 0 0.1"/>
    </body>
  </worldbody>
</mujoco>
"""


@pytest.fixture(scope="module")
def vis():
    from fdp_lite.viz import scene3d

    return scene3d.viewer(reset=True)


@pytest.fixture(scope="module")
def model_data():
    mujoco = pytest.importorskip("mujoco")
    model = mujoco.MjModel.from_xml_string(MJCF)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


def test_export_html_is_self_contained(vis, build_in_tmp):
    from fdp_lite.viz import scene3d

    scene3d.box(vis, "test/box", [0.1, 0.2, 0.3], color=(0.2, 0.4, 0.8))
    scene3d.sphere(vis, "test/ball", 0.05, color=(1, 0, 0), pose=[0, 0, 0.5])
    scene3d.polyline(vis, "test/path", np.random.default_rng(0).normal(size=(20, 3)))
    path = scene3d.export_html(vis, "selftest")
    assert path == build_in_tmp / "meshcat" / "selftest.html"
    html = path.read_text(encoding="utf-8")
    assert len(html.encode()) > 100_000  # the viewer's JavaScript is inlined
    assert not re.search(r"<script[^>]*\bsrc\s*=\s*[\"']?https?:", html, re.I)
    assert "MeshCat.Viewer" in html
    vis["test"].delete()


def test_mujoco_scene_draws_each_visible_geom(vis, model_data):
    from fdp_lite.viz import scene3d

    model, data = model_data
    paths = scene3d.mujoco_scene(vis, model, data, prefix="t")
    names = ["floor", "wall", "ball", "rod", "can", "egg", "tet"]  # not the group-3 or transparent ones
    assert paths == [f"t/{n}" for n in names]
    ball = model.geom("ball").id
    assert np.allclose(scene3d.geom_pose(data, ball)[:3, 3], [0, 0, 0.5])
    vis["t"].delete()


def test_mujoco_pose_frames_and_animation(vis, model_data):
    from fdp_lite.viz import scene3d

    model, data = model_data
    qpos = np.tile(data.qpos, (5, 1))
    qpos[:, 2] = np.linspace(0.5, 0.1, 5)
    frames = scene3d.mujoco_pose_frames(model, qpos, prefix="t")
    assert len(frames) == 5
    assert sorted(frames[0]) == sorted(f"t/{n}" for n in ["ball", "rod", "can", "egg", "tet"])  # moving geoms
    assert np.isclose(frames[-1]["t/ball"][2, 3], 0.1)
    anim = scene3d.animate(vis, frames, fps=10, play=False)
    assert len(anim.clips) == 5
    with pytest.raises(ValueError, match=r"qpos_list\[0\].*expected \(7,\)"):
        scene3d.mujoco_pose_frames(model, [np.zeros(3)])


MOCAP_MJCF = """
<mujoco>
  <worldbody>
    <geom name="floor" type="plane" size="1 1 0.1"/>
    <body name="pad" mocap="true" pos="0 0 0.1"><geom name="pad" type="box" size="0.1 0.1 0.01"/></body>
    <body name="ball" pos="0 0 0.5"><freejoint/><geom name="ball" type="sphere" size="0.05"/></body>
  </worldbody>
</mujoco>
"""


def test_mujoco_pose_frames_pose_mocap_bodies_and_set_camera_checks_its_position(vis):
    mujoco = pytest.importorskip("mujoco")
    from fdp_lite.viz import scene3d

    model = mujoco.MjModel.from_xml_string(MOCAP_MJCF)
    qpos = np.tile(model.qpos0, (3, 1))
    mocap_pos = np.array([[[0, 0, z]] for z in (0.1, 0.2, 0.3)])
    mocap_quat = np.tile([1.0, 0, 0, 0], (3, 1, 1))
    frames = scene3d.mujoco_pose_frames(model, qpos, prefix="m", mocap_pos=mocap_pos, mocap_quat=mocap_quat)
    assert [sorted(f) for f in frames] == [["m/ball", "m/pad"]] * 3  # the floor is welded to the world
    assert [round(f["m/pad"][2, 3], 6) for f in frames] == [0.1, 0.2, 0.3]
    data = scene3d.posed_data(model, qpos[2], mocap_pos[2], mocap_quat[2])
    np.testing.assert_allclose(scene3d.geom_pose(data, model.geom("pad").id), frames[2]["m/pad"])
    with pytest.raises(ValueError, match="got only mocap_pos, expected both or neither"):
        scene3d.mujoco_pose_frames(model, qpos, mocap_pos=mocap_pos)
    with pytest.raises(ValueError, match=r"got 2 and 2 steps, expected 3 \(one per qpos\)"):
        scene3d.mujoco_pose_frames(model, qpos, mocap_pos=mocap_pos[:2], mocap_quat=mocap_quat[:2])
    scene3d.set_camera(vis, (0.75, -0.85, 0.6))
    with pytest.raises(ValueError, match="position: got 2 numbers, expected 3"):
        scene3d.set_camera(vis, (1.0, 2.0))
