"""The image encoder: torchvision's ResNet-18 shape with GroupNorm, z's layout, and that it learns."""

import numpy as np
import pytest
import torch

from sime.diffusion.vision import ImageEncoder, ResNet18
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
