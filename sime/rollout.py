"""Batched multi-attempt rollouts of a chunk policy, with the paper's exploration settings.

Each worker process holds one env inside a :class:`~sime.MultiAttemptWrapper` and plays all
attempts of one initial state (restored and checked by the wrapper), while the N workers
play N initial states side by side; the policy is called once per action chunk for all N
workers. Finished episodes go to an :class:`~sime.storage.EpisodeStore` as they end, so a
killed collection resumes where it stopped, and reproducibly: initial state s is always
played by worker s mod N, in its own batch row, with noise seeded from (seed, s, attempt)
(:mod:`sime.rng`), so a resumed run's episodes equal an uninterrupted run's bit for bit.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from collections.abc import Callable, Iterator
from typing import Any, Literal

import gymnasium as gym
import numpy as np
import torch
from tqdm.auto import tqdm

from sime.diffusion.agent import PolicyAgent, check_observation_space
from sime.diffusion.policy import DiffusionPolicy
from sime.episodes import Episode
from sime.exploration import ExplorationSampler
from sime.rng import Generator, RowGenerators, episode_seed
from sime.storage import EpisodeStore
from sime.wrappers import MultiAttemptWrapper

EnvFactory = Callable[[], gym.Env]
ExplorationKind = Literal["none", "modal", "action", "ddim"]


@dataclasses.dataclass(frozen=True)
class Exploration:
    """How a rollout explores: none, SIME's modal-level noise, or one of the paper's baselines.

    Args:
        kind: ``"none"`` (deterministic DDIM), ``"modal"`` (SIME), ``"action"`` (action-level
            Gaussian noise), ``"ddim"`` (DDIM η > 0, "Diffusion Randomness").
        noise_scale: σ of the modal noise (the default 0.01 in raw units is the released code's
            low-dim setting).
        schedule: γ's name for the modal noise (``annealed``, ``reversed``, ``constant``).
        action_std: std of the action-level noise, in env units.
        eta: DDIM η for ``kind="ddim"``.
        noise_units: ``"normalized"``: σ on the conditioning vector as it is (normalized
            observations in [−1, 1] for the low-dim encoder); ``"raw"`` (default): σ in raw
            observation units, as the authors' released code adds it (converted per dimension by
            :meth:`~sime.diffusion.DiffusionPolicy.raw_noise_scale`).
    """

    kind: ExplorationKind = "none"
    noise_scale: float = 0.01
    schedule: Literal["annealed", "reversed", "constant"] = "annealed"
    action_std: float = 0.05
    eta: float = 1.0
    noise_units: Literal["normalized", "raw"] = "raw"

    def __post_init__(self) -> None:
        if self.kind not in ("none", "modal", "action", "ddim"):
            raise ValueError(f"exploration kind must be none, modal, action or ddim, got {self.kind!r}")
        if self.noise_units not in ("normalized", "raw"):
            raise ValueError(f"noise_units must be 'normalized' or 'raw', got {self.noise_units!r}")
        if self.noise_scale < 0 or self.action_std < 0 or not 0 <= self.eta <= 1:
            raise ValueError(f"noise_scale and action_std must be >= 0 and eta in [0, 1], got {self}")

    def describe(self) -> dict[str, Any]:
        """The settings that matter for this kind (stored as episode provenance)."""
        fields = {"none": (), "modal": ("noise_scale", "noise_units", "schedule"), "action": ("action_std",), "ddim": ("eta",)}
        return {"kind": self.kind, **{f: getattr(self, f) for f in fields[self.kind]}}


@contextlib.contextmanager
def exploring(policy: DiffusionPolicy, exploration: Exploration, generator: Generator) -> Iterator[dict[str, float]]:
    """Set ``policy`` up for ``exploration`` and yield the sampling kwargs of :class:`PolicyAgent`."""
    if exploration.kind != "modal":
        yield {
            "eta": exploration.eta if exploration.kind == "ddim" else 0.0,
            "action_noise_std": exploration.action_std if exploration.kind == "action" else 0.0,
        }
        return
    denoiser = policy.model
    scale = exploration.noise_scale
    if exploration.noise_units == "raw":
        scale = policy.raw_noise_scale(scale)
    policy.model = ExplorationSampler(
        denoiser,
        noise_scale=scale,
        schedule=exploration.schedule,
        num_train_timesteps=policy.config.num_train_timesteps,
        generator=generator,
    )
    try:
        yield {"eta": 0.0, "action_noise_std": 0.0}
    finally:
        policy.model = denoiser


def state_seeds(seed: int, num_states: int) -> list[int]:
    """The reset seeds of initial states 0..num_states−1 for a collection seeded by ``seed``."""
    return np.random.default_rng(seed).integers(0, 2**31 - 1, size=num_states).tolist()


def make_vector_env(env_fn: EnvFactory, num_envs: int, attempts: int, asynchronous: bool = True) -> gym.vector.VectorEnv:
    """N workers, each ``MultiAttemptWrapper(env_fn(), attempts)``, with resets under our control."""
    fns = [lambda: MultiAttemptWrapper(env_fn(), attempts=attempts)] * num_envs
    kwargs = dict(autoreset_mode=gym.vector.AutoresetMode.DISABLED)
    if asynchronous:
        return gym.vector.AsyncVectorEnv(fns, **kwargs)
    return gym.vector.SyncVectorEnv(fns, **kwargs)


def collect(
    policy: DiffusionPolicy,
    env_fn: EnvFactory,
    num_states: int,
    attempts: int,
    exploration: Exploration = Exploration(),
    seed: int = 0,
    store: EpisodeStore | None = None,
    num_envs: int = 2,
    asynchronous: bool = True,
    metadata: dict[str, Any] | None = None,
    progress: bool = True,
    envs: gym.vector.VectorEnv | None = None,
    timing: dict[str, float] | None = None,
    desc: str = "rollouts",
    stop_state: Callable[[int, int], bool] | None = None,
) -> list[Episode]:
    """Roll ``policy`` out ``attempts`` times from each of ``num_states`` initial states.

    Initial states are fixed by ``seed`` (:func:`state_seeds`); episodes are tagged with
    ``initial_state_id``, ``attempt``, ``success`` and ``metadata`` plus the exploration
    settings and seed. States whose attempts are all in ``store`` are skipped, so calling
    again with the same store resumes a killed run. Returns the episodes of all states.
    ``envs`` reuses workers from :func:`make_vector_env` (with at least ``attempts``
    attempts) across calls, which saves their start-up (seconds per robosuite worker).
    ``timing``, if given, receives the seconds spent in the policy and in the envs; ``desc``
    labels the progress bar. ``stop_state(successes, attempts_played)`` returning True ends a
    state's attempts early (selection-aware early stopping,
    :func:`~sime.selection.cannot_be_selected`); such a state then has fewer episodes.
    """
    if num_states < 1 or attempts < 1 or num_envs < 1:
        raise ValueError(f"num_states, attempts and num_envs must be positive, got {num_states}, {attempts}, {num_envs}")
    seeds = state_seeds(seed, num_states)
    done = store.keys() if store is not None else set()
    provenance = dict(metadata or {}, exploration=exploration.describe(), collection_seed=seed)
    # What earlier runs stored; read now, before this run's episodes join the store.
    previous = [ep for ep in store.episodes() if ep.initial_state_id < num_states] if store is not None and done else []
    jobs = [s for s in range(num_states) if not _state_done(s, attempts, done, previous, stop_state)]
    finished: list[Episode] = []
    if jobs:
        owned = envs is None
        if owned:  # sized by the states, not the jobs left, so that a resumed run batches the same way
            envs = make_vector_env(env_fn, min(num_envs, num_states), attempts, asynchronous)
        generator = RowGenerators(envs.num_envs)
        threads = torch.get_num_threads()
        if isinstance(envs, gym.vector.AsyncVectorEnv):
            # Worker processes simulate meanwhile; torch's spinning intra-op threads would fight them.
            torch.set_num_threads(1)
        try:
            check_observation_space(policy.config, envs.single_observation_space)
            with exploring(policy, exploration, generator) as sampling:
                agent = PolicyAgent(policy, envs.num_envs, generator=generator, **sampling)
                runner = _BatchRunner(envs, agent, seed, seeds, attempts, provenance, store, done, stop_state)
                finished = runner.run(jobs, progress, desc)
                if timing is not None:
                    timing.update(policy_s=runner.policy_seconds, env_s=runner.env_seconds)
        finally:
            torch.set_num_threads(threads)
            if owned:
                envs.close()
    by_key = {ep.key: ep for ep in previous + finished}
    return [by_key[k] for k in sorted(by_key)]


class _BatchRunner:
    """Steps N workers together; worker i plays the jobs (initial states) s with s mod N = i, in order."""

    def __init__(self, envs, agent: PolicyAgent, seed: int, seeds, attempts, provenance, store, done, stop_state=None):
        self.envs, self.agent, self.seed, self.seeds, self.attempts = envs, agent, seed, seeds, attempts
        self.provenance, self.store, self.done, self.stop_state = provenance, store, done, stop_state
        n = envs.num_envs
        self.job = [-1] * n  # initial state each worker plays (−1: idle)
        self.attempt = [0] * n
        self.wins = [0] * n  # successes so far of the state each worker plays
        self.skipped = 0  # attempts that early stopping left out
        self.trace: list[list] = [[] for _ in range(n)]
        self.policy_seconds = self.env_seconds = 0.0

    def run(self, jobs: list[int], progress: bool, desc: str) -> list[Episode]:
        n = self.envs.num_envs
        queue = [[s for s in jobs if s % n == i] for i in range(n)]
        finished: list[Episode] = []
        bar = tqdm(total=len(jobs) * self.attempts, desc=desc, disable=not progress)
        obs = self._reset(np.ones(n, bool), queue)
        while any(j >= 0 for j in self.job):
            tick = time.perf_counter()
            actions = self.agent.act(obs)
            tock = time.perf_counter()
            next_obs, rewards, terminated, truncated, infos = self.envs.step(actions)
            self.policy_seconds += tock - tick
            self.env_seconds += time.perf_counter() - tock
            ended = np.logical_or(terminated, truncated)
            for i in range(n):
                if self.job[i] < 0:
                    continue
                self.trace[i].append((_slot(obs, i), actions[i], rewards[i], bool(infos["success"][i])))
                if ended[i]:
                    episode = self._finish(i)
                    finished.append(episode)
                    bar.total = len(jobs) * self.attempts - self.skipped
                    bar.update(1)
                    wins = sum(ep.success for ep in finished)
                    bar.set_postfix(
                        states=f"{len({e.initial_state_id for e in finished})}", success=f"{wins / len(finished):.2f}"
                    )
            obs = next_obs
            if ended.any():
                obs = self._merge(obs, self._reset(ended, queue), ended)
        bar.close()
        return finished

    def _finish(self, i: int) -> Episode:
        steps = self.trace[i]
        self.trace[i] = []
        keys = steps[0][0].keys()
        episode = Episode(
            observations={k: np.stack([s[0][k] for s in steps]) for k in keys},
            actions=np.stack([s[1] for s in steps]),
            rewards=np.array([s[2] for s in steps], np.float32),
            success=any(s[3] for s in steps),
            initial_state_id=self.job[i],
            attempt=self.attempt[i],
            metadata=dict(self.provenance),
        )
        if self.store is not None and episode.key not in self.done:
            self.store.append(episode)
            self.done.add(episode.key)
        self.attempt[i] += 1
        self.wins[i] += episode.success
        stop = self.stop_state is not None and self.stop_state(self.wins[i], self.attempt[i])
        if self.attempt[i] == self.attempts or stop:
            self.job[i] = -1  # this state is done; _reset hands out the next one
            self.skipped += self.attempts - self.attempt[i]
        return episode

    def _reset(self, mask: np.ndarray, queue: list[list[int]]):
        seeds: list[int | None] = [None] * self.envs.num_envs
        for i in np.flatnonzero(mask):
            if self.job[i] < 0 and queue[i]:
                self.job[i], self.attempt[i], self.wins[i] = queue[i].pop(0), 0, 0
                seeds[i] = self.seeds[self.job[i]]  # attempt 0: a new initial state
            if self.job[i] >= 0:
                self.agent.generator.seed(int(i), episode_seed(self.seed, self.job[i], self.attempt[i]))
            self.agent.reset(int(i))
        obs, infos = self.envs.reset(seed=seeds, options={"reset_mask": mask})
        for i in np.flatnonzero(mask):
            if self.job[i] >= 0 and infos["attempt"][i] != self.attempt[i]:
                raise RuntimeError(f"worker {i} is at attempt {infos['attempt'][i]}, expected {self.attempt[i]}")
        return obs

    @staticmethod
    def _merge(obs, fresh, mask):
        if isinstance(obs, dict):
            return {k: np.where(mask.reshape(-1, *[1] * (obs[k].ndim - 1)), fresh[k], obs[k]) for k in obs}
        return np.where(mask.reshape(-1, *[1] * (obs.ndim - 1)), fresh, obs)


def _state_done(state: int, attempts: int, done: set, previous: list[Episode], stop_state) -> bool:
    """Whether a state needs no more attempts: all are stored, or a stored prefix met ``stop_state``."""
    if all((state, a) in done for a in range(attempts)):
        return True
    if stop_state is None:
        return False
    outcomes = {ep.attempt: ep.success for ep in previous if ep.initial_state_id == state}
    wins = 0
    for played in range(1, attempts + 1):
        if played - 1 not in outcomes:
            return False
        wins += outcomes[played - 1]
        if stop_state(wins, played):
            return True
    return False


def _slot(obs: Any, i: int) -> dict[str, np.ndarray]:
    if isinstance(obs, dict):
        return {k: np.array(v[i]) for k, v in obs.items()}
    return {"obs": np.array(obs[i])}
