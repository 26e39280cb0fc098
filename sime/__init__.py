"""sime: policy self-improvement with modal-level exploration.

The core (schedule, exploration, wrappers, episodes, selection, storage) needs only torch,
numpy, gymnasium and h5py; simulators live under :mod:`sime.envs`.
"""

from sime import selection
from sime.diffusion import DiffusionPolicy, DiffusionPolicyConfig
from sime.episodes import Episode
from sime.exploration import ExplorationSampler, add_action_noise, scales_by_slice
from sime.schedule import AnnealingSchedule, constant_schedule, resolve_schedule
from sime.wrappers import MultiAttemptWrapper, NonRepeatableResetError

__all__ = [
    "AnnealingSchedule",
    "DiffusionPolicy",
    "DiffusionPolicyConfig",
    "Episode",
    "ExplorationSampler",
    "MultiAttemptWrapper",
    "NonRepeatableResetError",
    "add_action_noise",
    "constant_schedule",
    "resolve_schedule",
    "scales_by_slice",
    "selection",
]
__version__ = "0.1.0"
