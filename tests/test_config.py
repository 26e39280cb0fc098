"""The typed settings tree: conversion from JSON, errors that name the field, and the CLI built on it."""

import dataclasses
import json

import pytest
from hypothesis import given
from hypothesis import settings as hsettings
from hypothesis import strategies as st

from sime.cli import build_parser, main
from sime.config import ImproveConfig, differences, from_dict, settings
from sime.exploration import ExplorationSampler
from sime.rollout import Exploration

BAD = [
    ('{"bogus": 1}', "unknown setting 'bogus'"),
    ('{"train": {"iterations": "300"}}', "train.iterations must be int, got '300'"),
    ('{"train": {"iters": 300}}', "unknown setting 'train.iters'"),
    ('{"seeds": 0}', "seeds must be a list"),
    ("[1, 2]", "--set must be a JSON object"),
    ('{"policy": {"hrzn": 16}}', "unknown setting 'policy.hrzn'"),
    ('{"policy": {"horizon": "16"}}', "policy.horizon must be int"),
    ('{"exploration": {"kind": "bogus"}}', "exploration.kind must be one of"),
    ('{"exploration": {"noise_scale": true}}', "exploration.noise_scale must be float"),
    ('{"iql": {"hidden": [300, "x"]}}', r"iql.hidden\[1\] must be int"),
    ('{"arms": ["sime", "other"]}', r"arms\[1\] must be one of"),
    ('{"train": {"betas": [0.9]}}', "train.betas must be a list of 2 values"),
    ('{"task": "Reach-v3"}', "did you mean 'reach-v3'"),
    ("{bad", "--set is not valid JSON"),
    ('{"finetune_iterations": 500}', "finetune_iterations needs finetune and a positive count, got 500"),
    ('{"finetune": true, "finetune_iterations": 0}', "finetune_iterations needs finetune and a positive count, got 0"),
    ('{"keep_normalizers": true}', "keep_normalizers needs finetune"),
    ('{"demo_share": 1.0}', "demo_share must lie strictly between 0 and 1 .null: no share., got 1.0"),
]


@pytest.mark.parametrize("text, message", BAD)
def test_bad_settings_fail_with_a_message_that_names_the_field_and_write_nothing(tmp_path, capsys, text, message):
    out = tmp_path / "run"
    assert main(["improve", "--out", str(out), "--set", text]) == 2
    err = capsys.readouterr().err
    assert err.startswith("sime improve: ") and "Traceback" not in err
    assert __import__("re").search(message, err), err
    assert not out.exists()


def test_a_bad_task_does_not_poison_the_folder_and_a_changed_config_names_its_fields(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["improve", "--out", str(out), "--task", "Reach-v3"]) == 2
    assert not out.exists()
    from sime.loop import ImproveRun

    ImproveRun(from_dict(ImproveConfig, {"task": "sime/MetaWorld-reach-v3"}), out, progress=False)  # the gym id works
    assert json.loads((out / "config.json").read_text())["task"] == "reach-v3"
    with pytest.raises(ValueError, match=r"another config \(demos: 5 -> 6; train.iterations: 1000 -> 10\)"):
        ImproveRun(from_dict(ImproveConfig, {"demos": 6, "train": {"iterations": 10}}), out, progress=False)


@st.composite
def configs(draw):
    return from_dict(
        ImproveConfig,
        {
            "demos": draw(st.integers(1, 50)),
            "seeds": draw(st.lists(st.integers(0, 9), min_size=1, max_size=4)),
            "threshold": draw(st.floats(0, 1)),
            "selection": draw(st.sampled_from(["inter_demo", "successes", "random"])),
            "exploration": {
                "kind": draw(st.sampled_from(["modal", "ddim", "action"])),
                "noise_scale": draw(st.floats(0, 2)),
                "schedule": draw(st.sampled_from(["annealed", "reversed", "constant"])),
            },
            "train": {"iterations": draw(st.integers(1, 10**5)), "betas": [draw(st.floats(0, 0.99)), 0.999]},
            "policy": draw(
                st.fixed_dictionaries(
                    {}, optional={"denoiser": st.sampled_from(["unet", "mlp"]), "horizon": st.sampled_from([8, 16, 20])}
                )
            ),
            "max_episode_steps": draw(st.none() | st.integers(1, 1000)),
            "max_selected": draw(st.none() | st.integers(0, 100)),
            "length_cap": draw(st.none() | st.floats(0.1, 10)),
            "draw_seed": draw(st.integers(0, 2**31)),
            "retrain_offset": draw(st.integers(0, 2**31)),
        },
    )


@hsettings(max_examples=50, deadline=None)
@given(configs())
def test_config_json_round_trips_exactly(config):
    text = json.dumps(config.to_dict())
    back = from_dict(ImproveConfig, json.loads(text))
    assert back == config and not differences(back.to_dict(), config.to_dict())


def test_python_callers_may_pass_json_values_too():
    config = ImproveConfig(exploration={"kind": "ddim"}, train={"iterations": 7}, seeds=[1, 2])
    assert config.exploration == Exploration("ddim") and config.train.iterations == 7 and config.seeds == (1, 2)


def test_noise_scale_defaults_agree_everywhere():
    """Defect: 0.01 in Exploration and ExplorationSampler but 0.1 in the CLI and ImproveConfig."""
    import inspect

    sampler = inspect.signature(ExplorationSampler).parameters["noise_scale"].default
    collect = build_parser().parse_args(["collect", "p.pt", "Lift", "-o", "x.hdf5"])
    assert sampler == Exploration().noise_scale == ImproveConfig().exploration.noise_scale
    assert vars(collect)["explore:noise_scale"] == Exploration().noise_scale
    assert vars(collect)["explore:noise_units"] == ImproveConfig().exploration.noise_units == "raw"


def test_improve_help_lists_every_setting_with_its_default(capsys):
    with pytest.raises(SystemExit):
        main(["improve", "--help"])
    text = capsys.readouterr().out
    for s in settings():
        assert f"--{s.name}" in text
    flat = " ".join(text.split())
    assert "--train.iterations VALUE gradient steps (the released code: 100,000). (default: 1000)" in flat
    assert ":class:" not in text


def test_setting_flags_merge_over_set_and_the_protocol(tmp_path):
    from sime.cli import improve_config

    args = build_parser().parse_args(
        [
            "improve",
            "--protocol",
            "paper",
            "--task",
            "sime/Lift-v0",
            "--set",
            '{"train": {"iterations": 50, "lr": 0.01}}',
            "--train.iterations",
            "7",
            "--seeds",
            "[3]",
            "--policy.denoiser",
            "mlp",
        ]
    )
    config = improve_config(args)
    assert (config.task, config.demos, config.train.iterations, config.train.lr, config.seeds) == ("Lift", 10, 7, 0.01, (3,))
    assert config.policy == {"n_obs_steps": 1, "horizon": 20, "n_action_steps": 20, "denoiser": "mlp"}


def test_version_tasks_and_positional_help(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0 and capsys.readouterr().out.startswith("sime ")
    assert main(["tasks"]) == 0
    listing = capsys.readouterr().out
    assert "sime/Lift-v0" in listing and "left, right" in listing and "sime/MetaWorld-reach-wall-v3" in listing
    rows = listing.splitlines()
    assert len({row.index("sime/") for row in rows[1:]}) == 1  # one column, however long a task's name
    with pytest.raises(SystemExit):
        main(["eval", "--help"])
    text = capsys.readouterr().out
    assert "checkpoint from" in text and "1000003" in text  # the improve table's evaluation states


def test_settings_docs_cover_every_field():
    assert all(s.doc for s in settings()), [s.name for s in settings() if not s.doc]
    assert {s.name for s in settings()} >= {f"train.{f.name}" for f in dataclasses.fields(type(ImproveConfig().train))}
