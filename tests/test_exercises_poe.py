"""Notebook 02's ula_step check (fdp_lite.exercises.poe): it accepts the reference and a rewritten
answer, and rejects typical wrong answers with the hint that names the mistake."""
import math

import pytest
import torch

from fdp_lite.exercises import ExerciseError
from fdp_lite.exercises import poe as ex_poe
from fdp_lite.exercises.solutions import poe as sol_poe


def _score(x, eps_fn, t, schedule):
    return -eps_fn(x, t) / (1 - schedule.alphas_cumprod[t]).sqrt()


def test_ula_step_accepts_the_reference_and_a_rewritten_one():
    assert "match toy2d.ula_step" in ex_poe.check_ula_step.strict_check(sol_poe.ula_step)

    def mine(x, eps_fn, t, schedule, eta, z):  # the same step, written another way
        sigma2 = 1 - float(schedule.alphas_cumprod[t])
        return x - eta * eps_fn(x, t) / math.sqrt(sigma2) + (2 * eta) ** 0.5 * z

    ex_poe.check_ula_step.strict_check(mine)


@pytest.mark.parametrize("wrong, hint", [
    (lambda x, f, t, s, eta, z: x - eta * _score(x, f, t, s) + math.sqrt(2 * eta) * z, "with a minus sign"),
    (lambda x, f, t, s, eta, z: x + eta * _score(x, f, t, s) + math.sqrt(eta) * z, r"not √η z"),
    (lambda x, f, t, s, eta, z: x - eta * f(x, t) + math.sqrt(2 * eta) * z, r"forgot the 1/√\(1−ᾱ_t\) factor"),
    (lambda x, f, t, s, eta, z: x + eta * _score(x, f, t, s) + eta * z, r"not η z"),
    (lambda x, f, t, s, eta, z: x + eta * _score(x, f, t, s), "add the noise term"),
    (lambda x, f, t, s, eta, z: x + eta * _score(x, f, t, s) + math.sqrt(2 * eta) * torch.randn_like(x),
     "use the noise z you are given"),
    (lambda x, f, t, s, eta, z: x.add_(eta * _score(x, f, t, s) + math.sqrt(2 * eta) * z), "in place"),
])
def test_ula_step_rejects_wrong_answers_with_a_hint(wrong, hint):
    with pytest.raises(ExerciseError, match=hint):
        ex_poe.check_ula_step.strict_check(wrong)


# ------------------------------------------------------------------ 03: masked_compose
