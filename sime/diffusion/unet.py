"""Chi et al.'s conditional 1-D temporal U-Net (Diffusion Policy, 2023), FiLM-conditioned."""

from __future__ import annotations

import math
from typing import Sequence

import torch
import torch.nn.functional as F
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


def step_and_global_conditioning(
    step_encoder: nn.Module, sample: torch.Tensor, timestep: int | torch.Tensor, global_cond: torch.Tensor | None,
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


class Conv1d(nn.Conv1d):
    """``nn.Conv1d`` (same parameters) that, without autograd, runs as one GEMM over unfolded windows.

    On a CPU, at the batch sizes of batched rollouts (about 8), one GEMM beats the convolution
    kernels by 1.3–1.6× (benchmarks/policy_speed.py, ``gemm_conv_on_over_off_b8``); for training, whose backward
    through ``unfold`` is slower, it keeps ``nn.Conv1d``'s path. Set ``Conv1d.gemm = False`` to
    always use that path.
    """

    gemm: bool = True
    _columns_cache: tuple | None = None  # (weight, (version, data pointer), weight as columns)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        plain = self.stride == (1,) and self.dilation == (1,) and self.groups == 1 and self.padding_mode == "zeros"
        if not (self.gemm and plain) or torch.is_grad_enabled():
            return super().forward(x)
        k, pad = self.kernel_size[0], self.padding[0]
        windows = F.pad(x.transpose(1, 2), (0, 0, pad, pad)).unfold(1, k, 1).transpose(2, 3)  # (B, L, k, C_in)
        # In (k, C_in) order the copy moves runs of C_in floats: 3–7× faster than weight's own (C_in, k) order.
        # Without .contiguous() the reshape is a view with overlapping rows, which F.linear runs as slow per-row bmm.
        columns = windows.reshape(x.shape[0], windows.shape[1], -1).contiguous()
        return F.linear(columns, self._columns_weight(), self.bias).transpose(1, 2)

    def _columns_weight(self) -> torch.Tensor:
        """``weight`` as (C_out, k·C_in), copied again only when the weight is replaced or changed in place."""
        weight = self.weight
        if weight.is_inference():  # made under inference_mode: no version counter to notice in-place changes
            return _as_columns(weight)
        stamp = (weight._version, weight.data_ptr())
        cached = self._columns_cache
        if cached is None or cached[0] is not weight or cached[1] != stamp:
            cached = self._columns_cache = (weight, stamp, _as_columns(weight))
        return cached[2]


def _as_columns(weight: torch.Tensor) -> torch.Tensor:
    """A (C_out, C_in, k) convolution weight as (C_out, k·C_in), the order of the GEMM's columns."""
    return weight.detach().transpose(1, 2).reshape(weight.shape[0], -1)


class GroupNorm(nn.GroupNorm):
    """``nn.GroupNorm`` that, without autograd, keeps a channels-last (B, C, L) input channels-last.

    The GEMM convolution returns a (B, L, C) tensor seen as (B, C, L). Torch's NHWC group-norm
    kernel normalizes it without the transposing copy that the plain kernel makes, and the next
    convolution's windows then need none either: 7–10 % off a batch-50 forward here. Set
    ``GroupNorm.channels_last = False`` to always use the plain kernel.
    """

    channels_last: bool = True

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        keeps_layout = self.channels_last and x.dim() == 3 and x.transpose(1, 2).is_contiguous()
        if torch.is_grad_enabled() or not keeps_layout:
            return super().forward(x)
        nhwc = x.transpose(1, 2).unsqueeze(2).permute(0, 3, 1, 2)  # (B, C, L, 1) in channels-last memory
        return F.group_norm(nhwc, self.num_groups, self.weight, self.bias, self.eps).squeeze(-1)


class Mish(nn.Mish):
    """``nn.Mish`` that, without autograd, computes large inputs with a formula 2.5–3.5× faster on a CPU.

    x·tanh(softplus x) = x·n/(n + 2) with n = eˣ(eˣ + 2). Torch's CPU Mish kernel costs about 6 ns an
    element here, the formula's seven elementwise ops about 1.5 ns plus 25 µs of dispatch; the two cross
    between 4 k and 8 k elements.
    """

    min_formula_numel: int = 8192

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if torch.is_grad_enabled() or x.numel() < self.min_formula_numel:
            return F.mish(x)
        e = x.clamp(max=20).exp_()  # above 20, n/(n + 2) is 1 in float32; the clamp keeps n finite
        n = (e + 2).mul_(e)
        return n.div_(n + 2).mul_(x)


class Conv1dBlock(nn.Sequential):
    """Conv1d → GroupNorm → Mish."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, n_groups: int):
        super().__init__(
            Conv1d(in_channels, out_channels, kernel_size, padding=kernel_size // 2),
            GroupNorm(n_groups, out_channels),
            Mish(),
        )


class ConditionalResidualBlock1D(nn.Module):
    """Two conv blocks with FiLM (per-channel scale and bias) from the conditioning in between."""

    def __init__(self, in_channels: int, out_channels: int, cond_dim: int, kernel_size: int, n_groups: int):
        super().__init__()
        self.block1 = Conv1dBlock(in_channels, out_channels, kernel_size, n_groups)
        self.block2 = Conv1dBlock(out_channels, out_channels, kernel_size, n_groups)
        self.film = nn.Sequential(Mish(), nn.Linear(cond_dim, 2 * out_channels))
        self.residual = Conv1d(in_channels, out_channels, 1) if in_channels != out_channels else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        scale, bias = self.film(cond).unsqueeze(-1).chunk(2, dim=1)
        out = self.block1(x) * scale + bias
        return self.block2(out) + self.residual(x)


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
        self.step_encoder = nn.Sequential(
            SinusoidalStepEmbedding(step_embed_dim),
            nn.Linear(step_embed_dim, 4 * step_embed_dim),
            Mish(),
            nn.Linear(4 * step_embed_dim, step_embed_dim),
        )
        cond_dim = step_embed_dim + global_cond_dim
        dims = [action_dim, *down_dims]
        levels = list(zip(dims[:-1], dims[1:]))

        def block(i: int, o: int) -> ConditionalResidualBlock1D:
            return ConditionalResidualBlock1D(i, o, cond_dim, kernel_size, n_groups)

        self.down = nn.ModuleList(
            nn.ModuleList([block(i, o), block(o, o), nn.Conv1d(o, o, 3, 2, 1) if n < len(levels) - 1 else nn.Identity()])
            for n, (i, o) in enumerate(levels)
        )
        self.mid = nn.ModuleList([block(down_dims[-1], down_dims[-1]), block(down_dims[-1], down_dims[-1])])
        self.up = nn.ModuleList(
            nn.ModuleList([block(2 * o, i), block(i, i), nn.ConvTranspose1d(i, i, 4, 2, 1)])
            for i, o in reversed(levels[1:])
        )
        self.final = nn.Sequential(
            Conv1dBlock(down_dims[0], down_dims[0], kernel_size, n_groups), Conv1d(down_dims[0], action_dim, 1)
        )
        self.global_cond_dim = global_cond_dim
        self.downsampling_factor = 2 ** (len(down_dims) - 1)

    def forward(
        self, sample: torch.Tensor, timestep: int | torch.Tensor, global_cond: torch.Tensor | None = None
    ) -> torch.Tensor:
        cond = step_and_global_conditioning(self.step_encoder, sample, timestep, global_cond, self.global_cond_dim)
        x = sample.transpose(1, 2)
        skips = []
        for first, second, downsample in self.down:
            x = second(first(x, cond), cond)
            skips.append(x)
            x = downsample(x)
        for layer in self.mid:
            x = layer(x, cond)
        for first, second, upsample in self.up:
            x = torch.cat([x, skips.pop()], dim=1)
            x = upsample(second(first(x, cond), cond))
        return self.final(x).transpose(1, 2)
