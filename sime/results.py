"""The schema of a run's ``results.json``, typed, with one numbering of rounds.

Round r is the policy π_r: round 0 is π0 (arm ``"init"``), trained on the demonstrations;
round r ≥ 1 holds each arm's π_r, trained on the demonstrations ∪ what was selected from
the collections of rounds 0..r−1. A collection is numbered by the policy that made it:
``seed<s>/round<r>/<arm>/collect.hdf5`` was collected by π_r (π0 for r = 0) with the arm's
exploration, and it is reported as ``collected`` in round r + 1, beside the policy it
trained. Every policy's checkpoint and evaluations live in ``seed<s>/round<r>/<arm>/``
(:func:`policy_folder`; code names these paths through it and the file names below).

    results["seeds"]["0"]["rounds"][0]["init"]["eval"]["success_rate"]       # π0, held out
    results["seeds"]["0"]["rounds"][1]["sime"]["collected"]["success_rate"]  # π0's SIME rollouts
    results["summary"]["table"]                                             # mean ± std over seeds
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, TypedDict

# The files of a policy's folder (:func:`policy_folder`).
POLICY = "policy.pt"
COLLECTION = "collect.hdf5"  # what this policy collected, for the next round
EVAL = "eval.hdf5"  # held out
EVAL_IN_SAMPLE = "eval_in_sample.hdf5"  # on round 0's collection states


def round_folder(seed: int | str, round_: int) -> Path:
    """The folder of round ``round_`` of training seed ``seed`` in a run folder, relative to it."""
    return Path(f"seed{seed}", f"round{round_}")


def policy_folder(seed: int | str, round_: int, arm: str) -> Path:
    """The folder of π_round of ``arm`` (``"init"`` for round 0) in a run folder, relative to it."""
    return round_folder(seed, round_) / arm


class Outcome(TypedDict):
    """Success of a set of episodes (:func:`sime.metrics.success_summary`)."""

    success_rate: float
    episodes: int
    states: int
    attempts: int
    per_state_successes: list[int]
    all_success: float
    all_failure: float


class Evaluation(Outcome, total=False):
    """Held-out success of a policy; ``in_sample``: on round 0's collection states, when measured."""

    in_sample: Outcome


class PolicyEntry(TypedDict):
    """π0 (round 0, arm ``"init"``): its evaluation only."""

    eval: Evaluation


class ArmEntry(PolicyEntry):
    """An arm's π_r, r ≥ 1, and the collection of round r − 1 that trained it."""

    collected: Outcome
    selected: int
    training_episodes: int


class SeedResult(TypedDict):
    """``rounds[0]`` is ``{"init": PolicyEntry}``; ``rounds[r]`` is ``{arm: ArmEntry}`` for r ≥ 1."""

    rounds: list[dict[str, Any]]


class SummaryRow(TypedDict, total=False):
    """One row of the paper's table: a (round, arm) policy over the training seeds."""

    round: int
    arm: str
    mean: float
    std: float
    per_seed: list[float]
    in_sample_mean: float
    collect_success: float  # rounds ≥ 1: success of the collection that trained it
    selected: list[int]  # rounds ≥ 1: episodes selected from it, per seed


class Results(TypedDict, total=False):
    """``results.json``: the config, per training seed (keyed by its string) the rounds, and the summary.

    The loop rewrites it after every finished round, so an unfinished run's file holds the
    rounds done so far and no ``summary``; the summary is added when every seed is done."""

    config: dict[str, Any]
    seeds: dict[str, SeedResult]
    summary: dict[str, list[SummaryRow]]


def policy_entry(results: Results, seed: str, round_: int, arm: str) -> PolicyEntry | ArmEntry:
    """The entry of π_round of ``arm`` (``"init"`` for round 0) under training seed ``seed``."""
    rounds = results["seeds"][seed]["rounds"]
    if not 0 <= round_ < len(rounds):
        raise KeyError(f"seed {seed} has rounds 0..{len(rounds) - 1}, not {round_}")
    return rounds[round_]["init" if round_ == 0 else arm]
