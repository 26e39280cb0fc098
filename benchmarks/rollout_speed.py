"""Batched multi-attempt rollouts vs the straightforward loop, same task, policy and states.

Straightforward: one env, one policy call per chunk, one rollout after another
(collect(num_envs=1, asynchronous=False)). Batched: N worker processes stepping together,
one policy call per chunk for all of them. Reports env steps per second, the speed-up and
the share of wall time in the policy and in the simulator. Worker start-up is excluded
(workers are made before the clock starts, as the improve loop reuses them).

    python benchmarks/rollout_speed.py [TASK ...]   # default: Lift push-wall-v3; writes results/rollout_speed.json
"""

import json
import sys
import time
from functools import partial
from pathlib import Path

import numpy as np
import torch

from sime import DiffusionPolicy
from sime.envs import make_env
from sime.envs.demos import collect_demos
from sime.rollout import collect, make_vector_env

OUT = Path(__file__).parent / "results"
STATES, ATTEMPTS, STEPS, WORKERS = 4, 4, 80, 8


def policy_for(task: str) -> DiffusionPolicy:
    demos = collect_demos(task, 2, progress=False)
    keys = tuple(demos[0].obs_keys)
    obs = np.concatenate([d.obs_array(keys) for d in demos])
    act = np.concatenate([d.actions for d in demos])
    torch.manual_seed(0)
    policy = DiffusionPolicy(obs_dim=obs.shape[1], action_dim=act.shape[1], obs_keys=keys)
    policy.fit_normalizers(torch.from_numpy(obs), torch.from_numpy(act))
    return policy.eval()  # untrained: episodes run to the step limit, so both modes do equal work


def run(task: str) -> dict:
    policy = policy_for(task)
    env_fn = partial(make_env, task, max_episode_steps=STEPS)
    result = {"task": task, "states": STATES, "attempts": ATTEMPTS, "steps_per_episode": STEPS, "workers": WORKERS}
    for mode, workers, asynchronous in (("straightforward", 1, False), ("batched", WORKERS, True)):
        envs = make_vector_env(env_fn, workers, ATTEMPTS, asynchronous)
        timing: dict = {}
        start = time.perf_counter()
        episodes = collect(policy, env_fn, STATES, ATTEMPTS, seed=0, envs=envs, timing=timing, progress=False)
        wall = time.perf_counter() - start
        envs.close()
        steps = sum(len(e) for e in episodes)
        result[mode] = {"wall_s": wall, "env_steps_per_s": steps / wall, "policy_share": timing["policy_s"] / wall,
                        "env_share": timing["env_s"] / wall, "env_steps": steps}
        print(task, mode, {k: round(v, 3) for k, v in result[mode].items()}, flush=True)
    result["speedup"] = result["batched"]["env_steps_per_s"] / result["straightforward"]["env_steps_per_s"]
    print(task, "speed-up", round(result["speedup"], 2), flush=True)
    return result


def main(tasks: list[str]) -> None:
    rows = [run(t) for t in tasks or ["Lift", "push-wall-v3"]]
    OUT.mkdir(exist_ok=True)
    meta = {"torch_threads": torch.get_num_threads(), "policy": "default DiffusionPolicyConfig (down_dims 64,128,256)"}
    (OUT / "rollout_speed.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))


if __name__ == "__main__":
    main(sys.argv[1:])
