"""Hypothesis settings for the suite and fixtures shared by the rollout tests."""

import pytest
import torch
from hypothesis import settings

from sime import DiffusionPolicy

# One fixed draw per property and no example database: a run repeats the last run exactly.
settings.register_profile("sime", derandomize=True, database=None)
settings.load_profile("sime")


@pytest.fixture(scope="module")
def reach_policy():
    """An untrained, seeded chunk policy for Meta-World reach (39-d observations, 4-d actions)."""
    torch.manual_seed(0)
    p = DiffusionPolicy(obs_dim=39, action_dim=4, down_dims=(16, 32), step_embed_dim=16, horizon=8, n_action_steps=4)
    p.fit_normalizers(torch.randn(200, 39), torch.rand(200, 4) * 2 - 1)
    return p.eval()
