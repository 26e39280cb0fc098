"""The paper's Table I (state-based) at CPU scale: π0, baseline π1 and SIME π1′ per task.

One *unit* is one task × one training seed: a ``sime improve`` run under the ``paper``
protocol (sime/protocol.py) with the CPU-scale changes of :data:`COMMON` and :data:`TASKS`,
in ``runs/table1/<task>_seed<seed>/``. A killed unit resumes where it stopped when the same
command runs again. A finished unit's results and wall time go to
``results/table1/units/<task>_seed<seed>.json``; ``--report`` gathers every finished unit
into ``results/table1/summary.json`` (one record per task), ``table.txt`` (the paper's
numbers beside ours) and ``table1.png``, so results accumulate across runs and machines.
A wall-task unit also writes the route of every round-0 attempt (``benchmarks/modes.py``).

Confidence intervals are 95 % bootstrap intervals over training seeds and evaluation states
(:func:`sime.metrics.bootstrap_means`); arms share seeds and evaluation states, so the
interval of a difference between arms is paired. With one seed the interval covers the
evaluation states only, not training noise: compare π0 across seeds for that.

    OMP_NUM_THREADS=1 python benchmarks/table1.py pick-place-wall-v3 --seed 0   # one unit
    OMP_NUM_THREADS=1 python benchmarks/table1.py Can --seed 1 --parallel-arms  # its arms on 2 cores
    OMP_NUM_THREADS=2 python benchmarks/table1.py Can --seed 0 --denoiser unet --parallel-arms
    OMP_NUM_THREADS=2 python benchmarks/table1.py Can --seed 0 --denoiser unet --demos-only   # its control
    OMP_NUM_THREADS=1 python benchmarks/table1.py Lift --seed 0 --demos 5     # a row of its own, off the average
    python benchmarks/table1.py --report

A fine-tuning unit's arms train more steps than π0 had, which alone can move success;
``--demos-only`` adds the control that separates that from what selection bought: π0
fine-tuned as the arms are, on the demos alone (:func:`run_demos_only`). It may start as
soon as π0 has trained, beside the unit (``OMP_NUM_THREADS=1``, on the core π0's evaluation
leaves idle).

A U-Net unit (~5 h) outlasts a 3-hour session, whose successor gets a fresh checkout
without ``runs/``: ``benchmarks/carry.py`` packs the unfinished run folder into
``benchmarks/inflight/`` to commit, and unpacks it where the same command resumes.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import modes
import numpy as np

from sime.config import ImproveConfig
from sime.diffusion.train import trained_steps
from sime.envs.experts import MetaWorldWallExpert
from sime.envs.robomimic import MODEL_SEED
from sime.envs.robomimic import TASKS as ROBOMIMIC_TASKS
from sime.loop import ImproveRun, evaluated, run_improve
from sime.metrics import average_gain_bootstrap, bootstrap_means, interval, pooled_within_sd, units_for_power
from sime.protocol import paper_config
from sime.results import POLICY, policy_folder

HERE = Path(__file__).parent
OUT = HERE / "results" / "table1"
RUNS = Path("runs") / "table1"
ARMS = ("pi0", "baseline", "sime")

# The paper's Table I (state-based, 4 seeds, 100 states x 5 attempts): pi0, baseline pi1, SIME pi1'.
PAPER = {
    "Lift": (0.781, 0.797, 0.848),
    "Can": (0.658, 0.688, 0.729),
    "Square": (0.534, 0.556, 0.620),
    "Transport": (0.555, 0.557, 0.585),
    "ToolHang": (0.112, 0.190, 0.183),
}
# Why a paper task has no row yet (said in the table instead of leaving it out silently)
NOT_RUN = {
    "Square": "scripted demonstrator exists; its seed-0 unit took 4 h of the 2 cores",
    "Transport": "no scripted demonstrator (two arms); robomimic's human demos are not reachable offline",
    "ToolHang": "no scripted demonstrator; robomimic's human demos are not reachable offline",
}
# The paper's average increments, SIME +12.3 % against the baseline's +5.6 %: the gap to detect.
PAPER_GAP = 0.123 - 0.056
# Below this π0 success a task's relative gain is noise (Square's 0.038: one point of absolute
# success is +26 %), so the average increment is also given without such tasks.
MIN_PI0 = 0.1
# A state is hard for π0 below the selection rule's θ: where the arms' gains are split by difficulty.
HARD_BELOW = 0.5
STRONG_PI0 = f"pi0_at_least_{MIN_PI0}"  # average.json's key for that average
# The U-Net rows chosen for headroom, each named before it ran (benchmarks/RESULTS.md): the
# U-Net's pi0 on Can-20 solved 0.87, leaving few hard states, so Can and Lift cut their demos;
# on pick-place-wall the U-Net's pi0 already solves 0.31 on the protocol's 10 (results/diversity).
HEADROOM_ROWS = {("Can", "unet", 10), ("Lift", "unet", 5), ("pick-place-wall-v3", "unet", 10)}
UNET_HEADROOM = "unet_headroom"  # average.json's key for their average

# Where every unit departs from the paper protocol, and why:
COMMON: dict[str, Any] = {
    "train": {"iterations": 60_000},
    # sigma 0.01 in raw units collapses success on our normalized-input policies (Lift 0.94 -> 0.42,
    # results/diversity); sigma 0.1 on normalized inputs is the setting that diversified outcomes there
    "exploration": {"kind": "modal", "noise_scale": 0.1, "noise_units": "normalized", "schedule": "annealed"},
    # a state with 3 of 5 successes can never be selected at theta = 0.5: its last attempts are skipped
    "early_stop": True,
}
# The denoiser of a unit, and what it changes. The MLP trains a 60k-step policy in ~25 min on one
# core. The U-Net is the denoiser whose pi0 shows the paper's premise on Can (results/diversity:
# all-or-nothing 0.86 without exploration, 0.30 with SIME), but a 60k-step U-Net takes ~85 min on
# both cores, so its arms fine-tune pi0 for 20k steps instead of retraining 60k from scratch
# (the paper's text says fine-tune; the released code retrains from scratch).
DENOISERS: dict[str, dict[str, Any]] = {
    "mlp": {"policy": {"denoiser": "mlp"}},
    "unet": {"policy": {"denoiser": "unet"}, "finetune": True, "finetune_iterations": 20_000},
}
# Episode limits: long enough for the scripted experts' demos (results/strategies.json), shorter
# than the paper's 400/500 because failing episodes dominate rollout time.
TASKS: dict[str, dict[str, Any]] = {
    "pick-place-wall-v3": {"max_episode_steps": 300},
    # its seed-0 pi0 (10 demos) solved 0.982 of 100 x 5 held-out attempts, 95 % of states
    # every time: a ceiling that leaves about one state in 100 to select (benchmarks/RESULTS.md)
    "push-wall-v3": {"max_episode_steps": 300},
    # the slowest strategy (right, around the wall) succeeds in ~120 steps
    "reach-wall-v3": {"max_episode_steps": 200},
    "Lift": {"max_episode_steps": 200},
    # robosuite steps ~10x slower than Meta-World: a Can or Square unit with in-sample
    # evaluations (three more 100 x 5 rollouts) outlasts a 3-hour session, whose run folder a
    # new checkout does not keep; held-out evaluation, the table's measure, stays
    "Can": {"max_episode_steps": 300, "in_sample_eval": False},
    # the paper's limit: the expert's successes take 210-250 steps, its slowest near 400
    "Square": {"max_episode_steps": 400, "in_sample_eval": False},
}


def unit_config(task: str, seed: int, denoiser: str = "mlp", demos: int | None = None) -> ImproveConfig:
    """The config of the (task, seed) unit with ``denoiser``, on ``demos`` demonstrations
    (None: the protocol's count for the task, the table's main rows)."""
    if task not in TASKS:
        raise SystemExit(f"unknown task {task!r}; Table I runs {sorted(TASKS)}")
    if demos is not None and demos < 1:
        raise SystemExit(f"--demos must be a positive count, got {demos}")
    count = {} if demos is None else {"demos": demos}
    return paper_config(task, {**COMMON, **DENOISERS[denoiser], **TASKS[task], **count, "seeds": [seed]})


def default_demos(task: str) -> int:
    """The protocol's demonstration count for ``task``: the main rows' (paper: Lift-10, Can-20, Square-20)."""
    return unit_config(task, 0).demos


def row_name(task: str, denoiser: str = "mlp", demos: int | None = None) -> str:
    """The name of a Table I row: the bare task for the main rows (MLP, the protocol's demos),
    else the task with what differs, e.g. ``Can-10demos-unet``."""
    count = "" if demos in (None, default_demos(task)) else f"-{demos}demos"
    return f"{task}{count}" if denoiser == "mlp" else f"{task}{count}-{denoiser}"


def unit_name(task: str, seed: int, denoiser: str = "mlp", demos: int | None = None) -> str:
    """The unit's run folder and results file name: its row's name and seed."""
    return f"{row_name(task, denoiser, demos)}_seed{seed}"


def unit_command(task: str, seed: int, denoiser: str = "mlp", demos: int | None = None) -> str:
    """The command that runs (or resumes) the unit, for messages that tell a user to run it."""
    return f"benchmarks/table1.py {task} --seed {seed} --denoiser {denoiser}" + (f" --demos {demos}" if demos else "")


@contextmanager
def wall_clock(run: Path, name: str = "wall_s") -> Iterator[list[float]]:
    """Append this session's wall time to ``run/<name>.json`` (one entry per session) and yield
    the list, whole once the block ends. A session killed too hard to write its time (SIGKILL,
    a machine that went away) left its start in ``run/<name>_session_start``; the next session closes
    it at the newest file the killed one wrote, which a checkpoint every 500 steps keeps close."""
    log, mark = run / f"{name}.json", run / f"{name}_session_start"
    sessions = json.loads(log.read_text()) if log.exists() else []
    if mark.exists():
        started = float(mark.read_text())
        last = max((f.stat().st_mtime for f in run.rglob("*") if f.is_file() and f not in (log, mark)), default=started)
        sessions.append(round(max(last - started, 0.0), 1))
        log.write_text(json.dumps(sessions))  # now: this session may be killed too
    start = time.time()
    run.mkdir(parents=True, exist_ok=True)
    mark.write_text(repr(start))
    try:
        yield sessions
    finally:
        sessions.append(round(time.time() - start, 1))
        log.write_text(json.dumps(sessions))
        mark.unlink()


def run_demos_only(task: str, seed: int, denoiser: str, demos: int | None = None) -> Path:
    """Add the retraining control (:meth:`sime.loop.ImproveRun.demos_only`) to a fine-tuning
    unit: its round-1 policy fine-tuned on the demos alone, evaluated on the same held-out
    states, written into the unit's results file as ``demos_only``. It needs only π0, so it may
    run beside the unit once π0 has trained, on the core π0's evaluation leaves idle; then the
    unit writes it into its file when it finishes (:func:`control_finished`). Returns the file
    written, or the run folder where the unit has not finished yet."""
    name = unit_name(task, seed, denoiser, demos)
    config, out, run = unit_config(task, seed, denoiser, demos), OUT / "units" / f"{name}.json", RUNS / name
    if not out.exists() and trained_steps(run / policy_folder(seed, 0, "init") / POLICY) < config.iterations(0):
        raise SystemExit(f"pi0 of {name} has not finished training: run the unit first (same command without --demos-only)")
    with wall_clock(run, "demos_only_wall_s") as sessions:
        evaluation = ImproveRun(config, run).demos_only(seed)
    if not out.exists():
        return run
    unit = json.loads(out.read_text())
    unit.update(demos_only=evaluation, demos_only_wall_s=sessions)
    out.write_text(json.dumps(unit, indent=2))
    return out


def control_finished(run: Path, seed: int, config: ImproveConfig) -> bool:
    """Whether the retraining control of ``run`` has written all its evaluation episodes."""
    return evaluated(run / policy_folder(seed, 1, "demos_only"), config)


def denoiser_of(config: dict[str, Any]) -> str:
    """The denoiser of a unit's saved config (a config without one ran DiffusionPolicyConfig's default, the U-Net)."""
    return config["policy"].get("denoiser", "unet")


def run_unit(task: str, seed: int, parallel_arms: bool = False, denoiser: str = "mlp", demos: int | None = None) -> Path:
    """Run (or resume) one unit; on success write its results and total wall time.
    ``parallel_arms`` plays the baseline and SIME arms in a process each (same results)."""
    name, config = unit_name(task, seed, denoiser, demos), unit_config(task, seed, denoiser, demos)
    run = RUNS / name
    run.mkdir(parents=True, exist_ok=True)
    with wall_clock(run) as sessions:
        results = run_improve(config, run, parallel_arms=parallel_arms)
    out = OUT / "units" / f"{name}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    unit: dict[str, Any] = {"wall_s": sessions, "results": results}
    if task in ROBOMIMIC_TASKS:
        unit["model_seed"] = MODEL_SEED
    out.write_text(json.dumps(unit, indent=2))
    if task in MetaWorldWallExpert.STRATEGIES:  # the routes need the run folder's episodes
        modes.write_unit(run)
    if control_finished(run, seed, config):  # it ran beside the unit
        run_demos_only(task, seed, denoiser, demos)  # replays its files into the unit's
    return out


def unit_rounds(results: dict[str, Any]) -> list[dict[str, Any]]:
    """The rounds of a unit's results.json (a unit holds one training seed)."""
    return next(iter(results["seeds"].values()))["rounds"]


def round_entry(rounds: list[dict[str, Any]], r: int, arm: str) -> dict[str, Any]:
    """Round ``r``'s entry of ``arm``: round 0 is π0, shared by both arms."""
    return rounds[r]["init" if r == 0 else arm]


def per_state(results: dict[str, Any], arm: str, in_sample: bool = False) -> np.ndarray:
    """Per-state success rates of an arm's policy (pi0: round 0; the others: round 1)."""
    entry = round_entry(unit_rounds(results), 0 if arm == "pi0" else 1, arm)
    return success_per_state(entry["eval"]["in_sample"] if in_sample else entry["eval"])


def success_per_state(outcome: dict[str, Any]) -> np.ndarray:
    """Per-state success rates of one evaluation entry of results.json."""
    return np.asarray(outcome["per_state_successes"]) / outcome["attempts"]


def task_record(task: str, units: list[dict[str, Any]], grids: list[np.ndarray]) -> dict[str, Any]:
    """Table I's record for one task, over its finished units (one per training seed) and
    their :func:`arm_grids`."""
    cfg = units[0]["results"]["config"]
    boot = bootstrap_means(grids)
    record: dict[str, Any] = {
        "task": task,
        "denoiser": denoiser_of(cfg),
        "finetune_steps": cfg.get("finetune_iterations") if cfg.get("finetune") else None,
        "demos": cfg["demos"],
        "seeds": [int(s) for u in units for s in u["results"]["seeds"]],
        "eval_states": cfg["eval_states"],
        "eval_attempts": cfg["eval_attempts"],
    }
    for i, arm in enumerate(ARMS):
        record[arm] = float(grids[i].mean())
        record[f"{arm}_ci"] = list(interval(boot[:, i]))
    solvable = record["pi0"] < 1  # a π0 that never fails leaves nothing to close
    for i, arm in ((1, "baseline"), (2, "sime")):
        record[f"{arm}_gain"] = (record[arm] - record["pi0"]) / record["pi0"] if record["pi0"] else None
        record[f"{arm}_minus_pi0_ci"] = list(interval(boot[:, i] - boot[:, 0]))
        record[f"{arm}_closed"] = record[f"{arm}_closed_ci"] = None
        if solvable:
            closed = failures_closed(boot[:, 0], boot[:, i])
            record[f"{arm}_closed"] = float(failures_closed(record["pi0"], record[arm]))
            record[f"{arm}_closed_ci"] = list(interval(closed[~np.isnan(closed)]))
    record["sime_minus_baseline_ci"] = list(interval(boot[:, 2] - boot[:, 1]))
    record["pi0_per_seed"] = [float(g.mean()) for g in grids[0]]
    record.update(seed_control(grids))
    record.update(demos_only_control(units, grids))
    record["by_pi0_difficulty"] = by_pi0_difficulty(grids)
    record["by_pi0_difficulty_in_sample"] = record["in_sample"] = None
    if all(u["results"]["config"]["in_sample_eval"] for u in units):
        in_sample = arm_grids(units, in_sample=True)
        # On the collection states the split is by the states selection targets: the direct test.
        record["by_pi0_difficulty_in_sample"] = by_pi0_difficulty(in_sample)
        record["in_sample"] = {arm: float(g.mean()) for arm, g in zip(ARMS, in_sample)}
    round1 = {arm: [s["rounds"][1][arm] for u in units for s in u["results"]["seeds"].values()] for arm in ("baseline", "sime")}
    record["selected"] = {arm: [e["selected"] for e in entries] for arm, entries in round1.items()}
    record["selected_states"] = {
        arm: [kept_states(e["collected"], cfg["threshold"]) for e in entries] for arm, entries in round1.items()
    }
    record["collected"] = {arm: [e["collected"]["success_rate"] for e in entries] for arm, entries in round1.items()}
    record["wall_s"] = [sum(u["wall_s"]) for u in units]
    record["model_seeds"] = [u.get("model_seed") for u in units] if draws_on_build(task) else None
    record["setting"] = {"denoiser": record["denoiser"], "train_steps": cfg["train"]["iterations"]}
    return record


def kept_states(collected: dict[str, Any], threshold: float) -> int:
    """How many collection states inter-demo selection kept successes from: solved at least once,
    below ``threshold`` (Sec. IV-B), as ``results.json`` records a collection."""
    rates = success_per_state(collected)
    return int(((rates > 0) & (rates < threshold)).sum())


def failures_closed(pi0: Any, arm: Any) -> np.ndarray:
    """The share of π0's failures an arm turns into successes, (arm − π0) / (1 − π0), NaN where
    π0 never fails: unlike the relative gain over π0 it does not shrink with π0's headroom
    (Lift's π0 at 0.878 caps the relative gain at +13.9 %), so tasks with strong and weak π0s
    compare with the paper's."""
    pi0, arm = np.asarray(pi0, dtype=float), np.asarray(arm, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(pi0 < 1, (arm - pi0) / (1 - pi0), np.nan)


def by_pi0_difficulty(grids: list[np.ndarray], threshold: float = HARD_BELOW) -> dict[str, Any]:
    """Each arm's success (held-out or in-sample, whichever ``grids`` hold) on the states π0
    rarely solves (success < ``threshold``, the selection rule's θ) and on the rest, pooled
    over seeds: where the gains come from. Both arms regress towards the mean on states
    picked by π0's own low score, so only the arms' difference on the same states speaks to
    SIME's claim of rescuing hard states; its CI resamples seeds and states crossed, as the
    table's do, and averages the part's cells.

    Two measures of that regression, with two seeds or more: ``control``, the π0s of the other
    seeds (demos alone, a new seed) on each seed's hard states; and the part ``every_seed``,
    the states that every seed's π0 solves < ``threshold`` (hard by the state, not by a seed's luck)."""

    def part(mask: np.ndarray) -> dict[str, Any]:
        if not mask.any():
            return {"states": 0, **dict.fromkeys(ARMS), "sime_minus_baseline_ci": None}
        boot = bootstrap_means(grids, mask=mask)
        boot = boot[~np.isnan(boot).any(axis=1)]  # resamples that drew none of the part's cells
        return {
            "states": int(mask.sum()),
            **{arm: float(g[mask].mean()) for arm, g in zip(ARMS, grids)},
            "sime_minus_baseline_ci": list(interval(boot[:, 2] - boot[:, 1])),
        }

    pi0 = grids[0]
    hard = pi0 < threshold
    parts = {"threshold": threshold, "hard": part(hard), "easy": part(~hard)}
    others = [pi0[j][hard[i]] for i in range(len(pi0)) for j in range(len(pi0)) if j != i]
    parts["hard"]["control"] = float(np.concatenate(others).mean()) if others and hard.any() else None
    if len(pi0) > 1:
        parts["every_seed"] = part(np.broadcast_to(hard.all(axis=0), hard.shape))
    return parts


def difficulty_over_tasks(grids: list[list[np.ndarray]], threshold: float = HARD_BELOW) -> dict[str, Any]:
    """SIME − baseline on the states π0 solves < ``threshold`` and on the rest (as
    :func:`by_pi0_difficulty` splits one task), averaged over tasks with equal weight, each task's
    seeds and states resampled on its own as the average increment's are: one task's hard
    states are too few to separate the arms, and this asks whether the hard-state gains that
    the task rows show hold across tasks."""
    out: dict[str, Any] = {"threshold": threshold}
    for name, hard in (("hard", True), ("easy", False)):
        points, boots, states = [], [], []
        for i, g in enumerate(grids):
            mask = (g[0] < threshold) == hard
            boot = bootstrap_means(g, seed=i, mask=mask)
            points.append(float(g[2][mask].mean() - g[1][mask].mean()))
            boots.append(boot[:, 2] - boot[:, 1])
            states.append(int(mask.sum()))
        diff = np.mean(boots, axis=0)
        out[name] = {
            "state_seeds": states,
            "sime_minus_baseline": float(np.mean(points)),
            "sime_minus_baseline_ci": list(interval(diff[~np.isnan(diff)])),
        }
    return out


def arm_grids(units: list[dict[str, Any]], in_sample: bool = False) -> list[np.ndarray]:
    """Per arm, the (seeds, states) array of held-out (or in-sample) per-state success rates."""
    return [np.stack([per_state(u["results"], arm, in_sample) for u in units]) for arm in ARMS]


def average_increment(records: list[dict[str, Any]], grids: list[list[np.ndarray]]) -> dict[str, Any]:
    """The paper's "average increment" of both arms (the mean of the records' gains) with 95 %
    bootstrap CIs (each task's seeds and states resampled on their own); the CI of their
    difference is the test of "SIME gains more than the baseline"."""
    boot = average_gain_bootstrap(grids)
    return {
        "tasks": [r["task"] for r in records],
        "baseline_gain": float(np.mean([r["baseline_gain"] for r in records])),
        "sime_gain": float(np.mean([r["sime_gain"] for r in records])),
        "baseline_gain_ci": list(interval(boot[:, 0])),
        "sime_gain_ci": list(interval(boot[:, 1])),
        "sime_minus_baseline_gain_ci": list(interval(boot[:, 1] - boot[:, 0])),
    }


def units_for_the_paper_gap(grids: list[list[np.ndarray]]) -> dict[str, Any]:
    """How many units (task × seed) a paired test would need to see the paper's SIME − baseline
    gap of the average increment (12.3 % − 5.6 %) at 5 % and 80 % power, from the spread of
    each unit's (SIME − baseline) / π0 around its task's mean."""
    per_unit = [(g[2].mean(1) - g[1].mean(1)) / g[0].mean(1) for g in grids]
    try:
        sd = pooled_within_sd(per_unit)
    except ValueError:  # no task has two seeds yet: no spread to size a test from
        return {}
    return {
        "unit_rel_diff_sd": sd,
        "paper_gap": PAPER_GAP,
        "units_for_paper_gap": units_for_power(sd, PAPER_GAP),
    }


def demos_only_control(units: list[dict[str, Any]], grids: list[np.ndarray], threshold: float = HARD_BELOW) -> dict[str, Any]:
    """The retraining control of fine-tuning units (:func:`run_demos_only`), over the units that
    have one (it runs after its unit, so the last unit may lack it for a while): its held-out
    success, overall and on π0's hard and easy states (:func:`by_pi0_difficulty`'s split, so a
    unit shows whether the extra steps alone moved either part), and each arm's paired
    difference from it on those units (what selection bought). Where every such unit also
    evaluated the control in sample, the same under ``demos_only_in_sample``."""
    have = [i for i, u in enumerate(units) if "demos_only" in u]
    if not have:
        return {"demos_only": None}
    out = {
        "demos_only_seeds": [int(s) for i in have for s in units[i]["results"]["seeds"]],
        **against_control([success_per_state(units[i]["demos_only"]) for i in have], [g[have] for g in grids], threshold),
    }
    if all("in_sample" in units[i]["demos_only"] for i in have) and all(
        units[i]["results"]["config"]["in_sample_eval"] for i in have
    ):
        in_sample = arm_grids([units[i] for i in have], in_sample=True)
        control = [success_per_state(units[i]["demos_only"]["in_sample"]) for i in have]
        out["demos_only_in_sample"] = against_control(control, in_sample, threshold)
    return out


def control_line(c: dict[str, Any]) -> str:
    """One evaluation of :func:`against_control` as ``table.txt`` prints it."""
    return (
        f"{with_ci(c, 'demos_only')} (minus pi0 {signed(c['demos_only_minus_pi0_ci'])}); baseline - control "
        f"{signed(c['baseline_minus_demos_only_ci'])}, SIME - control {signed(c['sime_minus_demos_only_ci'])}; "
        "control on pi0's hard / easy states " + " / ".join("-" if v is None else f"{v:.3f}" for v in c["demos_only_hard_easy"])
    )


def against_control(control: list[np.ndarray], grids: list[np.ndarray], threshold: float) -> dict[str, Any]:
    """:func:`demos_only_control`'s numbers for one evaluation (held out or in sample)."""
    control = np.stack(control)
    boot = bootstrap_means([*grids, control])
    hard = grids[0] < threshold
    return {
        "demos_only": float(control.mean()),
        "demos_only_hard_easy": [float(control[m].mean()) if m.any() else None for m in (hard, ~hard)],
        "demos_only_ci": list(interval(boot[:, 3])),
        "demos_only_minus_pi0_ci": list(interval(boot[:, 3] - boot[:, 0])),
        **{f"{arm}_minus_demos_only_ci": list(interval(boot[:, i] - boot[:, 3])) for i, arm in ((1, "baseline"), (2, "sime"))},
    }


def seed_control(grids: list[np.ndarray]) -> dict[str, Any]:
    """The demos-alone control: every unit's π0 is trained on the same demos with its own seed,
    so π0 of one seed against π0 of another is "retrain on the demos alone with a new seed".
    Its spread is the change that seed noise alone makes, to set beside the arms' per-seed gains."""
    pi0 = [g.mean() for g in grids[0]]
    pairs = [abs(a - b) for i, a in enumerate(pi0) for b in pi0[i + 1 :]]
    return {
        "control_abs_diff": [float(d) for d in pairs],
        "control_rel_diff": float(np.mean(pairs) / np.mean(pi0)) if pairs else None,
        "per_seed_gain": {arm: [float(g.mean() - p) for g, p in zip(grids[i], pi0)] for i, arm in ((1, "baseline"), (2, "sime"))},
    }


def load_units() -> dict[str, dict[str, Any]]:
    """Every finished unit (a unit's file is written when it finishes), by its name (:func:`unit_name`)."""
    return {path.stem: json.loads(path.read_text()) for path in sorted((OUT / "units").glob("*.json"))}


def row_of(config: dict[str, Any]) -> tuple[str, str, int]:
    """The Table I row of a unit's saved config: task, denoiser and demo count."""
    return config["task"], denoiser_of(config), config["demos"]


def report() -> str:
    """Gather every finished unit into summary.json, average.json, table.txt and the plot;
    return the table's text."""
    by_row: dict[tuple[str, str, int], list[dict[str, Any]]] = {}
    for unit in load_units().values():
        by_row.setdefault(row_of(unit["results"]["config"]), []).append(unit)
    grids = [arm_grids(units) for units in by_row.values()]
    records = [task_record(task, units, g) for ((task, *_), units), g in zip(by_row.items(), grids)]
    (OUT / "summary.json").write_text(json.dumps(records, indent=2))
    # the paper's average increment is over one protocol's tasks: the main rows (MLP, the task's demos)
    main = [i for i, r in enumerate(records) if is_main(r)]
    main_grids = [grids[i] for i in main]
    average = {**average_increment([records[i] for i in main], main_grids), **units_for_the_paper_gap(main_grids)}
    strong = [i for i in main if records[i]["pi0"] >= MIN_PI0]
    if strong != main:
        average[STRONG_PI0] = average_increment([records[i] for i in strong], [grids[i] for i in strong])
    average["by_pi0_difficulty"] = {
        "tasks": [records[i]["task"] for i in strong],
        **difficulty_over_tasks([grids[i] for i in strong]),
    }
    headroom = [i for i, r in enumerate(records) if (r["task"], r["denoiser"], r["demos"]) in HEADROOM_ROWS]
    if headroom:
        average[UNET_HEADROOM] = average_increment([records[i] for i in headroom], [grids[i] for i in headroom])
    (OUT / "average.json").write_text(json.dumps(average, indent=2))
    text = table_text(records, average)
    (OUT / "table.txt").write_text(text + "\n")
    plot(records)
    return text


def is_main(record: dict[str, Any]) -> bool:
    """Whether a record is one of the table's main rows: the MLP on the protocol's demos."""
    return record["denoiser"] == "mlp" and record["demos"] == default_demos(record["task"])


def row_label(record: dict[str, Any]) -> str:
    """A record's name in the table: its task, with its demos and denoiser where they are not the main rows'."""
    count = "" if record["demos"] == default_demos(record["task"]) else f"-{record['demos']}"
    if record["denoiser"] == "mlp":
        return f"{record['task']}{count}"
    tuned = f", ft {record['finetune_steps'] // 1000}k" if record["finetune_steps"] else ""
    return f"{record['task']}{count} {record['denoiser']}{tuned}"


def with_ci(row: dict[str, Any], key: str) -> str:
    """``row[key]`` with its interval ``row[key + "_ci"]``, as the text tables print them."""
    low, high = row[f"{key}_ci"]
    return f"{row[key]:.3f} [{low:.3f},{high:.3f}]"


def signed(ci: list[float]) -> str:
    """An interval of a difference, signs shown."""
    return "[{:+.3f},{:+.3f}]".format(*ci)


def average_line(average: dict[str, Any], over: str) -> str:
    """One line of the average increment of both arms, their CIs and that of their difference."""
    cell = {k: "[{:+.1f}%,{:+.1f}%]".format(*(100 * v for v in average[f"{k}_ci"])) for k in ("baseline_gain", "sime_gain")}
    return (
        f"average increment {over}: baseline {average['baseline_gain'] * 100:+.1f}% {cell['baseline_gain']}, "
        f"SIME {average['sime_gain'] * 100:+.1f}% {cell['sime_gain']}, SIME - baseline "
        "[{:+.1f},{:+.1f}] points (paper, 5 tasks: +5.6%, +12.3%)".format(
            *(100 * v for v in average["sime_minus_baseline_gain_ci"])
        )
    )


def table_text(records: list[dict[str, Any]], average: dict[str, Any]) -> str:
    width = max([20, *(len(row_label(r)) + 1 for r in records)])
    lines = [
        "Table I at CPU scale: success on held-out states (95% bootstrap CI over seeds and states);",
        "paper: 4 seeds, 100 x 5 (its baseline and SIME numbers are round 1 of the same loop)",
        f"{'task':<{width}}{'seeds':>6}{'states':>9}  {'pi0':>20}  {'baseline':>27}  {'SIME':>27}  {'SIME-base CI':>16}  paper pi0/base/SIME",
    ]
    for r in records:
        cells = []
        for arm in ARMS:
            gain = "" if arm == "pi0" else f" {r[f'{arm}_gain'] * 100:+5.1f}%" if r[f"{arm}_gain"] is not None else ""
            cells.append(with_ci(r, arm) + gain)
        diff = signed(r["sime_minus_baseline_ci"])
        paper = "/".join(f"{v:.3f}" for v in PAPER[r["task"]]) if r["task"] in PAPER else "-"
        lines.append(
            f"{row_label(r):<{width}}{len(r['seeds']):>6}{r['eval_states']:>5}x{r['eval_attempts']:<3}  "
            f"{cells[0]:>20}  {cells[1]:>27}  {cells[2]:>27}  {diff:>16}  {paper}"
        )
    for task, paper in PAPER.items():
        if task not in {r["task"] for r in records}:
            lines.append(f"{task:<{width}}not run: {NOT_RUN[task]} (paper pi0/base/SIME {'/'.join(f'{v:.3f}' for v in paper)})")
    lines.append(average_line(average, f"over the {len(average['tasks'])} MLP task(s)"))
    if STRONG_PI0 in average:
        part = average[STRONG_PI0]
        lines.append(average_line(part, f"over the {len(part['tasks'])} whose pi0 >= {MIN_PI0}"))
    if UNET_HEADROOM in average:
        part = average[UNET_HEADROOM]
        lines.append(average_line(part, f"over the {len(part['tasks'])} U-Net headroom row(s) {part['tasks']}"))
    lines.append(difficulty_over_tasks_line(average["by_pi0_difficulty"]))
    if "units_for_paper_gap" in average:
        lines.append(
            f"spread of a unit's (SIME - baseline) / pi0 around its task's mean: sd {average['unit_rel_diff_sd'] * 100:.1f} "
            f"points, so seeing the paper's gap of {average['paper_gap'] * 100:.1f} points at 5%/80% power takes about "
            f"{average['units_for_paper_gap']} units (task x seed); {sum(len(r['seeds']) for r in records if is_main(r))} have run"
        )
    for r in records:
        in_sample = "/".join(f"{r['in_sample'][a]:.3f}" for a in ARMS) if r["in_sample"] else "not measured"
        lines.append(
            f"{row_label(r)}: pi0 per seed {' '.join(f'{v:.3f}' for v in r['pi0_per_seed'])}; in-sample pi0/base/SIME "
            f"{in_sample}; selected base {r['selected']['baseline']} from {r['selected_states']['baseline']} states, "
            f"SIME {r['selected']['sime']} from {r['selected_states']['sime']}; "
            f"wall {[round(w / 60) for w in r['wall_s']]} min per unit"
        )
        lines.append(closed_line(r))
        if r["model_seeds"]:
            lines.append(model_line(r))
        if r["demos_only"] is not None:
            lines.append(
                f"{row_label(r)}: retraining control (pi0 fine-tuned on the demos alone, same steps; "
                f"seeds {r['demos_only_seeds']}) {control_line(r)}"
            )
        if r.get("demos_only_in_sample"):
            lines.append(f"{row_label(r)} in-sample: retraining control {control_line(r['demos_only_in_sample'])}")
        lines.append(difficulty_line(row_label(r), r["by_pi0_difficulty"]))
        if r["by_pi0_difficulty_in_sample"]:
            lines.append(difficulty_line(f"{row_label(r)} in-sample", r["by_pi0_difficulty_in_sample"]))
        if r["control_abs_diff"]:
            gains = {arm: " ".join(f"{g:+.3f}" for g in r["per_seed_gain"][arm]) for arm in ("baseline", "sime")}
            lines.append(
                f"{row_label(r)}: demos-alone control (pi0 of one seed against another's): |diff| "
                f"{' '.join(f'{d:.3f}' for d in r['control_abs_diff'])} ({r['control_rel_diff'] * 100:.1f}% of pi0); "
                f"per-seed gains over pi0: baseline {gains['baseline']}, SIME {gains['sime']}"
            )
    return "\n".join(lines)


def draws_on_build(task: str) -> bool:
    """Whether robosuite draws part of the task's model when it builds it: before RobomimicEnv's
    model_seed every worker drew its own, so a unit file without "model_seed" played a scene
    that changed between a state's attempts."""
    return task in ROBOMIMIC_TASKS and bool(ROBOMIMIC_TASKS[task].drawn_on_build)


def model_line(record: dict[str, Any]) -> str:
    """Which seeds of a row whose model build draws a size built one model in every worker."""
    seeds, models = record["seeds"], record["model_seeds"]
    drawn = [s for s, m in zip(seeds, models) if m is None]
    fixed = [s for s, m in zip(seeds, models) if m is not None]
    parts = [f"seeds {fixed} built one model in every worker (model_seed {MODEL_SEED})"] if fixed else []
    if drawn:
        parts.append(
            f"seeds {drawn} ran before model_seed: each worker drew its own, so a state's attempts could differ in the scene"
        )
    return f"{row_label(record)}: " + "; ".join(parts)


def closed_line(record: dict[str, Any]) -> str:
    """One table line of :func:`failures_closed` for both arms, the paper's beside them."""
    if record["baseline_closed"] is None:
        return f"{row_label(record)}: pi0 never fails, no failures to close"
    ours = ", ".join(
        "{} {:+.2f} [{:+.2f},{:+.2f}]".format(name, record[f"{arm}_closed"], *record[f"{arm}_closed_ci"])
        for arm, name in (("baseline", "baseline"), ("sime", "SIME"))
    )
    paper = ""
    if record["task"] in PAPER:
        p0, base, sime = PAPER[record["task"]]
        paper = f" (paper: baseline {float(failures_closed(p0, base)):+.2f}, SIME {float(failures_closed(p0, sime)):+.2f})"
    return f"{row_label(record)}: share of pi0's failures closed {ours}{paper}"


def difficulty_line(task: str, parts: dict[str, Any]) -> str:
    """One table line of :func:`by_pi0_difficulty`: pi0/baseline/SIME and SIME - baseline's CI per part."""

    def part(name: str) -> str:
        p = parts[name]
        if not p["states"]:
            return "none"
        low, high = p["sime_minus_baseline_ci"]
        return "/".join(f"{p[a]:.3f}" for a in ARMS) + f" (SIME - base [{low:+.3f}, {high:+.3f}])"

    hard = parts["hard"]
    line = (
        f"{task}: on states pi0 solves < {parts['threshold']} ({hard['states']} state-seeds) pi0/base/SIME "
        f"{part('hard')}; on the other {parts['easy']['states']} {part('easy')}"
    )
    if hard.get("control") is not None:
        line += f"; other seeds' pi0 on those hard states {hard['control']:.3f} (regression to the mean)"
    if "every_seed" in parts:
        line += f"; on the {parts['every_seed']['states']} state-seeds hard for every seed's pi0 {part('every_seed')}"
    return line


def difficulty_over_tasks_line(parts: dict[str, Any]) -> str:
    """One table line of :func:`difficulty_over_tasks`."""
    cells = {
        name: "{:+.3f} [{:+.3f},{:+.3f}] ({} state-seeds)".format(
            parts[name]["sime_minus_baseline"], *parts[name]["sime_minus_baseline_ci"], sum(parts[name]["state_seeds"])
        )
        for name in ("hard", "easy")
    }
    return (
        f"SIME - baseline averaged over the {len(parts['tasks'])} tasks {parts['tasks']}: on states pi0 solves "
        f"< {parts['threshold']} {cells['hard']}; on the others {cells['easy']}"
    )


def plot(records: list[dict[str, Any]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = {"pi0": "tab:gray", "baseline": "tab:blue", "sime": "tab:orange"}
    fig, ax = plt.subplots(figsize=(max(4, 2.2 * len(records)), 3.2))
    for t, r in enumerate(records):
        for i, arm in enumerate(ARMS):
            x = t + (i - 1) * 0.27
            low, high = r[f"{arm}_ci"]
            ax.bar(x, r[arm], 0.25, color=colors[arm], label=arm if t == 0 else None)
            ax.errorbar(x, r[arm], [[r[arm] - low], [high - r[arm]]], color="black", capsize=3)
            if r["task"] in PAPER:
                ax.plot(x, PAPER[r["task"]][i], "k_", markersize=14, label="paper" if (t, i) == (0, 0) else None)
    ax.set_xticks(range(len(records)), [f"{row_label(r)}\n{len(r['seeds'])} seed(s)" for r in records], fontsize=7)
    ax.set_ylabel("held-out success")
    ax.set_ylim(0, 1.02)
    ax.set_title("Table I at CPU scale (95% bootstrap CI)")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.tight_layout()
    fig.savefig(OUT / "table1.png", dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("task", nargs="?", help=f"one of {sorted(TASKS)}")
    parser.add_argument("--seed", type=int, default=0, help="training seed of the unit")
    parser.add_argument("--parallel-arms", action="store_true", help="after pi0, one process per arm (2 cores)")
    parser.add_argument("--denoiser", choices=sorted(DENOISERS), default="mlp", help="the unit's denoiser (see DENOISERS)")
    parser.add_argument("--demos", type=int, help="demonstrations (default: the protocol's for the task)")
    parser.add_argument(
        "--demos-only", action="store_true", help="add the retraining control to a fine-tuning unit whose pi0 has trained"
    )
    parser.add_argument("--report", action="store_true", help="only gather the finished units")
    args = parser.parse_args()
    if args.task and args.demos_only:
        print(f"wrote {run_demos_only(args.task, args.seed, args.denoiser, args.demos)}", flush=True)
    elif args.task:
        print(f"wrote {run_unit(args.task, args.seed, args.parallel_arms, args.denoiser, args.demos)}", flush=True)
    if args.task or args.report:
        print(report())
    else:
        parser.error("give a task, or --report")
