"""The training loop's resume (fdp_lite.train.fit's state_file): a run cut off goes on from its last
saved state and ends with the weights of a run never cut off, bit for bit."""
import pytest
import torch

from fdp_lite.pipeline import train_policy
from fdp_lite.policies import PolicyConfig, make_policy
from fdp_lite.train import fit

CFG = PolicyConfig(obs_dim=3, action_dim=2, n_obs_steps=1, horizon=4, n_action_steps=2, width=32, depth=2,
                   num_train_steps=20, num_components=2)


def batches(g):
    obs = torch.randn(8, 1, 3, generator=g)
    return {"obs": obs, "action": obs[:, :, :2].repeat(1, 4, 1) + 0.1 * torch.randn(8, 4, 2, generator=g)}


class Cut(Exception):
    pass


def cut_at(step):
    def callback(done, result):
        if done == step:
            raise Cut
    return callback


@pytest.mark.parametrize("mode", ["fp32", "fused"])
def test_a_run_cut_off_and_resumed_ends_with_the_uninterrupted_weights(tmp_path, mode):
    def run(**kw):
        torch.manual_seed(0)
        return fit(make_policy("fdp", CFG), batches, 30, progress=False, seed=3, mode=mode, **kw)

    whole = run()
    state = tmp_path / "run.train-state.pt"
    with pytest.raises(Cut):  # saved after every step (save_every=0), cut in step 17 (16 saved)
        run(state_file=state, save_every=0, callback=cut_at(17), callback_every=1)
    assert state.exists()
    calls = []
    resumed = run(state_file=state, save_every=0, callback=lambda step, r: calls.append(step), callback_every=1)
    assert calls == list(range(17, 31))  # step 17 (cut before its state was saved) to 30: it went on
    assert not state.exists()  # removed when the run ended
    assert resumed.losses == whole.losses
    for a, b in [*zip(whole.model.state_dict().values(), resumed.model.state_dict().values()),
                 *zip(whole.ema.state_dict().values(), resumed.ema.state_dict().values())]:
        assert torch.equal(a, b)


def test_a_state_of_another_run_is_not_resumed(tmp_path, recwarn):
    state = tmp_path / "run.train-state.pt"
    with pytest.raises(Cut):
        fit(make_policy("dp", CFG), batches, 30, progress=False, state_file=state, save_every=0,
            callback=cut_at(5), callback_every=1, state_key={"lr": 1e-3})
    other = fit(make_policy("dp", CFG), batches, 30, progress=False, state_file=state, save_every=0,
                state_key={"lr": 1e-4})
    assert len(other.losses) == 30 and "training state of another run; starting from step 0" in str(recwarn[0].message)


def test_train_policy_resumes_with_its_validation_log(tmp_path, monkeypatch, capsys):
    """The command's path: a `train` cut off resumes from `<out>.train-state.pt` with the weights, losses
    and validation measurements of an uninterrupted run."""
    import fdp_lite.train

    whole = train_policy("reach", "dp", "fast", out=tmp_path / "whole.pt", progress=False)
    real_fit = fdp_lite.train.fit

    def cut_fit(model, batch_fn, *a, **kw):  # the state saved after every step; cut as step 13 begins
        calls = []

        def cut_batches(g):
            calls.append(1)
            if len(calls) == 13:
                raise Cut
            return batch_fn(g)
        return real_fit(model, cut_batches, *a, **{**kw, "save_every": 0})

    monkeypatch.setattr("fdp_lite.pipeline.fit", cut_fit)
    with pytest.raises(Cut):
        train_policy("reach", "dp", "fast", out=tmp_path / "cut.pt", progress=False)
    assert (tmp_path / "cut.pt.train-state.pt").exists()
    monkeypatch.setattr("fdp_lite.pipeline.fit", real_fit)
    resumed = train_policy("reach", "dp", "fast", out=tmp_path / "cut.pt", progress=False)
    assert "resuming from step 12 of 20" in capsys.readouterr().out
    assert resumed["loss"] == whole["loss"]
    assert [v["mse"] for v in resumed["val_mse"]] == [v["mse"] for v in whole["val_mse"]]
    a, b = torch.load(tmp_path / "whole.pt", weights_only=False), torch.load(tmp_path / "cut.pt", weights_only=False)
    assert all(torch.equal(x, y) for x, y in zip(a["state_dict"].values(), b["state_dict"].values()))
