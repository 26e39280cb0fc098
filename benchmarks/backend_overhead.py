"""What one batched env step costs through each rollout backend, and what that means for a cluster.

Measured side by side in one run on this machine: one batched step through local worker
processes (gymnasium's AsyncVectorEnv) against Ray actors, same env, same workers; a bare
Ray actor call (no env), which is Ray's own round trip; and the driver's batched policy call
(Table I's MLP policy, DDIM 20 steps, one thread) at growing batch sizes.

From these and the simulators' step costs (results/env_speed.json), ``scaling`` is the table
on paper that the Ray backend implies: M nodes of C cores each run M·C actors, one env per
core, and the driver batches the policy over all of them once per chunk of K actions, so a
step of the whole batch takes about t_sim + t_round_trip + t_policy(M·C) / K, and the driver
becomes the bottleneck where t_policy(M·C) / K passes t_sim + t_round_trip. The round trip
is taken two ways: as measured here, where 4 actors and the driver share 2 cores, and as a
bare call to one actor, which is what a cluster with a core per actor pays.

    OMP_NUM_THREADS=1 python benchmarks/backend_overhead.py      # writes results/backend_overhead.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from sime.diffusion import DiffusionPolicy
from sime.envs import rollout_env_factory
from sime.rollout import make_vector_env

OUT = Path(__file__).parent / "results" / "backend_overhead.json"
# Simulator ms per step (results/env_speed.json, results/image_speed.json) and mean steps per
# episode: pick-place-wall, Table I seed 0's collections (386 + 397 episodes, 0.58 success,
# 300-step limit: 206 steps); Lift, the paper's pi0 success 0.78 at the expert's 49 steps
# (results/strategies.json) with failures running Table I's 200-step limit: 82 steps.
TASKS = {"Lift": {"sim_ms": 14.6, "episode_steps": 82}, "pick-place-wall-v3": {"sim_ms": 2.5, "episode_steps": 206}}
CHUNK = 20  # actions per policy call under the paper protocol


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


def bare_call_ms(workers: int, calls: int) -> float:
    """Ray's round trip alone: one call to each of ``workers`` actors that returns a small array."""
    import ray

    @ray.remote
    class Echo:
        def step(self, action):
            return np.zeros(39, np.float32), 0.0, False, False, {}

    actors = [Echo.remote() for _ in range(workers)]
    ray.get([a.step.remote(None) for a in actors])
    start = time.perf_counter()
    for _ in range(calls):
        ray.get([a.step.remote(np.zeros(4, np.float32)) for a in actors])
    elapsed = (time.perf_counter() - start) / calls * 1000
    for a in actors:
        ray.kill(a)
    return elapsed


def policy_ms(batches: list[int], repeats: int = 3) -> dict[int, float]:
    """The driver's batched call: Table I's MLP policy (pick-place-wall sizes), DDIM 20 steps."""
    torch.set_num_threads(1)
    policy = DiffusionPolicy(obs_dim=39, action_dim=4, denoiser="mlp", n_obs_steps=1, horizon=CHUNK, n_action_steps=CHUNK)
    policy.fit_normalizers(torch.randn(100, 39), torch.randn(100, 4))
    out = {}
    for batch in batches:
        obs = torch.zeros(batch, 1, 39)
        policy.predict_action(obs)
        start = time.perf_counter()
        for _ in range(repeats):
            policy.predict_action(obs)
        out[batch] = (time.perf_counter() - start) / repeats * 1000
    return out


def scaling(round_trip_ms: float, policy: dict[int, float], cores: int = 16) -> list[dict[str, float]]:
    """Episodes per hour against nodes (``cores`` actors each), from the measured costs."""
    rows = []
    sizes = np.array(sorted(policy))
    for nodes in (1, 2, 4, 8, 16, 32):
        actors = nodes * cores
        if actors <= sizes[-1]:
            call = float(np.interp(actors, sizes, [policy[b] for b in sizes]))
        else:  # beyond the largest measured batch: linear in the batch
            call = policy[int(sizes[-1])] * actors / sizes[-1]
        row: dict[str, float] = {"nodes": nodes, "actors": actors, "policy_ms_per_step": call / CHUNK}
        for task, cost in TASKS.items():
            step = cost["sim_ms"] + round_trip_ms + call / CHUNK
            row[f"{task}_episodes_per_h"] = 3600e3 * actors / (cost["episode_steps"] * step)
            row[f"{task}_policy_share"] = call / CHUNK / step
        rows.append(row)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="pick-place-wall-v3", choices=sorted(TASKS))
    parser.add_argument("--workers", type=int, default=4)
    parser.add_argument("--steps", type=int, default=200)
    args = parser.parse_args()
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    record = {"task": args.task, "workers": args.workers, "steps": args.steps}
    for backend in ("local", "ray"):
        record[backend] = step_ms(backend, args.task, args.workers, args.steps)
    record["ray_over_local"] = record["ray"]["step_ms"] / record["local"]["step_ms"]
    record["ray_bare_call_ms"] = {w: bare_call_ms(w, args.steps) for w in (1, args.workers)}
    record["policy_ms"] = policy_ms([16, 64, 256, 512])
    # Ray's part of a step, two ways: as measured here, with more actors than free cores (the
    # whole step less the simulator's), and with a core per actor (a bare call to one actor)
    oversubscribed = max(record["ray"]["step_ms"] - TASKS[args.task]["sim_ms"], record["ray_bare_call_ms"][1])
    record["ray_round_trip_ms"] = {"oversubscribed": oversubscribed, "core_per_actor": record["ray_bare_call_ms"][1]}
    record["scaling"] = {name: scaling(ms, record["policy_ms"]) for name, ms in record["ray_round_trip_ms"].items()}
    OUT.write_text(json.dumps(record, indent=2))
    print(json.dumps(record, indent=2))


if __name__ == "__main__":
    main()
