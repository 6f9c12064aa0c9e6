"""Errors raised by the dataset reader and writer."""

from __future__ import annotations

__all__ = ["DatasetError", "ShardError", "ChecksumError", "SchemaVersionError"]


class DatasetError(ValueError):
    """A directory is not a (complete) scenegym dataset, or its contents are inconsistent."""


class ShardError(DatasetError):
    """A shard of a dataset is missing, unreadable or corrupted. The message names the shard."""


class ChecksumError(ShardError):
    """A shard's sha256 does not match the manifest. The message names the shard."""


class SchemaVersionError(DatasetError):
    """The manifest was written with a schema version this reader does not understand."""
