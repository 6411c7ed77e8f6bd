"""Demonstration files, windows with Diffusion Policy's padding, the dataset and its normalizer."""
import io
import json
import re

import numpy as np
import pytest
import torch

from fdp_lite import data
from fdp_lite.__main__ import main
from fdp_lite.envs import suite
from fdp_lite.normalizer import Normalizer, fit_normalizer
from fdp_lite.policies import PolicyConfig, make_policy


def hand_episode(T=20, Do=3, Da=2, base=0.0):
    # obs[t] = (base + t, ...), action[t] = (base + 100 + t, ...): every frame says where it came from
    t = np.arange(T, dtype=np.float32)[:, None]
    return base + t + np.zeros((1, Do), np.float32), base + 100 + t + np.zeros((1, Da), np.float32)


def make_demos(lengths=(20, 30), Do=3, Da=2):
    eps = [hand_episode(T, Do, Da, base=1000 * i) for i, T in enumerate(lengths)]
    return data.Demos(obs=np.concatenate([o for o, _ in eps]), action=np.concatenate([a for _, a in eps]),
                      episode_ends=np.cumsum(lengths), tasks=["reach"] * len(lengths), modes=[0, 1][: len(lengths)],
                      seeds=list(range(len(lengths))), metadata={"obs_layout": {"x": [0, Do]}})


def test_windows_and_padding_on_a_hand_made_episode():
    obs, action = hand_episode(T=20)
    o, a = data.window_episode(obs, action, To=2, H=16, Ta=8)
    assert len(o) == 20 - 16 + 2 + 8 - 1 == 13
    assert o.shape == (13, 2, 3) and a.shape == (13, 16, 2)
    # first window: starts at -1, the first frame repeated once as history
    assert o[0, :, 0].tolist() == [0, 0]
    assert a[0, :, 0].tolist() == [100, 100] + list(range(101, 115))
    # the first executed action (index To-1) of the first window is action 0, with obs 0 current
    assert a[0, 1, 0] == 100 and o[0, -1, 0] == 0
    # last window: starts at T-H+Ta-1 = 11; its last executed action (index To-1+Ta-1 = 8) is the last action
    assert o[-1, :, 0].tolist() == [11, 12]
    assert a[-1, 8, 0] == 119
    assert a[-1, :, 0].tolist() == list(range(111, 120)) + [119] * 7
    # inside: windows are plain slices
    assert a[5, :, 0].tolist() == list(range(104, 120))


def test_short_episode_still_gives_padded_windows():
    obs, action = hand_episode(T=3)
    o, a = data.window_episode(obs, action)
    assert len(o) == 1  # T - H + To + Ta - 1 < 1: one window, padded on both sides
    assert o[0, :, 0].tolist() == [0, 0] and a[0, :, 0].tolist() == [100, 100, 101] + [102] * 13
    assert (a[..., 0] >= 100).all() and (a[..., 0] <= 102).all()


def test_window_arguments_are_checked():
    obs, action = hand_episode(T=10)
    with pytest.raises(ValueError, match="n_action_steps"):
        data.window_episode(obs, action, To=2, H=8, Ta=8)
    with pytest.raises(ValueError, match="obs, action"):
        data.window_episode(obs, action[:5])


def test_dataset_windows_stay_inside_their_episode_and_batches_have_the_right_shapes():
    demos = make_demos((20, 30))
    ds = data.SequenceDataset(demos, n_obs_steps=2, horizon=16, n_action_steps=8)
    assert len(ds) == (20 - 16 + 9) + (30 - 16 + 9)
    for i in range(len(ds)):
        w = ds[i]
        base = 1000 * int(ds.episode_of[i])
        assert ((w["obs"] >= base) & (w["obs"] < base + 100)).all()
        assert ((w["action"] >= base + 100) & (w["action"] < base + 200)).all()
    # the dataset's windows are window_episode's, episode by episode
    o, a = data.window_episode(*hand_episode(30, base=1000))
    assert torch.equal(ds.gather(torch.arange(13, len(ds)))["action"], torch.as_tensor(a))
    assert torch.equal(ds.gather(torch.arange(13, len(ds)))["obs"], torch.as_tensor(o))
    batch = ds.batch_fn(64)(torch.Generator().manual_seed(0))
    assert batch["obs"].shape == (64, 2, 3) and batch["action"].shape == (64, 16, 2)
    assert batch["obs"].dtype == torch.float32
    assert ds.policy_sizes() == {"obs_dim": 3, "action_dim": 2, "n_obs_steps": 2, "horizon": 16, "n_action_steps": 8}


def test_normalizer_maps_the_data_to_minus_one_one_and_lives_in_the_policy():
    rng = np.random.default_rng(0)
    demos = make_demos((20, 30), Do=4, Da=7)
    demos.obs[:] = rng.normal(3, 5, demos.obs.shape)
    demos.action[:] = rng.uniform(-2, 7, demos.action.shape)
    demos.obs[:, 2] = 1.5  # a constant dimension stays finite (mapped to 0)
    policy = make_policy("dp", PolicyConfig(obs_dim=4, action_dim=7, width=16, depth=1))
    fit_normalizer(policy, demos)
    n = policy.normalizer
    for name, x in (("obs", demos.obs), ("action", demos.action)):
        y = n.normalize(torch.as_tensor(x), name)
        assert torch.isfinite(y).all()
        assert y.min() >= -1 - 1e-5 and y.max() <= 1 + 1e-5
    y = n.normalize(torch.as_tensor(demos.action), "action")
    assert torch.allclose(y.min(0).values, torch.full((7,), -1.0), atol=1e-5)
    assert torch.allclose(y.max(0).values, torch.full((7,), 1.0), atol=1e-5)
    assert "normalizer.action_scale" in policy.state_dict()  # saved with every checkpoint
    with pytest.raises(ValueError, match="obs_dim"):
        fit_normalizer(Normalizer(5, 7), demos)


def test_demo_file_round_trip(tmp_path):
    demos = make_demos((20, 30))
    demos.ee_pos[:] = np.random.default_rng(0).normal(size=demos.ee_pos.shape)
    path = data.save_demos(demos, tmp_path / "d.npz")
    back = data.load_demos(path)
    for k in ("obs", "action", "ee_pos", "episode_ends", "modes", "seeds"):
        assert np.array_equal(getattr(back, k), getattr(demos, k)), k
    assert back.tasks.tolist() == ["reach", "reach"]
    assert back.metadata["obs_layout"] == {"x": [0, 3]} and back.metadata["obs_dim"] == 3
    assert back.episode(1)["obs"].shape == (30, 3) and back.episode(1)["mode"] == 1
    with np.load(path, allow_pickle=False) as f:  # loads with no pickle
        assert str(f["format"]) == data.FORMAT and int(f["format_version"]) == data.FORMAT_VERSION
    both = data.concat([back, back])
    assert both.n_episodes == 4 and both.episode_ends[-1] == 100
    assert data.SequenceDataset([path, path]).demos.n_episodes == 4


def test_a_file_of_the_wrong_format_is_a_clear_error(tmp_path):
    demos = make_demos((20,))
    good = data.save_demos(demos, tmp_path / "good.npz")
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))
    with pytest.raises(ValueError, match=r"other\.npz.*got keys \['x'\], expected a 'fdp_lite.demos' file"):
        data.load_demos(other)
    with np.load(good) as f:
        arrays = dict(f)
    np.savez(tmp_path / "v9.npz", **{**arrays, "format_version": np.array(9)})
    with pytest.raises(ValueError, match=r"v9\.npz: got format_version 9, expected 1"):
        data.load_demos(tmp_path / "v9.npz")
    np.savez(tmp_path / "fmt.npz", **{**arrays, "format": np.array("robomimic")})
    with pytest.raises(ValueError, match=r"got format 'robomimic', expected 'fdp_lite.demos'"):
        data.load_demos(tmp_path / "fmt.npz")
    np.savez(tmp_path / "ends.npz", **{**arrays, "episode_ends": np.array([5, 3])})
    with pytest.raises(ValueError, match="episode_ends"):
        data.load_demos(tmp_path / "ends.npz")
    (tmp_path / "text.npz").write_text("not a zip")
    with pytest.raises(ValueError, match=r"text\.npz: got an unreadable file"):
        data.load_demos(tmp_path / "text.npz")
    with pytest.raises(FileNotFoundError, match="expected an existing demonstration file"):
        data.load_demos(tmp_path / "missing.npz")


def broken_demo_files(tmp_path):
    """{name: (a folder holding reach.npz broken that way, what the error says)}."""
    demos = make_demos((200,))
    demos.obs[:] = np.random.default_rng(0).normal(size=demos.obs.shape)  # incompressible: most of the file
    blob = data.save_demos(demos, tmp_path / "good.npz").read_bytes()
    middle = len(blob) // 2
    no_obs = io.BytesIO()
    with np.load(tmp_path / "good.npz") as f:
        np.savez(no_obs, **{k: f[k] for k in f.files if k != "obs"})
    flipped = blob[:middle] + bytes(b ^ 0xFF for b in blob[middle:middle + 8]) + blob[middle + 8:]
    damaged = r"got an unreadable file \(.+\), expected a 'fdp_lite.demos' \.npz file: it may be truncated or corrupted"
    not_zip = r"got an unreadable file \(not a zip/npz archive\), expected a 'fdp_lite.demos' \.npz file"
    missing = r"got keys \[.*\], expected a 'fdp_lite.demos' file with .* \(missing obs\)"
    cases = {"bad_crc": (flipped, damaged), "truncated": (blob[:middle], damaged),
             "random_bytes": (np.random.default_rng(0).bytes(1000), not_zip), "no_obs": (no_obs.getvalue(), missing)}
    folders = {}
    for name, (content, message) in cases.items():
        path = tmp_path / name / "reach.npz"
        path.parent.mkdir()
        path.write_bytes(content)
        folders[name] = (path.parent, rf"demonstration file {re.escape(str(path))}: {message}")
    return folders


def test_a_damaged_demo_file_is_a_clear_error_naming_the_file(tmp_path):
    for name, (folder, message) in broken_demo_files(tmp_path).items():
        with pytest.raises(ValueError, match=rf"^{message}.*collect it again with `python -m fdp_lite collect ") as e:
            data.load_demos(folder / "reach.npz")
        assert "\n" not in str(e.value) and "allow_pickle" not in str(e.value), name
    with pytest.raises(ValueError, match=r"Bad CRC-32 for file 'obs\.npy'"):  # the byte flip lands in obs
        data.load_demos(tmp_path / "bad_crc" / "reach.npz")


def test_a_damaged_demo_file_is_a_one_line_usage_error(tmp_path, capsys):
    for name, (folder, message) in broken_demo_files(tmp_path).items():
        with pytest.raises(SystemExit) as e:
            main(["train", "--tasks", "reach", "--policy", "dp", "--budget", "fast", "--demos", str(folder),
                  "--out", str(tmp_path / "p.pt")])
        assert e.value.code == 2, name
        last = capsys.readouterr().err.strip().splitlines()[-1]
        assert re.search(rf"^python -m fdp_lite: error: {message}", last), last


def test_episodes_0_is_a_usage_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["collect", "--task", "reach", "--episodes", "0", "--out", str(tmp_path / "d.npz")])
    assert e.value.code == 2
    assert "--episodes: got 0, expected >= 1" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["collect", "--task", "nope", "--episodes", "1", "--out", str(tmp_path / "d.npz")])
    assert e.value.code == 2
    assert "task: got 'nope'" in capsys.readouterr().err  # the message itself: tests/test_suites.py
    with pytest.raises(SystemExit):
        main(["collect", "--task", "reach", "--episodes", "2", "--out", str(tmp_path / "d.txt")])


def test_collect_writes_only_successful_episodes(tmp_path, capsys):
    out = tmp_path / "reach.npz"
    assert main(["collect", "--task", "reach", "--episodes", "3", "--seed", "0", "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["episodes_tried"] == 3 and summary["successes"] >= 1
    assert summary["expert_success_rate"] == summary["successes"] / 3
    demos = data.load_demos(out)
    assert demos.n_episodes == summary["successes"] and demos.n_transitions == summary["transitions"]
    assert set(demos.tasks.tolist()) == {"reach"} and demos.obs_dim == 55 and demos.action_dim == 7
    assert demos.metadata["obs_layout"]["arm_qpos"] == [0, 6]
    assert np.isfinite(demos.ee_pos).all()


def test_collect_with_the_experts_mode_fixed_keeps_the_seeds_and_names_its_file(tmp_path, monkeypatch):
    from fdp_lite import pipeline

    mixed = data.collect("reach", 4, seed=0, progress=False)["demos"]
    monkeypatch.setenv("FDP_BUILD_DIR", str(tmp_path))
    path = pipeline.demo_paths(["reach"], 4, progress=False, mode=1)[0]
    one = data.load_demos(path)
    assert path.name == f"reach_4_mode1_v{suite('arm').demos_version}.npz" and one.metadata["expert_mode"] == 1
    assert set(one.modes.tolist()) == {1} and set(mixed.modes.tolist()) == {0, 1}  # the same env seeds
    assert one.seeds.tolist() == mixed.seeds.tolist()
    with pytest.raises(ValueError, match=r"mode: got 1 with demos_dir='.*', expected None"):
        pipeline.demo_paths(["reach"], 4, demos_dir=tmp_path, mode=1)


def test_the_window_exercise_accepts_the_reference_and_explains_mistakes():
    from fdp_lite.exercises import ExerciseError
    from fdp_lite.exercises import data as ex
    from fdp_lite.exercises.solutions import data as solution

    assert ex.check_window_episode.strict_check(solution.window_episode)
    with pytest.raises(ExerciseError, match="calls fdp_lite.data.windows.window_episode, the function it is compared"):
        ex.check_window_episode.strict_check(data.window_episode)  # the library's own: not an answer

    def at_least_h(obs, action, To, H, Ta):  # no window for an episode shorter than H
        o, a = solution.window_episode(obs, action, To, H, Ta)
        return (o, a) if len(obs) >= H else (o[:0], a[:0])

    with pytest.raises(ExerciseError, match=r"L=5, To=2, H=16, Ta=8: got 0 obs windows .* at least one"):
        ex.check_window_episode.strict_check(at_least_h)

    def one_step_late(obs, action, To, H, Ta):  # the observations of steps s+1 .. s+To
        return solution.window_episode(np.concatenate([obs[1:], obs[-1:]]), action, To, H, Ta)[0], \
            solution.window_episode(obs, action, To, H, Ta)[1]

    with pytest.raises(ExerciseError, match="observation windows are one step late"):
        ex.check_window_episode.strict_check(one_step_late)

    def no_padding(obs, action, To, H, Ta):  # windows only where the episode is long enough
        starts = range(0, len(obs) - H + 1)
        return np.stack([obs[s:s + To] for s in starts]), np.stack([action[s:s + H] for s in starts])

    with pytest.raises(ExerciseError, match=r"expected .* = max\(1, L - H \+ To \+ Ta - 1\)"):
        ex.check_window_episode.strict_check(no_padding)

    def zero_padding(obs, action, To, H, Ta):
        o, a = solution.window_episode(obs, action, To, H, Ta)
        a = a.copy()
        a[-1, -1] = 0
        return o, a

    with pytest.raises(ExerciseError, match="repeating the last frame"):
        ex.check_window_episode.strict_check(zero_padding)


def test_collect_records_the_same_actions_as_end_effector_targets(tmp_path):
    from fdp_lite.envs import make_env

    demos = data.load_demos(data.collect("reach", 2, seed=0, out=tmp_path / "r.npz", progress=False)["out"])
    env = make_env("reach")
    env.reset(seed=0)
    assert demos.actions("ee").shape == (demos.n_transitions, 5) and demos.actions("joint") is demos.action
    for row in (0, 10, demos.n_transitions - 1):  # forward kinematics of the joint targets
        pos, yaw = env.hand_pose(demos.action[row, :6])
        np.testing.assert_allclose(demos.ee_action[row, :3], pos, atol=1e-5)
        assert abs(demos.ee_action[row, 3] - yaw) < 1e-5 and demos.ee_action[row, 4] == demos.action[row, 6]
    ds = data.SequenceDataset(demos, action_space="ee")
    assert ds.policy_sizes()["action_dim"] == 5 and ds[0]["action"].shape == (16, 5)
    old = make_demos()  # demonstrations without end-effector actions say so
    with pytest.raises(ValueError, match="hold no end-effector actions"):
        old.actions("ee")


def test_task_balanced_sampling_draws_each_task_equally():
    d = make_demos(lengths=(20, 200))
    d.tasks = np.array(["short", "long"])
    ds = data.SequenceDataset(d)
    rows_short = int((ds.episode_of == 0).sum())
    draw = ds.batch_fn(4000, balance_tasks=True)
    g = torch.Generator().manual_seed(0)
    batch = draw(g)
    short = (batch["obs"][:, -1, 0] < 100).float().mean().item()   # the short episode's obs are < 100
    assert rows_short / len(ds) < 0.15 and abs(short - 0.5) < 0.05
    uniform = ds.batch_fn(4000)(g)
    assert (uniform["obs"][:, -1, 0] < 100).float().mean().item() < 0.2


def test_relative_action_normalizer_is_fitted_on_relative_chunks():
    from fdp_lite.policies import PolicyConfig, make_policy

    ds = data.SequenceDataset(make_demos(Do=3, Da=2))
    policy = make_policy("dp", PolicyConfig(obs_dim=3, action_dim=2, width=16, depth=1, action_relative_to=(0, -1)))
    fit_normalizer(policy, ds)
    w = ds.gather(torch.arange(len(ds)))
    rel = policy.normalizer.normalize(policy.relative(w["obs"], w["action"]), "action")
    assert rel.min().item() == pytest.approx(-1, abs=1e-5) and rel.max().item() == pytest.approx(1, abs=1e-5)
    with pytest.raises(ValueError, match="expected a SequenceDataset"):
        fit_normalizer(policy, ds.demos)
