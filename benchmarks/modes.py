"""Which way round the wall each attempt went: does modal-level exploration switch modes?

The paper's premise (Introduction; Method, "Modal-level exploration") is that π0 commits
to one mode per state and that noise on its conditioning makes it try another. On the
Meta-World wall tasks a mode can be read off the path: over the wall, round its left end or
round its right end (:meth:`MetaWorldWallExpert.route_taken`). For a Table I unit this
reads round 0 of its run folder — π0's in-sample evaluation (5 noise-free attempts on
each collection state) and the SIME arm's collection (modal noise, same states) — names
the route of every attempt, and reports per arm:

- ``routes`` and ``success_by_route``: the share of attempts per route and their success;
- ``multi_route_states``: the share of states whose attempts took two routes or more
  (SIME's collection stops early on states that can no longer be selected, so it has
  fewer attempts there than π0's 5);
- ``novel`` (SIME): the share of attempts on a route π0 never took from that state, and
  ``novel_success``, their success;
- ``selected``: the attempts inter-demo selection keeps (successes from states below θ),
  with their routes and, for SIME, the share on a novel route.

Where the unit has finished it does the same for the held-out evaluations of π0, the
baseline's π1 and SIME's π1′ (``novel``: against π0's held-out routes from each state), to
show whether retraining on the kept attempts changed which routes the policy takes.

The baseline arm's round-0 collection is not read: it is π0's in-sample attempts (same
policy, states and per-attempt noise seeds, :mod:`sime.rng`; the loop reuses them, and
units run before it did played them again with per-state successes equal up to early
stopping in all 12), so π0's row is the baseline's and π0's ``selected`` is what the
baseline selects.

    python benchmarks/modes.py runs/table1/pick-place-wall-v3_seed4 [RUN ...]
        # one JSON per unit in results/modes/, then results/modes/table.txt and modes.png over all
    python benchmarks/modes.py --report

``benchmarks/table1.py`` runs it at the end of every wall-task unit, so the routes outlive
the run folder.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter, defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sime.envs.experts import MetaWorldWallExpert
from sime.episodes import Episode
from sime.results import COLLECTION, EVAL, EVAL_IN_SAMPLE, policy_folder
from sime.selection import inter_demo, keep_mask
from sime.storage import read_hdf5

OUT = Path(__file__).parent / "results" / "modes"
ROUTES = ("over", "left", "right", "none")
# (round, arm's folder, file) of each policy's attempts: on the collection states (π0's
# noise-free in-sample evaluation, the SIME arm's collection) and on held-out states
ON_COLLECTION_STATES = {"pi0": (0, "init", EVAL_IN_SAMPLE), "sime": (0, "sime", COLLECTION)}
ON_HELD_OUT = {"pi0": (0, "init", EVAL), "baseline": (1, "baseline", EVAL), "sime": (1, "sime", EVAL)}


def routes_of(episodes: Sequence[Episode]) -> list[str]:
    """The route of each episode, from the hand's path (the first 3 entries of Meta-World's state)."""
    return [MetaWorldWallExpert.route_taken(ep.observations["obs"][:, :3]) for ep in episodes]


def routes_by_state(episodes: Sequence[Episode], routes: Sequence[str]) -> dict[int, set[str]]:
    """The routes taken from each initial state, given each episode's route."""
    by_state: dict[int, set[str]] = defaultdict(set)
    for ep, route in zip(episodes, routes):
        by_state[ep.initial_state_id].add(route)
    return by_state


def arm_summary(
    episodes: Sequence[Episode],
    routes: Sequence[str],
    reference: dict[int, set[str]] | None = None,
    threshold: float | None = None,
) -> dict[str, Any]:
    """Route statistics of one policy's attempts and their ``routes`` (module docstring);
    ``novel`` against the ``reference`` routes per state, ``selected`` by inter-demo
    selection at ``threshold``."""
    summary: dict[str, Any] = {
        "attempts": len(episodes),
        "routes": shares(routes),
        "success_by_route": {
            r: float(np.mean([ep.success for ep, q in zip(episodes, routes) if q == r])) for r in ROUTES if r in routes
        },
        "multi_route_states": float(np.mean([len(r) > 1 for r in routes_by_state(episodes, routes).values()])),
    }
    novel = [route not in reference[ep.initial_state_id] for ep, route in zip(episodes, routes)] if reference else None
    if novel is not None:
        summary["novel"] = float(np.mean(novel))
        wins = [ep.success for ep, n in zip(episodes, novel) if n]
        summary["novel_success"] = float(np.mean(wins)) if wins else None
    if threshold is not None:
        kept = np.flatnonzero(keep_mask(episodes, inter_demo(threshold))).tolist()
        summary["selected"] = {"attempts": len(kept), "routes": shares([routes[i] for i in kept])}
        if novel is not None:
            summary["selected"]["novel"] = float(np.mean([novel[i] for i in kept])) if kept else None
    return summary


def shares(routes: Sequence[str]) -> dict[str, float]:
    counts = Counter(routes)
    return {r: counts[r] / len(routes) for r in ROUTES if counts[r]} if routes else {}


def unit_modes(run: Path) -> dict[str, Any]:
    """Route statistics of a wall-task unit's run folder whose round 0 has finished."""
    cfg = json.loads((run / "config.json").read_text())
    if cfg["task"] not in MetaWorldWallExpert.STRATEGIES:
        raise SystemExit(f"{run}: routes are read on {sorted(MetaWorldWallExpert.STRATEGIES)}, not {cfg['task']!r}")
    (seed,) = cfg["seeds"]
    collection, held_out = (stored_attempts(run, seed, where) for where in (ON_COLLECTION_STATES, ON_HELD_OUT))
    missing = [str(p) for p in collection.values() if not p.exists()]
    if missing:
        raise SystemExit(f"{run}: round 0 has not finished, missing {missing}")
    theta = cfg["threshold"]
    result: dict[str, Any] = {
        "unit": run.name,
        "task": cfg["task"],
        "seed": seed,
        "threshold": theta,
        "sources": [{arm: str(p.relative_to(run)) for arm, p in paths.items()} for paths in (collection, held_out)],
    }
    result["collection"] = compare_to_pi0(collection, theta)
    if all(p.exists() for p in held_out.values()):
        result["held_out"] = compare_to_pi0(held_out, None)
    return result


def stored_attempts(run: Path, seed: int, where: dict[str, tuple[int, str, str]]) -> dict[str, Path]:
    """Each policy's file of attempts in a run folder, from its (round, arm's folder, file)."""
    return {arm: run / policy_folder(seed, r, folder) / name for arm, (r, folder, name) in where.items()}


def compare_to_pi0(sources: dict[str, Path], threshold: float | None) -> dict[str, Any]:
    """:func:`arm_summary` of each policy's stored attempts, the others' ``novel`` against π0's routes."""
    episodes = {arm: read_hdf5(path) for arm, path in sources.items()}
    routes = {arm: routes_of(eps) for arm, eps in episodes.items()}
    reference = routes_by_state(episodes["pi0"], routes["pi0"])
    return {arm: arm_summary(eps, routes[arm], None if arm == "pi0" else reference, threshold) for arm, eps in episodes.items()}


def write_unit(run: Path) -> Path:
    result = unit_modes(run)
    out = OUT / f"{run.name}.json"  # the unit's name: an MLP and a U-Net unit share task and seed
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    return out


def report() -> None:
    """``table.txt`` and ``modes.png`` over every unit's JSON in results/modes/."""
    units = [json.loads(p.read_text()) for p in sorted(OUT.glob("*_seed*.json"))]
    if not units:
        raise SystemExit(f"no unit in {OUT}: run this script on a Table I run folder first")
    lines = [
        "Routes round the wall in Table I units. Collection states: pi0 = its 5 noise-free in-sample attempts per",
        "state (the baseline arm's round-0 data), SIME = its collection on the same 100 states",
        "(early-stopped); held-out states: pi0, baseline pi1 and SIME pi1' evaluated 100 x 5.",
        "novel = attempts on a route pi0 never took from that state; selected = successes from states below theta",
        f"{'unit':30} {'states':10} {'policy':9} {'attempts':>8}  {'over/left/right/none':23} {'multi-route':>11} "
        f"{'novel':>6} {'novel SR':>8}  {'selected':>8} {'sel. novel':>10}",
    ]
    for u in units:
        for part in ("collection", "held_out"):
            for arm, s in u.get(part, {}).items():
                lines.append(row(unit_label(u), part, arm, s))
    (OUT / "table.txt").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    plot(units)


def row(unit: str, part: str, arm: str, s: dict[str, Any]) -> str:
    routes = "/".join(f"{s['routes'].get(r, 0):.2f}" for r in ROUTES)
    novel = f"{s['novel']:6.3f} {fmt(s['novel_success']):>8}" if "novel" in s else f"{'-':>6} {'-':>8}"
    sel = s.get("selected")
    chosen = f"{sel['attempts']:8d} {fmt(sel.get('novel')):>10}" if sel else f"{'-':>8} {'-':>10}"
    return f"{unit:30} {part:10} {arm:9} {s['attempts']:8d}  {routes:23} {s['multi_route_states']:11.3f} {novel}  {chosen}"


def unit_label(unit: dict[str, Any]) -> str:
    """A unit's run-folder name; files written before it was recorded are MLP units."""
    return unit.get("unit", f"{unit['task']}_seed{unit['seed']}")


def fmt(value: float | None) -> str:
    return "-" if value is None else f"{value:.3f}"


def plot(units: list[dict[str, Any]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bars = [(u, part, arm) for u in units for part in ("collection", "held_out") for arm in u.get(part, {})]
    fig, ax = plt.subplots(figsize=(1.6 + 0.45 * len(bars), 3.4))
    bottoms = np.zeros(len(bars))
    for i, route in enumerate(ROUTES):
        heights = np.array([u[part][arm]["routes"].get(route, 0.0) for u, part, arm in bars])
        ax.bar(range(len(bars)), heights, bottom=bottoms, label=route, color=f"C{i}")
        bottoms += heights
    ax.set_xticks(range(len(bars)), [f"{arm}\n{'coll.' if p == 'collection' else 'held-out'}" for _, p, arm in bars], fontsize=5)
    for u in units:  # the unit's name under its group of bars
        where = [i for i, (v, _, _) in enumerate(bars) if v is u]
        name = unit_label(u).replace("-v3", "")
        ax.text(np.mean(where), -0.16, name, ha="center", va="top", fontsize=6, transform=ax.get_xaxis_transform())
    ax.set_ylabel("share of attempts")
    ax.set_title("route round the wall", fontsize=9)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1, 1))
    fig.tight_layout()
    fig.savefig(OUT / "modes.png", dpi=130)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="*", type=Path, help="Table I run folders of wall tasks")
    parser.add_argument("--report", action="store_true", help="only gather the units already in results/modes/")
    args = parser.parse_args()
    if not args.runs and not args.report:
        parser.error("give run folders, or --report")
    for run in args.runs:
        print(f"wrote {write_unit(run)}")
    report()


if __name__ == "__main__":
    main()
