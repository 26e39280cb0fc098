"""An MLP denoiser over the flattened action chunk: the second architecture behind the same call.

It takes ``model(sample, timestep, global_cond=z)`` exactly like
:class:`~sime.diffusion.unet.ConditionalUnet1D`, so :class:`~sime.ExplorationSampler` wraps
it unchanged. It has no temporal convolutions, trains several times faster than the U-Net
on a CPU and so makes many-seed studies affordable.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from sime.diffusion.unet import step_and_global_conditioning, step_encoder


class FiLMResidualBlock(nn.Module):
    """LayerNorm → Linear (2× wide) → FiLM from the conditioning → Mish → Linear, plus a skip."""

    def __init__(self, width: int, cond_dim: int):
        super().__init__()
        self.norm = nn.LayerNorm(width)
        self.expand = nn.Linear(width, 2 * width)
        self.film = nn.Linear(cond_dim, 4 * width)
        self.project = nn.Linear(2 * width, width)

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        scale, bias = self.film(cond).chunk(2, dim=-1)
        return x + self.project(F.mish(self.expand(self.norm(x)) * (1 + scale) + bias))


class MLPDenoiser(nn.Module):
    """ε_θ(a^k, k, z) as a residual MLP over the flattened (horizon × action_dim) chunk.

    Example:
        >>> import torch
        >>> model = MLPDenoiser(action_dim=2, horizon=8, global_cond_dim=6, width=64, depth=2)
        >>> model(torch.zeros(3, 8, 2), 10, global_cond=torch.zeros(3, 6)).shape
        torch.Size([3, 8, 2])
    """

    def __init__(
        self, action_dim: int, horizon: int, global_cond_dim: int, width: int = 256, depth: int = 4, step_embed_dim: int = 128
    ):
        super().__init__()
        for name, value in (("action_dim", action_dim), ("horizon", horizon), ("width", width), ("depth", depth)):
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        self.action_dim, self.horizon, self.global_cond_dim = action_dim, horizon, global_cond_dim
        self.step_encoder = step_encoder(step_embed_dim, expansion=2)
        cond_dim = step_embed_dim + global_cond_dim
        self.input = nn.Linear(horizon * action_dim + cond_dim, width)
        self.blocks = nn.ModuleList(FiLMResidualBlock(width, cond_dim) for _ in range(depth))
        self.output = nn.Sequential(nn.LayerNorm(width), nn.Linear(width, horizon * action_dim))

    def forward(
        self, sample: torch.Tensor, timestep: int | torch.Tensor, global_cond: torch.Tensor | None = None
    ) -> torch.Tensor:
        batch = sample.shape[0]
        if sample.shape[1:] != (self.horizon, self.action_dim):
            raise ValueError(f"sample must have shape (batch, {self.horizon}, {self.action_dim}), got {tuple(sample.shape)}")
        cond = step_and_global_conditioning(self.step_encoder, sample, timestep, global_cond, self.global_cond_dim)
        x = self.input(torch.cat([sample.flatten(1), cond], dim=-1))
        for block in self.blocks:
            x = block(x, cond)
        return self.output(x).view(batch, self.horizon, self.action_dim)
