"""Fine-tune variants tested: a Table I unit's two arms fine-tuned again with one setting changed.

A fine-tuned π1 loads π0's weights and trains on the demos and the kept episodes. Which part
of that recipe costs π0's easy states is tested one setting at a time (``VARIANTS``):

- ``keep_normalizers``: π0's min-max normalizers kept instead of refitted on the new data,
  whose first steps otherwise see inputs and targets mapped otherwise than π0 learned them
  (``benchmarks/normalizer_shift.py`` measures how far).
- ``demo_share``: half of each batch drawn from the demos (``demo_share`` 0.5) instead of
  every window alike, under which the kept episodes, longer and more numerous than the
  demos, fill most batches (93 % of the windows of Lift-5 seed 1's SIME arm).
- ``finetune_5k``: a quarter of the fine-tune's steps (5k instead of 20k, the same cosine
  schedule compressed), to tell whether the easy-state cost grows with how far π1 drifts
  from π0.
- ``length_cap``: only the kept successes no longer than the longest demo (``length_cap``
  1.0). On Lift-5 seed 1 the kept episodes are of two kinds: direct grasps of 38–70 steps
  with one gripper close (the demos: 42–73 steps, one close each), and longer ones, most of
  them 149–200 steps of the 200-step limit with 3–7 closes, grasps closed on air and
  reopened (14 of SIME's 35 kept, 69 % of their steps; 4 of the baseline's 15, 58 %). This
  tells whether imitating that recovery is what costs π0's easy states (on that seed: a
  third of SIME's easy-state loss, none of the baseline's; benchmarks/RESULTS.md).
- ``retrain``: π1 trained from scratch for π0's steps (60k for the U-Net), as the paper and
  the released code do, instead of fine-tuned from π0; what the fine-tune shortcut costs.
  On 2 cores its two trainings take about 2 h side by side (Lift-5 seed 1: 3.1 h in all
  with its evaluations, its first hour sharing the cores), so it spans sessions
  (``benchmarks/carry.py`` packs the run folder with its checkpoints).

Each reruns the round-1 policies of both arms from the unit's own π0 and round-0
collections (copied from its run folder, so the kept episodes are the same ones) and
evaluates them on the unit's held-out states; only the variant's setting differs.
``--report`` pairs each rerun with its Table I unit, state by state.

    OMP_NUM_THREADS=1 python benchmarks/finetune_variants.py demo_share Lift --seed 1 --denoiser unet --demos 5 --parallel-arms
    python benchmarks/finetune_variants.py --report

A rerun lives in ``runs/finetune_variants/<variant>/<unit>/`` and resumes like a unit; a
finished one goes to ``results/finetune_variants/<variant>/units/<unit>.json``, and
``--report`` writes ``results/finetune_variants/<variant>/report.{json,txt,png}``. It
evaluates held out only (``in_sample_eval`` off), which halves its rollouts. Run it from the
repository root, where ``runs/table1/<unit>/`` holds the unit (a link to an unpacked bundle
will do); it needs the unit's π0 and both round-0 collections, not its fine-tunes.
``--report`` pairs with the unit's results file, or, while the unit is unfinished, with its
run folder's held-out evaluations. Cost on 2 cores for a U-Net Lift-5 unit: two 20k-step
fine-tunes side by side (about 40 min alone at 8–9 steps/s each) and two 100 × 5
evaluations (about 25 min side by side).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
from studies import copy_missing
from table1 import (
    DENOISERS,
    HARD_BELOW,
    per_state,
    signed,
    success_per_state,
    unit_command,
    unit_config,
    unit_name,
    wall_clock,
)
from table1 import OUT as TABLE1
from table1 import RUNS as TABLE1_RUNS

from sime.config import ImproveConfig
from sime.loop import run_improve
from sime.metrics import bootstrap_means, interval, success_summary
from sime.results import COLLECTION, EVAL, POLICY, policy_folder
from sime.storage import read_hdf5

HERE = Path(__file__).parent
OUT = HERE / "results" / "finetune_variants"
RUNS = Path("runs") / "finetune_variants"
# name: (the ImproveConfig settings it changes, its plot title)
VARIANTS: dict[str, tuple[dict[str, Any], str]] = {
    "keep_normalizers": ({"keep_normalizers": True}, "normalizers refitted (Table I) or kept (pi0's map)"),
    "demo_share": ({"demo_share": 0.5}, "windows drawn alike (Table I) or half of each batch from the demos"),
    "finetune_5k": ({"finetune_iterations": 5000}, "20k fine-tune steps (Table I) or 5k"),
    "retrain": ({"finetune": False, "finetune_iterations": None}, "fine-tuned from pi0 (Table I) or trained from scratch"),
    "length_cap": ({"length_cap": 1.0}, "every kept success (Table I) or those no longer than the longest demo"),
}
# (label, arm, whose results): π0 and the Table I unit's arms, then the variant's reruns
COLUMNS = (
    ("pi0", "pi0", "table1"),
    ("baseline_table1", "baseline", "table1"),
    ("sime_table1", "sime", "table1"),
    ("baseline_variant", "baseline", "rerun"),
    ("sime_variant", "sime", "rerun"),
)
LABELS = [label for label, _, _ in COLUMNS]
LOST_AT = 0.2  # an easy state counts as lost where the policy solves at most 1 attempt in 5


def rerun_config(variant: str, task: str, seed: int, denoiser: str, demos: int | None) -> ImproveConfig:
    """The Table I unit's config with the variant's settings and the in-sample evaluation left out."""
    config = unit_config(task, seed, denoiser, demos)
    if not config.finetune:
        raise SystemExit(f"{unit_name(task, seed, denoiser, demos)} trains round 1 from scratch: it has no fine-tune to vary")
    return dataclasses.replace(config, **VARIANTS[variant][0], in_sample_eval=False)


def shared_paths(seed: int) -> list[str | Path]:
    """What the rerun takes from the unit: the demos, π0 with its held-out evaluation, both collections."""
    pi0 = policy_folder(seed, 0, "init")
    return ["demos.hdf5", pi0 / POLICY, pi0 / EVAL] + [policy_folder(seed, 0, arm) / COLLECTION for arm in ("baseline", "sime")]


def run_rerun(variant: str, task: str, seed: int, denoiser: str, demos: int | None, parallel_arms: bool) -> Path:
    """Run (or resume) the variant's rerun of one unit; write its results when it finishes."""
    name = unit_name(task, seed, denoiser, demos)
    config, run = rerun_config(variant, task, seed, denoiser, demos), RUNS / variant / name
    command = unit_command(task, seed, denoiser, demos)
    copy_missing(TABLE1_RUNS / name, run, shared_paths(seed), f"run {command} until both arms have collected")
    with wall_clock(run) as sessions:
        results = run_improve(config, run, parallel_arms=parallel_arms)
    out = OUT / variant / "units" / f"{name}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"wall_s": sessions, "results": results}, indent=2))
    return out


def paired(name: str, rerun: dict[str, Any], table1: dict[str, Any]) -> dict[str, Any]:
    """The rerun beside its Table I unit on the same held-out states: each policy's success,
    overall and on π0's hard (< θ) and easy states, and the paired differences the test reads."""
    sources = {"table1": table1["results"], "rerun": rerun["results"]}
    if not np.array_equal(per_state(sources["rerun"], "pi0"), per_state(sources["table1"], "pi0")):
        raise SystemExit(f"{name}: the rerun's pi0 evaluation differs from the unit's, so the pairing is off")
    grid = np.stack([per_state(sources[source], arm) for _, arm, source in COLUMNS])  # (policies, states)
    hard = grid[0] < HARD_BELOW
    record: dict[str, Any] = {"unit": name, "states": int(grid.shape[1]), "hard_states": int(hard.sum())}
    controls = {"control_table1": success_per_state(table1["demos_only"])} if "demos_only" in table1 else {}
    record["easy_lost"] = lost_states(grid, ~hard, controls)
    for part, mask in (("all", np.ones_like(hard)), ("hard", hard), ("easy", ~hard)):
        record[part] = part_record(grid, mask)
    return record


def lost_states(grid: np.ndarray, easy: np.ndarray, controls: dict[str, np.ndarray]) -> dict[str, Any]:
    """π0's easy states each policy lost (solves at most ``LOST_AT``), the unit's demos-alone
    control among them where it has one, and how many of them two policies share (each rerun
    and its Table I arm, the two Table I arms): whether a loss is a few states turned dead or
    all a little worse, and whether the data decide which (the same states again) or the
    training's draw (an overlap near chance, ``a·b / easy states``)."""
    rates = {**dict(zip(LABELS, grid)), **controls}
    lost = {label: np.flatnonzero(easy & (rate <= LOST_AT)) for label, rate in rates.items()}
    pairs = [("baseline_table1", "baseline_variant"), ("sime_table1", "sime_variant"), ("baseline_table1", "sime_table1")]
    shared = {
        f"{a} & {b}": {"both": len(np.intersect1d(lost[a], lost[b])), "chance": len(lost[a]) * len(lost[b]) / int(easy.sum())}
        for a, b in pairs
    }
    ever = easy & (np.stack(list(rates.values())) <= LOST_AT).any(axis=0)
    # near π0's own boundary (its 3- and 4-of-5 states) or anywhere among the states it solves
    pi0 = {key: float(grid[0][m].mean()) if m.any() else None for key, m in (("on_lost", ever), ("on_the_others", easy & ~ever))}
    return {"states": {label: ids.tolist() for label, ids in lost.items()}, "shared": shared, "pi0": pi0}


def part_record(grid: np.ndarray, mask: np.ndarray) -> dict[str, Any]:
    """:func:`paired`'s numbers on the states of ``mask``; the intervals resample those states."""
    boot = bootstrap_means(list(grid[:, None, :]), mask=mask[None])
    boot = dict(zip(LABELS, boot[~np.isnan(boot).any(axis=1)].T))  # resamples that drew none of the part's states
    lead = {m: boot[f"sime_{m}"] - boot[f"baseline_{m}"] for m in ("table1", "variant")}
    return {
        **{label: float(rate[mask].mean()) for label, rate in zip(LABELS, grid)},
        **{f"{label}_minus_pi0_ci": list(interval(boot[label] - boot["pi0"])) for label in LABELS[1:]},
        **{
            f"{arm}_variant_minus_table1_ci": list(interval(boot[f"{arm}_variant"] - boot[f"{arm}_table1"]))
            for arm in ("baseline", "sime")
        },
        **{f"sime_minus_baseline_{m}_ci": list(interval(lead[m])) for m in lead},
        "lead_change_ci": list(interval(lead["variant"] - lead["table1"])),
    }


def table1_results(name: str, rerun: dict[str, Any]) -> dict[str, Any]:
    """The Table I unit's results, from its results file or, while the unit is still running
    (its in-sample evaluations, say), from its run folder's held-out evaluations, which is all
    :func:`paired` reads."""
    unit = TABLE1 / "units" / f"{name}.json"
    if unit.exists():
        return json.loads(unit.read_text())
    seed = next(iter(rerun["results"]["seeds"]))
    folder = TABLE1_RUNS / name
    stores = {
        arm: folder / (policy_folder(seed, 0, "init") if arm == "pi0" else policy_folder(seed, 1, arm)) / EVAL
        for arm in ("pi0", "baseline", "sime")
    }
    if not all(path.exists() for path in stores.values()):
        raise SystemExit(f"{unit} is missing and {folder} lacks a held-out evaluation: nothing to pair the rerun with")
    evals = {arm: {"eval": success_summary(read_hdf5(path))} for arm, path in stores.items()}
    rounds = [{"init": evals.pop("pi0")}, evals]
    return {"results": {"seeds": {seed: {"rounds": rounds}}}}


def report(variant: str) -> str:
    """Pair every finished rerun of ``variant`` with its Table I unit; write its report.{json,txt,png}."""
    out, records = OUT / variant, []
    for path in sorted((out / "units").glob("*.json")):
        rerun = json.loads(path.read_text())
        records.append(paired(path.stem, rerun, table1_results(path.stem, rerun)))
    if not records:
        return f"{variant}: no finished rerun yet"
    out.mkdir(parents=True, exist_ok=True)
    (out / "report.json").write_text(json.dumps(records, indent=2))
    text = "\n\n".join(record_text(r) for r in records)
    (out / "report.txt").write_text(f"{variant}\n\n{text}\n")
    plot(records, variant)
    return f"{variant}:\n{text}"


def record_text(r: dict[str, Any]) -> str:
    lines = [f"{r['unit']}: {r['states']} held-out states x 5, {r['hard_states']} hard for pi0 (< {HARD_BELOW})"]
    for part in ("all", "hard", "easy"):
        p = r[part]
        rates = ", ".join(f"{label} {p[label]:.3f}" for label in LABELS)
        lines.append(f"  {part}: {rates}")
        if part == "easy":
            lost = ", ".join(f"{label} {len(ids)}" for label, ids in r["easy_lost"]["states"].items())
            shared = ", ".join(f"{pair} {n['both']} (chance {n['chance']:.1f})" for pair, n in r["easy_lost"]["shared"].items())
            lines.append(f"    easy states lost (success <= {LOST_AT}): {lost}")
            lines.append(f"    lost by both: {shared}")
            pi0 = r["easy_lost"]["pi0"]
            on = {key: "-" if rate is None else f"{rate:.3f}" for key, rate in pi0.items()}
            lines.append(f"    pi0 on the easy states some policy lost {on['on_lost']}, on the others {on['on_the_others']}")
        lines.append(
            "    variant - table1: baseline {}, SIME {}; SIME - baseline table1 {}, variant {}; change {}".format(
                *(signed(p[k]) for k in ("baseline_variant_minus_table1_ci", "sime_variant_minus_table1_ci")),
                *(signed(p[k]) for k in ("sime_minus_baseline_table1_ci", "sime_minus_baseline_variant_ci", "lead_change_ci")),
            )
        )
    return "\n".join(lines)


def plot(records: list[dict[str, Any]], variant: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    parts = ("all", "hard", "easy")
    fig, axes = plt.subplots(1, len(records), figsize=(6 * len(records), 3.6), squeeze=False)
    for ax, r in zip(axes[0], records):
        width = 0.8 / len(LABELS)
        for i, label in enumerate(LABELS):
            offset = (i - (len(LABELS) - 1) / 2) * width  # the policies' bars centred on each part
            ax.bar(np.arange(len(parts)) + offset, [r[p][label] for p in parts], width, label=label)
        ax.set_xticks(range(len(parts)), [f"{p} states" for p in parts])
        ax.set_ylim(0, 1.02)
        ax.set_ylabel("held-out success")
        ax.set_title(r["unit"], fontsize=9)
    axes[0][-1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.suptitle(f"Fine-tunes with {VARIANTS[variant][1]}", fontsize=10)
    fig.tight_layout()
    fig.savefig(OUT / variant / "report.png", dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("variant", nargs="?", choices=sorted(VARIANTS), help="the setting the rerun changes")
    parser.add_argument("task", nargs="?", help="the Table I unit's task")
    parser.add_argument("--seed", type=int, default=0, help="the unit's training seed")
    parser.add_argument("--denoiser", choices=sorted(DENOISERS), default="mlp")
    parser.add_argument("--demos", type=int, help="the unit's demonstrations (default: the protocol's)")
    parser.add_argument("--parallel-arms", action="store_true", help="one process per arm (2 cores)")
    parser.add_argument(
        "--report", action="store_true", help="only pair the finished reruns (of every variant without one named)"
    )
    args = parser.parse_args()
    if args.task:
        print(f"wrote {run_rerun(args.variant, args.task, args.seed, args.denoiser, args.demos, args.parallel_arms)}", flush=True)
    if args.task or args.report:
        print("\n\n".join(report(v) for v in ([args.variant] if args.variant else sorted(VARIANTS))))
    else:
        parser.error("give a variant and a task, or --report")
