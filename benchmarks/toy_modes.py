"""The paper's central claim in miniature, on the synthetic two-mode task (sime.toy).

A policy trained where the observation decides between two action chunks is sampled
where it is certain of one mode. For each exploration setting: the mode-switch rate
(share of samples on the other mode) and the precision (share within 0.15 RMS of a mode,
median distance to the nearest mode). Action noise should blur samples around one mode,
DDIM η = 1 should mostly stay in it, and modal exploration should switch some samples to
the other mode while each stays precise.

    python benchmarks/toy_modes.py        # ~3 min on 2 cores; writes results/toy_modes.{json,png}
"""

import json
import time
from pathlib import Path

import numpy as np
import torch

from sime import DiffusionPolicy
from sime.diffusion import TrainConfig, WindowDataset, train
from sime.rollout import Exploration, exploring
from sime.toy import nearest_mode, toy_obs, two_mode_episodes

OUT = Path(__file__).parent / "results"
QUERY = -0.6  # outside the two-mode band: the plain policy picks mode A (index 0)
SAMPLES = 1000
SETTINGS = (
    [Exploration()]
    + [Exploration("action", action_std=s) for s in (0.05, 0.2)]
    + [Exploration("ddim", eta=1.0)]
    + [Exploration("modal", noise_scale=s, schedule=k) for s in (0.5, 1.0, 2.0) for k in ("annealed", "reversed", "constant")]
)


def label(e: Exploration) -> str:
    return {
        "none": "DDIM eta=0",
        "action": f"action std={e.action_std}",
        "ddim": f"DDIM eta={e.eta}",
        "modal": f"modal s={e.noise_scale} {e.schedule}",
    }[e.kind]


def main() -> None:
    torch.manual_seed(0)
    data = WindowDataset(two_mode_episodes(400, seed=0), n_obs_steps=1, horizon=8)
    policy = DiffusionPolicy(
        obs_dim=2, action_dim=2, horizon=8, n_obs_steps=1, n_action_steps=8, down_dims=(64,), step_embed_dim=32
    )
    start = time.time()
    policy = train(policy, data, TrainConfig(iterations=1500, batch_size=64, lr=1e-3, warmup=50))
    rows = []
    obs = torch.from_numpy(toy_obs(QUERY, SAMPLES))
    for setting in SETTINGS:
        gen = torch.Generator().manual_seed(1)
        with exploring(policy, setting, gen) as kwargs:
            actions = policy.predict_action(obs, generator=gen, **kwargs).numpy()
        mode, dist = nearest_mode(actions)
        rows.append(
            {
                "setting": label(setting),
                **setting.describe(),
                "mode_switch_rate": float(mode.mean()),
                "precise_share": float((dist < 0.15).mean()),
                "median_distance": float(np.median(dist)),
            }
        )
        print(
            f"{rows[-1]['setting']:<28} switch {rows[-1]['mode_switch_rate']:.3f}  precise {rows[-1]['precise_share']:.3f}  "
            f"median dist {rows[-1]['median_distance']:.3f}"
        )
    OUT.mkdir(exist_ok=True)
    meta = {
        "query_observation": QUERY,
        "samples": SAMPLES,
        "train_iterations": 1500,
        "seed": 0,
        "seconds": time.time() - start,
        "note": "modal noise_scale is relative to the normalized conditioning (features in [-1, 1])",
    }
    (OUT / "toy_modes.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))
    plot(rows)


def plot(rows) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.5))
    for r in rows:
        color = {"none": "k", "action": "tab:blue", "ddim": "tab:green", "modal": "tab:orange"}[r["kind"]]
        ax.scatter(r["mode_switch_rate"], r["precise_share"], color=color)
        ax.annotate(
            r["setting"], (r["mode_switch_rate"], r["precise_share"]), fontsize=6, xytext=(3, 3), textcoords="offset points"
        )
    ax.set(
        xlabel="mode-switch rate (share of samples on the other mode)",
        ylabel="share of samples within 0.15 of a mode",
        title=f"two-mode toy, query o={QUERY}, {SAMPLES} samples each",
    )
    fig.tight_layout()
    fig.savefig(OUT / "toy_modes.png", dpi=130)


if __name__ == "__main__":
    main()
