"""Per task: env steps per second, reset and restore time, expert success rate and mean length.

Steps use zero actions after a seeded reset; restore is reset_to() in the same instance;
experts run from EXPERT_STATES seeded initial states (no early exit on failure: up to the
task's horizon).

    python benchmarks/env_speed.py [TASK ...]   # ~5 min; writes results/env_speed.json
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np

from sime.envs import make_env
from sime.envs.demos import record_expert_episode
from sime.envs.experts import make_expert

OUT = Path(__file__).parent / "results"
TASKS = ["Lift", "Can", "Square", "Transport", "ToolHang", "pick-place-v3", "push-wall-v3", "reach-wall-v3"]
EXPERT_STATES = 50


def measure(task: str) -> dict:
    start = time.perf_counter()
    env = make_env(task)
    row = {"task": task, "make_s": time.perf_counter() - start}
    env.reset(seed=0)
    zero = np.zeros(env.action_space.shape, np.float32)
    start = time.perf_counter()
    for _ in range(100):
        env.step(zero)
    row["steps_per_s"] = 100 / (time.perf_counter() - start)
    start = time.perf_counter()
    for s in range(10):
        env.reset(seed=s)
    row["reset_ms"] = (time.perf_counter() - start) * 100
    state = env.unwrapped.get_state()
    start = time.perf_counter()
    for _ in range(10):
        env.unwrapped.reset_to(state)
    row["restore_ms"] = (time.perf_counter() - start) * 100
    try:
        expert = make_expert(task)
    except ValueError:
        row["expert"] = None
        return row
    lengths, wins = [], []
    for s in range(EXPERT_STATES):
        ep = record_expert_episode(env, expert, seed=10_000 + s, rng=np.random.default_rng(s))
        wins.append(ep.success)
        lengths.append(len(ep))
    row["expert"] = {
        "states": EXPERT_STATES,
        "success_rate": float(np.mean(wins)),
        "mean_length_success": float(np.mean([n for n, w in zip(lengths, wins) if w])) if any(wins) else None,
    }
    env.close()
    return row


def main(tasks: list[str]) -> None:
    rows = []
    for task in tasks or TASKS:
        rows.append(measure(task))
        print(json.dumps(rows[-1]), flush=True)
    OUT.mkdir(exist_ok=True)
    (OUT / "env_speed.json").write_text(json.dumps({"rows": rows}, indent=2))


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("tasks", nargs="*", help="tasks to measure (default: all)")
    main(parser.parse_args().tasks)
