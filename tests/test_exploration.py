import pytest
import torch
from torch import nn

from sime import AnnealingSchedule, ExplorationSampler, add_action_noise, scales_by_slice


class Recorder(nn.Module):
    """A denoiser that records the conditioning it receives."""

    def __init__(self, dim=8):
        super().__init__()
        self.linear = nn.Linear(dim, 2)
        self.seen = []

    def forward(self, sample, timestep, local_cond=None, global_cond=None):
        self.seen.append(global_cond.detach().clone())
        return sample + self.linear(global_cond)[:, None, :]


class Positional(nn.Module):
    def forward(self, sample, cond, t):
        self.seen = cond.clone()
        return sample


class Renamed(nn.Module):
    def forward(self, x, timestep, obs_features=None):
        self.seen = obs_features.clone()
        return x


def gen(seed=0):
    return torch.Generator().manual_seed(seed)


@pytest.mark.parametrize("t", [0, 25, 50, 75, 99])
@pytest.mark.parametrize("schedule", ["annealed", "reversed", AnnealingSchedule(0.2, 0.6)])
def test_perturbation_std_matches_sigma_gamma(t, schedule):
    sigma, batch, dim = 0.3, 4000, 8
    model = ExplorationSampler(Recorder(dim), noise_scale=sigma, schedule=schedule, generator=gen())
    z = torch.randn(batch, dim, generator=gen(1))
    model(torch.zeros(batch, 16, 2), t, global_cond=z)
    delta = model.denoiser.seen[-1] - z
    expected = sigma * float(model.schedule(torch.tensor(t / 100)))
    # std estimate over 32000 draws: relative standard error ~0.4 %
    assert delta.std().item() == pytest.approx(expected, rel=0.03, abs=1e-7)
    assert delta.mean().abs().item() < 0.03 * sigma + 1e-7


def test_per_sample_timesteps_get_their_own_gamma():
    model = ExplorationSampler(Recorder(), noise_scale=1.0, generator=gen())
    z = torch.zeros(3, 8)
    model(torch.zeros(3, 16, 2), torch.tensor([100, 50, 0]), global_cond=z)
    delta = model.denoiser.seen[-1]
    assert delta[0].abs().max() == 0  # γ(1) = 0 on the default schedule
    assert delta[2].abs().max() > 0


@pytest.mark.parametrize("schedule", ["annealed", "reversed", "constant", lambda lam: torch.cos(lam)])
def test_int_timestep_equals_tensor_timestep(schedule):
    z = torch.randn(5, 8, generator=gen(1))
    by_int, by_tensor = (
        ExplorationSampler(Recorder(), noise_scale=0.7, schedule=schedule, generator=gen()).perturb(z, t)
        for t in (35, torch.tensor([35]))
    )
    torch.testing.assert_close(by_int, by_tensor)
    assert not torch.equal(by_int, z)


def test_noise_is_fresh_per_call_and_per_sample():
    model = ExplorationSampler(Recorder(), noise_scale=1.0, generator=gen())
    z = torch.zeros(2, 8)
    model(torch.zeros(2, 16, 2), 10, global_cond=z)
    model(torch.zeros(2, 16, 2), 10, global_cond=z)
    first, second = model.denoiser.seen
    assert not torch.equal(first, second)
    assert not torch.equal(first[0], first[1])


def test_zero_where_gamma_is_zero_and_when_disabled():
    model = ExplorationSampler(Recorder(), noise_scale=1.0, schedule=AnnealingSchedule(0.0, 0.5), generator=gen())
    z = torch.randn(5, 8, generator=gen(2))
    model(torch.zeros(5, 16, 2), 60, global_cond=z)  # λ = 0.6 ≥ κ2
    assert torch.equal(model.denoiser.seen[-1], z)
    model.enabled = False
    model(torch.zeros(5, 16, 2), 10, global_cond=z)
    assert torch.equal(model.denoiser.seen[-1], z)


def test_disabled_output_equals_unwrapped_output():
    inner = Recorder()
    sample, z = torch.randn(3, 16, 2, generator=gen(3)), torch.randn(3, 8, generator=gen(4))
    expected = inner(sample, 5, global_cond=z)
    model = ExplorationSampler(inner, noise_scale=1.0)
    with model.disabled():
        assert torch.equal(model(sample, 5, global_cond=z), expected)
    assert model.enabled
    assert not torch.equal(model(sample, 5, global_cond=z), expected)


def test_generator_makes_it_reproducible():
    outs = []
    for _ in range(2):
        model = ExplorationSampler(Recorder(), noise_scale=0.5, generator=gen(7))
        torch.manual_seed(0)
        model.denoiser.linear.reset_parameters()
        outs.append(model(torch.zeros(2, 16, 2), 30, global_cond=torch.zeros(2, 8)))
    assert torch.equal(*outs)


def test_positional_and_renamed_conditioning():
    z = torch.zeros(4, 6)
    pos = ExplorationSampler(Positional(), noise_scale=1.0, cond_arg=1, timestep_arg=2, generator=gen())
    pos(torch.zeros(4, 3), z, 10)
    assert pos.denoiser.seen.abs().sum() > 0
    renamed = ExplorationSampler(Renamed(), noise_scale=1.0, cond_arg="obs_features", generator=gen())
    renamed(torch.zeros(4, 3), 10, obs_features=z)
    assert renamed.denoiser.seen.abs().sum() > 0
    with pytest.raises(ValueError, match="no conditioning argument at 'global_cond'"):
        ExplorationSampler(Renamed(), noise_scale=1.0)(torch.zeros(4, 3), 10, obs_features=z)


def test_per_slice_scales():
    scale = scales_by_slice(8, [(slice(0, 4), 0.5), (slice(4, None), 0.0)])
    model = ExplorationSampler(Recorder(), noise_scale=scale, schedule="constant", generator=gen())
    model(torch.zeros(2000, 16, 2), 10, global_cond=torch.zeros(2000, 8))
    seen = model.denoiser.seen[-1]
    assert seen[:, :4].std().item() == pytest.approx(0.5, rel=0.05)
    assert seen[:, 4:].abs().max() == 0
    with pytest.raises(ValueError, match="noise_scale has 3 entries"):
        ExplorationSampler(Recorder(), noise_scale=[0.1, 0.1, 0.1])(torch.zeros(2, 16, 2), 10, global_cond=torch.zeros(2, 8))


def test_state_dict_is_the_wrapped_modules():
    inner = Recorder()
    wrapped = ExplorationSampler(inner, noise_scale=0.1)
    assert wrapped.state_dict().keys() == inner.state_dict().keys()
    assert list(wrapped.parameters()) == list(inner.parameters())

    class Policy(nn.Module):
        def __init__(self):
            super().__init__()
            self.model = Recorder()

    plain, explored = Policy(), Policy()
    explored.model = ExplorationSampler(explored.model, noise_scale=0.1)
    assert plain.state_dict().keys() == explored.state_dict().keys()
    explored.load_state_dict(plain.state_dict())
    assert torch.equal(explored.model.denoiser.linear.weight, plain.model.linear.weight)
    with torch.no_grad():
        explored.model.denoiser.linear.weight.add_(1.0)
    plain.load_state_dict(explored.state_dict())
    assert torch.equal(explored.model.denoiser.linear.weight, plain.model.linear.weight)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"noise_scale": -0.1}, "noise_scale"),
        ({"noise_scale": float("nan")}, "noise_scale"),
        ({"num_train_timesteps": 0}, "num_train_timesteps"),
        ({"cond_arg": -1}, "cond_arg"),
        ({"schedule": "linear"}, "'linear'"),
    ],
)
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ExplorationSampler(Recorder(), **kwargs)


def test_bad_timestep_batch():
    model = ExplorationSampler(Recorder(), noise_scale=0.1)
    with pytest.raises(ValueError, match="timestep has 2 entries for a batch of 3"):
        model(torch.zeros(3, 16, 2), torch.tensor([1, 2]), global_cond=torch.zeros(3, 8))


def test_action_noise_baseline():
    a = torch.zeros(5000, 8, 2)
    noisy = add_action_noise(a, generator=gen())
    assert noisy.std().item() == pytest.approx(0.05, rel=0.03)
    clipped = add_action_noise(a, std=10.0, generator=gen(), low=-1.0, high=1.0)
    assert clipped.abs().max() <= 1.0
    with pytest.raises(ValueError, match="std"):
        add_action_noise(a, std=-1)


def test_a_timestep_beyond_k_raises_instead_of_silently_not_exploring():
    """A 1000-step model wrapped with the default K = 100 used to get γ = 0 on 9 of 10 steps."""
    from sime import DiffusionPolicy

    policy = DiffusionPolicy(
        obs_dim=3, action_dim=2, horizon=8, n_obs_steps=1, n_action_steps=4, down_dims=(16,), num_train_timesteps=1000
    )
    policy.fit_normalizers(torch.randn(20, 3), torch.randn(20, 2))
    wrapped = ExplorationSampler(policy.model, noise_scale=0.1)
    with pytest.raises(ValueError, match="timestep 950 is outside \\[0, num_train_timesteps=100\\]"):
        wrapped(torch.zeros(2, 8, 2), 950, global_cond=torch.zeros(2, 3))
    with pytest.raises(ValueError, match="timestep 999 is outside"):
        wrapped(torch.zeros(2, 8, 2), torch.tensor([3, 999]), global_cond=torch.zeros(2, 3))
    with pytest.raises(ValueError, match="timestep -1 is outside"):
        wrapped(torch.zeros(2, 8, 2), torch.tensor([-1, 5]), global_cond=torch.zeros(2, 3))
    # K from what already knows it: the policy, its config, a diffusers scheduler's config
    from diffusers import DDIMScheduler

    for source in (policy, policy.config, DDIMScheduler(num_train_timesteps=1000)):
        assert ExplorationSampler(policy.model, noise_scale=0.1, num_train_timesteps=source).num_train_timesteps == 1000
    policy.model = ExplorationSampler(policy.model, noise_scale=0.1, num_train_timesteps=policy)
    assert policy.predict_action(torch.zeros(2, 1, 3)).shape == (2, 4, 2)
    for bad in (0, 2.5, True, "100", object()):
        with pytest.raises(ValueError, match="num_train_timesteps must be a positive int"):
            ExplorationSampler(policy.model.denoiser, num_train_timesteps=bad)
