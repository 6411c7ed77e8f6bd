"""fdp_lite.tasks2d (the observation-conditioned multimodal 2D task) and the notebook-03 exercise checks."""
import math

import pytest
import torch

from fdp_lite import tasks2d
from fdp_lite.exercises import fdp as ex
from fdp_lite.exercises._check import ExerciseError
from fdp_lite.exercises.solutions import fdp as solutions_fdp
from fdp_lite.toy2d import energy_distance


def gen(seed=0):
    return torch.Generator().manual_seed(seed)


# ------------------------------------------------------------------ the task
def test_sample_shapes_dtype_and_range():
    obs, action = tasks2d.sample(1000, gen())
    assert obs.shape == (1000, 1, 1) and action.shape == (1000, 1, 2)
    assert obs.dtype == action.dtype == torch.float32
    assert obs.min() >= -1 and obs.max() <= 1
    assert obs.min() < -0.9 and obs.max() > 0.9  # covers [-1, 1]
    assert action.abs().max() < 1  # inside the policies' action box
    batch = tasks2d.batch_fn(64)(gen())
    assert set(batch) == {"obs", "action"} and batch["obs"].shape == (64, 1, 1) and batch["action"].shape == (64, 1, 2)


def test_same_seed_same_samples():
    a = tasks2d.sample(50, gen(3))
    b = tasks2d.sample(50, gen(3))
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    assert torch.equal(tasks2d.sample_given(0.3, 20, gen(1)), tasks2d.sample_given(0.3, 20, gen(1)))


@pytest.mark.parametrize("c", [-1.0, -0.6, -0.2, 0.0, 0.4, 1.0])
def test_conditional_samples_sit_on_the_documented_modes(c):
    m = tasks2d.modes(c)
    assert m.shape == ((4, 2) if c < 0 else (2, 2))
    assert tasks2d.regime(c) == ("ring" if c < 0 else "pair")
    x = tasks2d.sample_given(c, 4000, gen())
    assert x.shape == (4000, 2)
    d = torch.cdist(x, m)
    nearest = d.argmin(1)
    # each point is within a few standard deviations of a mode, and every mode gets its share
    assert d.min(1).values.max() < 6 * tasks2d.STD
    share = torch.bincount(nearest, minlength=len(m)).float() / len(x)
    assert torch.allclose(share, torch.full_like(share, 1 / len(m)), atol=0.04)
    spread = (x - m[nearest]).std(0)
    assert torch.allclose(spread, torch.full((2,), tasks2d.STD), rtol=0.1)


def test_mode_layout():
    ring = tasks2d.modes(-1.0)  # a "+": modes on the axes at radius 0.6
    assert torch.allclose(ring.norm(dim=1), torch.full((4,), tasks2d.RADIUS), atol=1e-6)
    assert torch.allclose(ring[0], torch.tensor([tasks2d.RADIUS, 0.0]), atol=1e-6)
    rotated = tasks2d.modes(-0.5)  # rotated by pi/8
    assert math.isclose(math.atan2(rotated[0, 1], rotated[0, 0]), math.pi / 8, abs_tol=1e-6)
    pair = tasks2d.modes(1.0)
    assert torch.allclose(pair, torch.tensor([[-0.6, -0.3], [0.6, -0.3]]), atol=1e-6)


def test_joint_samples_follow_the_conditional():
    """sample()'s actions near an observation c look like sample_given(c)."""
    obs, action = tasks2d.sample(20000, gen())
    for c in (-0.5, 0.5):
        near = (obs[:, 0, 0] - c).abs() < 0.02
        joint = action[near, 0]
        exact = tasks2d.sample_given(c, len(joint), gen(1))
        assert len(joint) > 100
        assert energy_distance(joint, exact) < 0.01
        other = tasks2d.sample_given(-c, len(joint), gen(2))  # the other regime is far away
        assert energy_distance(joint, other) > 0.1


def test_obs_helpers():
    grid = tasks2d.obs_grid(4)
    assert grid == [-0.75, -0.25, 0.25, 0.75]
    obs = tasks2d.obs_tensor(grid, repeat=3)
    assert obs.shape == (12, 1, 1) and obs[3, 0, 0] == -0.25


# ------------------------------------------------------------------ bad input
@pytest.mark.parametrize("bad, words", [
    (torch.zeros(2, 1, 1), ["obs_value", "(2, 1, 1)", "expected"]),
    (torch.zeros(1, 2), ["obs_value", "(1, 2)", "expected"]),
    (1.5, ["obs_value", "1.5", "[-1, 1]"]),
    (float("nan"), ["obs_value", "nan", "[-1, 1]"]),
    ("left", ["obs_value", "str", "expected"]),
])
def test_sample_given_rejects_bad_obs(bad, words):
    with pytest.raises(ValueError) as info:
        tasks2d.sample_given(bad, 10)
    for w in words:
        assert w in str(info.value)


def test_other_bad_input_is_named():
    with pytest.raises(ValueError, match=r"n: got 0, expected an integer >= 1"):
        tasks2d.sample(0)
    with pytest.raises(ValueError, match=r"n: got 2.5"):
        tasks2d.sample_given(0.0, 2.5)
    with pytest.raises(ValueError, match=r"generator: got int"):
        tasks2d.sample(3, generator=0)
    with pytest.raises(ValueError, match=r"batch_size: got -1"):
        tasks2d.batch_fn(-1)
    with pytest.raises(ValueError, match=r"values\[1\]: got 2.0"):
        tasks2d.obs_tensor([0.0, 2.0])


# ------------------------------------------------------------------ exercises
def test_exercise_checks_accept_the_reference(capsys):
    assert ex.check_compose(solutions_fdp.compose_eps) is solutions_fdp.compose_eps
    assert ex.check_affine(solutions_fdp.affine_weights) is solutions_fdp.affine_weights
    out = capsys.readouterr().out
    assert "[ok] exercise 'compose_eps' passed" in out and "[ok] exercise 'affine_weights' passed" in out


def test_exercise_checks_leave_the_global_rng_alone():
    torch.manual_seed(123)
    want = torch.rand(3)
    torch.manual_seed(123)
    ex.check_compose.strict_check(solutions_fdp.compose_eps)
    assert torch.equal(torch.rand(3), want)


@pytest.mark.parametrize("wrong, hint", [
    (lambda e, w: e.sum(0), "plain sum"),
    (lambda e, w: e.mean(0), "average"),
    (lambda e, w: w.T[..., None, None] * e, "sum them over the component dimension"),
    (lambda e, w: (torch.softmax(w, -1).T[..., None, None] * e).sum(0), "do not softmax"),
    (lambda e, w: (w.T[..., None, None] * e).mean(0), "do not average"),
    (lambda e, w: 1 / 0, "ZeroDivisionError"),
    (lambda e, w: e.numpy().sum(0), "expected a torch tensor"),
])
def test_compose_check_rejects_wrong_answers_with_a_hint(wrong, hint):
    with pytest.raises(ExerciseError, match="compose_eps") as info:
        ex.check_compose.strict_check(wrong)
    assert hint in str(info.value)


@pytest.mark.parametrize("wrong, hint", [
    (lambda z: torch.softmax(z, -1), "softmax"),
    (lambda z: z - z.mean(-1, keepdim=True), "add 1/K"),
    (lambda z: z - z.mean() + 1 / z.shape[-1], "along the last dimension"),
    (lambda z: z / z.sum(-1, keepdim=True), "shift them instead"),
])
def test_affine_check_rejects_wrong_answers_with_a_hint(wrong, hint):
    with pytest.raises(ExerciseError, match="affine_weights") as info:
        ex.check_affine.strict_check(wrong)
    assert hint in str(info.value)
