"""Notebook 03's masked_compose and fdp_loss checks (fdp_lite.exercises.fdp): each accepts its reference
answer and rejects typical wrong answers with the hint that names the mistake."""

import pytest
import torch

from fdp_lite.exercises import ExerciseError
from fdp_lite.exercises import fdp as ex_fdp
from fdp_lite.exercises.solutions import fdp as sol_fdp


def _compose(w, eps):
    return torch.einsum("bk,kb...->b...", w, eps)


def test_masked_compose_accepts_the_reference_and_renormalising_after_the_softmax():
    assert "agree with eps_fn(cond, mask=mask)" in ex_fdp.check_masked_compose.strict_check(sol_fdp.masked_compose)

    def renormalised(eps, logits, mask):  # zero, then divide by the sum: the same weights
        w = torch.softmax(logits, -1) * mask
        return _compose(w / w.sum(-1, keepdim=True), eps)

    ex_fdp.check_masked_compose.strict_check(renormalised)


@pytest.mark.parametrize("wrong, hint", [
    (lambda e, z, m: _compose(torch.softmax(z, -1) * m, e), "after the softmax"),
    (lambda e, z, m: _compose(torch.softmax(z.masked_fill(m, float("-inf")), -1), e), "inverted|NaN"),
    (lambda e, z, m: _compose(torch.softmax(z * m, -1), e), "does not switch a component off"),
    (lambda e, z, m: _compose(torch.softmax(z.masked_fill(~m, float("-inf")), 0), e), "not over the batch"),
    (lambda e, z, m: _compose(torch.softmax(z.masked_fill(~m[:, None], float("-inf")), -1), e),
     "lines up with the last dim of logits"),
    (lambda e, z, m: _compose(torch.softmax(z, -1), e), "the mask was ignored"),
])
def test_masked_compose_rejects_wrong_answers_with_a_hint(wrong, hint):
    with pytest.raises(ExerciseError, match=hint):
        ex_fdp.check_masked_compose.strict_check(wrong)


def test_masked_compose_inverted_mask_is_named_when_the_result_is_finite():
    inverted = lambda e, z, m: _compose(torch.softmax(z.masked_fill(m, float("-inf")), -1), e)
    with pytest.raises(ExerciseError, match="the mask is inverted"):
        ex_fdp.check_masked_compose.strict_check(inverted)


# ------------------------------------------------------------------ 03: fdp_loss
def _loss(policy, obs, action, noise, t, *, detach=True, weights=True, target="noise", scale_x0=True,
          reduce="mean", no_grad_router=False, normalize=True, detach_all=False):
    """Algorithm 1's loss, right by default; each keyword makes one typical mistake."""
    x0 = policy.normalizer.normalize(action, "action") if normalize else action
    cond = policy.features(obs).detach() if detach_all else policy.features(obs)
    ab = policy.schedule.alphas_cumprod[t].view(-1, 1, 1)
    x_t = (ab.sqrt() if scale_x0 else 1.0) * x0 + (1 - ab).sqrt() * noise
    if no_grad_router:
        with torch.no_grad():
            w = policy.router(cond)
    else:
        w = policy.router(cond.detach() if detach else cond)
    eps_i = policy.component_eps(x_t, t, cond)
    eps = _compose(w, eps_i) if weights else eps_i.sum(0)
    err = (eps - (noise if target == "noise" else x0)) ** 2
    return err.mean() if reduce == "mean" else err.sum()


def test_fdp_loss_accepts_the_reference_and_the_library_pieces():
    assert "every parameter's gradient" in ex_fdp.check_fdp_loss.strict_check(sol_fdp.fdp_loss)
    ex_fdp.check_fdp_loss.strict_check(_loss)

    def with_library_pieces(policy, obs, action, noise, t):  # q_sample and eps_fn are the library's too
        x0 = policy.normalizer.normalize(action, "action")
        cond = policy.features(obs)
        return torch.nn.functional.mse_loss(policy.eps_fn(cond)(policy.schedule.q_sample(x0, t, noise), t), noise)

    ex_fdp.check_fdp_loss.strict_check(with_library_pieces)


@pytest.mark.parametrize("mistake, hint", [
    (dict(detach=False), r"must see cond.detach\(\)"),
    (dict(weights=False), "with no weights"),
    (dict(reduce="sum"), "do not sum it"),
    (dict(target="x0"), "not with the clean action"),
    (dict(scale_x0=False), "scaled by √ᾱ_t"),
    (dict(no_grad_router=True), "the router got no gradient"),
    (dict(normalize=False), "normalizer.normalize"),
    (dict(detach_all=True), "encoder got no gradient at all: you detached the features for every use"),
])
def test_fdp_loss_rejects_wrong_answers_with_a_hint(mistake, hint):
    with pytest.raises(ExerciseError, match=hint):
        ex_fdp.check_fdp_loss.strict_check(lambda *args: _loss(*args, **mistake))


def test_fdp_loss_without_a_gradient_is_named():
    def detached(*args):
        return _loss(*args).detach()

    with pytest.raises(ExerciseError, match="no gradient"):
        ex_fdp.check_fdp_loss.strict_check(detached)



def test_a_wrong_answer_in_a_notebook_prints_its_hint_and_the_reference_goes_on(capsys):
    wrong = lambda e, z, m: _compose(torch.softmax(z, -1) * m, e)
    assert ex_fdp.check_masked_compose(wrong) is sol_fdp.masked_compose
    assert "[wrong] exercise 'masked_compose'" in capsys.readouterr().out
