import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from sime import Episode
from sime.diffusion.dataset import WindowDataset
from sime.episodes import camera_key, camera_of


def test_validation_names_the_field():
    obs = {"a": np.zeros((4, 2))}
    with pytest.raises(ValueError, match="observation 'a' has 4 steps but actions have 3"):
        Episode(obs, np.zeros((3, 1)))
    with pytest.raises(ValueError, match="weights has 2 steps"):
        Episode(obs, np.zeros((4, 1)), weights=np.ones(2))
    with pytest.raises(ValueError, match="non-negative"):
        Episode(obs, np.zeros((4, 1)), weights=-np.ones(4))
    with pytest.raises(ValueError, match="actions must have shape"):
        Episode(obs, np.zeros(4))


def test_obs_array_and_step_weights():
    ep = Episode({"a": np.ones((3, 2)), "b": np.zeros((3, 1))}, np.zeros((3, 1)), weights=[1, 2, 3], mask=[1, 0, 1])
    assert ep.obs_array(["b", "a"]).shape == (3, 3)
    assert ep.obs_array(["b", "a"])[0].tolist() == [0, 1, 1]
    assert ep.step_weights().tolist() == [1, 0, 3]
    with pytest.raises(KeyError, match="'c'"):
        ep.obs_array(["c"])


@given(st.from_regex(r"[a-z][a-z0-9_]{0,20}", fullmatch=True))
def test_camera_key_and_camera_of_invert_each_other(camera):
    assert camera_of(camera_key(camera)) == camera
    assert camera_key(camera) in Episode({camera_key(camera): np.zeros((2, 4, 4, 3), np.uint8)}, np.zeros((2, 1))).image_keys


def test_camera_of_names_a_key_that_is_not_a_camera():
    with pytest.raises(ValueError, match="'robot0_eef_pos' is not a camera key"):
        camera_of("robot0_eef_pos")


def test_window_dataset_leaves_camera_frames_out_of_the_state_by_default():
    obs = {"agentview_image": np.zeros((5, 4, 4, 3), np.uint8), "pos": np.arange(10.0).reshape(5, 2)}
    data = WindowDataset([Episode(obs, np.zeros((5, 1)))], n_obs_steps=1, horizon=2)
    assert data.obs.shape[-1] == 2 and not data.images
