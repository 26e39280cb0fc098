"""Carry an unfinished run folder from one session to the next through git.

A U-Net Table I unit takes ~5 h of this CPU and a session 3 h, and a new session gets a
fresh checkout: the ignored ``runs/`` folder does not survive it. ``pack`` writes what a
resume needs into one ``benchmarks/inflight/<unit>.tar.xz`` to commit; ``unpack`` lays it
back where the same table1 command resumes from it (:func:`sime.loop.ImproveRun.run`
decides what is done from the files alone).

To keep the bundle small, a finished checkpoint (step ≥ its ``iterations``) keeps only what
inference and fine-tuning read (config, EMA weights, step, metadata): the raw weights and the
optimizer's moments are what resuming its training would need, and it never resumes. An
unfinished one is carried whole. Stray ``*.tmp`` files of a killed write are left out.

    python benchmarks/carry.py pack runs/table1/Can-10demos-unet_seed1      # -> benchmarks/inflight/
    python benchmarks/carry.py unpack benchmarks/inflight/Can-10demos-unet_seed1.tar.xz runs/table1
    python benchmarks/carry.py pack runs/finetune_variants/retrain/Lift-5demos-unet_seed1 --out-dir benchmarks/inflight/retrain

Delete a bundle (``git rm``) once its unit has finished and its results are committed.
"""

from __future__ import annotations

import argparse
import io
import json
import subprocess
import tarfile
from pathlib import Path
from typing import Any

import torch

INFLIGHT = Path(__file__).parent / "inflight"
# What load_policy, checkpoint_metadata and fine-tuning read from a finished checkpoint.
INFERENCE_KEYS = ("policy_config", "train_config", "ema", "step", "metadata")


def slim(payload: dict[str, Any]) -> dict[str, Any] | None:
    """The inference-only form of a finished checkpoint's payload; None for an unfinished one."""
    if payload["step"] < payload["train_config"]["iterations"]:
        return None
    return {key: payload[key] for key in INFERENCE_KEYS}


def carried_files(run: Path) -> list[Path]:
    """The files of ``run`` a resume needs: all but the leftovers of interrupted writes."""
    return sorted(p for p in run.rglob("*") if p.is_file() and not p.name.endswith(".tmp"))


def pack(run: Path, out_dir: Path = INFLIGHT) -> Path:
    """Write ``run`` (a run folder) to ``out_dir/<run name>.tar.xz``, finished checkpoints slimmed."""
    if not (run / "config.json").exists():
        raise SystemExit(f"{run} is not a run folder (no config.json)")
    out_dir.mkdir(parents=True, exist_ok=True)
    out = out_dir / f"{run.name}.tar.xz"
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    slimmed = []
    with tarfile.open(out.with_suffix(".tmp"), "w:xz") as tar:
        for path in carried_files(run):
            arcname = str(Path(run.name) / path.relative_to(run))
            payload = torch.load(path, map_location="cpu", weights_only=False) if path.suffix == ".pt" else None
            small = slim(payload) if payload is not None else None
            if small is None:
                tar.add(path, arcname)
                continue
            buffer = io.BytesIO()
            torch.save(small, buffer)
            info = tar.gettarinfo(path, arcname)  # keeps the mtime: wall_clock closes a killed session by it
            info.size = buffer.tell()
            buffer.seek(0)
            tar.addfile(info, buffer)
            slimmed.append(arcname)
        note = json.dumps({"packed_at_commit": commit, "slimmed_checkpoints": slimmed}, indent=2).encode()
        info = tarfile.TarInfo(f"{run.name}/carry.json")  # mtime 0: never the newest file wall_clock reads
        info.size = len(note)
        tar.addfile(info, io.BytesIO(note))
    out.with_suffix(".tmp").replace(out)
    return out


def unpack(bundle: Path, runs: Path) -> Path:
    """Lay ``bundle`` out under ``runs``; refuse to overwrite a run folder that already exists."""
    with tarfile.open(bundle, "r:xz") as tar:
        names = {Path(m.name).parts[0] for m in tar.getmembers()}
        if len(names) != 1:
            raise SystemExit(f"{bundle} holds {sorted(names)}, not one run folder")
        target = runs / names.pop()
        if target.exists():
            raise SystemExit(f"{target} exists: move it away first, so nothing newer is overwritten")
        tar.extractall(runs, filter="data")
    return target


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("pack", help="bundle a run folder into benchmarks/inflight/")
    p.add_argument("run", type=Path)
    p.add_argument("--out-dir", type=Path, default=INFLIGHT, help="where the bundle goes (default: %(default)s)")
    u = sub.add_parser("unpack", help="lay a bundle out under a runs folder")
    u.add_argument("bundle", type=Path)
    u.add_argument("runs", type=Path)
    args = parser.parse_args()
    if args.command == "pack":
        out = pack(args.run, args.out_dir)
        print(f"{out}: {out.stat().st_size / 2**20:.1f} MiB")
    else:
        print(f"unpacked into {unpack(args.bundle, args.runs)}")


if __name__ == "__main__":
    main()
