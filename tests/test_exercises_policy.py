"""The notebook 05 exercise check: accepts the reference, rejects common mistakes with a hint."""
import numpy as np
import pytest

from fdp_lite.exercises import ExerciseError
from fdp_lite.exercises import policy as ex
from fdp_lite.exercises.solutions import policy as solutions_policy


def test_accepts_the_reference_and_a_hand_written_queue():
    assert ex.check_executed_actions.strict_check(solutions_policy.executed_actions)

    def queue(chunks, To, Ta, L):  # the loop a learner would write
        out = []
        for chunk in chunks:
            for a in chunk[To - 1:To - 1 + Ta]:
                if len(out) < L:
                    out.append(a)
        return np.array(out).reshape(L, chunks.shape[-1])

    assert ex.check_executed_actions.strict_check(queue)


def test_reference_on_a_small_case():
    chunks = np.arange(2 * 4 * 1, dtype=float).reshape(2, 4, 1)  # chunk 0: 0..3, chunk 1: 4..7
    np.testing.assert_array_equal(solutions_policy.executed_actions(chunks, 2, 2, 3)[:, 0], [1, 2, 5])


@pytest.mark.parametrize("wrong, hint", [
    (lambda c, To, Ta, L: c[:, :Ta].reshape(-1, c.shape[-1])[:L], "starts at To-1"),
    (lambda c, To, Ta, L: c[::-1, To - 1:To - 1 + Ta].reshape(-1, c.shape[-1])[:L], "reverse order"),
    (lambda c, To, Ta, L: c[:, To - 1:To - 1 + Ta].reshape(-1, c.shape[-1]), "stop after L"),
    (lambda c, To, Ta, L: c[:, To - 1:To - 1 + Ta].reshape(-1, c.shape[-1])[:L] + 1.0, "differs"),
])
def test_rejects_wrong_answers_with_a_hint(wrong, hint):
    with pytest.raises(ExerciseError, match=hint):
        ex.check_executed_actions.strict_check(wrong)


def test_reports_a_crash_as_an_exercise_error():
    def crash(chunks, To, Ta, L):
        raise RuntimeError("boom")

    with pytest.raises(ExerciseError, match="raised RuntimeError: boom"):
        ex.check_executed_actions.strict_check(crash)
