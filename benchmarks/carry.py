"""Carry an unfinished run folder from one session to the next through git.

A U-Net Table I unit takes ~5 h of this CPU and a session 3 h, and a new session gets a
fresh checkout: the ignored ``runs/`` folder does not survive it. ``pack`` mirrors what a
resume needs into ``benchmarks/inflight/<unit>/`` to commit; ``unpack`` lays it back where
the same table1 command resumes from it (:func:`sime.loop.ImproveRun.run` decides what is
done from the files alone).

A bundle holds one xz file per run file (``files/<path>.xz``) and ``manifest.json`` with
each file's sha256 and mtime. A repack rewrites only the files whose content changed, so a
finished evaluation (~20 MB) enters git once, not once per session: a submission's diffs are
capped, and re-storing a whole run each session is what got one refused.

To keep it small, a finished checkpoint (step ≥ its ``iterations``) keeps only what
inference and fine-tuning read (config, EMA weights, step, metadata): the raw weights and the
optimizer's moments are what resuming its training would need, and it never resumes. An
unfinished one is carried whole. Stray ``*.tmp`` files of a killed write are left out.

    python benchmarks/carry.py pack runs/table1/Can-10demos-unet_seed1      # -> benchmarks/inflight/
    python benchmarks/carry.py unpack benchmarks/inflight/Can-10demos-unet_seed1 runs/table1
    python benchmarks/carry.py pack runs/finetune_variants/retrain/Lift-5demos-unet_seed1 --out-dir benchmarks/inflight/retrain

``unpack`` also reads the single-file ``<unit>.tar.xz`` bundles of earlier sessions.
Delete a bundle (``git rm -r``) once its unit has finished and its results are committed.

A submission's diffs are capped at 256 MiB *summed over its commits*: a bundle repacked in
two commits, or a file removed and put back, counts each time, which is how a session whose
``git diff --binary BASE HEAD`` measured 190 MB was refused. Before committing a bundle:

    python benchmarks/carry.py diff-size --base <the session's first commit's parent>
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import lzma
import os
import shutil
import subprocess
import tarfile
from pathlib import Path
from typing import Any

import torch

INFLIGHT = Path(__file__).parent / "inflight"
MANIFEST = "manifest.json"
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


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def carried_bytes(path: Path, raw: bytes) -> tuple[bytes, bool]:
    """What the bundle stores for ``path`` (whose content is ``raw``) and whether it is a slimmed checkpoint."""
    if path.suffix != ".pt":
        return raw, False
    small = slim(torch.load(io.BytesIO(raw), map_location="cpu", weights_only=False))
    if small is None:
        return raw, False
    buffer = io.BytesIO()
    torch.save(small, buffer)
    return buffer.getvalue(), True


def read_manifest(bundle: Path) -> dict[str, Any]:
    path = bundle / MANIFEST
    return json.loads(path.read_text()) if path.exists() else {"files": {}}


def _write_atomic(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    tmp.replace(path)


def pack(run: Path, out_dir: Path = INFLIGHT) -> tuple[Path, int, int]:
    """Mirror ``run`` into ``out_dir/<run name>/``; returns the bundle and how many files were
    written and kept as they were. A file is kept when the run's copy is the one packed last
    time, or the one ``unpack`` laid out from it (a slimmed checkpoint differs from its source)."""
    if not (run / "config.json").exists():
        raise SystemExit(f"{run} is not a run folder (no config.json)")
    bundle = out_dir / run.name
    old = read_manifest(bundle)["files"]
    files, written = {}, 0
    for path in carried_files(run):
        rel = path.relative_to(run).as_posix()
        raw = path.read_bytes()
        source = sha256(raw)
        entry = old.get(rel)
        if entry and source in (entry["sha256"], entry["source_sha256"]) and (bundle / "files" / f"{rel}.xz").exists():
            files[rel] = dict(entry, mtime_ns=path.stat().st_mtime_ns)
            continue
        data, slimmed = carried_bytes(path, raw)
        _write_atomic(bundle / "files" / f"{rel}.xz", lzma.compress(data))
        files[rel] = {"sha256": sha256(data), "source_sha256": source, "mtime_ns": path.stat().st_mtime_ns, "slimmed": slimmed}
        written += 1
    for rel in set(old) - set(files):
        (bundle / "files" / f"{rel}.xz").unlink(missing_ok=True)
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    _write_atomic(bundle / MANIFEST, json.dumps({"packed_at_commit": commit, "files": files}, indent=1, sort_keys=True).encode())
    _prune_empty_folders(bundle / "files")
    check(bundle)
    return bundle, written, len(files) - written


def _prune_empty_folders(root: Path) -> None:
    for folder in sorted((p for p in root.rglob("*") if p.is_dir()), key=lambda p: len(p.parts), reverse=True):
        if not any(folder.iterdir()):
            folder.rmdir()


def _unpacked(bundle: Path, rel: str, entry: dict[str, Any]) -> bytes:
    try:
        data = lzma.decompress((bundle / "files" / f"{rel}.xz").read_bytes())
    except (OSError, lzma.LZMAError) as err:
        raise SystemExit(f"{bundle}: cannot read {rel} ({err})") from err
    if sha256(data) != entry["sha256"]:
        raise SystemExit(f"{bundle}: {rel} does not match its sha256 in {MANIFEST}: the bundle is damaged")
    return data


def check(bundle: Path) -> None:
    """Decompress every file of ``bundle`` and compare it with the manifest (kept files too: a
    repack must not hide an archive damaged since the last one)."""
    for rel, entry in read_manifest(bundle)["files"].items():
        _unpacked(bundle, rel, entry)


def unpack(bundle: Path, runs: Path) -> Path:
    """Lay ``bundle`` out under ``runs`` with the packed mtimes; refuse to overwrite a run folder
    that exists. Files go to a hidden folder first, renamed once all match their sha256."""
    if bundle.is_file():
        return _unpack_tar(bundle, runs)
    if not (bundle / MANIFEST).exists():
        raise SystemExit(f"{bundle} is not a bundle (no {MANIFEST})")
    target = runs / bundle.name
    if target.exists():
        raise SystemExit(f"{target} exists: move it away first, so nothing newer is overwritten")
    staging = runs / f".{bundle.name}.unpacking"
    shutil.rmtree(staging, ignore_errors=True)
    try:
        for rel, entry in read_manifest(bundle)["files"].items():
            path = staging / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(_unpacked(bundle, rel, entry))
            os.utime(path, ns=(entry["mtime_ns"], entry["mtime_ns"]))  # wall_clock closes a killed session by mtime
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    staging.replace(target)
    return target


def _unpack_tar(bundle: Path, runs: Path) -> Path:
    """The single-file bundles earlier sessions committed (``<unit>.tar.xz``)."""
    with tarfile.open(bundle, "r:xz") as tar:
        names = {Path(m.name).parts[0] for m in tar.getmembers()}
        if len(names) != 1:
            raise SystemExit(f"{bundle} holds {sorted(names)}, not one run folder")
        target = runs / names.pop()
        if target.exists():
            raise SystemExit(f"{target} exists: move it away first, so nothing newer is overwritten")
        tar.extractall(runs, filter="data")
    return target


DIFF_CAP = 256 * 2**20  # what a submission's diffs may add up to


def commit_diff_sizes(base: str, repo: Path = Path(".")) -> list[tuple[str, int]]:
    """Each commit since ``base`` (oldest first) with the bytes of its binary diff, and the
    staged change as ``"staged"``: the sizes a submission's cap adds up."""

    def git(*args: str) -> bytes:
        done = subprocess.run(["git", "-C", str(repo), *args], capture_output=True)
        if done.returncode:
            raise SystemExit(f"git {' '.join(args)}: {done.stderr.decode().strip()}")
        return done.stdout

    commits = git("rev-list", "--reverse", f"{base}..HEAD").decode().split()
    sizes = [(c[:10], len(git("show", "--binary", "--format=", "--no-color", c))) for c in commits]
    return [*sizes, ("staged", len(git("diff", "--binary", "--cached", "--no-color", "HEAD")))]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("pack", help="mirror a run folder into benchmarks/inflight/<unit>/")
    p.add_argument("run", type=Path)
    p.add_argument("--out-dir", type=Path, default=INFLIGHT, help="where the bundle goes (default: %(default)s)")
    u = sub.add_parser("unpack", help="lay a bundle out under a runs folder")
    u.add_argument("bundle", type=Path)
    u.add_argument("runs", type=Path)
    d = sub.add_parser("diff-size", help="the diffs since a commit, summed per commit, against the submission cap")
    d.add_argument("--base", required=True, help="the commit the submission starts from")
    args = parser.parse_args()
    if args.command == "pack":
        bundle, written, kept = pack(args.run, args.out_dir)
        size = sum(f.stat().st_size for f in bundle.rglob("*") if f.is_file()) / 2**20
        print(f"{bundle}: {written} files written, {kept} kept as they were, {size:.1f} MiB")
    elif args.command == "unpack":
        print(f"unpacked into {unpack(args.bundle, args.runs)}")
    else:
        sizes = commit_diff_sizes(args.base)
        for name, size in sorted(sizes, key=lambda s: -s[1])[:5]:
            print(f"{name}  {size / 2**20:8.1f} MiB")
        total = sum(size for _, size in sizes)
        print(
            f"total {total / 2**20:.1f} MiB over {len(sizes) - 1} commits and the staged change; cap {DIFF_CAP / 2**20:.0f} MiB"
        )
        if total > DIFF_CAP:
            raise SystemExit("over the cap: the submission would be refused")


if __name__ == "__main__":
    main()
