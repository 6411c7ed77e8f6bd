"""The new exercise checks of notebooks 02 and 03 (ula_step, masked_compose, fdp_loss): each accepts its
reference answer, rejects typical wrong answers with the hint that names the mistake, and reports a
stub as not attempted (the notebook then goes on with the reference)."""
import math

import pytest
import torch

from fdp_lite.exercises import ExerciseError
from fdp_lite.exercises import fdp as ex_fdp
from fdp_lite.exercises import poe as ex_poe
from fdp_lite.exercises.solutions import fdp as sol_fdp
from fdp_lite.exercises.solutions import poe as sol_poe


# ------------------------------------------------------------------ 02: ula_step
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
          reduce="mean", no_grad_router=False, normalize=True):
    """Algorithm 1's loss, right by default; each keyword makes one typical mistake."""
    x0 = policy.normalizer.normalize(action, "action") if normalize else action
    cond = policy.features(obs)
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
])
def test_fdp_loss_rejects_wrong_answers_with_a_hint(mistake, hint):
    with pytest.raises(ExerciseError, match=hint):
        ex_fdp.check_fdp_loss.strict_check(lambda *args: _loss(*args, **mistake))


def test_fdp_loss_without_a_gradient_is_named():
    def detached(*args):
        return _loss(*args).detach()

    with pytest.raises(ExerciseError, match="no gradient"):
        ex_fdp.check_fdp_loss.strict_check(detached)


# ------------------------------------------------------------------ stubs: not attempted, the notebook goes on
@pytest.mark.parametrize("check, stub_source", [
    (ex_poe.check_ula_step, "def ula_step(x, eps_fn, t, schedule, eta, z):\n    raise NotImplementedError\n"),
    (ex_fdp.check_masked_compose,
     "def masked_compose(component_eps, logits, mask):\n    raise NotImplementedError  # YOUR CODE HERE\n"),
    (ex_fdp.check_fdp_loss,
     'def fdp_loss(policy, obs, action, noise, t):\n    """doc"""\n    raise NotImplementedError\n'),
])
def test_a_stub_is_not_attempted_and_the_reference_goes_on(check, stub_source, tmp_path, monkeypatch, capsys):
    path = tmp_path / "stub.py"
    path.write_text(stub_source)
    namespace = {}
    exec(compile(stub_source, str(path), "exec"), namespace)   # inspect.getsource needs a file
    monkeypatch.setenv("FDP_GRADE_FILE", str(tmp_path / "grade.jsonl"))
    stub = next(v for k, v in namespace.items() if callable(v) and not k.startswith("__"))
    assert check(stub) is check.solution
    out = capsys.readouterr().out
    assert f"[not attempted yet] exercise '{check.name}'" in out
    assert '"status": "not attempted"' in (tmp_path / "grade.jsonl").read_text()


def test_a_wrong_answer_in_a_notebook_prints_its_hint_and_the_reference_goes_on(capsys):
    wrong = lambda e, z, m: _compose(torch.softmax(z, -1) * m, e)
    assert ex_fdp.check_masked_compose(wrong) is sol_fdp.masked_compose
    assert "[wrong] exercise 'masked_compose'" in capsys.readouterr().out


def test_the_new_exercises_are_registered_with_their_notebooks():
    from fdp_lite.exercises._check import for_notebook
    assert [e.name for e in for_notebook("02")] == ["product_of_gaussians", "composed_eps", "ula_step"]
    assert [e.name for e in for_notebook("03")] == ["compose_eps", "affine_weights", "masked_compose", "fdp_loss"]
