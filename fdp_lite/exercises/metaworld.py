"""Check for notebook 09: where a MetaWorld action chunk moves the hand.

    check_hand_path(hand_path, env=None)
        hand_path(hand (3,), chunk (H, 4), action_scale) -> (H, 3)

A MetaWorld action is a move of the hand (3 numbers in [-1, 1], anything outside is clipped) and
a gripper command; each step adds move * action_scale (1 cm) to the hand's target. The path a
chunk asks for is the running sum of those moves from where the hand is. The check compares the
learner's path with the reference on random chunks (some values outside [-1, 1]) and, when given,
with `env.hand_path` of a MetaWorld environment (fdp_lite.envs.metaworld_suite.MetaWorldEnv).
"""
import numpy as np

from ._check import ExerciseError, exercise, expect, passed
from .solutions import metaworld as solutions

TOL = 1e-6


def _variant(hand, chunk, scale, kind):
    moves = np.asarray(chunk, float)[:, :3]
    if kind == "no clip":
        return hand[None] + np.cumsum(moves * scale, axis=0)
    moves = np.clip(moves, -1, 1)
    if kind == "no sum":
        return hand[None] + moves * scale
    if kind == "no scale":
        return hand[None] + np.cumsum(moves, axis=0)
    if kind == "starts at the hand":
        return hand[None] + np.concatenate([np.zeros((1, 3)), np.cumsum(moves * scale, axis=0)[:-1]])
    raise ValueError(kind)


HINTS = {
    "no clip": "MetaWorld clips each action to [-1, 1] before it moves the hand: clip the moves first",
    "no sum": "each move adds to where the previous one left the target: take the running sum (np.cumsum) of the "
              "moves, not each move alone",
    "no scale": "an action of 1 moves the target by action_scale (1 cm), not by 1 m: multiply the moves by it",
    "starts at the hand": "row k is where the hand is *after* action k: the first row already includes the first "
                          "move",
}


@exercise('09', solutions.hand_path, '8 random chunks (H = 1..16, values in [-2, 2]) and a MetaWorld env')
def check_hand_path(fn, env=None, seed=0):
    """fn(hand, chunk, action_scale) -> (H, 3), against the reference (and env.hand_path) to 1e-6."""
    name = "hand_path"
    rng = np.random.default_rng(seed)
    cases = [(rng.uniform(-0.3, 0.8, 3), rng.uniform(-2, 2, (int(rng.integers(1, 17)), 4)), 0.01) for _ in range(8)]
    cases[0] = (cases[0][0], cases[0][1], 0.05)  # another scale, to see it is used
    if env is not None:
        cases.append((env.ee_pos().astype(float), rng.uniform(-2, 2, (16, 4)), env.action_scale))
    for j, (hand, chunk, scale) in enumerate(cases):
        what = f"chunk {j} ({len(chunk)} actions, action_scale {scale})"
        try:
            got = np.asarray(fn(hand.copy(), chunk.copy(), scale), float)
        except Exception as exc:
            raise ExerciseError(f"exercise '{name}': your function raised {type(exc).__name__}: {exc} for {what}") \
                from exc
        want = solutions.hand_path(hand, chunk, scale)
        if env is not None and j == len(cases) - 1:
            want = env.hand_path(chunk)
        expect(got.shape == want.shape, name,
               f"for {what}: got shape {got.shape}, expected {want.shape}: one point (x, y, z) per action (the "
               f"gripper command does not move the hand)")
        if np.abs(got - want).max() > TOL:
            hint = next((h for kind, h in HINTS.items() if np.allclose(_variant(hand, chunk, scale, kind), got)),
                        "row k = hand + the sum of the clipped, scaled moves of actions 0..k")
            raise ExerciseError(f"exercise '{name}': for {what}: got a path {np.abs(got - want).max():.3g} m from the "
                                f"expected one. Hint: {hint}.")
    return passed(f"{len(cases)} chunks" + (" (one against env.hand_path)" if env is not None else "")
                  + f" agree to {TOL} m")
