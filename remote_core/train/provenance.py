"""Provenance records stored in checkpoint metadata: file hashes and the flow network's recipe.

A pose checkpoint names the FastFlowNet weights it was trained with (``flow_weights``, a path);
``flow_provenance`` adds what that file says about itself, so the recipe survives the file:
the ``remote train-flow`` mode, its data and validation specs (with their seeds), the epoch the
weights are from and that epoch's validation end-point error. ``remote adapt`` nests the record
it started from under ``"from"`` when it changes the flow network.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

from remote_core.models.weights import UntrustedFileError, load_untrusted
from remote_core.train.sources import SIM_PREFIX

FLOW_FORMAT = "remote_ros.fastflownet/1"
"""The ``format`` of ``remote train-flow`` checkpoints (``flow_training`` writes them)."""


def file_sha256(path: str | Path) -> str:
    """Hex SHA-256 of the file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def sim_seeds(specs: list[str] | None) -> list[int]:
    """The seeds of the ``sim:SEED:...`` specs among ``specs`` (other data are skipped)."""
    seeds = []
    for spec in specs or []:
        fields = str(spec).removeprefix(SIM_PREFIX).split(":")
        if str(spec).startswith(SIM_PREFIX) and fields and fields[0].isdigit():
            seeds.append(int(fields[0]))
    return seeds


def flow_provenance(path: str | Path) -> dict[str, Any]:
    """What the FastFlowNet weights file ``path`` records about how it was made.

    Always ``path`` and ``sha256``. For a ``remote train-flow`` checkpoint also ``mode``,
    ``data`` / ``val`` (specs) with ``data_seeds`` / ``val_seeds``, ``init``, ``input_size``,
    ``frame_stride``, ``epoch`` (the epoch the weights are from), ``val_epe_px`` (that epoch's
    validation end-point error in pixels at input size; None without validation data),
    ``train_loss`` and ``flow_train_config``. For any other file (upstream weights) ``source``
    says that nothing more is recorded. ValueError naming the file when it cannot be read.
    """
    path = Path(path)
    try:
        payload = load_untrusted(path)
        sha256 = file_sha256(path)
    except (OSError, UntrustedFileError) as exc:
        raise ValueError(
            f"{path}: cannot read the flow weights for their provenance ({exc})"
        ) from None
    record: dict[str, Any] = {"path": str(path), "sha256": sha256}
    metadata = payload.get("metadata") if isinstance(payload, dict) else None
    if not (isinstance(payload, dict) and payload.get("format") == FLOW_FORMAT and metadata):
        record["source"] = "not a `remote train-flow` checkpoint: no data or EPE recorded"
        return record
    history = metadata.get("history") or []
    last = history[-1] if history else {}
    record.update(
        {
            "mode": metadata.get("mode"),
            "data": metadata.get("data"),
            "data_seeds": sim_seeds(metadata.get("data")),
            "val": metadata.get("val"),
            "val_seeds": sim_seeds(metadata.get("val")),
            "init": metadata.get("init"),
            "input_size": metadata.get("input_size"),
            "frame_stride": metadata.get("frame_stride"),
            "epoch": metadata.get("epochs_completed"),
            "val_epe_px": last.get("val_epe_px"),
            "train_loss": last.get("train_loss"),
            "flow_train_config": metadata.get("flow_train_config"),
        }
    )
    return record
