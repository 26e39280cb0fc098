"""Batched multi-attempt rollouts of a chunk policy, with the paper's exploration settings.

Each worker process holds one env inside a :class:`~sime.MultiAttemptWrapper`; the policy is
called once per action chunk for all N workers. A job is one (initial state, attempt), and a
state's attempts are spread over the workers (the wrapper restores the state from its seed
on any worker), so the last states do not leave most workers idle. Finished
episodes go to an :class:`~sime.storage.EpisodeStore` as they end, so a killed collection
resumes where it stopped, and reproducibly: an episode depends only on its (state, attempt),
never on the worker or batch row that played it, because every row's noise is seeded from
(seed, state, attempt) (:mod:`sime.rng`); a resumed run's episodes equal an uninterrupted
run's bit for bit. That needs the env's ``reset(seed=s)`` to be a function of ``s`` alone in
every process; a state whose attempts start from different observations raises
:class:`~sime.wrappers.NonRepeatableResetError`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from collections.abc import Callable, Iterator, Sequence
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
from sime.wrappers import MultiAttemptWrapper, NonRepeatableResetError, max_abs_difference

EnvFactory = Callable[[], gym.Env]
ExplorationKind = Literal["none", "modal", "action", "ddim"]
Backend = Literal["local", "ray"]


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


def worker_start_method(renders: bool) -> str | None:
    """The local workers' start method: ``"spawn"`` for envs that render (a worker forked after
    this process made an EGL context hangs making its own), else the platform's default."""
    return "spawn" if renders else None


def make_vector_env(
    env_fn: EnvFactory,
    num_envs: int,
    attempts: int,
    asynchronous: bool = True,
    backend: Backend = "local",
    address: str | None = None,
    context: str | None = None,
) -> gym.vector.VectorEnv:
    """N workers, each ``MultiAttemptWrapper(env_fn(), attempts)``, with resets under our control:
    local processes (``asynchronous``) or this process, or Ray actors on the cluster at
    ``address`` (:mod:`sime.ray_backend`; None starts Ray on this machine).

    ``context`` is the local processes' start method (:func:`worker_start_method`)."""
    if backend == "ray":
        from sime.ray_backend import RayVectorEnv

        return RayVectorEnv(env_fn, num_envs, attempts, address)
    if backend != "local":
        raise ValueError(f"backend must be 'local' or 'ray', got {backend!r}")
    fns = [lambda: MultiAttemptWrapper(env_fn(), attempts=attempts)] * num_envs
    kwargs = dict(autoreset_mode=gym.vector.AutoresetMode.DISABLED)
    if asynchronous:
        return gym.vector.AsyncVectorEnv(fns, context=context, **kwargs)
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
    envs: gym.vector.VectorEnv | Callable[[], gym.vector.VectorEnv] | None = None,
    timing: dict[str, float] | None = None,
    desc: str = "rollouts",
    stop_state: Callable[[int, int], bool] | None = None,
    backend: Backend = "local",
    address: str | None = None,
) -> list[Episode]:
    """Roll ``policy`` out ``attempts`` times from each of ``num_states`` initial states.

    Initial states are fixed by ``seed`` (:func:`state_seeds`); episodes are tagged with
    ``initial_state_id``, ``attempt``, ``success`` and ``metadata`` plus the exploration
    settings and seed. States whose attempts are all in ``store`` are skipped, so calling
    again with the same store resumes a killed run. Returns the episodes of all states.
    ``envs`` reuses workers from :func:`make_vector_env` (with at least ``attempts``
    attempts) across calls, which saves their start-up (seconds per robosuite worker); a
    function returning them is called only where states are left to play, so resuming a
    finished collection starts no worker.
    ``timing``, if given, receives the seconds spent in the policy and in the envs; ``desc``
    labels the progress bar. ``stop_state(successes, attempts_played)`` returning True ends a
    state's attempts early (selection-aware early stopping,
    :func:`~sime.selection.cannot_be_selected`); such a state then has fewer episodes.
    ``backend="ray"`` plays on Ray actors (:mod:`sime.ray_backend`) of the cluster at ``address``.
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
            context = worker_start_method(bool(policy.config.image_keys))
            envs = make_vector_env(env_fn, min(num_envs, num_states), attempts, asynchronous, backend, address, context)
        elif callable(envs):
            envs = envs()
        generator = RowGenerators(envs.num_envs)
        threads = torch.get_num_threads()
        if not isinstance(envs, gym.vector.SyncVectorEnv):
            # Worker processes simulate meanwhile; torch's spinning intra-op threads would fight them.
            torch.set_num_threads(1)
        try:
            check_observation_space(policy.config, envs.single_observation_space)
            with exploring(policy, exploration, generator) as sampling:
                agent = PolicyAgent(policy, envs.num_envs, generator=generator, **sampling)
                runner = _BatchRunner(envs, agent, seed, seeds, attempts, provenance, store, done, stop_state, previous)
                finished = runner.run(jobs, progress, desc)
                if timing is not None:
                    timing.update(
                        policy_s=runner.policy_seconds,
                        env_s=runner.env_seconds,
                        idle_row_share=1 - runner.busy_row_steps / max(1, runner.row_steps),
                    )
        finally:
            torch.set_num_threads(threads)
            if owned:
                envs.close()
    by_key = {ep.key: ep for ep in previous + finished}
    return [by_key[k] for k in sorted(by_key)]


class _BatchRunner:
    """Steps N workers together; job (state s, attempt a) is played by worker (s·A + a) mod N.

    Spreading a state's A attempts over workers keeps the tail short: a worker's unit of work
    is one episode, not a state's A episodes of correlated length. The assignment is fixed so
    that a resumed run plays every episode in the same batch row as an uninterrupted one
    (a row's arithmetic can depend on its position in the batch). With ``stop_state``, a
    state's episodes are released in attempt order, so early stopping sees the same prefix
    however the attempts interleave; attempts past the stopping point are dropped.
    """

    def __init__(self, envs, agent: PolicyAgent, seed: int, seeds, attempts, provenance, store, done, stop_state, previous):
        self.envs, self.agent, self.seed, self.seeds, self.attempts = envs, agent, seed, seeds, attempts
        self.provenance, self.store, self.done, self.stop_state = provenance, store, done, stop_state
        n = envs.num_envs
        self.job: list[tuple[int, int] | None] = [None] * n
        self.trace: list[list] = [[] for _ in range(n)]
        self.outcomes: dict[int, dict[int, bool]] = {}  # per state: attempt -> success, stored or finished
        self.held: dict[int, dict[int, Episode]] = {}  # finished, waiting for the attempts before them
        self.stopped: set[int] = set()  # states early stopping has ended
        self.first_obs: dict[int, dict[str, np.ndarray]] = {}  # per state: the first observation any attempt saw
        for ep in previous:
            self.outcomes.setdefault(ep.initial_state_id, {})[ep.attempt] = ep.success
            self.first_obs.setdefault(ep.initial_state_id, {k: v[0] for k, v in ep.observations.items()})
        self.skipped = 0
        self.busy_row_steps = self.row_steps = 0
        self.policy_seconds = self.env_seconds = 0.0

    def run(self, jobs: list[int], progress: bool, desc: str) -> list[Episode]:
        n = self.envs.num_envs
        todo = [(s, a) for s in jobs for a in range(self.attempts) if a not in self.outcomes.get(s, {})]
        self.queues = [[(s, a) for s, a in todo if (s * self.attempts + a) % n == i] for i in range(n)]
        total = len(todo)
        finished: list[Episode] = []
        bar = tqdm(total=total, desc=desc, disable=not progress)
        obs = self._reset(np.ones(self.envs.num_envs, bool))
        while any(j is not None for j in self.job):
            tick = time.perf_counter()
            actions = self.agent.act(obs)
            tock = time.perf_counter()
            next_obs, rewards, terminated, truncated, infos = self.envs.step(actions)
            self.policy_seconds += tock - tick
            self.env_seconds += time.perf_counter() - tock
            busy = [i for i, j in enumerate(self.job) if j is not None]
            self.busy_row_steps += len(busy)
            self.row_steps += self.envs.num_envs
            ended = np.logical_or(terminated, truncated)
            lost = infos.get("worker_lost", np.zeros(len(ended), bool))  # a Ray actor died (sime.ray_backend)
            for i in busy:
                if lost[i]:  # replay the whole episode, in this row, on the actor that replaced it
                    self.queues[i].insert(0, self.job[i])
                    self.job[i], self.trace[i] = None, []
                    continue
                self.trace[i].append((_slot(obs, i), actions[i], rewards[i], bool(infos["success"][i])))
                if ended[i]:
                    finished += self._finish(i)
                    bar.total = total - self.skipped
                    bar.update(1)
                    wins = sum(ep.success for ep in finished)
                    bar.set_postfix(
                        states=f"{len({e.initial_state_id for e in finished})}", success=f"{wins / max(1, len(finished)):.2f}"
                    )
            obs = next_obs
            if ended.any():
                obs = self._merge(obs, self._reset(ended), ended)
        bar.close()
        return finished

    def _finish(self, i: int) -> list[Episode]:
        """Close worker i's episode; return the episodes this releases (stored, in attempt order)."""
        steps, (state, attempt) = self.trace[i], self.job[i]
        self.trace[i], self.job[i] = [], None
        keys = steps[0][0].keys()
        episode = Episode(
            observations={k: np.stack([s[0][k] for s in steps]) for k in keys},
            actions=np.stack([s[1] for s in steps]),
            rewards=np.array([s[2] for s in steps], np.float32),
            success=any(s[3] for s in steps),
            initial_state_id=state,
            attempt=attempt,
            metadata=dict(self.provenance),
        )
        if self.stop_state is None:
            return self._release([episode])
        if state in self.stopped:
            return []  # begun before early stopping ended its state
        self.outcomes.setdefault(state, {})[attempt] = episode.success
        self.held.setdefault(state, {})[attempt] = episode
        keep = _stop_point(self.outcomes[state], self.attempts, self.stop_state)
        if keep is not None:
            self.stopped.add(state)
        ready = [a for a in sorted(self.held[state]) if a < (keep if keep is not None else self._first_missing(state))]
        released = self._release([self.held[state].pop(a) for a in ready])
        if keep is not None:
            self.held.pop(state)
        return released

    def _release(self, episodes: list[Episode]) -> list[Episode]:
        for episode in episodes:
            if self.store is not None and episode.key not in self.done:
                self.store.append(episode)
                self.done.add(episode.key)
        return episodes

    def _first_missing(self, state: int) -> int:
        known = self.outcomes.get(state, {})
        return next(a for a in range(self.attempts + 1) if a not in known)

    def _next_job(self, i: int) -> tuple[int, int] | None:
        while self.queues[i]:
            state, attempt = self.queues[i].pop(0)
            if state not in self.stopped:
                return state, attempt
            self.skipped += 1  # early stopping ended its state meanwhile
        return None

    def _reset(self, mask: np.ndarray):
        n = self.envs.num_envs
        seeds: list[int | None] = [None] * n
        attempts: list[int | None] = [None] * n
        for i in np.flatnonzero(mask):
            self.job[i] = self._next_job(int(i))
            if self.job[i] is not None:
                state, attempt = self.job[i]
                seeds[i], attempts[i] = self.seeds[state], attempt
                self.agent.generator.seed(int(i), episode_seed(self.seed, state, attempt))
            self.agent.reset(int(i))
        self.envs.set_attr("next_attempt", attempts)
        obs, infos = self.envs.reset(seed=seeds, options={"reset_mask": mask})
        for i in np.flatnonzero(mask):
            if self.job[i] is None:
                continue
            if infos["attempt"][i] != self.job[i][1]:
                raise RuntimeError(f"worker {i} is at attempt {infos['attempt'][i]}, expected {self.job[i][1]}")
            self._check_same_state(self.job[i], _slot(obs, int(i)))
        return obs

    def _check_same_state(self, job: tuple[int, int], first: dict[str, np.ndarray]) -> None:
        # Each worker checks its own restores (MultiAttemptWrapper); only here do the
        # attempts of one state meet across workers, and across a resumed run's processes.
        state, attempt = job
        recorded = self.first_obs.setdefault(state, first)
        gap = max_abs_difference(recorded, first)
        if gap > 0:
            raise NonRepeatableResetError(
                f"attempt {attempt} of initial state {state} (reset seed {self.seeds[state]}) starts from another "
                f"observation than an earlier attempt of it, up to {gap:.3g} apart: its attempts ran in other "
                "processes, so the env's reset(seed=...) depends on more than the seed there (e.g. a model "
                "drawn unseeded at construction). Seed what the env draws when it is built."
            )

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
    return _stop_point(outcomes, attempts, stop_state) is not None


def early_stopped(episodes: Sequence[Episode], attempts: int, stop_state: Callable[[int, int], bool]) -> list[Episode]:
    """The episodes a collection with ``stop_state`` would have kept of a full one: per state,
    its attempts in order up to the point where ``stop_state`` ended it."""
    outcomes: dict[int, dict[int, bool]] = {}
    for ep in episodes:
        outcomes.setdefault(ep.initial_state_id, {})[ep.attempt] = ep.success
    keep = {state: _stop_point(o, attempts, stop_state) or attempts for state, o in outcomes.items()}
    return [ep for ep in episodes if ep.attempt < keep[ep.initial_state_id]]


def _stop_point(outcomes: dict[int, bool], attempts: int, stop_state) -> int | None:
    """How many attempts early stopping keeps, once the known prefix of ``outcomes``
    (attempt -> success) meets ``stop_state``; None while it has not."""
    wins = 0
    for played in range(1, attempts + 1):
        if played - 1 not in outcomes:
            return None
        wins += outcomes[played - 1]
        if stop_state(wins, played):
            return played
    return None


def _slot(obs: Any, i: int) -> dict[str, np.ndarray]:
    if isinstance(obs, dict):
        return {k: np.array(v[i]) for k, v in obs.items()}
    return {"obs": np.array(obs[i])}
