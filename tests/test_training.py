import shutil

import numpy as np
import pytest
import torch
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from strategies import episodes

from sime import DiffusionPolicy, Episode
from sime.diffusion import TrainConfig, WindowDataset, load_policy, train
from sime.diffusion.agent import PolicyAgent
from sime.toy import two_mode_episodes

SMALL = dict(obs_dim=2, action_dim=2, horizon=8, n_obs_steps=2, n_action_steps=4, down_dims=(16,), step_embed_dim=16)


def test_windows_pad_edges_and_mask_the_padding():
    obs = np.arange(5, dtype=np.float32)[:, None]
    ep = Episode({"o": obs}, np.arange(5, dtype=np.float32)[:, None] * 10, weights=[1, 2, 0, 4, 5])
    data = WindowDataset([ep], n_obs_steps=2, horizon=4)
    assert len(data) == 4  # the window at step 2 has weight 0
    first = 0
    assert data.obs[first, :, 0].tolist() == [0, 0]  # history before the start repeats step 0
    assert data.actions[first, :, 0].tolist() == [0, 0, 10, 20]
    assert data.action_mask[first].tolist() == [0, 1, 1, 1]
    last = -1
    assert data.obs[last, :, 0].tolist() == [3, 4]
    assert data.actions[last, :, 0].tolist() == [30, 40, 40, 40]
    assert data.action_mask[last].tolist() == [1, 1, 0, 0]
    assert data.weights.tolist() == [1, 2, 4, 5]
    with pytest.raises(ValueError, match="weight 0"):
        WindowDataset([ep.replace(weights=np.zeros(5))], 2, 4)


@settings(max_examples=40, deadline=None)
@given(eps=st.lists(episodes(), min_size=2, max_size=6), split=st.integers(1, 5), share=st.floats(0.01, 0.99))
def test_a_share_draw_gives_the_group_its_share_and_is_uniform_within_each_part(eps, split, share):
    assume(any((ep.step_weights() > 0).any() for ep in eps))  # else WindowDataset refuses, as it should
    data = WindowDataset(eps, n_obs_steps=1, horizon=2)
    group = range(min(split, len(eps) - 1))
    kept = [int((ep.step_weights() > 0).sum()) for ep in eps]
    assert data.episode_index.tolist() == [i for i, n in enumerate(kept) for _ in range(n)]
    inside = torch.isin(data.episode_index, torch.tensor(list(group)))
    if inside.all() or not inside.any():
        with pytest.raises(ValueError, match="must hold some of the dataset's windows"):
            data.draw_with_share(group, share)
        return
    draw = data.draw_with_share(group, share)
    assert torch.isclose(draw.sum(), torch.tensor(1.0, dtype=draw.dtype))
    assert torch.isclose(draw[inside].sum(), torch.tensor(share, dtype=draw.dtype))
    assert draw[inside].unique().numel() == 1 and draw[~inside].unique().numel() == 1


def test_training_batches_follow_the_draw_and_a_bad_draw_is_refused():
    data = WindowDataset(two_mode_episodes(6, seed=1), n_obs_steps=2, horizon=8)
    cfg = TrainConfig(iterations=40, batch_size=32, seed=0)
    drawn = []
    original = data.batch

    def records_its_windows(indices):
        drawn.append(indices)
        return original(indices)

    data.batch = records_its_windows
    train(DiffusionPolicy(**SMALL), data, cfg, progress=False, draw=data.draw_with_share([0], 0.5))
    from_first = (data.episode_index[torch.cat(drawn)] == 0).float().mean().item()
    assert (data.episode_index == 0).float().mean() < 0.25 and abs(from_first - 0.5) < 0.05  # 1,280 draws
    with pytest.raises(ValueError, match=rf"shape \({len(data)},\), got \(3,\)"):
        train(DiffusionPolicy(**SMALL), data, cfg, progress=False, draw=torch.ones(3))
    with pytest.raises(ValueError, match="not all zero"):
        train(DiffusionPolicy(**SMALL), data, cfg, progress=False, draw=torch.zeros(len(data)))


@pytest.mark.parametrize("older_checkpoint", [False, True])
def test_kill_and_resume_matches_an_uninterrupted_run(tmp_path, older_checkpoint):
    data = WindowDataset(two_mode_episodes(20, seed=1), n_obs_steps=2, horizon=8)
    cfg = TrainConfig(iterations=30, batch_size=16, seed=3, checkpoint_every=10)
    torch.manual_seed(0)
    reference = train(DiffusionPolicy(**SMALL), data, cfg, progress=False)

    class Interrupt(Exception):
        pass

    ckpt = tmp_path / "ckpt.pt"
    torch.manual_seed(0)
    policy = DiffusionPolicy(**SMALL)
    calls = {"n": 0}
    original = policy.compute_loss

    def dies_at_step_17(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 17:
            raise Interrupt
        return original(*args, **kwargs)

    policy.compute_loss = dies_at_step_17
    with pytest.raises(Interrupt):
        train(policy, data, cfg, ckpt, progress=False)
    payload = torch.load(ckpt, weights_only=False)
    assert payload["step"] == 10
    if older_checkpoint:  # written before the update was fused: it must resume fused all the same
        payload["optimizer"]["param_groups"][0]["fused"] = None
        torch.save(payload, ckpt)
    resumed = train(DiffusionPolicy(**SMALL), data, cfg, ckpt, progress=False)
    for k, v in reference.state_dict().items():
        assert torch.allclose(v, resumed.state_dict()[k], atol=1e-6), k
    assert torch.load(ckpt, weights_only=False)["optimizer"]["param_groups"][0]["fused"] is True


def test_weighted_loss_ignores_zero_weight_samples():
    policy = DiffusionPolicy(**SMALL)
    policy.fit_normalizers(torch.randn(50, 2), torch.randn(50, 2))
    obs, actions = torch.randn(4, 2, 2), torch.randn(4, 8, 2)
    weights = torch.tensor([1.0, 0.0, 1.0, 0.0])
    a = policy.compute_loss(obs, actions, weights, generator=torch.Generator().manual_seed(0))
    garbage = actions.clone()
    garbage[1] = garbage[3] = 100.0
    b = policy.compute_loss(obs, garbage, weights, generator=torch.Generator().manual_seed(0))
    assert torch.allclose(a, b)


def test_agent_calls_the_policy_once_per_chunk_for_all_envs():
    policy = DiffusionPolicy(**SMALL)
    policy.fit_normalizers(torch.randn(50, 2), torch.randn(50, 2))
    agent = PolicyAgent(policy, num_envs=3, generator=torch.Generator().manual_seed(0))
    obs = np.zeros((3, 2), np.float32)
    for _ in range(8):
        assert agent.act(obs).shape == (3, 2)
    assert agent.policy_calls == 2
    agent.reset(1)
    agent.act(obs)
    assert agent.policy_calls == 3
    with pytest.raises(ValueError, match="shape \\(3, 2\\)"):
        agent.act(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="obs_keys"):
        agent.act({"a": obs})


def test_bf16_training_learns_like_fp32_and_keeps_fp32_weights():
    data = WindowDataset(two_mode_episodes(40, seed=2), n_obs_steps=2, horizon=8)
    obs, actions, weights, mask = data.batch(torch.arange(64))
    losses = {}
    for precision in ("fp32", "bf16"):
        torch.manual_seed(0)
        policy = train(DiffusionPolicy(**SMALL), data, TrainConfig(iterations=150, lr=1e-3, precision=precision), progress=False)
        assert all(p.dtype == torch.float32 for p in policy.parameters())
        losses[precision] = policy.compute_loss(obs, actions, weights, mask, generator=torch.Generator().manual_seed(0)).item()
    untrained = DiffusionPolicy(**SMALL)
    untrained.fit_normalizers(data.all_observations, data.all_actions)
    start = untrained.compute_loss(obs, actions, weights, mask, generator=torch.Generator().manual_seed(0)).item()
    assert losses["bf16"] < 0.5 * start and losses["bf16"] < 1.5 * losses["fp32"], (start, losses)
    with pytest.raises(ValueError, match="'fp16'"):
        TrainConfig(precision="fp16")


def test_a_fine_tune_can_keep_the_normalizers_its_weights_learned_on():
    torch.manual_seed(0)
    start = train(
        DiffusionPolicy(**SMALL), WindowDataset(two_mode_episodes(8, seed=2), 2, 8), TrainConfig(iterations=2), progress=False
    )
    wider = WindowDataset(two_mode_episodes(8, seed=2) + two_mode_episodes(8, seed=1), 2, 8)  # a wider range
    buffers = {k: v.clone() for k, v in start.state_dict().items() if "normalizer" in k}
    for fit, moved in ((False, False), (True, True)):
        tuned = DiffusionPolicy(**SMALL)
        tuned.load_state_dict(start.state_dict())  # as ImproveRun starts a fine-tune
        after = train(tuned, wider, TrainConfig(iterations=2), progress=False, fit_normalizers=fit).state_dict()
        assert any(not torch.equal(after[k], v) for k, v in buffers.items()) == moved


def test_train_runs_on_the_device_it_is_given_and_refuses_one_it_lacks():
    data = WindowDataset(two_mode_episodes(4, seed=1), n_obs_steps=2, horizon=8)
    with pytest.raises(ValueError, match="device must name a torch device.*'gpu'"):
        TrainConfig(device="gpu")
    missing = "cuda:7" if torch.cuda.device_count() < 8 else None
    if missing:
        with pytest.raises(ValueError, match="train.device 'cuda:7' is not available"):
            train(DiffusionPolicy(**SMALL), data, TrainConfig(iterations=1, device=missing), progress=False)
    cfg = TrainConfig(iterations=3, batch_size=4, device="cpu")
    torch.manual_seed(0)
    ema = train(DiffusionPolicy(**SMALL), data, cfg, progress=False)
    assert next(ema.parameters()).device.type == "cpu"


@pytest.mark.skipif(not any(shutil.which(c) for c in ("c++", "g++", "clang++")), reason="inductor needs a C++ compiler")
def test_compiled_training_does_the_eager_arithmetic_and_writes_plain_checkpoints(tmp_path):
    data = WindowDataset(two_mode_episodes(20, seed=1), n_obs_steps=2, horizon=8)
    tiny = dict(SMALL, denoiser="mlp", mlp_width=32, mlp_depth=2)
    trained = {}
    for compiled in (False, True):
        torch.manual_seed(0)
        cfg = TrainConfig(iterations=20, batch_size=16, seed=3, compile=compiled)
        trained[compiled] = train(DiffusionPolicy(**tiny), data, cfg, tmp_path / f"{compiled}.pt", progress=False)
    eager, compiled = trained[False].state_dict(), trained[True].state_dict()
    assert list(compiled) == list(eager)
    assert all(torch.allclose(compiled[k], eager[k], atol=1e-5) for k in eager)
    assert load_policy(tmp_path / "True.pt").state_dict().keys() == eager.keys()
