"""fdp_lite.analysis (component similarity, router traces) and the checks of notebooks 07 and 08."""
import numpy as np
import pytest
import torch

from fdp_lite import analysis
from fdp_lite.adapt import upcycle
from fdp_lite.envs import OBS_DIM, PHASES
from fdp_lite.exercises import upcycling as ex
from fdp_lite.exercises.solutions import upcycling as solutions_upcycling
from fdp_lite.policies import PolicyConfig, make_policy

CFG = PolicyConfig(obs_dim=OBS_DIM, action_dim=7, width=16, depth=1, step_dim=8, router_hidden=16, num_components=3,
                   prediction="sample")


def fdp(cfg=CFG, seed=0):
    torch.manual_seed(seed)
    policy = make_policy("fdp", cfg).eval()
    with torch.no_grad():
        for p in policy.router.parameters():
            p.add_(torch.randn_like(p))
    return policy


def test_similarity_is_one_for_a_copy_and_symmetric():
    policy = upcycle(fdp(), source=1)  # component 3 is an exact copy of component 1
    obs = torch.randn(6, 2, OBS_DIM)
    sims, steps = analysis.component_similarity(policy, obs)
    assert sims.shape == (policy.config.num_inference_steps, 4, 4) and steps == list(policy.schedule.timesteps(10))
    assert np.allclose(sims, sims.transpose(0, 2, 1), atol=1e-5)
    assert np.allclose(sims[:, range(4), range(4)], 1, atol=1e-5)
    assert np.allclose(sims[:, 1, 3], 1, atol=1e-5) and not np.allclose(sims[-1, 0, 2], 1, atol=1e-3)


def test_router_trace_follows_the_expert_episode():
    policy = fdp()
    trace = analysis.router_trace(policy, "reach", seed=3)
    w = trace["weights"]
    assert trace["success"] and w.shape == (len(trace["phases"]), 3) and np.allclose(w.sum(1), 1, atol=1e-5)
    assert trace["obs"].shape == (len(w), 2, OBS_DIM) and np.array_equal(trace["obs"][0, 0], trace["obs"][0, 1])
    ent = analysis.phase_entropy(trace)
    assert set(ent) <= set(PHASES) and all(0 <= v <= np.log(3) + 1e-9 for v in ent.values())
    assert np.isclose(analysis.entropy(np.full(5, 0.2)), np.log(5)) and analysis.entropy([1.0, 0.0]) < 1e-9


def test_router_trace_follows_a_metaworld_expert_too():
    import dataclasses

    from fdp_lite.envs.metaworld_suite import ACTION_DIM as MW_ACTION
    from fdp_lite.envs.metaworld_suite import OBS_DIM as MW_OBS

    policy = fdp(dataclasses.replace(CFG, obs_dim=MW_OBS, action_dim=MW_ACTION, action_space="delta"))
    trace = analysis.router_trace(policy, "drawer-open", seed=3)
    assert trace["success"] and trace["weights"].shape == (len(trace["phases"]), 3)
    assert trace["obs"].shape == (len(trace["phases"]), 2, MW_OBS)


def test_upcycle_router_check_accepts_the_reference_and_names_each_mistake():
    assert ex.check_upcycle_router.strict_check(solutions_upcycling.upcycle_router)
    for kind, words in (("no split", "count twice"), ("copy only", "lowered only the copy"),
                        ("no divisor", "divisor * log 2"), ("halved", "raw")):
        with pytest.raises(ex.ExerciseError, match="Hint") as err:
            ex.check_upcycle_router.strict_check(lambda w, b, s, d, kind=kind: ex._router_variant(w, b, s, d, kind))
        assert words in str(err.value), (kind, str(err.value))
    with pytest.raises(ex.ExerciseError, match=r"expected \(3, 8\) and \(3,\)"):
        ex.check_upcycle_router.strict_check(lambda w, b, s, d: (w, b))

    def dead_copy(w, b, s, d):  # the function is preserved, but the copy never gets weight (nor a gradient)
        return torch.cat([w, w[s:s + 1]]), torch.cat([b, torch.tensor([-1e9])])
    with pytest.raises(ex.ExerciseError, match="must share the source's weight .* no gradient"):
        ex.check_upcycle_router.strict_check(dead_copy)


def test_retention_term_check_accepts_the_reference_and_names_each_mistake():
    assert ex.check_retention_term.strict_check(solutions_upcycling.retention_term)
    for kind, words in (("sum", "the mean over the B"), ("reversed", "other way round"), ("sign", "minus"),
                        ("renormalised", "renormalised")):
        with pytest.raises(ex.ExerciseError, match="Hint") as err:
            ex.check_retention_term.strict_check(lambda w, p, kind=kind: ex._retention_variant(w, p, kind))
        assert words in str(err.value), (kind, str(err.value))
    with pytest.raises(ex.ExerciseError, match=r"expected a scalar tensor"):
        ex.check_retention_term.strict_check(lambda w, p: -(p * torch.log(w[:, :p.shape[1]])).sum(-1))


def test_predict_most_hurt_check():
    assert ex.check_predict_most_hurt.strict_check(solutions_upcycling.predict_most_hurt)
    least = lambda w: [list(w)[j] for j in np.stack(list(w.values())).argmin(0)]  # noqa: E731
    with pytest.raises(ex.ExerciseError, match="least"):
        ex.check_predict_most_hurt.strict_check(least)
    with pytest.raises(ex.ExerciseError, match="expected a list of"):
        ex.check_predict_most_hurt.strict_check(lambda w: "cube-red")


def test_mutual_information_of_the_top_component_and_the_phase():
    phases = ["approach"] * 4 + ["grasp"] * 4
    named = analysis.mutual_information([0] * 4 + [2] * 4, phases)  # the top component names the phase
    assert named["nats"] == pytest.approx(np.log(2)) and named["fraction"] == pytest.approx(1.0)
    blind = analysis.mutual_information([0, 1] * 4, phases)  # the same split in both phases: nothing
    assert blind["nats"] == pytest.approx(0.0, abs=1e-12) and blind["steps"] == 8
    partial = analysis.mutual_information([0, 0, 0, 1, 1, 1, 1, 0], phases)
    assert 0 < partial["fraction"] < 1
    with pytest.raises(ValueError, match=r"top, phases: got shapes \(3,\) and \(8,\)"):
        analysis.mutual_information([0, 1, 2], phases)


def test_matched_similarity_finds_the_components_of_another_seed():
    a = np.random.default_rng(0).random((4, 12))
    b = a[[2, 0, 3, 1]] + 0.01 * np.random.default_rng(1).random((4, 12))  # the same roles, shuffled
    r = analysis.matched_similarity(a, b)
    assert r["permutation"] == [1, 3, 0, 2] and r["matched"] > 0.99 and r["chance"] < 0.5
    other = analysis.matched_similarity(a, np.random.default_rng(2).random((4, 12)))
    assert other["matched"] < r["matched"] and other["matched"] >= other["chance"]
    with pytest.raises(ValueError, match=r"a, b: got shapes \(4, 12\) and \(3, 12\)"):
        analysis.matched_similarity(a, a[:3])
