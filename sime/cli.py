"""``sime`` command line: demos | train | collect | select | eval | improve | report | status | tasks.

Every ``improve`` setting is a flag generated from :mod:`sime.config` (``--train.iterations
500``), with its default and doc in ``sime improve --help``; the rollout commands' exploration
flags come from :class:`~sime.rollout.Exploration` the same way.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import sys
import typing
from pathlib import Path
from typing import Any

from sime import __version__
from sime.config import DemoStrategies, ImproveConfig, field_docs, from_dict, nest, settings
from sime.loop import EVAL_SEED, collection_seed
from sime.rollout import Exploration
from sime.selection import SelectionName

RUN_HINT = "everything finished so far is saved; rerun the same command to resume"


# --- flags generated from the settings ----------------------------------------------------------
def _json_value(text: str) -> Any:
    """A flag's value: JSON where it parses (numbers, lists, null, true), else the string itself."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _choices(tp: Any) -> list[Any] | None:
    return list(typing.get_args(tp)) if typing.get_origin(tp) is typing.Literal else None


def _add_settings(p: argparse.ArgumentParser) -> None:
    group = p.add_argument_group("settings (each also accepted inside --set/--config JSON; values are JSON)")
    for s in settings():
        group.add_argument(
            f"--{s.name}",
            dest=f"setting:{s.name}",
            type=_json_value,
            default=argparse.SUPPRESS,
            metavar="VALUE",
            help=f"{_doc(s.doc)} (default: {json.dumps(_plain(s.default))})",
        )


def _doc(text: str) -> str:
    """A docstring fragment as plain help text (no reST roles or literals; % escaped for argparse)."""
    text = re.sub(r":\w+:`~?(?:[\w.]*\.)?(\w+)`", r"\1", text).replace("``", "")
    return text.replace("%", "%%")


def _plain(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


def _setting_flags(args: argparse.Namespace) -> dict[str, Any]:
    return nest({k.removeprefix("setting:"): v for k, v in vars(args).items() if k.startswith("setting:")})


def _add_exploration(p: argparse.ArgumentParser, default_kind: str = "none") -> None:
    docs, defaults = field_docs(Exploration), Exploration(default_kind)
    hints = typing.get_type_hints(Exploration)
    for f in dataclasses.fields(Exploration):
        flag = "--explore" if f.name == "kind" else f"--{f.name.replace('_', '-')}"
        p.add_argument(
            flag,
            dest=f"explore:{f.name}",
            default=getattr(defaults, f.name),
            choices=_choices(hints[f.name]),
            type=None if _choices(hints[f.name]) else float,
            help=f"{_doc(docs[f.name])} (default: %(default)s)",
        )


def _exploration(args: argparse.Namespace) -> Exploration:
    return Exploration(**{k.removeprefix("explore:"): v for k, v in vars(args).items() if k.startswith("explore:")})


def _add_rollout(p: argparse.ArgumentParser, default_seed: int, seed_help: str) -> None:
    p.add_argument("policy", type=Path, help="checkpoint from `sime train` or `sime improve`")
    p.add_argument("task", help="the task the policy was trained on (`sime tasks` lists them)")
    p.add_argument("--states", type=int, default=10, help="initial states (default: %(default)s)")
    p.add_argument("--attempts", type=int, default=5, help="attempts per state (default: %(default)s)")
    p.add_argument("--seed", type=int, default=default_seed, help=seed_help)
    p.add_argument("--num-envs", type=int, default=8, help="simulator worker processes (default: %(default)s)")
    p.add_argument("--max-episode-steps", type=int, default=None, help="episode limit (default: the task's)")
    _add_ray(p)


def _add_ray(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--ray",
        nargs="?",
        const="",
        default=None,
        metavar="ADDRESS",
        help="play rollouts on Ray actors (pip install 'sime[ray]'): no ADDRESS starts Ray here; "
        "'auto' or host:port joins a cluster started with `ray start --head`",
    )


def _backend(args: argparse.Namespace) -> dict[str, str | None]:
    return {"backend": "local"} if args.ray is None else {"backend": "ray", "address": args.ray or None}


# --- commands -------------------------------------------------------------------------------------
def cmd_demos(args: argparse.Namespace) -> None:
    from sime.envs import canonical_task
    from sime.envs.demos import write_demos

    cameras = tuple(c for c in args.cameras.split(",") if c)
    path = write_demos(
        canonical_task(args.task),
        args.count,
        args.out,
        args.seed,
        strategies=args.strategies,
        cameras=cameras,
        image_size=args.image_size,
    )
    print(f"wrote {args.count} {args.task} demonstrations to {path}")


def cmd_train(args: argparse.Namespace) -> None:
    import torch

    from sime.diffusion import DiffusionPolicy, DiffusionPolicyConfig, TrainConfig, WindowDataset, train
    from sime.diffusion.train import camera_metadata, checkpoint_metadata
    from sime.envs.demos import task_from_env_args
    from sime.storage import read_env_args, read_hdf5

    if args.out.exists():
        done = checkpoint_metadata(args.out)["step"]
        if done >= args.iterations:
            print(
                f"{args.out} is already trained for {done} iterations (asked: {args.iterations}); nothing to do. "
                "Use a new -o, or more --iterations to continue"
            )
            return
    episodes = read_hdf5(args.data, filter_key=args.filter_key)
    task = task_from_env_args(read_env_args(args.data))
    overrides = json.loads(args.policy)
    keys = _obs_keys(args, task, episodes[0].obs_keys)
    if keys:
        overrides["obs_keys"] = keys
    config = DiffusionPolicyConfig.for_episodes(episodes, **overrides)
    data = WindowDataset(episodes, config.n_obs_steps, config.horizon, config.obs_keys, config.image_keys)
    torch.manual_seed(args.seed)
    train(
        DiffusionPolicy(config),
        data,
        TrainConfig(iterations=args.iterations, seed=args.seed),
        args.out,
        metadata={"task": task, **camera_metadata(episodes, config)},
    )
    print(
        f"trained on {len(episodes)} episodes ({len(data)} windows) of {task or 'an unnamed task'} for "
        f"{args.iterations} iterations, reading {list(config.obs_keys)}: {args.out}"
    )


def _obs_keys(args: argparse.Namespace, task: str | None, available: list[str]) -> list[str] | None:
    """--obs-keys, else the task's standard low-dim keys where the file has more (robomimic's full
    files carry joint and velocity keys that the evaluation envs do not give)."""
    if args.obs_keys:
        return args.obs_keys.split(",")
    from sime.envs.robomimic import TASKS, low_dim_keys

    if task in TASKS and set(low_dim_keys(task)) < set(available):
        return list(low_dim_keys(task))
    return None


def _rollouts(args: argparse.Namespace, exploration: Exploration, store_path: Path | None):
    from sime.diffusion import load_policy
    from sime.diffusion.train import checkpoint_metadata
    from sime.envs import canonical_task, rollout_env_factory
    from sime.envs.demos import env_args_for
    from sime.rollout import collect
    from sime.storage import EpisodeStore

    task = canonical_task(args.task)
    trained = checkpoint_metadata(args.policy)
    if trained.get("task") and canonical_task(trained["task"]) != task:
        raise ValueError(f"{args.policy} was trained on {trained['task']}, not {task}")
    # an image policy's envs render what it was trained on
    cameras, image_size = trained.get("cameras", ()), trained.get("image_size", 84)
    store = EpisodeStore(store_path, env_args_for(task, cameras, image_size)) if store_path else None
    episodes = collect(
        load_policy(args.policy),
        rollout_env_factory(task, args.max_episode_steps, cameras, image_size),
        args.states,
        args.attempts,
        exploration,
        args.seed,
        store,
        num_envs=args.num_envs,
        **_backend(args),
    )
    if store is not None:
        store.consolidate()
    return episodes


def cmd_collect(args: argparse.Namespace) -> None:
    from sime.metrics import success_summary

    episodes = _rollouts(args, _exploration(args), args.out)
    print(json.dumps({k: v for k, v in success_summary(episodes).items() if k != "per_state_successes"}))


def cmd_eval(args: argparse.Namespace) -> None:
    from sime.metrics import success_summary

    summary = success_summary(_rollouts(args, Exploration(), None))
    print(
        f"success {summary['success_rate']:.3f} over {summary['states']} states x {summary['attempts']} attempts "
        f"(state seed {args.seed})"
    )


def cmd_select(args: argparse.Namespace) -> None:
    from sime.storage import read_env_args, read_hdf5, write_hdf5
    from sime.value import mask_segments

    episodes = read_hdf5(args.episodes)
    demos = read_hdf5(args.demos) if args.demos else []
    config = ImproveConfig(
        selection=args.selection, threshold=args.threshold, intra="iql" if args.intra == "iql" else "none", beta=args.beta
    )
    chosen = config.selector(episodes, demos)(episodes)
    if args.intra == "mask":
        annotations = {tuple(map(int, k.split(":"))): v for k, v in json.loads(Path(args.mask_file).read_text()).items()}
        chosen = mask_segments(annotations)(chosen)
    # intra-demo selection returns weighted copies: match them back by key
    by_key = {ep.key: ep for ep in chosen}
    out = [by_key.get(ep.key, ep) for ep in episodes]
    indices = [i for i, ep in enumerate(episodes) if ep.key in by_key]
    write_hdf5(args.out, out, read_env_args(args.episodes), masks={args.mask: indices})
    print(f"kept {len(indices)} of {len(episodes)} episodes as mask/{args.mask} in {args.out}")


def improve_config(args: argparse.Namespace) -> ImproveConfig:
    """The run's config: the protocol's, then --config, then --set, then the setting flags."""
    from sime.envs import canonical_task
    from sime.protocol import merge, paper_config

    overrides = _read_json(args.config.read_text(), str(args.config)) if args.config else {}
    extra = _read_json(args.set, "--set")
    if not isinstance(extra, dict) or not isinstance(overrides, dict):
        raise ValueError(f"--set must be a JSON object of settings, got {args.set}")
    overrides = merge(merge(overrides, extra), _setting_flags(args))
    if "task" in overrides:
        overrides["task"] = canonical_task(overrides["task"])
    if args.protocol == "paper":
        return paper_config(overrides.pop("task", ImproveConfig.task), overrides)
    return from_dict(ImproveConfig, overrides)


def _read_json(text: str, what: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        raise ValueError(f"{what} is not valid JSON ({err}): {text[:80]!r}") from None


def cmd_improve(args: argparse.Namespace) -> None:
    from sime.loop import run_improve
    from sime.report import result_table, write_report

    config = improve_config(args)
    results = run_improve(config, args.out, parallel_arms=args.parallel_arms, **_backend(args))
    write_report(args.out)
    print(result_table(results))
    print(f"\nresults, checkpoints, episodes and plots in {args.out}")


def cmd_report(args: argparse.Namespace) -> None:
    from sime.report import comparison_table, write_report

    for run in args.run:
        print(write_report(run), end="\n\n")
    if len(args.run) > 1:
        print(comparison_table(args.run))


def cmd_status(args: argparse.Namespace) -> None:
    from sime.report import run_status

    print(run_status(args.run))


def cmd_tasks(args: argparse.Namespace) -> None:
    from sime.envs import all_tasks, env_id
    from sime.envs.experts import make_expert

    tasks = all_tasks()
    name_width, id_width = max(map(len, tasks)), max(len(env_id(t)) for t in tasks)
    print(f"{'task':<{name_width}}  {'gymnasium id':<{id_width}}  scripted strategies")
    for task in tasks:
        try:
            strategies = ", ".join(make_expert(task).strategies)
        except ValueError:
            strategies = "(no expert: bring robomimic demos)"
        print(f"{task:<{name_width}}  {env_id(task):<{id_width}}  {strategies}")


# --- the parser ---------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sime", description="Policy self-improvement with modal-level exploration")
    parser.add_argument("--version", action="version", version=f"sime {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("demos", help="write scripted-expert demonstrations to a robomimic HDF5 file")
    p.add_argument("task", help="a task with a scripted expert (`sime tasks`)")
    p.add_argument("-n", "--count", type=int, default=10, help="demonstrations (default: %(default)s)")
    p.add_argument("-o", "--out", type=Path, required=True, help="HDF5 file to write")
    p.add_argument("--seed", type=int, default=0, help="seed of the initial states (default: %(default)s)")
    p.add_argument(
        "--strategies",
        default="by_state",
        choices=typing.get_args(DemoStrategies),
        help=field_docs(ImproveConfig)["demo_strategies"],
    )
    p.add_argument(
        "--cameras",
        default="",
        help="comma-separated cameras to record as <camera>_image (robosuite: agentview,robot0_eye_in_hand; "
        "Meta-World: corner,topview,gripperPOV,...)",
    )
    p.add_argument("--image-size", type=int, default=84, help="camera image height and width (default: %(default)s)")
    p.set_defaults(func=cmd_demos)

    p = sub.add_parser("train", help="train a diffusion policy on a robomimic HDF5 file")
    p.add_argument("data", type=Path, help="robomimic HDF5 file (from `sime demos`, or robomimic's own)")
    p.add_argument("-o", "--out", type=Path, required=True, help="checkpoint (resumed if it exists)")
    p.add_argument("--iterations", type=int, default=2000, help="training steps (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="training seed (default: %(default)s)")
    p.add_argument("--filter-key", default=None, help="train on mask/<key> only")
    p.add_argument("--obs-keys", help="comma-separated observation keys (default: the task's standard low-dim keys)")
    p.add_argument("--policy", default="{}", help="policy settings as JSON, e.g. '{\"down_dims\": [256, 512, 1024]}'")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("collect", help="roll a policy out N attempts per initial state into an episode file")
    _add_rollout(
        p, collection_seed(0), "seed of the initial states (default: %(default)s, round 0's collection states of `sime improve`)"
    )
    _add_exploration(p, default_kind="modal")
    p.add_argument("-o", "--out", type=Path, required=True, help="episode file (resumed if it exists)")
    p.set_defaults(func=cmd_collect)

    p = sub.add_parser("select", help="inter-demo selection, written as a mask/<name> filter key")
    p.add_argument("episodes", type=Path, help="episode file from `sime collect`")
    p.add_argument("-o", "--out", type=Path, required=True, help="HDF5 file to write, with the mask")
    p.add_argument(
        "--selection", default="inter_demo", choices=typing.get_args(SelectionName), help=field_docs(ImproveConfig)["selection"]
    )
    p.add_argument("--threshold", type=float, default=0.5, help="θ: keep successes of states with success rate < θ")
    p.add_argument("--mask", default="selected", help="name of the mask (default: %(default)s)")
    p.add_argument("--intra", default="none", choices=["none", "iql", "mask"], help="intra-demo selection")
    p.add_argument("--demos", type=Path, help="demonstrations IQL also learns from (--intra iql)")
    p.add_argument("--beta", type=float, default=3.0, help="β of w = exp((V_{t+H} - V_t)/β)")
    p.add_argument("--mask-file", type=Path, help='JSON {"state:attempt": [[start, stop], ...]} of kept frames (--intra mask)')
    p.set_defaults(func=cmd_select)

    p = sub.add_parser("eval", help="success rate of a policy over states x attempts (no exploration)")
    _add_rollout(p, EVAL_SEED, "seed of the initial states (default: %(default)s, the held-out states of `sime improve`'s table)")
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser(
        "improve",
        help="run the whole SIME loop into a folder (resumes)",
        usage="sime improve [--protocol {default,paper}] [--config FILE] [--set JSON] [--out DIR] [--ray [ADDRESS]] [--parallel-arms] [--SETTING VALUE ...]",
    )
    p.add_argument(
        "--protocol",
        choices=["default", "paper"],
        default="default",
        help="paper: the authors' released settings (sime/protocol.py); --config, --set and the setting "
        "flags merge on top, field by field",
    )
    p.add_argument("--config", type=Path, help="JSON file of settings")
    p.add_argument("--set", default="{}", help='more settings as JSON, e.g. \'{"rounds": 2, "train": {"iterations": 500}}\'')
    p.add_argument("--out", type=Path, default=Path("runs/improve"), help="run folder (default: %(default)s)")
    p.add_argument(
        "--parallel-arms",
        action="store_true",
        help="after pi0, play each arm in its own process (same results; the arms at once on 2 cores)",
    )
    _add_ray(p)
    _add_settings(p)
    p.set_defaults(func=cmd_improve)

    p = sub.add_parser(
        "report", help="rebuild the tables and plots of run folders; with several, compare them (selection or ablation table)"
    )
    p.add_argument("run", type=Path, nargs="+", help="run folders of `sime improve`")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("status", help="what a run folder holds and how far it got")
    p.add_argument("run", type=Path, help="run folder of `sime improve`")
    p.set_defaults(func=cmd_status)

    p = sub.add_parser("tasks", help="list the tasks, their gymnasium ids and scripted strategies")
    p.set_defaults(func=cmd_tasks)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        args.func(args)
    except KeyboardInterrupt:
        print(f"\nsime {args.command}: interrupted; {RUN_HINT}", file=sys.stderr)
        return 130
    except (ValueError, FileNotFoundError, KeyError) as err:
        print(f"sime {args.command}: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
