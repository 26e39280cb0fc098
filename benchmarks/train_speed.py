"""Training throughput of the reference policy's denoisers, side by side in one run.

Options (all the ``paper`` chunking: 1 observation step, 20-action chunks, Lift's 19-d
observation and 7-d action): the default U-Net (32-64-128) at batch 64 in float32 with
torch's default AdamW and gradient clipping (per-parameter kernels) — the baseline — and
with the library's update (:func:`sime.diffusion.train.make_optimizer`, fused AdamW and
foreach clipping), at batch 64, at batch 64 with the denoiser compiled as
``TrainConfig(compile=True)`` does, at batch 256, at batch 256 under bf16 autocast; the MLP
denoiser likewise. The first step of each option is timed apart (``first_step_s``: for a
compiled option, the compilation). A step is the one of :func:`sime.diffusion.train.train`:
loss, backward, clip, AdamW, EMA. Steps of all options are timed in turns (order reversed every other
turn), so that load on this shared machine hits them alike; samples/s is batch ÷ median
step time. Then each option trains from the same initialization on the same samples count
(``--samples``) of synthetic chunks, and its loss on a fixed held-out batch (fixed noise
and timesteps) is recorded: a faster option must reach the same loss for equal samples, so
``ratio`` is that of the fastest U-Net option whose held-out loss is within
``LOSS_TOLERANCE`` of the baseline's. An option slower than the baseline cannot set the
ratio and skips the loss check (``held_out_loss`` null): on a CPU without bf16 units its
autocast steps take seconds.

The ceiling: each option's matrix arithmetic (``gflop_per_step``, counted by torch's
``FlopCounterMode`` over one loss and backward: convolutions and matmuls, which are nearly
all of it) and, timed in the same turns, a float32 GEMM of the U-Net's largest convolution
as columns (``gemm_gflop_per_s``). ``fp32_ceiling_ratio`` is the baseline's step over the
U-Net's arithmetic at that GEMM rate: the most any float32 path could gain if every
kernel ran at matmul speed and the rest cost nothing.

    OMP_NUM_THREADS=1 python benchmarks/train_speed.py [--turns 15] [--samples 64000]
    # writes results/train_speed.json; about 15 minutes on one core
"""

from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import time
from pathlib import Path

import torch
from torch.utils.flop_counter import FlopCounterMode

from sime import DiffusionPolicy
from sime.diffusion.train import TrainConfig, apply_gradients, make_optimizer, update_ema

OUT = Path(__file__).parent / "results" / "train_speed.json"
SHAPE = dict(obs_dim=19, action_dim=7, n_obs_steps=1, horizon=20, n_action_steps=20)
# name: (policy kwargs, batch, bf16 autocast, the library's fused update, torch.compile'd denoiser)
OPTIONS = {
    "unet_b64_fp32": ({}, 64, False, False, False),
    "unet_b64_fp32_fused": ({}, 64, False, True, False),
    "unet_b64_fp32_fused_compiled": ({}, 64, False, True, True),
    "unet_b256_fp32_fused": ({}, 256, False, True, False),
    "unet_b256_bf16_fused": ({}, 256, True, True, False),
    "mlp_b64_fp32": ({"denoiser": "mlp"}, 64, False, False, False),
    "mlp_b64_fp32_fused": ({"denoiser": "mlp"}, 64, False, True, False),
    "mlp_b64_fp32_fused_compiled": ({"denoiser": "mlp"}, 64, False, True, True),
    "mlp_b256_fp32_fused": ({"denoiser": "mlp"}, 256, False, True, False),
}
BASELINE = "unet_b64_fp32"
LOSS_TOLERANCE = 0.05  # relative: a held-out loss this close to the baseline's counts as the same curve
CONFIG = TrainConfig(lr=3e-4, betas=(0.95, 0.999))
# the U-Net's widest convolution as one GEMM: (batch · horizon) rows × (k · 128) columns → 128 channels
GEMM_SHAPE = (64 * SHAPE["horizon"], 5 * 128, 128)


def torch_default_adamw(policy: torch.nn.Module, config: TrainConfig) -> torch.optim.AdamW:
    """torch's default AdamW (one kernel per parameter): the update train() used before the
    fused one of :func:`~sime.diffusion.train.make_optimizer`."""
    return torch.optim.AdamW(policy.parameters(), lr=config.lr, betas=config.betas, weight_decay=config.weight_decay)


def synthetic_data(n: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Chunks that depend smoothly on the observation, so that the loss can fall."""
    gen = torch.Generator().manual_seed(seed)
    obs = torch.rand(n, 1, SHAPE["obs_dim"], generator=gen) * 2 - 1
    phase = torch.linspace(0, 3, SHAPE["horizon"])[None, :, None]
    actions = torch.sin(phase + obs[:, :, : SHAPE["action_dim"]]) * obs[:, :, -1:].sign()
    return obs, actions


class Trainer:
    def __init__(
        self, kwargs: dict, batch: int, bf16: bool, fused: bool, compiled: bool, obs: torch.Tensor, actions: torch.Tensor
    ):
        torch.manual_seed(0)
        self.policy = DiffusionPolicy(**SHAPE, **kwargs)
        self.policy.fit_normalizers(obs.flatten(0, 1), actions.flatten(0, 1))
        self.ema = DiffusionPolicy(**SHAPE, **kwargs).requires_grad_(False)
        self.ema.load_state_dict(self.policy.state_dict())
        if compiled:  # as train() does with TrainConfig(compile=True)
            self.policy.model.compile()
        self.optimizer = make_optimizer(self.policy, CONFIG) if fused else torch_default_adamw(self.policy, CONFIG)
        self.batch, self.bf16, self.fused, self.compiled, self.obs, self.actions = batch, bf16, fused, compiled, obs, actions
        self.generator = torch.Generator().manual_seed(1)

    def step(self) -> float:
        index = torch.randint(0, len(self.obs), (self.batch,), generator=self.generator)
        autocast = torch.autocast("cpu", dtype=torch.bfloat16) if self.bf16 else contextlib.nullcontext()
        with autocast:
            loss = self.policy.compute_loss(self.obs[index], self.actions[index], generator=self.generator)
        if self.fused:  # the library's own update
            apply_gradients(self.policy, self.optimizer, loss, CONFIG.grad_clip)
        else:  # torch's defaults: per-parameter AdamW and clipping
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(self.policy.parameters(), CONFIG.grad_clip)
            self.optimizer.step()
        update_ema(self.ema, self.policy, 0.999)
        return float(loss.detach())

    def gflop_per_step(self) -> float:
        with FlopCounterMode(display=False) as counter:
            self.policy.compute_loss(self.obs[: self.batch], self.actions[: self.batch]).backward()
        self.policy.zero_grad(set_to_none=True)
        return counter.get_total_flops() / 1e9

    @torch.no_grad()
    def held_out_loss(self, obs: torch.Tensor, actions: torch.Tensor) -> float:
        return float(self.policy.compute_loss(obs, actions, generator=torch.Generator().manual_seed(2)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--turns", type=int, default=15, help="timed steps per option")
    parser.add_argument("--samples", type=int, default=64_000, help="training samples per option for the loss check")
    args = parser.parse_args()
    obs, actions = synthetic_data(20_000)
    test_obs, test_actions = synthetic_data(512, seed=1)
    trainers = {name: Trainer(*option, obs, actions) for name, option in OPTIONS.items()}
    left, right = torch.randn(GEMM_SHAPE[:2]), torch.randn(GEMM_SHAPE[1:])
    gemm_gflop = 2 * GEMM_SHAPE[0] * GEMM_SHAPE[1] * GEMM_SHAPE[2] / 1e9
    gemm_times = []
    first_step_s = {}
    for name, trainer in trainers.items():  # the one-off cost: compilation, for the compiled options
        start = time.perf_counter()
        trainer.step()
        first_step_s[name] = time.perf_counter() - start
    times = {name: [] for name in trainers}
    for turn in range(args.turns):
        for name, trainer in list(trainers.items())[:: 1 if turn % 2 else -1]:
            start = time.perf_counter()
            trainer.step()
            times[name].append(time.perf_counter() - start)
        start = time.perf_counter()
        for _ in range(10):
            left @ right
        gemm_times.append((time.perf_counter() - start) / 10)
    gemm_gflop_per_s = gemm_gflop / statistics.median(gemm_times)
    rows = {}
    for name, trainer in trainers.items():
        step_s = statistics.median(times[name])
        rows[name] = {
            "batch": trainer.batch,
            "bf16": trainer.bf16,
            "fused": trainer.fused,
            "compiled": trainer.compiled,
            "step_ms": step_s * 1000,
            "first_step_s": first_step_s[name],
            "samples_per_s": trainer.batch / step_s,
            "gflop_per_step": None if trainer.compiled else trainer.gflop_per_step(),  # compiled: its eager twin's
            "parameters": sum(p.numel() for p in trainer.policy.parameters()),
        }
    for name, option in OPTIONS.items():
        if rows[name]["samples_per_s"] < rows[BASELINE]["samples_per_s"]:
            rows[name]["held_out_loss"] = None  # slower than the baseline: it cannot set the ratio
            continue
        trainer = Trainer(*option, obs, actions)
        for _ in range(args.samples // trainer.batch):
            trainer.step()
        rows[name]["held_out_loss"] = trainer.held_out_loss(test_obs, test_actions)
        print(name, json.dumps(rows[name]), flush=True)
    base, base_loss = rows[BASELINE]["samples_per_s"], rows[BASELINE]["held_out_loss"]
    checked = [n for n in rows if n.startswith("unet") and rows[n]["held_out_loss"] is not None]
    same_curve = [n for n in checked if rows[n]["held_out_loss"] <= base_loss * (1 + LOSS_TOLERANCE)]
    unet = max(same_curve, key=lambda n: rows[n]["samples_per_s"])
    result = {
        "baseline": BASELINE,
        "baseline_samples_per_s": base,
        "best_unet": unet,
        "samples_per_s": rows[unet]["samples_per_s"],
        "ratio": rows[unet]["samples_per_s"] / base,
        "same_loss_curve": same_curve,
        "loss_tolerance": LOSS_TOLERANCE,
        "mlp_b64_ratio": rows["mlp_b64_fp32"]["samples_per_s"] / base,
        "mlp_b64_fused_ratio": rows["mlp_b64_fp32_fused"]["samples_per_s"] / base,
        "unet_compiled_ratio": rows["unet_b64_fp32_fused_compiled"]["samples_per_s"] / base,
        "gemm_gflop_per_s": gemm_gflop_per_s,
        "fp32_ceiling_ratio": rows[BASELINE]["step_ms"] / 1000 / (rows[BASELINE]["gflop_per_step"] / gemm_gflop_per_s),
        "samples_for_loss": args.samples,
        "turns": args.turns,
        "threads": torch.get_num_threads(),
        "options": rows,
    }
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(result, indent=2))
    print(json.dumps({k: v for k, v in result.items() if k != "options"}))


if __name__ == "__main__":
    main()
