"""The SIME self-improvement loop (paper, Method and Experimental Result), resumable on disk.

Round r, per training seed: from π_r collect D_r without exploration (baseline arm) and
D'_r with exploration (SIME arm) from the same initial states, apply the same selection
F to both, train π_{r+1} on D_init ∪ F(D_0..D_r) and π'_{r+1} on D_init ∪ F(D'_0..D'_r)
for the same number of iterations, and evaluate both on fixed held-out initial states.
Every artifact (demos, checkpoints, episode stores, evaluations) lives under one folder;
running again skips what is complete and resumes what is not. ``arms=("sime",)`` runs the
SIME arm alone, for selection and ablation variants compared against one full run.

After π0 the arms share nothing, so ``parallel_arms=True`` plays each arm's rounds in its own
process (the driver's threads split between them) and then gathers them from disk as a resumed
run would: the same files and results as one process, with the arms at once instead of in turn.
The files are bit-identical when each arm process has as many torch threads as the one process
had; with fewer, matmul reductions are summed in another order and actions differ by ~1e-6.
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import os
import pickle
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sime.config import ARMS, ImproveConfig, differences
from sime.diffusion import DiffusionPolicy, DiffusionPolicyConfig, WindowDataset, load_policy, train
from sime.diffusion.train import camera_metadata, trained_steps
from sime.episodes import Episode
from sime.metrics import success_summary
from sime.results import (
    COLLECTION,
    EVAL,
    EVAL_IN_SAMPLE,
    POLICY,
    Evaluation,
    Results,
    SeedResult,
    SummaryRow,
    policy_entry,
    policy_folder,
)
from sime.rollout import Backend, Exploration, collect, early_stopped, make_vector_env, state_seeds, worker_start_method
from sime.selection import cannot_be_selected
from sime.storage import EpisodeStore, count_episodes, parts_folder, read_env_args, read_hdf5, write_hdf5

EVAL_SEED = 1_000_003  # evaluation states; collection rounds use collection_seed(r)


def collection_seed(round_: int) -> int:
    """The seed of round ``round_``'s collection states (disjoint from the evaluation states)."""
    return 1000 + round_


class ImproveRun:
    """One ``sime improve`` run folder: builds, or picks up, every artifact of the loop."""

    def __init__(
        self,
        config: ImproveConfig,
        out: str | Path,
        env_fn: Callable | None = None,
        progress: bool = True,
        backend: Backend = "local",
        address: str | None = None,
        parallel_arms: bool = False,
    ):
        if parallel_arms and env_fn is not None:
            _check_picklable(env_fn)
        if parallel_arms and backend == "ray" and address is None:
            raise ValueError(
                "parallel_arms with backend='ray' needs the address of a running cluster: each arm would start its own"
            )
        self._given_env_fn = env_fn  # an arm process needs it pickled, or None to build its own
        if env_fn is None:  # the task suites know their names: check before anything is written
            from sime.envs import canonical_task

            config = dataclasses.replace(config, task=canonical_task(config.task))
        self.config, self.out, self.progress = config, Path(out), progress
        self.backend, self.address = backend, address  # where rollouts run; results do not depend on it
        self.parallel_arms = parallel_arms  # how the arms are scheduled; results do not depend on it
        self._check_disjoint_states()
        self._check_folder()
        self.env_fn = env_fn or self._default_env_fn()
        self._envs = None

    def _check_folder(self) -> None:
        saved = self.out / "config.json"
        if saved.exists():
            # Read back through ImproveConfig so that fields added since the run started take their defaults.
            changed = differences(ImproveConfig.from_file(saved).to_dict(), self.config.to_dict())
            if changed:
                raise ValueError(
                    f"{self.out} holds a run with another config ({'; '.join(changed)}); use a new folder or the same config"
                )
            return  # unchanged: an arm process must not rewrite the file its siblings are reading
        self.out.mkdir(parents=True, exist_ok=True)
        saved.write_text(json.dumps(self.config.to_dict(), indent=2))

    def _default_env_fn(self) -> Callable:
        from sime.envs import rollout_env_factory

        cfg = self.config
        return rollout_env_factory(cfg.task, cfg.max_episode_steps, cfg.cameras, cfg.image_size)

    def _env_args(self) -> dict[str, Any]:
        """robomimic's ``env_args`` for the run's episode stores, so that a store says its task."""
        from sime.envs.demos import env_args_for

        return env_args_for(self.config.task, self.config.cameras, self.config.image_size)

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

            write_demos(
                self.config.task,
                self.config.demos,
                path,
                self.config.demo_seed,
                self.progress,
                strategies=self.config.demo_strategies,
                cameras=self.config.cameras,
                image_size=self.config.image_size,
            )
        return read_hdf5(path)

    def policy(
        self, seed: int, round_: int, arm: str, demos: Sequence[Episode], init: Path | None, selected: Sequence[Episode] = ()
    ) -> Path:
        """Train (or resume, or reuse) the policy of (seed, round, arm) on ``demos`` ∪ ``selected``,
        from ``init``'s weights where the config fine-tunes."""
        path = self.out / policy_folder(seed, round_, arm) / POLICY
        iterations = self.config.iterations(round_)
        if trained_steps(path) >= iterations:
            return path
        # Idle rollout workers hold a simulator and torch each (~0.7 GB): two arms training side by
        # side with theirs alive ran a 24 GB machine out of memory. Rollouts restart them.
        self.close()
        data = [*demos, *selected]
        config = DiffusionPolicyConfig.for_episodes(data, **self.config.policy)
        dataset = WindowDataset(data, config.n_obs_steps, config.horizon, config.obs_keys, config.image_keys)
        draw = None  # π0 and the demos-only control have no selected episodes to share the batch with
        if selected and self.config.demo_share is not None:
            draw = dataset.draw_with_share(range(len(demos)), self.config.demo_share)
        training_seed = seed + (self.config.retrain_offset if round_ > 0 else 0)
        torch.manual_seed(training_seed)
        policy = DiffusionPolicy(config)
        tuned = init is not None and self.config.finetune
        if tuned:
            policy.load_state_dict(load_policy(init).state_dict())
        train(
            policy,
            dataset,
            dataclasses.replace(self.config.train, seed=training_seed, iterations=iterations),
            path,
            progress=self.progress,
            metadata={"task": self.config.task, **camera_metadata(data, config)},
            desc=_label(path.relative_to(self.out).parent, "train"),
            fit_normalizers=not (tuned and self.config.keep_normalizers),
            draw=draw,
        )
        return path

    def rollouts(
        self,
        policy_path: Path,
        name: Path,
        states: int,
        attempts: int,
        exploration: Exploration,
        seed: int,
        meta,
        stop_state: Callable[[int, int], bool] | None = None,
    ) -> list[Episode]:
        store = EpisodeStore(self.out / name, self._env_args())
        policy = load_policy(policy_path)
        episodes = collect(
            policy,
            self.env_fn,
            states,
            attempts,
            exploration,
            seed,
            store,
            num_envs=self.config.num_envs,
            metadata=dict(meta, policy=str(policy_path.relative_to(self.out))),
            progress=self.progress,
            envs=self._workers,  # started only where states are left to play
            desc=_label(name.parent, name.stem),
            stop_state=stop_state,
        )
        store.consolidate()
        return episodes

    def _workers(self):
        if self._envs is None:
            attempts = max(self.config.collect_attempts, self.config.eval_attempts)
            context = worker_start_method(bool(self.config.cameras))
            self._envs = make_vector_env(
                self.env_fn, self.config.num_envs, attempts, backend=self.backend, address=self.address, context=context
            )
        return self._envs

    def close(self) -> None:
        if self._envs is not None:
            self._envs.close()
            self._envs = None

    # --- the loop -------------------------------------------------------------------------
    def run(self) -> Results:
        cfg = self.config
        demos = self.demos()
        results: dict[str, Any] = {"config": cfg.to_dict(), "seeds": {}}
        try:
            for seed in cfg.seeds:
                seed_result: SeedResult = {"rounds": []}
                results["seeds"][str(seed)] = seed_result
                for entry in self._rounds(seed, demos):
                    seed_result["rounds"].append(entry)
                    self._write(results)  # after every round: a run killed in round 4 still shows rounds 0-3
        finally:
            self.close()
        results["summary"] = summarize(results)
        self._write(results)
        return results

    def _rounds(self, seed: int, demos: list[Episode]) -> Iterator[dict[str, Any]]:
        """One seed's results entries, round by round: π0's evaluation, then each round's arms."""
        cfg = self.config
        pi0 = self.policy(seed, 0, "init", demos, None)
        yield {"init": {"eval": self._evaluate(pi0, seed, 0, "init")}}
        if self.parallel_arms and len(cfg.arms) > 1:
            self._play_arms_apart(seed)  # what follows then finds every file complete
        chains = {arm: self._arm_rounds(seed, arm, demos, pi0) for arm in cfg.arms}
        for _ in range(cfg.rounds):
            yield {arm: next(chain) for arm, chain in chains.items()}

    def _arm_rounds(self, seed: int, arm: str, demos: list[Episode], pi0: Path) -> Iterator[dict[str, Any]]:
        """One arm's entries, round by round: collect from its current policy, select, retrain on
        the demos and everything it selected so far, evaluate (paper, Method)."""
        cfg = self.config
        exploration = cfg.baseline if arm == "baseline" else cfg.exploration
        stop = cannot_be_selected(cfg.threshold, cfg.collect_attempts) if cfg.early_stop else None
        current, selected = pi0, []
        for r in range(cfg.rounds):
            meta = {"round": r, "arm": arm, "training_seed": seed}
            name = policy_folder(seed, r, arm) / COLLECTION
            collected = self._replayed(seed, r, name, exploration, meta, stop) or self.rollouts(
                current, name, cfg.collect_states, cfg.collect_attempts, exploration, collection_seed(r), meta, stop
            )
            kept = cfg.selector(collected, demos)(collected)
            selected += kept
            current = self.policy(seed, r + 1, arm, demos, current, selected)
            yield {
                "collected": success_summary(collected),
                "selected": len(kept),
                "training_episodes": len(demos) + len(selected),
                "eval": self._evaluate(current, seed, r + 1, arm),
            }

    def demos_only(self, seed: int) -> Evaluation:
        """The retraining control of a fine-tuning run: π0 fine-tuned as the arms fine-tune it
        (their steps, the same seed) on the demos alone, and its held-out evaluation, in
        ``seed{seed}/round1/demos_only/``. An arm's gain over this policy is
        what its selected episodes bought; its gain over π0 also holds what retraining alone
        moves (extra fine-tuning steps can cost success). Resumes like the arms."""
        if not self.config.finetune:
            raise ValueError(
                "demos_only needs finetune=True: retrained from scratch on the demos alone with the same seed, "
                "round 1's policy is π0 again; compare with π0 of another training seed instead"
            )
        demos = self.demos()
        pi0 = self.policy(seed, 0, "init", demos, None)
        try:
            return self._evaluate(self.policy(seed, 1, "demos_only", demos, pi0), seed, 1, "demos_only")
        finally:
            self.close()

    def _play_arms_apart(self, seed: int) -> None:
        """Play every arm's rounds of ``seed`` in its own process; raise if one fails."""
        self.close()  # the arm processes make their own workers
        spawn = multiprocessing.get_context("spawn")  # torch is not fork-safe once it has threads
        arms = [arm for arm in self.config.arms if not self._arm_played(seed, arm)]  # a resume skips finished arms
        threads = max(1, torch.get_num_threads() // max(len(arms), 1))  # the arms share the driver's cores
        args = (self.config, self.out, self._given_env_fn, self.progress, self.backend, self.address, os.getpid(), seed, threads)
        procs = {arm: spawn.Process(target=_play_arm, args=(*args, arm), name=f"sime-{arm}") for arm in arms}
        try:
            for proc in procs.values():
                proc.start()
            for proc in procs.values():
                proc.join()
        finally:
            for proc in procs.values():
                if proc.is_alive():
                    _kill_arm(proc.pid)  # killed here (Ctrl-C): the run resumes from what they wrote
                    proc.join()
        failed = [arm for arm, proc in procs.items() if proc.exitcode != 0]
        if failed:
            raise RuntimeError(
                f"the process of arm(s) {failed} exited with {[procs[a].exitcode for a in failed]}; see its traceback above"
            )

    def _arm_played(self, seed: int, arm: str) -> bool:
        """Whether ``arm`` of ``seed`` wrote its last files: the last round's evaluations, all episodes in."""
        return evaluated(self.out / policy_folder(seed, self.config.rounds, arm), self.config)

    def _replayed(
        self, seed: int, round_: int, name: Path, exploration: Exploration, meta: dict, stop: Callable | None
    ) -> list[Episode] | None:
        """A noise-free round-0 collection would replay π0's in-sample evaluation: the same
        policy, states, attempts and per-attempt noise seeds (:mod:`sime.rng`). Take those
        episodes, cut as early stopping would cut them, instead of playing them again; None
        where the two differ, or where the collection was played or begun (a run resumed from older code)."""
        cfg = self.config
        source = self.out / policy_folder(seed, 0, "init") / EVAL_IN_SAMPLE
        same = round_ == 0 and cfg.in_sample_eval and exploration.kind == "none" and cfg.collect_attempts == cfg.eval_attempts
        target = self.out / name
        if not same or target.exists() or parts_folder(target).exists() or not source.exists():
            return None
        episodes = sorted(read_hdf5(source), key=lambda ep: ep.key)  # the order collect() returns
        if stop is not None:
            episodes = early_stopped(episodes, cfg.collect_attempts, stop)
        for ep in episodes:
            provenance = {k: v for k, v in ep.metadata.items() if k not in ("evaluation", "in_sample")}
            ep.metadata = dict(provenance, **meta, replayed_from=str(source.relative_to(self.out)))
        write_hdf5(target, episodes, read_env_args(source))
        return episodes

    def _evaluate(self, policy_path: Path, seed: int, round_: int, arm: str) -> Evaluation:
        """Held-out success; with ``in_sample_eval`` also success on round 0's collection states."""
        cfg = self.config
        folder = policy_folder(seed, round_, arm)
        meta = {"round": round_, "arm": arm, "training_seed": seed, "evaluation": True}
        episodes = self.rollouts(policy_path, folder / EVAL, cfg.eval_states, cfg.eval_attempts, Exploration(), EVAL_SEED, meta)
        summary = success_summary(episodes)
        if cfg.in_sample_eval:
            in_sample = self.rollouts(
                policy_path,
                folder / EVAL_IN_SAMPLE,
                cfg.collect_states,
                cfg.eval_attempts,
                Exploration(),
                collection_seed(0),
                dict(meta, in_sample=True),
            )
            summary["in_sample"] = success_summary(in_sample)
        return summary

    def _write(self, results: dict[str, Any]) -> None:
        tmp = self.out / ".results.json.tmp"
        tmp.write_text(json.dumps(results, indent=2))
        tmp.replace(self.out / "results.json")


def evaluated(folder: Path, config: ImproveConfig) -> bool:
    """Whether the policy folder ``folder`` of a run under ``config`` holds all its evaluation episodes."""
    return all(count_episodes(folder / f"{name}.hdf5") == n for name, n in config.evaluation_stores().items())


def _play_arm(
    config: ImproveConfig,
    out: Path,
    env_fn: Callable | None,
    progress: bool,
    backend: Backend,
    address: str | None,
    driver: int,
    seed: int,
    threads: int,
    arm: str,
) -> None:
    """An arm process: play ``arm``'s rounds of ``seed`` into ``out``, after π0 (:meth:`ImproveRun._play_arms_apart`)."""
    os.setpgrp()  # its own process group, which its env workers join: :func:`_kill_arm` ends them all at once
    threading.Thread(target=_exit_with_parent, args=(driver,), daemon=True).start()
    torch.set_num_threads(threads)
    run = ImproveRun(config, out, env_fn, progress, backend, address)
    try:
        demos = run.demos()
        for _ in run._arm_rounds(seed, arm, demos, run.policy(seed, 0, "init", demos, None)):
            pass
    finally:
        run.close()


def _exit_with_parent(driver: int) -> None:
    """End this arm process once its driver is gone (even SIGKILLed, even before this process
    got here): a rerun of the driver would otherwise start a second writer of the same files."""
    while os.getppid() == driver:
        time.sleep(1.0)
    _kill_arm(os.getpid())


def _kill_arm(pid: int) -> None:
    """SIGKILL arm process ``pid`` with its process group (:func:`_play_arm`): every env worker it
    started goes with it, even one forked a moment ago, and none is left to print a
    BrokenPipeError traceback for its closed pipe."""
    try:
        os.killpg(pid, signal.SIGKILL)
    except ProcessLookupError:  # not yet its group's leader: no worker has been started either
        os.kill(pid, signal.SIGKILL)


def _check_picklable(env_fn: Callable) -> None:
    try:
        pickle.dumps(env_fn)
    except Exception as err:
        raise ValueError(
            f"parallel_arms sends env_fn to the arm processes, but {env_fn!r} cannot be pickled ({err}); "
            "pass a module-level function or a functools.partial of one"
        ) from None


def _label(folder: Path, stage: str) -> str:
    """A progress bar's label: ``seed0/round1/sime`` and ``eval`` → ``seed0 round1 sime: eval``."""
    return f"{' '.join(folder.parts)}: {stage}"


def summarize(results: Results) -> dict[str, list[SummaryRow]]:
    """Mean ± std over training seeds of each policy's evaluation success, per round; for each
    arm also the success of the collection that trained it, episodes selected, and in-sample
    success if measured (numbering: :mod:`sime.results`)."""
    seeds = list(results["seeds"])
    table: list[SummaryRow] = []
    for r in range(len(results["seeds"][seeds[0]]["rounds"])):
        for arm in ["init"] if r == 0 else list(results["config"].get("arms", ARMS)):
            entries = [policy_entry(results, seed, r, arm) for seed in seeds]
            rates = [e["eval"]["success_rate"] for e in entries]
            row: SummaryRow = {
                "round": r,
                "arm": arm,
                "mean": float(np.mean(rates)),
                "std": float(np.std(rates)),
                "per_seed": rates,
            }
            if all("in_sample" in e["eval"] for e in entries):
                row["in_sample_mean"] = float(np.mean([e["eval"]["in_sample"]["success_rate"] for e in entries]))
            if r:
                row["collect_success"] = float(np.mean([e["collected"]["success_rate"] for e in entries]))
                row["selected"] = [e["selected"] for e in entries]
            table.append(row)
    return {"table": table}


def run_improve(
    config: ImproveConfig,
    out: str | Path,
    progress: bool = True,
    backend: Backend = "local",
    address: str | None = None,
    parallel_arms: bool = False,
) -> Results:
    """Run (or resume) the whole loop into ``out``; returns what it writes to ``results.json``.
    ``backend="ray"`` plays rollouts on the Ray cluster at ``address`` (:mod:`sime.ray_backend`);
    ``parallel_arms`` plays the arms after π0 in one process each (same results)."""
    return ImproveRun(config, out, progress=progress, backend=backend, address=address, parallel_arms=parallel_arms).run()
