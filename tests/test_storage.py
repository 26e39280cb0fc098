import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from strategies import episodes, unique_keyed

from sime import Episode
from sime.storage import EpisodeStore, mask_names, read_env_args, read_hdf5, write_hdf5


def assert_same(a: Episode, b: Episode):
    assert a.observations.keys() == b.observations.keys()
    for key in a.observations:
        np.testing.assert_array_equal(a.observations[key], b.observations[key])
    np.testing.assert_array_equal(a.actions, b.actions)
    np.testing.assert_array_equal(a.rewards, b.rewards)
    for name in ("states", "weights", "mask"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None)
        if x is not None:
            np.testing.assert_array_equal(x, y)
    assert (a.success, a.initial_state_id, a.attempt, a.metadata) == (b.success, b.initial_state_id, b.attempt, b.metadata)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(episodes(), min_size=1, max_size=5), st.data())
def test_round_trip(tmp_path, eps, data):
    path = tmp_path / "eps.hdf5"
    mask = data.draw(st.lists(st.integers(0, len(eps) - 1), unique=True))
    write_hdf5(path, eps, env_args={"env_name": "Lift"}, masks={"kept": mask})
    back = read_hdf5(path)
    assert len(back) == len(eps)
    for a, b in zip(eps, back):
        assert_same(a, b)
    assert [ep.initial_state_id for ep in read_hdf5(path, filter_key="kept")] == [eps[i].initial_state_id for i in sorted(mask)]
    assert read_env_args(path) == {"env_name": "Lift"}
    assert mask_names(path) == ["kept"]


def test_reads_the_published_robomimic_layout(tmp_path):
    path = tmp_path / "robomimic.hdf5"
    rng = np.random.default_rng(0)
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps({"env_name": "PickPlaceCan", "env_version": "1.4.1", "type": 1, "env_kwargs": {}})
        for i, n in enumerate([5, 7, 6, 4, 8, 5, 5, 5, 5, 5, 9]):
            g = data.create_group(f"demo_{i}")
            g.attrs["num_samples"] = n
            g.attrs["model_file"] = f"<mujoco model='{i}'/>"
            for key, dim in (("robot0_eef_pos", 3), ("robot0_eef_quat", 4), ("robot0_gripper_qpos", 2), ("object", 14)):
                g.create_dataset(f"obs/{key}", data=rng.normal(size=(n, dim)))
                g.create_dataset(f"next_obs/{key}", data=rng.normal(size=(n, dim)))
            g.create_dataset("actions", data=rng.uniform(-1, 1, (n, 7)))
            g.create_dataset("states", data=rng.normal(size=(n, 71)))
            rewards = np.zeros(n)
            rewards[-1] = 1
            g.create_dataset("rewards", data=rewards)
            g.create_dataset("dones", data=rewards.astype(np.int64))
        data.attrs["total"] = 64
        f.create_dataset("mask/train", data=np.array([b"demo_0", b"demo_2", b"demo_10"]))
    eps = read_hdf5(path)
    assert [len(ep) for ep in eps][:3] == [5, 7, 6] and len(eps[10]) == 9  # numeric, not string, order
    assert eps[0].obs_array(["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"]).shape == (5, 23)
    assert all(ep.success for ep in eps) and eps[1].metadata["model_file"] == "<mujoco model='1'/>"
    assert [len(ep) for ep in read_hdf5(path, filter_key="train")] == [5, 6, 9]
    assert len(read_hdf5(path, limit=3)) == 3
    assert read_env_args(path)["env_name"] == "PickPlaceCan"


def test_bad_files_raise_clear_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="no episode file"):
        read_hdf5(tmp_path / "missing.hdf5")
    (tmp_path / "junk.hdf5").write_bytes(b"not hdf5 at all")
    with pytest.raises(ValueError, match="not a readable HDF5 file"):
        read_hdf5(tmp_path / "junk.hdf5")
    with h5py.File(tmp_path / "empty.hdf5", "w") as f:
        f.create_group("other")
    with pytest.raises(ValueError, match="no 'data' group"):
        read_hdf5(tmp_path / "empty.hdf5")
    with h5py.File(tmp_path / "ragged.hdf5", "w") as f:
        f.create_dataset("data/demo_0/obs/object", data=np.zeros((5, 3)))
        f.create_dataset("data/demo_0/actions", data=np.zeros((4, 7)))
    with pytest.raises(ValueError, match="demo_0.*'object' has 5 steps but actions have 4"):
        read_hdf5(tmp_path / "ragged.hdf5")
    write_hdf5(tmp_path / "ok.hdf5", [Episode({"o": np.zeros((2, 1))}, np.zeros((2, 1)))], masks={"a": [0]})
    with pytest.raises(KeyError, match="no mask 'b'; available: \\['a'\\]"):
        read_hdf5(tmp_path / "ok.hdf5", filter_key="b")
    with pytest.raises(IndexError, match="outside"):
        write_hdf5(tmp_path / "bad.hdf5", [Episode({"o": np.zeros((2, 1))}, np.zeros((2, 1)))], masks={"a": [3]})


def test_store_consolidates_and_refuses_duplicates(tmp_path):
    eps = unique_keyed([Episode({"o": np.full((3, 1), i)}, np.zeros((3, 1))) for i in range(7)])
    store = EpisodeStore(tmp_path / "run.hdf5", env_args={"env_name": "Lift"})
    store.extend(eps[:4])
    store.consolidate()
    assert not store.parts.exists()
    store = EpisodeStore(tmp_path / "run.hdf5")
    store.extend(eps[4:])
    with pytest.raises(ValueError, match="already holds the episode of initial state 0, attempt 1"):
        store.append(eps[1])
    assert [int(ep.observations["o"][0, 0]) for ep in EpisodeStore(tmp_path / "run.hdf5").episodes()] == list(range(7))
    assert read_env_args(store.consolidate())["env_name"] == "Lift"


def test_consolidating_a_finished_store_leaves_its_file_alone(tmp_path):
    eps = unique_keyed([Episode({"o": np.full((3, 1), i)}, np.zeros((3, 1))) for i in range(3)])
    store = EpisodeStore(tmp_path / "run.hdf5", env_args={"env_name": "Lift"})
    store.extend(eps)
    path = store.consolidate()
    before = (path.read_bytes(), path.stat().st_mtime_ns)
    time.sleep(0.01)
    EpisodeStore(path).consolidate()  # a resumed run reopens every finished store
    assert (path.read_bytes(), path.stat().st_mtime_ns) == before
    EpisodeStore(path, env_args={"env_name": "Can"}).consolidate()  # new env args are written, not dropped
    assert read_env_args(path)["env_name"] == "Can"
    assert len(read_hdf5(path)) == 3


def test_a_truncated_part_is_set_aside_and_does_not_block_the_resume(tmp_path):
    eps = unique_keyed([Episode({"o": np.full((3, 1), i)}, np.zeros((3, 1))) for i in range(3)])
    store = EpisodeStore(tmp_path / "run.hdf5")
    store.extend(eps)
    damaged = sorted(store.parts.glob("*.hdf5"))[1]
    damaged.write_bytes(damaged.read_bytes()[:100])
    with pytest.warns(UserWarning, match="set aside unreadable episode part"):
        reopened = EpisodeStore(tmp_path / "run.hdf5")
    assert reopened.keys() == {eps[0].key, eps[2].key}
    reopened.append(eps[1])  # the lost episode is collected again
    assert len(read_hdf5(reopened.consolidate())) == 3
    assert damaged.with_suffix(".corrupt").exists()


WRITER = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from sime import Episode
    from sime.storage import EpisodeStore

    store = EpisodeStore(sys.argv[1])
    for i in range(int(sys.argv[2])):
        key = (i // 5, i % 5)
        if key in store:
            continue
        # big enough that a kill often lands inside a write
        obs = {"o": np.full((400, 64), float(i))}
        store.append(Episode(obs, np.full((400, 4), float(i)), success=i % 2 == 0, initial_state_id=key[0], attempt=key[1]))
        print(i, flush=True)
        time.sleep(0.01)
    store.consolidate()
    print("done", flush=True)
    """
)


def test_sigkill_mid_collection_loses_nothing_completed_and_resumes(tmp_path):
    path, total = tmp_path / "collect.hdf5", 60
    script = tmp_path / "writer.py"
    script.write_text(WRITER)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([os.getcwd(), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.Popen([sys.executable, str(script), str(path), str(total)], stdout=subprocess.PIPE, text=True, env=env)
    reported = []
    while len(reported) < 12:
        reported.append(int(proc.stdout.readline()))
    time.sleep(0.013)  # land the kill somewhere inside the next write
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    survived = EpisodeStore(path).episodes()
    values = [int(ep.actions[0, 0]) for ep in survived]
    assert set(reported) <= set(values)
    assert values == list(range(len(values)))  # nothing half-written, nothing duplicated
    for ep in survived:
        assert (ep.observations["o"] == ep.actions[0, 0]).all()
    finished = subprocess.run([sys.executable, str(script), str(path), str(total)], capture_output=True, text=True, env=env)
    assert finished.stdout.strip().endswith("done"), finished.stderr
    final = read_hdf5(path)
    assert sorted(int(ep.actions[0, 0]) for ep in final) == list(range(total))
    assert len({ep.key for ep in final}) == total
