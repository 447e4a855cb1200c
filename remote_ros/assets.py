"""Files the package ships: the default checkpoint."""

from __future__ import annotations

from pathlib import Path

DATA_DIR = Path(__file__).resolve().parent / "data"
DEFAULT_CHECKPOINT_NAME = "remote_sim.pt"


class MissingAssetError(FileNotFoundError):
    """A file the package should ship is not there."""


def default_checkpoint() -> Path:
    """Path of the shipped checkpoint ``remote_ros/data/remote_sim.pt`` (trained on simulator
    data). Raises MissingAssetError naming the path when it is absent."""
    path = DATA_DIR / DEFAULT_CHECKPOINT_NAME
    if not path.is_file():
        raise MissingAssetError(
            f"shipped checkpoint {path} is missing: train one (`remote train`, docs/training.md) "
            "or pass a checkpoint explicitly"
        )
    return path
