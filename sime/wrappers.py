"""Repeated attempts from the same initial state (paper, Method, "Inter-demo selection")."""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium.core import ActType, ObsType

ResetCallback = Callable[[int, int], None]


class NonRepeatableResetError(RuntimeError):
    """Raised when an environment does not return to a recorded initial state."""


class MultiAttemptWrapper(gym.Wrapper[ObsType, ActType, ObsType, ActType], gym.utils.RecordConstructorArgs):
    """Reset an environment ``attempts`` times from each initial state before drawing the next.

    Resets 0..N−1 share one initial state, reset N draws a new one, and so on; ``info``
    carries ``initial_state_id``, ``attempt`` and ``initial_state_seed``. ``reset(seed=s)``
    starts a reproducible sequence of initial states (the seed of each state is drawn from
    ``s``), so evaluation states are fixed by a seed.

    A state is restored through the env's own state API when the unwrapped env has one —
    ``get_state()`` returning any picklable object and ``reset_to(state) -> (obs, info)`` —
    and otherwise by resetting with the state's seed again. After every restore the first
    observation is compared with the recorded one and :class:`NonRepeatableResetError`
    is raised when they differ. For scenes only a person can reset (a real robot), pass
    ``reset_callback(initial_state_id, attempt)``: it is called before each repeated reset
    and trusted.

    To spread one state's attempts over several envs (each its own process), set
    ``next_attempt = a`` before ``reset(seed=s)``: that reset plays attempt ``a`` of the first
    state drawn from ``s``, drawing it and then restoring it when this env has not played
    that state, exactly as a repeated reset restores it; later plain resets go on from there.
    Vector envs set it per worker with ``set_attr("next_attempt", [...])``.

    Observation wrappers belong outside this wrapper: the state API returns the unwrapped
    env's observation.

    Args:
        env: the environment; repeatable through ``get_state``/``reset_to`` or its reset seed.
        attempts: resets per initial state (the paper's 5 attempts).
        reset_callback: ``f(initial_state_id, attempt)`` that puts a real scene back; trusted
            without the observation check.
        obs_atol: largest difference between a restored and the recorded first observation
            that still counts as the same state.

    Raises:
        NonRepeatableResetError: on a repeated reset that does not return to the state.

    Example:
        >>> import gymnasium as gym
        >>> env = MultiAttemptWrapper(gym.make("CartPole-v1"), attempts=3)
        >>> firsts = [env.reset(seed=0 if i == 0 else None) for i in range(4)]
        >>> [(info["initial_state_id"], info["attempt"]) for _, info in firsts]
        [(0, 0), (0, 1), (0, 2), (1, 0)]
        >>> bool((firsts[0][0] == firsts[2][0]).all()), bool((firsts[0][0] == firsts[3][0]).all())
        (True, False)
        >>> other = MultiAttemptWrapper(gym.make("CartPole-v1"), attempts=3)
        >>> other.next_attempt = 2
        >>> obs, info = other.reset(seed=0)
        >>> info["attempt"], bool((obs == firsts[0][0]).all())
        (2, True)
    """

    def __init__(
        self,
        env: gym.Env[ObsType, ActType],
        attempts: int = 5,
        reset_callback: ResetCallback | None = None,
        obs_atol: float = 0.0,
    ):
        gym.utils.RecordConstructorArgs.__init__(self, attempts=attempts, reset_callback=reset_callback, obs_atol=obs_atol)
        gym.Wrapper.__init__(self, env)
        if not isinstance(attempts, (int, np.integer)) or isinstance(attempts, bool) or attempts < 1:
            raise ValueError(f"attempts must be a positive int, got {attempts!r}")
        if obs_atol < 0:
            raise ValueError(f"obs_atol must be non-negative, got {obs_atol!r}")
        if reset_callback is not None and not callable(reset_callback):
            raise TypeError(f"reset_callback must be callable, got {type(reset_callback).__name__}")
        self.attempts = int(attempts)
        self.reset_callback = reset_callback
        self.obs_atol = float(obs_atol)
        self.uses_state_api = _has_state_api(env.unwrapped)
        if self.uses_state_api and reset_callback is None:
            _reject_observation_wrappers(env)
        self.next_attempt: int | None = None
        self._rng = np.random.default_rng()
        self._sequence_seed: int | None = None
        self._resets = 0
        self._state_id = -1
        self._state_seed: int | None = None
        self._state: Any = None
        self._first_obs: Any = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[ObsType, dict[str, Any]]:
        target, self.next_attempt = self.next_attempt, None
        if target is not None:
            self._seek(seed, target, options)
        elif seed is not None:
            self._start_sequence(seed)
        attempt = self._resets % self.attempts
        self._resets += 1
        if attempt == 0:
            obs, info = self._draw_new_state(options)
        else:
            obs, info = self._restore(attempt, options)
        info = dict(info, initial_state_id=self._state_id, attempt=attempt, initial_state_seed=self._state_seed)
        return obs, info

    def _start_sequence(self, seed: int) -> None:
        self._rng = np.random.default_rng(seed)
        self._sequence_seed = seed
        self._resets = 0
        self._state_id = -1

    def _seek(self, seed: int | None, attempt: int, options: dict[str, Any] | None) -> None:
        """Make the coming reset attempt ``attempt`` of the first state of sequence ``seed``."""
        if seed is None:
            raise ValueError("next_attempt needs reset(seed=...): the seed names the initial state")
        if not 0 <= attempt < self.attempts:
            raise ValueError(f"next_attempt must be in [0, {self.attempts}), got {attempt!r}")
        holds_state = self._sequence_seed == seed and self._state_id == 0
        if attempt > 0 and not holds_state:
            self._start_sequence(seed)
            self._resets = 1
            self._draw_new_state(options)  # record the state here, then restore it as attempt ``attempt``
        elif attempt == 0:
            self._start_sequence(seed)
        self._resets = attempt

    def _draw_new_state(self, options: dict[str, Any] | None) -> tuple[Any, dict[str, Any]]:
        self._state_id += 1
        self._state_seed = int(self._rng.integers(2**31 - 1))
        obs, info = self.env.reset(seed=self._state_seed, options=options)
        self._state = self.env.unwrapped.get_state() if self.uses_state_api else None
        self._first_obs = copy.deepcopy(obs)
        return obs, info

    def _restore(self, attempt: int, options: dict[str, Any] | None) -> tuple[Any, dict[str, Any]]:
        if self.reset_callback is not None:
            self.reset_callback(self._state_id, attempt)
            return self.env.reset(options=options)
        # The reset goes through the whole chain so that wrappers (TimeLimit, ...) start over.
        obs, info = self.env.reset(seed=self._state_seed, options=options)
        if self.uses_state_api:
            obs, info = self.env.unwrapped.reset_to(copy.deepcopy(self._state))
        gap = max_abs_difference(obs, self._first_obs)
        if gap > self.obs_atol:
            name = self.env.spec.id if self.env.spec is not None else type(self.env.unwrapped).__name__
            how = "its get_state()/reset_to() API" if self.uses_state_api else "a repeated reset seed"
            raise NonRepeatableResetError(
                f"{name} did not return to initial state {self._state_id} through {how}: the first "
                f"observation differs from the recorded one by up to {gap:.3g} (obs_atol={self.obs_atol}). "
                "Give the env get_state()/reset_to(), make its reset depend only on the seed, or pass reset_callback."
            )
        return obs, info

    def step(self, action: ActType) -> tuple[ObsType, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = dict(info, initial_state_id=self._state_id, attempt=(self._resets - 1) % self.attempts)
        return obs, reward, terminated, truncated, info


def _has_state_api(env: gym.Env) -> bool:
    return callable(getattr(env, "get_state", None)) and callable(getattr(env, "reset_to", None))


def _reject_observation_wrappers(env: gym.Env) -> None:
    layer = env
    while isinstance(layer, gym.Wrapper):
        if isinstance(layer, gym.ObservationWrapper):
            raise ValueError(
                f"MultiAttemptWrapper restores through {type(env.unwrapped).__name__}.reset_to(), which bypasses "
                f"{type(layer).__name__}; apply observation wrappers outside MultiAttemptWrapper"
            )
        layer = layer.env


def max_abs_difference(a: Any, b: Any) -> float:
    """The largest absolute difference between two observations (arrays, dicts or sequences of
    them); infinite where their structure or shapes differ."""
    if isinstance(a, dict):
        if not isinstance(b, dict) or a.keys() != b.keys():
            return float("inf")
        return max((max_abs_difference(a[k], b[k]) for k in a), default=0.0)
    if isinstance(a, (tuple, list)):
        if not isinstance(b, (tuple, list)) or len(a) != len(b):
            return float("inf")
        return max((max_abs_difference(x, y) for x, y in zip(a, b)), default=0.0)
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if x.shape != y.shape:
        return float("inf")
    if x.size == 0:
        return 0.0
    # Matching NaNs count as equal; a NaN against a number counts as an infinite gap.
    diff = np.abs(np.where(np.isnan(x) & np.isnan(y), 0.0, x - y))
    return float(np.nan_to_num(diff.max(), nan=np.inf))
