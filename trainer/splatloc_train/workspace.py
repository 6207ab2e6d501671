"""The workspace folder: everything the trainer makes, and all the exporter reads.

Layout (documented in the README, "Workspace layout"):

    ws/
      workspace.json   format tag, version, toolkit version, config, stage records
      <name>.npz       arrays, one typed artifact per file (:mod:`.artifacts`):
                       keypoints, surface, samples, observations (observe),
                       landmarks, keyframes, gaussian_features, landmark_views
                       (novel_views)
      field.pt         descriptor-field weights (torch state dict)
      gaussians.ply    Gaussians, INRIA 3DGS layout with extra properties
      renders.png      Gaussian renders beside the test views
      metrics.json     numbers per stage (counts, cosine, times, memory)
      train.log        the training log

Every file is written to a temporary name and renamed, so an interrupted run leaves
either the old file or the new one. A stage is recorded as done, with the hash of the
config that produced it, only after its files are in place: re-running skips stages
whose record matches and redoes the rest.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

FORMAT = "splatloc-workspace"
VERSION = 1
"""Bump when a file's meaning changes; readers refuse other versions."""


class WorkspaceError(ValueError):
    """A workspace is missing, partial, or from another version."""


@contextmanager
def atomic_path(path: Path | str) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success flush it to disk, give it
    the mode a normal new file gets (0666 less the umask; mkstemp makes 0600) and
    rename it over ``path``, so
    readers see the old file or the whole new one, never a partial one. The one
    atomic writer of the toolkit (workspace, weights cache, maps, results)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        yield Path(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _umask() -> int:
    """The process umask. Read from /proc where it is there: setting it to read it
    back would race with other threads creating files."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_bytes(path: Path | str, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_path`)."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_json(path: Path, obj: Any) -> None:
    write_bytes(path, (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode())


def config_hash(config: Mapping[str, Any]) -> str:
    """Stable short hash of a JSON-able config (key order does not matter)."""
    blob = json.dumps(config, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


class Workspace:
    """A workspace folder; create with :meth:`create`, read with :meth:`open`."""

    def __init__(self, root: Path, meta: dict[str, Any]) -> None:
        self.root = root
        self._meta = meta

    @classmethod
    def create(
        cls, root: Path | str, info: Mapping[str, Any] | None = None
    ) -> Workspace:
        """Open ``root`` for writing, creating it; an existing workspace is reused
        (its finished stages are kept) when its version matches."""
        from splatloc_rt import __version__

        root = Path(root)
        cls.check_target(root)
        if (root / "workspace.json").exists():
            ws = cls.open(root)
            ws._meta.setdefault("info", {}).update(info or {})
            ws._save()
            return ws
        meta = {
            "format": FORMAT,
            "version": VERSION,
            "toolkit": __version__,
            "info": dict(info or {}),
            "stages": {},
        }
        ws = cls(root, meta)
        ws._save()
        return ws

    @staticmethod
    def check_target(root: Path | str) -> None:
        """Raise :class:`WorkspaceError` unless :meth:`create` may use ``root``: a
        new or empty folder, or a workspace (a file, or a folder with other
        things in it, is never written into)."""
        root = Path(root)
        if root.exists() and not root.is_dir():
            raise WorkspaceError(
                f"{root} is a file, not a workspace folder; name a new folder"
            )
        if (root / "workspace.json").exists():
            return
        if root.exists() and any(root.iterdir()):
            raise WorkspaceError(
                f"{root} exists, is not empty and is not a workspace; choose a new "
                "folder so nothing in it is overwritten"
            )

    @classmethod
    def open(cls, root: Path | str) -> Workspace:
        """Open an existing workspace; refuses other formats and versions."""
        root = Path(root)
        f = root / "workspace.json"
        if root.exists() and not root.is_dir():
            raise WorkspaceError(f"{root} is a file, not a workspace folder")
        if not f.exists():
            raise WorkspaceError(
                f"{root} is not a workspace (no workspace.json); create one with "
                "`splatloc-train DATA WS`"
            )
        try:
            meta = json.loads(f.read_text())
        except json.JSONDecodeError as e:
            raise WorkspaceError(f"{f} is not valid JSON: {e}") from e
        if meta.get("format") != FORMAT:
            raise WorkspaceError(f"{f} is not a SplatLoc workspace")
        if meta.get("version") != VERSION:
            raise WorkspaceError(
                f"workspace {root} has version {meta.get('version')}, this toolkit "
                f"reads version {VERSION}; re-run `splatloc-train` into a new folder"
            )
        return cls(root, meta)

    def _save(self) -> None:
        write_json(self.root / "workspace.json", self._meta)

    @property
    def info(self) -> dict[str, Any]:
        return self._meta["info"]

    # -- stages -----------------------------------------------------------------
    def stage_done(self, stage: str, config: Mapping[str, Any]) -> bool:
        """True when ``stage`` finished with this config (and its files exist)."""
        rec = self._meta["stages"].get(stage)
        if rec is None or rec["config_hash"] != config_hash(config):
            return False
        return all((self.root / name).exists() for name in rec["files"])

    def mark_done(
        self, stage: str, config: Mapping[str, Any], files: list[str], **record: Any
    ) -> None:
        """Record a finished stage; call only after its files are written."""
        missing = [n for n in files if not (self.root / n).exists()]
        if missing:
            raise WorkspaceError(f"stage {stage}: files not written: {missing}")
        self._meta["stages"][stage] = {
            "config_hash": config_hash(config),
            "config": dict(config),
            "files": list(files),
            **record,
        }
        self._save()

    def invalidate(self, *stages: str) -> None:
        """Forget stages (their downstream must be recomputed)."""
        for s in stages:
            self._meta["stages"].pop(s, None)
        self._save()

    def has_stage(self, stage: str) -> bool:
        """True when ``stage`` finished (with any config)."""
        return stage in self._meta["stages"]

    def stage_record(self, stage: str) -> dict[str, Any]:
        rec = self._meta["stages"].get(stage)
        if rec is None:
            raise WorkspaceError(
                f"workspace {self.root} has no finished stage {stage!r} (finished: "
                f"{sorted(self._meta['stages'])}); run `splatloc-train` to complete it"
            )
        return rec

    # -- files ------------------------------------------------------------------
    def save_arrays(self, name: str, **arrays: np.ndarray) -> str:
        """Write ``<name>.npz`` atomically; returns the file name."""
        fname = f"{name}.npz"
        with atomic_path(self.root / fname) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
        return fname

    def load_arrays(self, name: str) -> dict[str, np.ndarray]:
        f = self.root / f"{name}.npz"
        if not f.exists():
            raise WorkspaceError(
                f"workspace {self.root} lacks {f.name}; it is partial — re-run "
                "`splatloc-train` on it to finish the missing stages"
            )
        with np.load(f, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}

    def save_json(self, name: str, obj: Any) -> str:
        fname = f"{name}.json"
        write_json(self.root / fname, obj)
        return fname

    def load_json(self, name: str) -> Any:
        f = self.root / f"{name}.json"
        if not f.exists():
            raise WorkspaceError(f"workspace {self.root} lacks {f.name}")
        return json.loads(f.read_text())

    def path(self, name: str) -> Path:
        return self.root / name

    def fork(self, root: Path | str, stages: tuple[str, ...]) -> Workspace:
        """A new workspace at ``root`` sharing this one's finished ``stages`` (files
        hard-linked, or copied across file systems); later stages are left to run
        with another config, e.g. for an ablation."""
        import shutil

        root = Path(root)
        if root.exists():
            raise WorkspaceError(f"{root} exists; fork into a new folder")
        root.mkdir(parents=True)
        meta = json.loads(json.dumps(self._meta))
        meta["stages"] = {k: v for k, v in meta["stages"].items() if k in stages}
        for rec in meta["stages"].values():
            for name in rec["files"]:
                try:
                    os.link(self.root / name, root / name)
                except OSError:
                    shutil.copy2(self.root / name, root / name)
        ws = Workspace(root, meta)
        ws._save()
        return ws
