import numpy as np
import pytest

from sime import Episode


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
