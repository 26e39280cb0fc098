"""The MLP denoiser behind the same call, σ in raw observation units, and the paper preset."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from sime import DiffusionPolicy, ExplorationSampler
from sime.diffusion import MLPDenoiser, TrainConfig, WindowDataset, train
from sime.diffusion.train import snapshot_path
from sime.protocol import DIFFERENCES, RELEASED_CODE, merge, paper_config
from sime.rollout import Exploration, exploring
from sime.toy import nearest_mode, toy_obs, two_mode_episodes

MLP_TOY = dict(
    obs_dim=2,
    action_dim=2,
    horizon=8,
    n_obs_steps=1,
    n_action_steps=8,
    denoiser="mlp",
    mlp_width=256,
    mlp_depth=2,
    step_embed_dim=32,
)


@pytest.fixture(scope="module")
def mlp_policy(tmp_path_factory):
    torch.manual_seed(0)
    data = WindowDataset(two_mode_episodes(400, seed=0), n_obs_steps=1, horizon=8)
    ckpt = tmp_path_factory.mktemp("mlp") / "policy.pt"
    config = TrainConfig(iterations=800, batch_size=256, lr=1e-3, warmup=50, checkpoint_every=400)
    return train(DiffusionPolicy(**MLP_TOY), data, config, ckpt, progress=False, snapshots=(400,)), ckpt


def sample(policy, o, n=200, seed=0):
    return policy.predict_action(torch.from_numpy(toy_obs(o, n)), generator=torch.Generator().manual_seed(seed)).numpy()


def test_mlp_denoiser_learns_both_modes_of_the_toy(mlp_policy):
    policy, _ = mlp_policy
    assert isinstance(policy.model, MLPDenoiser)
    mode, dist = nearest_mode(sample(policy, 0.0))
    # the modes are 1.4 apart; the MLP lands less tightly on them than the U-Net does
    assert (dist < 0.3).mean() > 0.85, "samples fall between the modes"
    assert 0.15 < mode.mean() < 0.85, f"one mode collapsed: share of mode B = {mode.mean():.2f}"
    for o, expected in ((-0.9, 0), (0.9, 1)):
        mode, _ = nearest_mode(sample(policy, o))
        assert (mode == expected).mean() > 0.9


def test_exploration_sampler_wraps_the_mlp_unchanged(mlp_policy):
    policy, _ = mlp_policy
    plain = sample(policy, -0.8, n=8)
    policy.model = ExplorationSampler(
        policy.model, noise_scale=1.5, schedule="constant", generator=torch.Generator().manual_seed(0)
    )
    try:
        explored = sample(policy, -0.8, n=8)
        assert policy.model.state_dict().keys() == policy.model.denoiser.state_dict().keys()
    finally:
        policy.model = policy.model.denoiser
    assert not np.allclose(plain, explored)


def test_training_keeps_snapshots_at_the_asked_steps(mlp_policy):
    _, ckpt = mlp_policy
    snap = snapshot_path(ckpt, 400)
    assert snap.name == "policy_step400.pt" and torch.load(snap, weights_only=False)["step"] == 400


def test_mlp_validates_its_shapes():
    model = MLPDenoiser(action_dim=2, horizon=8, global_cond_dim=3, width=16, depth=1)
    with pytest.raises(ValueError, match=r"\(batch, 8, 2\)"):
        model(torch.zeros(1, 4, 2), 0, global_cond=torch.zeros(1, 3))
    with pytest.raises(ValueError, match="global_cond must have shape"):
        model(torch.zeros(1, 8, 2), 0, global_cond=torch.zeros(1, 4))
    with pytest.raises(ValueError, match="denoiser must be"):
        DiffusionPolicy(obs_dim=2, action_dim=2, denoiser="transformer")


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**16),
    n_obs_steps=st.integers(1, 3),
    sigma=st.floats(1e-3, 1.0),
    span=st.floats(1e-2, 10.0),
)
def test_raw_sigma_equals_noise_added_to_raw_observations(seed, n_obs_steps, sigma, span):
    """σ converted by the normalizer perturbs z exactly as σ on the raw observations would."""
    gen = torch.Generator().manual_seed(seed)
    obs_dim = 3
    policy = DiffusionPolicy(obs_dim=obs_dim, action_dim=2, horizon=8, n_obs_steps=n_obs_steps, n_action_steps=4, down_dims=(16,))
    data = torch.randn(50, obs_dim, generator=gen, dtype=torch.float64).float() * torch.tensor([span, 1.0, 0.01])
    data[:, 2] = 5.0  # a constant dimension: the normalizer's scale is 1 there
    policy.fit_normalizers(data, torch.randn(50, 2, generator=gen))
    obs = torch.randn(4, n_obs_steps, obs_dim, generator=gen)
    noise = torch.randn(4, n_obs_steps, obs_dim, generator=gen)
    expected = policy.encode(obs + sigma * noise)
    got = policy.encode(obs) + policy.raw_noise_scale(sigma) * noise.flatten(1)
    assert torch.allclose(got, expected, atol=1e-4 * max(1.0, 2 * sigma / 0.01))
    assert policy.raw_noise_scale(sigma).shape == (n_obs_steps * obs_dim,)


def test_raw_units_reach_the_sampler_and_bad_units_are_named():
    policy = DiffusionPolicy(obs_dim=2, action_dim=2, horizon=8, n_obs_steps=2, n_action_steps=4, down_dims=(16,))
    policy.fit_normalizers(torch.tensor([[0.0, 0.0], [0.5, 4.0]]), torch.randn(10, 2))
    with exploring(policy, Exploration("modal", 0.01, noise_units="raw"), torch.Generator()):
        assert torch.allclose(policy.model.noise_scale, torch.tensor([0.04, 0.005, 0.04, 0.005]))
    with pytest.raises(ValueError, match="noise_units"):
        Exploration("modal", 0.01, noise_units="metres")
    with pytest.raises(ValueError, match=r"\(2,\) tensor"):
        policy.raw_noise_scale(torch.ones(3))


def test_paper_preset_matches_the_released_code_and_merges_overrides():
    config = paper_config("Can", {"train": {"iterations": 10}, "policy": {"denoiser": "mlp"}})
    assert (config.demos, config.collect_states, config.collect_attempts, config.max_episode_steps) == (20, 100, 5, 400)
    assert config.policy == {"n_obs_steps": 1, "horizon": 20, "n_action_steps": 20, "denoiser": "mlp"}
    assert config.train.iterations == 10 and config.train.lr == 3e-4 and config.train.warmup == 2000
    assert config.train.betas == (0.95, 0.999)
    assert config.exploration == Exploration("modal", 0.01, "annealed", noise_units="raw")
    assert paper_config("reach-wall-v3").max_episode_steps == 500
    assert set(DIFFERENCES) <= set(RELEASED_CODE) | {"denoiser"}
    assert merge({"a": {"b": 1, "c": 2}}, {"a": {"c": 3}, "d": 4}) == {"a": {"b": 1, "c": 3}, "d": 4}
