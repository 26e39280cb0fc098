"""The reference diffusion policy: normalizer, observation encoder, U-Net denoiser, DDIM sampling."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any, Literal

import torch
from torch import nn

from sime.diffusion import cpu_kernels
from sime.diffusion.mlp import MLPDenoiser
from sime.diffusion.scheduler import DDIMSampler
from sime.diffusion.unet import ConditionalUnet1D
from sime.diffusion.vision import ImageEncoder
from sime.exploration import add_action_noise
from sime.rng import Generator, randn

# A policy's observation history: (B, To, obs_dim) low-dim state, or, for an image policy, a
# mapping {"state": (B, To, obs_dim), <image key>: (B, To, H, W, 3) uint8, ...}.
PolicyObs = torch.Tensor | Mapping[str, torch.Tensor]


@dataclasses.dataclass
class DiffusionPolicyConfig:
    """Sizes of the reference policy. Defaults are measured CPU defaults (benchmarks/policy_speed.py).

    Args:
        obs_dim: size of one observation step (read from the data).
        action_dim: size of one action (read from the data).
        horizon: H, actions predicted per chunk.
        n_obs_steps: observation steps the denoiser is conditioned on.
        n_action_steps: actions of each chunk executed open-loop.
        down_dims: U-Net channel widths; (256, 512, 1024) is the paper's size.
        kernel_size: U-Net convolution width.
        n_groups: U-Net group-norm groups.
        step_embed_dim: size of the diffusion-step embedding.
        num_train_timesteps: K, the diffusion steps of training.
        num_inference_steps: DDIM steps at inference.
        clip_sample: clip the predicted x0 to [−1, 1].
        obs_keys: low-dim observation keys the policy reads, in order; null: every non-image
            key of the data.
        image_keys: camera keys (uint8 (H, W, 3) frames, e.g. ``agentview_image``), each
            encoded by its own ResNet-18 (:class:`~sime.diffusion.vision.ImageEncoder`);
            empty: a low-dim policy.
        image_feature_dim: features per camera in the conditioning vector.
        denoiser: unet (Chi et al.'s 1-D U-Net) or mlp (:class:`~sime.diffusion.mlp.MLPDenoiser`,
            behind the same call).
        mlp_width: hidden width of the MLP denoiser.
        mlp_depth: residual blocks of the MLP denoiser.
    """

    obs_dim: int
    action_dim: int
    horizon: int = 16
    n_obs_steps: int = 2
    n_action_steps: int = 8
    down_dims: tuple[int, ...] = (32, 64, 128)
    kernel_size: int = 5
    n_groups: int = 8
    step_embed_dim: int = 128
    num_train_timesteps: int = 100
    num_inference_steps: int = 20
    clip_sample: bool = True
    obs_keys: tuple[str, ...] | None = None
    image_keys: tuple[str, ...] = ()
    image_feature_dim: int = 64
    denoiser: Literal["unet", "mlp"] = "unet"
    mlp_width: int = 256
    mlp_depth: int = 4

    def __post_init__(self) -> None:
        self.down_dims = tuple(self.down_dims)
        self.obs_keys = None if self.obs_keys is None else tuple(self.obs_keys)
        self.image_keys = tuple(self.image_keys)
        if self.obs_keys is not None and set(self.obs_keys) & set(self.image_keys):
            raise ValueError(f"keys {sorted(set(self.obs_keys) & set(self.image_keys))} are in both obs_keys and image_keys")
        if self.image_keys and self.image_feature_dim < 1:
            raise ValueError(f"image_feature_dim must be positive, got {self.image_feature_dim!r}")
        for name in ("obs_dim", "action_dim", "horizon", "n_obs_steps", "n_action_steps"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        if self.n_obs_steps - 1 + self.n_action_steps > self.horizon:
            raise ValueError(
                f"n_obs_steps - 1 + n_action_steps = {self.n_obs_steps - 1 + self.n_action_steps} exceeds horizon={self.horizon}"
            )
        if self.denoiser not in ("unet", "mlp"):
            raise ValueError(f"denoiser must be 'unet' or 'mlp', got {self.denoiser!r}")
        factor = 2 ** (len(self.down_dims) - 1)
        if self.denoiser == "unet" and self.horizon % factor:
            raise ValueError(f"horizon={self.horizon} must be divisible by 2^(len(down_dims)-1) = {factor}")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def for_episodes(cls, episodes: Sequence[Any], **settings: Any) -> DiffusionPolicyConfig:
        """The config for training on ``episodes``: their sizes, their camera keys as
        ``image_keys`` and their other keys as ``obs_keys`` (unless ``settings`` names them;
        ``image_keys=[]`` makes a low-dim policy of camera data), and the other ``settings``."""
        first = episodes[0]
        images = settings.pop("image_keys", None)
        images = tuple(first.image_keys if images is None else images)
        keys = tuple(settings.pop("obs_keys", None) or first.state_keys)
        obs_dim = first.obs_array(keys).shape[1]
        return cls(obs_dim=obs_dim, action_dim=first.actions.shape[1], obs_keys=keys, image_keys=images, **settings)


class MinMaxNormalizer(nn.Module):
    """Per-dimension affine map of the data range onto [−1, 1]; constant dimensions map to 0."""

    def __init__(self, dim: int):
        super().__init__()
        self.register_buffer("scale", torch.ones(dim))
        self.register_buffer("offset", torch.zeros(dim))

    @torch.no_grad()
    def fit(self, data: torch.Tensor, eps: float = 1e-4) -> MinMaxNormalizer:
        data = data.reshape(-1, data.shape[-1]).float().to(self.scale.device)
        low, high = data.min(0).values, data.max(0).values
        span = high - low
        constant = span < eps
        self.scale.copy_(torch.where(constant, torch.ones_like(span), 2.0 / span.clamp(min=eps)))
        self.offset.copy_(torch.where(constant, -low, -1.0 - low * self.scale))
        return self

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.scale + self.offset

    def unnormalize(self, y: torch.Tensor) -> torch.Tensor:
        return (y - self.offset) / self.scale


class LowDimEncoder(nn.Module):
    """ψ for low-dimensional state: the normalized observation history, flattened.

    An image encoder implements the same interface: ``forward((B, To, ...)) -> (B, output_dim)``.
    """

    def __init__(self, obs_dim: int, n_obs_steps: int):
        super().__init__()
        self.output_dim = obs_dim * n_obs_steps

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return obs.flatten(1)


class DiffusionPolicy(nn.Module):
    """A diffusion policy over action chunks (paper, Preliminary; Chi et al. 2023).

    The denoiser lives at ``policy.model`` and is called as ``model(sample, timestep,
    global_cond=z)``, so modal-level exploration is one line::

        policy.model = ExplorationSampler(policy.model, noise_scale=0.01)

    Example:
        >>> import torch
        >>> policy = DiffusionPolicy(obs_dim=3, action_dim=2, down_dims=(16, 32), horizon=8, n_action_steps=4)
        >>> policy.fit_normalizers(torch.randn(100, 3), torch.randn(100, 2))
        >>> policy.predict_action(torch.zeros(5, 2, 3)).shape
        torch.Size([5, 4, 2])
    """

    def __init__(self, config: DiffusionPolicyConfig | None = None, **kwargs: Any):
        super().__init__()
        if config is None:
            config = DiffusionPolicyConfig(**kwargs)
        elif kwargs:
            config = dataclasses.replace(config, **kwargs)
        self.config = config
        self.obs_normalizer = MinMaxNormalizer(config.obs_dim)
        self.action_normalizer = MinMaxNormalizer(config.action_dim)
        self.obs_encoder: nn.Module = (
            ImageEncoder(config.image_keys, config.obs_dim, config.n_obs_steps, config.image_feature_dim)
            if config.image_keys
            else LowDimEncoder(config.obs_dim, config.n_obs_steps)
        )
        self.model: nn.Module = _make_denoiser(config, self.obs_encoder.output_dim)
        self.scheduler = DDIMSampler(config.num_train_timesteps, config.num_inference_steps, config.clip_sample)

    def fit_normalizers(self, observations: torch.Tensor, actions: torch.Tensor) -> None:
        self.obs_normalizer.fit(torch.as_tensor(observations))
        self.action_normalizer.fit(torch.as_tensor(actions))

    def check_obs(self, obs: torch.Tensor) -> None:
        expected = (self.config.n_obs_steps, self.config.obs_dim)
        if obs.ndim != 3 or tuple(obs.shape[1:]) != expected:
            names = ("n_obs_steps", "obs_dim")
            wrong = [f"{n}: expected {e}, got {g}" for n, e, g in zip(names, expected, obs.shape[1:]) if e != g]
            detail = "; ".join(wrong) if obs.ndim == 3 else f"got {obs.ndim} dimensions"
            raise ValueError(
                f"obs must have shape (batch, n_obs_steps={expected[0]}, obs_dim={expected[1]}), got "
                f"{tuple(obs.shape)} ({detail})"
            )

    def raw_noise_scale(self, sigma: float | torch.Tensor) -> torch.Tensor:
        """Per-dimension σ on the conditioning z that equals ``sigma`` in raw observation units.

        The released code adds σ to raw (unnormalized) low-dim observations; here z is the
        normalized history, so σ_z = σ_raw · s per dimension, s the normalizer's scale, tiled
        over the ``n_obs_steps`` of the history (the encoder's flattening order). ``sigma``
        is a float or a per-dimension (obs_dim,) tensor.
        """
        if not isinstance(self.obs_encoder, LowDimEncoder):
            raise TypeError(f"raw-unit noise needs the low-dim encoder, not {type(self.obs_encoder).__name__}")
        sigma = torch.as_tensor(sigma, dtype=self.obs_normalizer.scale.dtype)
        if sigma.ndim > 1 or (sigma.ndim == 1 and sigma.shape[0] != self.config.obs_dim):
            raise ValueError(f"sigma must be a float or a ({self.config.obs_dim},) tensor, got shape {tuple(sigma.shape)}")
        return (sigma * self.obs_normalizer.scale).repeat(self.config.n_obs_steps)

    def encode(self, obs: PolicyObs) -> torch.Tensor:
        """z = ψ(o): conditioning features from an observation history in env units."""
        state = self.state_of(obs)
        self.check_obs(state)
        state = self.obs_normalizer.normalize(state.to(self.obs_normalizer.scale.dtype))
        if not self.config.image_keys:
            return self.obs_encoder(state)
        return self.obs_encoder({**{k: torch.as_tensor(obs[k]) for k in self.config.image_keys}, "state": state})

    def state_of(self, obs: PolicyObs) -> torch.Tensor:
        """The low-dim part of ``obs``; an image policy's must be a mapping with its image keys."""
        if not self.config.image_keys:
            if isinstance(obs, Mapping):
                raise TypeError(f"a low-dim policy takes a (B, To, obs_dim) tensor, got a mapping with keys {sorted(obs)}")
            return torch.as_tensor(obs)
        if not isinstance(obs, Mapping):
            raise TypeError(
                f"an image policy takes a mapping with 'state' and {list(self.config.image_keys)}, got {type(obs).__name__}"
            )
        missing = [k for k in ("state", *self.config.image_keys) if k not in obs]
        if missing:
            raise KeyError(f"the image policy's observations lack {missing}; got {sorted(obs)}")
        return torch.as_tensor(obs["state"])

    @torch.inference_mode()
    def sample_chunk(self, obs: PolicyObs, generator: Generator = None, eta: float = 0.0) -> torch.Tensor:
        """The full denoised chunk (B, horizon, action_dim) in normalized units."""
        cond = self.encode(obs)
        shape = (cond.shape[0], self.config.horizon, self.config.action_dim)
        x = randn(shape, generator, cond.dtype, cond.device)  # a^K ~ N(0, I) (paper, Eq. 1)
        for index, k in enumerate(self.scheduler.timesteps.tolist()):
            eps = self.model(x, k, global_cond=cond)  # ε_θ(a^k, z, k) (paper, Eq. 7)
            x = self.scheduler.step(index, eps, x, eta=eta, generator=generator)  # a^{k-1} (paper, Eq. 2, as DDIM)
        return x

    def predict_action(
        self,
        obs: PolicyObs,
        generator: Generator = None,
        eta: float = 0.0,
        action_noise_std: float = 0.0,
    ) -> torch.Tensor:
        """Actions to execute, (B, n_action_steps, action_dim) in env units, from a (B, To, obs_dim)
        history (or an image policy's mapping, :data:`PolicyObs`).

        ``eta`` > 0 is DDIM's stochastic sampling ("Diffusion Randomness" at 1);
        ``action_noise_std`` > 0 adds the "Action-level Noise" baseline in env units.
        """
        chunk = self.action_normalizer.unnormalize(self.sample_chunk(obs, generator, eta))
        start = self.config.n_obs_steps - 1
        actions = chunk[:, start : start + self.config.n_action_steps]
        if action_noise_std > 0:
            actions = add_action_noise(actions, action_noise_std, generator)
        return actions

    def compute_loss(
        self,
        obs: PolicyObs,
        actions: torch.Tensor,
        weights: torch.Tensor | None = None,
        action_mask: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """ε-MSE on normalized data, weighted per window (paper, Eq. 3; with weights, the intra-demo weighted loss of Method)."""
        cond = self.encode(obs)
        x0 = self.action_normalizer.normalize(actions)
        # drawn on the CPU, whatever the device, so that a seed means the same noise everywhere
        noise = torch.randn(x0.shape, generator=generator, dtype=x0.dtype).to(x0.device)
        k = torch.randint(0, self.config.num_train_timesteps, (x0.shape[0],), generator=generator).to(x0.device)
        pred = self.model(self.scheduler.add_noise(x0, noise, k), k, global_cond=cond)
        err = (pred - noise).pow(2).mean(-1)  # (B, H)
        if action_mask is not None:
            err = (err * action_mask).sum(-1) / action_mask.sum(-1).clamp(min=1)
        else:
            err = err.mean(-1)
        return (err * weights).mean() if weights is not None else err.mean()


def _make_denoiser(config: DiffusionPolicyConfig, cond_dim: int) -> nn.Module:
    if config.denoiser == "mlp":
        model = MLPDenoiser(
            config.action_dim, config.horizon, cond_dim, config.mlp_width, config.mlp_depth, config.step_embed_dim
        )
    else:
        model = ConditionalUnet1D(
            config.action_dim, cond_dim, config.down_dims, config.kernel_size, config.n_groups, config.step_embed_dim
        )
    return cpu_kernels.install(model)


def describe_mismatch(saved: dict[str, Any], wanted: DiffusionPolicyConfig, fields: Sequence[str] | None = None) -> list[str]:
    """The config fields where a checkpoint and a config disagree, as 'name: checkpoint X, config Y'."""
    wanted_dict = wanted.to_dict()
    names = fields or wanted_dict.keys()
    out = []
    for name in names:
        a, b = saved.get(name), wanted_dict[name]
        if (tuple(a) if isinstance(a, list) else a) != b:
            out.append(f"{name}: checkpoint {a!r}, config {b!r}")
    return out
