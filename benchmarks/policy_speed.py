"""Speed of the reference diffusion policy on this CPU: default, 64-128-256 and paper-sized U-Nets.

Reports parameter count; one denoiser forward at batch 1, 8 and 50; one DDIM-20
predict_action at batch 1, 8 (a batched rollout) and 50 (inference mode); training
iterations per second at batch 64; and four on/off ratios, each timed interleaved:
predict_action with ExplorationSampler on vs off (batch 1), the GEMM convolution
(``sime.diffusion.cpu_kernels``, ``gemm_conv``) on vs off (batch 8), and the channels-last group
norm (``channels_last_norm``) and Mish formula (``mish_formula``) on vs off (batch 50).
Medians of repeats; the three predict_action batch sizes are timed in turns, so their
ratio sees the same load. Torch threads: the default (2 on this machine) unless --threads.

    python benchmarks/policy_speed.py [--threads N] [--runs R] [--configs default paper ...] [--out FILE]

writes results/policy_speed_threadsN.json unless --out; with --runs, a "spread" of
median/min/max over runs per config.
"""

import argparse
import json
import statistics
import time
from pathlib import Path

import torch

from sime import DiffusionPolicy, ExplorationSampler
from sime.diffusion import cpu_kernels

OUT = Path(__file__).parent / "results"
BATCHES = (1, 8, 50)
HEADLINE = (
    "ddim20_b1_ms",
    "ddim20_b8_ms",
    "ddim20_b50_ms",
    "per_sample_b50_over_b1",
    "exploration_on_over_off",
    "gemm_conv_on_over_off_b8",
    "channels_last_norm_on_over_off_b50",
    "mish_formula_on_over_off_b50",
    "train_it_per_s_b64",
)
CONFIGS = {"default": {}, "64-128-256": {"down_dims": (64, 128, 256)}, "paper": {"down_dims": (256, 512, 1024)}}


def timed(fn, repeats: int) -> float:
    fn()
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - start)
    return statistics.median(samples) * 1000


def interleaved(calls: dict, repeats: int) -> dict:
    """Median ms of each call, timed in turns (order reversed every other turn) so that load hits all alike."""
    times = {name: [] for name in calls}
    for call in calls.values():
        call()
    for turn in range(repeats):
        for name, call in list(calls.items())[:: 1 if turn % 2 else -1]:
            start = time.perf_counter()
            call()
            times[name].append(time.perf_counter() - start)
    return {name: statistics.median(t) * 1000 for name, t in times.items()}


def on_over_off(switch, fn, pairs: int) -> float:
    """Median time with a feature on over off, timed in turns; leaves the feature on."""
    t = interleaved({on: lambda on=on: (switch(on), fn()) for on in (False, True)}, max(5, pairs))
    switch(True)
    return t[True] / t[False]


def measure(name: str, overrides: dict, repeats: int) -> dict:
    torch.manual_seed(0)
    policy = DiffusionPolicy(obs_dim=23, action_dim=7, **overrides)  # Can/Square low-dim sizes
    policy.fit_normalizers(torch.randn(500, 23), torch.rand(500, 7) * 2 - 1)
    row = {
        "config": name,
        "down_dims": list(policy.config.down_dims),
        "params_M": sum(p.numel() for p in policy.model.parameters()) / 1e6,
    }
    policy.eval()
    obs = {batch: torch.zeros(batch, 2, 23) for batch in BATCHES}
    for batch in BATCHES:
        cond = policy.encode(obs[batch])
        x = torch.zeros(batch, 16, 7)
        with torch.inference_mode():
            row[f"forward_b{batch}_ms"] = timed(lambda x=x, cond=cond: policy.model(x, 50, global_cond=cond), repeats)
    calls = {batch: lambda batch=batch: policy.predict_action(obs[batch]) for batch in BATCHES}
    ddim = interleaved(calls, max(3, repeats // 4))
    row.update({f"ddim20_b{batch}_ms": ms for batch, ms in ddim.items()})
    row["per_sample_b50_over_b1"] = row["ddim20_b50_ms"] / 50 / row["ddim20_b1_ms"]
    wrapped = ExplorationSampler(policy.model, noise_scale=0.1)

    def kernel(name):  # every other kernel stays on
        return lambda on: cpu_kernels.install(policy.model, [k for k in cpu_kernels.KERNELS if on or k != name])

    switches = {
        "exploration_on_over_off": (lambda on: setattr(policy, "model", wrapped if on else wrapped.denoiser), 1, 2 * repeats),
        "gemm_conv_on_over_off_b8": (kernel("gemm_conv"), 8, repeats // 2),
        "channels_last_norm_on_over_off_b50": (kernel("channels_last_norm"), 50, repeats // 4),
        "mish_formula_on_over_off_b50": (kernel("mish_formula"), 50, repeats // 4),
    }
    for key, (switch, batch, n) in switches.items():
        row[key] = on_over_off(switch, calls[batch], n)
    policy.model = wrapped.denoiser
    policy.train()
    opt = torch.optim.AdamW(policy.parameters(), lr=3e-4)
    o, a = torch.randn(64, 2, 23), torch.rand(64, 16, 7) * 2 - 1

    def step():
        loss = policy.compute_loss(o, a)
        opt.zero_grad()
        loss.backward()
        opt.step()

    row["train_it_per_s_b64"] = 1000 / timed(step, max(3, repeats // 2))
    return row


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--configs", nargs="+", choices=sorted(CONFIGS), default=list(CONFIGS))
    parser.add_argument("--runs", type=int, default=1, help="measure each config this many times, for the spread")
    parser.add_argument("--out", type=Path, default=None, help="default: results/policy_speed_threadsN.json")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    rows = []
    for name in args.configs:
        for run in range(args.runs):
            rows.append({**measure(name, CONFIGS[name], args.repeats), "run": run})
            print(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in rows[-1].items()}), flush=True)
    out = args.out or OUT / f"policy_speed_threads{torch.get_num_threads()}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    meta = {
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "repeats": args.repeats,
        "obs_dim": 23,
        "action_dim": 7,
        "horizon": 16,
        "n_obs_steps": 2,
    }
    out.write_text(json.dumps({"meta": meta, "spread": spread(rows), "rows": rows}, indent=2))
    print(json.dumps(spread(rows), indent=1))


def spread(rows: list[dict]) -> dict:
    """Median, min and max over runs of the headline numbers, per config."""
    table = {}
    for name in dict.fromkeys(row["config"] for row in rows):
        runs = [row for row in rows if row["config"] == name]
        table[name] = {
            key: {
                "median": statistics.median(r[key] for r in runs),
                "min": min(r[key] for r in runs),
                "max": max(r[key] for r in runs),
            }
            for key in HEADLINE
        }
    return table


if __name__ == "__main__":
    main()
