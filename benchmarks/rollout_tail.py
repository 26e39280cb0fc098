"""How much of a collection's wall time its tail takes: the time after 90 % of episodes ended.

With one worker per initial state, a state whose attempts all run long keeps its worker busy
after the others have finished; spreading each state's attempts over the workers
(sime.rollout) should shrink that tail. This times one collection of a trained policy and
records when every episode ended, then writes the record under ``--label`` into
``results/rollout_tail.json``. Run it once per code version to compare, e.g. the commit
before the spreading change (checked out in /tmp/old) against this one:

    PYTHONPATH=/tmp/old OMP_NUM_THREADS=1 python benchmarks/rollout_tail.py POLICY --label state_per_worker
    OMP_NUM_THREADS=1 python benchmarks/rollout_tail.py POLICY --label spread_attempts

With a balanced schedule the last 10 % of episodes take about 10 % of the time, plus the
length of one episode.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from sime.diffusion import load_policy
from sime.envs import rollout_env_factory
from sime.rollout import collect
from sime.storage import EpisodeStore

OUT = Path(__file__).parent / "results" / "rollout_tail.json"


class TimedStore(EpisodeStore):
    """An episode store that records when each episode was stored."""

    def __init__(self, path):
        super().__init__(path)
        self.times: list[float] = []

    def append(self, episode):
        super().append(episode)
        self.times.append(time.perf_counter())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("policy", help="a checkpoint of sime train (its task is read from it)")
    parser.add_argument("--task", default="pick-place-wall-v3")
    parser.add_argument("--states", type=int, default=30)
    parser.add_argument("--attempts", type=int, default=10)
    parser.add_argument("--workers", type=int, default=8)
    parser.add_argument("--max-episode-steps", type=int, default=300)
    parser.add_argument("--label", required=True, help="name of this code version in the results file")
    args = parser.parse_args()
    policy = load_policy(args.policy)
    with tempfile.TemporaryDirectory() as tmp:
        store = TimedStore(Path(tmp) / "eps.hdf5")
        timing: dict[str, float] = {}
        start = time.perf_counter()
        episodes = collect(
            policy,
            rollout_env_factory(args.task, args.max_episode_steps),
            args.states,
            args.attempts,
            seed=1000,
            store=store,
            num_envs=args.workers,
            timing=timing,
            desc=args.label,
        )
        end = time.perf_counter()
    ends = np.sort(np.asarray(store.times) - start)
    wall = end - start
    record = {
        "task": args.task,
        "states": args.states,
        "attempts": args.attempts,
        "workers": args.workers,
        "episodes": len(episodes),
        "success_rate": float(np.mean([e.success for e in episodes])),
        "mean_episode_steps": float(np.mean([len(e) for e in episodes])),
        "wall_s": wall,
        "tail_share": float((wall - ends[int(np.ceil(0.9 * len(ends))) - 1]) / wall),
        "last_episode_alone_s": float(ends[-1] - ends[-2]) if len(ends) > 1 else None,
        **{k: timing[k] for k in ("policy_s", "env_s", "idle_row_share") if k in timing},
    }
    results = json.loads(OUT.read_text()) if OUT.exists() else {}
    results[args.label] = record
    OUT.write_text(json.dumps(results, indent=2))
    print(json.dumps(record, indent=2))


if __name__ == "__main__":
    main()
