"""Whether a run's round-0 collection plays back bit for bit: the same states twice.

A collection's episodes are meant to depend only on (seed, state, attempt), so that a killed
run resumes into the episodes an uninterrupted one plays and ablation variants can share a
collection. This plays the first ``--states`` states of a run folder's round-0 collection
(its ``config.json``: task, exploration, collection seed) ``--attempts`` times each with the
run's π0, twice, each time on fresh worker processes, and compares the two plays episode for
episode: actions and observations equal bit for bit, and outcome. Writes
``results/replay/<run>_seed<seed>.json``.

    OMP_NUM_THREADS=1 python benchmarks/replay.py runs/table1/Lift-5demos-unet_seed2 --seed 2
    OMP_NUM_THREADS=1 python benchmarks/replay.py runs/table1/pick-place-wall-v3-unet_seed2 --seed 2 --states 6
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from ablations import pi0_path

from sime.config import ImproveConfig
from sime.diffusion.train import load_policy
from sime.envs import rollout_env_factory
from sime.loop import collection_seed
from sime.rollout import collect

OUT = Path(__file__).parent / "results" / "replay"


def same_episode(a, b) -> bool:
    return (
        a.key == b.key
        and np.array_equal(a.actions, b.actions)
        and a.observations.keys() == b.observations.keys()
        and all(np.array_equal(a.observations[k], b.observations[k]) for k in a.observations)
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path, help="a run folder with config.json and seed<seed>/round0/init/policy.pt")
    parser.add_argument("--seed", type=int, default=0, help="the run's training seed")
    parser.add_argument("--states", type=int, default=4, help="initial states to play")
    parser.add_argument("--attempts", type=int, default=2, help="attempts per state (spread over the workers)")
    args = parser.parse_args()
    cfg = ImproveConfig.from_file(args.run / "config.json")
    policy_path = args.run / pi0_path(args.seed)
    if not policy_path.exists():
        raise SystemExit(f"{args.run} has no π0 at {policy_path}")
    policy = load_policy(policy_path)
    env_fn = rollout_env_factory(cfg.task, cfg.max_episode_steps, cfg.cameras, cfg.image_size)
    plays, tick = [], time.perf_counter()
    for _ in range(2):
        plays.append(collect(policy, env_fn, args.states, args.attempts, cfg.exploration, collection_seed(0), num_envs=2))
    record = {
        "run": str(args.run),
        "seed": args.seed,
        "task": cfg.task,
        "exploration": cfg.exploration.describe(),
        "states": args.states,
        "attempts": args.attempts,
        "episodes": len(plays[0]),
        "identical": sum(same_episode(a, b) for a, b in zip(*plays)),
        "same_outcome": sum(a.success == b.success for a, b in zip(*plays)),
        "successes": [sum(e.success for e in play) for play in plays],
        "wall_s": round(time.perf_counter() - tick, 1),
    }
    print(json.dumps(record))
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / f"{args.run.name}_seed{args.seed}.json").write_text(json.dumps(record, indent=2))


if __name__ == "__main__":
    main()
