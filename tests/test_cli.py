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

    eps = [Episode({"o": np.zeros((2, 1))}, np.zeros((2, 1)), success=s, initial_state_id=i // 2, attempt=i % 2)
           for i, s in enumerate([True, False, True, True])]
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
    args = ["select", str(tmp_path / "eps.hdf5"), "-o", str(tmp_path / "sel.hdf5"), "--selection", "successes",
            "--intra", "mask", "--mask-file", str(tmp_path / "cuts.json")]
    assert main(args) == 0
    back = read_hdf5(tmp_path / "sel.hdf5", filter_key="selected")
    assert back[0].mask is None and back[1].mask.tolist() == [True, True, False, False, True, True]


def test_paper_protocol_validates_its_overrides_before_any_work(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["improve", "--protocol", "paper", "--task", "Lift", "--out", str(out), "--set", '{"collect_attempts": 0}']) == 2
    assert "collect_attempts" in capsys.readouterr().err and not out.exists()
