"""Does SIME beat the baseline where π0's outcomes are decided by the state?

The paper's premise (Sec. I, Fig. 1) is that without exploration a state's attempts all
succeed or all fail, so that SR < θ selection finds the states π0 cannot solve and modal
exploration is what solves them. Over every committed Table I unit (MLP and U-Net, every
demo count) this sets how state-decided π0's held-out outcomes are, as the intra-class
correlation (ICC(1)) and the all-or-nothing share of its 100 states × 5 attempts, beside
the unit's SIME − baseline on the same held-out states. A unit is one training seed, so
each point carries its own training noise (an SD of about 0.03 for one policy, 0.04 for a
difference of two, `results/added_episodes/`); the correlation over units says whether
the arms' difference tracks the premise, not why. ``within_row`` first subtracts the means
of each Table I row (a task, or its U-Net or other-demos row), so that rows that differ in
both do not make the correlation alone; a row of one unit then adds nothing.
Reads only committed results, so it reruns in seconds:

    python benchmarks/premise_vs_gain.py

and writes ``results/premise_vs_gain/{points.json,summary.json,summary.txt,premise_vs_gain.png}``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from table1 import denoiser_of, load_units, per_state, row_of, unit_rounds

from sime.metrics import bootstrap_means, interval, outcome_stats

OUT = Path(__file__).parent / "results" / "premise_vs_gain"
RESAMPLES = 2000


def pi0_outcomes(results: dict[str, Any]) -> np.ndarray:
    """π0's held-out (states, attempts) 0/1 outcomes, rebuilt from its per-state counts
    (the order of attempts within a state changes none of the statistics)."""
    entry = unit_rounds(results)[0]["init"]["eval"]
    counts = np.asarray(entry["per_state_successes"])
    return (np.arange(entry["attempts"])[None, :] < counts[:, None]).astype(float)


def point(name: str, results: dict[str, Any]) -> dict[str, Any]:
    config = results["config"]
    pi0, base, sime = (per_state(results, arm) for arm in ("pi0", "baseline", "sime"))
    stats = outcome_stats(pi0_outcomes(results))
    boot = bootstrap_means([sime[None] - base[None]], resamples=RESAMPLES)[:, 0]
    return {
        "unit": name,
        "row": "{} {}, {} demos".format(*row_of(config)),
        "task": config["task"],
        "denoiser": denoiser_of(config),
        "demos": config["demos"],
        "pi0": float(pi0.mean()),
        "pi0_icc": stats["icc"],
        "pi0_all_or_nothing": stats["all_or_nothing"],
        "pi0_all_or_nothing_if_independent": stats["all_or_nothing_if_independent"],
        "pi0_hard_states": int((pi0 < 0.5).sum()),
        "baseline_minus_pi0": float(base.mean() - pi0.mean()),
        "sime_minus_pi0": float(sime.mean() - pi0.mean()),
        "sime_minus_baseline": float(sime.mean() - base.mean()),
        "sime_minus_baseline_ci": list(interval(boot)),
        **collection_rescue(results),
    }


def collection_rescue(results: dict[str, Any]) -> dict[str, Any]:
    """The premise's second half on the collection states: how many states π0 never solved
    in its 5 collection attempts (the baseline arm's data) SIME's collection solved at least
    once, and the reverse. Early stopping cuts only states that reached 3 successes, so a
    state's never-solved count is complete."""
    rounds = unit_rounds(results)
    base, sime = (np.asarray(rounds[1][arm]["collected"]["per_state_successes"]) for arm in ("baseline", "sime"))
    return {
        "collect_never_solved_pi0": int((base == 0).sum()),
        "collect_never_solved_sime": int((sime == 0).sum()),
        "collect_rescued": int(((base == 0) & (sime > 0)).sum()),
        "collect_lost": int(((base > 0) & (sime == 0)).sum()),
        "collect_never_solved_drop": float(np.mean(base == 0) - np.mean(sime == 0)),
    }


def correlation(points: list[dict[str, Any]], x: str, y: str, within_row: bool, seed: int = 0) -> dict[str, Any]:
    """Pearson r of ``x`` and ``y`` over units, with a 95 % bootstrap interval over units."""
    xs, ys = (np.array([p[k] for p in points], dtype=float) for k in (x, y))
    if within_row:
        rows = np.array([p["row"] for p in points])
        for row in set(rows):
            xs[rows == row] -= xs[rows == row].mean()
            ys[rows == row] -= ys[rows == row].mean()
    r = float(np.corrcoef(xs, ys)[0, 1]) if len(points) > 2 else float("nan")
    rng = np.random.default_rng(seed)
    draws = [rng.integers(len(points), size=len(points)) for _ in range(RESAMPLES)]
    boot = [np.corrcoef(xs[d], ys[d])[0, 1] for d in draws if xs[d].std() > 0 and ys[d].std() > 0]
    return {"x": x, "y": y, "within_row": within_row, "units": len(points), "r": r, "r_ci": list(interval(boot))}


def summarize(points: list[dict[str, Any]]) -> list[dict[str, Any]]:
    groups = {"all units": points, "MLP units": [p for p in points if p["denoiser"] == "mlp"]}
    return [
        {"group": group, **correlation(members, x, "sime_minus_baseline", within)}
        for group, members in groups.items()
        for x in ("pi0_icc", "pi0_all_or_nothing", "pi0_hard_states", "collect_never_solved_drop")
        for within in (False, True)
    ]


def summary_text(points: list[dict[str, Any]], summary: list[dict[str, Any]]) -> str:
    lines = [
        "pi0's held-out outcomes (100 states x 5) against SIME - baseline on the same states, per Table I unit",
        f"{'unit':<30}{'pi0':>7}{'ICC':>7}{'all/none':>10}{'(indep.)':>10}{'hard':>6}"
        f"{'base-pi0':>10}{'SIME-pi0':>10}{'SIME-base':>11}  {'95% CI over states':<18}  never solved at collection pi0 -> SIME",
    ]
    for p in sorted(points, key=lambda p: p["pi0_icc"]):
        low, high = p["sime_minus_baseline_ci"]
        lines.append(
            f"{p['unit']:<30}{p['pi0']:>7.3f}{p['pi0_icc']:>7.2f}{p['pi0_all_or_nothing']:>10.2f}"
            f"{p['pi0_all_or_nothing_if_independent']:>10.2f}{p['pi0_hard_states']:>6d}{p['baseline_minus_pi0']:>+10.3f}"
            f"{p['sime_minus_pi0']:>+10.3f}{p['sime_minus_baseline']:>+11.3f}  [{low:+.3f},{high:+.3f}]    "
            f"{p['collect_never_solved_pi0']:>3d} -> {p['collect_never_solved_sime']:>2d} "
            f"({p['collect_rescued']} rescued, {p['collect_lost']} lost)"
        )
    for s in summary:
        where = "within row" if s["within_row"] else "pooled"
        lines.append(
            f"{s['group']}, {where}: r({s['x']}, SIME - baseline) = {s['r']:+.2f} "
            f"[{s['r_ci'][0]:+.2f}, {s['r_ci'][1]:+.2f}] over {s['units']} units"
        )
    return "\n".join(lines) + "\n"


def plot(points: list[dict[str, Any]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for i, row in enumerate(sorted({p["row"] for p in points})):
        mine = [p for p in points if p["row"] == row]
        y = np.array([p["sime_minus_baseline"] for p in mine])
        low, high = np.array([p["sime_minus_baseline_ci"] for p in mine]).T
        marker = "s" if mine[0]["denoiser"] == "unet" else "o"
        x = [p["pi0_icc"] for p in mine]
        ax.errorbar(x, y, yerr=[y - low, high - y], fmt=marker, color=f"C{i}", alpha=0.8, capsize=2, label=row)
    ax.axhline(0, color="grey", lw=0.8)
    ax.set_xlabel("π0's ICC on held-out states (1: the state decides the outcome)")
    ax.set_ylabel("SIME − baseline, held-out success")
    ax.set_title("One point per Table I unit (95 % CI over states)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(OUT / "premise_vs_gain.png", dpi=120)
    plt.close(fig)


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    points = [point(name, unit["results"]) for name, unit in load_units().items()]
    summary = summarize(points)
    (OUT / "points.json").write_text(json.dumps(points, indent=2))
    (OUT / "summary.json").write_text(json.dumps(summary, indent=2))
    text = summary_text(points, summary)
    (OUT / "summary.txt").write_text(text)
    plot(points)
    print(text, end="")


if __name__ == "__main__":
    main()
