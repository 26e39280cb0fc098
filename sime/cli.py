"""``sime`` command line: demos | train | collect | select | eval | improve | report."""

from __future__ import annotations

import argparse
import json
import sys
from functools import partial
from pathlib import Path

from sime.rollout import Exploration


def _exploration(args: argparse.Namespace) -> Exploration:
    return Exploration(args.explore, noise_scale=args.noise_scale, schedule=args.schedule, action_std=args.action_std, eta=args.eta)


def _add_exploration(p: argparse.ArgumentParser, default: str = "none") -> None:
    p.add_argument("--explore", default=default, choices=["none", "modal", "action", "ddim"], help="exploration kind")
    p.add_argument("--noise-scale", type=float, default=0.1, help="σ of the modal noise on the conditioning")
    p.add_argument("--schedule", default="annealed", choices=["annealed", "reversed", "constant"])
    p.add_argument("--action-std", type=float, default=0.05, help="std of action-level noise (env units)")
    p.add_argument("--eta", type=float, default=1.0, help="DDIM η for --explore ddim")


def _add_rollout(p: argparse.ArgumentParser) -> None:
    p.add_argument("policy", type=Path, help="checkpoint from `sime train`")
    p.add_argument("task", help="Lift, Can, Square, Transport, ToolHang or a Meta-World v3 name")
    p.add_argument("--states", type=int, default=10)
    p.add_argument("--attempts", type=int, default=5)
    p.add_argument("--seed", type=int, default=0, help="fixes the initial states")
    p.add_argument("--num-envs", type=int, default=8, help="worker processes")
    p.add_argument("--max-episode-steps", type=int, default=None)


def cmd_demos(args: argparse.Namespace) -> None:
    from sime.envs.demos import write_demos

    path = write_demos(args.task, args.count, args.out, args.seed, strategies=args.strategies)
    print(f"wrote {args.count} {args.task} demonstrations to {path}")


def cmd_train(args: argparse.Namespace) -> None:
    from sime.diffusion import DiffusionPolicy, DiffusionPolicyConfig, TrainConfig, WindowDataset, train
    from sime.storage import read_hdf5

    episodes = read_hdf5(args.data, filter_key=args.filter_key)
    config = DiffusionPolicyConfig.for_episodes(episodes, **json.loads(args.policy))
    data = WindowDataset(episodes, config.n_obs_steps, config.horizon, config.obs_keys)
    import torch

    torch.manual_seed(args.seed)
    train(DiffusionPolicy(config), data, TrainConfig(iterations=args.iterations, seed=args.seed), args.out)
    print(f"trained on {len(episodes)} episodes ({len(data)} windows) for {args.iterations} iterations: {args.out}")


def _rollouts(args: argparse.Namespace, exploration: Exploration, store_path: Path | None):
    from sime.diffusion import load_policy
    from sime.envs import make_env
    from sime.rollout import collect
    from sime.storage import EpisodeStore

    kwargs = {"terminate_on_success": True}
    if args.max_episode_steps:
        kwargs["max_episode_steps"] = args.max_episode_steps
    store = EpisodeStore(store_path) if store_path else None
    episodes = collect(load_policy(args.policy), partial(make_env, args.task, **kwargs), args.states, args.attempts,
                       exploration, args.seed, store, num_envs=args.num_envs)
    if store is not None:
        store.consolidate()
    return episodes


def cmd_collect(args: argparse.Namespace) -> None:
    from sime.loop import success_summary

    episodes = _rollouts(args, _exploration(args), args.out)
    print(json.dumps({k: v for k, v in success_summary(episodes).items() if k != "per_state_successes"}))


def cmd_eval(args: argparse.Namespace) -> None:
    from sime.loop import success_summary

    summary = success_summary(_rollouts(args, Exploration(), None))
    print(f"success {summary['success_rate']:.3f} over {summary['states']} states x {summary['attempts']} attempts")


def cmd_select(args: argparse.Namespace) -> None:
    from sime.loop import ImproveConfig, make_selector
    from sime.storage import read_env_args, read_hdf5, write_hdf5

    from sime.value import mask_segments

    episodes = read_hdf5(args.episodes)
    demos = read_hdf5(args.demos) if args.demos else []
    config = ImproveConfig(selection=args.selection, threshold=args.threshold, intra="iql" if args.intra == "iql" else "none",
                           beta=args.beta)
    chosen = make_selector(config, episodes, demos)(episodes)
    if args.intra == "mask":
        annotations = {tuple(map(int, k.split(":"))): v for k, v in json.loads(Path(args.mask_file).read_text()).items()}
        chosen = mask_segments(annotations)(chosen)
    # intra-demo selection returns weighted copies: match them back by (state, attempt)
    by_key = {(ep.initial_state_id, ep.attempt): ep for ep in chosen}
    out = [by_key.get((ep.initial_state_id, ep.attempt), ep) for ep in episodes]
    indices = [i for i, ep in enumerate(episodes) if (ep.initial_state_id, ep.attempt) in by_key]
    write_hdf5(args.out, out, read_env_args(args.episodes), masks={args.mask: indices})
    print(f"kept {len(indices)} of {len(episodes)} episodes as mask/{args.mask} in {args.out}")


def cmd_improve(args: argparse.Namespace) -> None:
    from sime.loop import ImproveConfig, run_improve
    from sime.report import result_table, write_report

    overrides = {k: v for k, v in json.loads(args.set).items()}
    if args.task:
        overrides["task"] = args.task
    if args.protocol == "paper":
        from sime.protocol import merge, paper_config

        if args.config:
            overrides = merge(json.loads(args.config.read_text()), overrides)
        config = paper_config(overrides.pop("task", ImproveConfig.task), overrides)
    elif args.config:
        config = ImproveConfig.from_file(args.config, **overrides)
    else:
        config = ImproveConfig(**overrides)
    results = run_improve(config, args.out)
    write_report(args.out)
    print(result_table(results))
    print(f"\nresults, checkpoints, episodes and plots in {args.out}")


def cmd_report(args: argparse.Namespace) -> None:
    from sime.report import comparison_table, write_report

    for run in args.run:
        print(write_report(run), end="\n\n")
    if len(args.run) > 1:
        print(comparison_table(args.run))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sime", description="Policy self-improvement with modal-level exploration")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("demos", help="write scripted-expert demonstrations to a robomimic HDF5 file")
    p.add_argument("task")
    p.add_argument("-n", "--count", type=int, default=10)
    p.add_argument("-o", "--out", type=Path, required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--strategies", default="by_state", choices=["by_state", "in_turn"],
                   help="by_state: each demo's strategy follows its initial state, as a person's would; "
                        "in_turn: the expert's strategies take turns whatever the state")
    p.set_defaults(func=cmd_demos)

    p = sub.add_parser("train", help="train a diffusion policy on a robomimic HDF5 file")
    p.add_argument("data", type=Path)
    p.add_argument("-o", "--out", type=Path, required=True, help="checkpoint (resumed if it exists)")
    p.add_argument("--iterations", type=int, default=2000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--filter-key", default=None, help="train on mask/<key> only")
    p.add_argument("--policy", default="{}", help='policy settings as JSON, e.g. \'{"down_dims": [256, 512, 1024]}\'')
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("collect", help="roll a policy out N attempts per initial state into an episode file")
    _add_rollout(p)
    _add_exploration(p, default="modal")
    p.add_argument("-o", "--out", type=Path, required=True, help="episode file (resumed if it exists)")
    p.set_defaults(func=cmd_collect)

    p = sub.add_parser("select", help="inter-demo selection, written as a mask/<name> filter key")
    p.add_argument("episodes", type=Path)
    p.add_argument("-o", "--out", type=Path, required=True)
    p.add_argument("--selection", default="inter_demo", choices=["inter_demo", "successes", "random"])
    p.add_argument("--threshold", type=float, default=0.5, help="θ: keep successes of states with success rate < θ")
    p.add_argument("--mask", default="selected")
    p.add_argument("--intra", default="none", choices=["none", "iql", "mask"], help="intra-demo selection")
    p.add_argument("--demos", type=Path, help="demonstrations IQL also learns from (--intra iql)")
    p.add_argument("--beta", type=float, default=3.0, help="β of w = exp((V_{t+H} - V_t)/β)")
    p.add_argument("--mask-file", type=Path, help='JSON {"state:attempt": [[start, stop], ...]} of kept frames (--intra mask)')
    p.set_defaults(func=cmd_select)

    p = sub.add_parser("eval", help="success rate of a policy over states x attempts (no exploration)")
    _add_rollout(p)
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser("improve", help="run the whole SIME loop into a folder (resumes)")
    p.add_argument("--protocol", choices=["default", "paper"], default="default",
                   help="paper: the authors' released settings (sime/protocol.py), with --config and --set merged "
                        "on top field by field")
    p.add_argument("--config", type=Path, help="JSON file of ImproveConfig fields")
    p.add_argument("--task", help="override the config's task")
    p.add_argument("--set", default="{}", help='more overrides as JSON, e.g. \'{"rounds": 2, "seeds": [0, 1]}\'')
    p.add_argument("--out", type=Path, default=Path("runs/improve"))
    p.set_defaults(func=cmd_improve)

    p = sub.add_parser("report", help="rebuild the tables and plots of run folders; with several, compare them "
                                      "(selection or ablation table)")
    p.add_argument("run", type=Path, nargs="+")
    p.set_defaults(func=cmd_report)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        args.func(args)
    except (ValueError, FileNotFoundError, KeyError) as err:
        print(f"sime {args.command}: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
