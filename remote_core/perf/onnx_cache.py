"""A disk cache of ONNX Runtime builds: a restart need not export, calibrate and check again.

Building the int8 backend (`remote_core.perf.onnx_backend.build_onnx_posenet`) exports both
graphs, quantises them on calibration frames and measures the accuracy cost on held-out
sequences, every time a node is configured: for the shipped checkpoint at 128 x 128 on a 2-core
EPYC 27.1 s anew, 5.3 s from this cache (`python bench/onnx_build_time.py`, load 0.88, a fresh
process each, imports included). A finished build (both graph files, the cache
names, the precision that passed and its accuracy report) is kept under a key that covers
everything the build depends on: the network's config and weights, the requested precision,
frame stride, crop and number of calibration frames, whether the accuracy was checked, the
activation range (7 bits without VNNI), the versions of onnxruntime, onnx and torch, and the
source of the whole remote_core package (any code change is a new key). A build that was
refused (int8 above the ATE limit, asked for explicitly) is not kept.

Where: ``$REMOTE_ROS_CACHE/onnx`` (``REMOTE_ROS_CACHE`` empty: no cache), else
``$XDG_CACHE_HOME/remote_ros/onnx``, else ``~/.cache/remote_ros/onnx``; one folder per key,
written to a temporary folder and renamed, so a reader never sees half an entry. An entry that
cannot be read is ignored (and rebuilt); a cache that cannot be written only costs the saving.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import onnx
import onnxruntime
import torch

from remote_core.models.remote import PoseNet

CACHE_ENV = "REMOTE_ROS_CACHE"
FORMAT = 1
"""Layout version of an entry; part of the key."""
_LOG = logging.getLogger(__name__)
_PACKAGE = Path(__file__).resolve().parents[1]
"""The remote_core package folder, whose source is part of every key."""


def cache_root() -> Path | None:
    """The folder of cached builds (module doc), or None when caching is off."""
    configured = os.environ.get(CACHE_ENV)
    if configured is not None:
        return Path(configured) / "onnx" if configured else None
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "remote_ros" / "onnx"


def build_key(model: PoseNet, recipe: dict[str, Any]) -> str:
    """Hex digest of the model (config and weights), ``recipe`` (the build's options, JSON
    values), the library versions and the remote_core source."""
    digest = hashlib.sha256()
    parts = {
        "format": FORMAT,
        "recipe": recipe,
        "config": repr(model.config),
        "versions": [onnxruntime.__version__, onnx.__version__, torch.__version__],
    }
    digest.update(json.dumps(parts, sort_keys=True, default=repr).encode())
    for name, tensor in sorted(model.state_dict().items()):
        digest.update(name.encode())
        digest.update(tensor.detach().to("cpu").contiguous().numpy().tobytes())
    for source in sorted(_PACKAGE.rglob("*.py")):
        digest.update(str(source.relative_to(_PACKAGE)).encode())
        digest.update(source.read_bytes())
    return digest.hexdigest()


@dataclass(frozen=True)
class CachedBuild:
    """One entry: the graph files and what the build found."""

    folder: Path
    names: tuple[str, ...]
    precision: str
    accuracy: dict[str, Any] | None

    @property
    def encoder(self) -> Path:
        return self.folder / "encoder.onnx"

    @property
    def head(self) -> Path:
        return self.folder / "head.onnx"


def load(root: Path, key: str) -> CachedBuild | None:
    """The entry for ``key`` under ``root``; None when there is none or it cannot be read."""
    folder = root / key
    if not folder.is_dir():
        return None
    try:
        meta = json.loads((folder / "build.json").read_text())
        entry = CachedBuild(
            folder, tuple(meta["names"]), str(meta["precision"]), meta.get("accuracy")
        )
        if not entry.encoder.is_file() or not entry.head.is_file():
            raise OSError("a graph file is missing")
    except (OSError, ValueError, KeyError, TypeError) as exc:
        _LOG.warning("ignoring the unreadable ONNX Runtime build cache entry %s: %s", folder, exc)
        return None
    return entry


def store(
    root: Path,
    key: str,
    graphs: tuple[bytes, bytes],
    names: tuple[str, ...],
    precision: str,
    accuracy: dict[str, Any] | None,
) -> Path | None:
    """Keep a finished build under ``root``/``key``; the folder, or None when it could not be
    written (logged)."""
    folder = root / key
    try:
        root.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=f".{key[:12]}.", dir=root))
        try:
            (staging / "encoder.onnx").write_bytes(graphs[0])
            (staging / "head.onnx").write_bytes(graphs[1])
            meta = {"names": list(names), "precision": precision, "accuracy": accuracy}
            (staging / "build.json").write_text(json.dumps(meta, indent=2))
            if folder.exists():  # an unreadable entry: moved aside first, then removed
                aside = Path(tempfile.mkdtemp(prefix=".old.", dir=root))
                os.replace(folder, aside / key)
                shutil.rmtree(aside, ignore_errors=True)
            os.replace(staging, folder)
        finally:
            shutil.rmtree(staging, ignore_errors=True)
    except OSError as exc:
        _LOG.warning("could not keep the ONNX Runtime build in %s: %s", folder, exc)
        return None
    return folder
