"""The paper's selection table, ablation table and five-round curve, on Table I's protocol.

A *variant* changes one thing of a Table I unit (benchmarks/table1.py: same task, seed,
demos, π0 and evaluation states). Selection and ablation variants run the SIME arm only; the
rounds variant runs both arms for five rounds. Each variant takes from the Table I unit of
its task and seed what it cannot change: the demos and π0 with its evaluations, for
``rounds5`` the whole of round 0 and 1, and for a variant that changes only what follows the
collection (``selection_sr_iql``) the SIME arm's round-0 rollouts where the run folder has
them; a variant whose collection another variant of the unit has played with Table I's π0
(``selection_none`` after ``selection_random``) takes it from that variant's run. So the
Table I unit must have run first; where its run folder is gone (a new checkout
keeps ``results/`` but not ``runs/``) the variant rebuilds those from the same seeds and
records in ``pi0_equals_table1`` whether π0's evaluations came out equal to the committed
unit's (training and rollouts are deterministic on one machine: the pairing holds only if
they did); where they did, they are copied into the Table I run folder, so the next variant
of that task and seed starts from them. Where they did not, ``ablation_sime_rerun`` reruns
Table I's SIME arm from the rebuilt π0, and the report pairs every variant that shares that
π0 with it (column "rerun SIME, same pi0"). A variant runs in
``runs/ablations/<task>_seed<seed>_<variant>/`` and resumes when run again; finished
variants go to ``results/ablations/units/``. ``--report`` writes
``results/ablations/{selection,ablation}.{txt,json,png}`` with the paper's Can-20 gains beside
ours (a variant run on several tasks also gets its gain averaged over them, beside Table I's
SIME on the same seeds: ``{selection,ablation}_average.json``), ``rounds.{txt,json,png}``
(pooled over the seeds that reached each round, with how many evaluation states each policy
never solved) with ``rounds_per_seed.json`` (each seed alone), ``rounds_rise.json`` (each
arm's rise over the last two rounds, the paper's "keeps rising" read as a paired interval,
pooled and per seed) and ``rounds_rebuilt.json`` (a rounds unit that rebuilt
π0 and round 1 on today's code, against its Table I unit), and ``training.{txt,json}``
(``train120k``: all three arms trained twice as long, beside Table I's same seeds).

    OMP_NUM_THREADS=1 python benchmarks/table1.py pick-place-wall-v3 --seed 0          # first
    OMP_NUM_THREADS=1 python benchmarks/ablations.py pick-place-wall-v3 selection_random --seed 0
    python benchmarks/ablations.py --report

``--denoiser unet`` varies Table I's U-Net unit instead (row ``Can-unet``, files
``<task>-unet_seed<seed>_<variant>``; its rows stay out of the averages over tasks, which are
over the main rows), e.g. the intra-demo weights on the U-Net's collection, which the variant
reuses from the unit's run folder:

    OMP_NUM_THREADS=2 python benchmarks/ablations.py Can selection_sr_iql --seed 1 --denoiser unet

``--demos`` varies a unit of Table I's headroom rows, run on fewer demos than the protocol's
(row ``Lift-5demos-unet``; also outside the averages):

    OMP_NUM_THREADS=2 python benchmarks/ablations.py Lift selection_sr_iql --seed 2 --denoiser unet --demos 5

Cost on 2 cores with the MLP denoiser: a selection or ablation variant is one collection,
one 60k-step training and two evaluations (about 50 min for pick-place-wall); ``rounds5``
is four more rounds of both arms (about 80 min a round, 5.5 h per seed); ``train120k`` is a
whole unit at twice the training (three 120k-step policies, about 3.5 h). These outlive a
session, so it can be committed round by round: the run folder's results.json is rewritten
after every round, and

    python benchmarks/ablations.py pick-place-wall-v3 rounds5 --seed 0 --save-progress

copies the rounds done so far into ``results/ablations/units/`` for ``--report``.

``unet`` is a whole unit with the paper's U-Net denoiser for all three policies (the MLP's
Can π0 left outcomes to the attempt, the U-Net's to the state: results/diversity). A U-Net
policy trains at about 11 steps/s on 2 cores (90 min for 60k steps), so a Can unit is
about 5 h; ``--pi0`` starts it from the diversity study's π0 (refused unless its training
config, seed and denoiser are the unit's; the checkpoint does not name its demos, and the
diversity study's 20 Can demos equal Table I's seed-0 ones), which makes the premise and
the learning result one π0's, and ``--parallel-arms`` plays and trains the two arms side by side:

    OMP_NUM_THREADS=1 python benchmarks/ablations.py Can unet --seed 0 --parallel-arms \
        --pi0 runs/diversity/Can_by_state_unet_60k/pi0.pt
"""

from __future__ import annotations

import argparse
import dataclasses
import filecmp
import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
from studies import copy_missing
from table1 import (
    DENOISERS,
    TASKS,
    per_state,
    round_entry,
    row_name,
    row_of,
    signed,
    success_per_state,
    unit_command,
    unit_config,
    unit_name,
    unit_rounds,
    wall_clock,
    with_ci,
)
from table1 import OUT as TABLE1
from table1 import RUNS as TABLE1_RUNS
from table1 import load_units as table1_units

from sime.config import ImproveConfig, from_dict
from sime.diffusion.train import checkpoint_metadata
from sime.loop import run_improve
from sime.metrics import average_gain_bootstrap, bootstrap_means, interval, pooled_within_sd
from sime.protocol import merge
from sime.results import COLLECTION, EVAL, EVAL_IN_SAMPLE, POLICY, policy_folder, round_folder
from sime.storage import parts_folder

HERE = Path(__file__).parent
OUT = HERE / "results" / "ablations"
RUNS = Path("runs") / "ablations"
SIGMA = {"kind": "modal", "noise_units": "normalized"}  # Table I's exploration, σ 0.1 annealed

# Variants and the paper's relative gain over π0 for them (Can-20, SIME arm; Tables III-IV).
SELECTION: dict[str, tuple[dict[str, Any], float | None]] = {
    "selection_none": ({"selection": "successes", "early_stop": False}, 0.076),
    "selection_random": ({"selection": "random", "early_stop": False}, 0.021),
    "selection_sr": ({}, 0.108),  # Table I's SIME arm itself
    "selection_sr_iql": ({"intra": "iql"}, 0.116),
    # SR < θ capped at 6 episodes (what σ 0.03 kept on Can seed 3): whether SIME's π1′ falls
    # below π0 because it adds more episodes or because of which it adds (results/added_episodes)
    "selection_sr_max6": ({"max_selected": 6}, None),
    # the same cap at half and twice 6: how π1′ moves with the number of episodes added
    "selection_sr_max3": ({"max_selected": 3}, None),
    "selection_sr_max12": ({"max_selected": 12}, None),
    # the cap at 6 with another draw of which 6: how much of max6's π1′ the draw decides
    "selection_sr_max6_draw1": ({"max_selected": 6, "draw_seed": 1}, None),
    # the same 6 episodes retrained with other training seeds: how much of max6's π1′ training decides
    "selection_sr_max6_retrain1": ({"max_selected": 6, "retrain_offset": 1}, None),
    "selection_sr_max6_retrain2": ({"max_selected": 6, "retrain_offset": 2}, None),
    "selection_sr_max6_draw1_retrain1": ({"max_selected": 6, "draw_seed": 1, "retrain_offset": 1}, None),
}
ABLATION: dict[str, tuple[dict[str, Any], float | None]] = {
    "ablation_action": ({"exploration": {"kind": "action", "action_std": 0.05}}, -0.102),
    "ablation_ddim": ({"exploration": {"kind": "ddim", "eta": 1.0}}, 0.014),
    "ablation_constant": ({"exploration": {**SIGMA, "noise_scale": 0.1, "schedule": "constant"}}, 0.100),
    "ablation_reversed": ({"exploration": {**SIGMA, "noise_scale": 0.1, "schedule": "reversed"}}, None),
    "ablation_sigma0.03": ({"exploration": {**SIGMA, "noise_scale": 0.03, "schedule": "annealed"}}, None),
    "ablation_sigma0.3": ({"exploration": {**SIGMA, "noise_scale": 0.3, "schedule": "annealed"}}, None),
    "ablation_sime": ({}, 0.108),  # Table I's SIME arm itself
    # Table I's SIME arm again, from a rebuilt π0: the paired reference of the variants that
    # rebuilt the same π0, and how far a rerun alone moves SIME's π1′
    "ablation_sime_rerun": ({}, 0.108),
    # the rerun's selected data retrained with another training seed: training's share of its π1′
    "ablation_sime_rerun_retrain1": ({"retrain_offset": 1}, None),
    "ablation_sime_rerun_retrain2": ({"retrain_offset": 2}, None),
}
RERUN = "ablation_sime_rerun"
ROUNDS = {"rounds5": ({"rounds": 5}, None)}
SEED_COLORS = ("tab:green", "tab:purple", "tab:brown", "tab:red", "tab:olive")  # not the arms' blue and orange
LATE_SPAN = 2  # the rounds over which "keeps rising or fades" is read: 3 to 5 of five
# Twice Table I's training for every policy, π0 included: pick-place-wall's success was still
# rising at 60k steps and its outcomes were more decided by the state at 120k (results/diversity).
# The paper's U-Net denoiser for every policy: on Can its π0 makes outcomes the state's (all or
# nothing on 0.86 of states over 10 trials, against 0.24 for Table I's MLP; results/diversity).
TRAINING = {
    "train120k": ({"train": {"iterations": 120_000}}, None),
    "unet": ({"policy": {"denoiser": "unet"}}, None),
}
VARIANTS = {**SELECTION, **ABLATION, **ROUNDS, **TRAINING}
BOTH_ARMS = (*ROUNDS, *TRAINING)
SAME_AS_TABLE1 = ("selection_sr", "ablation_sime")
# early_stop is not among them: it cuts the collection
AFTER_COLLECTION = ("selection", "max_selected", "draw_seed", "retrain_offset", "intra", "iql", "beta", "arms")


def variant_config(task: str, seed: int, variant: str, denoiser: str = "mlp", demos: int | None = None) -> ImproveConfig:
    """The config of ``variant`` of the Table I unit (task, seed, denoiser, demos)."""
    if variant not in VARIANTS:
        raise SystemExit(f"unknown variant {variant!r}; expected one of {sorted(VARIANTS)}")
    if variant in TRAINING and denoiser != "mlp":
        raise SystemExit(f"{variant} changes the training of an MLP unit; Table I's {denoiser} row is its own unit")
    base = unit_config(task, seed, denoiser, demos).to_dict()
    arms = {} if variant in BOTH_ARMS else {"arms": ["sime"]}
    return ImproveConfig(**merge(base, {**VARIANTS[variant][0], **arms}))


def shared_paths(seed: int, variant: str, config: ImproveConfig) -> list[str | Path]:
    """What a variant takes over from its Table I unit."""
    if variant in TRAINING:
        return ["demos.hdf5"]
    if variant in ROUNDS:
        return ["demos.hdf5", round_folder(seed, 0), round_folder(seed, 1)]
    evals = [EVAL, EVAL_IN_SAMPLE] if config.in_sample_eval else [EVAL]
    return ["demos.hdf5", pi0_path(seed), *(policy_folder(seed, 0, "init") / e for e in evals)]


def same_collection(config: ImproveConfig, other: ImproveConfig) -> bool:
    """Whether ``config`` collects the SIME arm's round 0 as ``other`` does: they differ only in
    fields read after the collection (selection, intra-demo weights, arms)."""
    mine, theirs = config.to_dict(), other.to_dict()
    return all(mine[k] == theirs.get(k) for k in mine if k not in AFTER_COLLECTION)


def collected_by(config: ImproveConfig, seed: int, base: Path, name: str) -> Path | None:
    """The run folder holding a finished SIME round-0 collection (``collection(seed)``) that
    ``config`` would play again (same seeds, same machine: bit for bit, except a Lift collection
    played before its model build was seeded, README): Table I's unit's run
    ``base``, or another variant's of the same unit ``name`` (``selection_none`` and
    ``selection_random`` both collect without early stopping) whose π0 is Table I's, byte for byte."""
    for folder in [base, *sorted(RUNS.glob(f"{name}_*"))]:
        played = folder / collection(seed)
        if not played.exists() or parts_folder(played).exists():
            continue
        if folder == base:
            other = unit_config(config.task, seed, config.policy["denoiser"], config.demos)
        elif (folder / "config.json").exists() and (folder / pi0_path(seed)).exists():
            other = ImproveConfig.from_file(folder / "config.json")
        else:
            continue
        # π0's bytes last: the one check that reads two whole checkpoints
        if same_collection(config, other) and (
            folder == base or filecmp.cmp(folder / pi0_path(seed), base / pi0_path(seed), shallow=False)
        ):
            return folder
    return None


def collection(seed: int) -> Path:
    """Where a run keeps the SIME arm's round-0 collection of training seed ``seed``."""
    return policy_folder(seed, 0, "sime") / COLLECTION


def pi0_path(seed: int) -> Path:
    """Where a run keeps π0 of training seed ``seed``."""
    return policy_folder(seed, 0, "init") / POLICY


def run_variant(
    task: str,
    seed: int,
    variant: str,
    parallel_arms: bool = False,
    pi0: Path | None = None,
    denoiser: str = "mlp",
    demos: int | None = None,
) -> Path:
    """Run (or resume) ``variant`` of the Table I unit (task, seed, denoiser, demos) and write its results."""
    command = unit_command(task, seed, denoiser, demos)
    if variant in SAME_AS_TABLE1:
        raise SystemExit(f"{variant} is Table I's SIME arm: run {command}")
    name = unit_name(task, seed, denoiser, demos)
    table1_unit = TABLE1 / "units" / f"{name}.json"
    if not table1_unit.exists():
        raise SystemExit(f"{table1_unit} is missing: run {command} first")
    base, run = TABLE1_RUNS / name, RUNS / f"{name}_{variant}"
    config = variant_config(task, seed, variant, denoiser, demos)
    shared = shared_paths(seed, variant, config)
    rebuilt = rebuilds(base, shared)
    if variant == RERUN and not rebuilt:
        raise SystemExit(f"{base} has Table I's pi0, from which {variant} would replay Table I's SIME arm exactly")
    if rebuilt:
        # a new checkout keeps committed results but not runs/: rebuild what the unit shared,
        # which the same seeds make the same on the same machine (checked below)
        print(f"{base} lacks {', '.join(map(str, shared))}: the variant rebuilds them (demos, pi0 and its evaluations)")
    else:
        copy_missing(base, run, shared, f"run {command} first")
        source = collected_by(config, seed, base, name)
        if source is not None:  # the same rollouts: replaying them would give these
            copy_missing(source, run, [collection(seed)], "")
    if pi0 is not None:
        adopt_pi0(pi0, run / pi0_path(seed), config, seed, variant)
    with wall_clock(run) as sessions:
        results = run_improve(config, run, parallel_arms=parallel_arms)
    unit = {"wall_s": sum(sessions), "finished": True, "results": results}
    if pi0 is not None:
        unit["pi0_from"] = str(pi0)
    if rebuilt and variant not in TRAINING:
        unit["pi0_equals_table1"] = same_pi0(results, json.loads(table1_unit.read_text())["results"])
        if unit["pi0_equals_table1"]:
            # the next variant of this task and seed takes them from here instead of rebuilding
            copy_missing(run, base, shared, f"{run} lost what it rebuilt")
        else:
            print(f"warning: the rebuilt pi0's evaluations differ from {table1_unit}: pairing with Table I is off")
    return write_unit(row_name(task, denoiser, demos), seed, variant, unit)


def rebuilds(base: Path, shared: list[str | Path]) -> bool:
    """Whether a variant rebuilds what it shares with its Table I unit: this machine's run
    folder of that unit (``base``) lacks some of it."""
    return not all((base / p).exists() for p in shared)


def adopt_pi0(source: Path, target: Path, config: ImproveConfig, seed: int, variant: str) -> None:
    """Start a training variant from a π0 trained elsewhere (e.g. the diversity study's, whose
    premise was measured on it); it must have been trained on the unit's demos, which the
    checkpoint does not record, with the unit's training config, seed and denoiser, which it does."""
    if variant not in TRAINING:
        raise SystemExit(f"--pi0 is for the training variants {sorted(TRAINING)}, not {variant!r}")
    trained = checkpoint_metadata(source)
    # the loop trains seed s's pi0 with training seed s (sime.loop)
    wanted = {"train": dataclasses.asdict(dataclasses.replace(config.train, seed=seed)), "denoiser": config.policy["denoiser"]}
    if trained["step"] < config.train.iterations or any(trained[k] != v for k, v in wanted.items()):
        raise SystemExit(f"{source} was not trained as {variant} trains pi0 ({wanted}); it was: {trained}")
    if not target.exists():
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(source, target)


def same_pi0(results: dict[str, Any], table1: dict[str, Any]) -> bool:
    """Whether π0's held-out (and, where measured, in-sample) per-state successes equal the Table I unit's."""
    mine, theirs = (unit_rounds(r)[0]["init"]["eval"] for r in (results, table1))
    pairs = [(mine, theirs)] + ([(mine["in_sample"], theirs["in_sample"])] if "in_sample" in theirs else [])
    return all(a["per_state_successes"] == b["per_state_successes"] for a, b in pairs)


def save_progress(task: str, seed: int, variant: str, denoiser: str = "mlp", demos: int | None = None) -> Path:
    """Store the rounds an unfinished rounds variant has done (its run folder's results.json,
    rewritten after every round), so that a variant longer than a session can be committed
    round by round; the finished run overwrites it."""
    if variant not in ROUNDS:
        raise SystemExit(f"--save-progress is for the rounds variants {sorted(ROUNDS)}, not {variant!r}")
    saved = RUNS / f"{unit_name(task, seed, denoiser, demos)}_{variant}" / "results.json"
    if not saved.exists():
        raise SystemExit(f"{saved} does not exist yet: the run has not finished a round")
    results = json.loads(saved.read_text())
    if len(unit_rounds(results)) < 2:  # π0 alone: every table reads round 1
        raise SystemExit(f"{saved} holds only pi0 (round 0): the run has not finished a round")
    config = variant_config(task, seed, variant, denoiser, demos)
    rebuilt = rebuilds(TABLE1_RUNS / unit_name(task, seed, denoiser, demos), shared_paths(seed, variant, config))
    unit = {"wall_s": None, "finished": "summary" in results, "rebuilt": rebuilt, "results": results}
    return write_unit(row_name(task, denoiser, demos), seed, variant, unit)


def write_unit(row: str, seed: int, variant: str, unit: dict[str, Any]) -> Path:
    """Write a variant of the Table I row ``row`` (:func:`table1.row_name`) and seed."""
    out = OUT / "units" / f"{row}_seed{seed}_{variant}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"variant": variant, "row": row, **unit}, indent=2))
    return out


def load_units() -> dict[tuple[str, str], list[dict[str, Any]]]:
    """Finished units by (Table I row, variant); the variants equal to Table I's SIME arm come
    from there, for the main rows and the rows some variant changes."""
    units: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for path in sorted((OUT / "units").glob("*.json")):
        unit = json.loads(path.read_text())
        # units written before variants named their row all vary a main row, named by its task
        row = unit.get("row", unit["results"]["config"]["task"])
        if unit.get("finished", True) or unit["variant"] in ROUNDS:  # only rounds report unfinished units
            units.setdefault((row, unit["variant"]), []).append(unit)
    varied = {row for row, _ in units}
    for unit in table1_units().values():
        config = unit["results"]["config"]
        task, denoiser, demos = row_of(config)
        row = row_name(task, denoiser, demos)
        if row == task or row in varied:
            for variant in SAME_AS_TABLE1:
                units.setdefault((row, variant), []).append(unit)
    return units


def training_sds(units: dict[tuple[str, str], list[dict[str, Any]]]) -> dict[str, tuple[float, int]]:
    """Per task, the SD of one training's SIME π1′ on fixed data and its degrees of freedom,
    pooled over the data sets trained more than once: units of one seed and one π0 whose
    configs differ only in ``retrain_offset``."""
    found: dict[tuple[str, ...], dict[int, float]] = {}
    for (task, _), runs in units.items():
        for unit in runs:
            config = from_dict(ImproveConfig, unit["results"]["config"]).to_dict()
            config.pop("retrain_offset")
            pi0 = str(per_state(unit["results"], "pi0").tolist())
            key = (task, json.dumps(config, sort_keys=True), pi0)
            found.setdefault(key, {})[id(unit)] = float(per_state(unit["results"], "sime").mean())
    groups: dict[str, list[list[float]]] = {}
    for (task, *_), trained in found.items():
        if len(trained) > 1:  # Table I's units sit under two variant names: id() counts each once
            groups.setdefault(task, []).append(list(trained.values()))
    return {task: (pooled_within_sd(g), sum(len(v) - 1 for v in g)) for task, g in groups.items()}


def training_noise(shape: tuple[int, ...], scale: float | np.ndarray) -> np.ndarray:
    """Seeded normal draws of SD ``scale`` (broadcast over ``shape``): the training noise that a
    paired bootstrap over states leaves out, to add to its samples."""
    return np.random.default_rng(0).normal(size=shape) * scale


def with_training_noise(differences: np.ndarray, sd: float) -> np.ndarray:
    """Bootstrap differences between two single trainings, widened by a normal draw of SD sd·√2."""
    return differences + training_noise(differences.shape, sd * np.sqrt(2))


def variant_grids(task: str, units: list[dict[str, Any]]) -> tuple[list[int], list[np.ndarray]]:
    """The variant's seeds and its (seeds, states) grids of π0, its SIME arm and Table I's
    SIME arm on the same seeds (paired: same π0, same evaluation states)."""
    seeds = [seed_of(u) for u in units]
    pi0 = np.stack([per_state(u["results"], "pi0") for u in units])
    sime = np.stack([per_state(u["results"], "sime") for u in units])
    reference = np.stack([per_state(table1_unit(task, seed)["results"], "sime") for seed in seeds])
    return seeds, [pi0, sime, reference]


def seed_of(unit: dict[str, Any]) -> int:
    return int(next(iter(unit["results"]["seeds"])))


def same_pi0_reruns(units: list[dict[str, Any]], reruns: list[dict[str, Any]]) -> list[dict[str, Any]] | None:
    """The SIME-arm rerun of each unit's seed, where every one of them started from the unit's
    own π0 (equal per-state evaluations), else None: a rerun pairs exactly with a variant that
    rebuilt π0, which Table I's SIME arm does not."""
    by_seed = {seed_of(r): r for r in reruns}
    matches = [by_seed.get(seed_of(u)) for u in units]
    if any(m is None or not same_pi0(u["results"], m["results"]) for u, m in zip(units, matches)):
        return None
    return matches  # type: ignore[return-value]


def variant_row(
    task: str,
    variant: str,
    units: list[dict[str, Any]],
    paper: float | None,
    reruns: list[dict[str, Any]],
    sd: float | None = None,
) -> dict[str, Any]:
    """One variant's row, with Table I's SIME arm on the same seeds beside it, since variants
    may have run on fewer seeds than Table I, and the SIME rerun from the same π0 where there is one.
    With one seed and the task's training SD ``sd``, each difference also gets an interval
    that counts training noise (with more seeds the bootstrap over seeds already does)."""
    seeds, (pi0, sime, reference) = variant_grids(task, units)
    matches = same_pi0_reruns(units, reruns)
    rerun = [np.stack([per_state(m["results"], "sime") for m in matches])] if matches else []
    boot = bootstrap_means([pi0, sime, reference, *rerun])
    gain = (sime.mean() - pi0.mean()) / pi0.mean() if pi0.mean() else None
    row = {
        "task": task,
        "variant": variant,
        "seeds": seeds,
        "pi0": float(pi0.mean()),
        "sime": float(sime.mean()),
        "sime_ci": list(interval(boot[:, 1])),
        "sime_gain": gain,
        "sime_minus_pi0_ci": list(interval(boot[:, 1] - boot[:, 0])),
        "table1_sime_same_seeds": float(reference.mean()),
        "minus_table1_sime_ci": list(interval(boot[:, 1] - boot[:, 2])),
        "selected": [round1(u)["selected"] for u in units],
        "collect_success": [round1(u)["collected"]["success_rate"] for u in units],
        "paper_gain_can20": paper,
    }
    if rerun:
        row["rerun_sime_same_pi0"] = float(rerun[0].mean())
        row["minus_rerun_sime_ci"] = list(interval(boot[:, 1] - boot[:, 3]))
    if sd is not None and len(seeds) == 1:
        row["training_sd"] = sd
        for name, other in (("minus_table1_sime", 2), ("minus_rerun_sime", 3)):
            if other < boot.shape[1]:
                row[f"{name}_with_training_ci"] = list(interval(with_training_noise(boot[:, 1] - boot[:, other], sd)))
    return row


def task_average(variant: str, by_task: dict[str, list[dict[str, Any]]], paper: float | None) -> dict[str, Any]:
    """A variant's relative gain over π0 averaged over the tasks it ran on (the paper's
    "average increment"), beside Table I's SIME arm on the same seeds; each task is
    resampled on its own, and the difference of the two gains is paired."""
    grids = {task: variant_grids(task, units) for task, units in sorted(by_task.items())}
    boot = average_gain_bootstrap([g for _, g in grids.values()])
    gains = [[(g[i].mean() - g[0].mean()) / g[0].mean() for i in (1, 2)] for _, g in grids.values()]
    return {
        "variant": variant,
        "seeds": {task: seeds for task, (seeds, _) in grids.items()},
        "sime_gain": float(np.mean([g[0] for g in gains])),
        "sime_gain_ci": list(interval(boot[:, 0])),
        "table1_sime_gain_same_seeds": float(np.mean([g[1] for g in gains])),
        "table1_sime_gain_ci": list(interval(boot[:, 1])),
        "gain_minus_table1_ci": list(interval(boot[:, 0] - boot[:, 1])),
        "paper_gain_can20": paper,
    }


def average_line(r: dict[str, Any]) -> str:
    seeds = ", ".join(f"{task} {seeds}" for task, seeds in r["seeds"].items())
    return (
        f"{r['variant']}, average over tasks ({seeds}): gain {r['sime_gain'] * 100:+.1f}% "
        f"[{r['sime_gain_ci'][0] * 100:+.1f}, {r['sime_gain_ci'][1] * 100:+.1f}], Table I SIME same seeds "
        f"{r['table1_sime_gain_same_seeds'] * 100:+.1f}%, difference [{r['gain_minus_table1_ci'][0] * 100:+.1f}, "
        f"{r['gain_minus_table1_ci'][1] * 100:+.1f}] points"
    )


def round1(unit: dict[str, Any]) -> dict[str, Any]:
    """The SIME arm's round-1 entry of a unit (one training seed)."""
    return unit_rounds(unit["results"])[1]["sime"]


def table1_unit(task: str, seed: int) -> dict[str, Any]:
    return json.loads((TABLE1 / "units" / f"{task}_seed{seed}.json").read_text())


def report() -> None:
    units = load_units()
    sds = training_sds(units)
    for table, variants in (("selection", SELECTION), ("ablation", ABLATION)):
        rows = [
            variant_row(
                task,
                variant,
                units[(task, variant)],
                variants[variant][1],
                units.get((task, RERUN), []),
                sds.get(task, (None, 0))[0],
            )
            for task, variant in sorted(units)
            if variant in variants
        ]
        by_variant: dict[str, dict[str, list[dict[str, Any]]]] = {}
        for row, variant in units:
            if variant in variants and variant not in SAME_AS_TABLE1 and row in TASKS:  # an average over main rows
                by_variant.setdefault(variant, {})[row] = units[(row, variant)]
        averages = [task_average(v, tasks, variants[v][1]) for v, tasks in sorted(by_variant.items()) if len(tasks) > 1]
        (OUT / f"{table}.json").write_text(json.dumps(rows, indent=2))
        (OUT / f"{table}_average.json").write_text(json.dumps(averages, indent=2))
        width = task_width(rows)
        lines = [
            f"{table} table, SIME arm pi1' on held-out states (95% bootstrap CI over seeds and states); paper: Can-20",
            f"{'task':<{width}}{'variant':<22}{'seeds':>6}  {'pi0':>6}  {'SIME':>22}  {'gain':>7}  {'paper':>7}  "
            f"{'Table I SIME, same seeds':>24}  {'difference CI':>16}  {'+ training':>16}  {'rerun SIME, same pi0':>20}  "
            f"{'difference CI':>16}  {'+ training':>16}  selected  collection success",
        ]
        for r in rows:
            gain = f"{r['sime_gain'] * 100:+.1f}%" if r["sime_gain"] is not None else "-"
            paper = f"{r['paper_gain_can20'] * 100:+.1f}%" if r["paper_gain_can20"] is not None else "-"
            cell, diff = with_ci(r, "sime"), signed(r["minus_table1_sime_ci"])
            rerun, rerun_diff = (
                (f"{r['rerun_sime_same_pi0']:.3f}", signed(r["minus_rerun_sime_ci"]))
                if "rerun_sime_same_pi0" in r
                else ("-", "-")
            )
            wide, rerun_wide = (
                signed(r[key]) if key in r else "-"
                for key in ("minus_table1_sime_with_training_ci", "minus_rerun_sime_with_training_ci")
            )
            lines.append(
                f"{r['task']:<{width}}{r['variant']:<22}{len(r['seeds']):>6}  {r['pi0']:>6.3f}  {cell:>22}  {gain:>7}  {paper:>7}  "
                f"{r['table1_sime_same_seeds']:>24.3f}  {diff:>16}  {wide:>16}  {rerun:>20}  {rerun_diff:>16}  "
                f"{rerun_wide:>16}  {r['selected']}  " + " ".join(f"{c:.2f}" for c in r["collect_success"])
            )
        lines += [
            f"+ training: a one-seed difference's interval widened by two single trainings' noise, SD {sd:.3f} x sqrt 2 "
            f"for {task} ({dof} d.f., from the variants that retrain one data set: retrain_offset); '-' where "
            "not measured or where the row's seeds are resampled"
            for task, (sd, dof) in sorted(sds.items())
        ]
        lines += [average_line(r) for r in averages]
        (OUT / f"{table}.txt").write_text("\n".join(lines) + "\n")
        print("\n".join(lines))
        plot_table(table, [r for r in rows if r["variant"] not in SAME_AS_TABLE1])
    rounds = {task: runs for (task, variant), runs in units.items() if variant in ROUNDS}
    if rounds:
        report_rounds(rounds)
    training = [training_row(task, variant, runs) for (task, variant), runs in sorted(units.items()) if variant in TRAINING]
    if training:
        report_training(training)


def training_row(task: str, variant: str, runs: list[dict[str, Any]]) -> dict[str, Any]:
    """All three arms as Table I trains them and as the training variant does, on the same
    seeds, demos and held-out states, so that every difference is paired."""
    seeds = [seed_of(u) for u in runs]
    sources = {"table1": [table1_unit(task, seed)["results"] for seed in seeds], variant: [u["results"] for u in runs]}
    keys = [(training, arm) for training in sources for arm in ("pi0", "baseline", "sime")]
    grids = [np.stack([per_state(r, arm) for r in sources[training]]) for training, arm in keys]
    boot = bootstrap_means(grids)
    col = {key: boot[:, i] for i, key in enumerate(keys)}
    row: dict[str, Any] = {"task": task, "variant": variant, "seeds": seeds, "eval_states": grids[0].shape[1]}
    for training in sources:
        for arm in ("pi0", "baseline", "sime"):
            row[f"{arm}_{training}"] = float(grids[keys.index((training, arm))].mean())
            row[f"{arm}_{training}_ci"] = list(interval(col[(training, arm)]))
        row[f"sime_minus_baseline_{training}_ci"] = list(interval(col[(training, "sime")] - col[(training, "baseline")]))
        row[f"selected_{training}"] = {
            arm: [unit_rounds(r)[1][arm]["selected"] for r in sources[training]] for arm in ("baseline", "sime")
        }
    row["pi0_minus_table1_ci"] = list(interval(col[(variant, "pi0")] - col[("table1", "pi0")]))
    return row


def task_width(rows: list[dict[str, Any]]) -> int:
    """The text tables' first column: the longest row name and a gap."""
    return max((len(r["task"]) for r in rows), default=len("task")) + 2


def report_training(rows: list[dict[str, Any]]) -> None:
    (OUT / "training.json").write_text(json.dumps(rows, indent=2))
    width = task_width(rows)
    lines = [
        "training: every policy as Table I trains it (MLP, 60k steps) or as the variant does (train120k: 120k steps;",
        "unet: the U-Net denoiser), same seeds, demos and held-out states",
        "(95% bootstrap CI over seeds and states; pairs share states)",
        f"{'task':<{width}}{'training':>10}{'seeds':>6}  {'pi0':>22}  {'baseline':>22}  {'SIME':>22}  {'SIME - baseline':>17}  selected (baseline / SIME)",
    ]
    for r in rows:
        for training in ("table1", r["variant"]):
            cells = [with_ci(r, f"{arm}_{training}") for arm in ("pi0", "baseline", "sime")]
            diff = signed(r[f"sime_minus_baseline_{training}_ci"])
            chosen = r[f"selected_{training}"]
            lines.append(
                f"{r['task']:<{width}}{training:>10}{len(r['seeds']):>6}  {cells[0]:>22}  {cells[1]:>22}  {cells[2]:>22}  {diff:>17}  "
                f"{chosen['baseline']} / {chosen['sime']}"
            )
        lines.append(f"{'':<{width}}pi0 {r['variant']} - Table I: {signed(r['pi0_minus_table1_ci'])}")
    (OUT / "training.txt").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def seed_rounds(runs: list[dict[str, Any]]) -> list[list[dict[str, Any]]]:
    """Each rounds unit's list of rounds (one seed per unit)."""
    return [unit_rounds(u["results"]) for u in runs]


def never_solved(evaluation: dict[str, Any]) -> int:
    """Evaluation states that no attempt solved: from such a state the next collection of the
    same policy keeps nothing unless its exploration reaches a success there."""
    return int((success_per_state(evaluation) == 0).sum())


def rounds_rows(task: str, runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Held-out success per round and arm over the seeds that have reached that round (round
    0 is π0, shared by both arms), with the paired CI of SIME − baseline; ``selected``,
    ``never_solved`` and ``collected_no_success`` (the share of the collection's states, the
    one that trained this round's policy) list one value per seed."""
    seeds = seed_rounds(runs)
    rows = []
    for r in range(max(len(s) for s in seeds)):
        done = [s for s in seeds if len(s) > r]
        entries = {arm: [round_entry(s, r, arm) for s in done] for arm in ("baseline", "sime")}
        grids = [np.stack([success_per_state(e["eval"]) for e in entries[arm]]) for arm in ("baseline", "sime")]
        boot = bootstrap_means(grids)
        rows.append(
            {
                "task": task,
                "round": r,
                "seeds": len(done),
                "eval_states": grids[0].shape[1],
                "baseline": float(grids[0].mean()),
                "sime": float(grids[1].mean()),
                "baseline_ci": list(interval(boot[:, 0])),
                "sime_ci": list(interval(boot[:, 1])),
                "sime_minus_baseline_ci": list(interval(boot[:, 1] - boot[:, 0])),
                "selected": {arm: [e.get("selected", 0) for e in entries[arm]] for arm in ("baseline", "sime")},
                "never_solved": {arm: [never_solved(e["eval"]) for e in entries[arm]] for arm in ("baseline", "sime")},
                # the round's collection states with no success: what neither selection nor retraining can draw from
                "collected_no_success": {
                    arm: [e["collected"]["all_failure"] for e in entries[arm] if "collected" in e] for arm in ("baseline", "sime")
                },
            }
        )
    return rows


def each_unit(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rounds units in the order of their seeds."""
    return sorted(runs, key=seed_of)


def per_seed_rows(task: str, runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """:func:`rounds_rows` of each seed alone: a mean over the seeds that reached a round moves
    with that set of seeds as well as with the rounds, and one seed's curve does not."""
    return [{**row, "seed": seed_of(u)} for u in each_unit(runs) for row in rounds_rows(task, [u])]


def late_rise(task: str, runs: list[dict[str, Any]], span: int = LATE_SPAN) -> dict[str, Any] | None:
    """Each arm's rise over the last ``span`` rounds, over the seeds that reached the last
    round, paired over seeds and states: the paper's multi-round claim (Fig. 3) is that
    SIME's keeps rising where the baseline's fades. None before any seed has ``span`` rounds."""
    seeds = seed_rounds(runs)
    last = max(len(s) for s in seeds) - 1
    if last < span:
        return None
    done = [s for s in seeds if len(s) > last]
    grids = [
        np.stack([success_per_state(round_entry(s, r, arm)["eval"]) for s in done])
        for arm in ("baseline", "sime")
        for r in (last - span, last)
    ]
    boot = bootstrap_means(grids)  # baseline then, baseline now, SIME then, SIME now
    rise = {"baseline": boot[:, 1] - boot[:, 0], "sime": boot[:, 3] - boot[:, 2]}
    return {
        "task": task,
        "rounds": [last - span, last],
        "seeds": len(done),
        **{f"{arm}_rise": float(grids[2 * i + 1].mean() - grids[2 * i].mean()) for i, arm in enumerate(("baseline", "sime"))},
        **{f"{arm}_rise_ci": list(interval(rise[arm])) for arm in rise},
        "sime_minus_baseline_rise_ci": list(interval(rise["sime"] - rise["baseline"])),
    }


def per_seed_rises(task: str, runs: list[dict[str, Any]], pooled: dict[str, Any]) -> list[dict[str, Any]]:
    """:func:`late_rise` of each seed that reached the pooled rise's last round, over the same rounds."""
    last = pooled["rounds"][1]
    return [{**late_rise(task, [u]), "seed": seed_of(u)} for u in each_unit(runs) if len(unit_rounds(u["results"])) > last]


def rise_line(r: dict[str, Any]) -> str:
    first, last = r["rounds"]
    who = f"seed {r['seed']}" if "seed" in r else f"the {r['seeds']} seed(s) that reached it"
    return (
        f"{r['task']}: rise from round {first} to {last} over {who}: "
        f"baseline {r['baseline_rise']:+.3f} {signed(r['baseline_rise_ci'])}, SIME {r['sime_rise']:+.3f} "
        f"{signed(r['sime_rise_ci'])}, SIME - baseline {signed(r['sime_minus_baseline_rise_ci'])}"
    )


def rebuilt_round1(task: str, runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Each rounds unit's π0 and round-1 policies beside its Table I unit's, which the same
    seeds, demos and states built on older code: how far a retraining moves them on the same
    (or, after a π0 that moved, nearly the same) data. Paired over states; units that shared
    Table I's files instead of rebuilding them are left out."""
    rows = []
    for unit in runs:
        seed, mine = seed_of(unit), unit["results"]
        # a finished unit that rebuilt says whether its π0 came out equal; one that did not shares Table I's
        if len(unit_rounds(mine)) < 2 or not unit.get("rebuilt", "pi0_equals_table1" in unit):
            continue
        theirs = table1_unit(task, seed)["results"]
        row: dict[str, Any] = {"task": task, "seed": seed, "pi0_equal": same_pi0(mine, theirs)}
        for arm in ("pi0", "baseline", "sime"):
            grids = [per_state(results, arm)[None] for results in (mine, theirs)]
            boot = bootstrap_means(grids)
            row[arm] = {"rebuilt": float(grids[0].mean()), "table1": float(grids[1].mean())}
            row[arm]["difference_ci"] = list(interval(boot[:, 0] - boot[:, 1]))
            if arm != "pi0":
                row[arm]["selected"] = [round_entry(unit_rounds(results), 1, arm)["selected"] for results in (mine, theirs)]
        rows.append(row)
    return rows


def rebuilt_line(r: dict[str, Any]) -> str:
    cells = [
        f"{arm} {r[arm]['rebuilt']:.3f} vs {r[arm]['table1']:.3f} {signed(r[arm]['difference_ci'])}"
        + (f" (kept {r[arm]['selected'][0]} / {r[arm]['selected'][1]})" if arm != "pi0" else "")
        for arm in ("pi0", "baseline", "sime")
    ]
    equal = "equal" if r["pi0_equal"] else "not equal"
    return f"{r['task']} seed {r['seed']} (pi0 {equal} state by state): " + "; ".join(cells)


def rounds_table(rows: list[dict[str, Any]], width: int) -> list[str]:
    """The text table's lines for ``rows`` of :func:`rounds_rows` (pooled, or one seed's)."""
    lines = [
        f"{'task':<{width}}{'round':>6}{'seeds':>6}  {'baseline':>22}  {'SIME':>22}  {'SIME - baseline':>17}  "
        "selected (baseline / SIME)  never solved (baseline / SIME)  collection states with no success"
    ]
    for r in rows:
        cells = [with_ci(r, arm) for arm in ("baseline", "sime")]
        diff = signed(r["sime_minus_baseline_ci"])
        selected = f"{r['selected']['baseline']} / {r['selected']['sime']}"
        never = f"{r['never_solved']['baseline']} / {r['never_solved']['sime']}"
        shares = " / ".join(
            "[" + ", ".join(f"{v:.2f}" for v in r["collected_no_success"][arm]) + "]" for arm in ("baseline", "sime")
        )
        lines.append(
            f"{r['task']:<{width}}{r['round']:>6}{r['seeds']:>6}  {cells[0]:>22}  {cells[1]:>22}  {diff:>17}  "
            f"{selected:<26}  {never:<30}  {shares}"
        )
    return lines


def report_rounds(rounds: dict[str, list[dict[str, Any]]]) -> None:
    rows = [row for task, runs in sorted(rounds.items()) for row in rounds_rows(task, runs)]
    (OUT / "rounds.json").write_text(json.dumps(rows, indent=2))
    seed_rows = [row for task, runs in sorted(rounds.items()) for row in per_seed_rows(task, runs)]
    (OUT / "rounds_per_seed.json").write_text(json.dumps(seed_rows, indent=2))
    pooled = {task: r for task, runs in sorted(rounds.items()) if (r := late_rise(task, runs)) is not None}
    seed_rises = [r for task, rise in pooled.items() for r in per_seed_rises(task, rounds[task], rise)]
    (OUT / "rounds_rise.json").write_text(json.dumps({"pooled": list(pooled.values()), "per_seed": seed_rises}, indent=2))
    width = task_width(rows)
    lines = [
        "multi-round table, held-out success per round (round 0 = pi0; 95% bootstrap CI over seeds and states)",
        "paper (Can-10 and Can-20, Fig. 3, given as a figure only): SIME keeps rising over 5 rounds; the baseline's gain fades",
        "never solved: evaluation states that no attempt solved, per seed",
        *rounds_table(rows, width),
        *(rise_line(r) for r in pooled.values()),
    ]
    for seed in sorted({r["seed"] for r in seed_rows}):
        lines += [f"each seed alone: seed {seed} (CI over states)"]
        lines += rounds_table([r for r in seed_rows if r["seed"] == seed], width)
        lines += [rise_line(r) for r in seed_rises if r["seed"] == seed]
    rebuilt = [r for task, runs in sorted(rounds.items()) for r in rebuilt_round1(task, runs)]
    (OUT / "rounds_rebuilt.json").write_text(json.dumps(rebuilt, indent=2))
    if rebuilt:
        lines.append("rounds units rebuilt against Table I's unit of the same seed (held out, paired CI of rebuilt - Table I):")
        lines += [rebuilt_line(r) for r in rebuilt]
    (OUT / "rounds.txt").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    plot_rounds(seed_rows)


def plot_table(table: str, rows: list[dict[str, Any]]) -> None:
    """``<table>.png``: each variant's π1′ beside π0, and its paired difference from Table I's
    SIME arm on the same seeds, the comparison the table is about."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(9, 0.4 * len(rows) + 1.4), sharey=True)
    y = np.arange(len(rows))[::-1]
    for yi, r in zip(y, rows):
        low, high = r["sime_ci"]
        left.errorbar(r["sime"], yi, xerr=[[r["sime"] - low], [high - r["sime"]]], fmt="o", color="tab:orange", capsize=3)
        left.plot(r["pi0"], yi, "|", color="tab:gray", markersize=12)
        left.plot(r["table1_sime_same_seeds"], yi, "x", color="black")
        low, high = r["minus_table1_sime_ci"]
        mid = r["sime"] - r["table1_sime_same_seeds"]
        color = "tab:red" if high < 0 else "tab:green" if low > 0 else "tab:gray"
        right.errorbar(mid, yi, xerr=[[mid - low], [high - mid]], fmt="o", color=color, capsize=3)
    paper = ["-" if r["paper_gain_can20"] is None else f"{r['paper_gain_can20'] * 100:+.1f}%" for r in rows]
    labels = [f"{r['task']} {r['variant']}\n{len(r['seeds'])} seed(s), paper {p}" for r, p in zip(rows, paper)]
    left.set_yticks(y, labels, fontsize=7)
    left.set_xlabel("held-out success: variant (orange), π0 (|), Table I SIME (x)", fontsize=8)
    right.axvline(0, color="black", linewidth=0.8)
    right.set_xlabel("variant − Table I SIME, same seeds (95% CI)", fontsize=8)
    fig.suptitle(f"{table} table (SIME arm; paper numbers are Can-20 gains over π0)", fontsize=9)
    fig.tight_layout()
    fig.savefig(OUT / f"{table}.png", dpi=110)
    plt.close(fig)


def error_arms(row: dict[str, Any], key: str, ci_key: str) -> list[list[float]]:
    """matplotlib's error arms for ``row[key]`` and its interval: a percentile interval need
    not contain the mean it is drawn around, and ``errorbar`` refuses a negative arm."""
    low, high = row[ci_key]
    return [[max(row[key] - low, 0.0)], [max(high - row[key], 0.0)]]


def plot_rounds(seed_rows: list[dict[str, Any]]) -> None:
    """``rounds.png``: one panel per seed (task) with both arms' held-out success by round, on
    one y-scale, and a last panel with every seed's paired SIME − baseline by round. One
    seed's curve a panel, because a mean over the seeds that reached a round moves with the set."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    units: dict[tuple[str, int], list[dict[str, Any]]] = {}
    for r in sorted(seed_rows, key=lambda r: (r["task"], r["seed"])):
        units.setdefault((r["task"], r["seed"]), []).append(r)
    fig, axes = plt.subplots(1, len(units) + 1, figsize=(2.6 * (len(units) + 1), 3.0), sharex=True)
    for ax, ((task, seed), mine) in zip(axes, units.items()):
        for arm, color in (("baseline", "tab:blue"), ("sime", "tab:orange")):
            ax.plot([r["round"] for r in mine], [r[arm] for r in mine], "o-", color=color, label=arm)
            ax.fill_between([r["round"] for r in mine], *zip(*(r[arm + "_ci"] for r in mine)), color=color, alpha=0.15)
        ax.set_title(f"{task} seed {seed}", fontsize=8)
        ax.set_ylim(0, 1)
        ax.set_xlabel("round (0 = π0)", fontsize=8)
    axes[0].set_ylabel("held-out success (CI over states)", fontsize=8)
    axes[0].legend(fontsize=7)
    diff = axes[-1]
    for i, ((_, seed), rows) in enumerate(units.items()):
        mine = [{**r, "gap": r["sime"] - r["baseline"]} for r in rows]
        x = [r["round"] + 0.08 * (i - (len(units) - 1) / 2) for r in mine]  # side by side, not on top
        arms = np.hstack([error_arms(r, "gap", "sime_minus_baseline_ci") for r in mine])
        color = SEED_COLORS[i % len(SEED_COLORS)]
        diff.errorbar(
            x, [r["gap"] for r in mine], yerr=arms, fmt="o-", color=color, capsize=2, markersize=3, label=f"seed {seed}"
        )
    diff.axhline(0, color="black", linewidth=0.8)
    diff.set_title("SIME − baseline, paired (95% CI)", fontsize=8)
    diff.set_xlabel("round (0 = π0)", fontsize=8)
    diff.set_xticks(range(max(r["round"] for r in seed_rows) + 1))
    diff.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(OUT / "rounds.png", dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("task", nargs="?")
    parser.add_argument("variant", nargs="?", help=f"one of {sorted(VARIANTS)}")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--report", action="store_true")
    parser.add_argument("--parallel-arms", action="store_true", help="after pi0, one process per arm (2 cores)")
    parser.add_argument("--denoiser", choices=sorted(DENOISERS), default="mlp", help="vary the Table I unit with this denoiser")
    parser.add_argument("--demos", type=int, help="vary the Table I unit on this many demos (default: the protocol's count)")
    parser.add_argument(
        "--pi0", type=Path, help="training variants: start from this trained pi0 (it must have had the unit's demos)"
    )
    parser.add_argument("--save-progress", action="store_true", help="store an unfinished rounds variant's finished rounds")
    args = parser.parse_args()
    if args.task and args.variant and args.save_progress:
        print(f"wrote {save_progress(args.task, args.seed, args.variant, args.denoiser, args.demos)}", flush=True)
    elif args.task and args.variant:
        print(
            f"wrote {run_variant(args.task, args.seed, args.variant, args.parallel_arms, args.pi0, args.denoiser, args.demos)}",
            flush=True,
        )
    elif not args.report:
        parser.error("give a task and a variant, or --report")
    report()
