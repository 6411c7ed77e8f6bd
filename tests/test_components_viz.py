"""Each FDP component's trajectory in meshcat (fdp_lite.viz.components, `render --components`):
the sampled chunks' hand paths in the page, the per-component rollouts, and the errors."""
import base64
import re
from collections import deque

import numpy as np
import pytest
import torch

TASK, SEED, MAX_STEPS = "reach", 0, 24
LINE = re.compile(r"^(component \d+|all \(composed\)): success (\S+), (\d+) steps, path rgb\(.*\)$", re.M)


@pytest.fixture(scope="module")
def checkpoints(trained):
    """The session's tiny FDP and DP checkpoints (fast budget, trained on reach and stack)."""
    return {"fdp": trained["fdp"], "dp": trained["dp"]}


@pytest.fixture(scope="module")
def policy(checkpoints):
    from fdp_lite.checkpoint import load_checkpoint

    return load_checkpoint(checkpoints["fdp"])


@pytest.fixture(scope="module")
def pages(policy, tmp_path_factory):
    """components_html run once (short rollouts): its returned dict."""
    from fdp_lite.viz import components

    out = tmp_path_factory.mktemp("pages") / "build" / "components.html"
    return components.components_html(policy, TASK, SEED, out, max_steps=MAX_STEPS)


# ------------------------------------------------------------------ decoding a static meshcat page


def decode_commands(html):
    """The meshcat commands a static page replays: one dict per embedded msgpack blob."""
    import umsgpack

    blobs = re.findall(r'data:application/octet-binary;base64,([A-Za-z0-9+/=]+)', html)
    return [umsgpack.unpackb(base64.b64decode(b)) for b in blobs]


def page_lines(commands):
    """meshcat path under /meshcat/paths/ -> (points (N, 3), rgb colour) of each polyline."""
    lines = {}
    for c in commands:
        if c.get("type") == "set_object" and c["path"].startswith("/meshcat/paths/"):
            geometry, material = c["object"]["geometries"][0], c["object"]["materials"][0]
            position = geometry["data"]["attributes"]["position"]
            assert position["type"] == "Float32Array" and position["itemSize"] == 3
            pts = np.frombuffer(position["array"].data, dtype=np.float32).reshape(-1, 3)  # 3 x N, column-major
            hexcolor = int(material["color"])
            lines[c["path"]] = (pts.astype(float), ((hexcolor >> 16) & 255, (hexcolor >> 8) & 255, hexcolor & 255))
    return lines


def animation(commands):
    anims = [c for c in commands if c.get("type") == "set_animation"]
    assert len(anims) == 1, f"expected one set_animation command, found {len(anims)}"
    tracks = {a["path"]: a["clip"]["tracks"] for a in anims[0]["animations"]}
    return tracks, anims[0]["options"]


def node(label):
    from fdp_lite.viz.replay import PATHS_PREFIX, _node_name

    return f"/meshcat/{PATHS_PREFIX}/{_node_name(label)}"


def rgb255(color):
    return tuple(int(round(255 * c)) for c in color)


def read(path):
    return decode_commands(path.read_text(encoding="utf-8"))


# ------------------------------------------------------------------ (i) the sampled chunks


def test_page_paths_are_the_hand_paths_of_the_sampled_chunks(policy, pages):
    from fdp_lite.envs.arm import make_env
    from fdp_lite.viz import components
    from fdp_lite.viz.replay import PATH_COLORS

    K, c = policy.num_components, policy.config
    labels = [f"component {i}" for i in range(K)] + ["all (composed)"]
    assert K >= 2 and pages["labels"] == labels == components.component_labels(policy)

    env = make_env(TASK, action_space=c.action_space)
    env.reset(seed=SEED)
    chunks = components.component_chunks(policy, env, seed=SEED)
    again = components.component_chunks(policy, env, seed=SEED)
    paths = components.component_paths(policy, env, chunks)
    assert list(chunks) == list(paths) == labels
    for label in labels:
        assert chunks[label].shape == (c.horizon, c.action_dim)
        np.testing.assert_array_equal(chunks[label], again[label])  # same noise seed: same chunk
        np.testing.assert_allclose(chunks[label], pages["chunks"][label], atol=1e-6)
        assert paths[label].shape == (c.horizon + 1, 3)
        np.testing.assert_allclose(paths[label][0], env.ee_pos())  # every path starts at the hand
        np.testing.assert_allclose(paths[label][1:], env.hand_path(chunks[label]))
    # the same noise through different components gives different plans
    assert not np.allclose(chunks["component 0"], chunks["component 1"], atol=1e-4)
    # the composition is plain sample(); component=i is that component alone
    obs = torch.as_tensor(np.stack([env._obs()] * c.n_obs_steps)[None])
    np.testing.assert_allclose(policy.sample(obs, generator=torch.Generator().manual_seed(SEED))[0].numpy(),
                               chunks["all (composed)"], atol=1e-6)
    alone = policy.sample(obs, generator=torch.Generator().manual_seed(SEED), mask=[True] + [False] * (K - 1))
    if c.router_mode == "softmax":
        np.testing.assert_allclose(alone[0].numpy(), chunks["component 0"], atol=1e-5)

    chunk_page, _ = pages["files"]
    commands = read(chunk_page)
    lines = page_lines(commands)
    assert sorted(lines) == sorted(node(label) for label in labels)
    for i, label in enumerate(labels):
        pts, color = lines[node(label)]
        np.testing.assert_allclose(pts, paths[label], atol=1e-5, err_msg=label)
        assert pages["colors"][label] == PATH_COLORS[i] and color == rgb255(PATH_COLORS[i])
    assert len({color for _, color in lines.values()}) == K + 1
    tracks, options = animation(commands)  # the scene at reset, one still frame
    assert all(len(t[0]["keys"]) == 1 for t in tracks.values()) and options["play"] is False


# ------------------------------------------------------------------ (ii) the rollouts


def test_one_rollout_per_label_replayed_in_turn_with_its_path(policy, pages):
    from fdp_lite.viz.replay import Recording

    labels, recs = pages["labels"], pages["recordings"]
    assert list(recs) == labels and all(isinstance(r, Recording) for r in recs.values())
    for label, r in recs.items():
        assert isinstance(r.success, bool) and pages["success"][label] is r.success
        assert pages["steps"][label] == r.steps and (r.steps == MAX_STEPS or (r.success and r.steps < MAX_STEPS))
        assert r.qpos.shape[0] == r.ee_path.shape[0] == r.steps + 1
        np.testing.assert_allclose(pages["rollout_paths"][label], r.ee_path)
    starts = np.stack([r.qpos[0] for r in recs.values()])
    np.testing.assert_array_equal(starts, np.repeat(starts[:1], len(starts), 0))  # all from reset(seed)
    assert not np.allclose(recs["component 0"].ee_path, recs["component 1"].ee_path, atol=1e-4)

    _, rollout_page = pages["files"]
    assert rollout_page.name == "components_rollouts.html" and rollout_page.exists()
    commands = read(rollout_page)
    lines = page_lines(commands)
    assert sorted(lines) == sorted(node(label) for label in labels)
    for label in labels:
        pts, color = lines[node(label)]
        np.testing.assert_allclose(pts, recs[label].ee_path, atol=1e-5, err_msg=label)
        assert color == rgb255(pages["colors"][label])  # the same colour as on the chunks page
    tracks, options = animation(commands)
    finger = "/meshcat/mujoco/jaco_arm_jaco_hand_finger_tip_1"
    assert finger in tracks and options["play"] is True
    keys = tracks[finger][0]["keys"]
    assert len(keys) == pages["frames"] == sum(r.steps + 1 for r in recs.values())  # one after the other


def test_rollouts_are_receding_horizon_like_evaluate(policy, pages):
    """The recorded qpos equal a hand-written loop: To-step history, Ta actions per chunk."""
    for label, options in (("component 1", {"component": 1}), ("all (composed)", {})):
        np.testing.assert_allclose(pages["recordings"][label].qpos, hand_loop(policy, options, SEED, SEED, MAX_STEPS),
                                   atol=1e-9, err_msg=label)


def hand_loop(policy, options, seed, noise_seed, max_steps):
    """qpos per control step of a hand-written receding-horizon episode (To-step history, Ta actions)."""
    from fdp_lite.envs.arm import make_env

    c = policy.config
    env = make_env(TASK, action_space=c.action_space)
    history = deque([env.reset(seed=seed)] * c.n_obs_steps, maxlen=c.n_obs_steps)
    generator = torch.Generator().manual_seed(noise_seed)
    qpos, done = [env.physics.data.qpos.copy()], False
    while not done and len(qpos) <= max_steps:
        with torch.no_grad():
            actions = policy.predict_action(torch.as_tensor(np.stack(history)[None]), generator=generator,
                                            **options)[0].numpy()
        assert len(actions) == c.n_action_steps
        for a in actions:
            obs, _, done, _ = env.step(a)
            history.append(obs)
            qpos.append(env.physics.data.qpos.copy())
            if done or len(qpos) > max_steps:
                break
    return np.stack(qpos)


def test_record_policy_is_the_receding_horizon_rollout(checkpoints, policy):
    """replay.record_policy: any policy (here a DP and one FDP component), its own noise seed and
    predict_action options, the same episode as the hand-written loop."""
    from fdp_lite.checkpoint import load_checkpoint
    from fdp_lite.viz import replay

    dp = load_checkpoint(checkpoints["dp"])
    ddim5 = {"sampler": "ddim", "num_steps": 5}
    recs = {}
    for name, pol, options, noise_seed in (("dp", dp, ddim5, 7), ("fdp", policy, {"component": 1}, None)):
        rec = recs[name] = replay.record_policy(pol, TASK, seed=SEED + 1, noise_seed=noise_seed, options=options,
                                                max_steps=MAX_STEPS)
        assert isinstance(rec, replay.Recording) and (rec.task, rec.seed) == (TASK, SEED + 1)
        want = hand_loop(pol, options, SEED + 1, SEED + 1 if noise_seed is None else noise_seed, MAX_STEPS)
        np.testing.assert_allclose(rec.qpos, want, atol=1e-9, err_msg=name)
    other = replay.record_policy(dp, TASK, seed=SEED + 1, noise_seed=8, options=ddim5, max_steps=MAX_STEPS)
    np.testing.assert_array_equal(other.qpos[0], recs["dp"].qpos[0])  # the same reset(seed) ...
    assert other.qpos.shape != recs["dp"].qpos.shape or not np.allclose(other.qpos, recs["dp"].qpos)  # ... other noise
    for kwargs, message in (({"options": ["component", 0]}, r"options: got list, expected a dict"),
                            ({"max_steps": 0}, r"max_steps: got 0, expected an integer >= 1"),
                            ({"noise_seed": -1}, r"noise_seed: got -1, expected an integer >= 0"),
                            ({"seed": "0"}, r"seed: got '0', expected an integer >= 0")):
        with pytest.raises(ValueError, match=message):
            replay.record_policy(dp, TASK, **kwargs)
    with pytest.raises(ValueError, match=r"task: got 'nope'"):
        replay.record_policy(dp, "nope")


def test_render_components_command_prints_each_rollouts_success(checkpoints, policy, tmp_path, capsys):
    from fdp_lite.__main__ import main

    out = tmp_path / "build" / "cli.html"
    assert main(["render", "--checkpoint", str(checkpoints["fdp"]), "--task", TASK, "--components",
                 "--seed", str(SEED), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    found = LINE.findall(printed)
    assert [f[0] for f in found] == [f"component {i}" for i in range(policy.num_components)] + ["all (composed)"]
    assert all(success in ("True", "False") for _, success, _ in found), printed
    rollout_page = tmp_path / "build" / "cli_rollouts.html"
    assert str(out) in printed and str(rollout_page) in printed
    tracks, _ = animation(read(rollout_page))
    finger = tracks["/meshcat/mujoco/jaco_arm_jaco_hand_finger_tip_1"][0]["keys"]
    assert len(finger) == sum(int(steps) + 1 for _, _, steps in found)
    assert len(page_lines(read(out))) == len(found)


# ------------------------------------------------------------------ (iii), (iv) errors


def test_a_dp_checkpoint_is_refused_clearly(checkpoints, tmp_path, capsys):
    from fdp_lite.__main__ import main
    from fdp_lite.checkpoint import load_checkpoint
    from fdp_lite.envs.arm import make_env
    from fdp_lite.viz import components

    dp = load_checkpoint(checkpoints["dp"])
    message = r"policy: got a 'dp' policy, expected an FDP \('fdp'\) checkpoint"
    with pytest.raises(ValueError, match=message):
        components.components_html(dp, TASK, SEED, tmp_path / "build" / "x.html")
    with pytest.raises(ValueError, match=message):
        components.component_chunks(dp, make_env(TASK, action_space=dp.config.action_space))
    with pytest.raises(SystemExit) as err:
        main(["render", "--checkpoint", str(checkpoints["dp"]), "--task", TASK, "--components",
              "--out", str(tmp_path / "build" / "x.html")])
    assert err.value.code == 2 and "'dp'" in capsys.readouterr().err
    assert not (tmp_path / "build" / "x.html").exists()


def test_render_argument_errors_exit_2(checkpoints, tmp_path, capsys):
    from fdp_lite import cli
    from fdp_lite.__main__ import main

    out = str(tmp_path / "build" / "x.html")
    for argv, words in ((["--task", TASK, "--components", "--out", out], ["--components", "--checkpoint"]),
                        (["--task", TASK, "--checkpoint", str(checkpoints["fdp"]), "--out", out], ["--components"]),
                        (["--task", TASK, "--checkpoint", str(tmp_path / "nope.pt"), "--components", "--out", out],
                         ["--checkpoint", "nope.pt"]),
                        (["--task", "nope", "--checkpoint", str(checkpoints["fdp"]), "--components", "--out", out],
                         ["nope"])):
        with pytest.raises(SystemExit) as err:
            main(["render", *argv])
        assert err.value.code == 2
        msg = capsys.readouterr().err
        assert all(w in msg for w in words), msg

    class Args:  # the expert render's arguments (no --checkpoint / --components) go the old way
        task, seed, out, checkpoint, components = "nope", 0, "build/x.html", None, False

    with pytest.raises(ValueError, match=r"task: got 'nope'"):
        cli.render_command(Args)


def test_each_components_hand_path_in_a_metaworld_replay(trained, tmp_path):
    from fdp_lite.checkpoint import load_checkpoint
    from fdp_lite.viz.components import component_labels, components_html

    policy = load_checkpoint(trained["metaworld_fdp"], kind="fdp")
    info = components_html(policy, "door-open", seed=0, out=tmp_path / "c.html", max_steps=16)
    assert info["labels"] == component_labels(policy) and len(info["labels"]) == 5
    for label, path in info["paths"].items():  # the hand, then one 1-cm step per unit of each action's move
        chunk = info["chunks"][label]
        assert path.shape == (policy.config.horizon + 1, 3)
        assert np.allclose(np.diff(path, axis=0), np.clip(chunk[:, :3], -1, 1) * 0.01, atol=1e-6)
    assert len({tuple(np.round(p[-1], 4)) for p in info["paths"].values()}) > 1  # the components plan apart
    assert all(r.suite == "metaworld" and r.steps == 16 for r in info["recordings"].values())
    assert all(f.stat().st_size > 100_000 for f in info["files"])
