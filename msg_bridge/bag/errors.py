"""Bag errors: every message names the bag path and what is wrong."""

from __future__ import annotations


class BagError(ValueError):
    """A bag cannot be read or written as asked (missing, empty, wrong topics or types)."""


class BagExistsError(BagError):
    """The output path exists and overwriting was not allowed (or is not safe)."""
