"""Rollouts on Ray actors (real Ray, real Meta-World): the same episodes as the local workers,
and an actor killed in the middle of an episode costs nothing but the replay."""

import time
from functools import partial

import numpy as np
import pytest

ray = pytest.importorskip("ray")
pytest.importorskip("metaworld")

from sime.envs import make_env  # noqa: E402
from sime.ray_backend import RayVectorEnv  # noqa: E402
from sime.rollout import Exploration, collect  # noqa: E402
from sime.storage import EpisodeStore  # noqa: E402

ENV = partial(make_env, "reach-v3", max_episode_steps=24)


@pytest.fixture(scope="module")
def policy(reach_policy):
    return reach_policy


@pytest.fixture(scope="module", autouse=True)
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def ray_envs():
    envs = RayVectorEnv(ENV, num_envs=2, attempts=2)  # actors start slowly: both tests share them
    yield envs
    envs.close()


@pytest.fixture(scope="module")
def run(policy):
    return partial(collect, policy, ENV, 3, 2, Exploration("ddim"), 7, num_envs=2, progress=False)


@pytest.fixture(scope="module")
def reference(run):
    return run()  # local worker processes


def wait_until_dead(actor, timeout_s=60.0):
    """ray.kill is asynchronous: calls made just after it may still be served."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            ray.get(actor.pid.remote(), timeout=10)
        except ray.exceptions.RayActorError:
            return
        time.sleep(0.1)
    raise AssertionError(f"the actor still answers {timeout_s} s after ray.kill")


def same(a, b):
    assert [e.key for e in a] == [e.key for e in b]
    for x, y in zip(a, b):
        assert np.array_equal(x.actions, y.actions) and np.array_equal(x.observations["obs"], y.observations["obs"])


def test_ray_actors_play_the_episodes_local_workers_play(run, reference, ray_envs):
    same(run(envs=ray_envs), reference)


def test_an_actor_killed_mid_episode_is_replaced_and_its_episode_replayed(run, reference, ray_envs, tmp_path, monkeypatch):
    step, steps = ray_envs.step, []

    def step_then_lose_row_1(actions):
        steps.append(1)
        if len(steps) == 30:  # step 6 of row 1's second episode: kill its actor, as a lost node would
            victim = ray_envs.actors[1]
            ray.kill(victim)
            wait_until_dead(victim)
        return step(actions)

    monkeypatch.setattr(ray_envs, "step", step_then_lose_row_1)
    store = EpisodeStore(tmp_path / "eps.hdf5")
    restarts = list(ray_envs.restarts)
    same(run(store=store, envs=ray_envs), reference)
    assert [b - a for a, b in zip(restarts, ray_envs.restarts)] == [0, 1]
    assert sorted(store.keys()) == [(s, a) for s in range(3) for a in range(2)]  # each stored once
