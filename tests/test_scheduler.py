import pytest
import torch

from sime.diffusion.scheduler import DDIMSampler, squared_cosine_betas

diffusers = pytest.importorskip("diffusers")


def oracle(cls, **kw):
    return cls(num_train_timesteps=100, beta_schedule="squaredcos_cap_v2", prediction_type="epsilon", clip_sample=True, **kw)


def test_betas_and_training_noise_match_diffusers_ddpm():
    ref = oracle(diffusers.DDPMScheduler)
    assert torch.allclose(squared_cosine_betas(100).float(), ref.betas, atol=1e-7)
    ours = DDIMSampler(100, 20)
    g = torch.Generator().manual_seed(0)
    x0, noise = torch.randn(32, 16, 7, generator=g), torch.randn(32, 16, 7, generator=g)
    k = torch.randint(0, 100, (32,), generator=g)
    assert torch.allclose(ours.add_noise(x0, noise, k), ref.add_noise(x0, noise, k), atol=1e-5)


@pytest.mark.parametrize("eta", [0.0, 0.5, 1.0])
@pytest.mark.parametrize("steps", [20, 10, 7])
def test_ddim_trajectory_matches_diffusers(eta, steps):
    ref = oracle(diffusers.DDIMScheduler, set_alpha_to_one=True, steps_offset=0)
    ref.set_timesteps(steps)
    ours = DDIMSampler(100, steps)
    assert ours.timesteps.tolist() == ref.timesteps.tolist()
    g = torch.Generator().manual_seed(1)
    x_ref = x_ours = torch.randn(8, 16, 7, generator=g)
    weight = torch.randn(7, 7, generator=g) * 0.3
    for index, k in enumerate(ref.timesteps):
        # a fixed, sample-dependent "denoiser" so that both follow the same function
        eps_ref, eps_ours = torch.tanh(x_ref @ weight) + k / 100, torch.tanh(x_ours @ weight) + k / 100
        z = torch.randn(8, 16, 7, generator=g)
        x_ref = ref.step(eps_ref, k, x_ref, eta=eta, variance_noise=z).prev_sample
        x_ours = ours.step(index, eps_ours, x_ours, eta=eta, noise=z)
        assert torch.allclose(x_ours, x_ref, atol=1e-5), f"diverged at step {index} (k={int(k)})"


def test_argument_checks():
    with pytest.raises(ValueError, match="num_inference_steps"):
        DDIMSampler(100, 200)
    with pytest.raises(ValueError, match="num_train_timesteps"):
        DDIMSampler(0, 1)
