"""The settings of a ``sime improve`` run: one typed tree, read from JSON with errors that name the field.

:class:`ImproveConfig` is the root; :class:`~sime.rollout.Exploration`,
:class:`~sime.diffusion.TrainConfig` and :class:`~sime.value.IQLConfig` are its branches, and
``policy`` holds :class:`~sime.diffusion.DiffusionPolicyConfig` overrides (the sizes come from
the data). :func:`from_dict` builds any of these dataclasses from plain JSON values, checking
every key and type against the annotations; each field is documented once, in its class's
``Args:`` section, and the CLI's flags, ``--help``, validation and the saved ``config.json``
all come from those fields.

    >>> config = from_dict(ImproveConfig, {"task": "Lift", "train": {"iterations": 500}})
    >>> config.train.iterations, config.train.lr
    (500, 0.001)
    >>> from_dict(ImproveConfig, {"train": {"iters": 500}})
    Traceback (most recent call last):
    ...
    ValueError: unknown setting 'train.iters'; train takes: iterations, batch_size, lr, betas, weight_decay, warmup, grad_clip, ema_power, ema_max_decay, seed, checkpoint_every, precision, device, compile
"""

from __future__ import annotations

import dataclasses
import json
import re
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

from sime import selection
from sime.diffusion import DiffusionPolicyConfig, TrainConfig
from sime.episodes import Episode
from sime.rollout import Exploration
from sime.selection import Selector
from sime.value import IQLConfig, iql_weights

Selection = selection.SelectionName
Arm = Literal["baseline", "sime"]
DemoStrategies = Literal["by_state", "in_turn"]
IntraSelection = Literal["none", "iql"]
ARMS: tuple[Arm, ...] = typing.get_args(Arm)
# Sizes that DiffusionPolicyConfig.for_episodes reads from the data; not settings.
DATA_FIELDS = ("obs_dim", "action_dim")


@dataclasses.dataclass
class ImproveConfig:
    """Everything a ``sime improve`` run depends on; saved as ``config.json`` in the run folder.

    Args:
        task: a RoboMimic task (Lift, Can, Square, Transport, ToolHang) or a Meta-World v3 name.
        demos: scripted demonstrations π0 is trained on.
        demo_seed: seed of the demonstrations' initial states.
        demo_strategies: by_state: each demo's strategy follows its initial state, as a person's
            would; in_turn: the expert's strategies take turns whatever the state.
        rounds: self-improvement rounds.
        seeds: training seeds; each runs the whole loop.
        collect_states: initial states collected from per round.
        collect_attempts: attempts per collection state.
        eval_states: held-out evaluation states.
        eval_attempts: attempts per evaluation state.
        selection: inter_demo: successes of states with success rate < threshold; successes: all
            successes; random: that many successes drawn at random (the size-matched control).
        threshold: θ of inter-demo selection.
        max_selected: keep at most this many of the inter-demo stage's episodes, drawn at random
            (seed ``draw_seed``); null: all. Separates how much self-collected data is added from which.
        length_cap: keep a selected episode only if it has at most this many times the longest
            demo's steps (not in the paper; it drops successes reached late, after retries
            that π_{r+1} may imitate, e.g. Lift's regrasps near the limit); null: any length.
        draw_seed: seed of the random draws of selection ``random`` and of ``max_selected``: a
            second draw of the same size tells which episodes were drawn from how many.
        retrain_offset: added to the training seed of every π_{r≥1} (its init, batches and diffusion
            noise; not the states or noise it is evaluated with): a second offset retrains on the
            same data, which measures how far training alone moves π_{r+1}.
        intra: iql: intra-demo weights w = exp((V_{t+H} − V_t)/β) on the selected data.
        iql: settings of the IQL value functions (intra = iql).
        beta: β of the intra-demo weights.
        exploration: how the SIME arm explores while collecting.
        baseline: how the baseline arm explores while collecting.
        finetune: start π_{r+1} from π_r's weights instead of from scratch.
        finetune_iterations: with ``finetune``, the steps of each π_{r+1} (π0 still trains
            ``train.iterations``); null: ``train.iterations``.
        keep_normalizers: with ``finetune``, π_{r+1} keeps π_r's observation and action
            normalizers instead of refitting them on the demos and selected data; refitting
            remaps every input and target the starting weights learned on.
        demo_share: the share of each training batch of π_{r≥1} drawn from the demos, the rest
            from the selected episodes; null (the paper): every window alike, so the demos'
            share shrinks as selected episodes accumulate.
        train: optimization settings of every policy.
        policy: DiffusionPolicyConfig overrides, e.g. {"denoiser": "mlp", "horizon": 20}.
        max_episode_steps: episode limit; null: the task's own.
        cameras: cameras recorded as ``<camera>_image`` in demos and rollouts (robosuite:
            agentview, robot0_eye_in_hand; Meta-World: corner, topview, ...); the policy then
            encodes each with its own ResNet-18. Empty: low-dim state only.
        image_size: height and width of each camera image.
        num_envs: simulator worker processes.
        arms: arms to run; ["sime"] for an ablation that shares its baseline with another run.
        in_sample_eval: also evaluate on round 0's collection states, as the released code does.
        early_stop: end a collection state's attempts once inter-demo selection can no longer keep
            it (success rate sure to be ≥ θ); such states then have fewer collected episodes, so
            collection success is reported over the attempts played. Only with inter_demo selection.
    """

    task: str = "reach-v3"
    demos: int = 5
    demo_seed: int = 0
    demo_strategies: DemoStrategies = "by_state"
    rounds: int = 1
    seeds: tuple[int, ...] = (0,)
    collect_states: int = 10
    collect_attempts: int = 5
    eval_states: int = 10
    eval_attempts: int = 5
    selection: Selection = "inter_demo"
    threshold: float = 0.5
    max_selected: int | None = None
    length_cap: float | None = None
    draw_seed: int = 0
    retrain_offset: int = 0
    intra: IntraSelection = "none"
    iql: IQLConfig = dataclasses.field(default_factory=IQLConfig)
    beta: float = 3.0
    exploration: Exploration = dataclasses.field(default_factory=lambda: Exploration("modal"))
    baseline: Exploration = dataclasses.field(default_factory=Exploration)
    finetune: bool = False
    finetune_iterations: int | None = None
    keep_normalizers: bool = False
    demo_share: float | None = None
    train: TrainConfig = dataclasses.field(default_factory=lambda: TrainConfig(iterations=1000, lr=1e-3))
    policy: dict[str, Any] = dataclasses.field(default_factory=dict)
    max_episode_steps: int | None = None
    cameras: tuple[str, ...] = ()
    image_size: int = 84
    num_envs: int = 8
    arms: tuple[Arm, ...] = ARMS
    in_sample_eval: bool = False
    early_stop: bool = False

    def __post_init__(self) -> None:
        # Python callers may pass JSON values (dicts, lists) too: one conversion for both paths.
        for key, value in check_overrides(type(self), vars(self)).items():
            setattr(self, key, value)
        for name in ("demos", "rounds", "collect_states", "collect_attempts", "eval_states", "eval_attempts", "num_envs"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")
        if not self.seeds:
            raise ValueError("seeds must name at least one training seed")
        if not self.arms or len(set(self.arms)) != len(self.arms):
            raise ValueError(f"arms must be distinct names from {list(ARMS)}, got {list(self.arms)}")
        if self.beta <= 0:
            raise ValueError(f"beta must be positive, got {self.beta!r}")
        if not 0 <= self.threshold <= 1:
            raise ValueError(f"threshold must be in [0, 1], got {self.threshold!r}")
        if self.max_selected is not None and self.max_selected < 0:
            raise ValueError(f"max_selected must be a non-negative count or null, got {self.max_selected!r}")
        if self.length_cap is not None and not self.length_cap > 0:
            raise ValueError(f"length_cap must be a positive multiple of the longest demo or null, got {self.length_cap!r}")
        for name in ("draw_seed", "retrain_offset"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be a non-negative int, got {getattr(self, name)!r}")
        if self.early_stop and self.selection != "inter_demo":
            raise ValueError(
                f"early_stop needs selection 'inter_demo' (it cannot change what SR < θ keeps), got {self.selection!r}"
            )
        if self.image_size < 8:
            raise ValueError(f"image_size must be at least 8, got {self.image_size!r}")
        raw = [
            arm
            for arm, e in (("exploration", self.exploration), ("baseline", self.baseline))
            if e.kind == "modal" and e.noise_units == "raw"
        ]
        if self.cameras and raw:
            raise ValueError(
                f"{raw[0]}.noise_units 'raw' puts σ on raw low-dim state, which an image policy's z does not hold; "
                "with cameras use 'normalized' (the paper protocol's image σ: 0.5 on the whole z)"
            )
        if self.max_episode_steps is not None and self.max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be positive, got {self.max_episode_steps!r}")
        if self.finetune_iterations is not None and (not self.finetune or self.finetune_iterations < 1):
            raise ValueError(f"finetune_iterations needs finetune and a positive count, got {self.finetune_iterations!r}")
        if self.keep_normalizers and not self.finetune:
            raise ValueError("keep_normalizers needs finetune: a policy trained from scratch has no normalizers to keep")
        if self.demo_share is not None and not 0 < self.demo_share < 1:
            raise ValueError(f"demo_share must lie strictly between 0 and 1 (null: no share), got {self.demo_share!r}")
        self.policy = check_overrides(DiffusionPolicyConfig, self.policy, "policy", exclude=DATA_FIELDS)

    @property
    def horizon(self) -> int:
        """H of the policies this run trains."""
        return self.policy.get("horizon", DiffusionPolicyConfig.horizon)

    def selector(self, reference: Sequence[Episode], demos: Sequence[Episode] = ()) -> Selector:
        """F: the inter-demo stage named by ``selection`` (the random control is size-matched to
        SR < θ on ``reference``), without episodes over ``length_cap`` × the longest of ``demos``,
        capped at ``max_selected``; then, with ``intra="iql"``, IQL segment weights fitted on
        ``demos`` ∪ the selection (paper, Method, "Intra-demo selection")."""
        inter = selection.by_name(self.selection, self.threshold, reference, seed=self.draw_seed)
        if self.length_cap is not None:
            if not demos:
                raise ValueError("length_cap is a multiple of the longest demo: the selector needs the demos")
            longest = max(len(d) for d in demos)
            inter = selection.compose(inter, selection.no_longer_than(max(1, int(self.length_cap * longest))))
        if self.max_selected is not None:
            inter = selection.compose(inter, selection.at_most(self.max_selected, seed=self.draw_seed))
        if self.intra == "none":
            return inter
        return selection.compose(inter, iql_weights(demos, self.iql, horizon=self.horizon, beta=self.beta))

    def iterations(self, round_: int) -> int:
        """Training steps of round ``round_``'s policy (π0: round 0)."""
        if round_ > 0 and self.finetune_iterations is not None:
            return self.finetune_iterations
        return self.train.iterations

    def evaluation_stores(self) -> dict[str, int]:
        """The episode stores an evaluated policy's folder gets (``<name>.hdf5``) and how many
        episodes each holds once complete."""
        stores = {"eval": self.eval_states * self.eval_attempts}
        if self.in_sample_eval:
            stores["eval_in_sample"] = self.collect_states * self.eval_attempts
        return stores

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON values, as saved in ``config.json``."""
        return json.loads(json.dumps(dataclasses.asdict(self)))

    @classmethod
    def from_file(cls, path: str | Path) -> ImproveConfig:
        """Read a ``config.json``; fields it lacks take their defaults."""
        try:
            data = json.loads(Path(path).read_text())
        except json.JSONDecodeError as err:
            raise ValueError(f"{path} is not valid JSON: {err}") from None
        return from_dict(cls, data)


# --- conversion from JSON values -------------------------------------------------------------
def from_dict(cls: type, data: Any, where: str = "") -> Any:
    """An instance of dataclass ``cls`` from ``data``, a mapping of JSON values; fields it lacks take
    their defaults. Unknown keys and wrong types raise ``ValueError`` naming the dotted field."""
    if isinstance(data, cls):
        return data
    if not isinstance(data, Mapping):
        raise ValueError(f"{where or 'the config'} must be a JSON object of settings, got {data!r}")
    kwargs = check_overrides(cls, data, where)
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{where}: {err}" if where else str(err)) from None


def check_overrides(cls: type, data: Mapping[str, Any], where: str = "", exclude: tuple[str, ...] = ()) -> dict[str, Any]:
    """``data`` as keyword arguments of dataclass ``cls``, each converted to its field's type."""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.name not in exclude}
    out = {}
    for key, value in data.items():
        if key not in fields:
            raise ValueError(f"unknown setting {_join(where, key)!r}; {where or 'the config'} takes: {', '.join(fields)}")
        default = _default(fields[key])
        if dataclasses.is_dataclass(default) and isinstance(value, Mapping):
            # a partial branch overrides the field's default ({"train": {"iterations": 5}} keeps its lr)
            value = {**{f.name: getattr(default, f.name) for f in dataclasses.fields(default)}, **value}
        out[key] = _convert(hints[key], value, _join(where, key))
    return out


def _default(field: dataclasses.Field) -> Any:
    if field.default_factory is not dataclasses.MISSING:
        return field.default_factory()
    return None if field.default is dataclasses.MISSING else field.default


def _convert(tp: Any, value: Any, where: str) -> Any:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, where)
    if tp is Any:
        return value
    if origin is Literal:
        if value not in args:
            raise ValueError(f"{where} must be one of {list(args)}, got {value!r}")
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        return _convert(next(a for a in args if a is not type(None)), value, where)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{where} must be a list, got {value!r}")
        items = args[:1] * len(value) if len(args) == 2 and args[1] is Ellipsis else args
        if len(items) != len(value):
            raise ValueError(f"{where} must be a list of {len(items)} values, got {value!r}")
        return tuple(_convert(t, v, f"{where}[{i}]") for i, (t, v) in enumerate(zip(items, value)))
    if origin is dict:
        if not isinstance(value, Mapping):
            raise ValueError(f"{where} must be a JSON object, got {value!r}")
        return dict(value)
    return _scalar(tp, value, where)


def _scalar(tp: type, value: Any, where: str) -> Any:
    ok = {
        bool: isinstance(value, bool),
        str: isinstance(value, str),
        int: isinstance(value, int) and not isinstance(value, bool),
        float: isinstance(value, (int, float)) and not isinstance(value, bool),
    }
    if tp not in ok:
        raise TypeError(f"{where}: no JSON conversion for type {tp!r}")
    if not ok[tp]:
        raise ValueError(f"{where} must be {tp.__name__}, got {value!r} ({type(value).__name__})")
    return float(value) if tp is float else value


def _join(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


# --- comparing and describing ------------------------------------------------------------------
def differences(a: Mapping[str, Any], b: Mapping[str, Any], where: str = "") -> list[str]:
    """Dotted names of the settings whose values differ between two JSON trees."""
    out = []
    for key in sorted(set(a) | set(b)):
        x, y = a.get(key), b.get(key)
        if isinstance(x, Mapping) and isinstance(y, Mapping):
            out += differences(x, y, _join(where, key))
        elif x != y:
            out.append(f"{_join(where, key)}: {json.dumps(x)} -> {json.dumps(y)}")
    return out


def field_docs(cls: type) -> dict[str, str]:
    """Each field's one-paragraph doc from the ``Args:`` section of ``cls``'s docstring."""
    text = (cls.__doc__ or "").split("Args:", 1)
    docs: dict[str, str] = {}
    if len(text) == 2:
        for match in re.finditer(r"^ {8}(\w+): (.*?)(?=^ {8}\w+: |\Z)", text[1], re.S | re.M):
            docs[match.group(1)] = " ".join(match.group(2).split())
    return docs


@dataclasses.dataclass(frozen=True)
class Setting:
    """One leaf of the settings tree: ``name`` is dotted (``train.iterations``)."""

    name: str
    type: Any
    default: Any
    doc: str


def settings(cls: type = ImproveConfig, instance: Any = None, where: str = "") -> list[Setting]:
    """Every leaf setting of the tree under ``cls``, with its default (from ``instance`` if given)
    and doc; ``ImproveConfig.policy``'s leaves are DiffusionPolicyConfig's, less the data sizes."""
    instance = instance if instance is not None else cls()
    hints, docs = typing.get_type_hints(cls), field_docs(cls)
    out = []
    for f in dataclasses.fields(cls):
        name, value = _join(where, f.name), getattr(instance, f.name)
        if dataclasses.is_dataclass(value):
            out += settings(type(value), value, name)
        elif cls is ImproveConfig and f.name == "policy":
            out += _policy_settings(value, name)
        else:
            out.append(Setting(name, hints[f.name], value, docs.get(f.name, "")))
    return out


def _policy_settings(overrides: Mapping[str, Any], where: str) -> list[Setting]:
    hints, docs = typing.get_type_hints(DiffusionPolicyConfig), field_docs(DiffusionPolicyConfig)
    return [
        Setting(_join(where, f.name), hints[f.name], overrides.get(f.name, f.default), docs.get(f.name, ""))
        for f in dataclasses.fields(DiffusionPolicyConfig)
        if f.name not in DATA_FIELDS
    ]


def nest(flat: Mapping[str, Any]) -> dict[str, Any]:
    """``{"train.iterations": 5}`` → ``{"train": {"iterations": 5}}``."""
    out: dict[str, Any] = {}
    for name, value in flat.items():
        *parents, leaf = name.split(".")
        node = out
        for parent in parents:
            node = node.setdefault(parent, {})
        node[leaf] = value
    return out
