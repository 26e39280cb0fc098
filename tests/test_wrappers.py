import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.classic_control.cartpole import CartPoleEnv
from hypothesis import given, settings
from hypothesis import strategies as st

from sime import MultiAttemptWrapper, NonRepeatableResetError


class StatefulCartPole(CartPoleEnv):
    """CartPole with the get_state/reset_to protocol; reset ignores the seed's repeat."""

    def __init__(self, broken=False):
        super().__init__()
        self.broken = broken
        self.restores = 0

    def get_state(self):
        return np.array(self.state, copy=True)

    def reset_to(self, state):
        self.restores += 1
        self.state = state + (1e-3 if self.broken else 0.0)
        self.steps_beyond_terminated = None
        return np.array(self.state, dtype=np.float32), {}


class GlobalRandomCartPole(CartPoleEnv):
    """A CartPole whose reset ignores its seed (draws from a global generator)."""

    rng = np.random.default_rng(123)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=int(self.rng.integers(1 << 30)))
        return np.array(self.state, dtype=np.float32), {}


def collect_first_obs(env, resets, seed=0):
    out = []
    for i in range(resets):
        obs, info = env.reset(seed=seed if i == 0 else None)
        out.append((obs, info))
    return out


@pytest.mark.parametrize("attempts", [1, 3, 5])
def test_groups_share_an_initial_state(attempts):
    env = MultiAttemptWrapper(gym.make("CartPole-v1"), attempts=attempts)
    firsts = collect_first_obs(env, 3 * attempts)
    ids = [info["initial_state_id"] for _, info in firsts]
    tries = [info["attempt"] for _, info in firsts]
    assert ids == [i // attempts for i in range(3 * attempts)]
    assert tries == [i % attempts for i in range(3 * attempts)]
    groups = [np.stack([obs for obs, info in firsts if info["initial_state_id"] == g]) for g in range(3)]
    for group in groups:
        assert (group == group[0]).all()
    assert not np.array_equal(groups[0][0], groups[1][0])
    assert not np.array_equal(groups[1][0], groups[2][0])


def test_seed_fixes_the_sequence_and_steps_are_tagged():
    a = collect_first_obs(MultiAttemptWrapper(gym.make("CartPole-v1"), attempts=2), 6, seed=7)
    b = collect_first_obs(MultiAttemptWrapper(gym.make("CartPole-v1"), attempts=2), 6, seed=7)
    c = collect_first_obs(MultiAttemptWrapper(gym.make("CartPole-v1"), attempts=2), 6, seed=8)
    assert all(np.array_equal(x, y) for (x, _), (y, _) in zip(a, b))
    assert not np.array_equal(a[0][0], c[0][0])
    env = MultiAttemptWrapper(gym.make("CartPole-v1"), attempts=2)
    env.reset(seed=0)
    env.reset()
    *_, info = env.step(0)
    assert (info["initial_state_id"], info["attempt"]) == (0, 1)


def test_replayed_actions_repeat_the_rollout():
    env = MultiAttemptWrapper(gym.make("CartPole-v1"), attempts=2)
    trajectories = []
    for i in range(2):
        obs, _ = env.reset(seed=3 if i == 0 else None)
        steps = [obs]
        for t in range(20):
            obs, *_ = env.step(t % 2)
            steps.append(obs)
        trajectories.append(np.stack(steps))
    assert np.array_equal(*trajectories)


def test_state_api_is_used_and_checked():
    inner = StatefulCartPole()
    env = MultiAttemptWrapper(gym.wrappers.TimeLimit(inner, 50), attempts=3)
    assert env.uses_state_api
    firsts = collect_first_obs(env, 3)
    assert inner.restores == 2
    assert all(np.array_equal(firsts[0][0], obs) for obs, _ in firsts)
    broken = MultiAttemptWrapper(StatefulCartPole(broken=True), attempts=2)
    broken.reset(seed=0)
    with pytest.raises(NonRepeatableResetError, match="get_state\\(\\)/reset_to\\(\\)"):
        broken.reset()


def test_env_that_cannot_repeat_raises():
    env = MultiAttemptWrapper(GlobalRandomCartPole(), attempts=2)
    env.reset(seed=0)
    with pytest.raises(NonRepeatableResetError, match="GlobalRandomCartPole did not return to initial state 0"):
        env.reset()


def test_reset_callback_is_called_and_trusted():
    calls = []
    env = MultiAttemptWrapper(GlobalRandomCartPole(), attempts=3, reset_callback=lambda s, a: calls.append((s, a)))
    collect_first_obs(env, 6)
    assert calls == [(0, 1), (0, 2), (1, 1), (1, 2)]


def test_bad_arguments_and_observation_wrappers():
    for bad in (0, -2, 1.5, True):
        with pytest.raises(ValueError, match="attempts"):
            MultiAttemptWrapper(gym.make("CartPole-v1"), attempts=bad)
    with pytest.raises(ValueError, match="TransformObservation"):
        MultiAttemptWrapper(gym.wrappers.TransformObservation(StatefulCartPole(), lambda o: o * 2, None), attempts=2)
    with pytest.raises(TypeError, match="reset_callback"):
        MultiAttemptWrapper(gym.make("CartPole-v1"), reset_callback=3)


@settings(max_examples=25, deadline=None)
@given(attempts=st.integers(1, 5), seed=st.integers(0, 2**31 - 1), data=st.data())
def test_next_attempt_on_a_fresh_env_plays_the_attempt_an_env_in_turn_plays(attempts, seed, data):
    in_turn = MultiAttemptWrapper(StatefulCartPole(), attempts=attempts)
    played = collect_first_obs(in_turn, attempts, seed)
    target = data.draw(st.integers(0, attempts - 1))
    other = MultiAttemptWrapper(StatefulCartPole(), attempts=attempts)
    other.reset(seed=seed + 1)  # holding another state must not matter
    other.next_attempt = target
    obs, info = other.reset(seed=seed)
    assert np.array_equal(obs, played[target][0]) and info["attempt"] == target
    assert other.unwrapped.restores == (1 if target else 0)
    if target + 1 < attempts:  # plain resets go on from the sought attempt
        obs, info = other.reset()
        assert info["attempt"] == target + 1 and np.array_equal(obs, played[target + 1][0])


def test_next_attempt_needs_a_seed_and_an_attempt_in_range():
    env = MultiAttemptWrapper(StatefulCartPole(), attempts=3)
    env.next_attempt = 1
    with pytest.raises(ValueError, match="seed"):
        env.reset()
    env.next_attempt = 3
    with pytest.raises(ValueError, match=r"\[0, 3\), got 3"):
        env.reset(seed=0)
