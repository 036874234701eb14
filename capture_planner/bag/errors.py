"""Exceptions of the bag package."""

from __future__ import annotations


class BagError(Exception):
    """Base class: a bag cannot be written or read."""


class BagNotFoundError(BagError, FileNotFoundError):
    """The bag file does not exist."""


class BagCorruptError(BagError):
    """The file is not an MCAP file, or it is truncated/corrupt (try ``recover=True``)."""


class SchemaError(BagError):
    """A message definition or type hash cannot be found or parsed."""


__all__ = ["BagError", "BagNotFoundError", "BagCorruptError", "SchemaError"]
