"""The paper's selection and ablation tables, and a multi-round curve, on Lift, beside the first result.

Each selection or ablation variant changes one thing of
benchmarks/configs/first_result_lift.json and runs only the SIME arm (``arms=["sime"]``).
It starts from the first result's run folder (runs/first_result_lift, made by
benchmarks/first_result.py): the demos and π0 of each seed are copied from there, and so,
for the selection variants, is the SIME arm's collection, because selection does not
change what was collected. Everything else is collected, trained and evaluated anew, on
the same evaluation states. The rounds study runs both arms for 3 rounds, seed 0 only: it
copies the first result's rounds 0 and 1 whole and adds rounds 2 and 3.

    python benchmarks/first_result.py Lift      # once, if runs/first_result_lift is missing
    python benchmarks/studies.py [selection|ablation|rounds]
        # writes results/studies_lift/{selection,ablation}.{txt,json,png}, rounds.{txt,png}
        # and each variant's config/results/report JSON
"""

import argparse
import json
import shutil
from collections.abc import Sequence
from pathlib import Path

from sime.config import ImproveConfig
from sime.loop import run_improve
from sime.report import comparison_table, result_table, write_report
from sime.results import COLLECTION, EVAL, POLICY, policy_folder, round_folder

HERE = Path(__file__).parent
BASE = Path("runs/first_result_lift")
OUT = HERE / "results" / "studies_lift"
SELECTION = {"selection_successes": {"selection": "successes"}, "selection_random": {"selection": "random"}}
ABLATION = {
    "ablation_action": {"exploration": {"kind": "action", "action_std": 0.1}},
    "ablation_ddim": {"exploration": {"kind": "ddim", "eta": 1.0}},
    "ablation_constant": {"exploration": {"kind": "modal", "noise_scale": 0.1, "schedule": "constant"}},
}


ROUNDS = {"rounds3": {"rounds": 3, "seeds": [0]}}  # one seed: 2 extra rounds of both arms take ~50 min here


def shared_paths(config: ImproveConfig, study: str) -> list[str | Path]:
    """What a study's run takes over from the base run: files or whole folders."""
    paths: list[str | Path] = ["demos.hdf5"]
    for seed in config.seeds:
        if study == "rounds":
            paths += [round_folder(seed, 0), round_folder(seed, 1)]
            continue
        pi0 = policy_folder(seed, 0, "init")
        paths += [pi0 / POLICY, pi0 / EVAL]
        if study == "selection":
            paths.append(policy_folder(seed, 0, "sime") / COLLECTION)
    return paths


def copy_missing(base: Path, run: Path, paths: Sequence[str | Path], hint: str) -> None:
    """Copy what a variant run shares with ``base`` (files or folders), unless it has them already."""
    for name in paths:
        source, target = base / name, run / name
        if target.exists():
            continue  # a resumed or unpacked run needs its base no more
        if not source.exists():
            raise FileNotFoundError(f"{source} is missing: {hint}")
        target.parent.mkdir(parents=True, exist_ok=True)
        (shutil.copytree if source.is_dir() else shutil.copy2)(source, target)


def run_variants(study: str, variants: dict) -> list[Path]:
    base = json.loads((HERE / "configs" / "first_result_lift.json").read_text())
    runs = []
    for name, overrides in variants.items():
        arms = {} if study == "rounds" else {"arms": ["sime"]}
        config = ImproveConfig(**{**base, **overrides, **arms})
        run = Path("runs") / f"studies_lift_{name}"
        copy_missing(BASE, run, shared_paths(config, study), "run benchmarks/first_result.py Lift first")
        run_improve(config, run)
        write_report(run)
        (OUT / run.name).mkdir(parents=True, exist_ok=True)
        for artifact in ("config.json", "results.json", "report.json"):
            shutil.copy(run / artifact, OUT / run.name / artifact)
        runs.append(run)
    return runs


def write_table(name: str, runs: list[Path]) -> None:
    table = comparison_table(runs)
    print(table, flush=True)
    (OUT / f"{name}.txt").write_text(table + "\n")
    rows = []
    for run in runs:
        results = json.loads((run / "results.json").read_text())
        sime = [r for r in results["summary"]["table"] if r["arm"] == "sime"][-1]
        selected = [s["rounds"][1]["sime"]["selected"] for s in results["seeds"].values()]
        rows.append(
            {
                "run": run.name,
                "exploration": results["config"]["exploration"],
                "selection": results["config"]["selection"],
                "sime_mean": sime["mean"],
                "sime_std": sime["std"],
                "per_seed": sime["per_seed"],
                "selected_per_seed": selected,
            }
        )
    (OUT / f"{name}.json").write_text(json.dumps(rows, indent=2))
    plot(name, rows)


def label(table: str, row: dict) -> str:
    if table == "selection":
        return {"inter_demo": "SR < 0.5", "successes": "all successes", "random": "random, size-matched"}[row["selection"]]
    explore = row["exploration"]
    return {
        "modal": f"modal σ={explore.get('noise_scale')}\n{explore.get('schedule')}",
        "action": f"action std={explore.get('action_std')}",
        "ddim": f"DDIM η={explore.get('eta')}",
    }[explore["kind"]]


def plot(name: str, rows: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    base = json.loads((BASE / "results.json").read_text())["summary"]["table"]
    pi0 = next(r for r in base if r["arm"] == "init")
    fig, ax = plt.subplots(figsize=(6, 3.5))
    labels = [label(name, r) for r in rows]
    ax.bar(labels, [r["sime_mean"] for r in rows], yerr=[r["sime_std"] for r in rows], capsize=4, color="tab:orange")
    for x, r in enumerate(rows):
        ax.plot([x] * len(r["per_seed"]), r["per_seed"], "k.", ms=6)
    ax.axhline(pi0["mean"], color="k", ls="--", label=f"pi0 {pi0['mean']:.3f}")
    ax.set(ylabel="evaluation success rate", ylim=(0, 1), title=f"Lift, {name}: SIME arm after one round (dots: seeds)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(OUT / f"{name}.png", dpi=120)
    plt.close(fig)


def main(which: list[str]) -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    if not which or "selection" in which:
        write_table("selection", [BASE] + run_variants("selection", SELECTION))
    if not which or "ablation" in which:
        write_table("ablation", run_variants("ablation", ABLATION) + [BASE])
    if not which or "rounds" in which:
        runs = run_variants("rounds", ROUNDS)
        table = result_table(json.loads((runs[0] / "results.json").read_text()))
        print(table, flush=True)
        (OUT / "rounds.txt").write_text(table + "\n")
        shutil.copy(runs[0] / "success_by_round.png", OUT / "rounds.png")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("which", nargs="*", help="selection, ablation and/or rounds (default: all)")
    main(parser.parse_args().which)
