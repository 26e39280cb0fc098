"""What image observations cost on this CPU: rendering, the ResNet-18 encoder, a training step.

Measures, in one run so that ratios compare like with like:
- env step with and without cameras (robosuite Lift with agentview + eye-in-hand, and
  Meta-World pick-place-wall with corner), at ``--size`` pixels;
- the two-camera ImageEncoder's forward at batch 1 and 8 (inference), in float32 and
  under bfloat16 autocast;
- its forward + backward + AdamW step at batch 64, the bulk of an image policy's training step.

    OMP_NUM_THREADS=1 python benchmarks/image_speed.py        # writes results/image_speed.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from sime.diffusion.vision import ImageEncoder
from sime.envs import make_env

OUT = Path(__file__).parent / "results" / "image_speed.json"


def ms_per_call(fn, repeats: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats * 1000


def env_step_ms(task: str, cameras: tuple[str, ...], size: int, steps: int) -> float:
    env = make_env(task, cameras=cameras, image_size=size) if cameras else make_env(task)
    env.reset(seed=0)
    zero = np.zeros(env.action_space.shape, np.float32)
    result = ms_per_call(lambda: env.step(zero), steps)
    env.close()
    return result


def encoder_batch(batch: int, size: int) -> dict[str, torch.Tensor]:
    images = {k: torch.randint(0, 256, (batch, 1, size, size, 3), dtype=torch.uint8) for k in CAMERAS}
    return {**images, "state": torch.randn(batch, 1, 9)}


CAMERAS = ("agentview_image", "robot0_eye_in_hand_image")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--size", type=int, default=84)
    parser.add_argument("--steps", type=int, default=30)
    args = parser.parse_args()
    torch.manual_seed(0)
    record: dict = {"image_size": args.size, "threads": torch.get_num_threads()}
    record["lift_step_ms"] = {
        "no_camera": env_step_ms("Lift", (), args.size, args.steps),
        "agentview+eye_in_hand": env_step_ms("Lift", ("agentview", "robot0_eye_in_hand"), args.size, args.steps),
    }
    record["pick_place_wall_step_ms"] = {
        "no_camera": env_step_ms("pick-place-wall-v3", (), args.size, args.steps),
        "corner": env_step_ms("pick-place-wall-v3", ("corner",), args.size, args.steps),
    }
    encoder = ImageEncoder(CAMERAS, state_dim=9, n_obs_steps=1).eval()
    record["encoder_parameters"] = sum(p.numel() for p in encoder.parameters())
    inference = {}
    for batch in (1, 8):
        obs = encoder_batch(batch, args.size)
        with torch.inference_mode():
            inference[f"batch{batch}_fp32_ms"] = ms_per_call(lambda obs=obs: encoder(obs), 10)
            with torch.autocast("cpu", dtype=torch.bfloat16):
                inference[f"batch{batch}_bf16_ms"] = ms_per_call(lambda obs=obs: encoder(obs), 10)
    record["encoder_inference"] = inference
    train = encoder.train()
    optimizer = torch.optim.AdamW(train.parameters(), lr=1e-4)
    obs = encoder_batch(64, args.size)

    def step(bf16: bool) -> None:
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            loss = train(obs).float().pow(2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    record["encoder_train_step_batch64_ms"] = {
        "fp32": ms_per_call(lambda: step(False), 3, warmup=1),
        "bf16": ms_per_call(lambda: step(True), 3, warmup=1),
    }
    OUT.write_text(json.dumps(record, indent=2))
    print(json.dumps(record, indent=2))


if __name__ == "__main__":
    main()
