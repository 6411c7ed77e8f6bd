"""The arm tasks (fdp_lite.envs): registry, bad input, determinism, identifiability, experts."""
import json
import os
from types import SimpleNamespace

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from fdp_lite.cli import tasks_command  # noqa: E402
from fdp_lite.envs import (  # noqa: E402
    ACTION_DIM,
    OBS_DIM,
    OBS_LAYOUT,
    TASKS,
    arm,  # noqa: E402
    check_task,
    make_env,
    make_expert,
    task_names,
)
from fdp_lite.envs.experts import MULTIMODAL  # noqa: E402

_ENVS = {}


def env_of(name):
    """One env per task for the whole file (building one costs ~0.15 s)."""
    if name not in _ENVS:
        _ENVS[name] = make_env(name, seed=0)
    return _ENVS[name]


def run_episode(name, seed, expert_seed=0, mode=None):
    env, ex = env_of(name), make_expert(name, seed=expert_seed, mode=mode)
    obs = [env.reset(seed=seed)]
    ex.reset(env)
    done = False
    while not done:
        o, success, done, _ = env.step(ex.act(env))
        obs.append(o)
    return np.array(obs), success, ex.mode


def test_registry_splits_and_sizes():
    assert len(TASKS) >= 6
    assert set(task_names("pretrain")) == {"cube-red", "place-low", "reach", "stack"}
    assert set(task_names("adapt")) == {"cube-blue", "place-high"}
    assert sorted(task_names()) == sorted(task_names("pretrain") + task_names("adapt"))
    assert check_task("reach") == "reach"
    covered = sorted((s.start, s.stop) for s in OBS_LAYOUT.values())
    assert covered[0][0] == 0 and covered[-1][1] == OBS_DIM <= 64
    assert all(a[1] == b[0] for a, b in zip(covered, covered[1:]))   # contiguous, no overlap


def test_unknown_task_lists_known_ones():
    with pytest.raises(ValueError, match="cube-red") as e:
        make_env("cube-green")
    assert "cube-green" in str(e.value) and all(n in str(e.value) for n in TASKS)
    with pytest.raises(ValueError, match="expected an arm task"):
        make_expert("nope")
    with pytest.raises(ValueError, match="split"):
        task_names("train")


def test_bad_actions_are_clear_errors():
    env = env_of("reach")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action: got shape \(6,\), expected \(7,\)"):
        env.step(np.zeros(6))
    bad = np.zeros(ACTION_DIM)
    bad[2] = np.nan
    with pytest.raises(ValueError, match="action: got non-finite"):
        env.step(bad)
    with pytest.raises(ValueError, match="action"):
        env.step(np.zeros((1, 7)))


def test_step_contract():
    env = env_of("cube-red")
    obs = env.reset(seed=3)
    assert obs.shape == (OBS_DIM,) and obs.dtype == np.float32
    assert env.action_dim == ACTION_DIM == 7 and env.t == 0 and not env.success
    o, success, done, info = env.step(np.r_[env.arm_qpos(), -1.0])
    assert o.shape == (OBS_DIM,) and env.t == 1 and not done and success is False
    np.testing.assert_allclose(o[OBS_LAYOUT["pinch_pos"]], env.ee_pos(), atol=1e-6)
    assert env.physics.model.ptr.nq > 9 and env.physics.data.ptr.time > 0


def test_same_seed_same_episode_different_seeds_differ():
    a, _, _ = run_episode("reach", seed=7)
    b, _, _ = run_episode("reach", seed=7)
    np.testing.assert_array_equal(a, b)
    env = env_of("stack")
    x = [env.reset(seed=s) for s in (1, 1, 2)]
    np.testing.assert_array_equal(x[0], x[1])
    assert np.abs(x[0] - x[2]).max() > 1e-3
    # a seeded env's unseeded resets are reproducible too
    e1, e2 = make_env("reach", seed=5), make_env("reach", seed=5)
    np.testing.assert_array_equal(e1.reset(), e2.reset())


def test_tasks_identifiable_from_initial_observation():
    names = task_names()
    cents = np.array([np.mean([env_of(n).reset(seed=s) for s in range(20)], axis=0) for n in names])
    right = total = 0
    for i, n in enumerate(names):
        for s in range(500, 520):
            o = env_of(n).reset(seed=s)
            right += int(np.argmin(np.linalg.norm(cents - o, axis=1)) == i)
            total += 1
    assert right / total >= 0.95


@pytest.mark.parametrize("name", list(TASKS))
def test_expert_succeeds(name):
    wins = sum(run_episode(name, seed=100 + k)[1] for k in range(5))
    assert wins >= 4, f"{name}: expert succeeded on {wins}/5"


def test_multimodal_experts_take_both_modes():
    assert len(MULTIMODAL) >= 2
    for name in MULTIMODAL:
        env, ex = env_of(name), make_expert(name, seed=1)
        modes = set()
        for s in range(10):
            env.reset(seed=s)
            ex.reset(env)
            modes.add(ex.mode)
        assert modes == {0, 1}, name
    # the modes are different paths: reach passes its target's left (mode 0) or right (mode 1)
    side = {}
    for s in range(8):
        obs, ok, mode = run_episode("reach", seed=s, expert_seed=s)
        ee, tgt = obs[:, OBS_LAYOUT["pinch_pos"]], obs[0, OBS_LAYOUT["marker"]][1:]
        start = ee[0]
        mid_x = 0.5 * (start[0] + tgt[0])
        side.setdefault(mode, []).append(ee[len(ee) // 4, 0] - mid_x)
    assert np.mean(side[0]) < 0 < np.mean(side[1])


def test_an_expert_with_a_fixed_mode_takes_it_in_every_episode_and_nothing_else_changes():
    env, seen = env_of("reach"), []
    for s in range(6):  # one expert per episode, seeded by it, as collect makes them
        drawn, fixed = make_expert("reach", seed=s), make_expert("reach", seed=s, mode=1)
        env.reset(seed=s)
        drawn.reset(env)
        env.reset(seed=s)
        fixed.reset(env)
        assert fixed.mode == 1
        seen.append(drawn.mode)
    assert set(seen) == {0, 1}  # the drawn ones took both
    s = seen.index(1)  # an episode whose drawn mode is 1 is the same episode with the mode fixed at 1
    assert np.array_equal(run_episode("reach", s, s)[0], run_episode("reach", s, s, mode=1)[0])
    for name, mode in (("stack", 1), ("reach", 2)):
        with pytest.raises(ValueError, match=rf"mode: got {mode} for '{name}', expected None or one of"):
            make_expert(name, mode=mode)


def test_tasks_command_json(capsys):
    assert tasks_command(SimpleNamespace(json=True)) == 0
    out = json.loads(capsys.readouterr().out)
    rows = {r["name"]: r for r in out["tasks"]}
    assert set(rows) == set(TASKS)
    assert all(r["obs_dim"] == OBS_DIM and r["action_dim"] == 7 for r in rows.values())
    assert rows["cube-blue"]["split"] == "adapt" and rows["cube-red"]["split"] == "pretrain"
    assert set(out["splits"]["adapt"]) == {"cube-blue", "place-high"}
    assert tasks_command(SimpleNamespace(json=False)) == 0
    assert "place-high" in capsys.readouterr().out


def test_render_image():
    env = env_of("cube-red")
    env.reset(seed=0)
    try:
        img = env.render(84, 84)
    except Exception as e:  # pragma: no cover - no EGL on this machine
        pytest.skip(f"no offscreen rendering here: {e}")
    assert img.shape == (84, 84, 3) and img.dtype == np.uint8 and img.std() > 5
    assert env.image_obs().shape == (3, 84, 84)


# -- the observation describes the scene, with no task code ------------------------------------------
def _present(o):
    return {k for k in ("red", "blue", "pad", "pedestal", "marker") if o[OBS_LAYOUT[k].start] == 1.0}


def test_each_task_is_told_by_its_scene():
    scenes = {"cube-red": {"red", "blue", "pad"}, "cube-blue": {"red", "blue", "pad"}, "place-low": {"red", "pedestal"},
              "place-high": {"red", "pedestal"}, "reach": {"marker"}, "stack": {"red", "blue"}}
    for name, want in scenes.items():
        o = env_of(name).reset(seed=1)
        assert _present(o) == want, name
        for k in {"red", "blue", "pad", "pedestal", "marker"} - want:   # an absent object is all zeros
            assert not o[OBS_LAYOUT[k]].any() and not o[OBS_LAYOUT["rel_" + k]].any(), (name, k)
        for k in want:                                                  # hand-relative positions agree
            np.testing.assert_allclose(o[OBS_LAYOUT["rel_" + k]], o[OBS_LAYOUT[k]][1:4] - o[OBS_LAYOUT["pinch_pos"]],
                                       atol=1e-6)
    # the pad's colour is what tells cube-red from cube-blue; the pedestal's height place-low from place-high
    assert env_of("cube-red").reset(seed=1)[OBS_LAYOUT["pad"]][4:].tolist() == [1, 0, 0]
    assert env_of("cube-blue").reset(seed=1)[OBS_LAYOUT["pad"]][4:].tolist() == [0, 0, 1]
    assert (env_of("place-high").reset(seed=1)[OBS_LAYOUT["pedestal"]][3]
            > env_of("place-low").reset(seed=1)[OBS_LAYOUT["pedestal"]][3] + 0.05)


def test_cube_yaw_features_have_no_90_degree_ambiguity():
    from fdp_lite.envs.arm import cube_yaw_features

    def quat(yaw):
        return np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])
    for yaw in (-0.3, 0.1, 0.7):
        ref = np.array(cube_yaw_features(quat(yaw)))
        for turn in (np.pi / 2, np.pi, -np.pi / 2):   # the same cube, seen after a quarter or half turn
            np.testing.assert_allclose(cube_yaw_features(quat(yaw + turn)), ref, atol=1e-9)
        assert np.abs(np.array(cube_yaw_features(quat(yaw + 0.2))) - ref).max() > 0.1  # a real turn shows


def test_end_effector_actions_track_the_expert():
    """The expert's joint targets, relabelled as end-effector targets (forward kinematics) and run
    through the IK controller, still solve the tasks; the IK lands on its target."""
    for name in ("cube-red", "place-low", "reach"):
        env, wins = make_env(name, action_space="ee"), 0
        for s in range(3):
            env.reset(seed=200 + s)
            ex = make_expert(name, seed=s)
            ex.reset(env)
            done = False
            while not done:
                a = ex.act(env)
                pos, yaw = env.hand_pose(a[:6])
                _, ok, done, _ = env.step(np.r_[pos, yaw, a[6]])
            wins += ok
        assert wins >= 2, f"{name}: {wins}/3 with end-effector actions"
    env = make_env("reach", action_space="ee")
    env.reset(seed=0)
    target = env.ee_pos() + np.array([0.03, -0.02, 0.02])
    q = env.ik(target, 0.2, iters=20)
    pos, yaw = env.hand_pose(q)
    assert np.linalg.norm(pos - target) < 2e-3 and abs(yaw - 0.2) < 0.02
    assert env.action_dim == 5 and env.hand_path(np.zeros((4, 5))).shape == (4, 3)
    with pytest.raises(ValueError, match=r"action: got shape \(7,\), expected \(5,\)"):
        env.step(np.zeros(7))
    with pytest.raises(ValueError, match="action_space: got 'torque'"):
        make_env("reach", action_space="torque")


def test_home_qpos_is_what_ik_finds():
    env = env_of("reach")
    try:
        q = env.solve_home()
        # the constant is the IK solution, to rounding (CPUs differ in the last bit: 1e-16 seen on an AMD EPYC)
        assert np.allclose(q, arm.HOME_QPOS, rtol=0, atol=1e-12)
        pos, _ = env.hand_pose(q)
        assert np.linalg.norm(pos - np.array(arm.HOME_PINCH_POS)) < 1e-3
    finally:
        env.reset(seed=0)


def test_expert_phases_come_in_order():
    import itertools

    from fdp_lite.envs import PHASES, make_expert

    for task, phases in (("cube-red", ["approach", "grasp", "carry", "place"]), ("reach", ["approach"])):
        env, expert = make_env(task, seed=0), make_expert(task, seed=1)
        env.reset(seed=1)
        expert.reset(env)
        seen = []
        for _ in range(400):
            seen.append(expert.phase)
            _, _, done, _ = env.step(expert.act(env))
            if done:
                break
        assert [k for k, _ in itertools.groupby(seen)] == phases and set(seen) <= set(PHASES)


def test_objects_start_outside_the_spawn_box_only_when_asked():
    """ArmEnv.spawn_margin: 0 (the default) is the demonstrations' start distribution, seed for seed;
    a margin puts every brick and target outside the box, within the margin of it."""
    from fdp_lite.envs.arm import BRICKS, SPAWN, ArmEnv

    lo, hi = np.array(SPAWN[0]), np.array(SPAWN[1])
    for task in ("stack", "cube-red", "reach"):
        env = ArmEnv(task)
        env.spawn_margin = 0.04
        for seed in range(4):
            before = ArmEnv(task).reset(seed)
            env.reset(seed)
            bricks = [env.data.qpos[env._brick_q[c]:env._brick_q[c] + 2] for c in BRICKS[task]]
            for p in bricks + ([env.target_pos[:2]] if task != "stack" else []):
                assert ((p < lo).any() or (p > hi).any()) and (p >= lo - 0.04 - 1e-9).all() \
                    and (p <= hi + 0.04 + 1e-9).all(), (task, seed, p)
            env.spawn_margin = 0.0
            assert np.array_equal(env.reset(seed), before)  # no margin: the same episode start as ever
            env.spawn_margin = 0.04
