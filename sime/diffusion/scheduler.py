"""DDPM training noise and DDIM sampling with precomputed coefficient tensors.

Matches diffusers' ``DDPMScheduler.add_noise`` and ``DDIMScheduler.step`` (epsilon
prediction, "leading" timestep spacing, ``set_alpha_to_one=True``, ``steps_offset=0``) —
the configuration of Chi et al.'s Diffusion Policy — at a fraction of the per-step cost.
"""

from __future__ import annotations

import math

import torch

from sime.rng import Generator, randn


def squared_cosine_betas(num_train_timesteps: int, max_beta: float = 0.999) -> torch.Tensor:
    """β_k from ᾱ(s) = cos²((s + 0.008)/1.008 · π/2) (Nichol & Dhariwal; diffusers "squaredcos_cap_v2")."""

    def alpha_bar(s: float) -> float:
        return math.cos((s + 0.008) / 1.008 * math.pi / 2) ** 2

    k = num_train_timesteps
    return torch.tensor([min(1 - alpha_bar((i + 1) / k) / alpha_bar(i / k), max_beta) for i in range(k)], dtype=torch.float64)


class DDIMSampler:
    """DDPM forward noising for training and DDIM reverse steps for inference.

    Args:
        num_train_timesteps: K (paper: 100).
        num_inference_steps: DDIM steps (paper: 20).
        clip_sample: clamp the predicted clean sample to [−1, 1] (actions are normalized there).
    """

    def __init__(self, num_train_timesteps: int = 100, num_inference_steps: int = 20, clip_sample: bool = True):
        if num_train_timesteps < 1:
            raise ValueError(f"num_train_timesteps must be positive, got {num_train_timesteps}")
        if not 1 <= num_inference_steps <= num_train_timesteps:
            raise ValueError(
                f"num_inference_steps must be in [1, num_train_timesteps={num_train_timesteps}], got {num_inference_steps}"
            )
        self.num_train_timesteps = num_train_timesteps
        self.num_inference_steps = num_inference_steps
        self.clip_sample = clip_sample
        betas = squared_cosine_betas(num_train_timesteps)
        self.alphas_cumprod = torch.cumprod(1.0 - betas, dim=0)  # ᾱ_k
        ratio = num_train_timesteps // num_inference_steps
        self.timesteps = torch.arange(num_inference_steps - 1, -1, -1) * ratio  # "leading": K−ratio, ..., 0
        ab_t = self.alphas_cumprod[self.timesteps]
        prev = self.timesteps - ratio
        ab_prev = torch.where(prev >= 0, self.alphas_cumprod[prev.clamp(min=0)], torch.ones(()))  # ᾱ_{-1} := 1
        # DDIM (Song et al. Eq. 12) coefficients per inference step, in float32 for the hot loop.
        self._sqrt_ab_t = ab_t.sqrt().float()
        self._sqrt_one_minus_ab_t = (1 - ab_t).sqrt().float()
        self._sqrt_ab_prev = ab_prev.sqrt().float()
        self._one_minus_ab_prev = (1 - ab_prev).float()
        self._sigma_unit = ((1 - ab_prev) / (1 - ab_t) * (1 - ab_t / ab_prev)).sqrt().float()  # σ_t at η = 1
        self._train_sqrt_ab = self.alphas_cumprod.sqrt().float()
        self._train_sqrt_one_minus_ab = (1 - self.alphas_cumprod).sqrt().float()

    def add_noise(self, sample: torch.Tensor, noise: torch.Tensor, timesteps: torch.Tensor) -> torch.Tensor:
        """x_k = √ᾱ_k x_0 + √(1 − ᾱ_k) ε (the forward process behind the paper's Eq. 3)."""
        shape = (-1,) + (1,) * (sample.ndim - 1)
        a = self._train_sqrt_ab.to(sample.device)[timesteps].reshape(shape)
        b = self._train_sqrt_one_minus_ab.to(sample.device)[timesteps].reshape(shape)
        return a * sample + b * noise

    def step(
        self,
        index: int,
        model_output: torch.Tensor,
        sample: torch.Tensor,
        eta: float = 0.0,
        noise: torch.Tensor | None = None,
        generator: Generator = None,
    ) -> torch.Tensor:
        """One DDIM step from ``self.timesteps[index]`` to the next; η = 1 is "Diffusion Randomness"."""
        # x̂_0 = (x_k − √(1−ᾱ_k) ε̂) / √ᾱ_k  (DDIM Eq. 12, "predicted x_0")
        x0 = (sample - self._sqrt_one_minus_ab_t[index] * model_output) / self._sqrt_ab_t[index]
        if self.clip_sample:
            x0 = x0.clamp(-1.0, 1.0)
        sigma = eta * self._sigma_unit[index]
        # x_{k−1} = √ᾱ_{k−1} x̂_0 + √(1−ᾱ_{k−1}−σ²) ε̂ + σ z  (DDIM Eq. 12)
        direction = (self._one_minus_ab_prev[index] - sigma**2).clamp(min=0).sqrt() * model_output
        prev = self._sqrt_ab_prev[index] * x0 + direction
        if eta > 0:
            if noise is None:
                noise = randn(sample.shape, generator, sample.dtype, sample.device)
            prev = prev + sigma * noise
        return prev
