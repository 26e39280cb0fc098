"""Whether one reset seed gives one initial state in every process, per task.

A collection spreads a state's attempts over worker processes, each with its own env
instance, so ``reset(seed=s)`` must be a function of ``s`` alone across instances, not only
within one (which ``MultiAttemptWrapper`` checks). This builds fresh instances of each
task (four by default), resets them with the same seeds, and records the largest difference
between their first observations and how many distinct model XMLs they built. For the RoboMimic tasks it
does so twice: with the model seeded (``model_seed=0``, the default) and unseeded
(``model_seed=None``, how every rollout worker built its env before 2026-12-24), so the
record shows what the seed removes. Writes ``results/reset_determinism/reset_determinism.json``.

    OMP_NUM_THREADS=1 python benchmarks/reset_determinism.py                  # every task, 20 seeds
    OMP_NUM_THREADS=1 python benchmarks/reset_determinism.py Lift --seeds 100
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from sime.envs import all_tasks, make_env
from sime.envs.robomimic import TASKS as ROBOMIMIC_TASKS
from sime.wrappers import max_abs_difference

OUT = Path(__file__).parent / "results" / "reset_determinism"


def model_xml(env) -> str | None:
    state = env.unwrapped.get_state()
    return state.get("model") if isinstance(state, dict) else None


def compare(task: str, seeds: list[int], instances: int, **kwargs) -> dict:
    """``instances`` fresh instances of ``task``, reset with each seed: how far apart they start."""
    envs = [make_env(task, **kwargs) for _ in range(instances)]
    firsts = [[env.reset(seed=s)[0] for s in seeds] for env in envs]
    gaps = np.array([max(max_abs_difference(other[j], firsts[0][j]) for other in firsts) for j in range(len(seeds))])
    models = {model_xml(env) for env in envs}
    for env in envs:
        env.close()
    return {
        "max_first_obs_gap": float(gaps.max()),
        "states_apart": int((gaps > 0).sum()),
        "states": len(seeds),
        "instances": instances,
        "distinct_models": None if models == {None} else len(models),  # None: the env keeps no model XML
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("tasks", nargs="*", help="tasks (default: every RoboMimic task and the Meta-World wall tasks)")
    parser.add_argument("--seeds", type=int, default=20, help="reset seeds per task")
    parser.add_argument("--instances", type=int, default=4, help="fresh instances per task")
    args = parser.parse_args()
    tasks = args.tasks or [*ROBOMIMIC_TASKS, *(t for t in all_tasks() if t.endswith("-wall-v3"))]
    seeds = np.random.default_rng(0).integers(0, 2**31 - 1, args.seeds).tolist()
    records = []
    for task in tasks:
        configs = {"seeded": {"model_seed": 0}, "unseeded": {"model_seed": None}} if task in ROBOMIMIC_TASKS else {"": {}}
        for name, kwargs in configs.items():
            tick = time.perf_counter()
            record = {"task": task, "model": name or "n/a", **compare(task, seeds, args.instances, **kwargs)}
            record["wall_s"] = round(time.perf_counter() - tick, 1)
            print(json.dumps(record))
            records.append(record)
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / "reset_determinism.json"
    path.write_text(json.dumps({"seeds": args.seeds, "records": records}, indent=2))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
