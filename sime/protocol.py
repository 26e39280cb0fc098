"""The ``paper`` protocol: the settings of the authors' released code, and where sime differs.

``paper_config(task)`` returns the :class:`~sime.config.ImproveConfig` that ``sime improve
--protocol paper`` runs. Each entry of :data:`RELEASED_CODE` is a behaviour of the released
code; :data:`DIFFERENCES` names every place the preset deliberately departs from it, and why.
"""

from __future__ import annotations

import copy
from typing import Any

# Demonstrations per task in the paper's state-based table (Lift-10, Can-20, ...).
PAPER_DEMOS = {"Lift": 10, "Can": 20, "Square": 20, "Transport": 20, "ToolHang": 40}
# Episode limits: the released code's 400 for the single-arm tasks, robomimic's 700 for the others.
PAPER_HORIZONS = {"Lift": 400, "Can": 400, "Square": 400, "Transport": 700, "ToolHang": 700}
METAWORLD_DEMOS = 10
METAWORLD_HORIZON = 500  # Meta-World's own limit

RELEASED_CODE: dict[str, str] = {
    "chunking": "1 observation step, 20 predicted actions, all 20 executed open-loop",
    "diffusion": "100 training steps, squared-cosine betas, ε-prediction, DDIM 20 steps, η = 0, clip_sample",
    "training": "100 iterations × 1,000 epochs = 100,000 steps, batch 64, AdamW lr 3e-4, β (0.95, 0.999), 2,000 warm-up steps, no EMA",
    "modal noise": "σ = 0.01 added to raw low-dim observations, schedule 1 − k/K (κ1 = 0, κ2 = 1)",
    "image noise": "σ = 0.5 on the whole conditioning vector (every camera's features and the state)",
    "image encoder": "two 84 x 84 cameras (agentview, wrist), a ResNet-18 each with GroupNorm, 64-d features, no crop",
    "normalization": "low-dim observations reach the encoder unnormalized",
    "episodes": "limit 400 steps (single-arm tasks); success ends the episode",
    "data": "100 initial states × 5 attempts for collection and for evaluation; 4 seeds",
    "selection": "successes of states with success rate < 0.5",
    "retraining": "from scratch on the demos ∪ every selection so far, for the same number of steps",
    "evaluation": "on the collection states (in-sample); π0's evaluation doubles as the baseline arm's data",
}

DIFFERENCES: dict[str, str] = {
    "training": "60,000 steps instead of 100,000: on Lift success stops rising by 40,000 (30 x 2 held-out "
    "trials: 0.78 at 20k, 0.85 at 40k, 0.82 at 60k), on pick-place-wall it still rises at 60,000 "
    "(0.43, 0.56, 0.67; benchmarks/results/diversity/*_60k.json, training_curve), so raise "
    "train.iterations where compute allows. EMA weights are kept because they evaluate more stably; "
    "AdamW β (0.95, 0.999) and 2,000 warm-up steps as released",
    "normalization": "observations are min-max normalized before the encoder (the released low-dim features "
    "are not), so σ = 0.01 in raw units reaches near-constant dimensions at almost their whole "
    "normalized range (Lift: gripper width and cube height, σ ≈ 0.95-0.98 of [-1, 1]); "
    "`noise_units: normalized` puts one σ on every dimension instead",
    "denoiser": "the U-Net is 32-64-128 (1.4 M parameters) instead of 256-512-1024 (66 M), so that it "
    "trains on a CPU; `policy.down_dims` restores the paper's size",
    "evaluation": "on held-out initial states (`eval`), and also in-sample on round 0's collection "
    "states (`in_sample`, the released code's number); as there, the baseline arm's round-0 data "
    "is π0's in-sample evaluation (the attempts it would replay, cut by early stopping); without "
    "`in_sample_eval` it collects its own rollouts from the same collection states as the SIME arm",
}


def paper_config(task: str, overrides: dict[str, Any] | None = None):
    """The ``paper`` preset for ``task`` as an :class:`~sime.config.ImproveConfig`, with ``overrides``
    merged in field by field (nested settings such as ``train`` merge key by key)."""
    from sime.config import ImproveConfig, from_dict

    robomimic = task in PAPER_DEMOS
    base: dict[str, Any] = {
        "task": task,
        "demos": PAPER_DEMOS[task] if robomimic else METAWORLD_DEMOS,
        "seeds": [0, 1, 2, 3],
        "collect_states": 100,
        "collect_attempts": 5,
        "eval_states": 100,
        "eval_attempts": 5,
        "selection": "inter_demo",
        "threshold": 0.5,
        "exploration": {"kind": "modal", "noise_scale": 0.01, "noise_units": "raw", "schedule": "annealed"},
        "baseline": {"kind": "none"},
        "train": {"iterations": 60_000, "batch_size": 64, "lr": 3e-4, "warmup": 2000, "betas": [0.95, 0.999]},
        "policy": {"n_obs_steps": 1, "horizon": 20, "n_action_steps": 20},
        "max_episode_steps": PAPER_HORIZONS[task] if robomimic else METAWORLD_HORIZON,
        "in_sample_eval": True,
    }
    if (overrides or {}).get("cameras"):  # the released image runs' σ, on z as the encoder gives it
        base["exploration"] = {"kind": "modal", "noise_scale": 0.5, "noise_units": "normalized", "schedule": "annealed"}
    return from_dict(ImproveConfig, merge(base, overrides or {}))


def merge(base: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    """``base`` with ``overrides`` applied; where both hold a dict, merged recursively."""
    out = copy.deepcopy(base)
    for key, value in overrides.items():
        out[key] = merge(out[key], value) if isinstance(out.get(key), dict) and isinstance(value, dict) else value
    return out
