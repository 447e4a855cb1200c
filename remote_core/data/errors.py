"""The dataset error family: every message names the file or folder and what is wrong."""

from __future__ import annotations


class DatasetError(ValueError):
    """A dataset folder or file cannot be read as the requested format."""


class DatasetLayoutError(DatasetError):
    """The folder does not have the expected layout (missing folder, no frames, ambiguous)."""


class PoseFileError(DatasetError):
    """A pose file is missing, unreadable, malformed or holds non-finite numbers."""


class FrameCountError(DatasetError):
    """The number of frames and the number of poses disagree."""


class FrameReadError(DatasetError):
    """An image file cannot be decoded, or its size differs from the sequence's."""
