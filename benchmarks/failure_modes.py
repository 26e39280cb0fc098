"""How a RoboMimic policy's attempts fail, read from stored rollouts: is a failure decided by
the state, or an accident of the attempt?

Inter-demo selection needs states that π0 rarely solves. Where failures are instead spread
over states π0 usually solves (Can: 0.24 of states all-or-nothing over 10 trials, the paper
0.91), this says what those failures are. For each episode store it reads (no simulation)
the object's and the hand's paths and sorts every failed attempt into one of:

- ``missed``: the object never left its place (upright, within 2 cm, never 2 cm up);
- ``knocked``: it moved or tipped without being lifted;
- ``dropped``: it was lifted, then lay back down;
- ``held``: it was still up at the time limit (carried, not placed).

It also counts the close commands of the gripper (the last action dimension going from
open, ≤ 0, to close, > 0) in successes and in each kind of failure, and, per state, how the
failures spread: the share of failed attempts that fall on states π0 solves at least half
the time. The object's position is located in the ``object`` vector by robosuite's own
observable names, so the layout is the env's, not assumed. Writes
``results/failure_modes/summary.json`` (one record per store; stores read again replace
their record, others stay) and ``table.txt``.

    python benchmarks/failure_modes.py                   # the Can stores under runs/ that exist
    python benchmarks/failure_modes.py runs/table1/Can_seed0/seed0/round0/init/eval.hdf5 ...

A store of any single-object RoboMimic task can be named (Square: the nut, Lift: the cube);
without arguments it reads the Can stores only.
"""

from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path

import numpy as np

from sime.envs import make_env
from sime.envs.demos import task_from_env_args
from sime.episodes import Episode
from sime.storage import read_env_args, read_hdf5

HERE = Path(__file__).parent
OUT = HERE / "results" / "failure_modes"
DEFAULT = [
    "runs/diversity/Can_by_state_mlp_60k_table1-Can_seed0-seed0-round0-init-policy/none.hdf5",
    "runs/table1/Can_seed0/seed0/round0/init/eval.hdf5",
    "runs/table1/Can_seed1/seed1/round0/init/eval.hdf5",
]
KINDS = ("missed", "knocked", "dropped", "held")
LIFT, MOVE, TIP = 0.02, 0.02, 0.05  # m, m, 1 - |<q0, q>|: well above a resting object's jitter


def object_pose_slices(task: str) -> tuple[slice, slice]:
    """Where the object's world position and quaternion sit in the ``object`` vector, from the
    names and sizes of robosuite's enabled object observables (in their concatenation order)."""
    env = make_env(task)
    suite = env.unwrapped.suite
    raw = suite._get_observations(force_update=True)
    names = [k for k, o in suite._observables.items() if o.modality == "object" and o.is_enabled() and o.is_active()]
    env.close()
    start, where = 0, {}
    for name in names:
        size = np.size(raw[name])
        where[name] = slice(start, start + size)
        start += size
    pos = next(n for n in names if n.endswith("_pos") and "_to_" not in n)
    return where[pos], where[pos.removesuffix("_pos") + "_quat"]


def failure_kind(episode: Episode, pos: slice, quat: slice) -> str:
    obj = episode.observations["object"]
    p, q = obj[:, pos], obj[:, quat]
    rise = p[:, 2] - p[0, 2]
    if rise.max() > LIFT:
        return "held" if rise[-1] > LIFT else "dropped"
    moved = np.linalg.norm(p[:, :2] - p[0, :2], axis=1).max() > MOVE
    tipped = (1 - np.abs(q @ q[0])).max() > TIP
    return "knocked" if moved or tipped else "missed"


def indecisive_steps(episodes: list[Episode]) -> np.ndarray:
    """Per step of ``episodes`` (concatenated), whether its gripper command is within 0.5 of
    neither open (-1) nor close (+1): scripted demonstrators never give one, a policy that
    averages "close now" with "not yet" does."""
    return np.concatenate([np.abs(e.actions[:, -1]) < 0.5 for e in episodes])


def indecisive_share(episodes: list[Episode]) -> float | None:
    """The share of :func:`indecisive_steps` in ``episodes``."""
    return float(np.mean(indecisive_steps(episodes))) if episodes else None


def close_commands(episode: Episode) -> int:
    grip = episode.actions[:, -1]
    return int(((grip[1:] > 0) & (grip[:-1] <= 0)).sum() + (grip[0] > 0))


def store_record(path: Path, slices: dict[str, tuple[slice, slice]], task: str | None = None) -> dict:
    """One store's failures by kind, close commands and spread over states; ``task`` for a
    store that does not record its own (rollouts written before stores carried env_args)."""
    episodes = read_hdf5(path)
    task = task_from_env_args(read_env_args(path)) or task
    if task is None:
        raise ValueError(f"{path} does not say its task; pass --task")
    if task not in slices:
        slices[task] = object_pose_slices(task)
    pos, quat = slices[task]
    kinds = {id(e): failure_kind(e, pos, quat) for e in episodes if not e.success}
    by_state = collections.defaultdict(list)
    for e in episodes:
        by_state[e.initial_state_id].append(e.success)
    solved = {s: np.mean(wins) for s, wins in by_state.items()}
    failed = [e for e in episodes if not e.success]

    def closes(group: list[Episode]) -> list[float] | None:
        return np.percentile([close_commands(e) for e in group], [10, 50, 90]).tolist() if group else None

    return {
        "store": str(path),
        "task": task,
        "episodes": len(episodes),
        "states": len(by_state),
        "attempts": len(episodes) // max(len(by_state), 1),
        "success_rate": float(np.mean([e.success for e in episodes])),
        "failures": len(failed),
        "kinds": {k: sum(v == k for v in kinds.values()) for k in KINDS},
        "failures_on_states_solved_half_the_time": (
            float(np.mean([solved[e.initial_state_id] >= 0.5 for e in failed])) if failed else None
        ),
        "close_commands_p10_p50_p90": {
            "successes": closes([e for e in episodes if e.success]),
            **{k: closes([e for e in failed if kinds[id(e)] == k]) for k in KINDS},
        },
        "indecisive_gripper_share": {
            "successes": indecisive_share([e for e in episodes if e.success]),
            "failures": indecisive_share(failed),
        },
        "steps_of_successes_p50_p99": np.percentile([len(e) for e in episodes if e.success], [50, 99]).tolist()
        if len(failed) < len(episodes)
        else None,
        "steps_of_failures_p50": float(np.median([len(e) for e in failed])) if failed else None,
    }


def table(records: list[dict]) -> str:
    lines = [
        "failed attempts by kind (missed: object never moved; knocked: moved or tipped, never lifted; dropped; held at the limit)",
        f"{'store':<72}{'states':>7}{'SR':>7}  {'missed':>7}{'knocked':>8}{'dropped':>8}{'held':>6}  "
        "on SR>=0.5 states  closes p50 (success / missed)  indecisive gripper (success / failure)",
    ]
    for r in records:
        k, c = r["kinds"], r["close_commands_p10_p50_p90"]
        shares = [f"{k[name] / r['failures']:.2f}" if r["failures"] else "-" for name in KINDS]
        closes = "/".join("-" if c[g] is None else f"{c[g][1]:.0f}" for g in ("successes", "missed"))
        on_easy = r["failures_on_states_solved_half_the_time"]
        shaky = "/".join("-" if v is None else f"{v:.2f}" for v in r["indecisive_gripper_share"].values())
        lines.append(
            f"{r['store'][-72:]:<72}{r['states']:>4}x{r['attempts']:<2}{r['success_rate']:>7.3f}  {shares[0]:>7}"
            f"{shares[1]:>8}{shares[2]:>8}{shares[3]:>6}  {'-' if on_easy is None else f'{on_easy:.2f}':>17}  "
            f"{closes:>28}  {shaky}"
        )
    return "\n".join(lines)


def accumulate(summary: Path, fresh: list[dict], key: str) -> list[dict]:
    """Write to ``summary`` its records (a JSON list, if it exists) with ``fresh`` replacing those
    of the same ``key``, sorted by it, and return them: results accumulate over runs on stores
    that come and go."""
    kept = {r[key]: r for r in (json.loads(summary.read_text()) if summary.exists() else [])}
    kept.update((r[key], r) for r in fresh)
    records = [kept[k] for k in sorted(kept)]
    summary.parent.mkdir(parents=True, exist_ok=True)
    summary.write_text(json.dumps(records, indent=2))
    return records


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("stores", nargs="*", type=Path, help="episode stores (default: the Can stores under runs/ that exist)")
    parser.add_argument("--task", help="the task of stores that do not record it (default with no stores given: Can)")
    args = parser.parse_args()
    stores = args.stores or [Path(p) for p in DEFAULT if Path(p).exists()]
    if not stores:
        parser.error("no episode store given, and none of the default Can stores exists under runs/")
    task = args.task or (None if args.stores else "Can")
    slices: dict[str, tuple[slice, slice]] = {}
    records = accumulate(OUT / "summary.json", [store_record(path, slices, task) for path in stores], "store")
    (OUT / "table.txt").write_text(table(records) + "\n")
    print(table(records))


if __name__ == "__main__":
    main()
