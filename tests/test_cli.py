import subprocess
import sys

import pytest

from sime.cli import build_parser, main

COMMANDS = ["demos", "train", "collect", "select", "eval", "improve", "report"]


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_has_help(command, capsys):
    with pytest.raises(SystemExit) as exit_:
        build_parser().parse_args([command, "--help"])
    assert exit_.value.code == 0 and command in capsys.readouterr().out


def test_bad_values_fail_with_a_message_and_no_work(tmp_path, capsys):
    assert main(["improve", "--out", str(tmp_path / "run"), "--set", '{"collect_attempts": 0}']) == 2
    assert "collect_attempts" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()
    assert main(["report", str(tmp_path)]) == 2


def test_select_writes_a_mask(tmp_path):
    import numpy as np

    from sime import Episode
    from sime.storage import read_hdf5, write_hdf5

    eps = [
        Episode({"o": np.zeros((2, 1))}, np.zeros((2, 1)), success=s, initial_state_id=i // 2, attempt=i % 2)
        for i, s in enumerate([True, False, True, True])
    ]
    write_hdf5(tmp_path / "eps.hdf5", eps)
    assert main(["select", str(tmp_path / "eps.hdf5"), "-o", str(tmp_path / "sel.hdf5"), "--threshold", "0.6"]) == 0
    kept = read_hdf5(tmp_path / "sel.hdf5", filter_key="selected")
    assert [(e.initial_state_id, e.attempt) for e in kept] == [(0, 0)]


def test_module_entry_point():
    out = subprocess.run([sys.executable, "-m", "sime.cli", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "improve" in out.stdout


def test_select_with_manual_mask(tmp_path):
    import json

    import numpy as np

    from sime import Episode
    from sime.storage import read_hdf5, write_hdf5

    eps = [Episode({"o": np.zeros((6, 1))}, np.zeros((6, 1)), success=True, initial_state_id=i) for i in range(2)]
    write_hdf5(tmp_path / "eps.hdf5", eps)
    (tmp_path / "cuts.json").write_text(json.dumps({"1:0": [[0, 2], [4, 6]]}))
    args = [
        "select",
        str(tmp_path / "eps.hdf5"),
        "-o",
        str(tmp_path / "sel.hdf5"),
        "--selection",
        "successes",
        "--intra",
        "mask",
        "--mask-file",
        str(tmp_path / "cuts.json"),
    ]
    assert main(args) == 0
    back = read_hdf5(tmp_path / "sel.hdf5", filter_key="selected")
    assert back[0].mask is None and back[1].mask.tolist() == [True, True, False, False, True, True]


def test_paper_protocol_validates_its_overrides_before_any_work(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["improve", "--protocol", "paper", "--task", "Lift", "--out", str(out), "--set", '{"collect_attempts": 0}']) == 2
    assert "collect_attempts" in capsys.readouterr().err and not out.exists()


def _full_robomimic_file(path):
    """A robomimic-style Lift file that carries more keys than the evaluation env gives, as real ones do."""
    import numpy as np

    from sime import Episode
    from sime.envs import make_env
    from sime.storage import write_hdf5

    env = make_env("Lift")
    spaces = dict(env.observation_space.spaces)
    env.close()
    rng = np.random.default_rng(0)
    extra = {"robot0_joint_pos": (7,), "robot0_eef_vel_ang": (3,)}
    shapes = {**{k: s.shape for k, s in spaces.items()}, **extra}
    eps = [
        Episode(
            {k: rng.normal(size=(30, *shape)) for k, shape in shapes.items()},
            rng.uniform(-1, 1, (30, 7)),
            success=True,
            initial_state_id=i,
        )
        for i in range(2)
    ]
    write_hdf5(path, eps, env_args={"env_name": "Lift", "type": 1, "env_kwargs": {}})
    return list(spaces)


TINY = '{"down_dims": [8, 16], "step_embed_dim": 8, "horizon": 8, "n_action_steps": 4}'


def test_train_reads_the_task_keys_of_a_full_robomimic_file_and_eval_checks_the_task(tmp_path, capsys):
    pytest.importorskip("robosuite")
    from sime.diffusion.train import checkpoint_metadata

    keys = _full_robomimic_file(tmp_path / "lift.hdf5")
    ckpt = tmp_path / "p.pt"
    assert main(["train", str(tmp_path / "lift.hdf5"), "-o", str(ckpt), "--iterations", "2", "--policy", TINY]) == 0
    meta = checkpoint_metadata(ckpt)
    assert meta["task"] == "Lift" and list(meta["obs_keys"]) == keys and meta["denoiser"] == "unet"
    capsys.readouterr()
    assert main(["train", str(tmp_path / "lift.hdf5"), "-o", str(ckpt), "--iterations", "1"]) == 0
    assert "already trained for 2 iterations (asked: 1); nothing to do" in capsys.readouterr().out
    assert main(["eval", str(ckpt), "reach-v3", "--states", "1", "--attempts", "1"]) == 2
    assert "was trained on Lift, not reach-v3" in capsys.readouterr().err


def test_eval_of_a_policy_reading_keys_the_env_lacks_says_which(tmp_path, capsys):
    pytest.importorskip("robosuite")
    _full_robomimic_file(tmp_path / "lift.hdf5")
    ckpt = tmp_path / "all.pt"
    keys = "robot0_eef_pos,robot0_eef_vel_ang"
    assert (
        main(["train", str(tmp_path / "lift.hdf5"), "-o", str(ckpt), "--iterations", "2", "--policy", TINY, "--obs-keys", keys])
        == 0
    )
    capsys.readouterr()
    args = ["eval", str(ckpt), "sime/Lift-v0", "--states", "1", "--attempts", "1", "--num-envs", "1"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "missing ['robot0_eef_vel_ang']" in err and "Traceback" not in err


def test_ctrl_c_says_how_to_resume(tmp_path, capsys, monkeypatch):
    import sime.cli

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(sime.cli, "cmd_improve", interrupted)
    assert main(["improve", "--out", str(tmp_path)]) == 130  # the parser holds the patched function
    assert "rerun the same command to resume" in capsys.readouterr().err


def test_status_shows_how_far_a_run_got(tmp_path, capsys):
    from sime.config import ImproveConfig
    from sime.loop import ImproveRun

    ImproveRun(ImproveConfig(seeds=(0, 1)), tmp_path, progress=False)
    assert main(["status", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    assert "seed 1 round 1 sime" in text and "policy 0/1000 steps, eval 0/50" in text and "not finished" in text


@pytest.mark.parametrize(
    "flags,backend",
    [
        ([], {"backend": "local"}),
        (["--ray"], {"backend": "ray", "address": None}),
        (["--ray", "auto"], {"backend": "ray", "address": "auto"}),
        (["--ray", "10.0.0.2:6379"], {"backend": "ray", "address": "10.0.0.2:6379"}),
    ],
)
def test_ray_flag_picks_the_backend_of_collect_eval_and_improve(flags, backend):
    from sime.cli import _backend

    for argv in (["eval", "p.pt", "reach-v3"], ["collect", "p.pt", "reach-v3", "-o", "e.hdf5"], ["improve"]):
        assert _backend(build_parser().parse_args(argv + flags)) == backend


def test_parallel_arms_flag_is_off_unless_given():
    assert not build_parser().parse_args(["improve"]).parallel_arms
    assert build_parser().parse_args(["improve", "--parallel-arms", "--rounds", "2"]).parallel_arms
