"""Tables and plots of a ``sime improve`` run folder (``sime report`` rebuilds them)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from sime.results import COLLECTION, POLICY, Results, policy_entry, policy_folder
from sime.storage import count_episodes, read_hdf5

COLORS = {"baseline": "tab:blue", "sime": "tab:orange"}


def result_table(results: Results) -> str:
    """The paper's table: π0 / baseline π_r / SIME π'_r, mean ± std over seeds, relative increment;
    per arm also what it collected (success of the rollouts π_{r-1} made) and selected."""
    rows = results["summary"]["table"]
    base = next(r for r in rows if r["arm"] == "init")["mean"]
    cfg = results["config"]
    in_sample = all("in_sample_mean" in r for r in rows)
    lines = [
        f"task {cfg['task']}: {len(results['seeds'])} seed(s), held-out {cfg['eval_states']} states x "
        f"{cfg['eval_attempts']} attempts; collection {cfg['collect_states']} states x {cfg['collect_attempts']} attempts",
        f"{'round':>5}  {'policy':<10} {'success':>15}  {'vs pi0':>8}"
        + (f"  {'in-sample':>9}" if in_sample else "")
        + f"  {'collected':>9}  {'selected':>8}",
    ]
    empty = []
    for row in rows:
        name = {"init": "pi0", "baseline": "baseline", "sime": "SIME"}[row["arm"]]
        change = "" if row["arm"] == "init" else _relative(row["mean"], base)
        line = f"{row['round']:>5}  {name:<10} {row['mean']:>7.3f} ± {row['std']:.3f}  {change:>8}"
        if in_sample:
            line += f"  {row['in_sample_mean']:>9.3f}"
        if "selected" in row:
            line += f"  {row['collect_success']:>9.3f}  {'/'.join(map(str, row['selected'])):>8}"
            if not any(row["selected"]):
                empty.append(f"{name} in round {row['round']}")
        lines.append(line)
    for what in empty:
        lines.append(f"warning: {what} selected no episode, so it retrained on the demonstrations alone")
    return "\n".join(lines)


def comparison_table(runs: list[str | Path]) -> str:
    """One row per run folder: the selection table (runs differing in ``selection``) or the
    ablation table (runs differing in ``exploration``), with each run's last-round arms."""
    width = max([3] + [len(Path(run).name) for run in runs])
    lines = [f"{'run':<{width}} {'exploration':<46} {'selection':<11} {'pi0':>13} {'baseline':>13} {'SIME':>13}"]
    for run in runs:
        results = json.loads((Path(run) / "results.json").read_text())
        if "summary" not in results:
            raise ValueError(f"{run} has no finished run (results.json has no summary yet)")
        cfg, rows = results["config"], results["summary"]["table"]
        last = max(r["round"] for r in rows)
        cell = {r["arm"]: f"{r['mean']:.3f}±{r['std']:.3f}" for r in rows if r["round"] in (0, last)}
        explore = ", ".join(f"{k}={v}" for k, v in _describe(cfg["exploration"]).items())
        lines.append(
            f"{Path(run).name:<{width}} {explore:<46} {cfg['selection']:<11} {cell['init']:>13} "
            f"{cell.get('baseline', '-'):>13} {cell.get('sime', '-'):>13}"
        )
    return "\n".join(lines)


def _describe(exploration: dict[str, Any]) -> dict[str, Any]:
    from sime.config import from_dict
    from sime.rollout import Exploration

    return from_dict(Exploration, exploration, "exploration").describe()


def _relative(value: float, base: float) -> str:
    return f"{(value - base) / base * 100:+.0f}%" if base > 0 else f"{value - base:+.3f}"


def _arms(results: dict[str, Any]) -> list[str]:
    return list(results["config"].get("arms", ("baseline", "sime")))


def diversity(results: Results) -> dict[str, Any]:
    """Per-state success histograms of the collected data, without and with exploration (round 0)."""
    out: dict[str, Any] = {}
    for arm in _arms(results):
        collected = [policy_entry(results, seed, 1, arm)["collected"] for seed in results["seeds"]]
        counts = [c for entry in collected for c in entry["per_state_successes"]]
        attempts = collected[0]["attempts"]
        hist = np.bincount(counts, minlength=attempts + 1).tolist()
        out[arm] = {
            "histogram": hist,
            "attempts": attempts,
            "all_or_nothing": float(np.mean([c in (0, attempts) for c in counts])),
            "never_solved": float(np.mean([c == 0 for c in counts])),
            "scenario_success": float(np.mean([c > 0 for c in counts])),
        }
    return out


def plot_run(run: str | Path) -> list[Path]:
    """Write the run's PNGs: success per round and arm, diversity histogram, trajectory overlay."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run = Path(run)
    results = json.loads((run / "results.json").read_text())
    written = [_save(success_by_round_figure(results), run / "success_by_round.png")]
    div = diversity(results)
    fig, ax = plt.subplots(figsize=(5, 3.5))
    attempts = next(iter(div.values()))["attempts"]
    width = 0.8 / len(div)
    for k, arm in enumerate(div):
        hist = np.array(div[arm]["histogram"], float)
        ax.bar(
            np.arange(attempts + 1) + (k - (len(div) - 1) / 2) * width,
            hist / hist.sum(),
            width,
            color=COLORS[arm],
            label=f"{arm} (all-or-nothing {div[arm]['all_or_nothing']:.2f})",
        )
    ax.set(
        xlabel=f"successes out of {attempts} attempts per initial state",
        ylabel="share of states",
        title="diversity of collected data (round 0)",
    )
    ax.legend(fontsize=8)
    written.append(_save(fig, run / "diversity.png"))
    overlay = trajectory_figure(run, results)
    if overlay is not None:
        written.append(_save(overlay, run / "trajectories.png"))
    return written


def success_by_round_figure(results: Results):
    """Held-out success of each arm's policy per round; arms dodged apart so equal values both
    show; std bars only when there are several seeds."""
    import matplotlib.pyplot as plt

    rows = results["summary"]["table"]
    fig, ax = plt.subplots(figsize=(5, 3.5))
    init = next(r for r in rows if r["arm"] == "init")
    seeds = len(results["seeds"])
    arms = _arms(results)
    for k, arm in enumerate(arms):
        series = [init] + [r for r in rows if r["arm"] == arm]
        dodge = (k - (len(arms) - 1) / 2) * 0.06  # so that equal values do not hide one line under the other
        ax.errorbar(
            [r["round"] + dodge for r in series],
            [r["mean"] for r in series],
            [r["std"] for r in series] if seeds > 1 else None,
            marker="o",
            capsize=3,
            color=COLORS[arm],
            label=arm,
            clip_on=False,
        )
    spread = f"{seeds} seeds; bars: std over seeds" if seeds > 1 else "one seed: no spread shown"
    ax.set(
        xlabel="round",
        ylabel="held-out success rate",
        ylim=(-0.02, 1.02),
        xticks=sorted({r["round"] for r in rows}),
        title=f"{results['config']['task']} ({spread})",
    )
    ax.legend()
    return fig


def trajectory_figure(run: Path, results: Results):
    """End-effector xy paths of every attempt from one initial state, without and with exploration."""
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.ticker import MaxNLocator

    seed = next(iter(results["seeds"]))
    arms = _arms(results)
    fig, axes = plt.subplots(1, len(arms), figsize=(4 * len(arms), 3.8), sharex=True, sharey=True, squeeze=False)
    for ax, arm in zip(axes[0], arms):
        path = run / policy_folder(seed, 0, arm) / COLLECTION
        if not path.exists():
            plt.close(fig)
            return None
        episodes = [ep for ep in read_hdf5(path) if ep.initial_state_id == 0]
        for ep in episodes:
            xy = _eef_xy(ep)
            ax.plot(xy[:, 0], xy[:, 1], color="tab:green" if ep.success else "tab:red", alpha=0.8)
            ax.plot(*xy[0], "ko", ms=3)
        ax.set_title(
            f"{arm}, π0's collection from state 0:\n{sum(e.success for e in episodes)} of {len(episodes)} attempts succeed",
            fontsize=9,
        )
        ax.set_xlabel("x (m)")
        ax.xaxis.set_major_locator(MaxNLocator(4))
    axes[0, 0].set_ylabel("y (m)")
    handles = [
        Line2D([], [], color="tab:green", label="success"),
        Line2D([], [], color="tab:red", label="failure"),
        Line2D([], [], color="k", marker="o", ms=3, ls="", label="start"),
    ]
    axes[0, -1].legend(handles=handles, fontsize=8)
    return fig


def _eef_xy(ep) -> np.ndarray:
    if "robot0_eef_pos" in ep.observations:
        return ep.observations["robot0_eef_pos"][:, :2]
    return ep.observations["obs"][:, :2]  # Meta-World: hand xyz leads the observation


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def write_report(run: str | Path) -> str:
    """Rebuild ``report.json`` and the plots of a run folder; return the text table."""
    run = Path(run)
    results = json.loads((run / "results.json").read_text())
    if "summary" not in results:
        raise ValueError(f"{run} has no finished run (results.json has no summary yet)")
    report = {"table": results["summary"]["table"], "diversity": diversity(results)}
    (run / "report.json").write_text(json.dumps(report, indent=2))
    plot_run(run)
    return result_table(results)


def run_status(run: str | Path) -> str:
    """What a run folder holds and how far it got: per seed, round and arm, each artifact done or not."""
    from sime.config import ImproveConfig
    from sime.diffusion.train import trained_steps

    run = Path(run)
    if not (run / "config.json").exists():
        raise FileNotFoundError(f"{run} is not a `sime improve` run folder (no config.json)")
    cfg = ImproveConfig.from_file(run / "config.json")
    lines = [
        f"{run}: {cfg.task}, seeds {list(cfg.seeds)}, {cfg.rounds} round(s), arms {list(cfg.arms)}",
        f"  demos.hdf5: {count_episodes(run / 'demos.hdf5')} of {cfg.demos} demonstrations",
    ]

    def policy(folder: Path, round_: int) -> str:
        return f"policy {trained_steps(folder / POLICY)}/{cfg.iterations(round_)} steps"

    def episodes(folder: Path, name: str, total: int) -> str:
        return f"{name} {count_episodes(folder / f'{name}.hdf5')}/{total}"

    for seed in cfg.seeds:
        for r in range(cfg.rounds + 1):
            for arm in ["init"] if r == 0 else cfg.arms:
                folder = run / policy_folder(seed, r, arm)
                evaluations = [episodes(folder, name, n) for name, n in cfg.evaluation_stores().items()]
                lines.append(f"  seed {seed} round {r} {arm:<8} " + ", ".join([policy(folder, r), *evaluations]))
            if r < cfg.rounds:
                for arm in cfg.arms:
                    folder = run / policy_folder(seed, r, arm)
                    lines.append(
                        f"  seed {seed} round {r} {arm:<8} "
                        + episodes(folder, "collect", cfg.collect_states * cfg.collect_attempts)
                    )
    finished = (run / "results.json").exists() and "summary" in json.loads((run / "results.json").read_text())
    lines.append("  finished: results.json has the summary" if finished else "  not finished: rerun the same command to resume")
    return "\n".join(lines)
