"""Train a DiffusionPolicy for a fixed number of iterations, with EMA, checkpoints and resume."""

from __future__ import annotations

import copy
import dataclasses
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import torch
from tqdm.auto import tqdm

from sime.diffusion.dataset import WindowDataset
from sime.diffusion.policy import DiffusionPolicy, DiffusionPolicyConfig, describe_mismatch
from sime.episodes import camera_of


@dataclasses.dataclass
class TrainConfig:
    """Optimization settings. The paper fixes the iteration count so that arms get equal compute.

    Args:
        iterations: gradient steps (the released code: 100,000).
        batch_size: windows per step.
        lr: peak AdamW learning rate, reached after the warm-up and cosine-decayed to 0.
        betas: AdamW β1, β2.
        weight_decay: AdamW weight decay.
        warmup: linear warm-up steps.
        grad_clip: gradient-norm clip.
        ema_power: power of the EMA decay warm-up 1 − (1 + step)^−power.
        ema_max_decay: cap of the EMA decay.
        seed: seed of batch sampling and diffusion noise.
        checkpoint_every: steps between checkpoints (a killed run resumes from the last).
        precision: fp32, or bf16: forward and backward under bf16 autocast (weights and
            optimizer stay fp32); 2.4x faster for the image encoder on this CPU (results/image_speed.json).
        device: where the gradient steps run (``"cpu"``, ``"cuda"``, ``"cuda:1"``, ``"mps"``).
            Batches and diffusion noise are still drawn on the CPU from ``seed``, so a run sees
            the same data on every device; the returned EMA policy is on the CPU, where rollouts run.
        compile: compile the denoiser with ``torch.compile`` (inductor) before the first step.
            The steps do the same arithmetic, 1.14x faster than eager for the U-Net at batch 64
            in a side-by-side run on a 2-core AVX2 CPU (benchmarks/RESULTS.md) after a one-off
            compile of about 4 minutes, so it pays only on long runs; it needs a C++ compiler.
            The trained module stays compiled; the returned EMA copy and the checkpoints are plain.
    """

    iterations: int = 2000
    batch_size: int = 64
    lr: float = 3e-4
    betas: tuple[float, float] = (0.9, 0.999)
    weight_decay: float = 1e-6
    warmup: int = 100
    grad_clip: float = 1.0
    ema_power: float = 0.75
    ema_max_decay: float = 0.9999
    seed: int = 0
    checkpoint_every: int = 500
    precision: Literal["fp32", "bf16"] = "fp32"
    device: str = "cpu"
    compile: bool = False

    def __post_init__(self) -> None:
        self.betas = tuple(self.betas)
        try:
            torch.device(self.device)
        except RuntimeError as err:
            raise ValueError(f"device must name a torch device such as 'cpu' or 'cuda:0', got {self.device!r}") from err
        if self.precision not in ("fp32", "bf16"):
            raise ValueError(f"precision must be 'fp32' or 'bf16', got {self.precision!r}")
        if len(self.betas) != 2 or not all(0 <= b < 1 for b in self.betas):
            raise ValueError(f"betas must be two numbers in [0, 1), got {self.betas!r}")
        for name in ("iterations", "batch_size", "checkpoint_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")
        if self.lr <= 0 or self.warmup < 0 or self.grad_clip <= 0:
            raise ValueError(f"lr and grad_clip must be positive, warmup non-negative: got {self}")


def ema_decay(step: int, power: float, max_decay: float) -> float:
    """Warm-up EMA decay 1 − (1 + step)^−power (Chi et al.'s EMAModel), capped."""
    return min(max_decay, max(0.0, 1.0 - (1.0 + step) ** -power))


def cosine_with_warmup(warmup: int, total: int):
    def factor(step: int) -> float:
        if step < warmup:
            return (step + 1) / warmup
        progress = (step - warmup) / max(1, total - warmup)
        return 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress)))

    return factor


def make_optimizer(policy: torch.nn.Module, config: TrainConfig) -> torch.optim.AdamW:
    """AdamW over ``policy``'s parameters, fused: one kernel over every parameter instead of
    several per parameter, which on a CPU makes a batch-64 step of the MLP denoiser 1.5-1.8x and
    of the U-Net 1.05-1.14x faster at the same arithmetic (results/train_speed.json, README)."""
    return torch.optim.AdamW(policy.parameters(), lr=config.lr, betas=config.betas, weight_decay=config.weight_decay, fused=True)


def apply_gradients(policy: torch.nn.Module, optimizer: torch.optim.Optimizer, loss: torch.Tensor, grad_clip: float) -> None:
    """One update of :func:`train`: backward, clip the gradient norm, step."""
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(policy.parameters(), grad_clip, foreach=True)
    optimizer.step()


def train(
    policy: DiffusionPolicy,
    dataset: WindowDataset,
    config: TrainConfig | None = None,
    checkpoint: str | os.PathLike | None = None,
    progress: bool = True,
    snapshots: Sequence[int] = (),
    metadata: dict[str, Any] | None = None,
    desc: str = "train",
    fit_normalizers: bool = True,
    draw: torch.Tensor | None = None,
) -> DiffusionPolicy:
    """Train ``policy`` in place and return its EMA copy (the one to evaluate).

    ``checkpoint`` is written every ``checkpoint_every`` iterations and at the end; an
    existing checkpoint is resumed from, so a killed run continues where it stopped.
    Normalizers are fitted on the dataset, except on a resume or with ``fit_normalizers``
    False (a fine-tune that keeps the map its starting weights learned on). At each step
    count in ``snapshots`` a copy is also kept beside it (:func:`snapshot_path`), for a
    success-against-training-length curve. ``metadata`` (JSON values, e.g. the task) is saved
    in the checkpoint, for :func:`checkpoint_metadata`. ``desc`` labels the progress bar.
    ``draw`` (N,) weights each window's chance of being batched (e.g.
    :meth:`WindowDataset.draw_with_share`); None draws windows uniformly.
    """
    config = config or TrainConfig()
    _check_draw(draw, len(dataset))
    device = training_device(config.device)
    torch.manual_seed(config.seed)
    generator = torch.Generator().manual_seed(config.seed)
    policy.to(device)
    optimizer = make_optimizer(policy, config)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, cosine_with_warmup(config.warmup, config.iterations))
    ema = copy.deepcopy(policy).requires_grad_(False)
    step = 0
    if checkpoint is not None and Path(checkpoint).exists():
        step = _resume(Path(checkpoint), policy, ema, optimizer, scheduler, generator)
    else:
        if fit_normalizers:
            policy.fit_normalizers(dataset.all_observations, dataset.all_actions)
        ema.load_state_dict(policy.state_dict())
    if config.compile:
        policy.model.compile()  # in place, so state_dict keys (and checkpoints) stay those of the plain module
    policy.train()
    bar = tqdm(total=config.iterations, initial=step, desc=desc, disable=not progress)
    while step < config.iterations:
        indices = (
            torch.randint(0, len(dataset), (config.batch_size,), generator=generator)
            if draw is None
            else torch.multinomial(draw, config.batch_size, replacement=True, generator=generator)
        )
        obs, actions, weights, mask = _to(dataset.batch(indices), device)
        with torch.autocast(device.type, torch.bfloat16, enabled=config.precision == "bf16"):
            loss = policy.compute_loss(obs, actions, weights, mask, generator=generator)
        apply_gradients(policy, optimizer, loss, config.grad_clip)
        scheduler.step()
        update_ema(ema, policy, ema_decay(step, config.ema_power, config.ema_max_decay))
        step += 1
        bar.update(1)
        if step % 50 == 0:
            bar.set_postfix(loss=f"{loss.item():.4f}")
        if checkpoint is not None and (step % config.checkpoint_every == 0 or step == config.iterations):
            save_checkpoint(checkpoint, policy, ema, optimizer, scheduler, generator, step, config, metadata)
        if checkpoint is not None and step in snapshots:
            save_checkpoint(snapshot_path(checkpoint, step), policy, ema, optimizer, scheduler, generator, step, config, metadata)
    bar.close()
    return ema.cpu().eval()


def _check_draw(draw: torch.Tensor | None, windows: int) -> None:
    if draw is None:
        return
    if draw.shape != (windows,):
        raise ValueError(f"draw must hold one weight per window, shape ({windows},), got {tuple(draw.shape)}")
    if not torch.isfinite(draw).all() or (draw < 0).any() or draw.sum() <= 0:
        raise ValueError("draw must be finite, non-negative and not all zero")


def training_device(name: str) -> torch.device:
    """``name`` as a torch device, refused with its name when this machine has no such device."""
    device = torch.device(name)
    available = {"cpu": True, "cuda": torch.cuda.is_available(), "mps": torch.backends.mps.is_available()}
    if not available.get(device.type, False) or (device.type == "cuda" and (device.index or 0) >= torch.cuda.device_count()):
        raise ValueError(f"train.device {name!r} is not available on this machine; use 'cpu' or a device it has")
    return device


def _to(batch, device: torch.device):
    """A batch (tensors, or a mapping of them for an image policy) on ``device``."""
    if isinstance(batch, torch.Tensor):
        return batch.to(device, non_blocking=True)
    if isinstance(batch, dict):
        return {key: _to(value, device) for key, value in batch.items()}
    return tuple(_to(value, device) for value in batch)


def snapshot_path(checkpoint: str | os.PathLike, step: int) -> Path:
    """Where :func:`train` keeps the snapshot of ``checkpoint`` at ``step``: ``policy.pt`` → ``policy_step5000.pt``."""
    path = Path(checkpoint)
    return path.with_name(f"{path.stem}_step{step}{path.suffix}")


@torch.no_grad()
def update_ema(ema: torch.nn.Module, model: torch.nn.Module, decay: float) -> None:
    """ema ← decay · ema + (1 − decay) · model, over parameters."""
    ema_params = [p for p in ema.parameters()]
    params = [p.detach() for p in model.parameters()]
    torch._foreach_lerp_(ema_params, params, 1.0 - decay)


def save_checkpoint(path, policy, ema, optimizer, scheduler, generator, step, train_config, metadata=None) -> None:
    """Atomically write config, weights, EMA weights (with normalizers), optimizer and RNG state."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "policy_config": policy.config.to_dict(),
        "train_config": dataclasses.asdict(train_config),
        "model": policy.state_dict(),
        "ema": ema.state_dict(),
        "optimizer": optimizer.state_dict(),
        "lr_scheduler": scheduler.state_dict(),
        "generator": generator.get_state(),
        "torch_rng": torch.get_rng_state(),
        "step": step,
        "metadata": dict(metadata or {}),
    }
    tmp = path.with_name(f".{path.name}.tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)


def _resume(path: Path, policy, ema, optimizer, scheduler, generator) -> int:
    payload = _load(path)
    _check_config(payload, policy.config, path)
    policy.load_state_dict(payload["model"])
    ema.load_state_dict(payload["ema"])
    kernels = [{key: group[key] for key in ("fused", "foreach")} for group in optimizer.param_groups]
    optimizer.load_state_dict(payload["optimizer"])
    for group, kernel in zip(optimizer.param_groups, kernels):
        group.update(kernel)  # the kernel is this version's choice: an older checkpoint resumes fused too
    scheduler.load_state_dict(payload["lr_scheduler"])
    generator.set_state(payload["generator"])
    torch.set_rng_state(payload["torch_rng"])
    return int(payload["step"])


def load_policy(path: str | os.PathLike, config: DiffusionPolicyConfig | None = None, ema: bool = True) -> DiffusionPolicy:
    """Load the (EMA) policy of a checkpoint; with ``config``, first check that it matches."""
    payload = _load(Path(path))
    saved = DiffusionPolicyConfig(**payload["policy_config"])
    if config is not None:
        _check_config(payload, config, Path(path))
    policy = DiffusionPolicy(saved)
    policy.load_state_dict(payload["ema" if ema else "model"])
    return policy.eval()


def checkpoint_metadata(path: str | os.PathLike) -> dict[str, Any]:
    """What a checkpoint records besides weights: ``step``, the ``train`` settings, the policy's
    ``obs_keys`` and ``denoiser``, and the ``metadata`` it was trained with (``task`` for sime's own)."""
    payload = _load(Path(path))
    policy = DiffusionPolicyConfig(**payload["policy_config"])
    return {
        "step": int(payload["step"]),
        "train": payload["train_config"],
        "obs_keys": policy.obs_keys,
        "denoiser": policy.denoiser,
        **payload.get("metadata", {}),
    }


def trained_steps(path: str | os.PathLike) -> int:
    """Gradient steps the checkpoint at ``path`` has taken; 0 where there is none yet."""
    return checkpoint_metadata(path)["step"] if Path(path).exists() else 0


def camera_metadata(episodes: Sequence[Any], config: DiffusionPolicyConfig) -> dict[str, Any]:
    """What an image policy's checkpoint records so that its envs can be made again: the
    ``cameras`` behind its ``<camera>_image`` keys and their ``image_size``; {} for low-dim."""
    if not config.image_keys:
        return {}
    first = episodes[0].observations[config.image_keys[0]]
    return {"cameras": [camera_of(k) for k in config.image_keys], "image_size": int(first.shape[1])}


def _load(path: Path) -> dict[str, Any]:
    if not path.exists():
        raise FileNotFoundError(f"no checkpoint at {path}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # torch raises several types for a truncated or foreign file
        raise ValueError(f"{path} is not a readable sime checkpoint ({err})") from err
    if not isinstance(payload, dict) or "policy_config" not in payload:
        raise ValueError(f"{path} is not a sime checkpoint (no policy_config)")
    return payload


def _check_config(payload: dict[str, Any], config: DiffusionPolicyConfig, path: Path) -> None:
    mismatch = describe_mismatch(payload["policy_config"], config)
    if mismatch:
        raise ValueError(f"checkpoint {path} does not match the config: " + "; ".join(mismatch))
