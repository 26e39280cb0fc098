"""The reference diffusion policy (Chi et al. 2023) that the SIME loop trains and explores with."""

from sime.diffusion.dataset import WindowDataset
from sime.diffusion.mlp import MLPDenoiser
from sime.diffusion.policy import DiffusionPolicy, DiffusionPolicyConfig, LowDimEncoder, MinMaxNormalizer
from sime.diffusion.scheduler import DDIMSampler
from sime.diffusion.train import TrainConfig, load_policy, train
from sime.diffusion.unet import ConditionalUnet1D
from sime.diffusion.vision import ImageEncoder

__all__ = [
    "ConditionalUnet1D",
    "DDIMSampler",
    "DiffusionPolicy",
    "DiffusionPolicyConfig",
    "ImageEncoder",
    "LowDimEncoder",
    "MLPDenoiser",
    "MinMaxNormalizer",
    "TrainConfig",
    "WindowDataset",
    "load_policy",
    "train",
]
