"""How a retrained policy's held-out success moves with the number of self-collected episodes
it was given, over every committed Table I arm and selection or ablation variant (MLP).

On Can every π1 of seed 3 fell below π0, and by more the more episodes were added, whatever
explored or selected them; this puts each arm beside that trend, task by task. Each point
is one retrained policy: its round-1 selected episodes and its held-out success minus its
own π0's (same seed, demos and states). Per task, the Pearson correlation of that change
with log(1 + episodes). Reads only committed results, so it reruns in seconds:

    python benchmarks/added_episodes.py

and writes ``results/added_episodes/{points.json,summary.json,summary.txt,added_episodes.png}``.
A correlation over a task's seeds mixes their π0s; the variants of one seed share one (or
a rebuild of it from the same seeds: `pi0_equals_table1` in the unit).

The one controlled dose–response is the cap sweep: ``ablation_sime_rerun`` and the
``selection_sr_max<n>`` variants of a seed train on the same rollouts and the same SR < θ
rule, differing only in how many of the kept successes they add. Per such seed,
``cap_sweep.{json,png}`` give each policy's success and its difference from π0 with 95 %
bootstrap intervals over the evaluation states. Variants with ``retrain_offset`` train the
same data with another training seed: the sweep lists each data set's π1′ side by side (how far
training alone moves it), pools one training's SD over the task's seeds, and gives each data set's
mean over its trainings with intervals that count that training noise (``data_sets``); the
correlation above counts such a data set once.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from ablations import (
    RERUN,
    ROUNDS,
    SAME_AS_TABLE1,
    TRAINING,
    load_units,
    round1,
    same_pi0,
    seed_of,
    training_noise,
    training_sds,
)
from table1 import per_state

from sime.metrics import bootstrap_means, interval

OUT = Path(__file__).parent / "results" / "added_episodes"
CAPPED = "selection_sr_max"  # prefix of the variants that cap the rerun's selection


def point(results: dict[str, Any], arm: str, source: str) -> dict[str, Any]:
    seed, rounds = next(iter(results["seeds"].items()))
    pi0, pi1 = per_state(results, "pi0").mean(), per_state(results, arm).mean()
    return {
        "task": results["config"]["task"],
        "seed": int(seed),
        "source": source,
        "selected": int(rounds["rounds"][1][arm]["selected"]),
        "pi0": float(pi0),
        "pi1": float(pi1),
        "change": float(pi1 - pi0),
    }


def collect_points(units: dict[tuple[str, str], list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """Table I's baseline and SIME arms, and every finished single-round variant's SIME arm,
    as ``ablations.load_units`` finds them (it files Table I's MLP units under ``ablation_sime``)."""
    points = []
    for (_, variant), found in sorted(units.items()):
        if variant == "ablation_sime":
            points += [point(u["results"], arm, f"table1_{arm}") for u in found for arm in ("baseline", "sime")]
        elif variant not in (*SAME_AS_TABLE1, *ROUNDS, *TRAINING):
            # a retraining repeats its data's point: the correlation counts each data set once
            points += [point(u["results"], "sime", variant) for u in found if not retrain_offset(u)]
    return points


def retrain_offset(unit: dict[str, Any]) -> int:
    return unit["results"]["config"].get("retrain_offset", 0)  # units from before the field: 0


def correlation(points: list[dict[str, Any]]) -> float | None:
    x, y = np.log1p([p["selected"] for p in points]), np.array([p["change"] for p in points])
    return float(np.corrcoef(x, y)[0, 1]) if len(points) > 2 and x.std() and y.std() else None


def summarize(points: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per task, over all its seeds (seed None), and within each seed that has at least four
    retrained policies (its variants: one π0, so only what was added differs)."""
    summary = []
    for task in sorted({p["task"] for p in points}):
        mine = [p for p in points if p["task"] == task]
        groups = [(None, mine)] + [(s, [p for p in mine if p["seed"] == s]) for s in sorted({p["seed"] for p in mine})]
        summary += [
            {"task": task, "seed": seed, "points": len(group), "pearson_log_selected": correlation(group)}
            for seed, group in groups
            if seed is None or len(group) >= 4
        ]
    return summary


def cap_sweeps(units: dict[tuple[str, str], list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """Per task and seed with the rerun and at least one capped variant from the rerun's π0:
    each policy's episodes added, held-out success and difference from that π0 (paired over states)."""
    by_seed: dict[tuple[str, int], dict[str, dict[str, Any]]] = {}
    for (task, variant), found in sorted(units.items()):
        if variant.startswith((RERUN, CAPPED)):
            for unit in found:
                by_seed.setdefault((task, seed_of(unit)), {})[variant] = unit
    sds, sweeps = training_sds(units), []
    for (task, seed), runs in sorted(by_seed.items()):
        rerun = runs.get(RERUN)
        same = {v: u for v, u in runs.items() if same_pi0(u["results"], rerun["results"])} if rerun else {}
        if len(same) < 2:
            continue
        pi0 = per_state(rerun["results"], "pi0")
        policies, outcomes = [], {}
        for variant, unit in same.items():
            pi1 = outcomes[variant] = per_state(unit["results"], "sime")
            samples = bootstrap_means([pi0[None], pi1[None]])
            policies.append(
                {
                    "variant": variant,
                    "selected": int(round1(unit)["selected"]),
                    "draw_seed": unit["results"]["config"].get("draw_seed", 0),
                    "retrain_offset": retrain_offset(unit),
                    "pi1": float(pi1.mean()),
                    "pi1_ci": list(interval(samples[:, 1])),
                    "change_ci": list(interval(samples[:, 1] - samples[:, 0])),
                }
            )
        policies.sort(key=lambda p: p["selected"])
        sweep = {"task": task, "seed": seed, "pi0": float(pi0.mean()), "policies": policies}
        sweep["retrained"] = retrainings(policies, outcomes)
        if task in sds:  # one training's SD, pooled over the task's seeds
            sweep["training_sd"], sweep["training_sd_dof"] = sds[task]
            sweep["data_sets"] = data_set_means(policies, outcomes, pi0, sds[task][0])
        sweeps.append(sweep)
    return sweeps


def sweep_lines(sweeps: list[dict[str, Any]]) -> list[str]:
    lines = ["cap sweep: the rerun's rollouts and SR < 0.5 rule, only the number of kept successes added differs"]
    for sweep in sweeps:
        lines.append(f"{sweep['task']} seed {sweep['seed']}, pi0 {sweep['pi0']:.3f}:")
        lines += [
            f"  {p['variant']:<34}{p['selected']:>4} added  pi1 {p['pi1']:.3f}  minus pi0 "
            + "[{:+.3f},{:+.3f}]".format(*p["change_ci"])
            for p in sweep["policies"]
        ]
        lines += [
            f"  retrained on the same {r['selected']} episodes: pi1 {', '.join(f'{v:.3f}' for v in r['pi1'])};"
            + " highest minus lowest {:.3f}, paired over states [{:+.3f},{:+.3f}]".format(r["range"], *r["range_ci"])
            for r in sweep["retrained"]
        ]
        if "data_sets" in sweep:
            lines.append(
                f"  pooled SD of one training's pi1' on fixed data ({sweep['task']}, all seeds): "
                f"{sweep['training_sd']:.3f} ({sweep['training_sd_dof']} d.f.); each data set over its trainings, "
                "95% CI over states and training noise:"
            )
            lines += [
                f"    {d['selected']:>3} added, draw {d['draw_seed']}, {d['trainings']} training(s): pi1 {d['pi1_mean']:.3f} "
                + "minus pi0 [{:+.3f},{:+.3f}]  minus the rerun's data [{:+.3f},{:+.3f}]".format(
                    *d["minus_pi0_ci"], *d["minus_rerun_data_ci"]
                )
                for d in sweep["data_sets"]
            ]
    return lines


def by_data(policies: list[dict[str, Any]]) -> dict[tuple[int, int], list[dict[str, Any]]]:
    """A sweep's policies by data set: (episodes added, draw seed); more than one is a retraining."""
    found: dict[tuple[int, int], list[dict[str, Any]]] = {}
    for p in policies:
        found.setdefault((p["selected"], p["draw_seed"]), []).append(p)
    return dict(sorted(found.items()))


def data_set_means(
    policies: list[dict[str, Any]], outcomes: dict[str, np.ndarray], pi0: np.ndarray, sd: float
) -> list[dict[str, Any]]:
    """Each data set's π1′ averaged over its trainings, against π0 and against the rerun's data
    set, with 95 % intervals that count training noise as well as states: the states are
    resampled (paired), and each policy mean, π0's included, gets a normal draw of SD sd/√n for
    its n trainings, sd being the pooled SD of one training on fixed data (``ablations.training_sds``)."""
    groups = by_data(policies)
    grids = [np.mean([outcomes[p["variant"]] for p in same], axis=0) for same in groups.values()]
    trainings = np.array([1] + [len(same) for same in groups.values()])
    samples = bootstrap_means([pi0[None], *(g[None] for g in grids)])
    samples += training_noise(samples.shape, sd / np.sqrt(trainings))
    rerun = next(i for i, same in enumerate(groups.values(), 1) if any(p["variant"] == RERUN for p in same))
    return [
        {
            "selected": selected,
            "draw_seed": draw_seed,
            "trainings": int(trainings[i]),
            "pi1_mean": float(grids[i - 1].mean()),
            "pi1_ci": list(interval(samples[:, i])),
            "minus_pi0_ci": list(interval(samples[:, i] - samples[:, 0])),
            "minus_rerun_data_ci": list(interval(samples[:, i] - samples[:, rerun])),
        }
        for i, (selected, draw_seed) in enumerate(groups, 1)
    ]


def retrainings(policies: list[dict[str, Any]], outcomes: dict[str, np.ndarray]) -> list[dict[str, Any]]:
    """Each data set (count and draw) trained more than once: its π1′ per training seed, and the
    highest minus the lowest with its interval over states, which holds training fixed; where
    that interval leaves zero, a paired interval understates a single retraining's spread."""
    found = []
    for (selected, draw_seed), same_data in by_data(policies).items():
        if len(same_data) > 1:
            ordered = sorted(same_data, key=lambda p: p["pi1"])
            low, high = outcomes[ordered[0]["variant"]], outcomes[ordered[-1]["variant"]]
            samples = bootstrap_means([low[None], high[None]])
            found.append(
                {
                    "selected": selected,
                    "draw_seed": draw_seed,
                    "pi1": [p["pi1"] for p in same_data],
                    "range": float(high.mean() - low.mean()),
                    "range_ci": list(interval(samples[:, 1] - samples[:, 0])),
                }
            )
    return found


def plot_sweeps(sweeps: list[dict[str, Any]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(sweeps), figsize=(3.4 * len(sweeps), 3.2), squeeze=False, sharey=True)
    for ax, sweep in zip(axes[0], sweeps):
        for retrained, marker, label in ((False, "o", "pi1' (95% CI over states)"), (True, "x", "retrained, other seed")):
            mine = [p for p in sweep["policies"] if bool(p["retrain_offset"]) == retrained]
            if mine:
                y = np.array([p["pi1"] for p in mine])
                err = np.abs(np.array([p["pi1_ci"] for p in mine]).T - y)
                x = [p["selected"] + 0.3 * p["retrain_offset"] for p in mine]  # side by side, not on top
                ax.errorbar(x, y, yerr=err, marker=marker, linestyle="none", capsize=3, label=label)
        ax.axhline(sweep["pi0"], color="black", linewidth=0.8, linestyle="--", label="pi0")
        ax.set_title(f"{sweep['task']} seed {sweep['seed']}", fontsize=9)
        ax.set_xlabel("kept successes added (cap)", fontsize=8)
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel("held-out success", fontsize=8)
    fig.tight_layout()
    fig.savefig(OUT / "cap_sweep.png", dpi=110)
    plt.close(fig)


def plot(points: list[dict[str, Any]], summary: list[dict[str, Any]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pooled = [row for row in summary if row["seed"] is None]
    fig, axes = plt.subplots(1, len(pooled), figsize=(3.2 * len(pooled), 3.2), squeeze=False)
    style = {"table1_baseline": ("s", "tab:blue"), "table1_sime": ("o", "tab:orange")}
    for ax, row in zip(axes[0], pooled):
        for p in (p for p in points if p["task"] == row["task"]):
            marker, color = style.get(p["source"], ("^", "tab:green"))
            ax.plot(1 + p["selected"], p["change"], marker, color=color, alpha=0.8)
        ax.axhline(0, color="black", linewidth=0.8)
        ax.set_xscale("log")
        ax.set_xlim(0.8, 600)  # one range for every task, so the panels compare
        r = row["pearson_log_selected"]
        ax.set_title(f"{row['task']} (all seeds: r = {r:+.2f})" if r is not None else row["task"], fontsize=9)
        ax.set_xlabel("1 + self-collected episodes added", fontsize=8)
    axes[0][0].set_ylabel("pi1 − pi0, held-out success", fontsize=8)
    fig.suptitle("Table I baseline (blue), Table I SIME (orange), selection and ablation variants (green)", fontsize=9)
    fig.tight_layout()
    fig.savefig(OUT / "added_episodes.png", dpi=110)
    plt.close(fig)


def main() -> None:
    units = load_units()
    points = collect_points(units)
    summary = summarize(points)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "points.json").write_text(json.dumps(points, indent=2))
    (OUT / "summary.json").write_text(json.dumps(summary, indent=2))
    lines = ["pi1 - pi0 (held-out) against self-collected episodes added, per retrained policy (MLP)"]
    lines += [f"{'task':<20}{'seed':>5}  {'source':<22}{'selected':>9}  {'pi0':>6}  {'pi1':>6}  {'change':>7}"]
    lines += [
        f"{p['task']:<20}{p['seed']:>5}  {p['source']:<22}{p['selected']:>9}  {p['pi0']:>6.3f}  {p['pi1']:>6.3f}  {p['change']:>+7.3f}"
        for p in sorted(points, key=lambda p: (p["task"], p["seed"], p["selected"]))
    ]
    for row in summary:
        r = "-" if row["pearson_log_selected"] is None else f"{row['pearson_log_selected']:+.2f}"
        seeds = "all seeds" if row["seed"] is None else f"seed {row['seed']}"
        lines.append(f"{row['task']}, {seeds}: Pearson r(log(1 + selected), pi1 - pi0) = {r} over {row['points']} policies")
    sweeps = cap_sweeps(units)
    (OUT / "cap_sweep.json").write_text(json.dumps(sweeps, indent=2))
    lines += sweep_lines(sweeps)
    (OUT / "summary.txt").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    plot(points, summary)
    if sweeps:
        plot_sweeps(sweeps)


if __name__ == "__main__":
    main()
