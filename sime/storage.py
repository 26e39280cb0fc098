"""Episodes in robomimic's HDF5 layout, and a crash-safe append-only store.

Layout (robomimic): ``data.attrs[total, env_args]``; ``data/demo_N/{obs/<key>, actions,
rewards, dones, states}`` with ``attrs[num_samples, model_file]``; ``mask/<name>`` holds
byte-string demo names. sime adds per-demo attrs ``success``, ``initial_state_id``,
``attempt``, ``sime_metadata`` (JSON) and optional datasets ``weights`` and ``step_mask``;
robomimic's tools ignore them.
"""

from __future__ import annotations

import json
import os
import re
import warnings
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from sime.episodes import Episode

_DEMO = re.compile(r"^demo_(\d+)$")


def write_hdf5(
    path: str | os.PathLike,
    episodes: Sequence[Episode],
    env_args: Mapping[str, Any] | None = None,
    masks: Mapping[str, Sequence[int]] | None = None,
) -> Path:
    """Write episodes as ``data/demo_0..`` of a robomimic file, atomically (temp file + rename).

    ``masks`` maps a filter-key name to indices into ``episodes``; each becomes ``mask/<name>``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with h5py.File(tmp, "w") as f:
            data = f.create_group("data")
            data.attrs["env_args"] = json.dumps(dict(env_args or {}))
            data.attrs["total"] = int(sum(len(ep) for ep in episodes))
            for i, ep in enumerate(episodes):
                _write_episode(data.create_group(f"demo_{i}", track_order=True), ep)
            for name, indices in (masks or {}).items():
                bad = [i for i in indices if not 0 <= i < len(episodes)]
                if bad:
                    raise IndexError(f"mask {name!r} names episodes {bad} outside 0..{len(episodes) - 1}")
                f.create_dataset(f"mask/{name}", data=np.array([f"demo_{i}".encode() for i in indices], dtype="S"))
            f.flush()
        _fsync(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def read_hdf5(path: str | os.PathLike, filter_key: str | None = None, limit: int | None = None) -> list[Episode]:
    """Read episodes from a robomimic file: all demos, those of ``mask/<filter_key>``, or the first ``limit``."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no episode file at {path}")
    try:
        f = h5py.File(path, "r")
    except OSError as err:
        raise ValueError(f"{path} is not a readable HDF5 file ({err})") from err
    with f:
        if "data" not in f:
            raise ValueError(f"{path} is not a robomimic file: it has no 'data' group")
        names = _demo_names(f, filter_key, path)
        if limit is not None:
            if limit < 0:
                raise ValueError(f"limit must be non-negative, got {limit}")
            names = names[:limit]
        return [_read_episode(f["data"][name], index, f"{path}:data/{name}") for index, name in enumerate(names)]


def read_env_args(path: str | os.PathLike) -> dict[str, Any]:
    """The ``env_args`` JSON of a robomimic file (empty when absent)."""
    with h5py.File(path, "r") as f:
        raw = f["data"].attrs.get("env_args", "{}")
    return json.loads(raw)


def parts_folder(path: str | os.PathLike) -> Path:
    """Where an :class:`EpisodeStore` at ``path`` keeps the episodes it has not consolidated."""
    path = Path(path)
    return path.with_name(path.name + ".parts")


def count_episodes(path: str | os.PathLike) -> int:
    """Episodes an :class:`EpisodeStore` at ``path`` holds (consolidated and parts), without opening it."""
    path = Path(path)
    count = 0
    if path.exists():
        with h5py.File(path, "r") as f:
            count = len(_demo_names(f, None, path))
    parts = parts_folder(path)
    return count + (len(list(parts.glob("*.hdf5"))) if parts.exists() else 0)


def mask_names(path: str | os.PathLike) -> list[str]:
    with h5py.File(path, "r") as f:
        return sorted(f["mask"].keys()) if "mask" in f else []


def _demo_names(f: h5py.File, filter_key: str | None, path: Path) -> list[str]:
    if filter_key is None:
        names = [n for n in f["data"].keys() if _DEMO.match(n)]
    else:
        if "mask" not in f or filter_key not in f["mask"]:
            available = sorted(f["mask"].keys()) if "mask" in f else []
            raise KeyError(f"{path} has no mask {filter_key!r}; available: {available}")
        names = [n.decode() if isinstance(n, bytes) else str(n) for n in f["mask"][filter_key][()]]
        missing = [n for n in names if n not in f["data"]]
        if missing:
            raise ValueError(f"mask {filter_key!r} in {path} names missing demos {missing}")
    return sorted(names, key=lambda n: int(_DEMO.match(n).group(1)) if _DEMO.match(n) else -1)


def _image_layout(value: np.ndarray) -> dict[str, Any]:
    """Images (uint8, (T, H, W, C)) are stored gzip-compressed, one chunk per frame, so that
    a training window reads only its frames; other observations are stored as they are."""
    if value.dtype != np.uint8 or value.ndim != 4 or len(value) == 0:
        return {}
    return {"compression": "gzip", "compression_opts": 4, "chunks": (1, *value.shape[1:])}


def _write_episode(group: h5py.Group, ep: Episode) -> None:
    obs = group.create_group("obs", track_order=True)
    for key, value in ep.observations.items():
        obs.create_dataset(key, data=value, **_image_layout(value))
    group.create_dataset("actions", data=ep.actions)
    group.create_dataset("rewards", data=ep.rewards)
    dones = np.zeros(len(ep), np.int64)
    dones[-1:] = 1
    group.create_dataset("dones", data=dones)
    for name, value in (("states", ep.states), ("weights", ep.weights), ("step_mask", ep.mask)):
        if value is not None:
            group.create_dataset(name, data=value)
    metadata = dict(ep.metadata)
    group.attrs["num_samples"] = len(ep)
    if "model_file" in metadata:
        group.attrs["model_file"] = metadata.pop("model_file")
    group.attrs["success"] = ep.success
    group.attrs["initial_state_id"] = ep.initial_state_id
    group.attrs["attempt"] = ep.attempt
    group.attrs["sime_metadata"] = json.dumps(metadata)


def _read_episode(group: h5py.Group, index: int, where: str) -> Episode:
    for required in ("obs", "actions"):
        if required not in group:
            raise ValueError(f"{where} has no '{required}'")
    observations = {key: group["obs"][key][()] for key in group["obs"].keys()}
    rewards = group["rewards"][()] if "rewards" in group else None
    attrs = group.attrs
    metadata = json.loads(attrs.get("sime_metadata", "{}"))
    if "model_file" in attrs:
        metadata["model_file"] = attrs["model_file"]
    # robomimic demos carry no success attr; their sparse reward marks success.
    success = bool(attrs["success"]) if "success" in attrs else bool(rewards is None or np.max(rewards, initial=0) > 0)
    try:
        return Episode(
            observations=observations,
            actions=group["actions"][()],
            rewards=rewards,
            success=success,
            initial_state_id=int(attrs.get("initial_state_id", index)),
            attempt=int(attrs.get("attempt", 0)),
            states=group["states"][()] if "states" in group else None,
            weights=group["weights"][()] if "weights" in group else None,
            mask=group["step_mask"][()] if "step_mask" in group else None,
            metadata=metadata,
        )
    except ValueError as err:
        raise ValueError(f"{where}: {err}") from err


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


EpisodeKey = tuple[int, int]


class EpisodeStore:
    """An append-only episode collection that survives being killed at any moment.

    Each appended episode is written to its own file under ``<path>.parts/`` through a
    temporary file and an atomic rename, so a kill loses at most the episode in flight.
    :meth:`consolidate` folds the parts into the robomimic file at ``path`` (again
    atomically). Reopening a store sees every episode that was completed; keys
    ``(initial_state_id, attempt)`` are unique, so a resumed run can skip what is done.
    A store has one writer: opening it clears the temporary file a killed writer left, so
    to watch a store that is being written, read its parts with :func:`read_hdf5` or count
    them with :func:`count_episodes` instead of opening it.

    Example:
        >>> import numpy as np, tempfile, os
        >>> root = tempfile.mkdtemp()
        >>> store = EpisodeStore(os.path.join(root, "rollouts.hdf5"))
        >>> store.append(Episode({"obs": np.zeros((3, 2))}, np.zeros((3, 1)), success=True, initial_state_id=0))
        >>> (0, 0) in EpisodeStore(os.path.join(root, "rollouts.hdf5"))
        True
    """

    def __init__(self, path: str | os.PathLike, env_args: Mapping[str, Any] | None = None):
        self.path = Path(path)
        self.parts = parts_folder(self.path)
        self.env_args = dict(env_args or {})
        self._consolidated = read_hdf5(self.path) if self.path.exists() else []
        if self.path.exists() and not self.env_args:
            self.env_args = read_env_args(self.path)
        self._keys = {ep.key for ep in self._consolidated}
        self._part_files: list[Path] = []
        for leftover in self.parts.glob(".*.tmp"):
            leftover.unlink()  # an episode that was in flight when the writer died
        for part in sorted(self.parts.glob("*.hdf5")):
            try:
                (ep,) = read_hdf5(part)
            except (ValueError, OSError) as err:  # a part damaged outside sime (disk full, a bad copy)
                aside = part.with_suffix(".corrupt")
                part.rename(aside)
                warnings.warn(
                    f"set aside unreadable episode part {part} as {aside.name} ({err}); its episode will be collected again",
                    stacklevel=2,
                )
                continue
            if ep.key in self._keys:
                part.unlink()  # already consolidated before a kill removed the part
            else:
                self._keys.add(ep.key)
                self._part_files.append(part)

    def __contains__(self, key: EpisodeKey) -> bool:
        return tuple(key) in self._keys

    def __len__(self) -> int:
        return len(self._keys)

    def keys(self) -> set[EpisodeKey]:
        return set(self._keys)

    def append(self, episode: Episode) -> None:
        key = episode.key
        if key in self._keys:
            raise ValueError(f"{self.path} already holds the episode of initial state {key[0]}, attempt {key[1]}")
        number = int(self._part_files[-1].stem) + 1 if self._part_files else 0
        self.parts.mkdir(parents=True, exist_ok=True)
        part = write_hdf5(self.parts / f"{number:08d}.hdf5", [episode], self.env_args)
        self._part_files.append(part)
        self._keys.add(key)

    def extend(self, episodes: Iterable[Episode]) -> None:
        for ep in episodes:
            self.append(ep)

    def episodes(self) -> list[Episode]:
        return self._consolidated + [read_hdf5(part)[0] for part in self._part_files]

    def consolidate(self, masks: Mapping[str, Sequence[int]] | None = None) -> Path:
        """Write every episode into the robomimic file at ``path`` and drop the parts (and their folder, once empty)."""
        if self.path.exists() and not self._part_files and masks is None and read_env_args(self.path) == self.env_args:
            return self.path  # nothing new: a rewrite would change its bytes and mtime, so a carried run would re-pack it
        self._consolidated = self.episodes()
        write_hdf5(self.path, self._consolidated, self.env_args, masks)
        for part in self._part_files:
            part.unlink(missing_ok=True)
        self._part_files = []
        if self.parts.is_dir() and not any(self.parts.iterdir()):
            self.parts.rmdir()  # set-aside .corrupt parts keep the folder, for a person to look at
        return self.path
