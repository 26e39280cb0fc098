"""The SIME self-improvement loop (paper, Method and Experimental Result), resumable on disk.

Round r, per training seed: from π_r collect D_r without exploration (baseline arm) and
D'_r with exploration (SIME arm) from the same initial states, apply the same selection
F to both, train π_{r+1} on D_init ∪ F(D_0..D_r) and π'_{r+1} on D_init ∪ F(D'_0..D'_r)
for the same number of iterations, and evaluate both on fixed held-out initial states.
Every artifact (demos, checkpoints, episode stores, evaluations) lives under one folder;
running again skips what is complete and resumes what is not. ``arms=("sime",)`` runs the
SIME arm alone, for selection and ablation variants compared against one full run.
"""

from __future__ import annotations

import dataclasses
import json
from functools import partial
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import torch

from sime import selection
from sime.diffusion import DiffusionPolicy, DiffusionPolicyConfig, TrainConfig, WindowDataset, load_policy, train
from sime.episodes import Episode
from sime.rollout import Exploration, collect, make_vector_env, state_seeds
from sime.storage import EpisodeStore, read_hdf5
from sime.value import IQLConfig, iql_weights

EVAL_SEED = 1_000_003  # evaluation states; collection rounds use collection_seed(r)


def collection_seed(round_: int) -> int:
    """The seed of round ``round_``'s collection states (disjoint from the evaluation states)."""
    return 1000 + round_


SELECTIONS = ("inter_demo", "successes", "random")
ARMS = ("baseline", "sime")


@dataclasses.dataclass
class ImproveConfig:
    """Everything a ``sime improve`` run depends on; saved as ``config.json`` in the run folder."""

    task: str = "reach-v3"
    demos: int = 5
    demo_seed: int = 0
    demo_strategies: str = "by_state"  # or "in_turn" (see sime.envs.demos.collect_demos)
    rounds: int = 1
    seeds: tuple[int, ...] = (0,)
    collect_states: int = 10
    collect_attempts: int = 5
    eval_states: int = 10
    eval_attempts: int = 5
    selection: str = "inter_demo"
    threshold: float = 0.5
    intra: str = "none"  # "iql": intra-demo weights w = exp((V_{t+H} − V_t)/β) on the selected data
    iql: dict[str, Any] = dataclasses.field(default_factory=dict)
    beta: float = 3.0
    exploration: Exploration = dataclasses.field(default_factory=lambda: Exploration("modal", noise_scale=0.1))
    baseline: Exploration = dataclasses.field(default_factory=Exploration)
    finetune: bool = False
    train: TrainConfig = dataclasses.field(default_factory=lambda: TrainConfig(iterations=1000, lr=1e-3))
    policy: dict[str, Any] = dataclasses.field(default_factory=dict)
    max_episode_steps: int | None = None
    num_envs: int = 8
    arms: tuple[str, ...] = ARMS  # ("sime",) for an ablation that shares its baseline arm with another run
    in_sample_eval: bool = False  # also evaluate on round 0's collection states, as the released code does

    def __post_init__(self) -> None:
        if isinstance(self.exploration, dict):
            self.exploration = Exploration(**self.exploration)
        if isinstance(self.baseline, dict):
            self.baseline = Exploration(**self.baseline)
        if isinstance(self.train, dict):
            self.train = TrainConfig(**self.train)
        self.seeds = tuple(self.seeds)
        self.arms = tuple(self.arms)
        if not self.arms or set(self.arms) - set(ARMS) or len(set(self.arms)) != len(self.arms):
            raise ValueError(f"arms must be distinct names from {ARMS}, got {self.arms!r}")
        for name in ("demos", "rounds", "collect_states", "collect_attempts", "eval_states", "eval_attempts", "num_envs"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        if not self.seeds:
            raise ValueError("seeds must name at least one training seed")
        if self.demo_strategies not in ("by_state", "in_turn"):
            raise ValueError(f"demo_strategies must be 'by_state' or 'in_turn', got {self.demo_strategies!r}")
        if self.selection not in SELECTIONS:
            raise ValueError(f"selection must be one of {SELECTIONS}, got {self.selection!r}")
        if self.intra not in ("none", "iql"):
            raise ValueError(f"intra must be 'none' or 'iql', got {self.intra!r}")
        if self.beta <= 0:
            raise ValueError(f"beta must be positive, got {self.beta!r}")
        IQLConfig(**self.iql)  # fail now, not after hours of collection
        if not 0 <= self.threshold <= 1:
            raise ValueError(f"threshold must be in [0, 1], got {self.threshold!r}")
        if self.max_episode_steps is not None and self.max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be positive, got {self.max_episode_steps!r}")
        unknown = set(self.policy) - {f.name for f in dataclasses.fields(DiffusionPolicyConfig)}
        if unknown:
            raise ValueError(f"unknown policy settings {sorted(unknown)}")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_file(cls, path: str | Path, **overrides: Any) -> "ImproveConfig":
        return cls(**{**json.loads(Path(path).read_text()), **overrides})


def make_selector(config: ImproveConfig, reference: Sequence[Episode], demos: Sequence[Episode] = ()) -> selection.Selector:
    """F: SR < θ inter-demo selection, all successes, or a random successes subset of the same size;
    then, with ``intra="iql"``, IQL segment weights fitted on ``demos`` ∪ the selection."""
    if config.selection == "inter_demo":
        inter = selection.inter_demo(config.threshold)
    elif config.selection == "successes":
        inter = selection.successes()
    else:
        matched = len(selection.inter_demo(config.threshold)(reference))
        kept = selection.successes()(reference)
        inter = selection.compose(selection.successes(), selection.random_subset(min(matched, len(kept)), seed=0))
    if config.intra == "none":
        return inter
    horizon = config.policy.get("horizon", DiffusionPolicyConfig.horizon)
    return selection.compose(inter, iql_weights(demos, IQLConfig(**config.iql), horizon=horizon, beta=config.beta))


def success_summary(episodes: Sequence[Episode]) -> dict[str, Any]:
    """Success rate over all attempts, and per-state success counts (for the diversity analysis)."""
    per_state: dict[int, list[int]] = {}
    for ep in episodes:
        per_state.setdefault(ep.initial_state_id, []).append(int(ep.success))
    counts = [sum(v) for _, v in sorted(per_state.items())]
    attempts = max((len(v) for v in per_state.values()), default=0)
    return {
        "success_rate": float(np.mean([ep.success for ep in episodes])) if episodes else 0.0,
        "episodes": len(episodes),
        "states": len(per_state),
        "attempts": attempts,
        "per_state_successes": counts,
        "all_success": float(np.mean([c == attempts for c in counts])) if counts else 0.0,
        "all_failure": float(np.mean([c == 0 for c in counts])) if counts else 0.0,
    }


class ImproveRun:
    """One ``sime improve`` run folder: builds, or picks up, every artifact of the loop."""

    def __init__(self, config: ImproveConfig, out: str | Path, env_fn: Callable | None = None, progress: bool = True):
        self.config, self.out, self.progress = config, Path(out), progress
        self.out.mkdir(parents=True, exist_ok=True)
        saved = self.out / "config.json"
        # Read back through ImproveConfig so that fields added since the run started take their defaults.
        if saved.exists() and _as_json(ImproveConfig(**json.loads(saved.read_text()))) != _as_json(config):
            raise ValueError(f"{self.out} holds a run with another config; use a new folder or the same config")
        saved.write_text(json.dumps(config.to_dict(), indent=2))
        self.env_fn = env_fn or self._default_env_fn()
        self._check_disjoint_states()
        self._envs = None

    def _default_env_fn(self) -> Callable:
        from sime.envs import make_env

        kwargs = {"terminate_on_success": True}
        if self.config.max_episode_steps is not None:
            kwargs["max_episode_steps"] = self.config.max_episode_steps
        return partial(make_env, self.config.task, **kwargs)

    def _check_disjoint_states(self) -> None:
        evaluation = set(state_seeds(EVAL_SEED, self.config.eval_states))
        for r in range(self.config.rounds):
            if evaluation & set(state_seeds(collection_seed(r), self.config.collect_states)):
                raise RuntimeError(f"collection round {r} shares initial states with the evaluation set")

    # --- artifacts --------------------------------------------------------------------------
    def demos(self) -> list[Episode]:
        path = self.out / "demos.hdf5"
        if not path.exists():
            from sime.envs.demos import write_demos

            write_demos(self.config.task, self.config.demos, path, self.config.demo_seed, self.progress,
                        strategies=self.config.demo_strategies)
        return read_hdf5(path)

    def policy(self, seed: int, round_: int, arm: str, data: Sequence[Episode], init: Path | None) -> Path:
        """Train (or resume, or reuse) the policy of (seed, round, arm) on ``data``."""
        path = self.out / f"seed{seed}" / f"round{round_}" / arm / "policy.pt"
        if path.exists() and torch.load(path, weights_only=False)["step"] >= self.config.train.iterations:
            return path
        config = DiffusionPolicyConfig.for_episodes(data, **self.config.policy)
        dataset = WindowDataset(data, config.n_obs_steps, config.horizon, config.obs_keys)
        torch.manual_seed(seed)
        policy = DiffusionPolicy(config)
        if init is not None and self.config.finetune:
            policy.load_state_dict(load_policy(init).state_dict())
        train(policy, dataset, dataclasses.replace(self.config.train, seed=seed), path, progress=self.progress)
        return path

    def rollouts(self, policy_path: Path, name: Path, states: int, attempts: int, exploration: Exploration, seed: int, meta) -> list[Episode]:
        store = EpisodeStore(self.out / name)
        policy = load_policy(policy_path)
        episodes = collect(
            policy, self.env_fn, states, attempts, exploration, seed, store,
            num_envs=self.config.num_envs, metadata=dict(meta, policy=str(policy_path.relative_to(self.out))),
            progress=self.progress, envs=self._workers(),
        )
        store.consolidate()
        return episodes

    def _workers(self):
        if self._envs is None:
            attempts = max(self.config.collect_attempts, self.config.eval_attempts)
            self._envs = make_vector_env(self.env_fn, self.config.num_envs, attempts)
        return self._envs

    def close(self) -> None:
        if self._envs is not None:
            self._envs.close()
            self._envs = None

    # --- the loop -------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        cfg = self.config
        demos = self.demos()
        results: dict[str, Any] = {"config": cfg.to_dict(), "seeds": {}}
        try:
            for seed in cfg.seeds:
                results["seeds"][str(seed)] = self._run_seed(seed, demos)
                self._write(results)
        finally:
            self.close()
        results["summary"] = summarize(results)
        self._write(results)
        return results

    def _run_seed(self, seed: int, demos: list[Episode]) -> dict[str, Any]:
        cfg = self.config
        pi0 = self.policy(seed, 0, "init", demos, None)
        rounds = [{"init": self._evaluate(pi0, seed, 0, "init")}]
        current = {arm: pi0 for arm in cfg.arms}
        selected: dict[str, list[Episode]] = {arm: [] for arm in cfg.arms}
        for r in range(cfg.rounds):
            entry: dict[str, Any] = {}
            for arm in cfg.arms:
                exploration = cfg.baseline if arm == "baseline" else cfg.exploration
                meta = {"round": r, "arm": arm, "training_seed": seed}
                collected = self.rollouts(
                    current[arm], Path(f"seed{seed}/round{r}/{arm}/collect.hdf5"),
                    cfg.collect_states, cfg.collect_attempts, exploration, collection_seed(r), meta,
                )
                kept = make_selector(cfg, collected, demos)(collected)
                selected[arm] += kept
                current[arm] = self.policy(seed, r + 1, arm, demos + selected[arm], current[arm])
                entry[arm] = {
                    "collected": success_summary(collected),
                    "selected": len(kept),
                    "training_episodes": len(demos) + len(selected[arm]),
                    "eval": self._evaluate(current[arm], seed, r + 1, arm),
                }
            rounds.append(entry)
        return {"rounds": rounds}

    def _evaluate(self, policy_path: Path, seed: int, round_: int, arm: str) -> dict[str, Any]:
        """Held-out success; with ``in_sample_eval`` also success on round 0's collection states."""
        cfg = self.config
        folder = Path(f"seed{seed}/round{round_}/{arm}")
        meta = {"round": round_, "arm": arm, "training_seed": seed, "evaluation": True}
        episodes = self.rollouts(policy_path, folder / "eval.hdf5", cfg.eval_states, cfg.eval_attempts, Exploration(), EVAL_SEED, meta)
        summary = success_summary(episodes)
        if cfg.in_sample_eval:
            in_sample = self.rollouts(policy_path, folder / "eval_in_sample.hdf5", cfg.collect_states, cfg.eval_attempts,
                                      Exploration(), collection_seed(0), dict(meta, in_sample=True))
            summary["in_sample"] = success_summary(in_sample)
        return summary

    def _write(self, results: dict[str, Any]) -> None:
        tmp = self.out / ".results.json.tmp"
        tmp.write_text(json.dumps(results, indent=2))
        tmp.replace(self.out / "results.json")


def _as_json(config: ImproveConfig) -> Any:
    return json.loads(json.dumps(config.to_dict()))


def summarize(results: dict[str, Any]) -> dict[str, Any]:
    """Mean ± std over training seeds of each policy's evaluation success, per round; for each
    arm also its collection success and episodes selected, and in-sample success if measured."""
    seeds = list(results["seeds"].values())
    rounds = len(seeds[0]["rounds"])
    table = []
    for r in range(rounds):
        arms = ["init"] if r == 0 else list(results["config"].get("arms", ARMS))
        for arm in arms:
            evals = [s["rounds"][r][arm]["eval"] if r else s["rounds"][0]["init"] for s in seeds]
            rates = [e["success_rate"] for e in evals]
            row = {"round": r, "arm": arm, "mean": float(np.mean(rates)), "std": float(np.std(rates)), "per_seed": rates}
            if all("in_sample" in e for e in evals):
                row["in_sample_mean"] = float(np.mean([e["in_sample"]["success_rate"] for e in evals]))
            if r:
                entries = [s["rounds"][r][arm] for s in seeds]
                row["collect_success"] = float(np.mean([e["collected"]["success_rate"] for e in entries]))
                row["selected"] = [e["selected"] for e in entries]
            table.append(row)
    return {"table": table}


def run_improve(config: ImproveConfig, out: str | Path, progress: bool = True) -> dict[str, Any]:
    """Run (or resume) the whole loop into ``out``; returns what it writes to ``results.json``."""
    return ImproveRun(config, out, progress=progress).run()
