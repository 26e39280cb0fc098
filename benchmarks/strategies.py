"""Per task and strategy: the scripted expert's success alone, and each strategy's share in a demo set.

Each strategy plays ``--states`` seeded initial states on its own (nuisance off, the
default); then ``--demos`` demonstrations are collected as ``sime demos`` collects them
(one strategy drawn per demonstration) and their strategies counted. Results accumulate
per task in ``results/strategies.json``, so tasks can be run one at a time.

    OMP_NUM_THREADS=1 python benchmarks/strategies.py [TASK ...] [--states 50] [--demos 20]
    # Lift, Can, Square and the three Meta-World wall tasks: about 15 minutes on one core
"""

from __future__ import annotations

import argparse
import collections
import json
import time
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from sime.envs import make_env
from sime.envs.demos import collect_demos, record_expert_episode
from sime.envs.experts import make_expert

OUT = Path(__file__).parent / "results" / "strategies.json"
TASKS = ["Lift", "Can", "Square", "reach-wall-v3", "pick-place-wall-v3", "push-wall-v3"]


def measure(task: str, states: int, demos: int) -> dict:
    env = make_env(task)
    row: dict = {"task": task, "states": states, "strategies": {}}
    for strategy in make_expert(task).strategies:
        expert = make_expert(task, strategy=strategy)
        start = time.perf_counter()
        episodes = [
            record_expert_episode(env, expert, seed=10_000 + s, rng=np.random.default_rng(s))
            for s in tqdm(range(states), desc=f"{task} {strategy}", leave=False)
        ]
        wins = [ep for ep in episodes if ep.success]
        row["strategies"][strategy] = {
            "success_rate": len(wins) / states,
            "mean_length_success": float(np.mean([len(ep) for ep in wins])) if wins else None,
            "seconds": time.perf_counter() - start,
        }
    env.close()
    drawn = collections.Counter(ep.metadata["strategy"] for ep in collect_demos(task, demos, seed=0, progress=False))
    row["demo_set"] = {"demos": demos, "seed": 0, "share": {k: drawn[k] / demos for k in sorted(drawn)}}
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("tasks", nargs="*", default=TASKS, help=f"tasks (default: {' '.join(TASKS)})")
    parser.add_argument("--states", type=int, default=50, help="seeded initial states per strategy")
    parser.add_argument("--demos", type=int, default=20, help="demonstrations in the demo set whose strategy shares are counted")
    args = parser.parse_args()
    results = json.loads(OUT.read_text()) if OUT.exists() else {}
    for task in args.tasks:
        results[task] = measure(task, args.states, args.demos)
        print(json.dumps(results[task]), flush=True)
        OUT.parent.mkdir(parents=True, exist_ok=True)
        OUT.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
