"""Chi et al.'s conditional 1-D temporal U-Net (Diffusion Policy, 2023), FiLM-conditioned.

Module and parameter names follow ``diffusion_policy.model.diffusion.conditional_unet1d``
(``diffusion_step_encoder``, ``down_modules``, ``mid_modules``, ``up_modules``,
``final_conv``; ``blocks``, ``cond_encoder``, ``residual_conv`` in each residual block; ``conv`` in
each down- and upsampling step), so a
U-Net state dict from a diffusion_policy checkpoint loads here. Faster inference kernels
live in :mod:`sime.diffusion.cpu_kernels`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn


class SinusoidalStepEmbedding(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        if dim % 2:
            raise ValueError(f"step embedding width must be even, got {dim}")
        half = dim // 2
        self.register_buffer("freqs", torch.exp(-math.log(10000) * torch.arange(half) / (half - 1)), persistent=False)

    def forward(self, timesteps: torch.Tensor) -> torch.Tensor:
        angles = timesteps.float()[:, None] * self.freqs[None, :]
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


def step_encoder(dim: int, expansion: int) -> nn.Sequential:
    """The denoising step k as a learned ``dim`` vector: sinusoids, then an MLP ``expansion`` times wider."""
    return nn.Sequential(
        SinusoidalStepEmbedding(dim), nn.Linear(dim, expansion * dim), nn.Mish(), nn.Linear(expansion * dim, dim)
    )


def step_and_global_conditioning(
    step_encoder: nn.Module,
    sample: torch.Tensor,
    timestep: int | torch.Tensor,
    global_cond: torch.Tensor | None,
    global_cond_dim: int,
) -> torch.Tensor:
    """The denoiser's conditioning: the step embedding of k, then z (checked to be (B, global_cond_dim))."""
    batch = sample.shape[0]
    cond = step_encoder(torch.as_tensor(timestep, device=sample.device).reshape(-1).expand(batch))
    if not global_cond_dim:
        return cond
    if global_cond is None or global_cond.shape != (batch, global_cond_dim):
        got = None if global_cond is None else tuple(global_cond.shape)
        raise ValueError(f"global_cond must have shape ({batch}, {global_cond_dim}), got {got}")
    return torch.cat([cond, global_cond.to(cond.dtype)], dim=-1)


class Conv1dBlock(nn.Module):
    """Conv1d → GroupNorm → Mish."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, n_groups: int):
        super().__init__()
        self.block = nn.Sequential(
            nn.Conv1d(in_channels, out_channels, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(n_groups, out_channels),
            nn.Mish(),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.block(x)


class Resample1d(nn.Module):
    """A strided or transposed convolution kept under the name ``conv``, as in Chi et al.'s
    ``Downsample1d`` and ``Upsample1d`` (so their state-dict keys match)."""

    def __init__(self, conv: nn.Module):
        super().__init__()
        self.conv = conv

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(x)


def downsample1d(dim: int) -> Resample1d:
    return Resample1d(nn.Conv1d(dim, dim, 3, 2, 1))


def upsample1d(dim: int) -> Resample1d:
    return Resample1d(nn.ConvTranspose1d(dim, dim, 4, 2, 1))


class ConditionalResidualBlock1D(nn.Module):
    """Two conv blocks with FiLM (per-channel scale and bias) from the conditioning in between."""

    def __init__(self, in_channels: int, out_channels: int, cond_dim: int, kernel_size: int, n_groups: int):
        super().__init__()
        self.blocks = nn.ModuleList(
            [
                Conv1dBlock(in_channels, out_channels, kernel_size, n_groups),
                Conv1dBlock(out_channels, out_channels, kernel_size, n_groups),
            ]
        )
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * out_channels))
        self.residual_conv = nn.Conv1d(in_channels, out_channels, 1) if in_channels != out_channels else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        scale, bias = self.cond_encoder(cond).unsqueeze(-1).chunk(2, dim=1)  # FiLM: γ ⊙ h + β
        out = self.blocks[0](x) * scale + bias
        return self.blocks[1](out) + self.residual_conv(x)


class ConditionalUnet1D(nn.Module):
    """ε_θ(a^k, k, z): predicts the noise of an action chunk given step k and features z.

    Called as ``model(sample, timestep, global_cond=z)`` with ``sample`` of shape
    (B, horizon, action_dim), ``timestep`` an int or (B,) tensor, ``z`` of shape (B, cond_dim).
    ``horizon`` must be divisible by 2^(len(down_dims) − 1).
    """

    def __init__(
        self,
        action_dim: int,
        global_cond_dim: int,
        down_dims: Sequence[int] = (32, 64, 128),
        kernel_size: int = 5,
        n_groups: int = 8,
        step_embed_dim: int = 128,
    ):
        super().__init__()
        if not down_dims:
            raise ValueError("down_dims must name at least one level")
        bad = [d for d in down_dims if d % n_groups]
        if bad:
            raise ValueError(f"every down_dims entry must be divisible by n_groups={n_groups}, got {bad}")
        self.diffusion_step_encoder = step_encoder(step_embed_dim, expansion=4)
        cond_dim = step_embed_dim + global_cond_dim
        dims = [action_dim, *down_dims]
        levels = list(zip(dims[:-1], dims[1:]))

        def block(i: int, o: int) -> ConditionalResidualBlock1D:
            return ConditionalResidualBlock1D(i, o, cond_dim, kernel_size, n_groups)

        self.down_modules = nn.ModuleList(
            nn.ModuleList([block(i, o), block(o, o), downsample1d(o) if n < len(levels) - 1 else nn.Identity()])
            for n, (i, o) in enumerate(levels)
        )
        self.mid_modules = nn.ModuleList([block(down_dims[-1], down_dims[-1]), block(down_dims[-1], down_dims[-1])])
        self.up_modules = nn.ModuleList(
            nn.ModuleList([block(2 * o, i), block(i, i), upsample1d(i)]) for i, o in reversed(levels[1:])
        )
        self.final_conv = nn.Sequential(
            Conv1dBlock(down_dims[0], down_dims[0], kernel_size, n_groups), nn.Conv1d(down_dims[0], action_dim, 1)
        )
        self.global_cond_dim = global_cond_dim
        self.downsampling_factor = 2 ** (len(down_dims) - 1)

    def forward(
        self, sample: torch.Tensor, timestep: int | torch.Tensor, global_cond: torch.Tensor | None = None
    ) -> torch.Tensor:
        cond = step_and_global_conditioning(self.diffusion_step_encoder, sample, timestep, global_cond, self.global_cond_dim)
        x = sample.transpose(1, 2)
        skips = []
        for first, second, downsample in self.down_modules:
            x = second(first(x, cond), cond)
            skips.append(x)
            x = downsample(x)
        for layer in self.mid_modules:
            x = layer(x, cond)
        for first, second, upsample in self.up_modules:
            x = torch.cat([x, skips.pop()], dim=1)
            x = upsample(second(first(x, cond), cond))
        return self.final_conv(x).transpose(1, 2)
