"""The scenegym version (recorded in dataset manifests)."""

__version__ = "0.1.0"
