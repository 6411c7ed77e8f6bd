"""Check for notebook 05 (diffusion policy on an arm task): the receding-horizon action queue.

    check_executed_actions(executed_actions)
        executed_actions(chunks (N, H, Da), To, Ta, L) -> actions (L, Da)

The policy plans N chunks one after another; from each it executes chunk[To-1 : To-1+Ta]
(the first executed action is the one aligned with the newest of the To observations), then
re-plans. The episode ends after L <= N·Ta steps, possibly in the middle of the last chunk's
executed slice. The learner returns the L actions the environment received, in order; the
check compares with `solutions.executed_actions` on random chunk stacks and window sizes.
"""
import numpy as np

from ._check import ExerciseError, exercise, expect, passed
from .solutions import policy as solutions


def _hint(chunks, To, Ta, L, got):
    """The likeliest mistake behind a wrong answer of the right shape."""
    N, H, Da = chunks.shape
    guesses = {
        "you started each chunk at index 0: the executed slice starts at To-1 (the action aligned with "
        "the newest observation; the earlier ones belong to steps already taken)":
            chunks[:, :Ta].reshape(-1, Da)[:L],
        "you started each chunk at index To: the executed slice is chunk[To-1 : To-1+Ta]":
            chunks[:, To:To + Ta].reshape(-1, Da)[:L] if To + Ta <= H else None,
        "the chunks are in reverse order: the first planned chunk is executed first":
            chunks[::-1, To - 1:To - 1 + Ta].reshape(-1, Da)[:L],
        "the actions inside each chunk are reversed: a chunk is executed front to back":
            chunks[:, To - 1:To - 1 + Ta][:, ::-1].reshape(-1, Da)[:L],
    }
    for hint, guess in guesses.items():
        if guess is not None and guess.shape == got.shape and np.allclose(guess, got):
            return hint
    return None


@exercise('05', solutions.executed_actions,
          '25 random chunk stacks (To, Ta, H, Da varied), episodes that end inside a chunk')
def check_executed_actions(fn, trials=25, seed=0):
    """Compare the learner's executed_actions(chunks, To, Ta, L) with the reference queue."""
    name = "executed_actions"
    rng = np.random.default_rng(seed)
    cases = [(3, 2, 16, 8, 7, 24), (3, 2, 16, 8, 7, 19)]  # the paper's windows, full and cut short
    for _ in range(trials - len(cases)):
        H = int(rng.choice([8, 12, 16]))
        To = int(rng.integers(1, 4))
        Ta = int(rng.integers(1, H - To + 2))
        N, Da = int(rng.integers(1, 6)), int(rng.integers(1, 8))
        L = int(rng.integers(max(0, (N - 1) * Ta) + 1, N * Ta + 1))  # ends during the last chunk
        cases.append((N, To, H, Ta, Da, L))
    for N, To, H, Ta, Da, L in cases:
        chunks = rng.normal(size=(N, H, Da)).astype(np.float32)
        want = solutions.executed_actions(chunks, To, Ta, L)
        case = f"N={N} chunks, To={To}, H={H}, Ta={Ta}, L={L}"
        try:
            out = fn(chunks.copy(), To, Ta, L)
        except Exception as exc:
            raise ExerciseError(f"exercise '{name}': your function raised {type(exc).__name__}: "
                                f"{exc} ({case})") from exc
        try:
            got = out.detach().cpu().numpy() if hasattr(out, "detach") else np.asarray(out, dtype=np.float32)
        except Exception as exc:
            raise ExerciseError(f"exercise '{name}': got {type(out).__name__}, expected an array (L, Da)") from exc
        if got.ndim == 2 and got.shape[0] == N * Ta and L < N * Ta:
            raise ExerciseError(f"exercise '{name}': {case}: got {N * Ta} actions, expected L={L}: the episode ended "
                                f"during the last chunk, stop after L actions")
        expect(got.shape == want.shape, name, f"{case}: got shape {got.shape}, expected {want.shape} = (L, Da): "
               f"Ta actions from each chunk, L in all")
        if not np.allclose(got, want):
            bad = int(np.flatnonzero(~np.isclose(got, want).all(1))[0])
            hint = _hint(chunks, To, Ta, L, got)
            raise ExerciseError(f"exercise '{name}': {case}: action {bad} (chunk {bad // Ta}, position {bad % Ta} of "
                                f"its executed slice) differs" + (f": {hint}" if hint else
                                f"; it should be chunks[{bad // Ta}][To-1+{bad % Ta}]"))
    return passed(f"{len(cases)} random chunk stacks, executed actions identical")
