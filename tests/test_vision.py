"""The image encoder (torchvision's ResNet-18 shape with GroupNorm, z's layout, that it learns) and the
image policy around it: windows of camera frames, training and acting from camera observations."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from sime.diffusion import DiffusionPolicy, DiffusionPolicyConfig, TrainConfig, WindowDataset, train
from sime.diffusion.agent import PolicyAgent, check_observation_space
from sime.diffusion.vision import ImageEncoder, ResNet18
from sime.episodes import Episode
from sime.exploration import scales_by_slice

TORCHVISION_RESNET18_PARAMETERS = 11_689_512  # torchvision.models.resnet18(), fc 512 -> 1000


def obs(batch, steps, cameras=("agentview_image", "robot0_eye_in_hand_image"), state_dim=9, seed=0):
    g = torch.Generator().manual_seed(seed)
    images = {k: torch.randint(0, 256, (batch, steps, 84, 84, 3), generator=g, dtype=torch.uint8) for k in cameras}
    return {**images, "state": torch.randn(batch, steps, state_dim, generator=g)}


def test_resnet18_has_torchvisions_parameters_but_a_64_d_head():
    count = sum(p.numel() for p in ResNet18(64).parameters())
    assert count == TORCHVISION_RESNET18_PARAMETERS - (512 * 1000 + 1000) + (512 * 64 + 64)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in ResNet18().modules())


@pytest.mark.parametrize("steps", [1, 2])
def test_z_holds_each_cameras_features_then_the_state_per_step(steps):
    encoder = ImageEncoder(["agentview_image", "robot0_eye_in_hand_image"], state_dim=9, n_obs_steps=steps).eval()
    o = obs(3, steps)
    z = encoder(o)
    assert z.shape == (3, steps * (2 * 64 + 9)) == (3, encoder.output_dim)
    slices = encoder.slices()
    covered = np.zeros(encoder.output_dim, int)
    for pieces in slices.values():
        for piece in pieces:
            covered[piece] += 1
    assert (covered == 1).all()
    for step, piece in enumerate(slices["state"]):
        assert torch.equal(z[:, piece], o["state"][:, step])
    sigma = scales_by_slice(
        encoder.output_dim, [(p, 0.5) for k in encoder.cameras for p in slices[k]] + [(p, 0.01) for p in slices["state"]]
    )
    assert sigma.shape == (encoder.output_dim,) and torch.unique(sigma).tolist() == pytest.approx([0.01, 0.5])


def test_bad_observations_are_named():
    encoder = ImageEncoder(["agentview_image"], state_dim=9, n_obs_steps=1)
    with pytest.raises(KeyError, match="agentview_image"):
        encoder({"state": torch.zeros(1, 1, 9)})
    bad = obs(1, 1, cameras=("agentview_image",))
    bad["agentview_image"] = bad["agentview_image"].permute(0, 1, 4, 2, 3)  # CHW instead of HWC
    with pytest.raises(ValueError, match=r"\(B=1, To=1, H, W, 3\)"):
        encoder(bad)
    with pytest.raises(ValueError, match="at least one camera"):
        ImageEncoder([], state_dim=9, n_obs_steps=1)


def test_the_encoder_learns_to_tell_two_scenes_apart():
    torch.manual_seed(0)
    encoder = ImageEncoder(["agentview_image"], state_dim=1, n_obs_steps=1, feature_dim=8)
    head = torch.nn.Linear(encoder.output_dim, 1)
    stripes = (torch.arange(84) // 6 % 2 * 255).to(torch.uint8)
    horizontal = stripes.view(84, 1, 1).expand(84, 84, 3)
    scenes = [horizontal, horizontal.transpose(0, 1)]  # the same pixels, turned: only structure differs
    o = {"agentview_image": torch.stack(scenes).unsqueeze(1), "state": torch.zeros(2, 1, 1)}
    target = torch.tensor([[1.0], [-1.0]])
    optimizer = torch.optim.Adam([*encoder.parameters(), *head.parameters()], lr=1e-4)
    losses = []
    for _ in range(20):
        loss = torch.nn.functional.mse_loss(head(encoder(o)), target)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert min(losses[-3:]) < 0.1 * losses[0], losses


def image_episodes(count=2, length=7, size=16, seed=0):
    """Episodes whose frame t and state t both hold t (+ episode offset), so alignment is visible."""
    rng = np.random.default_rng(seed)
    out = []
    for e in range(count):
        t = np.arange(length) + 100 * e
        frames = np.broadcast_to((t % 256).astype(np.uint8)[:, None, None, None], (length, size, size, 3)).copy()
        out.append(
            Episode(
                {"cam_image": frames, "state": t[:, None].astype(np.float32)}, rng.normal(size=(length, 2)).astype(np.float32)
            )
        )
    return out


@settings(max_examples=20, deadline=None)
@given(st.integers(1, 3), st.integers(1, 9), st.integers(1, 4))
def test_image_windows_show_the_frames_of_their_state_steps(n_obs, length, count):
    episodes = image_episodes(count, length)
    data = WindowDataset(episodes, n_obs_steps=n_obs, horizon=n_obs + 2, image_keys=["cam_image"])
    obs, *_ = data.batch(torch.arange(len(data)))
    assert set(obs) == {"state", "cam_image"} and obs["cam_image"].dtype == torch.uint8
    assert torch.equal(obs["cam_image"][:, :, 0, 0, 0].float(), obs["state"][..., 0] % 256)
    assert data.images["cam_image"].shape[0] == count * length  # each frame held once


def test_for_episodes_splits_cameras_from_state_and_the_policy_names_wrong_inputs():
    config = DiffusionPolicyConfig.for_episodes(
        image_episodes(), denoiser="mlp", horizon=4, n_action_steps=2, image_feature_dim=8
    )
    assert (config.obs_keys, config.image_keys, config.obs_dim) == (("state",), ("cam_image",), 1)
    policy = DiffusionPolicy(config)
    assert isinstance(policy.obs_encoder, ImageEncoder)
    with pytest.raises(TypeError, match="mapping with 'state'"):
        policy.predict_action(torch.zeros(1, 2, 1))
    with pytest.raises(KeyError, match="cam_image"):
        policy.predict_action({"state": torch.zeros(1, 2, 1)})
    with pytest.raises(TypeError, match="raw-unit noise"):
        policy.raw_noise_scale(0.01)
    low_dim = DiffusionPolicyConfig.for_episodes(image_episodes(), image_keys=[], horizon=4, n_action_steps=2)
    assert low_dim.image_keys == () and low_dim.obs_keys == ("state",)
    with pytest.raises(ValueError, match="both obs_keys and image_keys"):
        DiffusionPolicyConfig(obs_dim=1, action_dim=2, obs_keys=("a",), image_keys=("a",))


def test_an_image_policy_trains_and_acts_from_camera_observations():
    episodes = image_episodes()
    config = DiffusionPolicyConfig.for_episodes(episodes, denoiser="mlp", horizon=4, n_action_steps=2, image_feature_dim=8)
    data = WindowDataset(episodes, config.n_obs_steps, config.horizon, config.obs_keys, config.image_keys)
    torch.manual_seed(0)
    policy = train(DiffusionPolicy(config), data, TrainConfig(iterations=3, batch_size=4), progress=False)
    space = gym.spaces.Dict(
        {"cam_image": gym.spaces.Box(0, 255, (16, 16, 3), np.uint8), "state": gym.spaces.Box(-np.inf, np.inf, (1,))}
    )
    check_observation_space(config, space)
    with pytest.raises(ValueError, match="camera keys"):
        check_observation_space(config, gym.spaces.Dict({"state": space["state"]}))
    agent = PolicyAgent(policy, num_envs=2, generator=torch.Generator().manual_seed(0))
    obs = {"cam_image": np.zeros((2, 16, 16, 3), np.uint8), "state": np.zeros((2, 1), np.float32)}
    assert agent.act(obs).shape == (2, 2) and agent.act(obs).shape == (2, 2)
    with pytest.raises(ValueError, match="cam_image frames"):
        agent.act({**obs, "cam_image": np.zeros((2, 8, 8, 3), np.uint8)})
