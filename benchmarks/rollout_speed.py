"""Batched multi-attempt rollouts vs the straightforward loop, same task, policy and states.

Straightforward: one env, one policy call per chunk, one rollout after another
(collect(num_envs=1, asynchronous=False), torch's default threads). Batched: N envs
stepping together, one policy call per chunk for all of them, either in this process
(SyncVectorEnv) or one worker process each (AsyncVectorEnv, torch at 1 thread meanwhile).
There are more initial states than envs, as in the evaluation protocol (states × attempts).
Reports env steps per second, the speed-up over the straightforward loop, and the share
of wall time in the policy and in the simulator. Worker start-up is excluded (workers are
made before the clock starts, as the improve loop reuses them). The policy is the default
config, untrained, so that every episode runs to the step limit and all modes do equal work.

    python benchmarks/rollout_speed.py [TASK ...]   # default: Lift push-wall-v3; writes results/rollout_speed.json
"""

import argparse
import json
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
STATES, ATTEMPTS, STEPS, ENVS = 16, 2, 48, 8
MODES = (("straightforward", 1, False), ("batched_sync", ENVS, False), ("batched_async", ENVS, True))


def policy_for(task: str) -> DiffusionPolicy:
    demos = collect_demos(task, 2, progress=False)
    keys = tuple(demos[0].obs_keys)
    obs = np.concatenate([d.obs_array(keys) for d in demos])
    act = np.concatenate([d.actions for d in demos])
    torch.manual_seed(0)
    policy = DiffusionPolicy(obs_dim=obs.shape[1], action_dim=act.shape[1], obs_keys=keys)
    policy.fit_normalizers(torch.from_numpy(obs), torch.from_numpy(act))
    return policy.eval()


def run(task: str) -> dict:
    policy = policy_for(task)
    env_fn = partial(make_env, task, max_episode_steps=STEPS)
    result = {
        "task": task,
        "states": STATES,
        "attempts": ATTEMPTS,
        "steps_per_episode": STEPS,
        "envs": ENVS,
        "down_dims": list(policy.config.down_dims),
    }
    for mode, num_envs, asynchronous in MODES:
        envs = make_vector_env(env_fn, num_envs, ATTEMPTS, asynchronous)
        timing: dict = {}
        start = time.perf_counter()
        episodes = collect(policy, env_fn, STATES, ATTEMPTS, seed=0, envs=envs, timing=timing, progress=False)
        wall = time.perf_counter() - start
        envs.close()
        steps = sum(len(e) for e in episodes)
        result[mode] = {
            "wall_s": wall,
            "env_steps_per_s": steps / wall,
            "policy_share": timing["policy_s"] / wall,
            "env_share": timing["env_s"] / wall,
            "env_steps": steps,
        }
        print(task, mode, {k: round(v, 3) for k, v in result[mode].items()}, flush=True)
    for mode, _, _ in MODES[1:]:
        result[f"speedup_{mode}"] = result[mode]["env_steps_per_s"] / result["straightforward"]["env_steps_per_s"]
        print(task, mode, "speed-up", round(result[f"speedup_{mode}"], 2), flush=True)
    return result


def main(tasks: list[str]) -> None:
    rows = [run(t) for t in tasks or ["Lift", "push-wall-v3"]]
    OUT.mkdir(exist_ok=True)
    meta = {"torch_threads": torch.get_num_threads(), "torch": torch.__version__}
    (OUT / "rollout_speed.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("tasks", nargs="*", help="tasks to measure (default: Lift push-wall-v3)")
    main(parser.parse_args().tasks)
