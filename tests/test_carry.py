"""benchmarks/carry.py's contract on a small run folder shaped like a unit's."""

import importlib.util
import io
import json
import os
import subprocess
import tarfile
from pathlib import Path

import numpy as np
import pytest
import torch

SPEC = importlib.util.spec_from_file_location("carry", Path(__file__).parents[1] / "benchmarks" / "carry.py")
carry = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(carry)


def checkpoint(step: int, iterations: int = 10) -> dict:
    weights = {"w": torch.arange(6.0)}
    return {
        "policy_config": {"denoiser": "mlp"},
        "train_config": {"iterations": iterations},
        "ema": weights,
        "step": step,
        "metadata": {"seed": 0},
        "model": weights,
        "optimizer": {"moments": torch.ones(6)},
    }


@pytest.fixture
def run(tmp_path: Path) -> Path:
    run = tmp_path / "runs" / "Task_seed0"
    (run / "seed0/round0/init").mkdir(parents=True)
    (run / "seed0/round1/sime").mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"task": "Task"}))
    (run / "seed0/round0/init/eval.hdf5").write_bytes(np.random.default_rng(0).bytes(5000))
    torch.save(checkpoint(10), run / "seed0/round0/init/policy.pt")  # finished: slimmed
    torch.save(checkpoint(4), run / "seed0/round1/sime/policy.pt")  # unfinished: carried whole
    (run / "seed0/round1/sime/.policy.pt.tmp").write_bytes(b"half a write")
    os.utime(run / "config.json", ns=(1_000_000_000, 1_000_000_000))
    return run


def files_of(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in root.rglob("*") if p.is_file()}


def test_round_trip_slims_finished_checkpoints_keeps_mtimes_and_skips_tmp(run, tmp_path):
    bundle, written, kept = carry.pack(run, tmp_path / "inflight")
    assert (written, kept) == (4, 0)
    back = carry.unpack(bundle, tmp_path / "back")
    original, copy = files_of(run), files_of(back)
    assert set(copy) == set(original) - {"seed0/round1/sime/.policy.pt.tmp"}
    for rel in ("config.json", "seed0/round0/init/eval.hdf5", "seed0/round1/sime/policy.pt"):
        assert copy[rel] == original[rel]
    slimmed = torch.load(back / "seed0/round0/init/policy.pt", weights_only=False)
    assert set(slimmed) == set(carry.INFERENCE_KEYS) and torch.equal(slimmed["ema"]["w"], torch.arange(6.0))
    assert (back / "config.json").stat().st_mtime_ns == 1_000_000_000


def test_a_repack_rewrites_only_what_changed_and_drops_what_left(run, tmp_path):
    bundle, _, _ = carry.pack(run, tmp_path / "inflight")
    eval_xz = bundle / "files/seed0/round0/init/eval.hdf5.xz"
    stored = eval_xz.stat().st_mtime_ns
    torch.save(checkpoint(8), run / "seed0/round1/sime/policy.pt")  # training went on
    (run / "seed0/round0/init/eval.hdf5").touch()  # same bytes, newer mtime
    (run / "config.json").unlink()
    (run / "config.json").write_text(json.dumps({"task": "Task"}))
    (run / "seed0/round1/sime/collect.hdf5").write_bytes(b"new episodes")
    _, written, kept = carry.pack(run, tmp_path / "inflight")
    assert (written, kept) == (2, 3)
    assert eval_xz.stat().st_mtime_ns == stored  # not rewritten, so git sees no change
    (run / "seed0/round1/sime/collect.hdf5").unlink()
    carry.pack(run, tmp_path / "inflight")
    assert not (bundle / "files/seed0/round1/sime/collect.hdf5.xz").exists()
    back = carry.unpack(bundle, tmp_path / "back")
    assert torch.load(back / "seed0/round1/sime/policy.pt", weights_only=False)["step"] == 8


def test_a_repack_of_an_unpacked_run_writes_nothing(run, tmp_path):
    bundle, _, _ = carry.pack(run, tmp_path / "inflight")
    back = carry.unpack(bundle, tmp_path / "back")  # its finished checkpoint is now the slimmed one
    assert carry.pack(back, tmp_path / "inflight")[1:] == (0, 4)


def test_a_damaged_bundle_is_refused_and_leaves_no_run_folder(run, tmp_path):
    bundle, _, _ = carry.pack(run, tmp_path / "inflight")
    (bundle / "files/config.json.xz").write_bytes(carry.lzma.compress(b'{"task": "Other"}'))
    with pytest.raises(SystemExit, match="config.json does not match its sha256"):
        carry.unpack(bundle, tmp_path / "back")
    assert not (tmp_path / "back" / run.name).exists() and not (tmp_path / "back" / f".{run.name}.unpacking").exists()
    (bundle / "files/config.json.xz").write_bytes(b"not xz")
    with pytest.raises(SystemExit, match="cannot read config.json"):
        carry.unpack(bundle, tmp_path / "back")


def test_unpack_refuses_to_overwrite_and_refuses_a_non_bundle(run, tmp_path):
    bundle, _, _ = carry.pack(run, tmp_path / "inflight")
    carry.unpack(bundle, tmp_path / "back")
    with pytest.raises(SystemExit, match="exists: move it away first"):
        carry.unpack(bundle, tmp_path / "back")
    with pytest.raises(SystemExit, match="is not a bundle"):
        carry.unpack(tmp_path, tmp_path / "elsewhere")
    with pytest.raises(SystemExit, match="is not a run folder"):
        carry.pack(tmp_path, tmp_path / "inflight")


def test_an_earlier_single_file_bundle_still_unpacks(run, tmp_path):
    old = tmp_path / "Task_seed0.tar.xz"
    with tarfile.open(old, "w:xz") as tar:
        tar.add(run / "config.json", "Task_seed0/config.json")
        info = tarfile.TarInfo("Task_seed0/carry.json")
        info.size = 2
        tar.addfile(info, io.BytesIO(b"{}"))
    back = carry.unpack(old, tmp_path / "back")
    assert (back / "config.json").read_bytes() == (run / "config.json").read_bytes()


def test_diff_size_counts_a_file_once_per_commit_that_touches_it(tmp_path: Path) -> None:
    def git(*args: str) -> None:
        subprocess.run(["git", "-C", str(tmp_path), *args], check=True, capture_output=True)

    git("init", "-q")
    git("config", "user.email", "t@example.com")
    git("config", "user.name", "t")
    (tmp_path / "a.txt").write_text("a\n")
    git("add", "a.txt")
    git("commit", "-qm", "base")
    blob = tmp_path / "bundle.bin"
    blob.write_bytes(np.random.default_rng(0).bytes(50_000))  # incompressible: base85 in the diff
    git("add", "bundle.bin")
    git("commit", "-qm", "add")
    git("rm", "-q", "bundle.bin")
    git("commit", "-qm", "remove")
    (tmp_path / "b.txt").write_text("b\n")
    git("add", "b.txt")  # staged, not committed

    sizes = dict(carry.commit_diff_sizes("HEAD~2", tmp_path))
    assert list(sizes)[-1] == "staged" and len(sizes) == 3
    added, removed = (size for name, size in sizes.items() if name != "staged")
    # the whole file enters the diff when added and again when removed, though the range's diff is empty of it
    assert added > 50_000 and removed > 50_000
    assert 0 < sizes["staged"] < 1_000
