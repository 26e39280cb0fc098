"""Modal-level exploration: noise on the denoiser's conditioning vector, and its baselines."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from typing import Any

import torch
from torch import nn

from sime.rng import Generator, randn
from sime.schedule import AnnealingSchedule, ScheduleSpec, resolve_schedule


class ExplorationSampler(nn.Module):
    """Wrap a conditioned diffusion denoiser so that it explores at the modal level.

    On every call ``denoiser(sample, timestep, ..., global_cond=z)`` the conditioning
    vector ``z = ψ(o)`` is replaced by ``z + σ · γ(λ) · n`` with ``n ~ N(0, I)`` drawn fresh
    per call and per batch element, and ``λ = timestep / num_train_timesteps`` taken from the
    timestep the denoiser already receives (paper, Method, "Modal-level Exploration").
    Training is untouched: the wrapper only acts at inference, and its ``state_dict`` is
    exactly the wrapped module's, so checkpoints load with or without it.

    Args:
        denoiser: any ``nn.Module`` called with a sample, a timestep and a conditioning tensor.
        noise_scale: σ, a float or a per-dimension tensor over the conditioning's last axis
            (see :func:`scales_by_slice` for per-modality scales).
        schedule: γ as a name (``"annealed"``, ``"reversed"``, ``"constant"``), an
            :class:`~sime.AnnealingSchedule` or any callable λ ↦ γ.
        num_train_timesteps: K, the number of diffusion steps the denoiser was trained with: an
            int, or what already knows it — a diffusers scheduler (``scheduler.config``), a
            sime ``DiffusionPolicy`` or its config. A timestep outside [0, K] raises, so a
            wrong K cannot silently switch exploration off.
        cond_arg: keyword name (str) or positional index (int) of the conditioning argument.
        timestep_arg: keyword name (str) or positional index (int) of the timestep argument.
        generator: a ``torch.Generator`` that makes the noise reproducible.
        enabled: switch exploration on or off without unwrapping.

    Example:
        >>> import torch
        >>> from torch import nn
        >>> class Denoiser(nn.Module):
        ...     def forward(self, sample, timestep, global_cond=None):
        ...         return sample + global_cond.sum(-1, keepdim=True)
        >>> model = ExplorationSampler(Denoiser(), noise_scale=0.1, generator=torch.Generator().manual_seed(0))
        >>> out = model(torch.zeros(4, 2), 50, global_cond=torch.zeros(4, 3))
        >>> out.shape, bool(out.abs().sum() > 0)
        (torch.Size([4, 2]), True)
        >>> with model.disabled():
        ...     float(model(torch.zeros(4, 2), 50, global_cond=torch.zeros(4, 3)).abs().sum())
        0.0
    """

    def __init__(
        self,
        denoiser: nn.Module,
        noise_scale: float | Sequence[float] | torch.Tensor = 0.01,
        schedule: ScheduleSpec = "annealed",
        num_train_timesteps: int | Any = 100,
        cond_arg: str | int = "global_cond",
        timestep_arg: str | int = 1,
        generator: Generator = None,
        enabled: bool = True,
    ):
        super().__init__()
        if not isinstance(denoiser, nn.Module):
            raise TypeError(f"denoiser must be an nn.Module, got {type(denoiser).__name__}")
        num_train_timesteps = resolve_num_train_timesteps(num_train_timesteps)
        for name, arg in (("cond_arg", cond_arg), ("timestep_arg", timestep_arg)):
            if not isinstance(arg, (str, int)) or (isinstance(arg, int) and arg < 0):
                raise ValueError(f"{name} must be a keyword name or a non-negative position, got {arg!r}")
        scale = torch.as_tensor(noise_scale, dtype=torch.float32)
        if scale.ndim > 1 or not torch.isfinite(scale).all() or (scale < 0).any():
            raise ValueError(f"noise_scale must be a finite non-negative float or 1-D tensor, got {noise_scale!r}")
        self.denoiser = denoiser
        self.schedule = resolve_schedule(schedule)
        self.num_train_timesteps = num_train_timesteps
        self.cond_arg = cond_arg
        self.timestep_arg = timestep_arg
        self.generator = generator
        self.enabled = enabled
        # Not a buffer: the state_dict must stay the wrapped module's own.
        self._noise_scale = scale
        self._register_load_state_dict_pre_hook(_add_denoiser_prefix)

    @property
    def noise_scale(self) -> torch.Tensor:
        return self._noise_scale

    @contextlib.contextmanager
    def disabled(self) -> Iterator[ExplorationSampler]:
        """Temporarily switch exploration off (e.g. for a plain evaluation rollout)."""
        previous, self.enabled = self.enabled, False
        try:
            yield self
        finally:
            self.enabled = previous

    def forward(self, *args: Any, **kwargs: Any) -> Any:
        if not self.enabled:
            return self.denoiser(*args, **kwargs)
        args, kwargs = list(args), dict(kwargs)
        cond = _get_argument(args, kwargs, self.cond_arg, "conditioning")
        timestep = _get_argument(args, kwargs, self.timestep_arg, "timestep")
        _set_argument(args, kwargs, self.cond_arg, self.perturb(cond, timestep))
        return self.denoiser(*args, **kwargs)

    def perturb(self, cond: torch.Tensor, timestep: int | torch.Tensor) -> torch.Tensor:
        """Return ``cond + σ·γ(λ)·n`` for a batch of conditioning vectors (B, ..., D)."""
        if not isinstance(cond, torch.Tensor) or cond.ndim < 2:
            raise ValueError(
                f"conditioning must be a tensor of shape (batch, ..., dim), got "
                f"{tuple(cond.shape) if isinstance(cond, torch.Tensor) else type(cond).__name__}"
            )
        scale = self._noise_scale.to(cond.device, cond.dtype)
        if scale.ndim == 1 and scale.shape[0] != cond.shape[-1]:
            raise ValueError(f"noise_scale has {scale.shape[0]} entries but the conditioning has dim {cond.shape[-1]}")
        noise = randn(cond.shape, self.generator, cond.dtype, cond.device)
        if isinstance(timestep, int) and isinstance(self.schedule, AnnealingSchedule):
            if not 0 <= timestep <= self.num_train_timesteps:
                raise self._timestep_error(timestep)
            # DDIM loops pass one Python int a call: γ for the whole batch without tensor ops, a third of the cost.
            gamma = self.schedule.at(timestep / self.num_train_timesteps)  # λ = k / K
            return cond + gamma * scale * noise  # z = ψ(o) + γ(k)·n (paper, Eq. 6)
        t = torch.as_tensor(timestep, device=cond.device).to(cond.dtype).reshape(-1)
        if t.numel() not in (1, cond.shape[0]):
            raise ValueError(f"timestep has {t.numel()} entries for a batch of {cond.shape[0]}")
        outside = (t < 0) | (t > self.num_train_timesteps)
        if bool(outside.any()):
            raise self._timestep_error(float(t[outside][0]))
        # λ = k / K (paper, Preliminary: k counts down from K).
        lam = t / self.num_train_timesteps
        gamma = self.schedule(lam).to(cond.device, cond.dtype).reshape(-1, *([1] * (cond.ndim - 1)))
        # z = ψ(o) + γ(k)·n with n ~ N(0, σ²I) drawn per call and per sample (paper, Eqs. 5–6).
        return cond + gamma * scale * noise

    def _timestep_error(self, timestep: float) -> ValueError:
        return ValueError(
            f"timestep {timestep:g} is outside [0, num_train_timesteps={self.num_train_timesteps}]: pass the K the "
            "denoiser was trained with (an int, a diffusers scheduler or the sime policy)"
        )

    def state_dict(self, *args: Any, **kwargs: Any) -> dict[str, Any]:  # type: ignore[override]
        return self.denoiser.state_dict(*args, **kwargs)

    def extra_repr(self) -> str:
        scale = self._noise_scale
        shown = float(scale) if scale.ndim == 0 else f"tensor of {scale.shape[0]}"
        return f"noise_scale={shown}, schedule={self.schedule!r}, num_train_timesteps={self.num_train_timesteps}, enabled={self.enabled}"


def resolve_num_train_timesteps(spec: Any) -> int:
    """K from an int, a diffusers scheduler, a sime ``DiffusionPolicy`` or ``DiffusionPolicyConfig``.

    >>> resolve_num_train_timesteps(1000)
    1000
    """
    value = spec
    for path in (("config", "num_train_timesteps"), ("num_train_timesteps",)):
        found = spec
        for name in path:
            found = found.get(name) if isinstance(found, dict) else getattr(found, name, None)
        if found is not None:
            value = found
            break
    if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
        raise ValueError(
            f"num_train_timesteps must be a positive int or carry one (a diffusers scheduler, a sime policy), got {spec!r}"
        )
    return value


def _add_denoiser_prefix(state_dict: dict, prefix: str, *_: Any) -> None:
    # Checkpoints carry the wrapped module's keys; route them to our `denoiser` child.
    for key in [k for k in state_dict if k.startswith(prefix) and not k.startswith(prefix + "denoiser.")]:
        state_dict[prefix + "denoiser." + key[len(prefix) :]] = state_dict.pop(key)


def _get_argument(args: list, kwargs: dict, spec: str | int, what: str) -> Any:
    if isinstance(spec, str):
        if spec in kwargs and kwargs[spec] is not None:
            return kwargs[spec]
    elif spec < len(args) and args[spec] is not None:
        return args[spec]
    raise ValueError(
        f"ExplorationSampler found no {what} argument at {spec!r}; pass it there, or set "
        f"{'cond_arg' if what == 'conditioning' else 'timestep_arg'} to the keyword or position your denoiser uses"
    )


def _set_argument(args: list, kwargs: dict, spec: str | int, value: Any) -> None:
    if isinstance(spec, str):
        kwargs[spec] = value
    else:
        args[spec] = value


def scales_by_slice(dim: int, scales: Sequence[tuple[slice, float]], default: float = 0.0) -> torch.Tensor:
    """Build a per-dimension ``noise_scale`` from (slice, σ) pairs over a conditioning of size ``dim``.

    The authors' code uses e.g. 0.5 on image features and 0.01 on low-dimensional state.

    >>> scales_by_slice(4, [(slice(0, 2), 0.5), (slice(2, None), 0.01)])
    tensor([0.5000, 0.5000, 0.0100, 0.0100])
    """
    if dim <= 0:
        raise ValueError(f"dim must be positive, got {dim!r}")
    out = torch.full((dim,), float(default))
    for piece, value in scales:
        if value < 0:
            raise ValueError(f"noise scales must be non-negative, got {value!r} for {piece}")
        out[piece] = float(value)
    return out


def add_action_noise(
    actions: torch.Tensor,
    std: float = 0.05,
    generator: Generator = None,
    low: float | torch.Tensor | None = None,
    high: float | torch.Tensor | None = None,
) -> torch.Tensor:
    """The paper's "Action-level Noise" baseline: i.i.d. Gaussian noise on a sampled action chunk.

    Optionally clipped to the action bounds ``[low, high]``.
    """
    if std < 0:
        raise ValueError(f"std must be non-negative, got {std!r}")
    noisy = actions + std * randn(actions.shape, generator, actions.dtype, actions.device)
    if low is not None or high is not None:
        noisy = noisy.clamp(
            None if low is None else torch.as_tensor(low, dtype=actions.dtype),
            None if high is None else torch.as_tensor(high, dtype=actions.dtype),
        )
    return noisy
