"""Training modes (fdp_lite.train.TRAIN_MODES): what "auto" picks, that every mode trains on the
same random draws as fp32, a compiler failure falls back with a warning, bad input is refused;
and the bench's loop-of-K FDP agrees with the batched one."""
from pathlib import Path

import pytest
import torch

from fdp_lite import bench, train
from fdp_lite.policies import PolicyConfig, make_policy
from fdp_lite.train import Trainer, auto_mode, fit, resolve_mode

CFG = PolicyConfig(obs_dim=5, action_dim=2, horizon=8, n_action_steps=4, width=32, depth=2, num_components=3)


def batch_fn(g):
    return {"obs": torch.randn(16, 2, 5, generator=g), "action": torch.rand(16, 8, 2, generator=g) * 2 - 1}


def run(mode, steps=6):
    torch.manual_seed(0)
    policy = make_policy("fdp", CFG)
    state = torch.get_rng_state()
    result = fit(policy, batch_fn, steps, progress=False, mode=mode)
    assert torch.equal(state, torch.get_rng_state())  # torch's global random state untouched
    return result


def test_auto_mode_follows_the_cpu_and_the_run_length(monkeypatch):
    monkeypatch.setattr(train, "cpu_has_bf16", lambda: True)
    monkeypatch.setattr(train, "can_compile", lambda: True)
    assert auto_mode(train.COMPILE_MIN_STEPS) == "compile-bf16"
    assert auto_mode(train.COMPILE_MIN_STEPS - 1) == "bf16"  # too short to pay for compiling
    monkeypatch.setattr(train, "can_compile", lambda: False)
    assert auto_mode(10**6) == "bf16"
    monkeypatch.setattr(train, "cpu_has_bf16", lambda: False)  # bf16 would be emulated: slower
    assert auto_mode(10**6) == "fused"
    assert auto_mode(10**6, device="cuda:0") == "fp32"
    assert resolve_mode("fp32", 5) == "fp32"


@pytest.mark.parametrize("mode", ["fused", "bf16"])
def test_every_mode_trains_on_the_same_draws_as_fp32(mode):
    a, b = run("fp32"), run(mode)
    assert b.mode == mode and a.mode == "fp32"
    # the same batches, noise and noise levels: the losses agree to the precision of the step
    tol = 1e-5 if mode == "fused" else 2e-2
    assert all(abs(x - y) <= tol * max(1.0, abs(x)) for x, y in zip(a.losses, b.losses)), (a.losses, b.losses)
    assert a.losses[0] == pytest.approx(b.losses[0], rel=tol)


def test_a_compiler_that_fails_falls_back_to_bf16_with_a_warning(monkeypatch):
    def broken(fn):
        def call(*args, **kwargs):
            raise RuntimeError("no C++ compiler")
        return call
    monkeypatch.setattr(torch, "compile", broken)
    with pytest.warns(UserWarning, match="torch.compile failed .*no C\\+\\+ compiler.*'bf16' instead"):
        result = run("compile-bf16", steps=3)
    assert result.mode == "bf16" and len(result.losses) == 3


def test_bad_modes_are_refused():
    with pytest.raises(ValueError, match=r"mode: got 'fp16', expected one of fp32, fused, bf16, compile-bf16, auto"):
        Trainer(make_policy("dp", CFG), 10, mode="fp16")


def test_bench_loop_of_k_equals_the_batched_fdp():
    torch.manual_seed(0)
    fdp = make_policy("fdp", CFG.replace(prediction="sample")).eval()
    loop = bench.LoopFDP(fdp).eval()
    obs = torch.randn(3, 2, 5)
    a = fdp.sample(obs, generator=torch.Generator().manual_seed(1))
    b = loop.sample(obs, generator=torch.Generator().manual_seed(1))
    assert torch.allclose(a, b, atol=1e-5)
    batch = batch_fn(torch.Generator().manual_seed(2))
    la = fdp.compute_loss(batch, generator=torch.Generator().manual_seed(3))
    lb = loop.compute_loss(batch, generator=torch.Generator().manual_seed(3))
    assert torch.allclose(la, lb, atol=1e-5)
    profile = bench.chunk_profile(fdp, chunks=2, top=3)
    assert len(profile["top"]) == 3 and profile["operators_ms_per_chunk"] > 0


def test_the_command_line_offers_the_library_modes():
    from fdp_lite import cli

    assert cli.TRAIN_MODES == train.TRAIN_MODES


@pytest.mark.parametrize("mode", ["fp32", "bf16"])
def test_an_error_of_the_first_step_is_raised_as_it_is_when_nothing_compiles(mode, recwarn):
    bad = lambda g: {"obs": torch.randn(4, 2, 6, generator=g), "action": torch.zeros(4, 8, 2)}  # noqa: E731
    with pytest.raises(ValueError, match=r"batch\['obs'\]: got shape \(4, 2, 6\)"):
        fit(make_policy("dp", CFG), bad, 3, progress=False, mode=mode)
    assert not [w for w in recwarn if "torch.compile failed" in str(w.message)]


def test_bench_times_one_adaptation_run_per_setting(tmp_path, monkeypatch):
    """bench --adapt: each row of the suite's own settings, the gated module with every component copied,
    and SDP's and MoDE's full_distill where they have no setting of their own (at the shared row), each
    adapted once from the committed seed-0 checkpoint, at that row's steps and lr."""
    from fdp_lite.envs import suite
    from fdp_lite.studies import adapt_bench

    calls = []

    def adapt(ckpt, strategy, budget, progress, settings, copy, old_demos, out):
        calls.append((Path(ckpt).name, strategy, copy, settings.steps, settings.lr, settings.demos))
        return {"steps": settings.steps, "lr": settings.lr, "train_seconds": float(len(calls))}

    monkeypatch.setenv("FDP_BUILD_DIR", str(tmp_path))
    monkeypatch.setattr(adapt_bench, "adapt_policy", adapt)
    for name, demos in (("metaworld", 10), ("arm", 100)):
        calls.clear()
        r = adapt_bench.adapt_training(name)
        own, shared = suite(name).adapt_own["course"], suite(name).adapt_budget["course"]
        longest = [k for k in ("sdp/full_distill", "mode/full_distill") if k not in own]
        assert list(r["rows"]) == [*own, "fdp/new_module_gated_all", *longest] and r["demos_per_task"] == demos
        for (row, setting), call in zip(own.items(), calls):
            assert call == (f"{row.split('/')[0]}_s0.pt", row.split("/")[1], "most_used", setting["steps"],
                            setting["lr"], demos)
        gated_all = calls[len(own)]
        assert gated_all[1:3] == ("new_module_gated", "all") and gated_all[3] == own["fdp/new_module_gated"]["steps"]
        assert [c[1:2] + c[3:5] for c in calls[len(own) + 1:]] == [
            ("full_distill", shared["steps"], shared["lr"])] * len(longest)
        assert r["max_train_seconds"] == len(calls)
    assert longest  # the arm's SDP and MoDE full_distill run at the shared row
