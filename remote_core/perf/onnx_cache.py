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
source of the modules the build runs (`build_sources`: the ONNX Runtime backend and everything
in remote_core it imports, i.e. the model, the export, the quantisation and the simulated
calibration and check sequences; a change elsewhere, in the tracker or the node, keeps the
key). A build that was refused (int8 above the ATE limit, asked for explicitly) is not kept.

Size: the entries together are kept within ``$REMOTE_ROS_CACHE_MAX_MIB`` MiB (default
`DEFAULT_MAX_MIB`, 1 GiB; an int8 entry for the shipped checkpoint is a few MiB): after each
store the least recently used entries (by the time an entry was last stored or read) are
removed until the rest fit; the entry just stored is always kept.

Where: ``$REMOTE_ROS_CACHE/onnx`` (``REMOTE_ROS_CACHE`` empty: no cache), else
``$XDG_CACHE_HOME/remote_ros/onnx``, else ``~/.cache/remote_ros/onnx``; one folder per key,
written to a temporary folder and renamed, so a reader never sees half an entry. An entry that
cannot be read is ignored (and rebuilt); a cache that cannot be written only costs the saving.
"""

from __future__ import annotations

import ast
import contextlib
import functools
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
MAX_MIB_ENV = "REMOTE_ROS_CACHE_MAX_MIB"
DEFAULT_MAX_MIB = 1024
FORMAT = 1
"""Layout version of an entry; part of the key."""
BUILD_MODULE = "remote_core.perf.onnx_backend"
"""The module whose import closure in remote_core is the source of every key."""
_LOG = logging.getLogger(__name__)
_PACKAGE = Path(__file__).resolve().parents[1]
"""The remote_core package folder."""


def cache_root() -> Path | None:
    """The folder of cached builds (module doc), or None when caching is off."""
    configured = os.environ.get(CACHE_ENV)
    if configured is not None:
        return Path(configured) / "onnx" if configured else None
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "remote_ros" / "onnx"


def max_bytes() -> int:
    """The size cap of the cache in bytes (``$REMOTE_ROS_CACHE_MAX_MIB``, default 1 GiB).
    ValueError naming the variable when it is not a number >= 0."""
    text = os.environ.get(MAX_MIB_ENV, "").strip()
    if not text:
        return DEFAULT_MAX_MIB * 2**20
    try:
        mib = float(text)
    except ValueError:
        mib = -1.0
    if not mib >= 0:
        raise ValueError(f"{MAX_MIB_ENV}={text!r}: expected a size in MiB >= 0")
    return int(mib * 2**20)


def _limit_bytes() -> int:
    """`max_bytes`, or the default (logged) when the variable is bad: a build is not lost."""
    try:
        return max_bytes()
    except ValueError as exc:
        _LOG.warning("%s; the cache is kept within the default %d MiB", exc, DEFAULT_MAX_MIB)
        return DEFAULT_MAX_MIB * 2**20


def build_sources(module: str = BUILD_MODULE) -> tuple[Path, ...]:
    """The remote_core source files ``module`` runs: itself, every remote_core module it
    imports, directly or not, and their packages' ``__init__`` (imports only for type checking
    left out), sorted."""
    return _import_closure(module)


@functools.cache
def _import_closure(module: str) -> tuple[Path, ...]:
    seen: dict[str, Path] = {}
    todo = [module]
    while todo:
        name = todo.pop()
        path = _module_file(name)
        if path is None or name in seen:
            continue
        seen[name] = path
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        todo.extend(_imported(ast.parse(path.read_text()), package))
        todo.append(name.rpartition(".")[0])  # importing a module runs its package first
    return tuple(sorted(set(seen.values())))


def _module_file(name: str) -> Path | None:
    """The file of remote_core module ``name`` (None: not a remote_core module)."""
    parts = name.split(".")
    if parts[0] != _PACKAGE.name:
        return None
    base = _PACKAGE.joinpath(*parts[1:])
    for path in (base.with_suffix(".py"), base / "__init__.py"):
        if path.is_file():
            return path
    return None


def _imported(tree: ast.Module, package: str) -> list[str]:
    """Module names ``tree`` imports (``from a import b`` gives ``a`` and ``a.b``), outside
    ``if TYPE_CHECKING:`` blocks; relative imports resolved against ``package``."""
    names: list[str] = []
    todo: list[ast.AST] = [tree]
    while todo:
        node = todo.pop()
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            todo.extend(node.orelse)
            continue
        if isinstance(node, ast.Import):
            names.extend(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = package.split(".")
            base = base[: len(base) - node.level + 1] if node.level else []
            module = ".".join([*base, *([node.module] if node.module else [])])
            names.append(module)
            names.extend(f"{module}.{alias.name}" for alias in node.names)
        todo.extend(ast.iter_child_nodes(node))
    return names


def build_key(model: PoseNet, recipe: dict[str, Any]) -> str:
    """Hex digest of the model (config and weights), ``recipe`` (the build's options, JSON
    values), the library versions and the source of `build_sources`."""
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
    for source in build_sources():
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
    _touch(folder)
    return entry


def _touch(folder: Path) -> None:
    """Mark an entry as used now (its folder's times: what eviction orders by)."""
    with contextlib.suppress(OSError):  # read-only cache: it only costs the eviction order
        os.utime(folder)


def entries(root: Path) -> list[tuple[Path, int, float]]:
    """``(folder, bytes, last use in s since the epoch)`` of every entry under ``root``,
    least recently used first (staging folders, names starting with '.', left out)."""
    found = []
    for folder in root.iterdir() if root.is_dir() else []:
        if folder.name.startswith(".") or not folder.is_dir():
            continue
        try:
            size = sum(f.stat().st_size for f in folder.iterdir() if f.is_file())
            found.append((folder, size, folder.stat().st_mtime))
        except OSError:
            continue  # removed meanwhile
    return sorted(found, key=lambda entry: entry[2])


def evict(root: Path, limit_bytes: int, keep: Path | None = None) -> list[Path]:
    """Remove the least recently used entries under ``root`` until the rest take at most
    ``limit_bytes``; ``keep`` is never removed. The folders removed, oldest first."""
    found = entries(root)
    total = sum(size for _, size, _ in found)
    removed = []
    for folder, size, _ in found:
        if total <= limit_bytes:
            break
        if folder == keep:
            continue
        shutil.rmtree(folder, ignore_errors=True)
        total -= size
        removed.append(folder)
    if removed:
        _LOG.info(
            "ONNX Runtime build cache over %d MiB: removed %d least recently used entries",
            limit_bytes // 2**20,
            len(removed),
        )
    return removed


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
        evict(root, _limit_bytes(), keep=folder)
    except OSError as exc:
        _LOG.warning("could not keep the ONNX Runtime build in %s: %s", folder, exc)
        return None
    return folder
