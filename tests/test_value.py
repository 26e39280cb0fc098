import numpy as np
import pytest
import torch

from sime import DiffusionPolicy, Episode
from sime.diffusion import TrainConfig, WindowDataset, train
from sime.selection import compose, inter_demo
from sime.storage import read_hdf5, write_hdf5
from sime.toy import nearest_mode, toy_obs, two_mode_episodes
from sime.value import IQLConfig, IQLValue, frame_mask, iql_weights, mask_segments, segment_weights

STEP = 0.05


def walk(x0, moves, success, state_id):
    xs = [x0]
    for m in moves[:-1]:
        xs.append(xs[-1] + m)
    return Episode(
        {"obs": np.array(xs, np.float32)[:, None]},
        np.array(moves, np.float32)[:, None],
        success=success,
        initial_state_id=state_id,
    )


def corridor(seed=0):
    """Moving right to x = 1 succeeds; detours go left for a while and come back; failures drift."""
    rng = np.random.default_rng(seed)
    straight, detours, failures = [], [], []
    for i in range(30):
        x0 = rng.uniform(0, 0.2)
        n = int(np.ceil((1 - x0) / STEP)) + 1
        straight.append(walk(x0, [STEP] * n, True, i))
    for i in range(30):
        x0 = rng.uniform(0, 0.2)
        before, away = int(rng.integers(3, 8)), int(rng.integers(4, 8))
        n = int(np.ceil((1 - x0) / STEP)) + 1
        moves = [STEP] * before + [-STEP] * away + [STEP] * (away + n - before)
        ep = walk(x0, moves, True, 100 + i)
        ep.metadata["detour"] = (before, before + away)
        detours.append(ep)
    for i in range(30):
        failures.append(walk(rng.uniform(0, 0.2), list(rng.choice([-STEP, STEP], size=25, p=[0.6, 0.4])), False, 200 + i))
    return straight, detours, failures


CFG = IQLConfig(hidden=(64, 64), iterations=3000, discount=0.95, expectile=0.7, batch_size=256, lr=1e-3, seed=0)


@pytest.fixture(scope="module")
def value():
    straight, detours, failures = corridor()
    return IQLValue(1, 1, CFG).fit(straight + detours + failures, progress=False), straight, detours


def test_value_rises_along_progress(value):
    v, straight, _ = value
    for ep in straight[:10]:
        values = v.value(ep.obs_array()).numpy()
        assert np.corrcoef(np.arange(len(values)), values)[0, 1] > 0.9
        assert values[-1] - values[0] > 0.2


def test_detour_windows_weigh_less_than_progress_windows(value):
    v, straight, detours = value
    horizon = 4
    detour_w, progress_w = [], []
    for ep in detours:
        w = segment_weights(v.value(ep.obs_array()).numpy(), horizon, beta=0.1)
        start, stop = ep.metadata["detour"]
        detour_w += list(w[start : stop - horizon + 1])
        progress_w += list(w[stop + 2 : stop + 8])
    assert np.mean(progress_w) > 3 * np.mean(detour_w), (np.mean(progress_w), np.mean(detour_w))
    binary = segment_weights(v.value(detours[0].obs_array()).numpy(), horizon, mode="binary")
    start, stop = detours[0].metadata["detour"]
    assert binary[start : stop - horizon + 1].sum() == 0 and binary[stop + 2 : stop + 6].all()


def test_iql_weights_composes_with_inter_demo():
    straight, detours, failures = corridor(1)
    pairs = [fail.replace(initial_state_id=ep.initial_state_id) for ep, fail in zip(detours[:4], failures)]
    select = compose(inter_demo(0.6), iql_weights(demos=straight[:5], config=IQLConfig(hidden=(32,), iterations=200), horizon=4))
    kept = select(detours[:4] + pairs)  # every state: one success, one failure
    assert (
        len(kept) == 4
        and all(ep.success for ep in kept)
        and all(ep.weights is not None and len(ep.weights) == len(ep) for ep in kept)
    )


def test_iql_weights_learn_from_the_state_not_the_camera_frames():
    straight, detours, _ = corridor(2)
    frames = np.zeros((1, 8, 8, 3), np.uint8)
    with_camera = [ep.replace(observations={**ep.observations, "cam_image": frames.repeat(len(ep), 0)}) for ep in detours[:3]]
    weighted = iql_weights(config=IQLConfig(hidden=(16,), iterations=20), horizon=4)(with_camera)
    torch.manual_seed(123)  # the global stream does not reach the value networks: config.seed does
    state_only = iql_weights(config=IQLConfig(hidden=(16,), iterations=20), horizon=4)(detours[:3])
    for a, b in zip(weighted, state_only):
        np.testing.assert_allclose(a.weights, b.weights, rtol=1e-5)


def test_weighted_training_avoids_the_down_weighted_mode():
    episodes = two_mode_episodes(400, seed=0)
    weighted = [
        ep.replace(
            weights=np.full(len(ep), 0.05 if ep.metadata["mode"] == 1 and abs(ep.observations["obs"][0, 0]) <= 0.3 else 1.0)
        )
        for ep in episodes
    ]
    torch.manual_seed(0)
    policy = DiffusionPolicy(
        obs_dim=2, action_dim=2, horizon=8, n_obs_steps=1, n_action_steps=8, down_dims=(64,), step_embed_dim=32
    )
    policy = train(policy, WindowDataset(weighted, 1, 8), TrainConfig(iterations=700, lr=1e-3, warmup=50), progress=False)
    mode, dist = nearest_mode(
        policy.predict_action(torch.from_numpy(toy_obs(0.0, 300)), torch.Generator().manual_seed(0)).numpy()
    )
    assert mode.mean() < 0.25, f"mode B share {mode.mean():.2f} (about 0.5 without weights)"


def test_manual_masks_round_trip_and_drop_windows(tmp_path):
    ep = Episode({"obs": np.arange(10, dtype=np.float32)[:, None]}, np.zeros((10, 1)), success=True, initial_state_id=3)
    (cut,) = mask_segments({(3, 0): [(0, 4), (7, 10)]})([ep])
    assert cut.mask.tolist() == [True] * 4 + [False] * 3 + [True] * 3
    write_hdf5(tmp_path / "m.hdf5", [cut])
    back = read_hdf5(tmp_path / "m.hdf5")[0]
    assert back.mask.tolist() == cut.mask.tolist()
    assert len(WindowDataset([back], 1, 2)) == 7
    with pytest.raises(ValueError, match="outside an episode of 10"):
        frame_mask(10, [(5, 12)])


def test_bad_input():
    with pytest.raises(ValueError, match="beta"):
        segment_weights(np.zeros(5), 2, beta=0)
    with pytest.raises(ValueError, match="beta"):
        iql_weights(beta=-1)
    with pytest.raises(ValueError, match="successful episode"):
        IQLValue(1, 1, IQLConfig(iterations=1)).fit([walk(0.0, [STEP] * 3, False, 0)], progress=False)
    with pytest.raises(ValueError, match="expectile"):
        IQLConfig(expectile=1.5)
    with pytest.raises(ValueError, match="weights has 2 steps"):
        walk(0.0, [STEP] * 3, True, 0).replace(weights=np.ones(2))
