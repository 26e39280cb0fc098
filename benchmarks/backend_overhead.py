"""What one batched env step costs through each rollout backend: local worker processes
(gymnasium's AsyncVectorEnv) against Ray actors on this machine, same env, same workers.

The difference is the backend's round trip per step, which a real simulator step (robosuite
Lift about 11 ms here, Meta-World 1-3 ms) and the policy call per chunk amortize.

    OMP_NUM_THREADS=1 python benchmarks/backend_overhead.py      # writes results/backend_overhead.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from sime.envs import rollout_env_factory
from sime.rollout import make_vector_env

OUT = Path(__file__).parent / "results" / "backend_overhead.json"


def step_ms(backend: str, task: str, workers: int, steps: int) -> dict[str, float]:
    start = time.perf_counter()
    envs = make_vector_env(rollout_env_factory(task, max_episode_steps=10 * steps), workers, 1, backend=backend)
    made = time.perf_counter() - start
    envs.reset(seed=list(range(workers)))
    actions = np.zeros((workers, *envs.single_action_space.shape), np.float32)
    for _ in range(5):
        envs.step(actions)
    start = time.perf_counter()
    for _ in range(steps):
        envs.step(actions)
    result = {"start_s": made, "step_ms": (time.perf_counter() - start) / steps * 1000}
    envs.close()
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="pick-place-wall-v3")
    parser.add_argument("--workers", type=int, default=4)
    parser.add_argument("--steps", type=int, default=200)
    args = parser.parse_args()
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    record = {"task": args.task, "workers": args.workers, "steps": args.steps}
    for backend in ("local", "ray"):
        record[backend] = step_ms(backend, args.task, args.workers, args.steps)
    record["ray_over_local"] = record["ray"]["step_ms"] / record["local"]["step_ms"]
    OUT.write_text(json.dumps(record, indent=2))
    print(json.dumps(record, indent=2))


if __name__ == "__main__":
    main()
