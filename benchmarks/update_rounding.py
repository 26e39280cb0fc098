"""How far the library's fused AdamW moves a trained policy from torch's default AdamW.

Since 2026-12-16 17:31 (commit 7047914) :func:`sime.diffusion.train.train` updates with
:func:`~sime.diffusion.train.make_optimizer`'s fused AdamW; before, with torch's default
(one kernel per parameter). The two compute the same update in a different order of float
operations, so the weights part by rounding and the gap grows with the steps. A policy
trained before that commit is therefore not rebuilt bit for bit by today's code from the
same seed, data and steps, though its held-out loss is the same (``train_speed.json``).

This script trains the paper protocol's policy (MLP denoiser unless told) on a task's
scripted demos with :func:`~sime.diffusion.train.train`, once as the library does and once
with torch's default AdamW (``train_speed.torch_default_adamw``) in ``make_optimizer``'s
place, from the same seed, for each step count; plus the library's update twice
(``repeat_equal``: training itself is deterministic on one thread). Each record gives
whether the EMA weights are equal and their largest and relative gap.

    OMP_NUM_THREADS=1 python benchmarks/update_rounding.py [--task pick-place-wall-v3] [--steps 300 3000]
    # writes results/update_rounding.json; ~4 minutes on one core
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import json
import tempfile
from pathlib import Path
from unittest.mock import patch

import torch
from train_speed import torch_default_adamw

from sime.diffusion import DiffusionPolicy, DiffusionPolicyConfig, WindowDataset
from sime.envs.demos import write_demos
from sime.protocol import paper_config
from sime.storage import read_hdf5

OUT = Path(__file__).parent / "results" / "update_rounding.json"
# the module, not the function sime.diffusion re-exports under the same name
training = importlib.import_module("sime.diffusion.train")


def trained_weights(episodes, policy_kwargs: dict, config: training.TrainConfig) -> dict[str, torch.Tensor]:
    policy_config = DiffusionPolicyConfig.for_episodes(episodes, **policy_kwargs)
    dataset = WindowDataset(
        episodes, policy_config.n_obs_steps, policy_config.horizon, policy_config.obs_keys, policy_config.image_keys
    )
    torch.manual_seed(config.seed)
    return training.train(DiffusionPolicy(policy_config), dataset, config, progress=False).state_dict()


def gap(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> dict[str, float | bool]:
    floats = [k for k in a if a[k].is_floating_point()]
    diff = torch.cat([(a[k] - b[k]).flatten() for k in floats])
    norm = torch.cat([a[k].flatten() for k in floats]).norm()
    return {
        "equal": all(torch.equal(a[k], b[k]) for k in a),
        "max_abs": float(diff.abs().max()),
        "relative_l2": float(diff.norm() / norm),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="pick-place-wall-v3")
    parser.add_argument("--demos", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--denoiser", default="mlp", choices=["mlp", "unet"])
    parser.add_argument("--steps", type=int, nargs="+", default=[300, 3000])
    args = parser.parse_args()
    torch.set_num_threads(1)
    config = paper_config(args.task)
    policy_kwargs = {**config.policy, "denoiser": args.denoiser}
    with tempfile.TemporaryDirectory() as tmp:
        episodes = read_hdf5(write_demos(args.task, args.demos, Path(tmp) / "demos.hdf5", seed=args.seed, progress=False))
    records = []
    for steps in args.steps:
        train_config = dataclasses.replace(config.train, iterations=steps, seed=args.seed)
        fused = trained_weights(episodes, policy_kwargs, train_config)
        with patch.object(training, "make_optimizer", torch_default_adamw):
            default = trained_weights(episodes, policy_kwargs, train_config)
        record = {"steps": steps, "fused_vs_default": gap(fused, default)}
        if steps == min(args.steps):
            record["repeat_equal"] = gap(fused, trained_weights(episodes, policy_kwargs, train_config))["equal"]
        records.append(record)
        print(json.dumps(record))
    summary = {"task": args.task, "demos": args.demos, "seed": args.seed, "denoiser": args.denoiser}
    OUT.write_text(json.dumps({**summary, "records": records}, indent=2) + "\n")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
