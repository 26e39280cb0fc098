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

The baseline arm's round-0 collection is not read: it replays π0's in-sample attempts
(same policy, states and per-attempt noise seeds, :mod:`sime.rng`), so π0's row is the
baseline's, and π0's ``selected`` is what the baseline selects.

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
# round 0 of a unit: where π0's and the SIME arm's attempts on the collection states are stored
SOURCES = {"pi0": "round0/init/eval_in_sample.hdf5", "sime": "round0/sime/collect.hdf5"}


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
    kept = {id(ep) for ep in inter_demo(threshold)(episodes)}
    summary["selected"] = {"attempts": len(kept), "routes": shares([q for ep, q in zip(episodes, routes) if id(ep) in kept])}
    if pi0_routes is not None:
        novel = [route not in pi0_routes[ep.initial_state_id] for ep, route in zip(episodes, routes)]
        summary["novel"] = float(np.mean(novel))
        wins = [ep.success for ep, n in zip(episodes, novel) if n]
        summary["novel_success"] = float(np.mean(wins)) if wins else None
        chosen = [n for ep, n in zip(episodes, novel) if id(ep) in kept]
        summary["selected"]["novel"] = float(np.mean(chosen)) if chosen else None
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
    result["sime"] = arm_summary(episodes["sime"], pi0_routes, cfg["threshold"])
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
        "Routes round the wall, round 0 of Table I units: pi0 = its 5 noise-free in-sample attempts per collection",
        "state (the baseline's collection replays them); SIME = its collection on the same 100 states (early-stopped).",
        "novel = attempts on a route pi0 never took from that state; selected = successes from states below theta",
        f"{'unit':24} {'arm':9} {'attempts':>8}  {'over/left/right/none':23} {'multi-route':>11} "
        f"{'novel':>6} {'novel SR':>8}  {'selected':>8} {'sel. novel':>10}",
    ]
    for u in units:
        for arm in ("pi0", "sime"):
            s = u[arm]
            routes = "/".join(f"{s['routes'].get(r, 0):.2f}" for r in ROUTES)
            novel = f"{s['novel']:6.3f} {fmt(s['novel_success']):>8}" if "novel" in s else f"{'-':>6} {'-':>8}"
            sel = s["selected"]
            chosen = f"{sel['attempts']:8d} {fmt(sel.get('novel')):>10}"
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

    fig, ax = plt.subplots(figsize=(1.6 + 0.8 * len(units), 3.2))
    bottoms = np.zeros(2 * len(units))
    for i, route in enumerate(ROUTES):
        heights = [u[arm]["routes"].get(route, 0.0) for u in units for arm in ("pi0", "sime")]
        ax.bar(range(len(heights)), heights, bottom=bottoms, label=route, color=f"C{i}")
        bottoms += heights
    labels = [f"{arm}\n{u['task'].removesuffix('-v3')} s{u['seed']}" for u in units for arm in ("pi0", "SIME")]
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
