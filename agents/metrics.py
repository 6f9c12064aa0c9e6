"""The paper's metrics, re-exported from :mod:`scenegym.metrics` (they need no torch)."""

from scenegym.metrics import *  # noqa: F403
from scenegym.metrics import __all__ as __all__
