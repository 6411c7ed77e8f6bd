"""Checks for notebook 04 (arm tasks and demonstrations): the windows of one episode, and the
min/max normalizer's statistics.

    check_window_episode(window_episode)
        window_episode(obs (L, Do), action (L, Da), To, H, Ta) -> (obs windows (N, To, Do),
                                                                  action windows (N, H, Da))

Compared with `fdp_lite.data.window_episode` on random episodes and window sizes: one window per
start s = -(To-1) .. L-H+Ta-1, steps s .. s+H-1, the first / last frame repeated outside the
episode (Diffusion Policy's padding).

    check_minmax_scale_offset(minmax_scale_offset)
        minmax_scale_offset(x (N, D)) -> (scale (D,), offset (D,))

Compared with `fdp_lite.normalizer.Normalizer.fit` on random data with constant dimensions: x·scale +
offset maps each dimension's min to -1 and max to +1; a constant one keeps scale 1, shifted to 0.
"""
import numpy as np
import torch

from .. import data
from ..normalizer import Normalizer
from ._check import ExerciseError, exercise, expect, passed, refuse_calls
from .solutions import data as solutions


def _as_array(x, what, name):
    try:
        x = x.detach().cpu().numpy() if hasattr(x, "detach") else np.asarray(x)
    except Exception as exc:
        raise ExerciseError(f"exercise '{name}': {what}: got {type(x).__name__}, expected an array") from exc
    return x


@exercise('04', solutions.window_episode,
          '20 random episodes and window sizes (To = 1..3, H = 8, 16) against data.window_episode, '
          'padding at both ends')
def check_window_episode(fn, trials=20, seed=0):
    """Compare the learner's window_episode(obs, action, To, H, Ta) with fdp_lite.data.window_episode."""
    name = "window_episode"
    rng = np.random.default_rng(seed)
    cases = [(24, 2, 16, 8), (5, 2, 16, 8), (3, 1, 8, 4)]  # the course's windows; episodes shorter than H
    cases += [(int(rng.integers(16, 60)), int(rng.integers(1, 4)), int(rng.choice([8, 16])), None)
              for _ in range(trials - len(cases))]
    for L, To, H, Ta in cases:
        Ta = Ta or int(rng.integers(1, H - To + 2))
        Do, Da = int(rng.integers(2, 6)), int(rng.integers(1, 4))
        obs = rng.normal(size=(L, Do)).astype(np.float32)
        action = rng.normal(size=(L, Da)).astype(np.float32)
        want_o, want_a = data.window_episode(obs, action, To, H, Ta)
        case = f"L={L}, To={To}, H={H}, Ta={Ta}"
        try:
            out = refuse_calls(name, lambda: fn(obs.copy(), action.copy(), To, H, Ta), data.window_episode)
        except ExerciseError:
            raise
        except Exception as exc:
            raise ExerciseError(f"exercise '{name}': your function raised {type(exc).__name__}: "
                                f"{exc} ({case})") from exc
        expect(isinstance(out, (tuple, list)) and len(out) == 2, name,
               f"expected a pair (obs windows, action windows), got {type(out).__name__}")
        got_o, got_a = (_as_array(x, w, name) for x, w in zip(out, ("obs windows", "action windows")))
        n = len(want_o)
        expect(len(got_o) == n and len(got_a) == n, name,
               f"{case}: got {len(got_o)} obs windows and {len(got_a)} action windows, "
               f"expected {n} = max(1, L - H + To + Ta - 1) "
               f"(one per start s = -(To-1) .. L-H+Ta-1; at least one, for an episode shorter than H)")
        expect(got_o.shape == want_o.shape, name,
               f"{case}: obs windows: got shape {got_o.shape}, expected {want_o.shape} "
               "(N, To, Do): the first To steps of each window")
        expect(got_a.shape == want_a.shape, name, f"{case}: action windows: got shape {got_a.shape}, "
               f"expected {want_a.shape} (N, H, Da)")
        bad = [i for i in range(n) if not (np.allclose(got_o[i], want_o[i]) and np.allclose(got_a[i], want_a[i]))]
        if bad and np.allclose(got_a, want_a):  # the actions are right: are the observations one step off?
            for shift, words in ((1, "one step late"), (-1, "one step early")):
                moved = obs[np.clip(np.arange(L) + shift, 0, L - 1)]
                if np.allclose(got_o, data.window_episode(moved, action, To, H, Ta)[0]):
                    raise ExerciseError(f"exercise '{name}': {case}: the action windows are right, the observation "
                                        f"windows are {words}: a window starting at step s holds the observations "
                                        f"of steps s .. s+To-1, the To newest ones when its first action is taken")
        if bad:
            i = bad[0]
            where = ("the first window (start -(To-1)): pad the start by repeating the first frame"
                     if i == 0 and To > 1 else
                     "the last windows: pad the end by repeating the last frame (clamp indices to L-1)"
                     if i >= n - (Ta - 1) else
                     f"window {i} (start {i - (To - 1)}): it should hold steps start .. start+H-1")
            raise ExerciseError(f"exercise '{name}': {case}: {len(bad)} of {n} windows differ, first at {where}")
    return passed(f"{len(cases)} random episodes, windows and padding identical")


@exercise("04", solutions.minmax_scale_offset,
          "random data (N = 1..50, D = 1..9) with constant and nearly constant dimensions, against Normalizer.fit")
def check_minmax_scale_offset(fn, trials=20, seed=0):
    """Compare fn(x (N, D)) -> (scale, offset) with the library Normalizer's statistics, to 1e-5."""
    name = "minmax_scale_offset"
    rng = np.random.default_rng(seed)
    cases = [np.array([[0.0, 2.0], [1.0, 2.0], [0.5, 2.0]]), np.array([[3.0, -1.0]]),  # a constant dim; one row
             # half-ranges 0.7e-4 (constant: <= 1e-4, though its full range is above it), 1.5e-4 (not constant)
             # and exactly 1e-4 (constant: the threshold is strict)
             np.array([[0.0, 0.0, 1.0, 0.0], [1.4e-4, 3e-4, 2.0, 2e-4], [0.5e-4, 1e-4, 1.5, 1e-4]])]
    for _ in range(trials - len(cases)):
        n, d = int(rng.integers(2, 51)), int(rng.integers(1, 10))
        x = rng.normal(size=(n, d)) * rng.uniform(0.01, 5, size=d) + rng.normal(size=d) * 3
        x[:, rng.random(d) < 0.25] = 0.7                                      # constant dimensions
        if d > 1:
            x[:, 0] = 1.0 + rng.uniform(-1e-6, 1e-6, size=n)                  # below eps: constant too
        cases.append(x)
    for x in cases:
        norm = Normalizer(x.shape[1], 1).fit(obs=torch.as_tensor(x, dtype=torch.float32))
        want_s, want_o = norm.obs_scale.numpy().astype(np.float64), norm.obs_offset.numpy().astype(np.float64)
        what = f"x of shape {x.shape}"
        try:
            out = fn(x.copy())
        except Exception as exc:
            raise ExerciseError(f"exercise '{name}': your function raised {type(exc).__name__}: {exc} "
                                f"({what})") from exc
        expect(isinstance(out, (tuple, list)) and len(out) == 2, name,
               f"expected a pair (scale, offset), got {type(out).__name__}")
        got_s, got_o = (_as_array(v, w, name).astype(np.float64).reshape(-1) for v, w in zip(out, ("scale", "offset")))
        expect(got_s.shape == want_s.shape and got_o.shape == want_o.shape, name,
               f"{what}: got scale {got_s.shape} and offset {got_o.shape}, expected ({x.shape[1]},) each: "
               "one per dimension (reduce over the N rows)")
        const = (x.max(0) - x.min(0)) / 2 <= 1e-4
        ok = np.allclose(got_s, want_s, rtol=1e-4, atol=1e-5) and np.allclose(got_o, want_o, rtol=1e-4, atol=1e-4)
        if ok:
            continue
        lo, hi = x.min(0), x.max(0)
        with np.errstate(all="ignore"):  # a wrong answer may hold inf / nan
            mapped = x * got_s + got_o
            m_lo, m_hi = mapped[:, ~const].min(0), mapped[:, ~const].max(0)
        if not (np.isfinite(got_s).all() and np.isfinite(got_o).all()):
            hint = ("a dimension that never changes has max = min: keep its scale 1 (do not divide by 0) and "
                    "shift it to 0")
        elif np.allclose(m_lo, 0, atol=1e-4) and np.allclose(m_hi, 1, atol=1e-4):
            hint = "that maps to [0, 1]; the policies work in [-1, 1]: min -> -1, max -> +1"
        elif np.allclose(m_lo, 1, atol=1e-4) or np.allclose(m_hi, -1, atol=1e-4):
            hint = "min and max come out swapped: check the offset's sign (offset = -(min + half) * scale)"
        elif np.allclose(got_s[~const], want_s[~const] / 2, rtol=1e-4):
            hint = "that is 1 / (max - min), which maps to [-0.5, 0.5]; divide by the half-range (max - min) / 2"
        elif np.allclose(got_s[~const], want_s[~const], rtol=1e-4) and not np.allclose(got_o[~const], want_o[~const]):
            hint = "the scale is right, the offset is not: the centre (min + max)/2 must map to 0"
        elif np.allclose(got_s[~const], want_s[~const], rtol=1e-4):
            half = (hi - lo) / 2
            wrong = const & ~np.isclose(got_s, want_s, rtol=1e-4)  # constant dims you scaled
            if wrong.any() and np.allclose(half[wrong], 1e-4, rtol=1e-6):
                hint = ("a half-range of exactly 1e-4 counts as constant: the test is half-range > 1e-4 (strict), "
                        "not >=")
            elif wrong.any() and (half[wrong] * 2 > 1e-4).all():
                hint = ("a dimension is constant when its *half*-range (max - min) / 2 is <= 1e-4 (here one with "
                        "half-range 0.7e-4): the threshold is on the half-range, not on max - min")
            else:
                hint = ("the changing dimensions are right; a constant one (half-range <= 1e-4) keeps scale 1 and "
                        "maps its value to 0 (offset = -value)")
        elif np.allclose(mapped.mean(0)[~const], 0, atol=1e-4):
            hint = "that standardises (mean 0); a min/max normalizer maps min -> -1 and max -> +1"
        else:
            hint = "scale = 1 / half-range, half-range = (max - min) / 2, per dimension"
        raise ExerciseError(f"exercise '{name}': {what}: got scale {np.round(got_s[:4], 4).tolist()}..., offset "
                            f"{np.round(got_o[:4], 4).tolist()}..., expected {np.round(want_s[:4], 4).tolist()}..., "
                            f"{np.round(want_o[:4], 4).tolist()}... (data min {np.round(lo[:4], 3).tolist()}, "
                            f"max {np.round(hi[:4], 3).tolist()}). Hint: {hint}.")
    return passed(f"{len(cases)} random datasets (constant dimensions included) agree with Normalizer.fit")
