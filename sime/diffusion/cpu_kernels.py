"""Inference-only CPU kernels for the denoisers: the same parameters and results (to float
rounding) as torch's modules, faster without autograd at rollout batch sizes.

:func:`install` is the one switch: it swaps the class of every plain ``nn.Conv1d``,
``nn.GroupNorm`` and ``nn.Mish`` inside a module for its twin here (state dicts are
unchanged, so checkpoints do not know), or back. :class:`~sime.diffusion.DiffusionPolicy`
installs all of them on its denoiser; training paths (autograd on) run torch's own kernels.

    >>> from torch import nn
    >>> block = install(nn.Sequential(nn.Conv1d(4, 4, 3, padding=1), nn.GroupNorm(2, 4), nn.Mish()))
    >>> [type(m).__name__ for m in block]
    ['GemmConv1d', 'ChannelsLastGroupNorm', 'FormulaMish']
    >>> [type(m).__name__ for m in install(block, kernels=())]
    ['Conv1d', 'GroupNorm', 'Mish']
"""

from __future__ import annotations

from collections.abc import Collection

import torch
import torch.nn.functional as F
from torch import nn


class GemmConv1d(nn.Conv1d):
    """``nn.Conv1d`` (same parameters) that, without autograd, runs as one GEMM over unfolded windows.

    On a CPU, at the batch sizes of batched rollouts (about 8), one GEMM beats the convolution
    kernels by 1.3–1.6× (benchmarks/policy_speed.py, ``gemm_conv_on_over_off_b8``); for training, whose backward
    through ``unfold`` is slower, it keeps ``nn.Conv1d``'s path.
    """

    _columns_cache: tuple | None = None  # (weight, (version, data pointer), weight as columns)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        plain = self.stride == (1,) and self.dilation == (1,) and self.groups == 1 and self.padding_mode == "zeros"
        if not plain or torch.is_grad_enabled():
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


class ChannelsLastGroupNorm(nn.GroupNorm):
    """``nn.GroupNorm`` that, without autograd, keeps a channels-last (B, C, L) input channels-last.

    The GEMM convolution returns a (B, L, C) tensor seen as (B, C, L). Torch's NHWC group-norm
    kernel normalizes it without the transposing copy that the plain kernel makes, and the next
    convolution's windows then need none either: 7–10 % off a batch-50 forward here.

    That kernel takes the variance in one float32 pass, E[x²] − E[x]², so it is exact only while
    a group's mean is not large beside its spread: 7e-5 off float64 at |mean|/std = 10, 4e-3 at
    100, and past about 1000 the variance is lost to rounding altogether. In a trained Can U-Net
    the largest |mean|/std over every group-norm input of a DDIM-20 sample was 1.5 (100 demo
    windows), where both kernels are about 1e-6 off float64.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        keeps_layout = x.dim() == 3 and x.transpose(1, 2).is_contiguous()
        if torch.is_grad_enabled() or not keeps_layout:
            return super().forward(x)
        nhwc = x.transpose(1, 2).unsqueeze(2).permute(0, 3, 1, 2)  # (B, C, L, 1) in channels-last memory
        return F.group_norm(nhwc, self.num_groups, self.weight, self.bias, self.eps).squeeze(-1)


class FormulaMish(nn.Mish):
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


FAST = {
    "gemm_conv": (nn.Conv1d, GemmConv1d),
    "channels_last_norm": (nn.GroupNorm, ChannelsLastGroupNorm),
    "mish_formula": (nn.Mish, FormulaMish),
}
KERNELS = tuple(FAST)


def install(module: nn.Module, kernels: Collection[str] = KERNELS) -> nn.Module:
    """Use the fast twin of each kernel named in ``kernels`` inside ``module``, torch's own for the rest."""
    unknown = set(kernels) - set(FAST)
    if unknown:
        raise ValueError(f"unknown kernels {sorted(unknown)}; choose from {list(FAST)}")
    for layer in module.modules():
        for name, (plain, fast) in FAST.items():
            if type(layer) in (plain, fast):
                layer.__class__ = fast if name in kernels else plain
    return module
