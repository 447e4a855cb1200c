"""Dataset readers behind one Sequence interface, and ``open_sequence`` to pick one by name.

Every reader converts its dataset's frame and units once, at the boundary (see each module's
docstring and docs/datasets.md), and raises a DatasetError naming the file for bad input.
"""

from __future__ import annotations

import inspect
from pathlib import Path
from typing import Any

from remote_core.data.endoslam import EndoSlamSequence
from remote_core.data.errors import (
    DatasetError,
    DatasetLayoutError,
    FrameCountError,
    FrameReadError,
    PoseFileError,
)
from remote_core.data.nepose import NePoseSequence
from remote_core.data.sequence import Sequence
from remote_core.data.simcol import SimColSequence
from remote_core.data.tum_folder import TumFolderSequence

FORMATS: dict[str, type[Sequence]] = {
    "simcol": SimColSequence,
    "endoslam": EndoSlamSequence,
    "nepose": NePoseSequence,
    "tum": TumFolderSequence,
}
"""Format name -> reader class. Each reader takes ``(path, **options)``."""


def format_options(fmt: str) -> tuple[str, ...]:
    """The keyword options the reader of ``fmt`` accepts."""
    reader = _reader(fmt)
    parameters = inspect.signature(reader.__init__).parameters.values()
    return tuple(p.name for p in parameters if p.kind is inspect.Parameter.KEYWORD_ONLY)


def _reader(fmt: str) -> type[Sequence]:
    if fmt not in FORMATS:
        raise DatasetError(f"unknown dataset format {fmt!r} (known: {', '.join(FORMATS)})")
    return FORMATS[fmt]


def open_sequence(path: str | Path, fmt: str, **options: Any) -> Sequence:
    """Open the sequence at ``path`` with the reader for ``fmt`` ("simcol", "endoslam", "nepose",
    "tum"). ``options`` are the reader's keyword options (see ``format_options``)."""
    reader = _reader(fmt)
    allowed = format_options(fmt)
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise DatasetError(
            f"format {fmt!r} takes no option(s) {', '.join(unknown)} "
            f"(it takes: {', '.join(allowed)})"
        )
    return reader(Path(path), **options)


__all__ = [
    "FORMATS",
    "DatasetError",
    "DatasetLayoutError",
    "EndoSlamSequence",
    "FrameCountError",
    "FrameReadError",
    "NePoseSequence",
    "PoseFileError",
    "Sequence",
    "SimColSequence",
    "TumFolderSequence",
    "format_options",
    "open_sequence",
]
