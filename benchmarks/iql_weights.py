"""What IQL's intra-demo weights w_t = exp((V_{t+H} − V_t)/β) look like on a finished run.

The selection table's "SR < 0.5 plus IQL" row changed π1′ by about one point. This reads a
run folder's demos and round-0 SIME collection (no simulation), refits the loop's IQL value
(the run's ``iql`` config, so the same V the loop fitted) on two pools, and reports the
distribution of the weights it gives the selected episodes, and their mean on the steps
whose gripper command dithers (``failure_modes.indecisive_steps``) against the rest:

* ``selected``: demos ∪ the selected successes, what the loop fits (``ImproveConfig.selector``);
* ``collected``: demos ∪ every collected rollout, failures included, so that V has outcomes
  to tell apart.

With a sparse 0/1 success reward V lies in [0, 1], so w_t can never leave
[exp(−1/β), exp(1/β)] ([0.72, 1.40] at the default β = 3), whatever V learns: the record
gives that bound beside the measured spread, and V at the first step of successful and of
failed rollouts (how much V separates them). Writes ``results/iql_weights/<run>.json``.

    OMP_NUM_THREADS=1 python benchmarks/iql_weights.py runs/ablations/pick-place-wall-v3_seed0_selection_sr_iql
    OMP_NUM_THREADS=1 python benchmarks/iql_weights.py runs/ablations/pick-place-wall-v3_seed0_selection_sr_iql \
        --iterations 20000 --discount 0.99                  # a longer fit, a shorter horizon
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
from failure_modes import indecisive_steps

from sime import selection
from sime.config import ImproveConfig
from sime.episodes import Episode
from sime.results import COLLECTION, policy_folder
from sime.storage import read_hdf5
from sime.value import fit_value, segment_weights

HERE = Path(__file__).parent
OUT = HERE / "results" / "iql_weights"


def weight_stats(weights: np.ndarray) -> dict[str, float]:
    top = np.sort(weights)[::-1][: max(1, len(weights) // 10)]
    return {
        "steps": int(len(weights)),
        "mean": float(weights.mean()),
        "min": float(weights.min()),
        "p10": float(np.percentile(weights, 10)),
        "median": float(np.median(weights)),
        "p90": float(np.percentile(weights, 90)),
        "max": float(weights.max()),
        "top10pct_share_of_weight": float(top.sum() / weights.sum()),  # 0.10 for uniform weights
    }


def pool_record(config: ImproveConfig, pool: list[Episode], kept: list[Episode], collected: list[Episode]) -> dict:
    keys = pool[0].state_keys
    start = time.time()
    value = fit_value(pool, config.iql, keys)
    weights = np.concatenate([segment_weights(value.value(e.obs_array(keys)).numpy(), config.horizon, config.beta) for e in kept])
    first = {ok: [float(value.value(e.obs_array(keys)[:1])[0]) for e in collected if e.success == ok] for ok in (True, False)}
    dithering = indecisive_steps(kept)
    return {
        "pool_episodes": len(pool),
        "fit_s": round(time.time() - start, 1),
        "weights": weight_stats(weights),
        # whether V down-weights the gripper dithering that exploration adds (failure_modes.py)
        "indecisive_gripper_steps": int(dithering.sum()),
        "mean_weight_indecisive_gripper_steps": float(weights[dithering].mean()) if dithering.any() else None,
        "mean_weight_other_steps": float(weights[~dithering].mean()),
        "v_first_step": {"successes": float(np.mean(first[True])), "failures": float(np.mean(first[False] or [np.nan]))},
    }


def run_record(run: Path, iql: dict) -> dict:
    config = ImproveConfig.from_file(run / "config.json")
    config = dataclasses.replace(config, iql=dataclasses.replace(config.iql, **iql))
    seed = config.seeds[0]
    demos = read_hdf5(run / "demos.hdf5")
    collected = read_hdf5(run / policy_folder(seed, 0, "sime") / COLLECTION)
    kept = selection.by_name(config.selection, config.threshold, collected)(collected)
    if not kept:
        raise SystemExit(f"{run}: the selection kept nothing, so there is nothing to weight")
    return {
        "run": str(run),
        "task": config.task,
        "seed": seed,
        "selected": len(kept),
        "beta": config.beta,
        "horizon": config.horizon,
        "iql": config.to_dict()["iql"],
        "bound": [float(np.exp(-1 / config.beta)), float(np.exp(1 / config.beta))],
        "pools": {
            "selected": pool_record(config, kept + demos, kept, collected),
            "collected": pool_record(config, list(collected) + demos, kept, collected),
        },
    }


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path, help="a run folder with demos.hdf5 and a round-0 SIME collection")
    parser.add_argument("--iterations", type=int, help="IQL gradient steps instead of the run's")
    parser.add_argument("--discount", type=float, help="IQL discount instead of the run's")
    args = parser.parse_args()
    iql = {k: v for k, v in (("iterations", args.iterations), ("discount", args.discount)) if v is not None}
    record = run_record(args.run, iql)
    OUT.mkdir(parents=True, exist_ok=True)
    out = OUT / (args.run.name + "".join(f"_{k}{v}" for k, v in iql.items()) + ".json")
    out.write_text(json.dumps(record, indent=2))
    print(json.dumps(record, indent=2))
    print(f"wrote {out}")
