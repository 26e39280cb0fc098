"""Training throughput of the reference policy's denoisers, side by side in one run.

Options (all the ``paper`` chunking: 1 observation step, 20-action chunks, Lift's 19-d
observation and 7-d action): the default U-Net (32-64-128) at batch 64 in float32 — the
baseline — at batch 256, at batch 256 under bf16 autocast, and the MLP denoiser at batch 64
and 256. Steps of all options are timed in turns (order reversed every other turn), so
that load on this shared machine hits them alike; samples/s is batch ÷ median step time.
Then each option trains from the same initialization on the same samples count
(``--samples``) of synthetic chunks, and its loss on a fixed held-out batch (fixed noise
and timesteps) is recorded: a faster option must reach the same loss for equal samples.

    OMP_NUM_THREADS=1 python benchmarks/train_speed.py [--turns 15] [--samples 64000]
    # writes results/train_speed.json; about 10 minutes on one core
"""

from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import time
from pathlib import Path

import torch

from sime import DiffusionPolicy

OUT = Path(__file__).parent / "results" / "train_speed.json"
SHAPE = dict(obs_dim=19, action_dim=7, n_obs_steps=1, horizon=20, n_action_steps=20)
OPTIONS = {
    "unet_b64_fp32": ({}, 64, False),
    "unet_b256_fp32": ({}, 256, False),
    "unet_b256_bf16": ({}, 256, True),
    "mlp_b64_fp32": ({"denoiser": "mlp"}, 64, False),
    "mlp_b256_fp32": ({"denoiser": "mlp"}, 256, False),
}
BASELINE = "unet_b64_fp32"


def synthetic_data(n: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Chunks that depend smoothly on the observation, so that the loss can fall."""
    gen = torch.Generator().manual_seed(seed)
    obs = torch.rand(n, 1, SHAPE["obs_dim"], generator=gen) * 2 - 1
    phase = torch.linspace(0, 3, SHAPE["horizon"])[None, :, None]
    actions = torch.sin(phase + obs[:, :, : SHAPE["action_dim"]]) * obs[:, :, -1:].sign()
    return obs, actions


class Trainer:
    def __init__(self, kwargs: dict, batch: int, bf16: bool, obs: torch.Tensor, actions: torch.Tensor):
        torch.manual_seed(0)
        self.policy = DiffusionPolicy(**SHAPE, **kwargs)
        self.policy.fit_normalizers(obs.flatten(0, 1), actions.flatten(0, 1))
        self.optimizer = torch.optim.AdamW(self.policy.parameters(), lr=3e-4, betas=(0.95, 0.999))
        self.batch, self.bf16, self.obs, self.actions = batch, bf16, obs, actions
        self.generator = torch.Generator().manual_seed(1)

    def step(self) -> float:
        index = torch.randint(0, len(self.obs), (self.batch,), generator=self.generator)
        autocast = torch.autocast("cpu", dtype=torch.bfloat16) if self.bf16 else contextlib.nullcontext()
        with autocast:
            loss = self.policy.compute_loss(self.obs[index], self.actions[index], generator=self.generator)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        return float(loss)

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
    trainers = {name: Trainer(kw, b, bf16, obs, actions) for name, (kw, b, bf16) in OPTIONS.items()}
    for trainer in trainers.values():
        trainer.step()
    times = {name: [] for name in trainers}
    for turn in range(args.turns):
        for name, trainer in list(trainers.items())[:: 1 if turn % 2 else -1]:
            start = time.perf_counter()
            trainer.step()
            times[name].append(time.perf_counter() - start)
    rows = {}
    for name, trainer in trainers.items():
        step_s = statistics.median(times[name])
        rows[name] = {
            "batch": trainer.batch,
            "bf16": trainer.bf16,
            "step_ms": step_s * 1000,
            "samples_per_s": trainer.batch / step_s,
            "parameters": sum(p.numel() for p in trainer.policy.parameters()),
        }
    for name, (kw, batch, bf16) in OPTIONS.items():
        trainer = Trainer(kw, batch, bf16, obs, actions)
        for _ in range(args.samples // batch):
            trainer.step()
        rows[name]["held_out_loss"] = trainer.held_out_loss(test_obs, test_actions)
        print(name, json.dumps(rows[name]), flush=True)
    base = rows[BASELINE]["samples_per_s"]
    unet = max((n for n in rows if n.startswith("unet")), key=lambda n: rows[n]["samples_per_s"])
    result = {
        "baseline": BASELINE,
        "baseline_samples_per_s": base,
        "best_unet": unet,
        "samples_per_s": rows[unet]["samples_per_s"],
        "ratio": rows[unet]["samples_per_s"] / base,
        "mlp_b64_ratio": rows["mlp_b64_fp32"]["samples_per_s"] / base,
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
