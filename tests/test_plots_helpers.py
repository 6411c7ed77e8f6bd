"""fdp_lite.viz.plots.smooth and plots.panels: the notebooks' moving averages and side-by-side clouds."""
import numpy as np
import pytest
import torch

from fdp_lite.viz import plots


# -- smooth ------------------------------------------------------------------------------------
def test_smooth_places_each_mean_at_its_windows_last_step():
    steps, means = plots.smooth([1.0, 2.0, 3.0, 4.0, 5.0, 9.0], 3)
    assert steps.tolist() == [2, 3, 4, 5]
    assert np.allclose(means, [2.0, 3.0, 4.0, 6.0])


def test_smooth_clamps_the_width():
    values = [4.0, 2.0, 6.0]
    steps, means = plots.smooth(values, 100)  # wider than the data: one window, at the last step
    assert steps.tolist() == [2] and np.allclose(means, [4.0])
    for width in (1, 0, -3):  # at most one value per window: the values themselves
        steps, means = plots.smooth(values, width)
        assert steps.tolist() == [0, 1, 2] and np.allclose(means, values)


def test_smooth_takes_tensors_and_numpy_integers_and_feeds_scalars():
    losses = torch.linspace(1.0, 0.0, 200)
    steps, means = plots.smooth(losses, np.int64(50))
    assert len(steps) == len(means) == 151 and steps[0] == 49 and steps[-1] == 199
    assert means[0] == pytest.approx(float(losses[:50].mean()), abs=1e-6)
    fig = plots.scalars("smooth_test", {"loss": means}, steps={"loss": steps})
    assert isinstance(fig, plots.Figure)


@pytest.mark.parametrize("values, width, message", [
    ([], 3, r"values: got an empty sequence, expected at least one value"),
    ([[1.0, 2.0]], 1, r"values: got an array of shape \(1, 2\), expected a 1D sequence"),
    (["a", "b"], 1, r"values: got list that is not numeric"),
    ([1.0, 2.0], 1.5, r"width: got 1.5, expected an integer"),
    ([1.0, 2.0], True, r"width: got True, expected an integer"),
])
def test_smooth_rejects_bad_input(values, width, message):
    with pytest.raises(ValueError, match=message):
        plots.smooth(values, width)


# -- panels ------------------------------------------------------------------------------------
def test_panels_columns_by_label_rows_going_down():
    a0, a1 = np.zeros((3, 2)), np.ones((2, 2))
    b0 = torch.full((4, 2), 0.5)
    out = plots.panels({"a": [a0, a1], "b": [b0, None]}, dx=2.0, dy=3.0)
    assert list(out) == ["a", "b"]
    assert out["a"].shape == (5, 2) and out["b"].shape == (4, 2)
    assert np.allclose(out["a"][:3], 0.0)                       # column 0, row 0: not moved
    assert np.allclose(out["a"][3:], [[1.0, -2.0]] * 2)         # column 0, row 1: dy down
    assert np.allclose(out["b"], [[2.5, 0.5]] * 4)              # column 1, row 0: dx right


def test_panels_single_clouds_are_one_row_and_feed_points2d():
    clouds = [torch.randn(10, 2, generator=torch.Generator().manual_seed(i)) for i in range(3)]
    out = plots.panels({f"c{i}": x for i, x in enumerate(clouds)}, dx=1.5)
    for i, x in enumerate(clouds):
        assert np.allclose(out[f"c{i}"], x.numpy() + [1.5 * i, 0.0])
    assert isinstance(plots.points2d("panels_test", out), plots.Figure)
    empty = plots.panels({"nothing": [None]})
    assert empty["nothing"].shape == (0, 2)


@pytest.mark.parametrize("groups, kwargs, message", [
    ({}, {}, r"groups: got dict, expected a non-empty dict label -> list of \(N, 2\) clouds"),
    ([np.zeros((2, 2))], {}, r"groups: got list, expected a non-empty dict"),
    ({"a": []}, {}, r"groups\['a'\]: got an empty list, expected at least one \(N, 2\) cloud"),
    ({"a": [np.zeros((2, 3))]}, {}, r"groups\['a'\]\[0\]: got an array of shape \(2, 3\), expected an \(N, 2\) array"),
    ({"a": [np.zeros((2, 2)), np.zeros(4)]}, {}, r"groups\['a'\]\[1\]: got an array of shape \(4,\)"),
    ({"a": np.zeros((2, 2))}, {"dx": 0}, r"dx: got 0, expected a positive number"),
    ({"a": np.zeros((2, 2))}, {"dy": float("nan")}, r"dy: got nan, expected a positive number"),
    ({"a": np.zeros((2, 2))}, {"dx": "1"}, r"dx: got '1', expected a positive number"),
])
def test_panels_rejects_bad_input(groups, kwargs, message):
    with pytest.raises(ValueError, match=message):
        plots.panels(groups, **kwargs)
