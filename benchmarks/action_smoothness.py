"""How much exploration shakes the actions that selection keeps, measured on finished runs.

Modal noise perturbs the conditioning vector z once per action chunk, so besides switching
modes it can make the executed actions jerkier; the successes selection keeps then teach
that jitter to π1. For each finished unit under ``runs/table1`` and ``runs/ablations`` this
reads the stored rollouts (no simulation) and reports, over successful episodes, the mean
absolute change of the action between consecutive steps, for the demonstrations, π0's
held-out evaluation, each arm's round-0 collection, the episodes its selector kept, and
its π1's evaluation; and for the kept episodes the share of indecisive gripper commands
(:func:`failure_modes.indecisive_share`), which demonstrators never give. Writes
``results/action_smoothness/summary.json`` (one record per unit; units read again replace
their record, others stay, so a unit whose run folder is gone keeps its numbers) and
``table.txt``.

    python benchmarks/action_smoothness.py                       # every finished unit
    python benchmarks/action_smoothness.py runs/table1/reach-wall-v3_seed0
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from failure_modes import accumulate, indecisive_share

from sime.config import ImproveConfig
from sime.episodes import Episode
from sime.results import COLLECTION, EVAL, policy_folder
from sime.storage import read_hdf5

HERE = Path(__file__).parent
OUT = HERE / "results" / "action_smoothness"
RUNS = (Path("runs") / "table1", Path("runs") / "ablations")


def action_change(episodes: list[Episode]) -> float | None:
    """Mean |a_{t+1} - a_t| over steps and action dimensions of the successful ``episodes``."""
    steps = [np.abs(np.diff(e.actions, axis=0)) for e in episodes if e.success and len(e.actions) > 1]
    return float(np.concatenate(steps).mean()) if steps else None


def unit_record(run: Path) -> dict | None:
    """One finished unit's action change per episode set; None if it has not finished round 1."""
    config = ImproveConfig.from_file(run / "config.json")
    seed = config.seeds[0]
    if not all((run / policy_folder(seed, 1, arm) / EVAL).exists() for arm in config.arms):
        return None
    demos = read_hdf5(run / "demos.hdf5")
    record = {
        "unit": run.name,
        "task": config.task,
        "exploration": config.to_dict()["exploration"],
        "demos": action_change(demos),
        "pi0_eval": action_change(read_hdf5(run / policy_folder(seed, 0, "init") / EVAL)),
    }
    for arm in config.arms:
        collected = read_hdf5(run / policy_folder(seed, 0, arm) / COLLECTION)
        kept = config.selector(collected, demos)(collected)
        record[arm] = {
            "collected": action_change(collected),
            "kept": action_change(kept),
            "kept_episodes": len(kept),
            "kept_indecisive_gripper": indecisive_share(kept),
            "pi1_eval": action_change(read_hdf5(run / policy_folder(seed, 1, arm) / EVAL)),
        }
    return record


def write_table(records: list[dict]) -> str:
    def cell(value: float | None) -> str:
        return f"{value:>9.4f}" if value is not None else f"{'-':>9}"

    lines = [
        "mean |a(t+1) - a(t)| over successful episodes (lower: smoother)",
        f"{'unit':<44} {'arm':<9} {'demos':>9} {'pi0':>9} {'collected':>9} {'kept':>9} {'(n)':>5} {'pi1':>9}"
        "  kept indecisive gripper",
    ]
    for r in records:
        for arm in ("baseline", "sime"):
            if arm in r:
                a = r[arm]
                lines.append(
                    f"{r['unit']:<44} {arm:<9} {cell(r['demos'])} {cell(r['pi0_eval'])} {cell(a['collected'])} "
                    f"{cell(a['kept'])} {a['kept_episodes']:>5} {cell(a['pi1_eval'])}"
                    f"  {cell(a.get('kept_indecisive_gripper'))}"
                )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="*", type=Path, help="unit folders (default: every unit under runs/)")
    args = parser.parse_args()
    runs = args.runs or sorted(p for root in RUNS if root.exists() for p in root.iterdir() if (p / "config.json").exists())
    fresh = [r for r in map(unit_record, runs) if r is not None]
    if not fresh:
        raise SystemExit(f"no finished unit among {[str(r) for r in runs]}")
    records = accumulate(OUT / "summary.json", fresh, "unit")
    text = write_table(records)
    (OUT / "table.txt").write_text(text)
    print(text, end="")


if __name__ == "__main__":
    main()
