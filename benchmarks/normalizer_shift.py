"""What refitting the normalizers does to a fine-tune's starting point.

A fine-tuned π1 loads π0's weights; unless ``keep_normalizers`` is set, training then refits the
min-max normalizers on the demos and the selected episodes, so the weights see inputs and targets
mapped otherwise than they learned. For each arm of one seed of a run folder this measures, from
the arm's round-0 collection and the run's selection: how far the kept episodes widen each
observation and action range, how many of their steps leave π0's range, and π0's diffusion
loss (fixed batches and noise) on the demos, on demos ∪ kept with π0's map, and with the refitted
map. Seconds on one core; it reads the run folder and trains nothing.

    python benchmarks/normalizer_shift.py runs/table1/Lift-5demos-unet_seed1 --seed 1

writes ``results/normalizer_shift/<run folder name>.json``.
"""

from __future__ import annotations

import argparse
import copy
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sime.config import ImproveConfig
from sime.diffusion import DiffusionPolicy, WindowDataset, load_policy
from sime.episodes import Episode
from sime.results import COLLECTION, POLICY, policy_folder
from sime.storage import read_hdf5

OUT = Path(__file__).parent / "results" / "normalizer_shift"
BATCHES, BATCH = 20, 256


def windows(policy: DiffusionPolicy, episodes: list[Episode]) -> WindowDataset:
    """``episodes`` cut into the windows ``policy`` trains on."""
    c = policy.config
    return WindowDataset(episodes, c.n_obs_steps, c.horizon, c.obs_keys, c.image_keys)


def mean_loss(policy: DiffusionPolicy, dataset: WindowDataset) -> float:
    """``policy``'s diffusion loss on ``dataset``: the same batch indices and noise for every policy."""
    generator = torch.Generator().manual_seed(0)
    policy.eval()
    with torch.no_grad():
        losses = [
            policy.compute_loss(
                *dataset.batch(torch.randint(0, len(dataset), (BATCH,), generator=generator)), generator=generator
            )
            for _ in range(BATCHES)
        ]
    return float(torch.stack(losses).mean())


def spans(data: torch.Tensor) -> np.ndarray:
    """Each dimension's range in ``data``; NaN where it is constant (the map then has scale 1)."""
    flat = data.reshape(-1, data.shape[-1]).double()
    width = (flat.max(0).values - flat.min(0).values).numpy()
    return np.where(width < 1e-4, np.nan, width)  # MinMaxNormalizer's eps


def arm_shift(pi0: DiffusionPolicy, demos: WindowDataset, demos_loss: float, data: WindowDataset, kept: int) -> dict[str, Any]:
    """The shift of one arm: ``data`` holds the demos then the arm's ``kept`` episodes."""
    refit = copy.deepcopy(pi0)
    refit.fit_normalizers(data.all_observations, data.all_actions)
    # the kept episodes' steps follow the demos' in the concatenated observations
    z = pi0.obs_normalizer.normalize(data.all_observations[len(demos.all_observations) :].float())
    outside = float((z.abs() > 1.0 + 1e-3).any(1).float().mean()) if kept else 0.0
    record: dict[str, Any] = {"kept": kept, "kept_steps_outside_pi0_obs_range": outside}
    for name, field in (("observations", "all_observations"), ("actions", "all_actions")):
        before, after = spans(getattr(demos, field)), spans(getattr(data, field))
        record[name] = {
            "span_ratio": [None if np.isnan(a) or np.isnan(b) else float(b / a) for a, b in zip(before, after)],
            "was_constant_now_varies": [int(i) for i in np.flatnonzero(np.isnan(before) & ~np.isnan(after))],
        }
    record["loss"] = {
        "demos_pi0_map": demos_loss,
        "demos_and_kept_pi0_map": mean_loss(pi0, data),
        "demos_and_kept_refitted_map": mean_loss(refit, data),
    }
    return record


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", type=Path, help="a run folder (sime improve, table1.py)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    config = ImproveConfig.from_file(args.run / "config.json")
    demos = read_hdf5(args.run / "demos.hdf5")
    pi0 = load_policy(args.run / policy_folder(args.seed, 0, "init") / POLICY)
    demo_windows = windows(pi0, demos)
    demos_loss = mean_loss(pi0, demo_windows)
    arms = {}
    for arm in config.arms:
        store = args.run / policy_folder(args.seed, 0, arm) / COLLECTION
        if not store.exists():
            print(f"skipping {arm}: {store} is not written yet")
            continue
        collected = read_hdf5(store)
        kept = config.selector(collected, demos)(collected)
        arms[arm] = arm_shift(pi0, demo_windows, demos_loss, windows(pi0, demos + kept), len(kept))
        print(arm, json.dumps(arms[arm]["loss"]), f"kept {arms[arm]['kept']}")
    OUT.mkdir(parents=True, exist_ok=True)
    out = OUT / f"{args.run.name}.json"
    record = {"run": str(args.run), "seed": args.seed, "batches": BATCHES, "batch_size": BATCH, "arms": arms}
    out.write_text(json.dumps(record, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
