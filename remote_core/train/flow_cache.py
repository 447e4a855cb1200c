"""A disk cache for slow teacher flow (Dual TV-L1 pseudo-labels), keyed by content + parameters.

Key = SHA-256 over: a format tag, the estimator's name and parameters (as sorted JSON), and both
frames' shapes and bytes. The same frame pair with the same parameters hits the cache wherever it
comes from (another sequence order, another run); any changed pixel or parameter misses.

Entries are ``<dir>/<key[:2]>/<key>.npy`` (HxWx2 float32, pixels, from the first frame to the
second), written to a temporary file and renamed, so concurrent writers and killed runs never
leave a truncated entry behind. A file that does not load as an HxWx2 float32 array of the
frames' size is treated as a miss and rewritten.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

CACHE_FORMAT = "remote_ros.flowcache/1"


class FlowEstimatorLike(Protocol):
    """Anything with ``estimate(prev_rgb, cur_rgb) -> HxWx2 float32`` pixels."""

    def estimate(self, prev_rgb: NDArray[np.uint8], cur_rgb: NDArray[np.uint8]) -> NDArray: ...


class FlowCache:
    """Cached ``estimator.estimate``; ``params`` must hold every setting that changes its output.

    ``hits`` and ``misses`` count lookups since construction.
    """

    def __init__(
        self,
        directory: str | os.PathLike,
        estimator: FlowEstimatorLike,
        params: Mapping[str, Any],
        name: str | None = None,
    ) -> None:
        self.directory = Path(directory)
        self.estimator = estimator
        self.name = name or type(estimator).__name__
        self._params_json = json.dumps(dict(params), sort_keys=True, default=str)
        self.hits = 0
        self.misses = 0

    def key(self, prev_rgb: NDArray[np.uint8], cur_rgb: NDArray[np.uint8]) -> str:
        """The cache key (hex SHA-256) of a frame pair under this estimator and parameters."""
        digest = hashlib.sha256()
        for part in (CACHE_FORMAT, self.name, self._params_json):
            digest.update(part.encode())
            digest.update(b"\0")
        for image in (prev_rgb, cur_rgb):
            image = np.ascontiguousarray(image)
            digest.update(f"{image.dtype.str}{image.shape}".encode())
            digest.update(image.tobytes())
        return digest.hexdigest()

    def path(self, key: str) -> Path:
        """Where the entry for ``key`` lives."""
        return self.directory / key[:2] / f"{key}.npy"

    def _load(self, path: Path, shape: tuple[int, int]) -> NDArray[np.float32] | None:
        try:
            flow = np.load(path, allow_pickle=False)
        except (OSError, ValueError, EOFError):
            return None
        if flow.dtype != np.float32 or flow.shape != (*shape, 2):
            return None
        return flow

    def estimate(self, prev_rgb: NDArray[np.uint8], cur_rgb: NDArray[np.uint8]) -> NDArray:
        """Flow HxWx2 float32 (pixels) from ``prev_rgb`` to ``cur_rgb``, from disk if cached."""
        key = self.key(prev_rgb, cur_rgb)
        path = self.path(key)
        shape = prev_rgb.shape[:2]
        if path.exists():
            flow = self._load(path, shape)
            if flow is not None:
                self.hits += 1
                return flow
        self.misses += 1
        flow = np.ascontiguousarray(self.estimator.estimate(prev_rgb, cur_rgb), dtype=np.float32)
        if flow.shape != (*shape, 2):
            raise ValueError(
                f"{self.name}: estimated flow has shape {flow.shape}, expected {(*shape, 2)}"
            )
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.npy")
        try:
            np.save(tmp, flow, allow_pickle=False)
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
        return flow
