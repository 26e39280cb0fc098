"""What a run's selection kept: how long its kept successes are and how often they close the
gripper, against the demos, read from the run folder's stores (no simulation).

A kept success may be a direct one, like a demo, or one that reached success late after
retries (on Lift, grasps closed on air and reopened before the one that lifts); a policy
trained on it imitates the retries too. For each arm's round-0 collection this applies the
run's own selection (``config.json``'s, without its ``length_cap`` so that it shows what a cap
would drop) and reports the kept successes' steps, how many and what share of their steps
lie in episodes longer than the longest demo, and the gripper close commands (the last action
dimension going from ≤ 0 to > 0, as ``failure_modes.py`` counts them) of the short and the long
ones. Writes ``results/kept_episodes/summary.json`` (one record per run folder; folders read
again replace their record) and ``table.txt``.

    python benchmarks/kept_episodes.py runs/table1/Lift-5demos-unet_seed1
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
from failure_modes import accumulate, close_commands

from sime.config import ImproveConfig
from sime.episodes import Episode
from sime.results import COLLECTION, policy_folder
from sime.storage import read_hdf5

HERE = Path(__file__).parent
OUT = HERE / "results" / "kept_episodes"


def group_record(episodes: list[Episode]) -> dict[str, Any]:
    """Count, initial states, steps (min, median, max) and median close commands of ``episodes``."""
    if not episodes:
        return {"count": 0, "states": 0, "steps": None, "closes_p50": None}
    steps = [len(e) for e in episodes]
    return {
        "count": len(episodes),
        "states": len({e.initial_state_id for e in episodes}),
        "steps": [int(min(steps)), float(np.median(steps)), int(max(steps))],
        "closes_p50": float(np.median([close_commands(e) for e in episodes])),
    }


def run_record(run: Path) -> dict[str, Any]:
    """The demos' and each arm's kept successes of round 0, split at the longest demo."""
    if not (run / "config.json").exists():
        raise SystemExit(f"{run} has no config.json: not a run folder")
    config = dataclasses.replace(ImproveConfig.from_file(run / "config.json"), length_cap=None)
    demos = read_hdf5(run / "demos.hdf5")
    longest = max(len(d) for d in demos)
    record: dict[str, Any] = {"run": str(run), "demos": group_record(demos), "longest_demo": longest, "arms": {}}
    for store in sorted(run.glob(str(policy_folder("*", 0, "*") / COLLECTION))):
        collected = read_hdf5(store)
        kept = config.selector(collected, demos)(collected)
        long = [e for e in kept if len(e) > longest]
        record["arms"][store.parent.name] = {
            "kept": group_record(kept),
            "short": group_record([e for e in kept if len(e) <= longest]),
            "long": group_record(long),
            "long_share_of_steps": sum(map(len, long)) / sum(map(len, kept)) if kept else None,
        }
    return record


def table(records: list[dict[str, Any]]) -> str:
    def cell(g: dict[str, Any]) -> str:
        if not g["count"]:
            return "0"
        low, mid, high = g["steps"]
        return f"{g['count']} on {g['states']} states ({low}-{mid:.0f}-{high} steps, {g['closes_p50']:.0f} closes)"

    lines = ["kept successes of round 0, split at the longest demo's steps (steps: min-median-max; closes: median)"]
    for r in records:
        lines.append(f"{r['run']}: demos {cell(r['demos'])}")
        for arm, a in r["arms"].items():
            share = "-" if a["long_share_of_steps"] is None else f"{a['long_share_of_steps']:.0%}"
            lines.append(
                f"  {arm:<9} kept {cell(a['kept'])}: no longer than the longest demo "
                f"{cell(a['short'])}; longer {cell(a['long'])}, {share} of the kept steps"
            )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run folders (runs/table1/<unit>)")
    args = parser.parse_args()
    records = accumulate(OUT / "summary.json", [run_record(run) for run in args.runs], "run")
    (OUT / "table.txt").write_text(table(records) + "\n")
    print(table(records))


if __name__ == "__main__":
    main()
