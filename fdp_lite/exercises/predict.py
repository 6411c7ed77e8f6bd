"""Predict, then measure: a learner writes down what they expect before a cell runs, and the cell
compares it with what the run measured.

    PREDICT = None   # one of the choices, before running the cell below
    ...
    predict.reveal("DDIM with 10 steps against DDPM with 100", PREDICT, ("better", "worse", "about the same"),
                   outcome, because="...")

A prediction is not graded (the outcome is a measurement of this run, which may differ at another
budget); `reveal` prints the guess beside the outcome and returns whether they agree.
"""


def reveal(question, guess, choices, outcome, because=""):
    """Print `guess` (one of `choices`; None: no prediction made) beside the run's `outcome` (one of
    `choices`), with `because`, the measurement that decided it. Returns guess == outcome."""
    choices = tuple(choices)
    if outcome not in choices:
        raise ValueError(f"outcome: got {outcome!r}, expected one of {choices}")
    if guess is not None and guess not in choices:
        raise ValueError(f"prediction: got {guess!r}, expected None or one of {choices}")
    said = "no prediction written down" if guess is None else f"you predicted {guess!r}"
    mark = "[prediction]" if guess is None else "[as predicted]" if guess == outcome else "[not as predicted]"
    print(f"{mark} {question}: {said}; this run says {outcome!r}" + (f" ({because})" if because else "") + ".")
    return guess == outcome
