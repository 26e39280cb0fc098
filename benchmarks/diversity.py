"""The paper's premise, measured: is a converged π0's outcome decided by the initial state,
and does modal-level exploration diversify it? (The paper's success-distribution figure.)

For one task: strategy demonstrations (``sime demos``; ``--demo-strategies by_state``, the
default, picks each demo's strategy from its initial state as a person would, ``in_turn``
rotates them whatever the state), π0 trained under the ``paper``
protocol (1 observation step, 20-action chunks executed open-loop, lr 3e-4 with 2,000
warm-up steps, 60,000 steps unless ``--iterations``), then STATES initial states × TRIALS trials each under every exploration
setting. Per setting it records the histogram of successes per state, the all-or-nothing
share (0 or TRIALS successes), the never-solved share, the mean success, and the intra-class
correlation of outcomes within a state (ICC(1) of the one-way ANOVA: 1 = the state decides
the outcome, 0 = attempts are coin flips). ``--curve`` first evaluates snapshots of the one
training run at several step counts, to show where success stops rising. On a Meta-World
wall task each record also says which way round the wall the attempts went (``routes``:
shares, success per route, states whose attempts took two routes or more, and ``novel``,
attempts on a route the noise-free setting never took from that state: whether the noise
switched modes) and success and routes per state region (``by_region``: the side that the by-state
demos take there, so a region with few demos, or a policy that takes another region's
route, shows as such). Rerunning a finished study's
command reads its stores back and rewrites these fields without simulating.

Results accumulate in ``results/diversity/summary.json`` (one record per task, demo
strategies, denoiser, training steps and setting) and ``results/diversity/<run>.json``, where
<run> is ``<task>_<demo strategies>_<denoiser>_<steps>``; plots go beside them. Work files
(demos, checkpoints, episode stores) live in ``runs/diversity/<run>/``; rerunning resumes.

    # what results/diversity holds (one training seed; 60k steps, the protocol's default):
    OMP_NUM_THREADS=1 python benchmarks/diversity.py pick-place-wall-v3 --denoiser mlp --states 50 \
        --max-episode-steps 300 --curve 20000,40000,60000 --curve-states 50 \
        --settings none,modal_raw0.01_annealed,modal_norm0.1_annealed,ddim,action
    OMP_NUM_THREADS=1 python benchmarks/diversity.py Lift --denoiser mlp --states 30 --max-episode-steps 200 \
        --curve 20000,40000,60000 --settings none,modal_raw0.01_annealed,modal_norm0.1_annealed,ddim,action
    # the 20k rows: the same with --iterations 20000 (curve 10000,20000)
    # the premise on the π0 that Table I improves (its reach-wall unit, seed 0), 100 states:
    OMP_NUM_THREADS=1 python benchmarks/diversity.py reach-wall-v3 --max-episode-steps 200 \
        --pi0 runs/table1/reach-wall-v3_seed0/seed0/round0/init/policy.pt \
        --settings none,ddim,action,modal_norm0.1_annealed,modal_norm0.1_reversed,modal_norm0.3_annealed,modal_norm0.03_annealed
    # and on pick-place-wall's (seed 0), 100 states, 10 min per setting:
    OMP_NUM_THREADS=1 python benchmarks/diversity.py pick-place-wall-v3 --max-episode-steps 300 \
        --pi0 runs/table1/pick-place-wall-v3_seed0/seed0/round0/init/policy.pt \
        --settings none,modal_norm0.1_annealed,modal_norm0.3_annealed,modal_norm0.3_reversed,action
    # and on Lift's (seed 0), 100 states
    OMP_NUM_THREADS=1 python benchmarks/diversity.py Lift --max-episode-steps 200 \
        --pi0 runs/table1/Lift_seed0/seed0/round0/init/policy.pt \
        --settings none,modal_norm0.1_annealed,modal_norm0.3_annealed,action,ddim,modal_norm0.1_reversed,modal_norm0.03_annealed,modal_norm0.3_reversed,modal_norm0.03_reversed
    # pick-place-wall's own π0 trained twice as long (the 120k rows):
    OMP_NUM_THREADS=1 python benchmarks/diversity.py pick-place-wall-v3 --denoiser mlp --iterations 120000 --states 100 \
        --max-episode-steps 300 --curve 60000,90000,120000 --curve-states 50 --settings none,modal_norm0.1_annealed
    # and on Can-20's (seed 0), 50 states, 35 min per setting on one core:
    OMP_NUM_THREADS=1 python benchmarks/diversity.py Can --demos 20 --max-episode-steps 300 --states 50 \
        --num-envs 1 --pi0 runs/table1/Can_seed0/seed0/round0/init/policy.pt --settings none,modal_norm0.1_annealed
    # pick-place-wall with the default U-Net denoiser, 50 states (90 min of training, 17 min per setting):
    OMP_NUM_THREADS=2 python benchmarks/diversity.py pick-place-wall-v3 --states 50 --max-episode-steps 300 \
        --curve 20000,40000,60000 --curve-states 50 --settings none,modal_norm0.1_annealed,ddim,modal_norm0.3_annealed --num-envs 2
    # the same π0 executing 8 of each 20 predicted actions (54 min beside a unit), or holding firm gripper commands:
    #   ... --settings none --n-action-steps 8        ... --settings none --gripper-hysteresis 0.5
    python benchmarks/diversity.py --report     # rebuild the plots and table.txt from summary.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
import typing
from pathlib import Path

import modes
import numpy as np
import torch

from sime.config import DemoStrategies
from sime.diffusion import DiffusionPolicy, DiffusionPolicyConfig, WindowDataset, load_policy, train
from sime.diffusion.train import checkpoint_metadata, snapshot_path, trained_steps
from sime.envs import rollout_env_factory
from sime.envs.demos import env_args_for, write_demos
from sime.envs.experts import MetaWorldWallExpert
from sime.loop import EVAL_SEED, collection_seed
from sime.metrics import outcome_matrix, outcome_stats
from sime.protocol import paper_config
from sime.rollout import Exploration, collect, make_vector_env
from sime.storage import EpisodeStore, read_hdf5

HERE = Path(__file__).parent
OUT = HERE / "results" / "diversity"
COLLECTION_SEED = collection_seed(0)  # the loop's round-0 collection states
CURVE_SEED = EVAL_SEED  # held-out states for the training curve: the loop's evaluation states


def exploration_settings() -> dict[str, Exploration]:
    """Every setting of the study, by name."""
    settings = {"none": Exploration(), "ddim": Exploration("ddim", eta=1.0), "action": Exploration("action", action_std=0.05)}
    for sigma in (0.01, 0.03, 0.1):
        for schedule in ("annealed", "reversed"):
            settings[f"modal_raw{sigma}_{schedule}"] = Exploration("modal", sigma, schedule, noise_units="raw")
    # σ on the normalized conditioning: the same share of every dimension's range, where raw σ
    # gives near-constant dimensions (gripper width, table height) almost their whole range
    for sigma in (0.03, 0.1, 0.3):
        for schedule in ("annealed", "reversed"):
            settings[f"modal_norm{sigma}_{schedule}"] = Exploration("modal", sigma, schedule, noise_units="normalized")
    return settings


class Study:
    def __init__(self, args: argparse.Namespace):
        self.args = args
        self.name = run_name(args.task, args.demo_strategies, args.denoiser, args.iterations, args.pi0)
        self.work = Path("runs/diversity") / self.name
        self.work.mkdir(parents=True, exist_ok=True)
        policy = {"denoiser": args.denoiser} if args.denoiser != "unet" else {}
        self.config = paper_config(
            args.task,
            {
                "demos": args.demos,
                "train": {"iterations": args.iterations},
                "policy": policy,
                "max_episode_steps": args.max_episode_steps,
            },
        )
        hold = {"gripper_hysteresis": args.gripper_hysteresis} if args.gripper_hysteresis else {}
        self.env_fn = rollout_env_factory(args.task, self.config.max_episode_steps, **hold)
        # a setting run on another env, or executing another share of each chunk, is another setting
        self.suffix = f"+hold{args.gripper_hysteresis:g}" if args.gripper_hysteresis else ""
        self.suffix += f"+exec{args.n_action_steps}" if args.n_action_steps else ""
        self.envs = None
        self._noise_free: dict[int, set[str]] | None = None

    def demos(self):
        path = self.work / "demos.hdf5"
        if not path.exists():
            write_demos(self.args.task, self.config.demos, path, seed=0, strategies=self.args.demo_strategies)
        return read_hdf5(path)

    def policy(self) -> Path:
        if self.args.pi0 != OWN:
            return Path(self.args.pi0)
        path = self.work / "pi0.pt"
        resumed_from = trained_steps(path)
        if resumed_from < self.config.train.iterations:
            demos = self.demos()
            config = DiffusionPolicyConfig.for_episodes(demos, **self.config.policy)
            torch.manual_seed(0)
            start = time.perf_counter()
            train(
                DiffusionPolicy(config),
                WindowDataset(demos, config.n_obs_steps, config.horizon, config.obs_keys, config.image_keys),
                self.config.train,
                path,
                snapshots=self.args.curve,
            )
            # a resumed training's seconds are only its last part's: say from which step
            self.record({"train_seconds": time.perf_counter() - start, "train_resumed_from_step": resumed_from})
        return path

    def rollouts(self, policy_path: Path, name: str, exploration: Exploration, seed: int, states: int, trials: int):
        if self.envs is None:
            # workers restore each state for every trial of both the curve and the settings
            self.envs = make_vector_env(self.env_fn, self.args.num_envs, max(self.args.trials, self.args.curve_trials))
        store = EpisodeStore(self.work / f"{name}.hdf5", env_args_for(self.args.task))
        stored = len(store)
        start = time.perf_counter()
        episodes = collect(
            self.load(policy_path),
            self.env_fn,
            states,
            trials,
            exploration,
            seed,
            store,
            num_envs=self.args.num_envs,
            envs=self.envs,
        )
        store.consolidate()
        # a rerun that only reads a finished store back measures nothing: keep the first run's time
        seconds = time.perf_counter() - start if len(episodes) > stored else None
        return outcome_matrix(episodes, states, trials), seconds, episodes

    def load(self, policy_path: Path) -> DiffusionPolicy:
        """The policy, executing ``--n-action-steps`` of each predicted chunk if given."""
        policy = load_policy(policy_path)
        if self.args.n_action_steps:
            policy.config = dataclasses.replace(policy.config, n_action_steps=self.args.n_action_steps)
        return policy

    def curve(self, policy_path: Path) -> None:
        rows = []
        for step in sorted(self.args.curve):
            path = snapshot_path(policy_path, step)
            if not path.exists():
                continue
            outcomes, seconds, _ = self.rollouts(
                path, f"curve_step{step}", Exploration(), CURVE_SEED, self.args.curve_states, self.args.curve_trials
            )
            rows.append(
                {
                    "step": step,
                    "success_rate": float(outcomes.mean()),
                    "states": self.args.curve_states,
                    "trials": self.args.curve_trials,
                    "seconds": seconds,
                }
            )
            print(json.dumps(rows[-1]), flush=True)
        self.record({"training_curve": rows})

    def run(self) -> None:
        policy_path = self.policy()
        if self.args.curve:
            self.curve(policy_path)
        settings = exploration_settings()
        for name in self.args.settings:
            outcomes, seconds, episodes = self.rollouts(
                policy_path, name + self.suffix, settings[name], COLLECTION_SEED, self.args.states, self.args.trials
            )
            record = {
                "task": self.args.task,
                "demo_strategies": self.args.demo_strategies,
                "setting": name + self.suffix,
                "gripper_hysteresis": self.args.gripper_hysteresis,
                "n_action_steps": self.args.n_action_steps,
                "exploration": settings[name].describe(),
                "states": self.args.states,
                "trials": self.args.trials,
                **outcome_stats(outcomes),
                "seconds": seconds,
                "denoiser": self.args.denoiser,
                "demos": self.config.demos,
                "train_steps": self.config.train.iterations,
                "pi0": self.args.pi0,
            }
            if self.args.task in MetaWorldWallExpert.STRATEGIES:
                record.update(self.modes(episodes, outcomes, name))
            add_summary(record)
            print(json.dumps({k: v for k, v in record.items() if k != "exploration"}), flush=True)
        if self.envs is not None:
            self.envs.close()
        if self.args.settings:
            plot(self.args.task, self.args.demo_strategies, self.args.denoiser, self.config.train.iterations, self.args.pi0)
        write_table()

    def modes(self, episodes: list, outcomes: np.ndarray, setting: str) -> dict:
        """On a wall task: which way round the wall each attempt went (``benchmarks/modes.py``;
        ``novel`` against the routes that the noise-free setting took from the same state) and
        success per state region, the side that the by-state demos take there."""
        routes = modes.routes_of(episodes)
        reference = self.noise_free_routes() if setting != "none" else None
        regions = region_of_states(self.args.task, episodes)
        by_region = {}
        for region in sorted(set(regions.values())):
            rows = outcomes[[i for i, r in sorted(regions.items()) if r == region]]
            inside = [i for i, ep in enumerate(episodes) if regions[ep.initial_state_id] == region]
            routed = modes.arm_summary([episodes[i] for i in inside], [routes[i] for i in inside])
            by_region[region] = {
                "states": len(rows),
                "success_rate": float(rows.mean()),
                "never_solved": float((rows.sum(1) == 0).mean()),
                "routes": routed["routes"],
                "success_by_route": routed["success_by_route"],
            }
        return {"routes": modes.arm_summary(episodes, routes, reference), "by_region": by_region}

    def noise_free_routes(self) -> dict[int, set[str]] | None:
        """The routes the noise-free setting took from each state, read once it has run; None before."""
        if self._noise_free is None:
            none = self.work / f"none{self.suffix}.hdf5"
            if none.exists():
                episodes = read_hdf5(none)
                self._noise_free = modes.routes_by_state(episodes, modes.routes_of(episodes))
        return self._noise_free

    def record(self, fields: dict) -> None:
        path = OUT / f"{self.name}.json"
        data = json.loads(path.read_text()) if path.exists() else {}
        data.update(fields, config=self.config.to_dict())
        OUT.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(data, indent=2))


RUN_KEY = ("task", "demo_strategies", "denoiser", "train_steps", "pi0")
OWN = "own"  # π0 trained by this study, not given with --pi0


def region_of_states(task: str, episodes: list) -> dict[int, str]:
    """Each initial state's by-state strategy (:meth:`MetaWorldWallExpert.strategy_for`), read
    from the first observation of one of its attempts, by state index (the rows of
    :func:`~sime.metrics.outcome_matrix`)."""
    return {ep.initial_state_id: MetaWorldWallExpert.strategy_for(task, ep.observations["obs"][0]) for ep in episodes}


def run_key(record: dict) -> tuple:
    return tuple(record.get(k, OWN) for k in RUN_KEY)  # records before --pi0 existed studied their own π0


def run_name(task: str, demo_strategies: str, denoiser: str, train_steps: int, pi0: str = OWN) -> str:
    name = f"{task}_{demo_strategies}_{denoiser}_{train_steps // 1000}k"
    return name if pi0 == OWN else name + "_" + "-".join(Path(pi0).with_suffix("").parts[-6:])


def add_summary(record: dict) -> None:
    path = OUT / "summary.json"
    rows = json.loads(path.read_text()) if path.exists() else []
    same = [r for r in rows if (run_key(r), r["setting"]) == (run_key(record), record["setting"])]
    if record["seconds"] is None and same:
        record = {**record, "seconds": same[0]["seconds"]}
    rows = [r for r in rows if r not in same] + [record]
    OUT.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(rows, indent=2))


def plot(task: str, demo_strategies: str, denoiser: str, train_steps: int, pi0: str = OWN) -> None:
    """Per setting, the histogram of successes per state; a bar chart of the shares beside it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [
        r
        for r in json.loads((OUT / "summary.json").read_text())
        if run_key(r) == (task, demo_strategies, denoiser, train_steps, pi0)
    ]
    order = list(exploration_settings())
    rows.sort(key=lambda r: order.index(r["setting"]) if r["setting"] in order else len(order))
    fig, axes = plt.subplots(1, len(rows) + 1, figsize=(2.4 * (len(rows) + 1), 3.8), squeeze=False)
    for ax, row in zip(axes[0], rows):
        hist = np.array(row["histogram"]) / row["states"]
        ax.bar(np.arange(len(hist)), hist, color="tab:blue")
        ax.set_title(f"{short(row['setting'])}\nSR {row['success_rate']:.2f}, ICC {row['icc']:.2f}", fontsize=8)
        ax.set_xlabel(f"successes of {row['trials']}", fontsize=8)
        ax.set_ylim(0, 1)
    axes[0][0].set_ylabel(f"share of {rows[0]['states']} states")
    ax = axes[0][-1]
    x = np.arange(len(rows))
    ax.bar(x - 0.2, [r["all_or_nothing"] for r in rows], 0.4, label="all or nothing")
    ax.bar(x + 0.2, [r["never_solved"] for r in rows], 0.4, label="never solved")
    ax.set_xticks(x, [short(r["setting"]) for r in rows], rotation=60, ha="right", fontsize=7)
    ax.set_ylim(0, 1)
    ax.legend(fontsize=7)
    fig.suptitle(
        f"{task}, demos {demo_strategies.replace('_', ' ')}, {denoiser} π0 after {train_steps:,} steps:\n"
        "outcomes per initial state",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(OUT / f"{run_name(task, demo_strategies, denoiser, train_steps, pi0)}.png", dpi=110)
    plt.close(fig)


def short(setting: str) -> str:
    """A setting's name for a plot: ``modal_norm0.1_annealed`` → ``σ 0.1 annealed``."""
    for prefix, name in (("modal_norm", "σ "), ("modal_raw", "σ raw ")):
        if setting.startswith(prefix):
            return name + setting.removeprefix(prefix).replace("_", " ")
    return setting


def write_table() -> str:
    """``results/diversity/table.txt``: every record, one line each, beside the paper's figure."""
    rows = json.loads((OUT / "summary.json").read_text())
    order = list(exploration_settings())
    rows.sort(key=lambda r: (*run_key(r), order.index(r["setting"]) if r["setting"] in order else 99))
    lines = [
        "paper (Can-20, 10 trials): all-or-nothing 0.91 without exploration, 0.44 with SIME",
        f"{'task':<19} {'demos':<9} {'π0':<9} {'setting':<24} {'states':>6} {'SR':>6} {'all/none':>8} {'if indep.':>9} "
        f"{'never':>6} {'ICC':>6}  wall tasks: routes over/left/right, states with 2+ routes, attempts on a route",
        f"{'':>115}the noise-free setting never took from that state (its success)",
    ]
    given = {r["pi0"] for r in rows if run_key(r)[-1] != OWN}
    for r in rows:
        pi0 = f"{r['denoiser']} {r['train_steps'] // 1000}k" + ("*" if run_key(r)[-1] != OWN else "")
        lines.append(
            f"{r['task']:<19} {r['demo_strategies']:<9} {pi0:<9} {r['setting']:<24} {r['states']:>3}x{r['trials']:<2} "
            f"{r['success_rate']:>6.3f} {r['all_or_nothing']:>8.3f} {r['all_or_nothing_if_independent']:>9.3f} "
            f"{r['never_solved']:>6.3f} {r['icc']:>6.3f}" + route_cells(r)
        )
    lines += [f"* π0 given with --pi0: {path}" for path in sorted(given)]
    text = "\n".join(lines) + "\n"
    (OUT / "table.txt").write_text(text)
    return text


def route_cells(record: dict) -> str:
    """The route columns of a wall task's table line (:meth:`Study.modes`); empty elsewhere."""
    if "routes" not in record:
        return ""
    r = record["routes"]
    routes = "/".join(f"{r['routes'].get(q, 0):.2f}" for q in ("over", "left", "right"))
    novel = f"  novel {r['novel']:.3f} ({modes.fmt(r['novel_success'])})" if "novel" in r else ""
    return f"  {routes}  multi {r['multi_route_states']:.2f}{novel}"


def report() -> None:
    """Rebuild every plot and the table from ``summary.json``."""
    rows = json.loads((OUT / "summary.json").read_text())
    for run in sorted({run_key(r) for r in rows}):
        plot(*run)
    print(write_table(), end="")


def main() -> None:
    if sys.argv[1:] == ["--report"]:
        return report()
    settings = list(exploration_settings())
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("task", help="a task with a strategy expert, e.g. Lift or pick-place-wall-v3")
    parser.add_argument("--demos", type=int, default=10)
    parser.add_argument("--demo-strategies", default="by_state", choices=typing.get_args(DemoStrategies))
    parser.add_argument("--denoiser", default="unet", choices=["unet", "mlp"])
    parser.add_argument("--iterations", type=int, default=None, help="training steps of π0 (default: the protocol's)")
    parser.add_argument("--states", type=int, default=100)
    parser.add_argument("--trials", type=int, default=10)
    parser.add_argument("--settings", type=lambda s: s.split(","), default=settings, help=f"comma-separated, of {settings}")
    parser.add_argument(
        "--curve",
        type=lambda s: [int(x) for x in s.split(",")],
        default=[],
        help="step counts at which to evaluate training snapshots, e.g. 2500,5000,10000,20000",
    )
    parser.add_argument("--curve-states", type=int, default=30)
    parser.add_argument("--curve-trials", type=int, default=2)
    parser.add_argument("--max-episode-steps", type=int, default=None, help="default: the protocol's limit")
    parser.add_argument("--num-envs", type=int, default=8)
    parser.add_argument(
        "--gripper-hysteresis",
        type=float,
        default=0.0,
        help="RoboMimic: a gripper command weaker than this keeps the last firm one (settings get '+hold<value>')",
    )
    parser.add_argument(
        "--n-action-steps",
        type=int,
        default=None,
        help="execute this many actions of each predicted chunk instead of the trained number (settings get '+exec<K>')",
    )
    parser.add_argument(
        "--pi0",
        default=OWN,
        help="study this trained checkpoint instead of training one, e.g. a Table I unit's "
        "runs/table1/<task>_seed0/seed0/round0/init/policy.pt, the π0 that the table improves",
    )
    args = parser.parse_args()
    unknown = set(args.settings) - set(settings)
    if unknown:
        parser.error(f"unknown settings {sorted(unknown)}; choose from {settings}")
    if args.max_episode_steps is None:
        args.max_episode_steps = paper_config(args.task).max_episode_steps
    if args.pi0 != OWN:  # its own training length and denoiser label the study
        trained = checkpoint_metadata(args.pi0)
        args.iterations, args.denoiser = trained["step"], trained["denoiser"]
    if args.iterations is None:
        args.iterations = paper_config(args.task).train.iterations
    Study(args).run()


if __name__ == "__main__":
    main()
