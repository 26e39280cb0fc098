"""Which way round the wall each attempt went: does modal-level exploration switch modes?

The paper's premise (Introduction; Method, "Modal-level exploration") is that π0 commits
to one mode per state and that noise on its conditioning makes it try another. On the
Meta-World wall tasks a mode can be read off the path: over the wall, round its left end or
round its right end (:meth:`MetaWorldWallExpert.route_taken`). For a Table I unit this
reads round 0 of its run folder — π0's in-sample evaluation (noise-free, on the collection
states), the baseline arm's collection (noise-free) and the SIME arm's (modal noise) —
names the route of every attempt, and reports per arm:

- ``routes`` and ``success_by_route``: the share of attempts per route and their success;
- ``novel``: the share of attempts that took a route π0 never took from that state in its
  5 attempts, and ``novel_success``, their success. The baseline's share is π0's own
  variability; SIME's excess over it is what the noise adds;
- ``multi_route_states``: the share of states whose attempts took two routes or more
  (collections stop early on states that can no longer be selected, so they have fewer
  attempts there than π0's 5);
- ``selected``: the attempts inter-demo selection keeps (successes from states below θ),
  with their routes and the share of them on a novel route.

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
from sime.selection import inter_demo
from sime.storage import read_hdf5

OUT = Path(__file__).parent / "results" / "modes"
ROUTES = ("over", "left", "right", "none")
# round 0 of a unit: what each arm's attempts were, and where they are stored
SOURCES = {
    "pi0": "round0/init/eval_in_sample.hdf5",
    "baseline": "round0/baseline/collect.hdf5",
    "sime": "round0/sime/collect.hdf5",
}


def routes_of(episodes: Sequence[Episode]) -> list[str]:
    """The route of each episode, from the hand's path (the first 3 entries of Meta-World's state)."""
    return [MetaWorldWallExpert.route_taken(ep.observations["obs"][:, :3]) for ep in episodes]


def arm_summary(episodes: Sequence[Episode], pi0_routes: dict[int, set[str]] | None, threshold: float) -> dict[str, Any]:
    """The route statistics of one arm's attempts (see the module docstring)."""
    routes = routes_of(episodes)
    by_state: dict[int, set[str]] = defaultdict(set)
    for ep, route in zip(episodes, routes):
        by_state[ep.initial_state_id].add(route)
    summary: dict[str, Any] = {
        "attempts": len(episodes),
        "states": len(by_state),
        "routes": shares(routes),
        "success_by_route": {
            r: float(np.mean([ep.success for ep, q in zip(episodes, routes) if q == r])) for r in ROUTES if r in routes
        },
        "multi_route_states": float(np.mean([len(r) > 1 for r in by_state.values()])),
    }
    if pi0_routes is not None:
        novel = [route not in pi0_routes[ep.initial_state_id] for ep, route in zip(episodes, routes)]
        summary["novel"] = float(np.mean(novel))
        wins = [ep.success for ep, n in zip(episodes, novel) if n]
        summary["novel_success"] = float(np.mean(wins)) if wins else None
        kept = {id(ep) for ep in inter_demo(threshold)(episodes)}
        chosen = [(route, n) for ep, route, n in zip(episodes, routes, novel) if id(ep) in kept]
        summary["selected"] = {
            "attempts": len(chosen),
            "routes": shares([route for route, _ in chosen]),
            "novel": float(np.mean([n for _, n in chosen])) if chosen else None,
        }
    return summary


def shares(routes: Sequence[str]) -> dict[str, float]:
    counts = Counter(routes)
    return {r: counts[r] / len(routes) for r in ROUTES if counts[r]} if routes else {}


def unit_modes(run: Path) -> dict[str, Any]:
    """Route statistics of a finished (or round-0-finished) wall-task unit's run folder."""
    cfg = json.loads((run / "config.json").read_text())
    if cfg["task"] not in MetaWorldWallExpert.STRATEGIES:
        raise SystemExit(f"{run}: routes are read on {sorted(MetaWorldWallExpert.STRATEGIES)}, not {cfg['task']!r}")
    (seed,) = cfg["seeds"]
    folder = run / f"seed{seed}"
    missing = [str(folder / p) for p in SOURCES.values() if not (folder / p).exists()]
    if missing:
        raise SystemExit(f"{run}: round 0 has not finished, missing {missing}")
    episodes = {arm: read_hdf5(folder / path) for arm, path in SOURCES.items()}
    pi0_routes: dict[int, set[str]] = defaultdict(set)
    for ep, route in zip(episodes["pi0"], routes_of(episodes["pi0"])):
        pi0_routes[ep.initial_state_id].add(route)
    result = {"task": cfg["task"], "seed": seed, "threshold": cfg["threshold"], "sources": SOURCES}
    result["pi0"] = arm_summary(episodes["pi0"], None, cfg["threshold"])
    for arm in ("baseline", "sime"):
        result[arm] = arm_summary(episodes[arm], pi0_routes, cfg["threshold"])
    return result


def write_unit(run: Path) -> Path:
    result = unit_modes(run)
    out = OUT / f"{result['task']}_seed{result['seed']}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    return out


def report() -> None:
    """``table.txt`` and ``modes.png`` over every unit's JSON in results/modes/."""
    units = [json.loads(p.read_text()) for p in sorted(OUT.glob("*_seed*.json"))]
    if not units:
        raise SystemExit(f"no unit in {OUT}: run this script on a Table I run folder first")
    lines = [
        "Routes round the wall, round 0 of Table I units: pi0 = its 5 in-sample attempts per collection state;",
        "baseline / SIME = their collections on the same 100 states (noise-free / modal noise, early-stopped).",
        "novel = attempts on a route pi0 never took from that state; selected = successes from states below theta",
        f"{'unit':24} {'arm':9} {'attempts':>8}  {'over/left/right/none':23} {'multi-route':>11} "
        f"{'novel':>6} {'novel SR':>8}  {'selected':>8} {'sel. novel':>10}",
    ]
    for u in units:
        for arm in ("pi0", "baseline", "sime"):
            s = u[arm]
            routes = "/".join(f"{s['routes'].get(r, 0):.2f}" for r in ROUTES)
            novel = f"{s['novel']:6.3f} {fmt(s['novel_success']):>8}" if "novel" in s else f"{'-':>6} {'-':>8}"
            sel = s.get("selected")
            chosen = f"{sel['attempts']:8d} {fmt(sel['novel']):>10}" if sel else f"{'-':>8} {'-':>10}"
            unit = f"{u['task']} seed{u['seed']}"
            lines.append(f"{unit:24} {arm:9} {s['attempts']:8d}  {routes:23} {s['multi_route_states']:11.3f} {novel}  {chosen}")
    (OUT / "table.txt").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    plot(units)


def fmt(value: float | None) -> str:
    return "-" if value is None else f"{value:.3f}"


def plot(units: list[dict[str, Any]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(1.6 + 1.2 * len(units), 3.2))
    bottoms = np.zeros(3 * len(units))
    for i, route in enumerate(ROUTES):
        heights = [u[arm]["routes"].get(route, 0.0) for u in units for arm in ("pi0", "baseline", "sime")]
        ax.bar(range(len(heights)), heights, bottom=bottoms, label=route, color=f"C{i}")
        bottoms += heights
    labels = [f"{arm}\n{u['task'].removesuffix('-v3')} s{u['seed']}" for u in units for arm in ("pi0", "base", "SIME")]
    ax.set_xticks(range(len(labels)), labels, fontsize=6)
    ax.set_ylabel("share of attempts")
    ax.set_title("route round the wall, round 0", fontsize=9)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1, 1))
    fig.tight_layout()
    fig.savefig(OUT / "modes.png", dpi=120)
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
