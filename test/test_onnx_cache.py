"""The ONNX Runtime build cache's key sources and its size cap (issue 22, review item 6).

Entries are written with `onnx_cache.store` from bytes (no build): what is tested is which
source files key a build and which entries a full cache removes.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from remote_core.perf import onnx_cache

MIB = 2**20


def _store(root: Path, key: str, size: int, used_at: float) -> Path:
    folder = onnx_cache.store(root, key, (b"e" * size, b"h"), ("f1",), "int8", None)
    assert folder is not None
    os.utime(folder, (used_at, used_at))
    return folder


def test_a_full_cache_removes_the_least_recently_used_entries(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv(onnx_cache.MAX_MIB_ENV, "2.5")
    root = tmp_path / "onnx"
    first = _store(root, "a" * 64, MIB, 1_000.0)
    second = _store(root, "b" * 64, MIB, 2_000.0)
    assert onnx_cache.load(root, "a" * 64) is not None  # read: now the most recently used
    third = _store(root, "c" * 64, MIB, 3_000.0)
    assert not second.exists()
    assert first.is_dir() and third.is_dir()
    assert sum(size for _, size, _ in onnx_cache.entries(root)) <= 2.5 * MIB
    # The entry just stored stays even when it alone is over the cap.
    monkeypatch.setenv(onnx_cache.MAX_MIB_ENV, "0.5")
    fourth = _store(root, "d" * 64, MIB, 4_000.0)
    assert [folder for folder, _, _ in onnx_cache.entries(root)] == [fourth]


def test_the_size_cap_defaults_to_one_gib_and_names_a_bad_value(monkeypatch) -> None:
    monkeypatch.delenv(onnx_cache.MAX_MIB_ENV, raising=False)
    assert onnx_cache.max_bytes() == 1024 * MIB
    monkeypatch.setenv(onnx_cache.MAX_MIB_ENV, "lots")
    with pytest.raises(ValueError, match="REMOTE_ROS_CACHE_MAX_MIB='lots'"):
        onnx_cache.max_bytes()


def test_the_key_covers_the_build_modules_only() -> None:
    package = Path(onnx_cache.__file__).resolve().parents[1]
    sources = {str(path.relative_to(package)) for path in onnx_cache.build_sources()}
    # The model (and every part its registries build), the export, the quantisation and the
    # calibration frames' simulator.
    needed = {
        "models/remote.py",
        "models/fastflownet.py",
        "models/export.py",
        "perf/onnx_backend.py",
        "perf/onnx_cache.py",
        "sim/simulation.py",
        "frames.py",
    }
    assert needed <= sources
    # Not what only runs a build: the tracker, the pipeline, evaluation, training.
    assert not {"tracker.py", "pipeline.py", "evaluate.py"} & sources
    assert not any(source.startswith(("train/", "data/")) for source in sources)
