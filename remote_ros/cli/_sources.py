"""Turn the data arguments of `remote train`, `train-flow` and `evaluate` into sequences.

A data argument is one of:

- a rosbag2 bag directory (holds ``metadata.yaml``) or ``.mcap`` file from `remote convert`:
  read with ``msg_bridge.bag.read_sequence``;
- a dataset folder: ``--format`` (default simcol) picks the reader; a SimCol-layout folder
  holding several ``Frames_<id>/`` folders (the simulator's output, or a SimCol3D
  ``SyntheticColon_*`` folder) gives one sequence per ``Frames_<id>``;
- ``sim:SEED:FRAMES[:SCENE[:WxH]]``: a simulator sequence rendered into memory.
"""

from __future__ import annotations

from pathlib import Path

from remote_ros.cli import UserError

SIMCOL_FRAMES_PREFIX = "Frames_"


def is_bag(path: Path) -> bool:
    """True for a rosbag2 directory or a single MCAP file."""
    return (path.is_dir() and (path / "metadata.yaml").is_file()) or (
        path.is_file() and path.suffix == ".mcap"
    )


def open_bag(path: Path):
    """The bag's Sequence-like view; UserError naming the bag for anything unreadable."""
    from msg_bridge.bag import read_sequence

    try:
        return read_sequence(path)
    except (OSError, ValueError, KeyError) as exc:
        raise UserError(f"{path}: cannot read bag: {exc}") from exc


def open_sources(specs: list[str], fmt: str = "simcol") -> list:
    """All sequences named by ``specs`` (see the module docstring), in order."""
    from remote_core.data import DatasetError, open_sequence
    from remote_core.train.sources import SIM_PREFIX, simulate_sequence

    sequences = []
    for spec in specs:
        if spec.startswith(SIM_PREFIX):
            try:
                sequences.append(simulate_sequence(spec))
            except ValueError as exc:
                raise UserError(str(exc)) from exc
            continue
        path = Path(spec)
        if not path.exists():
            raise UserError(f"{spec}: no such file or directory")
        if is_bag(path):
            sequences.append(open_bag(path))
            continue
        inner = sorted(p for p in path.glob(SIMCOL_FRAMES_PREFIX + "*") if p.is_dir())
        try:
            if fmt == "simcol" and len(inner) > 1:
                sequences.extend(open_sequence(p, fmt) for p in inner)
            else:
                sequences.append(open_sequence(path, fmt))
        except DatasetError as exc:
            raise UserError(str(exc)) from exc
    return sequences
