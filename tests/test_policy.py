import numpy as np
import pytest
import torch
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

from sime import DiffusionPolicy, ExplorationSampler
from sime.diffusion import TrainConfig, WindowDataset, cpu_kernels, load_policy, train
from sime.diffusion.cpu_kernels import ChannelsLastGroupNorm as GroupNorm
from sime.diffusion.cpu_kernels import FormulaMish as Mish
from sime.diffusion.cpu_kernels import GemmConv1d as Conv1d
from sime.diffusion.unet import ConditionalUnet1D
from sime.toy import nearest_mode, toy_obs, two_mode_episodes

TOY = dict(obs_dim=2, action_dim=2, horizon=8, n_obs_steps=1, n_action_steps=8, down_dims=(64,), step_embed_dim=32)


@pytest.fixture(scope="module")
def toy_policy(tmp_path_factory):
    torch.manual_seed(0)
    data = WindowDataset(two_mode_episodes(400, seed=0), n_obs_steps=1, horizon=8)
    ckpt = tmp_path_factory.mktemp("toy") / "policy.pt"
    policy = train(
        DiffusionPolicy(**TOY), data, TrainConfig(iterations=700, batch_size=64, lr=1e-3, warmup=50), ckpt, progress=False
    )
    return policy, ckpt


def sample(policy, o, n=200, seed=0):
    obs = torch.from_numpy(toy_obs(o, n))
    return policy.predict_action(obs, generator=torch.Generator().manual_seed(seed)).numpy()


def test_reproduces_both_modes_and_lands_on_them(toy_policy):
    policy, _ = toy_policy
    mode, dist = nearest_mode(sample(policy, 0.0))
    assert (dist < 0.15).mean() > 0.9, "samples fall between the modes"
    assert 0.15 < mode.mean() < 0.85, f"one mode collapsed: share of mode B = {mode.mean():.2f}"
    for o, expected in ((-0.9, 0), (0.9, 1)):
        mode, dist = nearest_mode(sample(policy, o))
        assert (mode == expected).mean() > 0.9 and (dist < 0.15).mean() > 0.9


def test_checkpoint_loads_and_samples_reproducibly(toy_policy):
    policy, ckpt = toy_policy
    loaded = load_policy(ckpt)
    assert np.array_equal(sample(loaded, 0.9, n=4, seed=3), sample(policy, 0.9, n=4, seed=3))
    with pytest.raises(ValueError, match="obs_dim: checkpoint 2, config 3"):
        load_policy(ckpt, config=DiffusionPolicy(**dict(TOY, obs_dim=3)).config)


def test_exploration_switches_modes_where_the_policy_is_certain(toy_policy):
    policy, _ = toy_policy
    plain_mode, _ = nearest_mode(sample(policy, -0.8))
    policy.model = ExplorationSampler(
        policy.model, noise_scale=1.5, schedule="constant", generator=torch.Generator().manual_seed(0)
    )
    try:
        explored_mode, _ = nearest_mode(sample(policy, -0.8))
    finally:
        policy.model = policy.model.denoiser
    assert explored_mode.mean() > plain_mode.mean() + 0.05


def test_wrong_observation_shape_names_the_dimension():
    policy = DiffusionPolicy(**TOY)
    with pytest.raises(ValueError, match="obs_dim: expected 2, got 3"):
        policy.predict_action(torch.zeros(2, 1, 3))
    with pytest.raises(ValueError, match="n_obs_steps: expected 1, got 2"):
        policy.predict_action(torch.zeros(2, 2, 2))
    with pytest.raises(ValueError, match="horizon"):
        DiffusionPolicy(**dict(TOY, n_action_steps=9))


@settings(max_examples=30, deadline=None)
@given(
    batch=st.integers(1, 9),
    channels=st.tuples(st.integers(1, 12), st.integers(1, 12)),
    length=st.integers(1, 20),
    kernel=st.sampled_from([1, 3, 5]),
    seed=st.integers(0, 2**16),
)
def test_gemm_conv_equals_conv1d(batch, channels, length, kernel, seed):
    torch.manual_seed(seed)
    conv = Conv1d(*channels, kernel, padding=kernel // 2)
    x = torch.randn(batch, channels[0], length)
    with torch.no_grad():
        fast = conv(x)
        reference = torch.nn.functional.conv1d(x, conv.weight, conv.bias, padding=kernel // 2)
    assert fast.shape == reference.shape
    torch.testing.assert_close(fast, reference, atol=1e-5, rtol=1e-5)
    assert conv(x).requires_grad  # with autograd on, nn.Conv1d's own path


def test_gemm_conv_follows_weight_updates():
    """The reordered weight it caches must follow an optimizer step, a load and a swapped tensor."""
    torch.manual_seed(0)
    conv, x = Conv1d(6, 4, 5, padding=2), torch.randn(3, 6, 10)

    def check():
        with torch.inference_mode():
            torch.testing.assert_close(conv(x), torch.nn.functional.conv1d(x, conv.weight, conv.bias, padding=2))

    check()
    conv(x).sum().backward()
    torch.optim.SGD(conv.parameters(), lr=0.5).step()
    check()
    conv.load_state_dict(Conv1d(6, 4, 5, padding=2).state_dict())
    check()
    conv.weight.data = torch.randn(4, 6, 5)
    check()
    with torch.inference_mode():  # parameters made here are inference tensors, without a version counter
        conv = Conv1d(6, 4, 5, padding=2)
        check()
        conv.weight.mul_(2)
        check()


@settings(max_examples=30, deadline=None)
@given(
    batch=st.integers(1, 9),
    groups=st.integers(1, 4),
    per_group=st.integers(1, 8),
    length=st.integers(1, 20),
    shift=st.floats(-50.0, 50.0),  # past |mean|/std ≈ 1000 the one-pass variance is noise, see the docstring
    seed=st.integers(0, 2**16),
)
@example(batch=4, groups=2, per_group=1, length=2, shift=0.0, seed=1)
@example(batch=1, groups=1, per_group=1, length=2, shift=0.0, seed=2720)  # two values 1e-3 apart, mean −1.37
def test_channels_last_group_norm_equals_group_norm(batch, groups, per_group, length, shift, seed):
    assume(per_group * length > 1)  # torch's group norm needs two values a group
    torch.manual_seed(seed)
    norm = GroupNorm(groups, groups * per_group)
    torch.nn.init.normal_(norm.weight), torch.nn.init.normal_(norm.bias)
    x = (torch.randn(batch, length, groups * per_group) + shift).transpose(1, 2)  # (B, C, L), channels-last
    with torch.no_grad():
        fast = norm(x)
    reference = torch.nn.functional.group_norm(x.contiguous(), groups, norm.weight, norm.bias)
    # The NHWC kernel's one-pass float32 variance E[x²] − E[x]² loses u·mean²/var of it (u = 2⁻²⁴), so
    # the tolerance grows with each group's conditioning. 256 is 2.5× the worst ratio of 4,000 draws with
    # log-uniform |shift| up to 1000; 9,000 hypothesis draws within ±50 stayed under it.
    grouped = x.double().reshape(batch, groups, -1)
    conditioning = 1 + grouped.mean(-1) ** 2 / (grouped.var(-1, unbiased=False) + norm.eps)
    lost = 256 * 2.0**-24 * conditioning.repeat_interleave(per_group, 1)[..., None] * norm.weight.abs()[:, None]
    assert ((fast - reference).abs() <= 1e-4 * (1 + reference.abs()) + lost).all()


@settings(max_examples=30, deadline=None)
@given(scale=st.floats(0.1, 200.0), seed=st.integers(0, 2**16))
def test_mish_formula_equals_torch_mish(scale, seed):
    x = torch.randn(Mish.min_formula_numel, generator=torch.Generator().manual_seed(seed)) * scale
    with torch.no_grad():
        fast = Mish()(x)
    reference = torch.nn.functional.mish(x.double())
    assert torch.isfinite(fast).all()
    torch.testing.assert_close(fast.double(), reference, atol=1e-6, rtol=1e-5)


def _residual_block(prefix, residual):
    keys = [f"{prefix}.blocks.{b}.block.{layer}.{p}" for b in (0, 1) for layer in (0, 1) for p in ("weight", "bias")]
    keys += [f"{prefix}.cond_encoder.1.weight", f"{prefix}.cond_encoder.1.bias"]
    return keys + ([f"{prefix}.residual_conv.weight", f"{prefix}.residual_conv.bias"] if residual else [])


def test_unet_parameter_names_are_those_of_chi_et_al():
    """diffusion_policy's ConditionalUnet1D(input_dim=2, global_cond_dim=6, diffusion_step_embed_dim=8,
    down_dims=[16, 32], cond_predict_scale=True): its state dict keys, so its checkpoints load here."""
    chi = [f"diffusion_step_encoder.{i}.{p}" for i in (1, 3) for p in ("weight", "bias")]
    chi += _residual_block("down_modules.0.0", True) + _residual_block("down_modules.0.1", False)
    chi += ["down_modules.0.2.conv.weight", "down_modules.0.2.conv.bias"]
    chi += _residual_block("down_modules.1.0", True) + _residual_block("down_modules.1.1", False)
    chi += _residual_block("mid_modules.0", False) + _residual_block("mid_modules.1", False)
    chi += _residual_block("up_modules.0.0", True) + _residual_block("up_modules.0.1", False)
    chi += ["up_modules.0.2.conv.weight", "up_modules.0.2.conv.bias"]
    chi += [f"final_conv.0.block.{layer}.{p}" for layer in (0, 1) for p in ("weight", "bias")]
    chi += ["final_conv.1.weight", "final_conv.1.bias"]
    unet = ConditionalUnet1D(2, 6, down_dims=(16, 32), step_embed_dim=8)
    state = unet.state_dict()
    assert sorted(state) == sorted(chi)
    assert state["down_modules.1.0.cond_encoder.1.weight"].shape == (2 * 32, 8 + 6)  # FiLM scale and bias
    assert state["up_modules.0.2.conv.weight"].shape == (16, 16, 4)  # ConvTranspose1d(16, 16, 4, 2, 1)
    unet.load_state_dict({k: torch.randn_like(v) for k, v in state.items()})


def test_cpu_kernels_switch_changes_speed_paths_not_results():
    torch.manual_seed(0)
    policy = DiffusionPolicy(**TOY).eval()
    obs = torch.randn(3, 1, 2)
    kinds = {type(m).__name__ for m in policy.model.modules()}
    assert {"GemmConv1d", "ChannelsLastGroupNorm", "FormulaMish"} <= kinds
    fast = policy.predict_action(obs, torch.Generator().manual_seed(1))
    cpu_kernels.install(policy.model, kernels=())
    assert not {"GemmConv1d", "ChannelsLastGroupNorm", "FormulaMish"} & {type(m).__name__ for m in policy.model.modules()}
    torch.testing.assert_close(policy.predict_action(obs, torch.Generator().manual_seed(1)), fast, atol=1e-4, rtol=1e-4)
    with pytest.raises(ValueError, match="unknown kernels"):
        cpu_kernels.install(policy.model, kernels=("gemm",))
