"""Check for notebook 04 (arm tasks and demonstrations): the windows of one episode.

    check_window_episode(window_episode)
        window_episode(obs (T, Do), action (T, Da), To, H, Ta) -> (obs windows (N, To, Do),
                                                                  action windows (N, H, Da))

Compared with `fdp_lite.data.window_episode` on random episodes and window sizes: one window per
start s = -(To-1) .. T-H+Ta-1, steps s .. s+H-1, the first / last frame repeated outside the
episode (Diffusion Policy's padding).
"""
import numpy as np

from .. import data
from ._check import ExerciseError, exercise, expect, passed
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
    cases = [(24, 2, 16, 8)] + [(int(rng.integers(16, 60)), int(rng.integers(1, 4)), int(rng.choice([8, 16])), None)
                                for _ in range(trials - 1)]
    for T, To, H, Ta in cases:
        Ta = Ta or int(rng.integers(1, H - To + 2))
        T = max(T, H)
        Do, Da = int(rng.integers(2, 6)), int(rng.integers(1, 4))
        obs = rng.normal(size=(T, Do)).astype(np.float32)
        action = rng.normal(size=(T, Da)).astype(np.float32)
        want_o, want_a = data.window_episode(obs, action, To, H, Ta)
        case = f"T={T}, To={To}, H={H}, Ta={Ta}"
        try:
            out = fn(obs.copy(), action.copy(), To, H, Ta)
        except Exception as exc:
            raise ExerciseError(f"exercise '{name}': your function raised {type(exc).__name__}: "
                                f"{exc} ({case})") from exc
        expect(isinstance(out, (tuple, list)) and len(out) == 2, name,
               f"expected a pair (obs windows, action windows), got {type(out).__name__}")
        got_o, got_a = (_as_array(x, w, name) for x, w in zip(out, ("obs windows", "action windows")))
        n = len(want_o)
        expect(len(got_o) == n and len(got_a) == n, name,
               f"{case}: got {len(got_o)} obs windows and {len(got_a)} action windows, "
               f"expected {n} = T - H + To + Ta - 1 "
               f"(one per start s = -(To-1) .. T-H+Ta-1)")
        expect(got_o.shape == want_o.shape, name,
               f"{case}: obs windows: got shape {got_o.shape}, expected {want_o.shape} "
               "(N, To, Do): the first To steps of each window")
        expect(got_a.shape == want_a.shape, name, f"{case}: action windows: got shape {got_a.shape}, "
               f"expected {want_a.shape} (N, H, Da)")
        bad = [i for i in range(n) if not (np.allclose(got_o[i], want_o[i]) and np.allclose(got_a[i], want_a[i]))]
        if bad:
            i = bad[0]
            where = ("the first window (start -(To-1)): pad the start by repeating the first frame"
                     if i == 0 and To > 1 else
                     "the last windows: pad the end by repeating the last frame (clamp indices to T-1)"
                     if i >= n - (Ta - 1) else
                     f"window {i} (start {i - (To - 1)}): it should hold steps start .. start+H-1")
            raise ExerciseError(f"exercise '{name}': {case}: {len(bad)} of {n} windows differ, first at {where}")
    return passed(name, f"{len(cases)} random episodes, windows and padding identical")
